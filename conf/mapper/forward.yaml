# Incremental mapping for forward-moving cameras (drivesfm.mapping.default_conf).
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
ba_local_max_num_iterations: 25
refine_intrinsics: false
num_threads: 1  # 2 threads make COLMAP's mapper non-deterministic (docs/architecture.md)
