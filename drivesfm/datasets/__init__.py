"""Dataset readers and generators, each materialising into the layout of :mod:`drivesfm.sequence`.

Each dataset module has a ``default_conf`` (with ``rules``, and optionally
``check_conf(conf, where)`` for checks across keys) and ``materialize(conf, out_dir,
ex=None) -> dict`` (the dict is stored as the sequence's ``summary.json``; keys ending in
``time_s`` go to the stage's timing file instead; ``ex``, a running
:class:`drivesfm.executor.Executor` or None, is where per-frame work may run). ``conf.name`` picks the module.
Whatever the dataset, the materialised sequence is checked
(:func:`drivesfm.sequence.check_sequence`) before ``download`` puts it in place.
A dataset that reads local files also has ``sources(conf) -> {name: path}`` (the files
and folders it reads, tracked as DVC deps: :mod:`drivesfm.inputs`) and may have
``selected_files(conf, name)``: the files of a source folder the selection reads.
"""
from __future__ import annotations

import importlib
from pathlib import Path

from omegaconf import DictConfig

from ..config import ConfigError, merge, to_dict
from ..sequence import check_sequence

#: dataset name -> module implementing it.
DATASETS = {
    "synthetic": "drivesfm.datasets.synthetic",
    "kitti_odometry": "drivesfm.datasets.kitti_odometry",
    "kitti360": "drivesfm.datasets.kitti360",
    "video": "drivesfm.datasets.video",
    "images": "drivesfm.datasets.images",
}


def dataset_module(name: str):
    if name not in DATASETS:
        raise ConfigError(f"dataset.name: unknown dataset {name!r}; choose one of {sorted(DATASETS)}")
    return importlib.import_module(DATASETS[name])


def load_conf(conf, where: str = "dataset") -> DictConfig:
    """The dataset config merged with its module's defaults and checked."""
    name = conf.get("name") if hasattr(conf, "get") else None
    if name not in DATASETS:
        raise ConfigError(f"{where}.name: unknown dataset {name!r}; choose one of {sorted(DATASETS)}")
    module = dataset_module(name)
    c = merge(module.default_conf, conf, where=where, rules=getattr(module, "rules", None))
    if hasattr(module, "check_conf"):
        module.check_conf(c, where)
    return c


def describe(conf) -> str:
    """Which frames of which sequence a dataset config selects, e.g. ``kitti_odometry 06, frames 0-50``.

    Runs that share this are comparable; the sweep groups by it. Missing keys take
    the dataset's defaults.
    """
    name = conf.get("name")
    if name not in DATASETS:
        return str(name)
    module = dataset_module(name)
    c = {**module.default_conf, **to_dict(conf)} if isinstance(conf, DictConfig) else {
        **module.default_conf, **conf}
    return module.describe(c)


def sources(conf: DictConfig) -> dict[str, str]:
    """Name -> existing local file or folder that the dataset reads (``{}`` when it reads none)."""
    conf = load_conf(conf)
    module = dataset_module(conf.name)
    found = module.sources(conf) if hasattr(module, "sources") else {}
    return {name: str(path) for name, path in found.items() if path is not None and Path(path).exists()}


def selected_files(conf: DictConfig, name: str) -> list[str] | None:
    """The files (relative) of source folder ``name`` that the selection reads; None: all of them."""
    conf = load_conf(conf)
    module = dataset_module(conf.name)
    return module.selected_files(conf, name) if hasattr(module, "selected_files") else None


def materialize(conf: DictConfig, out_dir: Path, ex=None) -> dict:
    """Write the selected dataset into ``out_dir`` (an empty temporary directory), checked.

    ``ex``: an executor for the per-frame work (rendering the synthetic frames); None: here.
    """
    conf = load_conf(conf)
    summary = dataset_module(conf.name).materialize(conf, Path(out_dir), ex=ex)
    check_sequence(out_dir)
    return {"dataset": conf.name, "config": to_dict(conf), **summary}
