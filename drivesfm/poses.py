"""Camera poses of a COLMAP model as 4x4 camera-to-world matrices, and breaks in a camera path.

A leaf (numpy only) so that evaluation reads a model's poses without importing the mappers
that made it.
"""
from __future__ import annotations

import numpy as np


def camera_poses(rec) -> dict[str, np.ndarray]:
    """Registered image name -> 4x4 camera-to-world of a reconstruction."""
    poses = {}
    for img in rec.images.values():
        if not img.has_pose:
            continue
        T = np.eye(4)
        T[:3, :4] = img.cam_from_world().inverse().matrix()
        poses[img.name] = T
    return poses


def motion_breaks(names: list[str], poses: dict[str, np.ndarray], max_step_ratio: float, max_turn_deg: float,
                  window: int = 10) -> list[dict]:
    """Steps between consecutive frames that no driving camera makes: a model broken there.

    A model can register every frame and still be wrong in one place (a global mapper that
    turned a weak link of the view graph by 36 degrees, or put the first 114 frames of a
    1000-frame route at 150 times the scale of the rest). Without ground truth, a step between
    frames ``i`` and ``i + 1`` (both registered) is a break when the camera turns by more than
    ``max_turn_deg``, when it moves more than ``max_step_ratio`` times its neighbours' step (the
    median of the ``window`` steps each side), or where the scale jumps: the median step of the
    ``window`` steps before and of those after differ by more than ``max_step_ratio`` (one
    break per jump: the last step at the old scale). A neighbours' step is taken as at least half the
    route's median step, and a window's as at least half its 75th percentile, so that a car that
    stands still does not flag the frame it starts from; for the same reason a stretch shrunk
    below that looks like a car standing still and is not flagged. Returns one dict per break:
    ``from`` and ``to`` (names), ``turn_deg``, ``step_ratio``, ``scale_ratio``.
    """
    pairs = [(a, b) for a, b in zip(names[:-1], names[1:]) if a in poses and b in poses]
    if not pairs:
        return []
    steps = np.array([np.linalg.norm(poses[b][:3, 3] - poses[a][:3, 3]) for a, b in pairs])
    cos = [(np.trace(poses[a][:3, :3].T @ poses[b][:3, :3]) - 1) / 2 for a, b in pairs]
    turns = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    floor = 0.5 * float(np.median(steps))
    moving = 0.5 * float(np.percentile(steps, 75))   # a step of a moving car, if it stood half the route

    def ratio(x: float, ref: float) -> float:
        return float(x / ref) if ref > 0 else (0.0 if x == 0 else float("inf"))

    step_ratio, scale_ratio = np.zeros(len(pairs)), np.zeros(len(pairs))
    for k in range(len(pairs)):
        before, after = steps[max(0, k - window):k], steps[k + 1:k + 1 + window]
        around = np.r_[before, after]
        step_ratio[k] = ratio(steps[k], max(float(np.median(around)) if len(around) else floor, floor))
        if len(before) and len(after) and moving > 0:   # a car that mostly stands: no scale to compare
            b, a = max(float(np.median(before)), moving), max(float(np.median(after)), moving)
            scale_ratio[k] = max(ratio(b, a), ratio(a, b))
    # one break per run of steps whose windows straddle the same jump: the last step at the old
    # scale, where a step and the next differ most
    floored = np.maximum(steps, moving)
    with np.errstate(divide="ignore", invalid="ignore"):
        change = np.r_[np.maximum(floored[:-1] / floored[1:], floored[1:] / floored[:-1]), 0.0]
    peak = np.zeros(len(pairs), bool)
    jump = np.r_[False, scale_ratio > max_step_ratio, False]
    for start, end in zip(np.flatnonzero(jump[1:] & ~jump[:-1]), np.flatnonzero(~jump[1:] & jump[:-1])):
        peak[start + int(np.argmax(change[start:end]))] = True
    out = []
    for k, (a, b) in enumerate(pairs):
        if step_ratio[k] > max_step_ratio or turns[k] > max_turn_deg or peak[k]:
            out.append({"from": a, "to": b, "turn_deg": float(turns[k]), "step_ratio": float(step_ratio[k]),
                        "scale_ratio": float(scale_ratio[k])})
    return out
