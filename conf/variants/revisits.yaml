# The ablation (conf/variants/ablation.yaml) plus a fifth variant: +temporal+semantic with
# verified revisits (pairs.revisits: far-apart frames that see the same place, found by
# retrieval, geometrically verified and consistent with their temporal neighbours;
# drivesfm/pairs/revisits.py, its keys there). Chosen with `-S variants=revisits` (or
# `python -m drivesfm.params variants=revisits`), so the default run keeps its four rows.
defaults:
  - ablation
  - _self_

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
