"""Stage ``pair@<variant>``: the image pairs to match -> ``pairs/<variant>/pairs.txt``.

Params: ``variants.<variant>.pairs`` (method, and the window k from ``temporal.k``).
"""
from pathlib import Path

from drivesfm import pairs
from drivesfm.io import atomic_path, write_json
from drivesfm.sequence import Sequence
from drivesfm.stage import run, stage_times, timed, variant_arg


def main(params, args):
    name, variant = variant_arg(params, args)
    sequence = Sequence.load("data/sequence")
    with atomic_path(Path("pairs") / name, is_dir=True) as tmp:
        with timed() as t:
            pair_list = pairs.make_pairs(sequence.names, variant.pairs)
            pairs.write_pairs(tmp / "pairs.txt", pair_list)
        write_json(tmp / "summary.json", {
            "num_pairs": len(pair_list), "wall_time_s": t["wall_time_s"],
            "stage_times": stage_times(pair=t["wall_time_s"]),
        })


if __name__ == "__main__":
    run(main)
