"""Stage ``segment_model``: which network the ``segment`` stage runs, fetched and recorded.

Writes ``data/segment_model.json``, which ``segment`` depends on, with the sha256 of the ONNX file to load (``segment.onnx.path``, or the
source's converted file in the user cache, downloaded and converted here on first use:
:mod:`drivesfm.segmentation.model_source`). The record holds no cache location and not
which variants use the masks, so the same model gives the same record on every machine
and for every change of a variant, and a changed model (a new conversion) re-runs
``segment`` alone (``dvc repro -f segment_model`` re-checks a cache edited by hand). When no variant uses the masks (``segment.network: needed``) nothing is fetched
and the record says that no network runs. A local ``segment.onnx.path`` is an input
(``input@segment_model``, :mod:`drivesfm.inputs`): replaced in place, it re-runs this.
Params: ``segment.backend``, ``segment.network``, ``segment.onnx``, ``variants`` (their keypoints).
"""
import logging

from drivesfm import inputs, segmentation
from drivesfm.config import to_dict
from drivesfm.io import write_json
from drivesfm.segmentation import model_source
from drivesfm.stage import run

log = logging.getLogger("drivesfm")


def main(params, args):
    conf = segmentation.load_conf(params.segment)
    inputs.check_current(params, model_source.local_input(conf, to_dict(params.variants)))
    needed, reason = segmentation.network_needed(conf, to_dict(params.variants))
    log.info("segment_model: %s", reason)
    # which variants need it is not recorded: that changes no mask
    record = {"backend": conf.backend, "network": needed}
    if needed:
        resolved = model_source.resolve(conf.onnx)
        record.update(sha256=resolved.sha256, origin=resolved.origin)
    elif conf.backend == "onnx":
        record["reason"] = reason
    write_json(model_source.RECORD, record)


if __name__ == "__main__":
    run(main, "segment_model")
