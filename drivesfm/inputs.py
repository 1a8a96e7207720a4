"""The files outside the repository that a run reads, tracked as DVC dependencies.

DVC sees only the paths ``dvc.yaml`` names, and the dataset's frames, poses and
calibration, or a local segmentation model, live wherever the user keeps them. So
composing ``conf/`` (``make params``, or ``dvc exp run -S``, both through Hydra)
fills params.yaml's ``inputs`` with ``name: path`` for each of them, computed here
from the validated config (the resolver ``${drivesfm.inputs:}`` of ``conf/config.yaml``,
:mod:`drivesfm.composition`).
The ``input@<name>`` stages depend on those paths, so an image edited in place or a
replaced model file is a changed dependency that ``dvc status`` reports, and each
writes ``data/inputs/<name>.json``: the SHA-256 of every file of the path that the
selection reads. ``download`` and ``segment_model`` depend on ``data/inputs``, so a
change re-runs exactly what reads it, and an edit of a frame outside the selection
re-runs ``input@frames`` alone (its manifest is unchanged).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from .config import ConfigError, to_dict
from .io import sha256_of

#: params.yaml's key.
KEY = "inputs"
#: One manifest per input; a tracked README keeps the folder when there is none.
MANIFESTS = Path("data/inputs")


def load_conf(conf: Any, where: str = KEY) -> DictConfig:
    """``inputs`` as params.yaml holds it: input names to paths (see the module doc)."""
    tree = to_dict(conf) if isinstance(conf, DictConfig) else conf
    if tree is None:
        tree = {}
    if not isinstance(tree, dict) or not all(
            isinstance(k, str) and isinstance(v, str) and v for k, v in tree.items()):
        raise ConfigError(f"{where}: expected a mapping of input names to paths, got {tree!r} "
                          "(it is computed: recompose params.yaml with `make params`)")
    return OmegaConf.create(tree)


def check_current(params: DictConfig, want: dict[str, str]) -> None:
    """``params.inputs`` must hold the entries ``want`` that a stage finds it reads: a hand edit
    of ``dataset`` without recomposing would leave DVC tracking the old files."""
    have = to_dict(params.get(KEY) or {})
    # a path that does not exist is no input (composition leaves it out): its reader names it
    stale = {n: p for n, p in want.items() if have.get(n) != p and Path(p).exists()}
    if stale:
        raise ConfigError(f"params.yaml: {KEY} {have} are not the files the config reads "
                          f"(differ: {stale}): recompose it with `make params` "
                          "(or pass changes as `dvc exp run -S`)")


def manifest(params: DictConfig, name: str, selected: list[str] | None) -> dict:
    """``{"path", "files": {relative name: sha256}}`` of input ``name``: the file, or the
    ``selected`` files of the folder (None: all of them; null for a selected file that is
    absent: the stage that reads it says whether that is an error)."""
    if name not in params[KEY]:
        raise ConfigError(f"{KEY}.{name}: no such input (have {sorted(params[KEY])})")
    root = Path(params[KEY][name])
    if root.is_file():
        return {"path": str(root), "files": {root.name: sha256_of(root)}}
    if selected is None:
        selected = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    files = {rel: sha256_of(root / rel) if (root / rel).is_file() else None for rel in selected}
    return {"path": str(root), "files": files}
