"""Per-frame dynamic-object masks from a Cityscapes labelling.

Two backends produce a trainId label map per frame:

- ``labels``: the dataset's own per-pixel labels (``data/sequence/labels``),
  e.g. the synthetic sequence's ground truth;
- ``onnx``: a segmentation network run with onnxruntime (:mod:`.onnx_model`), on the
  frames of the segmentation camera (``data/sequence/seg_images`` when the dataset
  provides them, e.g. KITTI's colour camera, else the SfM images).

A pixel is dynamic when its label is one of ``classes`` or, with ``threshold`` set
(onnx backend), when the network's softmax probability of those classes, summed,
is at least ``threshold``. :mod:`.temporal` then optionally keeps only what the
neighbour frames confirm, and the mask is dilated by ``dilation`` pixels.

The ``segment`` stage labels chunks of frames with the executor
(:mod:`drivesfm.executor`; each worker holds one :class:`Labeller`, one ONNX session of
the graph :func:`prepare_network` rewrote and calibrated once in the stage's process),
then runs the temporal filter and the dilation over the frames in order
(:func:`finish_masks`).
"""
from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable, Iterator

import cv2
import numpy as np

from ..cityscapes import DEFAULT_DYNAMIC_CLASSES, class_names, train_ids_of
from ..config import ConfigError, Section, choice, integer, merge, number, optional, to_dict
from ..io import ImageFile, InputError, read_image, read_label_image
from ..sequence import Sequence
from . import moving, onnx_model, temporal

default_conf = {
    "backend": "labels",  # labels | onnx
    "classes": list(DEFAULT_DYNAMIC_CLASSES),
    "dilation": 3,  # pixels
    # onnx: dynamic where P(any of `classes`) >= threshold; null = the argmax label decides
    "threshold": None,
    "temporal": dict(temporal.default_conf),  # temporal consistency, off by default (window 0)
    "onnx": None,  # model description, see onnx_model.default_conf
    # onnx: needed = the network labels the frames only when a variant uses the masks
    # (keypoints static or moving); always = also for the road labels alone (see network_needed)
    "network": "needed",
    "moving": dict(moving.default_conf),  # policy `moving` (stage moving_keypoints), see moving.py
}
rules = {
    "backend": choice("labels", "onnx"),
    "classes": class_names(),
    "dilation": integer(min=0),
    "threshold": optional(number(above=0, max=1)),
    "onnx": Section(onnx_model.default_conf, onnx_model.rules),
    "network": choice("needed", "always"),
}

#: Keypoint sets made from the masks (drivesfm.variants): a variant with one needs the network.
MASKED_KEYPOINTS = ("static", "moving")


def load_conf(conf=None, where: str = "segment"):
    """The segmentation config, checked; the onnx backend needs a model description."""
    c = merge(default_conf, conf, where=where, rules=rules)
    if c.backend == "onnx" and c.onnx is None:
        raise ConfigError(f"{where}.onnx: the onnx backend needs a model description")
    if c.threshold is not None and c.backend != "onnx":
        raise ConfigError(f"{where}.threshold: a probability threshold needs the onnx backend "
                          "(label images have no probabilities); set it to null")
    temporal.load_conf(c.temporal)
    moving.load_conf(c.moving)
    return c


def network_needed(conf, variants) -> tuple[bool, str]:
    """Whether the ``segment`` stage runs the network, and why (for its record).

    With ``network: needed`` only a variant whose keypoints come from the masks needs it;
    without one, the stage writes no masks and void labels, so the road stage and the
    height prior find no road (they say so) and no model or network is needed."""
    c = load_conf(conf)
    if c.backend != "onnx":
        return False, f"backend {c.backend}: no network"
    users = [k for k, v in (variants or {}).items() if v.get("keypoints") in MASKED_KEYPOINTS]
    if users:
        return True, f"variants {', '.join(users)} use the masks"
    if c.network == "always":
        return True, "segment.network: always (road labels)"
    return False, ("no variant uses the masks (segment.network: needed): no masks and no road "
                   "labels; -S segment.network=always runs the network for the road labels")


