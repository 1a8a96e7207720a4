"""Stage ``input@<name>``: the manifest of one local input (see :mod:`drivesfm.inputs`).

DVC depends on the input's path itself (``inputs.<name>``), so an edit in place is a
changed dependency; this writes ``data/inputs/<name>.json`` with the SHA-256 of each
file of it that the selection reads, which ``download`` or ``segment_model`` depend on.
Params: ``inputs.<name>`` and ``dataset`` (which files of a folder are read).
"""
from drivesfm import datasets, inputs
from drivesfm.io import write_json
from drivesfm.stage import run


def main(params, args):
    if len(args) != 1:
        raise SystemExit("usage: python -m stages.input <name of an entry of params.yaml's inputs>")
    selected = datasets.selected_files(params.dataset, args[0])
    write_json(inputs.MANIFESTS / f"{args[0]}.json", inputs.manifest(params, args[0], selected))


if __name__ == "__main__":
    run(main, "input")
