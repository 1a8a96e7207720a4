"""Per-frame dynamic-object masks from a Cityscapes labelling.

Two backends produce a trainId label map per frame:

- ``labels``: the dataset's own per-pixel labels (``data/sequence/labels``),
  e.g. the synthetic sequence's ground truth;
- ``onnx``: a segmentation network run with onnxruntime (:mod:`.onnx_model`).

The mask is the set of pixels labelled with one of ``classes``, dilated by
``dilation`` pixels (:func:`.classes.dynamic_mask`).
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from ..config import ConfigError, merge
from ..io import InputError, read_image, read_label_image
from ..sequence import Sequence
from .classes import DEFAULT_DYNAMIC_CLASSES, dynamic_mask, train_ids_of

default_conf = {
    "backend": "labels",  # labels | onnx
    "classes": list(DEFAULT_DYNAMIC_CLASSES),
    "dilation": 3,  # pixels
    "onnx": None,  # model description, see onnx_model.default_conf
}


def make_labeller(conf, sequence: Sequence) -> tuple[Callable[[str], np.ndarray], dict]:
    """A function frame name -> trainId map for the configured backend, and its description."""
    conf = merge(default_conf, conf, where="segment")
    try:
        train_ids_of(conf.classes)
    except ValueError as err:
        raise ConfigError(f"segment.classes: {err}") from None
    if conf.backend == "labels":
        if not sequence.has_labels:
            raise InputError(f"{sequence.labels_dir}: the dataset has no per-pixel labels; "
                             "use an ONNX network instead (-S segment=espnetv2)")

        def from_labels(name: str) -> np.ndarray:
            return read_label_image(sequence.label_path(name))

        return from_labels, {"backend": "labels", "source": str(sequence.labels_dir)}
    if conf.backend == "onnx":
        from .onnx_model import OnnxSegmenter

        if conf.onnx is None:
            raise ConfigError("segment.onnx: the onnx backend needs a model description")
        segmenter = OnnxSegmenter(conf.onnx)  # validates the model before any frame

        def from_network(name: str) -> np.ndarray:
            return segmenter(read_image(sequence.image_path(name), grayscale=False))

        return from_network, {"backend": "onnx", **segmenter.describe()}
    raise ConfigError(f"segment.backend: unknown backend {conf.backend!r}; use labels or onnx")


def frame_mask(labeller: Callable[[str], np.ndarray], name: str, conf) -> tuple[np.ndarray, np.ndarray]:
    """(trainId labels, dilated dynamic mask) of one frame."""
    labels = labeller(name)
    return labels, dynamic_mask(labels, conf.classes, int(conf.dilation))
