# The ablation of the reference experiment: dvc repro runs every variant listed here.
# pairs: how frames are paired for matching; keypoints: the keypoint set, i.e. the
# masking policy: all (no masking), static (policy `all`: every keypoint on a dynamic
# class dropped, the reference), moving (policy `moving`: dynamic-class keypoints kept
# when their matches agree with the static scene, segment.moving).
# pairs.revisits (variant `revisits`): verified revisits added to the window, i.e.
# far-apart frames that see the same place (drivesfm/revisits.py; keys there).
baseline:
  label: Baseline
  pairs: {method: exhaustive, k: null}
  keypoints: all
temporal:
  label: +temporal
  pairs: {method: window, k: "${temporal.k}", max_k: "${temporal.max_k}", weak_fraction: "${temporal.weak_fraction}"}
  keypoints: all
semantic:
  label: +temporal+semantic
  pairs: {method: window, k: "${temporal.k}", max_k: "${temporal.max_k}", weak_fraction: "${temporal.weak_fraction}"}
  keypoints: static
moving:
  label: +temporal+semantic (moving)
  pairs: {method: window, k: "${temporal.k}"}
  keypoints: moving
revisits:
  label: +temporal+semantic+revisits
  pairs:
    method: window
    k: "${temporal.k}"
    max_k: "${temporal.max_k}"
    weak_fraction: "${temporal.weak_fraction}"
    revisits:
      enabled: true
      vocabulary: 64
      train_descriptors: 50000
      kmeans_iterations: 20
      top_n: 3
      min_gap: 30
      min_inliers: 40
      window: 3
      tolerance: 2
      min_support: 4
      midway: true
      seed: 0
  keypoints: static
