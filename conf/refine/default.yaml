# Featuremetric refinement (drivesfm.refinement.default_conf), after Pixel-Perfect SfM.
# Keypoint adjustment (KA) before mapping, bundle adjustment (BA) after.
# Unknown keys are errors. See docs/refinement.md.
enabled: true
dense_features:
  backend: filters          # filters (no weights, fast) | onnx (learned, ~3 s/frame)
  max_edge: 1600
  patch_size: 16
  dtype: half
  l2_normalize: true
  interpolation: bicubic
  filters:
    sigmas: [1.0, 2.0, 4.0]
  onnx:
    path: null              # e.g. ../shared/models/disk_depth_dense_1248x384.onnx
    input: image
    output: descriptors
    num_threads: 2
KA:
  apply: true
  strategy: featuremetric
  bound: 4.0
  loss: {name: cauchy, params: [0.25]}
  weight_by: score
  max_iterations: 100
  function_tolerance: 0.0
  parameter_tolerance: 1.0e-5
  split_in_subproblems: true
  max_kps_per_problem: 50
  min_track_length: 2
BA:
  apply: true
  strategy: feature_reference
  loss: {name: cauchy, params: [0.25]}
  max_iterations: 100
  function_tolerance: 1.0e-6
  parameter_tolerance: 1.0e-8
  refine_extrinsics: true
  refine_intrinsics: false
  min_track_length: 2
  references:
    loss: {name: cauchy, params: [0.25]}
    iters: 100
