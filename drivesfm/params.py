"""The parameters file: ``params.yaml`` read, checked at the door and written from ``conf/``.

:func:`validate_params` merges every group of the parameters with its owner's
``default_conf`` and ``rules`` (:func:`drivesfm.config.merge`): unknown keys, wrong
types, values out of range or not among the choices are a :class:`ConfigError`
that names the key as it is typed on the command line (``temporal.k``,
``refine.KA.bogus``, ``dataset.num_frames``) and the value. Every stage calls it
first (:func:`drivesfm.stage.run`), and so does ``make params``
(``python -m drivesfm.params``); a bad ``-S`` of ``dvc exp run`` therefore fails
before any stage has done work.

The registry below maps each top-level key to the module that owns it; a new
group is one line here, a new key one line beside its group's defaults. The owners
are imported by name when a params file is checked: :mod:`drivesfm.config` (the
merging rules every owner uses) imports nothing of the package, so no owner's
import comes back here.
"""
from __future__ import annotations

import importlib
import os
import re
import sys
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from .config import ConfigError, choice, compose_yaml, integer, list_of, merge, number, optional, to_dict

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
    "inputs": "drivesfm.inputs",   # computed by conf/'s resolver: the local files read
}

#: The root config's own keys (``conf/config.yaml``), checked before the groups.
default_conf: dict[str, Any] = {
    "seed": 0,             # RANSAC and mapping
    # the window every windowed variant reads (drivesfm.pairs: k, and the adaptive max_k)
    "temporal": {"k": 5, "max_k": 10, "weak_fraction": 0.25},
    # computed when conf/ is composed (drivesfm.composition): the variants' keypoint sets
    "keypoint_sets": ["all"],
}
rules = {
    "seed": integer(min=0),
    "temporal": {"k": integer(min=1), "max_k": optional(integer(min=1)), "weak_fraction": number(min=0, max=1)},
    "keypoint_sets": list_of(choice("all", "static", "moving")),
}


def params_path() -> Path:
    """The parameters file the stages read: ``params.yaml``, or ``$DRIVESFM_PARAMS`` if set."""
    return Path(os.environ.get("DRIVESFM_PARAMS", "params.yaml"))


def load_params(path: str | Path | None = None) -> DictConfig:
    """Read the DVC parameters file that the stages are driven by (default :func:`params_path`)."""
    path = Path(path) if path is not None else params_path()
    if not path.is_file():
        raise ConfigError(f"{path}: parameters file not found (run from the repository root)")
    return OmegaConf.load(path)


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


def hydra_message(err: Exception) -> str:
    """Hydra's error as one line, without its search-path listing; unknown groups and keys say what exists."""
    text = str(err).strip()
    first = text.splitlines()[0] if text else type(err).__name__
    if "Could not override" in first or "Key '" in text and "is not in struct mode" in text:
        key = re.search(r"override '([^']+)'", first)
        return (f"{key.group(1) if key else first}: no such key in conf/ (check the spelling; "
                "`python -m drivesfm.params --help` lists the groups)")
    missing = re.search(r"Could not find '([^'/]+)/([^']+)'", first)
    if missing:
        group, choice = missing.groups()
        folder = Path("conf") / group
        options = sorted(p.stem for p in folder.glob("*.yaml")) if folder.is_dir() else []
        return f"{group}={choice}: no such preset in conf/{group}/" + (
            f"; choose one of {', '.join(options)}" if options else "")
    return first


USAGE = ("usage: python -m drivesfm.params [OVERRIDE ...]\n\n"
         "Writes params.yaml from conf/ (Hydra compose, as `dvc exp run` does), validated first.\n"
         "OVERRIDE: a group choice (dataset=kitti_odometry, mapper=global), a value "
         "(temporal.k=3, dataset.root=/data/kitti) or a removal (~variants.baseline).\n")


def main(argv: list[str] | None = None) -> None:
    """``python -m drivesfm.params [overrides...]`` (``make params``): write params.yaml from conf/
    as ``dvc exp run`` does. The composed config is validated first; an invalid one is reported in
    one line and params.yaml is left as it was."""
    args = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help") for a in args):
        print(USAGE + "Groups: " + ", ".join(sorted(p.name for p in Path("conf").iterdir() if p.is_dir())))
        return
    try:
        text = compose_yaml(args)
    except Exception as err:  # Hydra's composition and override-grammar errors
        sys.exit(f"error: {hydra_message(err)} (params.yaml not written)")
    try:
        validate_params(OmegaConf.create(text))
    except ConfigError as err:
        sys.exit(f"error: {err} (params.yaml not written)")
    Path("params.yaml").write_text(text)
    print("params.yaml written from conf/" + (f" with {args}" if args else ""))


if __name__ == "__main__":
    main()
