"""Dataset readers and generators, each materialising into the layout of :mod:`drivesfm.sequence`.

Each dataset module has a ``default_conf`` and ``materialize(conf, out_dir) -> dict``
(the dict is stored as the sequence's ``summary.json``). ``conf.name`` picks the module.
"""
from __future__ import annotations

import importlib
from pathlib import Path

from omegaconf import DictConfig

from ..config import ConfigError, merge, to_dict

#: dataset name -> module implementing it.
DATASETS = {
    "synthetic": "drivesfm.datasets.synthetic",
    "kitti_odometry": "drivesfm.datasets.kitti_odometry",
    "kitti360": "drivesfm.datasets.kitti360",
}


def dataset_module(name: str):
    if name not in DATASETS:
        raise ConfigError(f"dataset.name: unknown dataset {name!r}; choose one of {sorted(DATASETS)}")
    return importlib.import_module(DATASETS[name])


def materialize(conf: DictConfig, out_dir: Path) -> dict:
    """Write the selected dataset into ``out_dir`` (an empty temporary directory)."""
    module = dataset_module(conf.name)
    conf = merge(module.default_conf, conf, where="dataset")
    summary = module.materialize(conf, Path(out_dir))
    return {"dataset": conf.name, "config": to_dict(conf), **summary}
