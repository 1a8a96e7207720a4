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
    turned a weak link of the view graph by 36 degrees). Without ground truth, a step between
    frames ``i`` and ``i + 1`` (both registered) is a break when the camera turns by more than
    ``max_turn_deg`` or moves more than ``max_step_ratio`` times its neighbours' step (the median
    of the ``window`` steps each side, at least half the route's median step, so that a car
    that stands still does not flag the frame it starts from). Returns one dict per break:
    ``from`` and ``to`` (names), ``turn_deg``, ``step_ratio``.
    """
    pairs = [(a, b) for a, b in zip(names[:-1], names[1:]) if a in poses and b in poses]
    if not pairs:
        return []
    steps = np.array([np.linalg.norm(poses[b][:3, 3] - poses[a][:3, 3]) for a, b in pairs])
    cos = [(np.trace(poses[a][:3, :3].T @ poses[b][:3, :3]) - 1) / 2 for a, b in pairs]
    turns = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    floor = 0.5 * float(np.median(steps))
    out = []
    for k, (a, b) in enumerate(pairs):
        around = np.r_[steps[max(0, k - window):k], steps[k + 1:k + 1 + window]]
        ref = max(float(np.median(around)) if len(around) else floor, floor)
        ratio = float(steps[k] / ref) if ref > 0 else (0.0 if steps[k] == 0 else float("inf"))
        if ratio > max_step_ratio or turns[k] > max_turn_deg:
            out.append({"from": a, "to": b, "turn_deg": float(turns[k]), "step_ratio": ratio})
    return out
