"""The variants of the ablation (``params.variants``): a label, a pairing and a keypoint set.

Each entry of ``params.variants`` runs the per-variant stages (``pair@<name>``,
``match@<name>``, ...). :func:`method_stages` lists every stage whose wall time
counts towards a variant's time in the report: what it needs to go from the
images to its final model, shared stages included, data preparation (``download``)
not, nor what works on the final model afterwards (``road``, ``evaluate``).
"""
from __future__ import annotations

import re
from typing import Any

from omegaconf import DictConfig, OmegaConf

from . import pairs
from .config import ConfigError, choice, merge, string, to_dict

default_conf: dict[str, Any] = {
    "label": "variant",         # the name in tables and plots
    "pairs": pairs.default_conf,
    # all (features/all) | static (every dynamic-class keypoint dropped: policy all)
    # | moving (only those that move dropped: policy moving, stage moving_keypoints)
    "keypoints": "all",
}
rules = {
    "label": string(),
    "pairs": pairs.rules,
    "keypoints": choice("all", "static", "moving"),
}

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


def load_conf(conf: Any, where: str = "variants") -> DictConfig:
    """All variants, each checked; at least one, with names usable as file names."""
    conf = to_dict(conf) if isinstance(conf, DictConfig) else conf
    if isinstance(conf, dict) and not conf:
        raise ConfigError(f"{where}: no variant left; at least one is needed (each `~{where}.<name>` "
                          "removes one)")
    if not isinstance(conf, dict):
        raise ConfigError(f"{where}: expected a mapping of variant names to variants, got {conf!r}")
    out = {}
    for name, variant in conf.items():
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise ConfigError(f"{where}: variant name {name!r} must be letters, digits, _ . - "
                              "(it names stages and folders)")
        merged = merge(default_conf, variant, where=f"{where}.{name}", rules=rules)
        pairs.load_conf(merged.pairs, where=f"{where}.{name}.pairs")
        out[name] = to_dict(merged)
    return OmegaConf.create(out)


def keypoint_sets(variants: Any) -> list[str]:
    """The keypoint sets the variants use, sorted (params.yaml's computed ``keypoint_sets``)."""
    tree = to_dict(variants) if isinstance(variants, DictConfig) else dict(variants or {})
    return sorted({(v or {}).get("keypoints", default_conf["keypoints"]) for v in tree.values()})


def method_stages(name: str, variant) -> list[str]:
    """The stages whose wall time is the variant's time (shared ones included)."""
    masking = {"all": [], "static": ["segment", "mask_keypoints"], "moving": ["segment", "moving_keypoints"]}
    shared = ["extract"] + masking[variant["keypoints"]]
    own = [f"{stage}@{name}" for stage in ("pair", "match", "refine_keypoints", "map", "refine_bundle")]
    return shared + own
