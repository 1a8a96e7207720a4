"""The model's metric scale from the camera's height above its local road planes.

Each registered frame's scale is ``camera_height`` / its height above its plane (model
units). The model's scale (``scale_method``) is ``median``: ``camera_height`` / the median
height, or ``trajectory`` (default): the scale that best maps the camera path onto the path
re-scaled frame by frame with those scales (:func:`trajectory_scale`), which stays right when
the model's scale drifts along the route. Both are reported, with the robust spread of the
per-frame scales (1.4826 MAD, and the interquartile range) as the uncertainty.
"""
from __future__ import annotations

import numpy as np


def robust_scale(heights: np.ndarray, camera_height: float) -> dict:
    """scale = known height / median height, and the spread of the per-frame scales."""
    median = float(np.median(heights))
    per_frame = camera_height / heights
    mad = float(np.median(np.abs(per_frame - np.median(per_frame))))
    q25, q75 = (float(q) for q in np.percentile(per_frame, [25, 75]))
    scale = camera_height / median
    return {"scale_median": scale, "median_height": median,
            "scale_mad_std": 1.4826 * mad, "scale_spread_pct": 100 * 1.4826 * mad / scale,
            "scale_q25": q25, "scale_q75": q75}


def trajectory_scale(centres: np.ndarray, per_frame: np.ndarray, smooth: int) -> float | None:
    """The scale that best maps the model's camera path onto the path re-scaled frame by frame.

    ``centres``: (F, 3) camera centres in path order; ``per_frame``: (F,) metres per model
    unit from each frame's height (NaN where it has none: interpolated along the path),
    median-filtered over ``smooth`` frames. Each step between consecutive cameras is scaled
    by its ends' mean and the steps are chained into a metric path; Umeyama's Sim(3) from
    the model path to it (evo) gives the scale. A monocular model's scale drifts along the
    route: this is the one scale that puts the cameras where the road says they are, in the
    least-squares sense, which the median of the per-frame scales is not. None when the path
    has no extent or no frame has a scale.
    """
    from evo.core.geometry import umeyama_alignment
    from scipy.ndimage import median_filter

    ok = np.isfinite(per_frame)
    if len(centres) < 2 or not ok.any() or np.ptp(centres, axis=0).max() <= 0:
        return None
    index = np.arange(len(per_frame))
    s = median_filter(np.interp(index, index[ok], per_frame[ok]), size=max(int(smooth), 1), mode="nearest")
    steps = np.diff(centres, axis=0) * (0.5 * (s[1:] + s[:-1]))[:, None]
    metric = np.vstack([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    _, _, scale = umeyama_alignment(centres.T, metric.T, True)
    return float(scale) if np.isfinite(scale) and scale > 0 else None
