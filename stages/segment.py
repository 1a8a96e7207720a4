"""Stage ``segment``: per-frame dynamic-object masks into ``data/masks``.

Writes ``<name>.png`` (0/255 mask), ``labels/<name>.png`` (trainIds) and
``summary.json`` (backend, threshold, masked fraction per frame before and after the
temporal filter and dilation). The network (onnx backend) is the file ``data/segment_model.json``
records (stage ``segment_model``): found again in the path or the model cache and checked
against the recorded sha256. When that record says no network runs (no
variant uses the masks, ``segment.network: needed``), every mask is empty and every
label void (255), and the summary says why: no model and no network are needed, and
``refine_bundle``/``road`` find no road pixels. Params: ``segment`` (all but
``segment.moving``; and ``executor``, undeclared: where the frames are labelled changes
no result).
"""
import numpy as np

from drivesfm import artifacts, executor, segmentation
from drivesfm.cityscapes import VOID
from drivesfm.config import to_dict
from drivesfm.io import InputError, atomic_path, read_image, read_json, write_png
from drivesfm.segmentation import model_source
from drivesfm.sequence import Sequence
from drivesfm.stage import run


def main(params, args):
    conf = segmentation.load_conf(params.segment)
    sequence = Sequence.load(artifacts.SEQUENCE, with_poses=False)
    if conf.backend == "onnx":
        record = read_json(model_source.RECORD)
        if record.get("backend") != "onnx":
            raise InputError(f"{model_source.RECORD}: made for backend {record.get('backend')!r}, "
                             "params say 'onnx'; run the segment_model stage first")
        if not record["network"]:
            return write_without_network(conf, sequence, record["reason"])
        found = model_source.resolve(conf.onnx)  # the cache (a download only if it was emptied)
        if found.sha256 != record["sha256"]:
            raise InputError(f"{found.path}: sha256 {found.sha256} is not the {record['sha256']} that "
                             f"{model_source.RECORD} records; run the segment_model stage again")
        conf = segmentation.load_conf({**to_dict(conf), "onnx": {
            **to_dict(conf.onnx), "path": str(found.path), "sha256": found.sha256, "source": None}})
    files = segmentation.frame_files(conf, sequence)
    with atomic_path(artifacts.MASKS, is_dir=True) as tmp, executor.start(params.executor) as ex:
        (tmp / "labels").mkdir()
        labeller = executor.Setup(segmentation.Labeller, to_dict(conf), str(sequence.labels_dir),
                                  segmentation.prepare_network(conf, sequence))
        backend = ex.call(segmentation.describe, labeller)  # checks the model before any frame
        if conf.backend == "onnx":  # the record's origin, not this machine's cache path
            backend.update(path=found.origin.get("url") or found.origin.get("path"),
                           source=to_dict(params.segment.onnx).get("source"))
        labelled = ex.imap(segmentation.label_frames,
                           executor.lazy(lambda path: segmentation.read_frame(conf, path), files),
                           labeller, desc="segment", unit="frame")
        fractions, raw_fractions = {}, {}
        masks = segmentation.finish_masks(
            conf, sequence, ((name, *frame) for name, frame in zip(sequence.names, labelled)))
        for name, labels, raw, mask in masks:
            artifacts.write_mask(tmp / name, mask)
            write_png(tmp / "labels" / name, labels)
            fractions[name] = float(mask.mean())
            raw_fractions[name] = float(raw.mean())
        artifacts.write_summary(tmp, {
            "backend": backend, "classes": list(conf.classes), "dilation": conf.dilation,
            "threshold": conf.threshold, "temporal": to_dict(conf.temporal),
            "masked_fraction": fractions,
            "masked_fraction_mean": float(np.mean(list(fractions.values()))),
            "dynamic_fraction_raw_mean": float(np.mean(list(raw_fractions.values()))),
        })


def write_without_network(conf, sequence: Sequence, reason: str) -> None:
    """Empty masks and void labels at each frame's size, and a summary that says why."""
    with atomic_path(artifacts.MASKS, is_dir=True) as tmp:
        (tmp / "labels").mkdir()
        for name in sequence.names:
            h, w = read_image(sequence.image_path(name)).shape[:2]
            artifacts.write_mask(tmp / name, np.zeros((h, w), bool))
            write_png(tmp / "labels" / name, np.full((h, w), VOID, np.uint8))
        artifacts.write_summary(tmp, {
            "backend": {"backend": "none", "reason": reason}, "classes": list(conf.classes),
            "dilation": conf.dilation, "threshold": conf.threshold, "temporal": to_dict(conf.temporal),
            "masked_fraction": {name: 0.0 for name in sequence.names},
            "masked_fraction_mean": 0.0, "dynamic_fraction_raw_mean": 0.0,
        })


if __name__ == "__main__":
    run(main, "segment")
