# Refinement (drivesfm.refinement.default_conf): featuremetric keypoint adjustment (KA)
# before mapping, after Pixel-Perfect SfM; after mapping, featuremetric bundle adjustment
# (BA), then BA with a constant camera height above the road (height_prior).
# Unknown keys are errors. Keys, meanings and measurements: docs/refinement.md.
enabled: true
dense_features:
  backend: filters          # filters (fixed filter bank, no weights, fast) | onnx (learned)
  max_edge: 1600            # images are downscaled so that max(W, H) <= max_edge
  patch_size: 16            # patch stored around each keypoint (feature pixels)
  dtype: half               # half | float
  l2_normalize: true
  interpolation: bicubic    # bicubic | bilinear
  filters:
    sigmas: [1.0, 2.0, 4.0] # d/dx, d/dy per scale + DoG between scales: 8 channels
  onnx:
    path: null              # a local dense-feature ONNX file, e.g. a DISK export (docs/refinement.md)
    input_name: image
    output_name: descriptors
    num_threads: 2
KA:
  apply: true
  strategy: featuremetric   # featuremetric | topological_reference
  bound: 4.0                # max displacement per coordinate, pixels
  loss: {name: cauchy, params: [0.25]}
  weight_by: score          # score (match confidence) | sim | none
  max_iterations: 100
  function_tolerance: 0.0
  parameter_tolerance: 1.0e-5
  split_in_subproblems: true
  max_kps_per_problem: 50   # longer tracks are cut into pieces of consecutive images
  min_track_length: 2
  prior_weight: 0.01        # pull towards the initial keypoint (0 = as Pixel-Perfect SfM)
height_prior:               # geometric BA: reprojection + camera height constant along the route
  enabled: true
  height_sigma: 0.05        # spread of a road point's height, fraction of the camera height
  height_loss: {name: cauchy, params: [2.0]}        # on the normalised height residual
  reprojection_sigma_px: 1.0
  reprojection_loss: {name: cauchy, params: [2.0]}  # on the normalised reprojection error
  refine_normals: true      # each frame's road normal (camera coordinates) is a parameter
  normal_sigma_deg: 0.1     # ... held near the route's median normal (the camera's mounting)
  max_depth: 15.0           # road observations farther than this many camera heights are not used
  min_points: 30            # fewer road observations in a frame: no plane fitted there
  min_frames: 5             # fewer frames with a road plane: no adjustment
  frames_without_plane: true  # frames with too few road points for a plane still get height
                            # residuals, their normal starting at the route's median
  max_iterations: 30        # most runs converge in 24-35; the tail beyond 30 moved ATE < 0.6 mm
  function_tolerance: 1.0e-6
  banded_min_parameters: 2000  # from this many pose + normal parameters on (~300 frames), the reduced
                            # camera system is a band matrix (null: always dense; docs/refinement.md)
BA:
  apply: true
  strategy: feature_reference
  loss: {name: cauchy, params: [0.25]}
  max_iterations: 100
  function_tolerance: 1.0e-3
  parameter_tolerance: 1.0e-8
  refine_extrinsics: true
  refine_intrinsics: false
  min_track_length: 2
  prior_weight: 0.01        # weight of the reprojection error to the keypoints, 1/px^2 (0 = as Pixel-Perfect SfM)
  banded_min_parameters: 2000  # from this many camera parameters on, the reduced system is a band matrix
  references:
    loss: {name: cauchy, params: [0.25]}
    iters: 100
