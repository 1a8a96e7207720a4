"""The synthetic town around the route: streets, buildings, trees, street furniture, parked
and moving vehicles, pedestrians and cyclists, all drawn from one seeded random generator.

Streets (see :mod:`.route`): A along x at y = 0, B and C along y at x = x_B and x = x_C
(the turn and the U-turn); 10 m between curbs (two 3 m lanes and a 2 m parking lane each side),
3.5 m sidewalks, 6 m curb fillets at the two intersections. Building facades come
from a small palette of styles and are whole numbers of window bays wide, so the
same facade (same style and width) recurs at far-apart places along the route.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from . import materials as M
from .prims import AXLE_Y, BOX, CYLINDER, ELLIPSOID, SHAPE_KIND, PrimBuilder, Prims, rot_y, rot_z
from .route import LANE, Route

ROAD_HALF = 5.0
SIDEWALK = 3.5
FILLET = 6.0
I3 = np.eye(3)

L_BUILDING, L_POLE, L_SIGN, L_VEG = 2, 5, 7, 8
L_PERSON, L_RIDER, L_CAR, L_TRUCK, L_BUS, L_BICYCLE = 11, 12, 13, 14, 15, 18


# ------------------------------------------------------------------------------------------
# streets
@dataclass
class Street:
    kind: str  # "y": along x at y = coord; "x": along y at x = coord
    coord: float
    span: tuple  # (a_min, a_max) of the built-up part
    crossings: list  # along-coordinates of intersections

    @property
    def yaw(self) -> float:
        return 0.0 if self.kind == "y" else np.pi / 2

    def to_world(self, a, c):
        if self.kind == "y":
            return np.asarray(a, float), self.coord + np.asarray(c, float)
        return self.coord - np.asarray(c, float), np.asarray(a, float)

    def to_street(self, x, y):
        return M.street_coords(self.kind, self.coord, np.asarray(x, float), np.asarray(y, float))


def make_streets(route: Route) -> list[Street]:
    xc, xb = route.street_c_x, route.street_b_x
    y_min = min(float(route.y.min()), -30.0)
    return [
        Street("y", 0.0, (xb - 120.0, xc + 120.0), [xb, xc]),  # A first: it owns its corners
        Street("x", xb, (y_min - 110.0, 120.0), [0.0]),
        Street("x", xc, (-120.0, 120.0), [0.0]),
    ]


# ------------------------------------------------------------------------------------------
# facades
def make_styles(rng: np.random.Generator, n: int) -> np.ndarray:
    rows = []
    for i in range(n):
        bay = rng.uniform(2.4, 3.6)
        fh = rng.uniform(2.9, 3.4)
        wall_type = rng.choice([0, 1, 2], p=[0.5, 0.3, 0.2])
        wall = rng.uniform(0.35, 0.8) if wall_type != 1 else rng.uniform(0.3, 0.5)
        row = dict(bay=bay, floor_h=fh, ground_h=rng.uniform(3.6, 4.6),
                   win_w=bay * rng.uniform(0.35, 0.6), win_h=fh * rng.uniform(0.42, 0.6),
                   sill=fh * rng.uniform(0.2, 0.3), wall=wall, wall_type=wall_type,
                   frame=np.clip(wall + rng.choice([-0.25, 0.2]), 0.1, 0.95),
                   glass=rng.uniform(0.12, 0.22), ground_type=rng.choice([0, 1, 2], p=[0.5, 0.3, 0.2]),
                   mullion=rng.choice([0, 1, 2]), ledge=float(rng.random() < 0.5),
                   seed=int(rng.integers(1, 2**30)), curtains=rng.uniform(0.2, 0.7),
                   sign=rng.uniform(0.2, 0.8))
        rows.append([row[k] for k in M.STYLE_FIELDS])
    return np.array(rows, np.float32)


# ------------------------------------------------------------------------------------------
# vehicles, people
def sample_vehicle(rng, types=("car", "van", "truck", "bus"), p=(0.72, 0.18, 0.05, 0.05)) -> dict:
    kind = str(rng.choice(types, p=np.asarray(p) / np.sum(p)))
    paint = float(rng.choice([rng.uniform(0.05, 0.2), rng.uniform(0.3, 0.6), rng.uniform(0.7, 0.9)]))
    d = dict(kind=kind, paint=paint, glass=float(rng.uniform(0.08, 0.16)), seed=int(rng.integers(1, 2**30)))
    if kind == "car":
        d.update(L=rng.uniform(3.9, 4.9), W=rng.uniform(1.7, 1.86), H=rng.uniform(1.38, 1.55))
    elif kind == "van":
        d.update(L=rng.uniform(4.8, 5.4), W=rng.uniform(1.9, 2.0), H=rng.uniform(1.9, 2.2))
    elif kind == "truck":
        d.update(L=rng.uniform(7.0, 8.5), W=2.45, H=rng.uniform(3.2, 3.5))
    else:
        d.update(L=rng.uniform(11.0, 12.5), W=2.5, H=3.1, paint=float(rng.uniform(0.5, 0.85)))
    return d


def vehicle_prims(b: PrimBuilder, v: dict, x: float, y: float, yaw: float) -> None:
    pose = (x, y, 0.0, yaw)
    L, W, H = v["L"], v["W"], v["H"]
    kind = v["kind"]
    wheel = dict(tyre=0.07, rim=0.45)
    if kind in ("car", "van"):
        lab, r = L_CAR, 0.32
        top = 0.92 if kind == "car" else 1.0
        b.add_local(pose, BOX, (0, 0, (0.3 + top) / 2), I3, (L / 2, W / 2, (top - 0.3) / 2), lab, M.CAR_BODY,
                    (v["paint"], v["seed"]))
        zc = top - 0.02
        if kind == "car":
            cl, cx = 0.31 * L, -0.06 * L
            b.add_local(pose, SHAPE_KIND["sedan_cabin"], (cx, 0, zc + (H - zc) / 2), I3,
                        (cl, W / 2 - 0.06, (H - zc) / 2), lab, M.CABIN,
                        (v["paint"], v["glass"], v["seed"] + 1, 0.06, 0.1))
        else:
            cl, cx = 0.4 * L, -0.09 * L
            b.add_local(pose, SHAPE_KIND["van_cabin"], (cx, 0, zc + (H - zc) / 2), I3,
                        (cl, W / 2 - 0.02, (H - zc) / 2), lab, M.CABIN,
                        (v["paint"], v["glass"], v["seed"] + 1, 0.1, 0.12))
        axles = (L / 2 - 0.8, -(L / 2 - 0.85))
    else:
        lab = L_TRUCK if kind == "truck" else L_BUS
        r = 0.5
        if kind == "truck":
            cab = 2.1
            b.add_local(pose, BOX, (L / 2 - cab / 2, 0, 0.5 + (H - 0.6) / 2), I3,
                        (cab / 2, W / 2 - 0.05, (H - 0.6) / 2),
                        lab, M.CABIN, (v["paint"], v["glass"], v["seed"], 1.3, 0.15))
            cl = L - cab - 0.3
            b.add_local(pose, BOX, (-L / 2 + cl / 2, 0, 1.05 + (H - 1.05) / 2), I3,
                        (cl / 2, W / 2, (H - 1.05) / 2),
                        lab, M.CARGO, (min(v["paint"] + 0.3, 0.9), v["seed"] + 1))
            b.add_local(pose, BOX, (-L / 2 + cl / 2, 0, 0.8), I3, (cl / 2, W / 2 - 0.3, 0.22),
                        lab, M.PLAIN, (0.1, 0.02, v["seed"] + 2))
            axles = (L / 2 - 1.2, -L / 2 + 1.5, -L / 2 + 2.6)
        else:
            b.add_local(pose, BOX, (0, 0, 0.35 + (H - 0.35) / 2), I3, (L / 2, W / 2, (H - 0.35) / 2),
                        lab, M.BUS, (v["paint"], v["glass"], v["seed"]))
            axles = (L / 2 - 2.6, -L / 2 + 3.0)
    for ax in axles:
        for side in (-1, 1):
            b.add_local(pose, CYLINDER, (ax, side * (W / 2 - 0.11), r), AXLE_Y, (r, r, 0.11),
                        lab, M.WHEEL, (wheel["tyre"], wheel["rim"]))


def sample_person(rng) -> dict:
    return dict(k=float(rng.uniform(0.88, 1.08)), top=float(rng.uniform(0.08, 0.8)),
                legs=float(rng.uniform(0.06, 0.5)), skin=float(rng.uniform(0.35, 0.7)),
                hair=float(rng.uniform(0.05, 0.5)), seed=int(rng.integers(1, 2**30)))


def person_prims(b: PrimBuilder, p: dict, x, y, yaw, phase, walking: bool, label=L_PERSON) -> None:
    k = p["k"]
    pose = (x, y, 0.0, yaw)
    swing = 0.42 * np.sin(phase) if walking else 0.0
    hip = 0.88 * k
    for side, sgn in ((-1, 1), (1, -1)):
        th = sgn * swing
        R = rot_y(th)
        c = np.array([0, side * 0.1 * k, hip]) + R @ np.array([0, 0, -0.44 * k])
        b.add_local(pose, BOX, c, R, (0.075 * k, 0.075 * k, 0.44 * k), label, M.CLOTH, (p["legs"], p["seed"]))
    b.add_local(pose, BOX, (0, 0, hip + 0.3 * k), I3, (0.12 * k, 0.2 * k, 0.3 * k), label, M.CLOTH,
                (p["top"], p["seed"] + 1))
    for side, sgn in ((-1, -1), (1, 1)):
        th = sgn * swing * 0.8
        R = rot_y(th)
        c = np.array([0, side * 0.26 * k, hip + 0.56 * k]) + R @ np.array([0, 0, -0.3 * k])
        b.add_local(pose, BOX, c, R, (0.05 * k, 0.05 * k, 0.3 * k), label, M.CLOTH, (p["top"], p["seed"] + 1))
    b.add_local(pose, ELLIPSOID, (0.01, 0, hip + 0.73 * k), I3, (0.1 * k, 0.085 * k, 0.12 * k), label, M.SKIN,
                (p["skin"], p["hair"]))


def cyclist_prims(b: PrimBuilder, p: dict, x, y, yaw, phase) -> None:
    pose = (x, y, 0.0, yaw)
    for ax in (0.52, -0.52):
        b.add_local(pose, CYLINDER, (ax, 0, 0.34), AXLE_Y, (0.34, 0.34, 0.02), L_BICYCLE, M.WHEEL,
                    (0.08, 0.3))
    metal = (0.5, 0.02, p["seed"])
    b.add_local(pose, BOX, (0, 0, 0.62), rot_y(0.15), (0.42, 0.02, 0.03), L_BICYCLE, M.PLAIN, metal)
    b.add_local(pose, BOX, (-0.15, 0, 0.7), rot_y(-0.3), (0.03, 0.02, 0.25), L_BICYCLE, M.PLAIN, metal)
    b.add_local(pose, BOX, (0.45, 0, 0.95), I3, (0.03, 0.28, 0.02), L_BICYCLE, M.PLAIN, metal)
    k = p["k"]
    seat = np.array([-0.2, 0, 0.98])
    R = rot_y(0.55)
    b.add_local(pose, BOX, seat + R @ np.array([0, 0, 0.3 * k]), R, (0.12 * k, 0.19 * k, 0.3 * k),
                L_RIDER, M.CLOTH, (p["top"], p["seed"] + 1))
    head = seat + R @ np.array([0, 0, 0.72 * k])
    b.add_local(pose, ELLIPSOID, head, I3, (0.1 * k, 0.085 * k, 0.12 * k), L_RIDER, M.SKIN,
                (p["skin"], p["hair"]))
    for side, sgn in ((-1, 1), (1, -1)):
        th = 0.5 + 0.45 * sgn * np.sin(phase)
        Rl = rot_y(th)
        c = seat + np.array([0, side * 0.1, 0]) + Rl @ np.array([0, 0, -0.4])
        b.add_local(pose, BOX, c, Rl, (0.07, 0.07, 0.4), L_RIDER, M.CLOTH, (p["legs"], p["seed"]))
    Ra = rot_y(-1.0)
    for side in (-1, 1):
        c = seat + R @ np.array([0, side * 0.22, 0.55]) + Ra @ np.array([0, 0, -0.28])
        b.add_local(pose, BOX, c, Ra, (0.045, 0.045, 0.28), L_RIDER, M.CLOTH, (p["top"], p["seed"] + 1))


# ------------------------------------------------------------------------------------------
# moving agents
@dataclass
class Mover:
    """A moving or standing agent; ``track`` (N, 3) = x, y, yaw per frame."""

    kind: str  # vehicle | lead | person | cyclist
    model: dict
    track: np.ndarray
    phase: np.ndarray | None = None  # walking / pedalling phase per frame
    walking: bool = True

    @property
    def moves(self) -> bool:
        """Whether the agent changes place or heading during the sequence (standing
        pedestrians do not: they are dynamic-class objects that stay put)."""
        return bool(np.ptp(self.track, axis=0).max() > 0) if len(self.track) > 1 else False


def _circles(track: np.ndarray, length: float, width: float) -> tuple[np.ndarray, float]:
    """Collision proxy: circles along the body (N, k, 2) and their radius."""
    k = max(1, int(np.ceil(length / width)))
    offs = (np.arange(k) + 0.5) / k * length - length / 2
    cx = track[:, None, 0] + np.cos(track[:, None, 2]) * offs[None, :]
    cy = track[:, None, 1] + np.sin(track[:, None, 2]) * offs[None, :]
    return np.stack([cx, cy], axis=-1), max(width / 2, length / (2 * k)) * 1.05


def _collides(a, b, margin) -> bool:
    (ca, ra), (cb, rb) = a, b
    d = np.linalg.norm(ca[:, :, None, :] - cb[:, None, :, :], axis=-1)
    return bool((d < ra + rb + margin).any())


# ------------------------------------------------------------------------------------------
@dataclass
class World:
    static: Prims
    styles: np.ndarray
    ground: M.GroundModel
    streets: list
    movers: list = field(default_factory=list)
    stats: dict = field(default_factory=dict)

    def dynamic_prims(self, frame: int, camera_xy: np.ndarray, max_depth: float):
        """Primitives of the agents near the camera at ``frame``, their ground-shadow
        polygons, and per primitive the index of the agent in ``movers`` it belongs to."""
        b = PrimBuilder()
        casters = []
        owners: list[int] = []
        sun = M.sun_direction()
        shift = -sun[:2] / sun[2]
        for k, m in enumerate(self.movers):
            x, y, yaw = m.track[frame]
            if np.hypot(x - camera_xy[0], y - camera_xy[1]) > max_depth + 15:
                continue
            first = len(b)
            if m.kind in ("vehicle", "lead"):
                vehicle_prims(b, m.model, x, y, yaw)
                L, W, H = m.model["L"], m.model["W"], m.model["H"]
            elif m.kind == "person":
                person_prims(b, m.model, x, y, yaw, m.phase[frame], m.walking)
                L, W, H = 0.35, 0.5, 1.6 * m.model["k"]
            else:
                cyclist_prims(b, m.model, x, y, yaw, m.phase[frame])
                L, W, H = 1.7, 0.5, 1.7
            owners += [k] * (len(b) - first)
            if np.hypot(x - camera_xy[0], y - camera_xy[1]) < 60:
                casters.append(_shadow_polygon(x, y, yaw, L, W, H * 0.85, shift))
        return b.build(), casters, np.array(owners, np.int64)


def _footprint(x, y, yaw, L, W):
    c, s = np.cos(yaw), np.sin(yaw)
    pts = np.array([[L / 2, W / 2], [-L / 2, W / 2], [-L / 2, -W / 2], [L / 2, -W / 2]])
    return np.stack([x + c * pts[:, 0] - s * pts[:, 1], y + s * pts[:, 0] + c * pts[:, 1]], axis=1)


def _convex_hull_ccw(pts: np.ndarray) -> np.ndarray:
    hull = cv2.convexHull(pts.astype(np.float32)).reshape(-1, 2).astype(float)
    area = np.sum(hull[:, 0] * np.roll(hull[:, 1], -1) - np.roll(hull[:, 0], -1) * hull[:, 1])
    return hull if area > 0 else hull[::-1]


def _shadow_polygon(x, y, yaw, L, W, H, shift):
    fp = _footprint(x, y, yaw, L, W)
    return _convex_hull_ccw(np.concatenate([fp, fp + H * shift[None, :]]))


# ------------------------------------------------------------------------------------------
def shadow_shift() -> np.ndarray:
    """Where the sun puts the shadow of a point 1 m above the ground, relative to its foot (x, y)."""
    sun = M.sun_direction()
    return -sun[:2] / sun[2]


@dataclass
class Layout:
    """What the placers of the static scene share, in the order they run: the streets and the
    route to keep clear, the primitives so far, the building footprints, the shadow casters, the
    trees, the counts; every draw comes from ``rng``, so the order of the placers is the scene."""

    route: Route
    streets: list[Street]
    rng: np.random.Generator
    b: PrimBuilder = field(default_factory=PrimBuilder)
    stats: dict = field(default_factory=lambda: dict(buildings=0, trees=0, poles=0, signs=0, parked_vehicles=0))
    footprints: list[tuple] = field(default_factory=list)  # building AABBs (x0, y0, x1, y1)
    shadow_polys: list[tuple[np.ndarray, int]] = field(default_factory=list)
    tree_pos: list[tuple] = field(default_factory=list)    # (street, arc length) of each tree
    shift: np.ndarray = field(default_factory=shadow_shift)  # a shadow's ground offset per metre of height

    def clear_of_route(self, pts, clearance) -> bool:
        return bool((self.route.distance_to(pts[:, 0], pts[:, 1]) > clearance).all())

    def in_street_bands(self, x0, y0, x1, y1, margin=0.0) -> bool:
        W, SW = ROAD_HALF, SIDEWALK
        for st in self.streets:
            if st.kind == "y":
                lo, hi = y0, y1
            else:
                lo, hi = x0, x1
            if lo < st.coord + W + SW - margin and hi > st.coord - W - SW + margin:
                return True
        return False

    def overlaps(self, x0, y0, x1, y1) -> bool:
        for (a0, b0, a1, b1) in self.footprints:
            if x0 < a1 and x1 > a0 and y0 < b1 and y1 > b0:
                return True
        return False


def near_crossing(st: Street, a: float, dist: float) -> bool:
    return any(abs(a - ac) < dist for ac in st.crossings)


def build_world(conf, route: Route, cam_s: np.ndarray, cam_track: np.ndarray,
                rng: np.random.Generator) -> World:
    """Static scene plus moving agents for a camera track (arc lengths and x, y, heading per frame)."""
    streets = make_streets(route)
    styles = make_styles(rng, int(conf.facade_styles))
    lay = Layout(route, streets, rng)
    place_buildings(lay, conf, styles)
    place_trees(lay, conf)
    place_poles_and_signs(lay)
    place_parked_vehicles(lay, conf)
    ground = make_ground(lay)
    stats = lay.stats
    world = World(lay.b.build(), styles, ground, streets, stats=stats)
    world.movers = make_movers(conf, route, cam_s, cam_track, streets, rng)
    stats["moving_vehicles"] = sum(m.kind == "vehicle" for m in world.movers)
    stats["pedestrians"] = sum(m.kind == "person" for m in world.movers)
    stats["cyclists"] = sum(m.kind == "cyclist" for m in world.movers)
    stats["lead_vehicle"] = any(m.kind == "lead" for m in world.movers)
    return world


def place_buildings(lay: Layout, conf, styles: np.ndarray) -> None:
    """Facades along both sides of every street, whole bays wide, clear of the street bands and of
    each other; a gable roof on some, a hedge before those set back."""
    rng, b, W, SW = lay.rng, lay.b, ROAD_HALF, SIDEWALK
    for st in lay.streets:
        for side in (-1, 1):
            a = st.span[0] + rng.uniform(0, 5)
            while a < st.span[1]:
                placed = False
                style = int(rng.integers(len(styles)))
                bay = float(styles[style, M.S["bay"]])
                setback = 0.0 if rng.random() < 0.75 else float(rng.uniform(3.0, 6.0))
                depth = float(rng.uniform(10.0, 16.0))
                floors = int(rng.integers(2, 7))
                height = float(styles[style, M.S["ground_h"]] + floors * styles[style, M.S["floor_h"]] + 0.9)
                for n in range(int(rng.integers(3, 8)), 1, -1):
                    width = n * bay
                    c0 = W + SW + setback
                    c1 = c0 + depth
                    x0, y0 = st.to_world(a, side * c0)
                    x1, y1 = st.to_world(a + width, side * c1)
                    bx0, bx1, by0, by1 = min(x0, x1), max(x0, x1), min(y0, y1), max(y0, y1)
                    if lay.in_street_bands(bx0, by0, bx1, by1, margin=-0.01) or lay.overlaps(bx0, by0, bx1, by1):
                        continue
                    lay.footprints.append((bx0, by0, bx1, by1))
                    cxw, cyw = (bx0 + bx1) / 2, (by0 + by1) / 2
                    # local x along the street, local y across it
                    b.add(BOX, (cxw, cyw, height / 2), rot_z(st.yaw), (width / 2, depth / 2, height / 2),
                          L_BUILDING, M.FACADE, (style,))
                    top = height
                    if rng.random() < conf.gable_roofs:
                        rh = float(depth * rng.uniform(0.25, 0.4))
                        b.add(SHAPE_KIND["gable"], (cxw, cyw, height + rh / 2), rot_z(st.yaw),
                              (width / 2, depth / 2, rh / 2), L_BUILDING, M.ROOF,
                              (rng.uniform(0.15, 0.35), int(rng.integers(1, 2**30)),
                               styles[style, M.S["wall"]]))
                        top = height + rh / 2
                    fp = np.array([[bx0, by0], [bx1, by0], [bx1, by1], [bx0, by1]])
                    lay.shadow_polys.append((_convex_hull_ccw(np.concatenate([fp, fp + top * lay.shift])), 0))
                    lay.stats["buildings"] += 1
                    if setback > 0:  # front yard with a hedge along the sidewalk
                        hx, hy = st.to_world(a + width / 2, side * (W + SW + 0.45))
                        hh = float(rng.uniform(0.8, 1.3))
                        b.add(BOX, (float(hx), float(hy), hh / 2), rot_z(st.yaw), (width / 2, 0.35, hh / 2),
                              L_VEG, M.FOLIAGE, (0.22, int(rng.integers(1, 2**30))))
                    a += width + (0.0 if rng.random() < 0.7 else float(rng.uniform(2.0, 7.0)))
                    placed = True
                    break
                if not placed:
                    a += 1.0


def place_trees(lay: Layout, conf) -> None:
    """Rows of one species along some sidewalks (``tree_rows``), clear of the crossings and the route;
    a trunk, a crown of lumps, and its shadow."""
    rng, b, W = lay.rng, lay.b, ROAD_HALF
    species = [(2.7, 2.2, 2.4), (3.3, 1.7, 3.0), (2.5, 2.8, 2.1)]
    for st in lay.streets:
        for side in (-1, 1):
            if rng.random() > conf.tree_rows:
                continue
            sp = species[int(rng.integers(len(species)))]
            spacing = float(rng.uniform(9.0, 13.0))
            a = st.span[0] + rng.uniform(0, spacing)
            while a < st.span[1]:
                aa = a + rng.uniform(-0.8, 0.8)
                a += spacing
                if near_crossing(st, aa, W + FILLET + 2.0):
                    continue
                x, y = st.to_world(aa, side * (W + 1.0))
                if not lay.clear_of_route(np.array([[x, y]]), 2.5):
                    continue
                s = float(rng.uniform(0.85, 1.15))
                th, rx, rz = sp[0] * s, sp[1] * s, sp[2] * s
                rt = 0.12 + 0.04 * s
                b.add(CYLINDER, (x, y, th / 2 + 0.5), I3, (rt, rt, th / 2 + 0.5), L_VEG, M.BARK,
                      (0.2, int(rng.integers(1, 2**30))))
                cz = th + rz * 0.85
                fseed = int(rng.integers(1, 2**30))
                b.add(ELLIPSOID, (x, y, cz), rot_z(rng.uniform(0, np.pi)), (rx * 0.8, rx * 0.75, rz * 0.85),
                      L_VEG, M.FOLIAGE, (0.2, fseed))
                for _ in range(int(rng.integers(3, 6))):  # lumps make an irregular crown
                    az, el = rng.uniform(0, 2 * np.pi), rng.uniform(-0.4, 0.9)
                    off = 0.45 * np.array([np.cos(az) * np.cos(el) * rx, np.sin(az) * np.cos(el) * rx,
                                           np.sin(el) * rz])
                    r3 = rng.uniform(0.45, 0.65)
                    b.add(ELLIPSOID, (x + off[0], y + off[1], cz + off[2]), rot_z(az),
                          (rx * r3, rx * r3 * 0.9, rz * r3 * 0.9), L_VEG, M.FOLIAGE, (0.2, fseed))
                c = np.array([x, y]) + cz * lay.shift
                circ = np.stack([c[0] + rx * np.cos(np.linspace(0, 2 * np.pi, 16, endpoint=False)),
                                 c[1] + rx * 1.3 * np.sin(np.linspace(0, 2 * np.pi, 16, endpoint=False))], 1)
                lay.shadow_polys.append((circ, 110))
                lay.tree_pos.append((st, aa))
                lay.stats["trees"] += 1


def place_poles_and_signs(lay: Layout) -> None:
    """Street lights every 26-34 m on alternating sides (moved off a tree), and a sign before each
    crossing in both directions."""
    rng, b, W = lay.rng, lay.b, ROAD_HALF
    for st in lay.streets:
        a = st.span[0] + rng.uniform(0, 30)
        side = 1
        while a < st.span[1]:
            side = -side
            aa = a
            a += float(rng.uniform(26.0, 34.0))
            if near_crossing(st, aa, W + FILLET + 1.0):
                continue
            if any(t[0] is st and abs(t[1] - aa) < 2.0 for t in lay.tree_pos):
                aa += 3.0
            c = side * (W + 0.45)
            x, y = st.to_world(aa, c)
            hgt = 7.5
            b.add(CYLINDER, (x, y, hgt / 2), I3, (0.08, 0.08, hgt / 2), L_POLE, M.PLAIN, (0.45, 0.02, 7))
            ax, ay = st.to_world(aa, c - side * 0.8)
            b.add(BOX, (ax, ay, hgt - 0.1), rot_z(st.yaw), (0.05, 0.8, 0.05), L_POLE, M.PLAIN,
                  (0.45, 0.02, 8))
            lx, ly = st.to_world(aa, c - side * 1.5)
            b.add(BOX, (lx, ly, hgt - 0.2), rot_z(st.yaw), (0.15, 0.3, 0.08), L_POLE, M.PLAIN, (0.6, 0.02, 9))
            lay.stats["poles"] += 1
        for ac in st.crossings:
            for sgn in (-1, 1):  # approach from a < ac (sgn -1) drives at c < 0, and vice versa
                aa = ac + sgn * (W + 3.2)
                c = sgn * (W + 0.5)
                x, y = st.to_world(aa, c)
                b.add(CYLINDER, (x, y, 1.25), I3, (0.04, 0.04, 1.25), L_POLE, M.PLAIN, (0.5, 0.02, 10))
                b.add(BOX, (x, y, 2.2), rot_z(st.yaw + np.pi / 2), (0.33, 0.02, 0.33), L_SIGN, M.SIGN,
                      (0.85, 0.3, int(rng.integers(1, 2**30))))
                lay.stats["signs"] += 1


def place_parked_vehicles(lay: Layout, conf) -> None:
    """Cars and vans along the curbs of some sides (``parking_sides``, ``parking_occupancy``), clear of
    the crossings and of the route."""
    rng = lay.rng
    for st in lay.streets:
        for side in (-1, 1):
            if rng.random() > conf.parking_sides:
                continue
            a = st.span[0] + rng.uniform(0, 5)
            while a < st.span[1]:
                v = sample_vehicle(rng, p=(0.72, 0.28, 0.0, 0.0))
                gap = float(rng.uniform(0.4, 1.3))
                if rng.random() > conf.parking_occupancy:
                    a += 5.5
                    continue
                ac = a + v["L"] / 2
                a += v["L"] + gap
                if near_crossing(st, ac, ROAD_HALF + FILLET + 1.0 + v["L"] / 2):  # >= 5 m from the cross curb
                    continue
                # near the curb: the inner side stays >= 2.75 m from the centre line (clear of a bus)
                c = side * (ROAD_HALF - 0.1 - v["W"] / 2 - rng.uniform(0.0, 0.15))
                x, y = st.to_world(ac, c)
                yaw = st.yaw + (0.0 if side < 0 else np.pi) + rng.normal(0, 0.02)
                fp = _footprint(float(x), float(y), yaw, v["L"], v["W"])
                if not lay.clear_of_route(np.concatenate([fp, (fp + np.roll(fp, 1, 0)) / 2]), 1.3):
                    continue
                vehicle_prims(lay.b, v, float(x), float(y), yaw)
                lay.shadow_polys.append((_convex_hull_ccw(np.concatenate([fp, fp + 0.85 * v["H"] * lay.shift])), 0))
                lay.stats["parked_vehicles"] += 1


def make_ground(lay: Layout) -> M.GroundModel:
    """The ground (streets, intersections, lanes), manhole covers in the driving lanes, and the
    shadows of everything placed so far."""
    rng, route, W = lay.rng, lay.route, ROAD_HALF
    ground = M.GroundModel(streets=[(s.kind, s.coord) for s in lay.streets],
                           intersections=[(route.street_b_x, 0.0), (route.street_c_x, 0.0)],
                           road_half=W, sidewalk=SIDEWALK, fillet=FILLET, lane=LANE,
                           seed=int(rng.integers(1, 2**30)))
    holes = []
    for st in lay.streets:
        for a in np.arange(st.span[0], st.span[1], 22.0):
            aa = a + rng.uniform(0, 10)
            if near_crossing(st, aa, W + 0.5):
                continue
            holes.append(st.to_world(aa, rng.choice([-1, 1]) * rng.uniform(0.8, 2.6)))
    ground.manholes = np.array(holes, float).reshape(-1, 2)
    _shadow_map(ground, lay.shadow_polys)
    return ground


def _shadow_map(ground: M.GroundModel, polys, res=0.1) -> None:
    """Rasterise the ground shadows of static objects (sun fixed) into a light-fraction map."""
    pts = np.concatenate([p for p, _ in polys]) if polys else np.zeros((1, 2))
    lo = pts.min(axis=0) - 5
    hi = pts.max(axis=0) + 5
    size = np.ceil((hi - lo) / res).astype(int)
    m = np.full((size[1], size[0]), 255, np.uint8)
    soft = np.full_like(m, 255)  # partial shadows (tree crowns): darkest value wins
    for poly, val in polys:
        q = np.round((poly - lo) / res * 4).astype(np.int32)  # 2 bits of sub-pixel precision
        if val == 0:
            cv2.fillConvexPoly(m, q, 0, lineType=cv2.LINE_AA, shift=2)
        else:
            cv2.fillConvexPoly(soft, q, int(val), lineType=cv2.LINE_AA, shift=2)
    np.minimum(m, soft, out=m)
    m = cv2.GaussianBlur(m, (0, 0), 1.5)
    ground.shadow = m
    ground.shadow_origin = (float(lo[0]), float(lo[1]))
    ground.shadow_res = res


def make_movers(conf, route: Route, cam_s, cam_track, streets, rng) -> list[Mover]:
    n = len(cam_track)
    t = np.arange(n) / float(conf.fps)
    movers: list[Mover] = []
    cam_car = _circles(cam_track, 4.5, 1.85)
    vehicles = [cam_car]
    people: list = []
    length = route.length

    if conf.lead_vehicle:
        ph1, ph2 = rng.uniform(0, 2 * np.pi, 2)
        gap = 11.5 + 3.5 * np.sin(2 * np.pi * t / 23 + ph1) + 1.0 * np.sin(2 * np.pi * t / 7 + ph2)  # 7-16 m
        x, y, h = route.at(np.asarray(cam_s) + gap)
        track = np.stack([x, y, h], axis=1)
        v = sample_vehicle(rng, p=(0.8, 0.2, 0, 0))
        movers.append(Mover("lead", v, track))
        vehicles.append(_circles(track, v["L"], v["W"]))

    def target(m, dmin, dmax):
        cx, cy, ch = cam_track[m]
        dist = rng.uniform(dmin, dmax)
        return cx + dist * np.cos(ch), cy + dist * np.sin(ch), ch

    def nearest_street(px, py):
        best = None
        for st in streets:
            a, c = st.to_street(px, py)
            if best is None or abs(c) < best[2]:
                best = (st, float(a), abs(float(c)))
        return best

    def straight_track(st, a_m, m, c, direction, speed):
        a = a_m + direction * speed * (t - t[m])
        x, y = st.to_world(a, np.full(n, c))
        yaw = np.full(n, st.yaw + (0.0 if direction > 0 else np.pi))
        return np.stack([x, y, yaw], axis=1), a

    n_veh = int(round(conf.moving_vehicles_per_100m * length / 100))
    attempts = 0
    count = 0
    while count < n_veh and attempts < 30 * max(n_veh, 1):
        attempts += 1
        m = int(rng.integers(n))
        px, py, ch = target(m, 12, 80)
        st, a_m, _ = nearest_street(px, py)
        along = np.cos(ch - st.yaw)
        if abs(along) > 0.5:  # on the camera's street: oncoming
            direction = -1.0 if along > 0 else 1.0
        else:
            direction = float(rng.choice([-1.0, 1.0]))
        c = -direction * LANE / 2
        v = sample_vehicle(rng, p=(0.72, 0.14, 0.07, 0.07))
        speed = float(rng.uniform(6.0, 11.0))
        track, _ = straight_track(st, a_m, m, c, direction, speed)
        circ = _circles(track, v["L"], v["W"])
        if any(_collides(circ, o, 0.6) for o in vehicles):
            continue
        movers.append(Mover("vehicle", v, track))
        vehicles.append(circ)
        count += 1

    def sidewalk_agent(kind, dmin, dmax, c_range, speed_range, standing_p):
        for _ in range(40):
            m = int(rng.integers(n))
            px, py, ch = target(m, dmin, dmax)
            st, a_m, _ = nearest_street(px, py)
            side = float(rng.choice([-1.0, 1.0]))
            c = side * (ROAD_HALF + rng.uniform(*c_range))
            standing = rng.random() < standing_p
            speed = 0.0 if standing else float(rng.uniform(*speed_range))
            direction = float(rng.choice([-1.0, 1.0]))
            track, a = straight_track(st, a_m, m, c, direction, speed)
            if standing:
                track[:, 2] = rng.uniform(0, 2 * np.pi)
            if kind == "person":
                circ = _circles(track, 0.4, 0.5)
            else:
                circ = _circles(track, 1.8, 0.6)
            if any(_collides(circ, o, 0.3) for o in people) or any(_collides(circ, o, 0.8) for o in vehicles):
                continue
            stride = 1.4 if kind == "person" else 5.5
            phase = rng.uniform(0, 2 * np.pi) + 2 * np.pi * speed * t / stride
            model = sample_person(rng)
            people.append(circ)
            return Mover(kind, model, track, phase, walking=not standing)
        return None

    for kind, density, args in (
            ("person", conf.pedestrians_per_100m, (4, 60, (2.3, 3.1), (0.9, 1.6), 0.25)),
            ("cyclist", conf.cyclists_per_100m, (8, 60, (1.55, 1.85), (3.5, 5.5), 0.0))):
        for _ in range(int(round(density * length / 100))):
            mv = sidewalk_agent(kind, *args)
            if mv is not None:
                movers.append(mv)
    return movers
