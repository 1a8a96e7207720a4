# KITTI odometry (data_odometry_gray + poses). Set the root:
#   dvc exp run -S dataset=kitti_odometry -S dataset.root=/path/to/kitti_odometry
defaults:
  - override /segment@_global_.segment: espnetv2
name: kitti_odometry
root: null
sequence: "06"
camera: 0
first: 0
last: 50
stride: 1
