# Featuremetric refinement with a quarter of the patch memory (Pixel-Perfect SfM's
# `low_memory` preset: patch 8, KA `topological_reference`, bound 2.0). Its BA
# `costmaps` strategy is not implemented here; BA keeps `feature_reference`.
# With 8x8 patches an observation whose reprojection is more than ~2 px from its
# keypoint falls outside its patch and is ignored by BA.
enabled: true
dense_features:
  patch_size: 8
KA:
  strategy: topological_reference
  bound: 2.0
