# @package _global_
# COLMAP's global mapper (GLOMAP) on the variant's database: `-S mapper=global` (drivesfm.mapping.global_).
# The incremental keys are restated (code defaults) and unused but num_threads, min_num_matches,
# min_model_size and refine_intrinsics; routes are never chunked (chunks apply to sequential only).
# The package is _global_ so that the preset also sets the refinement that suits a global model
# (after `refine` in conf/config.yaml's defaults, so a refine preset does not undo it).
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
  ba_global_frames_ratio: 1.1     # a global BA when the model grew by this ratio in frames
  ba_global_points_ratio: 1.1     # ... or in points since the last one (COLMAP's rule)
  ba_global_max_refinements: 5    # rounds of BA, retriangulation and filtering per global BA
  ba_global_function_tolerance: 0.0    # a global BA stops when an iteration gains less (0: COLMAP's)
  ba_local_max_num_iterations: 25
  refine_intrinsics: false
  num_threads: 1  # 2 threads make COLMAP's mapper non-deterministic (docs/architecture.md)
  filter_min_tri_angle: 1.5  # degrees
  tri_min_angle: 1.5         # degrees
  # sequential: frames registered in temporal order (drivesfm.mapping.sequential); colmap: COLMAP's pipeline
  strategy: global
  sequential:
    init_window: 10
    init_max_gap: 10
    init_min_gap: 3
    init_min_tri_angles: [4.0, 3.0, 2.0, 1.5, 1.0]
    init_relaxed_min_num_inliers: [50]   # tried after init_min_num_inliers finds no pair
    relaxed: {abs_pose_min_num_inliers: 15, abs_pose_max_error: 16.0, abs_pose_min_inlier_ratio: 0.1}
    structure_less: true
    max_skipped: 8
    max_step_ratio: 3.0
    max_rotation_deg: 15.0
    global_ba_every: 0
    merge: true
    merge_min_points: 30
    merge_max_error: 0.05
  # a route longer than chunks.length frames is mapped in chunks overlapping by chunks.overlap
  # frames, aligned and merged (drivesfm.mapping.chunked; sequential strategy); length 0: never
  chunks:
    length: 200
    overlap: 30
    align: points     # Sim(3) from shared 3D points (points) or shared camera centres (centres)
    min_inliers: 30
    max_error: 0.05
    refine: junctions # after the merge: bundle adjustment around each junction (junctions) or of the whole model (global)
    junction_frames: 60
  # the global strategy's options (drivesfm.mapping.global_; preset conf/mapper/global.yaml)
  global_mapper:
    relative_poses: estimate   # fit each pair's relative pose on its verified inliers (colmap: COLMAP decomposes)
    max_rotation_error_deg: 10.0
    track_min_num_views: 3
    positioning_loss_scale: 0.1
    ba_num_iterations: 3
    max_angular_reproj_error_deg: 1.0
    max_normalized_reproj_error: 0.01
    min_tri_angle_deg: 1.0
    retriangulation: false          # COLMAP retriangulates after its BA; off measured better (KITTI 07)
    refine_focal_length: true      # the global BA refines the focal length from the known one (held: 3x worse on KITTI 07)
    refine_principal_point: false
    restore_camera: false          # put the known intrinsics back into the model after mapping (road scale right, ATE worse)
    shared_focal: true             # one focal length for x and y (SIMPLE_PINHOLE) when refined: square pixels kept
refine:
  height_prior:
    # a global model's camera height held loosely: with refine/default.yaml's 0.05 the refined
    # +temporal+semantic models were 0.1884 / 0.0219 / 0.0723 m (KITTI 07, 06, synthetic), with
    # 0.2 0.1475 / 0.0204 / 0.0694 m, with 0.5 0.1496 / 0.0215 m (docs/architecture.md)
    height_sigma: 0.2
