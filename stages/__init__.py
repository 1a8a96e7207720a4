"""The DVC stage scripts (``python -m stages.<name>``).

The package is imported first, so the BLAS kernel and numpy's SIMD loops are pinned before a
stage loads numpy or pycolmap (:func:`drivesfm._pin_cpu_kernels`).
"""
import drivesfm  # noqa: F401
