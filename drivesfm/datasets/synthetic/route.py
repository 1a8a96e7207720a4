"""The camera's route: straights, a 90 degree left turn and a U-turn back along the same street.

World frame: x east, y north, z up, ground at z = 0, right-hand traffic with
3.5 m lanes (a car drives 1.75 m right of a street's centre line).

The route, for a total length ``L = (num_frames - 1) * frame_spacing``:

1. east along street A (centre line y = 0) for ``S1``;
2. a 90 degree left turn of radius ``turn_radius`` into street B (heading north);
3. north along B for ``S2``;
4. a U-turn in B's intersection with street C ("lollipop": a short right veer, a
   left arc of radius ``uturn_radius``, a right veer back) that ends in B's other lane;
5. south along B, back past the frames of step 3 and across street A, for ``S3``.

The arcs have fixed radii (they are what a car can drive); only the straights
scale with ``L``: ``S1, S2, S3 = 0.38, 0.24, 0.38 * (L - arcs)`` with each at least
``MIN_STRAIGHT`` m, so ~150 frames (112 m) still hold a straight, the turn and the
U-turn; the full 411 frames (307.5 m) give straights of about 96, 60 and 96 m.
A sequence shorter than the arcs is the first ``L`` metres of that minimal route.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

LANE = 3.5
FRACTIONS = (0.38, 0.24, 0.38)
MIN_STRAIGHT = 12.0
UTURN_VEER_RADIUS = 8.0
STEP = 0.05  # m, sampling of the dense centre-line polyline


def _segments_xy(segments, start=(0.0, 0.0), heading=0.0, step=STEP):
    """Dense samples (s, x, y, heading) of a chain of ('line', length) / ('arc', radius, angle)."""
    xs, ys, hs, ss = [start[0]], [start[1]], [heading], [0.0]
    x, y, h, s = start[0], start[1], heading, 0.0
    for seg in segments:
        if seg[0] == "line":
            length = seg[1]
            n = max(1, int(np.ceil(length / step)))
            d = np.arange(1, n + 1) * (length / n)
            xs.extend(x + d * np.cos(h)); ys.extend(y + d * np.sin(h))
            hs.extend(np.full(n, h)); ss.extend(s + d)
            x, y, s = x + length * np.cos(h), y + length * np.sin(h), s + length
        else:
            radius, angle = seg[1], seg[2]  # angle > 0: left (counter-clockwise)
            length = abs(angle) * radius
            n = max(1, int(np.ceil(length / step)))
            a = np.arange(1, n + 1) * (angle / n)
            sign = np.sign(angle)
            cxc, cyc = x - sign * radius * np.sin(h), y + sign * radius * np.cos(h)
            hh = h + a
            xs.extend(cxc + sign * radius * np.sin(hh)); ys.extend(cyc - sign * radius * np.cos(hh))
            hs.extend(hh); ss.extend(s + np.abs(a) * radius)
            x, y, h, s = xs[-1], ys[-1], h + angle, s + length
    return np.array(ss), np.array(xs), np.array(ys), np.array(hs)


def _uturn_segments(alpha: float, radius: float):
    return [("arc", UTURN_VEER_RADIUS, -alpha), ("arc", radius, np.pi + 2 * alpha),
            ("arc", UTURN_VEER_RADIUS, -alpha)]


def solve_uturn(radius: float, offset: float = LANE) -> float:
    """Veer angle alpha such that the lollipop U-turn ends ``offset`` m to the left."""
    def lateral(alpha):
        _, x, _, _ = _segments_xy(_uturn_segments(alpha, radius), heading=np.pi / 2)
        return -x[-1] - offset  # heading north: left is -x

    if lateral(0.0) <= 0:  # a plain semicircle is not wider than the offset
        return 0.0
    return brentq(lateral, 0.0, np.pi / 2, xtol=1e-10)


@dataclass
class Route:
    """The dense centre-line of the camera path and the streets it implies."""

    s: np.ndarray  # arc length samples (m)
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray  # rad, 0 = east, counter-clockwise
    length: float  # requested route length (the dense line extends a little past it)
    street_b_x: float  # centre line of street B (x = const, north-south)
    street_c_y: float  # centre line of street C (y = const, east-west)
    straights: tuple
    turn_radius: float
    uturn_radius: float
    uturn_alpha: float
    uturn_start_s: float
    uturn_end_s: float

    def at(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position and heading at arc length(s) ``s``; linear extrapolation past the ends."""
        s = np.asarray(s, dtype=float)
        x = np.interp(s, self.s, self.x)
        y = np.interp(s, self.s, self.y)
        h = np.interp(s, self.s, self.heading)
        for end, idx in ((s > self.s[-1], -1), (s < self.s[0], 0)):
            if np.any(end):
                ds = s - self.s[idx]
                x = np.where(end, self.x[idx] + ds * np.cos(self.heading[idx]), x)
                y = np.where(end, self.y[idx] + ds * np.sin(self.heading[idx]), y)
        return x, y, h

    def distance_to(self, px, py, s_range=None) -> np.ndarray:
        """Distance of points to the route's dense centre line (optionally a sub-range of s)."""
        sel = slice(None)
        if s_range is not None:
            sel = (self.s >= s_range[0]) & (self.s <= s_range[1])
        rx, ry = self.x[sel][::4], self.y[sel][::4]
        px, py = np.atleast_1d(px), np.atleast_1d(py)
        out = np.full(px.shape, np.inf)
        for i in range(0, len(rx), 512):
            d = np.hypot(px[:, None] - rx[None, i:i + 512], py[:, None] - ry[None, i:i + 512])
            out = np.minimum(out, d.min(axis=1))
        return out


def build_route(length: float, turn_radius: float = 10.0, uturn_radius: float = 6.0) -> Route:
    """The route of the module docstring for a total length ``length`` (m)."""
    alpha = solve_uturn(uturn_radius)
    arcs = np.pi / 2 * turn_radius + uturn_radius * (np.pi + 2 * alpha) + 2 * UTURN_VEER_RADIUS * alpha
    rest = max(length - arcs, 0.0)
    s1, s2, s3 = (max(MIN_STRAIGHT, f * rest) for f in FRACTIONS)
    s3 = max(MIN_STRAIGHT, length - arcs - s1 - s2)  # = 0.38 * rest unless clamped
    segs = [("line", s1), ("arc", turn_radius, np.pi / 2), ("line", s2),
            *_uturn_segments(alpha, uturn_radius), ("line", s3 + 30.0)]  # +30 m: lead car runs on
    s, x, y, h = _segments_xy(segs, start=(0.0, -LANE / 2), heading=0.0)
    street_b_x = s1 + turn_radius - LANE / 2
    us0 = s1 + np.pi / 2 * turn_radius + s2
    us1 = us0 + uturn_radius * (np.pi + 2 * alpha) + 2 * UTURN_VEER_RADIUS * alpha
    # Street C's centre line goes through the centre of the U-turn circle, so the
    # circle lies in the intersection of B and C (radius 6 m: inside the 11 m roads).
    mid = int(np.searchsorted(s, us0 + UTURN_VEER_RADIUS * alpha + uturn_radius * (np.pi / 2 + alpha)))
    street_c_y = y[mid] + uturn_radius * np.cos(h[mid])
    return Route(s, x, y, h, float(length), float(street_b_x), float(street_c_y), (s1, s2, s3),
                 turn_radius, uturn_radius, float(alpha), float(us0), float(us1))
