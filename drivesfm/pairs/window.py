"""Image pairs to match: all of them (exhaustive) or a temporal window of +-K frames.

A pair list has ``name0`` the earlier frame of each pair (stored as ``pairs.txt``
by :func:`drivesfm.artifacts.write_pairs`). A window pair (i, j) has 0 < j - i <= K, so each
frame is matched with its K past and its K future frames.

The window adapts to connectivity (:func:`widen_window`, run by the match stage since
it needs the verified matches): a frame whose forward window holds too few verified
matches -- a weak link: fast motion, a car filling the view, a turn -- is also paired
with the frames after its window, one at a time, up to ``max_k``, so that the chain of
matches bridges the weak stretch. ``max_k`` null (or equal to ``k``) is the fixed window.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from . import revisits
from ..config import ConfigError, choice, integer, merge, number, optional

default_conf = {
    "method": "exhaustive",  # exhaustive | window
    "k": None,  # window half-width in frames (method=window)
    "max_k": None,  # adaptive window: widest reach of a weak frame (null: fixed window)
    # a frame is weak when its forward window's verified matches sum to less than this
    # fraction of the sequence's median
    "weak_fraction": 0.25,
    # verified revisits beyond the window (drivesfm.pairs.revisits; enabled: false = none)
    "revisits": revisits.default_conf,
}
rules = {
    "method": choice("exhaustive", "window"),
    "k": optional(integer(min=1)),
    "max_k": optional(integer(min=1)),
    "weak_fraction": number(min=0, max=1),
    "revisits": revisits.rules,
}


def exhaustive_pairs(names: list[str]) -> list[tuple[str, str]]:
    return [(names[i], names[j]) for i in range(len(names)) for j in range(i + 1, len(names))]


def window_pairs(names: list[str], k: int) -> list[tuple[str, str]]:
    """Each frame with its ``k`` successors (hence also its ``k`` predecessors)."""
    if k < 1:
        raise ConfigError(f"pairs.k must be >= 1 for the window method, got {k}")
    n = len(names)
    return [(names[i], names[j]) for i in range(n) for j in range(i + 1, min(i + k, n - 1) + 1)]


def load_conf(conf=None, where: str = "pairs"):
    """The pairing config, checked; the window method needs ``k``. A ``max_k`` at or
    below ``k`` widens nothing (a sweep over ``temporal.k`` past ``max_k`` still runs)."""
    c = merge(default_conf, conf, where=where, rules=rules)
    if c.method == "window" and c.k is None:
        raise ConfigError(f"{where}.k is required for method=window (set temporal.k)")
    revisits.load_conf(c.revisits, where=f"{where}.revisits")
    if c.revisits.enabled:
        if c.method != "window":
            raise ConfigError(f"{where}.revisits: revisits extend a window (method=window); "
                              f"method={c.method} already pairs every frame")
        reach = max(int(c.k), int(c.max_k or 0))
        if c.revisits.min_gap < reach:
            raise ConfigError(f"{where}.revisits.min_gap: expected at least the window's reach "
                              f"(k, max_k) = {reach}, got {c.revisits.min_gap}: revisits are pairs "
                              "beyond the window")
    return c


def make_pairs(names: list[str], conf=None) -> list[tuple[str, str]]:
    conf = load_conf(conf)
    if conf.method == "exhaustive":
        return exhaustive_pairs(names)
    return window_pairs(names, int(conf.k))


def widen_window(names: list[str], results: dict[tuple[str, str], dict],
                 match: Callable[[str, str], dict], conf=None) -> list[int]:
    """Widen the forward window of weak frames; returns each frame's reach (its window's k).

    ``results`` holds the verified matches of the fixed window's pairs (``{(a, b):
    {"matches": (M, 2), ...}}``) and receives those of the added pairs, computed by
    ``match(a, b)``. Frames are visited in order, so a weak frame's added pairs count
    for the frames after it. With ``max_k`` null nothing is added.
    """
    c = load_conf(conf)
    n = len(names)
    if c.method != "window":  # exhaustive: every later frame
        return [n - 1 - i for i in range(n)]
    reach = [min(int(c.k), n - 1 - i) for i in range(n)]
    if c.max_k is None or c.max_k <= c.k or n < 3:
        return reach

    def strength(i: int) -> int:
        return sum(len(results[(names[i], names[j])]["matches"]) for j in range(i + 1, i + reach[i] + 1))

    median = float(np.median([strength(i) for i in range(n - 1)]))
    threshold = float(c.weak_fraction) * median
    for i in range(n - 1):
        while reach[i] < int(c.max_k) and i + reach[i] < n - 1 and strength(i) < threshold:
            reach[i] += 1
            pair = (names[i], names[i + reach[i]])
            if pair not in results:
                results[pair] = match(*pair)
    return reach
