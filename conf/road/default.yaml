# Metric scale from the road plane and dataset.camera_height; dense road surface.
# Keys and defaults mirror drivesfm.road.default_conf (a misspelt key is an error).
classes: [road]        # Cityscapes classes of the road surface; [road, sidewalk] to use both
erode: 2               # pixels the road mask shrinks before observations are tested (curbs, car bottoms)
road_fraction: 0.5     # a road point has more than this fraction of its observations on road
window: 10             # frames each side whose road points fit a frame's local plane
min_points: 30         # fewer road points in a window: that frame gets no height
ransac:
  iterations: 300
  threshold: 0.05      # inlier distance as a fraction of the camera height above the plane
  min_inlier_ratio: 0.5
max_tilt_deg: 20.0     # plane normal vs the camera's vertical (-y axis)
min_frames: 5          # fewer frames with a height: no scale
scale_method: trajectory  # trajectory: the scale that best fits the path re-scaled frame by frame
                          # (right under scale drift); median: known height / median height
min_road_points: 100   # fewer road points in the model: no scale
focal: sequence        # the focal length heights are measured at: sequence (the known camera) or model
                       # (its own): a refined focal f' stretches heights by f/f' (docs/architecture.md)
seed: 0
surface:
  enabled: true
  resolution_m: 0.05   # orthophoto cell
  min_range_m: 2.0     # ground distance from the camera's foot point
  max_range_m: 20.0
  stride: 1            # every stride-th road pixel
drift:                 # scale-drift correction from the camera height frame by frame (drivesfm.road.drift)
  enabled: true        # writes road/<variant>/trajectory.txt and the drift-corrected ATE (not the headline)
  window: 5            # frames each side whose observed road points fit a frame's local plane
  min_points: 30       # fewer observed road points: that frame has no local height
  min_frames: 5        # fewer frames with a local height: the global road scale is kept
  smoothness: 200.0    # weight of the squared log-scale change between consecutive frames
  huber: 0.03          # robust threshold on the log scale (about 3 %)
  prior: 0.001         # pull of each frame's log scale towards the global road scale
  iterations: 10       # reweighting rounds of the robust fit
