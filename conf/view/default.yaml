# The rerun recording of each variant (stage view@<variant>, reports/<variant>.rrd; open with
# `rerun reports/<variant>.rrd`). Keys and defaults mirror drivesfm.view.default_conf.
enabled: true          # false: the recording holds only a note (no frames, cameras or points)
image_scale: 1.0       # frames, masks, keypoints and the pinhole scaled by this (0 < s <= 1)
image_format: jpeg     # jpeg (small) or png (lossless)
jpeg_quality: 85