class FrameSegmenter:
    """``seg(name) -> (trainId labels, undilated dynamic mask)`` for the configured backend."""

    def __init__(self, conf, sequence: Sequence | None, calibration: list[np.ndarray] | None = None,
                 prepared: onnx_model.PreparedGraph | None = None):
        """``sequence``: where frames (and labels) are read by name; ``calibration``: images for
        ``onnx.quantize: static`` (default: ``onnx.calibration_frames`` frames spread over the
        sequence); ``prepared``: the graph another segmenter of this config prepared
        (:func:`prepare_network`), which needs no calibration."""
        self.conf = load_conf(conf)
        self.sequence = sequence
        c = self.conf
        self.dynamic_ids = train_ids_of(c.classes)
        if c.backend == "labels":
            if sequence is None or not sequence.has_labels:
                raise InputError(f"{sequence.labels_dir}: the dataset has no per-pixel labels; "
                                 "use an ONNX network instead (-S segment=penet)")
            self.network = None
            self._describe = {"backend": "labels", "source": str(sequence.labels_dir)}
        elif c.backend == "onnx":
            onnx_conf = merge(onnx_model.default_conf, c.onnx, where="segment.onnx", rules=onnx_model.rules)
            if (calibration is None and prepared is None and sequence is not None
                    and onnx_conf.quantize == "static" and isinstance(onnx_conf.calibration_frames, int)):
                calibration = [self.image(n) for n in
                               _spread(sequence.names, onnx_conf.calibration_frames)]
            self.network = onnx_model.OnnxSegmenter(  # validates the model before any frame
                onnx_conf, probability_of=self.dynamic_ids if c.threshold is not None else None,
                calibration=calibration, prepared=prepared)
            self._describe = {"backend": "onnx", **self.network.describe()}
            if sequence is not None:
                self._describe["images"] = str(sequence.seg_images_dir if sequence.has_seg_images
                                               else sequence.images_dir)
        else:
            raise ConfigError(f"segment.backend: unknown backend {c.backend!r}; use labels or onnx")

    def image(self, name: str) -> np.ndarray:
        """The frame the network sees (segmentation camera, colour if it has colour)."""
        return read_image(self.sequence.seg_image_path(name), grayscale=False)

    def describe(self) -> dict:
        return {**self._describe, "threshold": self.conf.threshold}

    def __call__(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        if self.network is None:
            labels = read_label_image(self.sequence.label_path(name))
            return labels, np.isin(labels, self.dynamic_ids)
        return self.segment_image(self.image(name))

    def segment_image(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(trainId labels, undilated dynamic mask) of one image (onnx backend)."""
        labels, prob = self.network.segment(image)
        if prob is not None:
            return labels, prob >= float(self.conf.threshold)
        return labels, np.isin(labels, self.dynamic_ids)


def _spread(names: list[str], n: int) -> list[str]:
    """``n`` names evenly spread over the sequence (all of them if fewer)."""
    if n >= len(names):
        return list(names)
    return [names[int(i)] for i in np.linspace(0, len(names) - 1, n).round()]


def segment_sequence(conf, sequence: Sequence, names: list[str] | None = None,
                     segmenter: FrameSegmenter | None = None
                     ) -> Iterator[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Masks of a sequence in temporal order, in this process: yields (name, labels,
    undilated per-frame mask, final mask after temporal filtering and dilation)."""
    seg = segmenter or FrameSegmenter(conf, sequence)
    names = list(sequence.names if names is None else names)
    return finish_masks(seg.conf, sequence, ((n, *seg(n)) for n in names))


def make_labeller(conf, sequence: Sequence) -> tuple[Callable[[str], np.ndarray], dict]:
    """A function frame name -> trainId map for the configured backend, and its description."""
    seg = FrameSegmenter(conf, sequence)
    return (lambda name: seg(name)[0]), seg.describe()


def frame_files(conf, sequence: Sequence) -> list[Path]:
    """What each frame is labelled from: its label PNG (``labels``) or the segmentation
    camera's image (``onnx``)."""
    conf = load_conf(conf)
    if conf.backend == "onnx":
        return [sequence.seg_image_path(name) for name in sequence.names]
    if not sequence.has_labels:
        raise InputError(f"{sequence.labels_dir}: the dataset has no per-pixel labels; "
                         "use an ONNX network instead (-S segment=penet)")
    return [sequence.label_path(name) for name in sequence.names]


def read_frame(conf, path: str | Path) -> ImageFile:
    """The bytes of one of :func:`frame_files` (a task input: :mod:`drivesfm.executor`)."""
    return ImageFile.read(path, "label" if load_conf(conf).backend == "labels" else "image")


def prepare_network(conf, sequence: Sequence) -> onnx_model.PreparedGraph | None:
    """The onnx backend's graph, rewritten, calibrated on the sequence (``onnx.quantize:
    static``: ``onnx.calibration_frames`` frames spread over it) and quantised, in this
    process; None for the labels backend.

    Built once by the stage and handed to every worker (:class:`Labeller`): the workers run
    the same graph and skip calibration and quantisation, about 6 s of CPU each."""
    if load_conf(conf).backend != "onnx":
        return None
    return FrameSegmenter(conf, sequence).network.prepared()


class Labeller:
    """A frame's file (:func:`frame_files`) -> (trainId labels, undilated dynamic mask).

    The executor's worker state: ``labels`` decodes the dataset's label PNG; ``onnx``
    runs the network (:class:`FrameSegmenter`: threshold, quantisation) on the image,
    checked when the labeller is built, before any frame. ``source`` names the labels
    folder in :meth:`describe`; ``prepared``: the graph :func:`prepare_network` built;
    ``threads``: onnxruntime threads inside a worker (default: ``onnx.num_threads``).
    """

    def __init__(self, conf, source: str = "", prepared: onnx_model.PreparedGraph | None = None,
                 threads: int | None = None):
        self.conf = load_conf(conf)
        self.source = source
        self.dynamic_ids = train_ids_of(self.conf.classes)
        self.segmenter = None
        if self.conf.backend == "onnx":
            c = to_dict(self.conf)
            if threads is not None:
                c["onnx"] = {**c["onnx"], "num_threads": threads}
            self.segmenter = FrameSegmenter(c, None, prepared=prepared)

    def describe(self) -> dict:
        """The backend, for the masks' summary (the configured threads, not a worker's)."""
        if self.segmenter is None:
            return {"backend": "labels", "source": self.source, "threshold": None}
        configured = {**onnx_model.default_conf, **to_dict(self.conf.onnx)}["num_threads"]
        return {**self.segmenter.describe(), "num_threads": configured}

    def __call__(self, frame: ImageFile) -> tuple[np.ndarray, np.ndarray]:
        if self.segmenter is None:
            labels = frame.decode_labels()
            return labels, np.isin(labels, self.dynamic_ids)
        return self.segmenter.segment_image(frame.decode(grayscale=False))


def describe(labeller: Labeller) -> dict:
    return labeller.describe()


def label_frames(labeller: Labeller, frames: list[ImageFile]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Chunk function: each frame's (trainId labels, undilated dynamic mask)."""
    return [labeller(frame) for frame in frames]


def finish_masks(conf, sequence: Sequence, labelled: Iterable[tuple[str, np.ndarray, np.ndarray]]
                 ) -> Iterator[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """The temporal filter and the dilation over frames in order: from (name, labels, raw
    mask) yields (name, labels, raw mask, final mask)."""
    c = load_conf(conf)
    pending: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def frames():
        for name, labels, raw in labelled:
            pending[name] = (labels, raw)
            gray = None
            if int(c.temporal.window) > 0:
                gray = read_image(sequence.seg_image_path(name), grayscale=True)
                if gray.shape != raw.shape:
                    gray = cv2.resize(gray, raw.shape[::-1], interpolation=cv2.INTER_AREA)
            yield name, gray, raw

    for name, kept in temporal.filter_stream(c.temporal, frames()):
        labels, raw = pending.pop(name)
        yield name, labels, raw, dilate(kept, int(c.dilation))


def dynamic_mask(train_ids: np.ndarray, class_names=DEFAULT_DYNAMIC_CLASSES,
                 dilation: int = 0) -> np.ndarray:
    """Boolean mask of pixels whose trainId is a dynamic class, grown by ``dilation`` pixels."""
    mask = np.isin(train_ids, train_ids_of(class_names))
    return dilate(mask, dilation)


def dilate(mask: np.ndarray, pixels: int) -> np.ndarray:
    """Grow a boolean mask by ``pixels`` (disc structuring element); 0 leaves it unchanged."""
    if pixels < 0:
        raise ValueError(f"dilation must be >= 0 pixels, got {pixels}")
    if pixels == 0 or not mask.any():
        return mask.astype(bool)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pixels + 1, 2 * pixels + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0
