"""What composing ``conf/`` adds to params.yaml: the checked config's local inputs and the
keypoint sets the variants use.

``conf/config.yaml`` has ``inputs: ${drivesfm.inputs:}``; this resolver (registered by the
package's ``__init__``, and for ``dvc exp run`` by ``conf/plugins``) validates the whole
composed config first, so a bad ``-S`` value makes ``dvc exp run`` fail before it rewrites
params.yaml or runs any stage, and then lists the files the run reads
(:mod:`drivesfm.inputs`): the dataset's and a local segmentation model.
"""
from __future__ import annotations

from pathlib import Path

from omegaconf import DictConfig, ListConfig, OmegaConf

from .config import to_dict
from .inputs import KEY

RESOLVER = "drivesfm.inputs"
KEYPOINT_SETS_RESOLVER = "drivesfm.keypoint_sets"
#: params.yaml's keys that these resolvers compute (left out of the check: computed from it).
COMPUTED = (KEY, "keypoint_sets")


def sources(params: DictConfig) -> dict[str, str]:
    """Name -> existing local path of each input the validated ``params`` read. A path that
    does not exist is left out: the stage that reads it names it."""
    from . import datasets
    from .segmentation import model_source

    found = {**datasets.sources(params.dataset),
             **model_source.local_input(params.segment, to_dict(params.variants))}
    return {name: path for name, path in found.items() if Path(path).exists()}


def compose(*, _root_: DictConfig) -> DictConfig:
    """The resolver: validate the composed config (without the computed keys), then its sources."""
    from .params import validate_params

    tree = OmegaConf.to_container(_root_, resolve=False)
    for computed in COMPUTED:
        tree.pop(computed, None)
    checked = OmegaConf.create(OmegaConf.to_container(OmegaConf.create(tree), resolve=True))
    return OmegaConf.create(sources(validate_params({**to_dict(checked), KEY: {}})))


def keypoint_sets(*, _root_: DictConfig) -> ListConfig:
    """The resolver ``${drivesfm.keypoint_sets:}``: the distinct ``keypoints`` of the variants
    (``all``, ``static``, ``moving``), so that a stage that makes one set can declare this
    instead of every variant's params (``temporal.k`` is among them)."""
    from .variants import keypoint_sets as used

    variants = OmegaConf.to_container(_root_.variants, resolve=True) if "variants" in _root_ else {}
    return OmegaConf.create(used(variants))
