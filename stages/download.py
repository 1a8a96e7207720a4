"""Stage ``download``: materialise the configured dataset into ``data/sequence``.

For ``synthetic`` the sequence is generated; real datasets are read from
``dataset.root`` (or fetched, when their config says so). Params: ``dataset``.
"""
from pathlib import Path

from drivesfm import datasets
from drivesfm.io import atomic_path, write_json
from drivesfm.stage import run, timed

OUT = Path("data/sequence")


def main(params, args):
    with atomic_path(OUT, is_dir=True) as tmp:
        with timed() as t:
            summary = datasets.materialize(params.dataset, tmp)
        write_json(tmp / "summary.json", {**summary, "wall_time_s": t["wall_time_s"]})


if __name__ == "__main__":
    run(main)
