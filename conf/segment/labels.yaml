# Dynamic-object masks from the dataset's own per-pixel labels (Cityscapes trainIds).
backend: labels
classes: [person, rider, car, truck, bus, train, motorcycle, bicycle]
dilation: 3
onnx: null
