"""Image pairs to match: all of them (exhaustive) or a temporal window of +-K frames.

Pairs are written as hloc/COLMAP pair lists: one ``name0 name1`` per line, with
``name0`` the earlier frame. A window pair (i, j) has 0 < j - i <= K, so each
frame is matched with its K past and its K future frames.
"""
from __future__ import annotations

from pathlib import Path

from .config import ConfigError, merge
from .io import InputError, atomic_path

default_conf = {
    "method": "exhaustive",  # exhaustive | window
    "k": None,  # window half-width in frames (method=window)
}


def exhaustive_pairs(names: list[str]) -> list[tuple[str, str]]:
    return [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))]


def window_pairs(names: list[str], k: int) -> list[tuple[str, str]]:
    """Each frame with its ``k`` successors (hence also its ``k`` predecessors)."""
    if k < 1:
        raise ConfigError(f"pairs.k must be >= 1 for the window method, got {k}")
    n = len(names)
    return [(names[i], names[j]) for i in range(n) for j in range(i + 1, min(i + k, n - 1) + 1)]


def make_pairs(names: list[str], conf=None) -> list[tuple[str, str]]:
    conf = merge(default_conf, conf, where="pairs")
    if conf.method == "exhaustive":
        return exhaustive_pairs(names)
    if conf.method == "window":
        if conf.k is None:
            raise ConfigError("pairs.k is required for method=window (set temporal.k)")
        return window_pairs(names, int(conf.k))
    raise ConfigError(f"pairs.method: unknown method {conf.method!r}; use exhaustive or window")


def write_pairs(path: str | Path, pairs: list[tuple[str, str]]) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text("".join(f"{a} {b}\n" for a, b in pairs))


def read_pairs(path: str | Path) -> list[tuple[str, str]]:
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: pair list not found")
    pairs = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 2:
            raise InputError(f"{path}:{lineno}: expected 'name0 name1', got {line!r}")
        pairs.append((parts[0], parts[1]))
    return pairs
