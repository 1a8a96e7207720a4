"""The DVC stage scripts (``python -m stages.<name>``).

The package is imported first, so the BLAS kernel is pinned before a stage loads numpy or
pycolmap (:func:`drivesfm._pin_blas_kernel`).
"""
import drivesfm  # noqa: F401
