# Semantic masking with P-ENet (ENet with 4/8-bit quantisation-aware training) trained on
# Cityscapes; far fewer false positives than ESPNetv2 on grayscale KITTI frames.
# The weights are the publisher's QONNX file (hleblevec/P-ENet, pinned to a commit): the
# segment_model stage downloads it once into the user cache ($XDG_CACHE_HOME/drivesfm/models,
# or $DRIVESFM_MODEL_CACHE), checks its sha256 and converts it to standard ONNX operators with
# dynamic H and W; `onnx.path` (a local standard-ONNX file) wins when set. See
# docs/segmentation.md (sections P-ENet and "Where the model comes from"); the settings below
# were chosen with benchmarks/mask_quality.py.
backend: onnx            # labels | onnx
network: needed          # needed: only when a variant uses the masks | always: also for the road labels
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
  path: null               # a local standard-ONNX file instead of the source (relative to the repository root)
  sha256: null             # of the file at `path` (the source's converted file is checked against the cache's record)
  source:
    url: https://raw.githubusercontent.com/hleblevec/P-ENet/5a1b61632dae281f8297115181b4ab997e47039e/hardware/models/p-enet_cityscapes.onnx
    sha256: 01362c296f53419455edf7a0387619427b10419ac096125245da91fd983150bd
    format: qonnx          # 203 Brevitas Quant nodes, fixed 1x3x512x256 input: converted on first use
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
