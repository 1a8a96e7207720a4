"""What every benchmark prints first: the machine and the library versions it ran with."""
from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """The CPU model and its widest SIMD (:func:`drivesfm.report.cpu_model`)."""
    from drivesfm.report import cpu_model as model

    return model()


def describe() -> dict:
    import importlib.metadata as md

    info = {"cpu": cpu_model(), "cpu_count": os.cpu_count(),
            "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            "machine": platform.machine(), "platform": platform.platform(),
            "python": platform.python_version()}
    for pkg in ("numpy", "scipy", "pycolmap", "onnxruntime", "opencv-python-headless"):
        try:
            info[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    return info


def print_machine() -> dict:
    info = describe()
    print("machine: " + ", ".join(f"{k} {v}" for k, v in info.items()))
    return info
