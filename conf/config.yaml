# Hydra root config. `dvc exp run` composes it into params.yaml (hydra.enabled);
# `make params` does the same for plain `dvc repro`. Edit here, not params.yaml.
defaults:
  - segment: labels  # before dataset: a dataset config may override it
  - dataset: synthetic
  - features: sift
  - matching: mnn_ransac
  - refine: default
  - mapper: forward  # after refine: the global preset sets refine keys (conf/mapper/global.yaml)
  - road: default
  - view: default  # the rerun recording per variant (reports/<variant>.rrd)
  - variants: ablation
  - executor: local  # where per-frame/per-pair work runs; changes no result
  - _self_

# The local files the run reads (dataset frames, poses, calibration; a local segmentation
# model), name -> path, computed when conf/ is composed after the whole config is checked
# (drivesfm.inputs): DVC tracks them through the input@<name> stages. Do not edit.
inputs: ${drivesfm.inputs:}
# The keypoint sets the variants use (all | static | moving), computed: moving_keypoints
# declares it rather than the variants, so a new temporal.k does not re-run it. Do not edit.
keypoint_sets: ${drivesfm.keypoint_sets:}

# Seed of every randomised step after data generation (RANSAC, mapping).
seed: 0

# Temporal window: each frame is matched with its k past and k future frames.
# Every windowed variant reads these keys. A frame whose window is weak (its forward
# window's verified matches below weak_fraction x the sequence median) is also paired
# with later frames, up to max_k (drivesfm.pairs.widen_window); max_k: null = fixed window.
temporal:
  k: 5
  max_k: 10
  weak_fraction: 0.25

evaluation:
  min_frames: 3
  rpe_delta: 1
  # The report's headline ATE: sim3 (scale fitted to ground truth), se3_road_scale
  # (scale from the road and dataset.camera_height, no ground truth), se3_path_length
  # (scale from the ground truth's path length). All three are in the metrics.
  alignment: sim3
  # A break in the final camera path (no ground truth needed; the report names it): a turn
  # above max_turn_deg between consecutive frames, or a step max_step_ratio times its neighbours'.
  max_turn_deg: 20.0
  max_step_ratio: 10.0

report:
  title: Temporal matching and semantic masking for monocular SfM

# Policy `moving` of the semantic masking (the keypoint set `features/moving` that a variant
# picks with `keypoints: moving`): a dynamic-class keypoint is kept when its matches with the
# +-window neighbours agree with the static scene. Here rather than in the segment presets,
# which only choose how the masks are made. Keys: drivesfm/segmentation/moving.py.
segment:
  moving:
    window: 2
    max_epipolar_px: 2.0
    max_epipolar_fraction: 0.03
    depth_check: true
    depth_ratio_range: [0.4, 1.3]
    ground_classes: [road, sidewalk]
    min_ground_points: 8
    min_parallax_px: 1.5
    min_static_matches: 30
    min_votes: 2
    min_agreement: 0.5
    pool_radius_px: 40.0
    track_weight: 0.0
