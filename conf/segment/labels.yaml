# Dynamic-object masks from the dataset's own per-pixel labels (Cityscapes trainIds).
backend: labels
network: needed   # onnx backend only (labels need no network)
classes: [person, rider, car, truck, bus, train, motorcycle, bicycle]
dilation: 3
threshold: null   # probability threshold: onnx backend only
temporal:
  window: 0         # temporal consistency filter off (labels are exact)
  min_support: 1
  mode: component
  min_fraction: 0.5
  flow_preset: fast
onnx: null
