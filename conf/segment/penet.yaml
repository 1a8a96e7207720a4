# Semantic masking with P-ENet (ENet with 4/8-bit quantisation-aware training) trained on
# Cityscapes; far fewer false positives than ESPNetv2 on grayscale KITTI frames.
# See docs/segmentation.md (section P-ENet) and ../shared/models/README.md; the settings
# below were chosen with benchmarks/mask_quality.py. The path is relative to the repository root.
backend: onnx            # labels | onnx
classes: [person, rider, car, truck, bus, train, motorcycle, bicycle]
dilation: 3
threshold: null          # null: argmax label; p in (0, 1): dynamic where P(dynamic classes) >= p
temporal:
  window: 0              # neighbours each side that must confirm a mask (0 = off)
  min_support: 1
  mode: component        # component | pixel
  min_fraction: 0.5
  flow_preset: fast
onnx:
  path: ../shared/models/penet_cityscapes_plain_dynHW.onnx
  sha256: ec93d381edd6ab2a3ba6ed6af4bffd387d2885c61f12aba7f4ed06bd174cff16
  input_name: image
  input_size: null         # [W, H], multiples of 8; null = the image rounded to multiples of 8
  size_multiple: 8         # dynamic H and W must be multiples of 8
  input_scale: 1.0         # network input = image size times this, rounded to multiples of 8
  color: rgb               # grayscale frames are replicated to 3 channels
  scale: 0.00392156862745098  # 1/255
  mean: [0.485, 0.456, 0.406]
  std: [0.229, 0.224, 0.225]
  output: logits           # (1, 19, H, W)
  output_name: logits
  label_set: trainid
  num_classes: 19
  fuse_argmax: true
  num_threads: 2
  allow_spinning: false    # idle onnxruntime threads do not busy-wait (no effect on the masks)
  providers: cpu
  graph_optimization: all
  fake_quant: strip        # keep | strip: drop the QAT rounding chains, keep their clipping
  sink_upsampling: true    # the last x2 nearest upsampling left to the label resize (same labels)
  conv_transpose_as_conv: false  # true: the decoder's 1x1 ConvTranspose quantised too
  quantize: static         # null | dynamic | static: onnxruntime 8-bit, calibrated on 8 frames
  calibration_frames: 8    # of the sequence (spread over it)
  calibration_scale: 0.5   # calibrated at half the input size (4x cheaper, same masks)
