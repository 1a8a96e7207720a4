"""What every benchmark prints first: the machine and the library versions it ran with."""
from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo (platform.processor() is empty on many Linux systems)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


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
