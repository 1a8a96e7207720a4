"""drivesfm: monocular SfM on driving sequences, with temporal matching and semantic masking.

Library code used by the thin DVC stage scripts in ``stages/``.
"""
__version__ = "0.1.0"


def _register_resolvers() -> None:
    """``conf/config.yaml``'s ``${drivesfm.inputs:}`` and ``${drivesfm.keypoint_sets:}``, resolvable wherever conf/ is composed:
    ``make params`` imports the package, ``dvc exp run`` through conf/plugins (Hydra's plugin
    scan). The work is imported only when the resolver runs."""
    from omegaconf import OmegaConf

    def inputs(*, _root_):
        from .composition import compose
        return compose(_root_=_root_)

    def keypoint_sets(*, _root_):
        from .composition import keypoint_sets as sets
        return sets(_root_=_root_)

    for name, resolver in (("drivesfm.inputs", inputs), ("drivesfm.keypoint_sets", keypoint_sets)):
        if not OmegaConf.has_resolver(name):
            OmegaConf.register_new_resolver(name, resolver)


_register_resolvers()
