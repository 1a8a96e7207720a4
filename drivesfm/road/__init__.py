"""Metric scale from the road and the camera's mounting height, and the dense road surface.

A monocular model has no scale, but a driving camera sits at a fixed, published
height above the road, and the semantic labels say where the road is. The road stage
(:func:`analyse`, in :mod:`.analysis`) runs, on the final model:

1. :mod:`.points`: the model's **road points** (most of their observations on road pixels)
   and its registered frames in sequence order;
2. :mod:`.planes`: the **local road plane** under each frame (RANSAC, then least squares);
3. :mod:`.scale`: the **camera height** above it per frame (at the sequence camera's focal
   length, ``focal``: a refined focal length stretches a model's heights) and the model's
   **scale** (known height / height: the median, or the trajectory fit), with its spread;
4. :mod:`.drift`: the **scale drift** along the route, from the road points each frame's
   neighbours observe, into a drift-corrected metric path (``road.drift``);
5. :mod:`.surface`: the **road surface**, each frame's road pixels on its plane, mosaicked
   top-down in metres (``road.surface``).

Everything here is deterministic for a given ``seed``. The config (``road``) is
:data:`default_conf`, checked by :func:`load_conf`; the height prior of the bundle
adjustment (:mod:`drivesfm.refinement.height_prior`) reuses the points and planes.
"""
from __future__ import annotations

from . import drift
from .analysis import (FRAME_KINDS, NO_CAMERA_HEIGHT, RoadResult, analyse, check_camera_height, default_conf,
                       load_conf, rules, unregistered_row)
from .planes import fit_local_plane, fit_plane_lsq, local_planes
from .points import Frames, RoadPoints, road_mask, road_points
from .scale import robust_scale, trajectory_scale
from .surface import Surface, road_surface

__all__ = ["FRAME_KINDS", "NO_CAMERA_HEIGHT", "Frames", "RoadPoints", "RoadResult", "Surface", "analyse",
           "check_camera_height", "default_conf", "drift", "fit_local_plane", "fit_plane_lsq", "load_conf",
           "local_planes", "road_mask", "road_points", "road_surface", "robust_scale", "rules",
           "trajectory_scale", "unregistered_row"]
