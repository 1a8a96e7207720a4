# Your own drive: a folder of frames (png, jpg), sorted by name or listed in a file.
#   dvc exp run -S dataset=images -S dataset.path=frames/ -S dataset.camera.fov_deg=90 \
#               -S dataset.camera_height=1.4
# Keys and defaults mirror drivesfm.datasets.images.default_conf (a misspelt key is an error).
defaults:
  # Real images: the semantic variant segments with the ONNX (P-ENet) backend.
  - override /segment@_global_.segment: penet

name: images
path: null               # required: -S dataset.path=/path/to/frames
list: null               # file of frame names (relative to path), in order
patterns: ["*.png", "*.jpg", "*.jpeg"]  # without a list: matching files, sorted by name
timestamps: null         # file: "<seconds>" or "<name> <seconds>" per line
labels: null             # folder of Cityscapes trainId PNGs named as the frames (segment=labels uses them)
resize_max: null         # px: downscale frames whose longer side is larger
grayscale: false         # store frames as grayscale
camera:                  # one of intrinsics, file, fov_deg; none of them: self-calibration
  intrinsics: null       # [fx, fy, cx, cy] in pixels of the frames
  distortion: null       # OpenCV [k1, k2, p1, p2(, k3)]; frames are undistorted before extraction
  fov_deg: null          # horizontal field of view (degrees)
  file: null             # KITTI calib.txt (line file_key) or "fx fy cx cy [k1 k2 p1 p2 [k3]]"
  file_key: P0
  self_calibration:      # focal length from the frames (drivesfm.calibration.estimate_focal)
    max_frames: 80
    gaps: [2, 4, 8]
    max_features: 1024
    ratio: 0.8
    ransac_px: 1.0
    min_inliers: 50
    min_pairs: 10
    focal_range: [0.3, 3.0]
    min_contrast: 0.02
    seed: 0
camera_height: null      # metres above the road: metric scale from the road; null: model units
ground_truth:            # optional poses: turn the ATE columns on
  path: null
  format: kitti          # kitti (12 numbers a line) | tum (t tx ty tz qx qy qz qw)
  times: null            # kitti: timestamps per pose line; without it line n = frame n (sorted) + offset
  offset: 0
  time_offset: 0.0       # seconds added to the frames' times before matching
  max_time_diff: 0.02
