# pycolmap SIFT (drivesfm.features.default_conf).
max_num_features: 2048
first_octave: 0
num_octaves: 4
octave_resolution: 3
peak_threshold: 0.0066667
edge_threshold: 10.0
upright: false
num_threads: 2
