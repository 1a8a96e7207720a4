"""drivesfm: monocular SfM on driving sequences, with temporal matching and semantic masking.

Library code used by the thin DVC stage scripts in ``stages/``.
"""
__version__ = "0.1.0"


def _register_resolvers() -> None:
    """``conf/config.yaml``'s ``${drivesfm.inputs:}``, resolvable wherever conf/ is composed:
    ``make params`` imports the package, ``dvc exp run`` through conf/plugins (Hydra's plugin
    scan). The work is imported only when the resolver runs."""
    from omegaconf import OmegaConf

    def inputs(*, _root_):
        from .composition import compose
        return compose(_root_=_root_)

    if not OmegaConf.has_resolver("drivesfm.inputs"):
        OmegaConf.register_new_resolver("drivesfm.inputs", inputs)


_register_resolvers()
