"""drivesfm: monocular SfM on driving sequences, with temporal matching and semantic masking.

Library code used by the thin DVC stage scripts in ``stages/``.
"""
__version__ = "0.1.0"
