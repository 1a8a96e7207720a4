"""Stage ``download``: materialise the configured dataset into ``data/sequence``.

For ``synthetic`` the sequence is generated (frames rendered on the ``executor``); real
datasets are read from ``dataset.root`` (or fetched, when their config says so). Every
dataset's frames, camera and poses are checked before the output is in place.
The local files read are the ``input@<name>`` stages' manifests in ``data/inputs``
(:mod:`drivesfm.inputs`), a dependency, so a source edited in place re-runs this.
Params: ``dataset`` (and ``executor``, undeclared: where frames are rendered changes
no pixel).
"""
from drivesfm import artifacts, datasets, executor, inputs, timing
from drivesfm.io import atomic_path
from drivesfm.stage import run


def main(params, args):
    inputs.check_current(params, datasets.sources(params.dataset))
    with atomic_path(artifacts.SEQUENCE, is_dir=True) as tmp, executor.start(params.executor) as ex:
        summary, times = timing.split(datasets.materialize(params.dataset, tmp, ex=ex))
        artifacts.write_summary(tmp, summary)
    return times


if __name__ == "__main__":
    run(main, "download")
