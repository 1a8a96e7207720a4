"""drivesfm: monocular SfM on driving sequences, with temporal matching and semantic masking.

Library code used by the thin DVC stage scripts in ``stages/``.
"""
__version__ = "0.1.0"

import os as _os


# numpy's runtime-dispatched AVX-512 loops (all it knows of; naming one the CPU lacks is harmless)
_NUMPY_AVX512 = ("AVX512F AVX512CD AVX512_KNL AVX512_KNM AVX512_SKX AVX512_CLX AVX512_CNL "
                 "AVX512_ICL AVX512_SPR")


def _pin_cpu_kernels() -> None:
    """One set of float kernels on every x86-64 CPU with AVX2 and FMA: Haswell's.

    Sums round differently per kernel, and the rounding moves results (docs/architecture.md,
    Determinism: Across machines):
    - OpenBLAS picks its kernel by CPU (Haswell on AVX2, SkylakeX on AVX-512, ...): numpy's
      OpenBLAS in the bundle adjustments, and the one pycolmap links statically in mapping,
      where on the default's exhaustive Baseline another kernel moved the ATE by 7 %. Pinned
      with ``OPENBLAS_CORETYPE=Haswell``.
    - numpy dispatches its own loops (``einsum``, reductions, ``exp``) to AVX-512 where the
      CPU has it: on an AVX-512 EPYC the keypoint adjustment wrote other last bits than on an
      AVX2 one, and the default's ``+temporal`` mapped to 0.1552 m instead of 0.1370 m. Pinned
      by turning numpy's AVX-512 loops off (``NPY_DISABLE_CPU_FEATURES``), which leaves its
      AVX2 loops, the ones every such CPU runs.
    Both libraries read the choice when they load, so this runs on the package's import, before
    any stage imports numpy or pycolmap (``stages/__init__.py`` imports the package first); the
    pool's worker processes inherit it. A choice the user sets in ``OPENBLAS_CORETYPE`` or
    ``NPY_DISABLE_CPU_FEATURES`` / ``NPY_ENABLE_CPU_FEATURES`` is kept.
    """
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((ln.split(":", 1)[1].split() for ln in f if ln.startswith("flags")), [])
    except OSError:
        return
    if not ("avx2" in flags and "fma" in flags):
        return
    _os.environ.setdefault("OPENBLAS_CORETYPE", "Haswell")
    if not {"NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES"} & set(_os.environ):
        _os.environ["NPY_DISABLE_CPU_FEATURES"] = _NUMPY_AVX512


_pin_cpu_kernels()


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
