"""drivesfm: monocular SfM on driving sequences, with temporal matching and semantic masking.

Library code used by the thin DVC stage scripts in ``stages/``.
"""
__version__ = "0.1.0"

import os as _os


def _pin_blas_kernel() -> None:
    """One OpenBLAS kernel on every x86-64 CPU with AVX2 and FMA: ``Haswell``.

    OpenBLAS picks its kernel by CPU (Haswell on AVX2, SkylakeX on AVX-512, ...), and the
    kernels round sums differently: numpy's OpenBLAS in the bundle adjustments, and the one
    pycolmap links statically in mapping, where on the default's exhaustive Baseline another
    kernel moved the ATE by 7 % (docs/architecture.md, Determinism). OpenBLAS reads the
    choice when it loads, so this runs on the package's import, before any stage imports numpy
    or pycolmap (``stages/__init__.py`` imports the package first). A kernel the user sets in
    ``OPENBLAS_CORETYPE`` is kept.
    """
    if "OPENBLAS_CORETYPE" in _os.environ:
        return
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln.split(":", 1)[1].split() for ln in f if ln.startswith("flags")), [])
    except OSError:
        return
    if "avx2" in flags and "fma" in flags:
        _os.environ["OPENBLAS_CORETYPE"] = "Haswell"


_pin_blas_kernel()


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
