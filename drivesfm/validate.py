"""One validated config at the door: the whole ``params.yaml`` is checked before a stage works.

:func:`validate_params` merges every group of the parameters with its owner's
``default_conf`` and ``rules`` (:func:`drivesfm.config.merge`): unknown keys, wrong
types, values out of range or not among the choices are a :class:`ConfigError`
that names the key as it is typed on the command line (``temporal.k``,
``refine.KA.bogus``, ``dataset.num_frames``) and the value. Every stage calls it
first (:func:`drivesfm.stage.run`), and so does ``make params``; a bad ``-S`` of
``dvc exp run`` therefore fails before any stage has done work.

The registry below maps each top-level key to the module that owns it; a new
group is one line here, a new key one line beside its group's defaults.
"""
from __future__ import annotations

import importlib
from typing import Any

from omegaconf import DictConfig, OmegaConf

from .config import ConfigError, integer, merge, number, optional, to_dict

#: Top-level group -> module with its ``default_conf`` (and ``rules``, or ``load_conf``).
GROUPS = {
    "dataset": "drivesfm.datasets",
    "segment": "drivesfm.segmentation",
    "features": "drivesfm.features",
    "matching": "drivesfm.matching",
    "mapper": "drivesfm.mapping",
    "refine": "drivesfm.refinement",
    "road": "drivesfm.road",
    "variants": "drivesfm.variants",
    "evaluation": "drivesfm.evaluation",
    "report": "drivesfm.report",
    "view": "drivesfm.view",
    "executor": "drivesfm.executor",
}

#: The root config's own keys (``conf/config.yaml``), checked before the groups.
default_conf: dict[str, Any] = {
    "seed": 0,             # RANSAC and mapping
    # the window every windowed variant reads (drivesfm.pairs: k, and the adaptive max_k)
    "temporal": {"k": 5, "max_k": 10, "weak_fraction": 0.25},
}
rules = {
    "seed": integer(min=0),
    "temporal": {"k": integer(min=1), "max_k": optional(integer(min=1)), "weak_fraction": number(min=0, max=1)},
}


def load_group(module_name: str, conf: Any, where: str) -> DictConfig:
    """One group's config merged and checked by the module that owns it."""
    module = importlib.import_module(module_name)
    if hasattr(module, "load_conf"):
        return module.load_conf(conf, where=where)
    return merge(module.default_conf, conf, where=where, rules=getattr(module, "rules", None))


def validate_params(params: DictConfig | dict) -> DictConfig:
    """The whole parameter tree, every group checked; returns it merged and normalised."""
    tree = to_dict(params) if isinstance(params, DictConfig) else dict(params or {})
    known = set(default_conf) | set(GROUPS)
    unknown = sorted(str(k) for k in tree if k not in known)
    if unknown:
        raise ConfigError(f"unknown top-level key(s) {unknown} (known: {', '.join(sorted(known))})")
    missing = [k for k in GROUPS if k not in tree]
    if missing:
        raise ConfigError(f"params.yaml has no {', '.join(missing)} section: recompose it "
                          "with `make params`")
    out = to_dict(merge(default_conf, {k: tree[k] for k in default_conf if k in tree},
                        where="", rules=rules))
    for key, module_name in GROUPS.items():
        out[key] = to_dict(load_group(module_name, tree[key], key))
    return OmegaConf.create(out)
