"""Geometric primitives of the synthetic world: oriented boxes, cylinders and ellipsoids.

A primitive has a centre, a local-to-world rotation and half extents in its local
frame (box: half sizes; cylinder: radius, radius, half height along local z;
ellipsoid: radii), a Cityscapes trainId label, a material id and a few float
material parameters (see :mod:`.materials`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BOX, CYLINDER, ELLIPSOID = 0, 1, 2
CONVEX = 10  # kinds >= CONVEX: convex polyhedron SHAPES[kind - CONVEX] scaled by the half extents
NUM_PARAMS = 6


def _trapezoid(front: float, rear: float, side: float):
    """Cabin-like prism in the unit cube: faces slope in by front/rear/side per unit height."""
    return [(-1, 0, rear, 1 - rear), (1, 0, front, 1 - front), (0, -1, side, 1 - side),
            (0, 1, side, 1 - side), (0, 0, -1, 1), (0, 0, 1, 1)], [0, 1, 2, 3, 4, 5]


def _gable():
    """Triangular roof prism: ridge along local x at z = +1, eaves at z = -1, y = +-1."""
    return [(-1, 0, 0, 1), (1, 0, 0, 1), (0, -1, 0.5, 0.5), (0, 1, 0.5, 0.5), (0, 0, -1, 1)], [0, 1, 5, 5, 4]


#: Convex shapes in normalised coordinates (planes n . p <= d for p in [-1, 1]^3) and,
#: per plane, the box face (0..5: -x, +x, -y, +y, -z, +z) whose texture mapping it uses.
SHAPES = {"sedan_cabin": _trapezoid(0.32, 0.2, 0.08), "van_cabin": _trapezoid(0.16, 0.02, 0.04),
          "gable": _gable()}
SHAPE_KIND = {name: CONVEX + i for i, name in enumerate(SHAPES)}
SHAPE_PLANES = [np.array(p, np.float32) for p, _ in SHAPES.values()]
SHAPE_FACES = np.full((len(SHAPES), 8), 5, np.int8)
for _i, (_, _faces) in enumerate(SHAPES.values()):
    SHAPE_FACES[_i, :len(_faces)] = _faces


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(pitch: float) -> np.ndarray:
    c, s = np.cos(pitch), np.sin(pitch)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(roll: float) -> np.ndarray:
    c, s = np.cos(roll), np.sin(roll)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


#: Rotation taking a cylinder's local z axis to the local y axis (wheels: axle across a vehicle).
AXLE_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass
class Prims:
    kind: np.ndarray  # (P,) int8
    center: np.ndarray  # (P, 3) float64
    rot: np.ndarray  # (P, 3, 3) local -> world
    half: np.ndarray  # (P, 3)
    label: np.ndarray  # (P,) uint8
    material: np.ndarray  # (P,) int16
    params: np.ndarray  # (P, NUM_PARAMS) float32

    def __len__(self) -> int:
        return len(self.kind)

    @staticmethod
    def concat(parts: list["Prims"]) -> "Prims":
        parts = [p for p in parts if len(p)]
        if not parts:
            return PrimBuilder().build()
        return Prims(*(np.concatenate([getattr(p, f) for p in parts])
                       for f in ("kind", "center", "rot", "half", "label", "material", "params")))

    def bounding_radius(self) -> np.ndarray:
        return np.linalg.norm(self.half, axis=1)


class PrimBuilder:
    """Accumulates primitives, optionally relative to a parent pose (x, y, z, yaw)."""

    def __init__(self):
        self._rows: list[tuple] = []

    def add(self, kind, center, rot, half, label, material, params=()):
        p = np.zeros(NUM_PARAMS, np.float32)
        p[:len(params)] = params
        self._rows.append((kind, np.asarray(center, float), np.asarray(rot, float),
                           np.asarray(half, float), label, material, p))

    def add_local(self, pose, kind, local_center, local_rot, half, label, material, params=()):
        """Add a part given in the frame of ``pose = (x, y, z, yaw)`` (x forward, y left, z up)."""
        x, y, z, yaw = pose
        R = rot_z(yaw)
        c = np.array([x, y, z]) + R @ np.asarray(local_center, float)
        self.add(kind, c, R @ np.asarray(local_rot, float), half, label, material, params)

    def __len__(self) -> int:
        return len(self._rows)

    def build(self) -> Prims:
        if not self._rows:
            return Prims(np.zeros(0, np.int8), np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros((0, 3)),
                         np.zeros(0, np.uint8), np.zeros(0, np.int16),
                         np.zeros((0, NUM_PARAMS), np.float32))
        cols = list(zip(*self._rows))
        return Prims(np.array(cols[0], np.int8), np.stack(cols[1]), np.stack(cols[2]), np.stack(cols[3]),
                     np.array(cols[4], np.uint8), np.array(cols[5], np.int16), np.stack(cols[6]))
