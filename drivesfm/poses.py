"""Camera poses of a COLMAP model as 4x4 camera-to-world matrices.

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
