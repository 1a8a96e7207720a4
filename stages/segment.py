"""Stage ``segment``: per-frame dynamic-object masks into ``data/masks``.

Writes ``<name>.png`` (0/255 mask), ``labels/<name>.png`` (trainIds) and
``summary.json`` (backend, masked fraction per frame). Params: ``segment``.
"""
from pathlib import Path

import numpy as np

from drivesfm.io import atomic_path, write_json, write_png
from drivesfm.segmentation import frame_mask, make_labeller, merge, default_conf
from drivesfm.sequence import Sequence
from drivesfm.stage import progress, run, stage_times, timed

OUT = Path("data/masks")


def main(params, args):
    conf = merge(default_conf, params.segment, where="segment")
    sequence = Sequence.load("data/sequence")
    with atomic_path(OUT, is_dir=True) as tmp:
        (tmp / "labels").mkdir()
        with timed() as t:
            labeller, backend = make_labeller(conf, sequence)
            fractions = {}
            for name in progress(sequence.names, desc="segment", unit="frame"):
                labels, mask = frame_mask(labeller, name, conf)
                write_png(tmp / name, mask.astype(np.uint8) * 255)
                write_png(tmp / "labels" / name, labels)
                fractions[name] = float(mask.mean())
        write_json(tmp / "summary.json", {
            "backend": backend, "classes": list(conf.classes), "dilation": conf.dilation,
            "masked_fraction": fractions,
            "masked_fraction_mean": float(np.mean(list(fractions.values()))),
            "wall_time_s": t["wall_time_s"],
            "stage_times": stage_times(segment=t["wall_time_s"]),
        })


if __name__ == "__main__":
    run(main)
