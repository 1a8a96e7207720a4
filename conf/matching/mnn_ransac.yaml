# Mutual nearest neighbours + Lowe ratio, then calibrated two-view RANSAC
# (drivesfm.matching.default_conf).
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
