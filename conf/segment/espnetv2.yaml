# Semantic masking with ESPNetv2 (Mehta et al., CVPR 2019) trained on Cityscapes,
# exported to ONNX at a KITTI-shaped fixed input (1216x352). Its publisher (the EdgeNets
# model zoo) ships PyTorch checkpoints, not ONNX, so there is no source to fetch: give the
# exported file with -S segment.onnx.path=... (relative to the repository root) and its
# sha256. See docs/segmentation.md.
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
  path: null               # required: the exported espnetv2_s2.0_city1024x512w_1216x352.onnx
  sha256: 3e6985cd39aaad5740da8be7820edfc60f15904358be8ca2173f5b867ecad478  # of that export
  source: null
  input_name: image
  input_size: [1216, 352]  # [W, H]; the model's fixed input
  size_multiple: 1
  input_scale: 1.0         # only for dynamic inputs; this model's input is fixed
  color: rgb               # grayscale frames are replicated to 3 channels
  scale: 0.00392156862745098  # 1/255
  mean: [0.485, 0.456, 0.406]
  std: [0.229, 0.224, 0.225]
  output: logits           # (1, 20, 352, 1216)
  output_name: logits
  label_set: trainid
  num_classes: 20          # trainIds 0..18 + channel 19 (void)
  fuse_argmax: true
  num_threads: 2
  allow_spinning: false    # idle onnxruntime threads do not busy-wait (no effect on the masks)
  providers: cpu
  graph_optimization: all
  fake_quant: keep
  sink_upsampling: false   # its 20 upsamplings are bilinear: nothing to move
  conv_transpose_as_conv: false
  quantize: null
  calibration_frames: 8
  calibration_scale: 0.5
