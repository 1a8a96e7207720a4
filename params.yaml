segment:
  backend: labels
  network: needed
  classes:
  - person
  - rider
  - car
  - truck
  - bus
  - train
  - motorcycle
  - bicycle
  dilation: 3
  threshold: null
  temporal:
    window: 0
    min_support: 1
    mode: component
    min_fraction: 0.5
    flow_preset: fast
  onnx: null
  moving:
    window: 2
    max_epipolar_px: 2.0
    max_epipolar_fraction: 0.03
    depth_check: true
    depth_ratio_range:
    - 0.4
    - 1.3
    ground_classes:
    - road
    - sidewalk
    min_ground_points: 8
    min_parallax_px: 1.5
    min_static_matches: 30
    min_votes: 2
    min_agreement: 0.5
    pool_radius_px: 40.0
    track_weight: 0.0
dataset:
  name: synthetic
  seed: 0
  num_frames: 150
  camera_height: 1.6
features:
  max_num_features: 2048
  first_octave: 0
  num_octaves: 4
  octave_resolution: 3
  peak_threshold: 0.0066667
  edge_threshold: 10.0
  upright: false
  num_threads: 2
matching:
  max_ratio: 0.8
  max_distance: 0.7
  cross_check: true
  verification:
    min_num_inliers: 15
    max_error: 4.0
    confidence: 0.999
    min_num_trials: 100
    max_num_trials: 10000
    min_inlier_ratio: 0.25
refine:
  enabled: true
  dense_features:
    backend: filters
    max_edge: 1600
    patch_size: 16
    dtype: half
    l2_normalize: true
    interpolation: bicubic
    filters:
      sigmas:
      - 1.0
      - 2.0
      - 4.0
    onnx:
      path: null
      input_name: image
      output_name: descriptors
      num_threads: 2
  KA:
    apply: true
    strategy: featuremetric
    bound: 4.0
    loss:
      name: cauchy
      params:
      - 0.25
    weight_by: score
    max_iterations: 100
    function_tolerance: 0.0
    parameter_tolerance: 1.0e-05
    split_in_subproblems: true
    max_kps_per_problem: 50
    min_track_length: 2
    prior_weight: 0.01
  height_prior:
    enabled: true
    height_sigma: 0.05
    height_loss:
      name: cauchy
      params:
      - 2.0
    reprojection_sigma_px: 1.0
    reprojection_loss:
      name: cauchy
      params:
      - 2.0
    refine_normals: true
    normal_sigma_deg: 0.1
    max_depth: 15.0
    min_points: 30
    min_frames: 5
    frames_without_plane: true
    max_iterations: 30
    function_tolerance: 1.0e-06
    banded_min_parameters: 2000
  BA:
    apply: true
    strategy: feature_reference
    loss:
      name: cauchy
      params:
      - 0.25
    max_iterations: 100
    function_tolerance: 0.001
    parameter_tolerance: 1.0e-08
    refine_extrinsics: true
    refine_intrinsics: false
    min_track_length: 2
    prior_weight: 0.01
    banded_min_parameters: 2000
    references:
      loss:
        name: cauchy
        params:
        - 0.25
      iters: 100
mapper:
  init_max_forward_motion: 1.0
  init_min_tri_angle: 4.0
  init_min_num_inliers: 100
  init_num_trials: 200
  abs_pose_min_num_inliers: 30
  abs_pose_max_error: 12.0
  filter_max_reproj_error: 4.0
  min_num_matches: 15
  min_model_size: 3
  multiple_models: true
  max_num_models: 50
  ba_local_num_images: 6
  ba_global_max_num_iterations: 50
  ba_global_frames_ratio: 1.1
  ba_global_points_ratio: 1.1
  ba_global_max_refinements: 5
  ba_global_function_tolerance: 0.0
  ba_local_max_num_iterations: 25
  refine_intrinsics: false
  num_threads: 1
  filter_min_tri_angle: 1.5
  tri_min_angle: 1.5
  strategy: sequential
  sequential:
    init_window: 10
    init_max_gap: 10
    init_min_gap: 3
    init_min_tri_angles:
    - 4.0
    - 3.0
    - 2.0
    - 1.5
    - 1.0
    init_relaxed_min_num_inliers:
    - 50
    relaxed:
      abs_pose_min_num_inliers: 15
      abs_pose_max_error: 16.0
      abs_pose_min_inlier_ratio: 0.1
    structure_less: true
    max_skipped: 8
    max_step_ratio: 3.0
    max_rotation_deg: 15.0
    global_ba_every: 0
    merge: true
    merge_min_points: 30
    merge_max_error: 0.05
  chunks:
    length: 200
    overlap: 30
    align: points
    min_inliers: 30
    max_error: 0.05
    refine: junctions
    junction_frames: 60
  global_mapper:
    relative_poses: estimate
    max_rotation_error_deg: 10.0
    track_min_num_views: 3
    positioning_loss_scale: 0.1
    ba_num_iterations: 3
    max_angular_reproj_error_deg: 1.0
    max_normalized_reproj_error: 0.01
    min_tri_angle_deg: 1.0
    retriangulation: false
    refine_focal_length: true
    refine_principal_point: false
    restore_camera: false
    shared_focal: true
road:
  classes:
  - road
  erode: 2
  road_fraction: 0.5
  window: 10
  min_points: 30
  ransac:
    iterations: 300
    threshold: 0.05
    min_inlier_ratio: 0.5
  max_tilt_deg: 20.0
  min_frames: 5
  scale_method: trajectory
  min_road_points: 100
  focal: sequence
  seed: 0
  surface:
    enabled: true
    resolution_m: 0.05
    min_range_m: 2.0
    max_range_m: 20.0
    stride: 1
  drift:
    enabled: true
    window: 5
    min_points: 30
    min_frames: 5
    smoothness: 200.0
    huber: 0.03
    prior: 0.001
    iterations: 10
view:
  enabled: true
  image_scale: 1.0
  image_format: jpeg
  jpeg_quality: 85
variants:
  baseline:
    label: Baseline
    pairs:
      method: exhaustive
      k: null
    keypoints: all
  temporal:
    label: +temporal
    pairs:
      method: window
      k: 5
      max_k: 10
      weak_fraction: 0.25
    keypoints: all
  semantic:
    label: +temporal+semantic
    pairs:
      method: window
      k: 5
      max_k: 10
      weak_fraction: 0.25
    keypoints: static
  moving:
    label: +temporal+semantic (moving)
    pairs:
      method: window
      k: 5
    keypoints: moving
executor:
  backend: local
  workers: null
  chunk_size: null
  library_threads: 1
inputs: {}
keypoint_sets:
- all
- moving
- static
seed: 0
temporal:
  k: 5
  max_k: 10
  weak_fraction: 0.25
evaluation:
  min_frames: 3
  rpe_delta: 1
  alignment: sim3
  max_turn_deg: 20.0
  max_step_ratio: 10.0
report:
  title: Temporal matching and semantic masking for monocular SfM
