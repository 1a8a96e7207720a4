"""Surface appearance: procedural albedo per material, Lambertian sun + sky light, haze, sky.

Textures are functions of a primitive's local hit point (so moving objects carry
their texture) or, for the ground, of world x, y. All detail is band-limited by the
pixel footprint (see :mod:`.textures`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .prims import BOX, CYLINDER, ELLIPSOID, Prims
from .render import GROUND, SKY, Hits
from .textures import F32, cell_hash, fbm2, fbm3, hash2, pulse, step

# Material ids (Prims.material) and their parameters (Prims.params columns).
FACADE = 1      # [style index]
PLAIN = 2       # [albedo, noise amplitude, seed]
BARK = 3        # [albedo, seed]
FOLIAGE = 4     # [albedo, seed]
CAR_BODY = 5    # [paint, seed]
CABIN = 6       # [paint, glass, seed, window bottom (m above box bottom), window margin (m)]
WHEEL = 7       # [tyre, rim]
CLOTH = 8       # [albedo, seed]
SKIN = 9        # [skin, hair]
SIGN = 10       # [face albedo, border albedo, seed]
BUS = 11        # [paint, glass, seed]
CARGO = 12      # [albedo, seed]

# Cityscapes trainIds used by the ground.
ROAD, SIDEWALK, TERRAIN, SKY_LABEL = 0, 1, 9, 10

SUN_AZIMUTH_DEG, SUN_ELEVATION_DEG = 35.0, 42.0
AMBIENT, SUN = 0.42, 0.62
HAZE_DISTANCE = 450.0
HORIZON = 0.86


def sun_direction() -> np.ndarray:
    az, el = np.radians(SUN_AZIMUTH_DEG), np.radians(SUN_ELEVATION_DEG)
    return np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


# Facade style table columns.
STYLE_FIELDS = ("bay", "floor_h", "ground_h", "win_w", "win_h", "sill", "wall", "wall_type",
                "frame", "glass", "ground_type", "mullion", "ledge", "seed", "curtains", "sign")
S = {name: i for i, name in enumerate(STYLE_FIELDS)}


@dataclass
class GroundModel:
    """Axis-aligned streets (the route's A, B, C) and their intersections."""

    streets: list  # (kind, coordinate): ("y", y0) street along x at y = y0; ("x", x0) along y
    intersections: list  # (x, y)
    road_half: float = 5.5
    sidewalk: float = 3.5
    fillet: float = 6.0
    lane: float = 3.5
    seed: int = 0
    shadow: np.ndarray | None = None  # uint8 light fraction map (255 = sunlit)
    shadow_origin: tuple = (0.0, 0.0)
    shadow_res: float = 0.1
    manholes: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


# ------------------------------------------------------------------------------------------
# ground
def street_coords(kind, coord, x, y):
    """(along, across) coordinates of points in a street's frame (across > 0 on its left)."""
    if kind == "y":
        return x, y - F32(coord)
    return y, F32(coord) - x


def ground_albedo(x: np.ndarray, y: np.ndarray, f: np.ndarray, g: GroundModel):
    """Albedo and label of ground points (world x, y), footprint f (m / pixel)."""
    W, SW = F32(g.road_half), F32(g.sidewalk)
    n = x.shape[0]
    d = np.full(n, np.inf, F32)
    best_c = np.full(n, np.inf, F32)
    pa = np.zeros(n, F32)
    pc = np.zeros(n, F32)
    prim_street = np.zeros(n, np.int8)
    for k, (kind, coord) in enumerate(g.streets):
        a, c = street_coords(kind, coord, x, y)
        ac = np.abs(c)
        better = ac < best_c
        best_c = np.where(better, ac, best_c)
        pa = np.where(better, a, pa)
        pc = np.where(better, c, pc)
        prim_street = np.where(better, k, prim_street)
        d = np.minimum(d, ac - W)
    in_junction = np.zeros(n, bool)
    rc = F32(g.fillet)
    for xi, yi in g.intersections:
        dx, dy = np.abs(x - F32(xi)), np.abs(y - F32(yi))
        corner = (dx < W + rc) & (dy < W + rc) & (dx > W) & (dy > W)
        dc = rc - np.hypot(dx - W - rc, dy - W - rc)
        d = np.where(corner, dc, d)
        in_junction |= (dx < W + 0.5) & (dy < W + 0.5)
    road = d < 0
    side = (d >= 0) & (d < SW)
    label = np.where(road, ROAD, np.where(side, SIDEWALK, TERRAIN)).astype(np.uint8)
    alb = np.zeros(n, F32)
    seed = g.seed

    # --- asphalt ------------------------------------------------------------------------
    r = np.nonzero(road)[0]
    if len(r):
        xr, yr, fr, ar, cr = x[r], y[r], f[r], pa[r], pc[r]
        al = 0.30 + fbm2(xr, yr, seed + 1, fr, (0.03, 0.06, 0.12, 0.25, 0.5, 1.0),
                         (0.10, 0.10, 0.09, 0.07, 0.05, 0.04))
        al += fbm2(xr, yr, seed + 2, fr, (3.0, 7.0, 15.0), (0.07, 0.07, 0.05))
        # repaired patches: one rectangle in some 6 m x 2.5 m cells of each street frame
        cu, cv = np.floor(ar / 6.0), np.floor(cr / 2.5)
        hp = hash2(cu, cv, seed + 3)
        pu0 = 0.5 + 2.5 * hash2(cu, cv, seed + 4)
        pv0 = 0.2 + 1.0 * hash2(cu, cv, seed + 5)
        lu, lv = ar - cu * 6.0, cr - cv * 2.5
        patch = pulse(lu, np.inf, pu0, pu0 + 1.2 + 2.0 * hp, fr) * pulse(lv, np.inf, pv0, pv0 + 0.6 + hp, fr)
        al += np.where(hp < 0.18, -0.06 + 0.12 * hash2(cu, cv, seed + 6), 0.0).astype(F32) * patch
        # manhole covers
        for mx, my in g.manholes:
            dd = np.hypot(xr - F32(mx), yr - F32(my))
            near = dd < 0.45
            if near.any():
                ring = pulse(dd, np.inf, 0.0, 0.32, fr)
                grid = 0.5 + 0.5 * pulse(xr + yr, 0.12, 0.0, 0.05, fr)
                al = np.where(near, al * (1 - ring) + ring * (0.16 + 0.12 * grid), al)
        # markings (not inside junction squares)
        mark = np.zeros(len(r), F32)
        mark = np.maximum(mark, pulse(cr, np.inf, -0.06, 0.06, fr) * pulse(ar, 9.0, 0.0, 3.0, fr))
        ac = np.abs(cr)
        mark = np.maximum(mark, pulse(ac, np.inf, 3.44, 3.56, fr))
        for xi, yi in g.intersections:
            for k, (kind, coord) in enumerate(g.streets):
                ai = xi if kind == "y" else yi
                on = prim_street[r] == k
                if not on.any():
                    continue
                da = ar - F32(ai)
                ada = np.abs(da)
                zebra = (pulse(ada, np.inf, g.road_half + 1.0, g.road_half + 4.0, fr)
                         * pulse(cr + W, 1.0, 0.2, 0.7, fr) * pulse(ac, np.inf, 0.0, g.road_half - 0.3, fr))
                incoming = np.where(da < 0, (cr < 0) & (cr > -g.lane), (cr > 0) & (cr < g.lane))
                stop = pulse(ada, np.inf, g.road_half + 4.6, g.road_half + 5.0, fr) * incoming
                mark = np.maximum(mark, np.where(on, np.maximum(zebra, stop), 0.0).astype(F32))
        mark *= ~in_junction[r]
        wear = 0.78 + fbm2(xr, yr, seed + 7, fr, (0.05, 0.15, 0.4), (0.25, 0.2, 0.15))
        alb[r] = np.clip(al, 0.05, 1) * (1 - mark) + mark * wear

    # --- sidewalk: curb stones and paving tiles -----------------------------------------
    s = np.nonzero(side)[0]
    if len(s):
        xs, ys, fs, as_, ds = x[s], y[s], f[s], pa[s], d[s]
        curb = 1 - step(ds, 0.25, fs)
        tile = 0.35
        joints = (pulse(as_, tile, 0.0, 0.015, fs) + pulse(ds, tile, 0.0, 0.015, fs)).clip(0, 1)
        th = cell_hash(as_, ds, tile, tile, seed + 11)
        al = 0.50 + 0.07 * (th - 0.5) + fbm2(xs, ys, seed + 12, fs, (0.02, 0.05, 0.1, 0.3, 1.5, 4.0),
                                             (0.05, 0.06, 0.05, 0.04, 0.06, 0.06))
        al = al * (1 - 0.45 * joints)
        cj = pulse(as_, 1.0, 0.0, 0.02, fs)
        cal = (0.62 + fbm2(xs, ys, seed + 13, fs, (0.03, 0.1, 0.3), (0.06, 0.05, 0.04))) * (1 - 0.4 * cj)
        cal = cal * (1 - 0.35 * pulse(ds, np.inf, 0.0, 0.04, fs))  # curb face shadow line
        alb[s] = curb * cal + (1 - curb) * al

    # --- terrain (grass) ----------------------------------------------------------------
    t = np.nonzero(~road & ~side)[0]
    if len(t):
        xt, yt, ft = x[t], y[t], f[t]
        alb[t] = 0.24 + fbm2(xt, yt, seed + 21, ft, (0.03, 0.07, 0.15, 0.4, 1.2, 3.0),
                             (0.14, 0.14, 0.12, 0.08, 0.07, 0.06))
    return np.clip(alb, 0.02, 1.0), label


def ground_light(x, y, g: GroundModel) -> np.ndarray:
    """Sun visibility (0..1) of ground points from the static shadow map (bilinear)."""
    if g.shadow is None:
        return np.ones(x.shape, F32)
    H, W = g.shadow.shape
    fx = (x - F32(g.shadow_origin[0])) / F32(g.shadow_res) - 0.5
    fy = (y - F32(g.shadow_origin[1])) / F32(g.shadow_res) - 0.5
    x0 = np.floor(fx)
    y0 = np.floor(fy)
    wx, wy = (fx - x0).astype(F32), (fy - y0).astype(F32)
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 < W - 1) & (y0 < H - 1)
    x0c, y0c = np.clip(x0, 0, W - 2), np.clip(y0, 0, H - 2)
    m = g.shadow
    v = ((m[y0c, x0c] * (1 - wx) + m[y0c, x0c + 1] * wx) * (1 - wy)
         + (m[y0c + 1, x0c] * (1 - wx) + m[y0c + 1, x0c + 1] * wx) * wy) * F32(1 / 255)
    return np.where(inside, v, F32(1)).astype(F32)


# ------------------------------------------------------------------------------------------
# primitives
def face_uv(lx, ly, lz, face, half):
    """Face coordinates (m from the face's lower/left edge) of box hits."""
    ax = face // 2
    u = np.where(ax == 0, ly + half[:, 1], lx + half[:, 0])
    v = np.where(ax == 2, ly + half[:, 1], lz + half[:, 2])
    return u.astype(F32), v.astype(F32)


def facade_albedo(u, v, face, half, style, f, styles):
    st = styles[style]
    col = lambda name: st[:, S[name]]  # noqa: E731
    bay, fh, gh = col("bay"), col("floor_h"), col("ground_h")
    ww, wh, sill = col("win_w"), col("win_h"), col("sill")
    seed = col("seed").astype(np.int64)
    top = 2 * half[:, 2]
    wall_type = col("wall_type")
    # wall
    wall = col("wall") + fbm2(u, v, seed, f, (0.02, 0.05, 0.1, 0.25, 0.6), (0.05, 0.06, 0.05, 0.04, 0.04))
    wall += fbm2(u, v, seed + 1, f, (2.0, 5.0), (0.06, 0.06))  # stains, weathering
    brick = wall_type == 1
    if brick.any():
        bh, bw = F32(0.15), F32(0.5)
        row = np.floor(v / bh)
        ub = u + (row % 2) * bw * 0.5
        mortar = np.maximum(pulse(v, bh, 0.0, 0.025, f), pulse(ub, bw, 0.0, 0.025, f))
        bhash = hash2(np.floor(ub / bw), row, seed + 2)
        bricked = wall * (0.9 + 0.2 * bhash) * (1 - 0.35 * mortar)
        wall = np.where(brick, bricked, wall)
    panel = wall_type == 2
    if panel.any():
        seams = np.maximum(pulse(u, bay, 0.0, 0.03, f), pulse(v, fh / 2, 0.0, 0.03, f))
        ph = cell_hash(u, v, bay, fh / 2, seed + 3)
        paneled = wall * (0.93 + 0.14 * ph) * (1 - 0.4 * seams)
        wall = np.where(panel, paneled, wall)
    alb = wall
    # upper-floor windows
    vf = v - gh
    a_u = (bay - ww) / 2
    upper = step(v, gh, f) * (1 - step(v, top - 0.9, f))
    win = pulse(u, bay, a_u, a_u + ww, f) * pulse(vf, fh, sill, sill + wh, f) * upper
    fw = F32(0.08)
    frame = (pulse(u, bay, a_u - fw, a_u + ww + fw, f) * pulse(vf, fh, sill - 1.5 * fw, sill + wh + fw, f)
             * upper - win).clip(0, 1)
    ci, ri = np.floor(u / bay), np.floor(vf / fh)
    h1 = hash2(ci, ri, seed + 4)
    h2 = hash2(ci, ri, seed + 5)
    h3 = hash2(ci, ri, seed + 6)
    glass = col("glass") * (0.55 + 0.9 * h1) + fbm2(u, v, seed + 7, f, (0.3, 0.8, 2.0), (0.10, 0.12, 0.10))
    wrel = vf - ri * fh - sill  # height inside the window
    curtain = (h2 < col("curtains")) * step(wrel, wh * (0.75 - 0.55 * h3), f)
    glass = glass * (1 - curtain) + curtain * (0.55 + 0.3 * h3)
    mull = col("mullion")
    urel = u - ci * bay - a_u
    bar_v = pulse(urel, np.inf, ww / 2 - 0.03, ww / 2 + 0.03, f)
    bar_h = pulse(wrel, np.inf, 0.68 * wh - 0.03, 0.68 * wh + 0.03, f)
    bars = np.where(mull == 1, np.maximum(bar_v, bar_h), np.where(mull == 2, bar_v, 0.0)).astype(F32)
    glass = glass * (1 - bars) + bars * col("frame")
    alb = alb * (1 - frame) + frame * col("frame")
    alb = alb * (1 - win) + win * glass
    # floor ledges and cornice
    ledge = pulse(vf + 0.1, fh, 0.0, 0.16, f) * upper * col("ledge")
    alb = alb * (1 - ledge) + ledge * np.minimum(col("wall") + 0.15, 0.95)
    cornice = pulse(v, np.inf, top - 0.55, top - 0.25, f)
    alb = alb * (1 - cornice) + cornice * np.minimum(col("wall") * 1.2 + 0.05, 0.95)
    # ground floor
    gtype = col("ground_type")
    gfl = 1 - step(v, gh, f)
    bi = np.floor(u / bay)
    hb = hash2(bi, np.zeros_like(bi), seed + 8)
    door = hb < 0.22
    urb = u - bi * bay
    shop_win = pulse(urb, np.inf, 0.12 * bay, 0.88 * bay, f) * pulse(v, np.inf, 0.55, gh - 0.75, f)
    shop_glass = 0.10 + 0.12 * hb + fbm2(u, v, seed + 9, f, (0.15, 0.4, 1.0), (0.12, 0.12, 0.1))
    door_m = pulse(urb, np.inf, 0.3 * bay, 0.7 * bay, f) * pulse(v, np.inf, 0.0, 2.3, f) * door
    sign_band = pulse(v, np.inf, gh - 0.62, gh - 0.15, f)
    pair = np.floor(u / (2 * bay))
    letters = (cell_hash(u, v, 0.22, 0.16, seed + 10, 0.0, gh - 0.62) > 0.45) * pulse(
        v, np.inf, gh - 0.54, gh - 0.23, f) * (hash2(pair, pair, seed + 11) > 0.3)
    sign_alb = (0.25 + 0.6 * hash2(pair, pair, seed + 12)) * (1 - 0.7 * letters)
    shop = alb * 0 + col("wall") * 0.8 + fbm2(u, v, seed + 13, f, (0.05, 0.2), (0.05, 0.05))
    shop = shop * (1 - shop_win) + shop_win * shop_glass
    shop = np.where(door, shop * (1 - door_m) + door_m * (0.15 + 0.1 * hb), shop)
    shop = shop * (1 - sign_band) + sign_band * sign_alb
    plinth_alb = alb * (1 - pulse(v, np.inf, 0.0, 0.8, f) * 0.35)
    g_alb = np.where(gtype == 0, shop, plinth_alb)
    if (gtype == 1).any():  # windows on the ground floor too
        gw = pulse(u, bay, a_u, a_u + ww, f) * pulse(v, np.inf, gh - wh - 0.6, gh - 0.6, f)
        g_alb = np.where(gtype == 1, g_alb * (1 - gw) + gw * glass, g_alb)
    alb = alb * (1 - gfl) + gfl * g_alb
    roof = 0.28 + fbm2(u, v, seed + 14, f, (0.05, 0.2, 1.0), (0.08, 0.06, 0.05))
    return np.where(face >= 4, roof, alb)


def prim_albedo(mat: int, kind, lx, ly, lz, face, half, params, f, styles):
    """Albedo of hits on primitives of one material."""
    p = params
    seed = p[:, 2].astype(np.int64) if mat in (PLAIN, CABIN, SIGN, BUS) else p[:, 1].astype(np.int64)
    if mat in (FACADE, CAR_BODY, CABIN, SIGN, BUS, CARGO, PLAIN):
        u, v = face_uv(lx, ly, lz, face, half)
    if mat == FACADE:
        return facade_albedo(u, v, face, half, p[:, 0].astype(np.int64), f, styles)
    if mat == PLAIN:
        return p[:, 0] + p[:, 1] * 4 * fbm2(u + lz, v + lx, seed, f, (0.03, 0.08, 0.2, 0.5), (0.3, 0.3, 0.25, 0.2))
    if mat == BARK:
        ang = np.arctan2(ly, lx) * half[:, 0]
        return p[:, 0] + fbm2(ang * 3, lz * 0.6, seed, f, (0.05, 0.1, 0.25), (0.15, 0.12, 0.08))
    if mat == FOLIAGE:
        n = fbm3(lx, ly, lz, seed, f, (0.07, 0.15, 0.3, 0.6, 1.2), (0.55, 0.45, 0.35, 0.25, 0.2))
        return np.clip(p[:, 0] * (1 + 1.6 * n), 0.02, 1)
    if mat == CAR_BODY:
        L, Wd, Hh = 2 * half[:, 0], 2 * half[:, 1], 2 * half[:, 2]
        alb = p[:, 0] + fbm2(u, v, seed, f, (0.05, 0.3, 1.0), (0.03, 0.04, 0.05))
        bumper = 1 - step(v, 0.16, f)
        alb = alb * (1 - bumper) + bumper * 0.12
        side = (face == 2) | (face == 3)
        seam = np.maximum(pulse(u, np.inf, 0.36 * L, 0.37 * L, f), pulse(u, np.inf, 0.63 * L, 0.64 * L, f))
        crease = pulse(v, np.inf, 0.44 * Hh, 0.46 * Hh, f)
        handle = pulse(u, np.inf, 0.45 * L, 0.52 * L, f) * pulse(v, np.inf, 0.6 * Hh, 0.68 * Hh, f)
        sidem = np.maximum(np.maximum(seam * 0.6, crease * 0.3), handle * 0.5) * side
        alb = alb * (1 - sidem) + sidem * 0.1
        front, back = face == 1, face == 0
        lamp = ((pulse(u, np.inf, 0.08 * Wd, 0.28 * Wd, f) + pulse(u, np.inf, 0.72 * Wd, 0.92 * Wd, f))
                * pulse(v, np.inf, 0.55 * Hh, 0.85 * Hh, f))
        plate = pulse(u, np.inf, 0.38 * Wd, 0.62 * Wd, f) * pulse(v, np.inf, 0.25 * Hh, 0.45 * Hh, f)
        chars = (cell_hash(u, v, 0.05, 0.08, seed + 1) > 0.5) * pulse(v, np.inf, 0.29 * Hh, 0.41 * Hh, f)
        grille = pulse(u, np.inf, 0.32 * Wd, 0.68 * Wd, f) * pulse(v, np.inf, 0.5 * Hh, 0.8 * Hh, f)
        alb = np.where(front, alb * (1 - lamp) + lamp * 0.85, alb)
        alb = np.where(front, alb * (1 - grille) + grille * 0.08, alb)
        alb = np.where(back, alb * (1 - lamp) + lamp * 0.3, alb)
        pl = plate * (front | back)
        alb = alb * (1 - pl) + pl * (0.85 - 0.7 * chars)
        return alb
    if mat == CABIN:
        Wd, Hh = 2 * half[:, 1], 2 * half[:, 2]
        L = 2 * half[:, 0]
        v0, m = p[:, 3], p[:, 4]
        width = np.where(face // 2 == 0, Wd, L)
        win = pulse(u, np.inf, m, width - m, f) * pulse(v, np.inf, v0, Hh - 0.06, f)
        side = (face == 2) | (face == 3)
        pillar = pulse(u, np.inf, 0.5 * L - 0.06, 0.5 * L + 0.06, f) * side
        win = (win - pillar).clip(0, 1)
        glass = p[:, 1] + fbm2(u + lx, v, seed, f, (0.1, 0.3, 0.8), (0.12, 0.14, 0.12))
        paint = p[:, 0] + fbm2(u, v, seed + 1, f, (0.1, 0.5), (0.03, 0.04))
        alb = paint * (1 - win) + win * glass
        return np.where(face >= 4, paint, alb)
    if mat == WHEEL:
        r = np.hypot(lx, ly) / half[:, 0]
        cap = face > 0
        rim = pulse(r, np.inf, 0.0, 0.62, f / half[:, 0]) * cap
        hub = pulse(r, np.inf, 0.0, 0.18, f / half[:, 0]) * cap
        alb = p[:, 0] * (1 - rim) + rim * p[:, 1]
        return alb * (1 - hub) + hub * 0.25
    if mat == CLOTH:
        return p[:, 0] + fbm2(lx + ly, lz, seed, f, (0.03, 0.08, 0.2), (0.06, 0.06, 0.05))
    if mat == SKIN:
        front = lx > 0.3 * half[:, 0]
        hair = np.where(front, step(lz, 0.55 * half[:, 2], f), step(lz, -0.1 * half[:, 2], f))
        return p[:, 0] * (1 - hair) + hair * p[:, 1]
    if mat == SIGN:
        Wd, Hh = 2 * half[:, 0], 2 * half[:, 2]
        front = face // 2 == 1
        border = 1 - pulse(u, np.inf, 0.07, Wd - 0.07, f) * pulse(v, np.inf, 0.07, Hh - 0.07, f)
        sym = (cell_hash(u, v, 0.12, 0.12, seed) > 0.55) * pulse(u, np.inf, 0.18, Wd - 0.18, f) \
            * pulse(v, np.inf, 0.18, Hh - 0.18, f)
        alb = p[:, 0] * (1 - border) + border * p[:, 1]
        alb = alb * (1 - sym) + sym * 0.08
        return np.where(front, alb, 0.45)
    if mat == BUS:
        L, Wd, Hh = 2 * half[:, 0], 2 * half[:, 1], 2 * half[:, 2]
        side = face // 2 == 1
        paint = p[:, 0] + fbm2(u, v, seed, f, (0.1, 0.4, 1.5), (0.03, 0.04, 0.05))
        band = pulse(v, np.inf, 0.42 * Hh, 0.92 * Hh, f)
        pillars = pulse(u, 1.35, 0.0, 0.12, f)
        win = np.where(side, band * (1 - pillars), pulse(v, np.inf, 0.3 * Hh, 0.92 * Hh, f)
                       * pulse(u, np.inf, 0.1, Wd - 0.1, f)) * (face < 4)
        doors = pulse(u, np.inf, 0.15 * L, 0.25 * L, f) + pulse(u, np.inf, 0.5 * L, 0.6 * L, f)
        door = doors * pulse(v, np.inf, 0.0, 0.92 * Hh, f) * (face == 3)
        glass = p[:, 1] + fbm2(u + lx, v, seed + 1, f, (0.15, 0.4, 1.0), (0.12, 0.12, 0.1))
        alb = paint * (1 - win) + win * glass
        alb = alb * (1 - door) + door * (glass * 0.8)
        skirt = 1 - step(v, 0.25, f)
        return alb * (1 - skirt) + skirt * 0.1
    if mat == CARGO:
        alb = p[:, 0] + fbm2(u, v, seed, f, (0.05, 0.3, 1.2), (0.03, 0.05, 0.06))
        ribs = pulse(u, 0.6, 0.0, 0.05, f) * (face < 4)
        logo = (face // 2 == 1) * pulse(u, np.inf, 1.0, 3.5, f) * pulse(v, np.inf, 1.2, 2.4, f)
        lt = cell_hash(u, v, 0.3, 0.25, seed + 1) > 0.5
        alb = alb * (1 - 0.25 * ribs)
        return alb * (1 - logo) + logo * np.where(lt, 0.15, 0.8)
    raise ValueError(f"unknown material {mat}")


def prim_normals(kind, lx, ly, lz, face, half, rot):
    """World-frame unit normals of primitive hits."""
    n = np.zeros((len(kind), 3), F32)
    box = kind == BOX
    ax = face.astype(np.int64) // 2
    sign = np.where(face % 2 == 1, 1.0, -1.0).astype(F32)
    idx = np.nonzero(box)[0]
    n[idx, ax[idx]] = sign[idx]
    cyl = np.nonzero(kind == CYLINDER)[0]
    if len(cyl):
        fc = face[cyl]
        r = half[cyl, 0]
        n[cyl, 0] = np.where(fc == 0, lx[cyl] / r, 0)
        n[cyl, 1] = np.where(fc == 0, ly[cyl] / r, 0)
        n[cyl, 2] = np.where(fc == 1, 1.0, np.where(fc == 2, -1.0, 0.0))
    ell = np.nonzero(kind == ELLIPSOID)[0]
    if len(ell):
        h = half[ell]
        n[ell, 0], n[ell, 1], n[ell, 2] = lx[ell] / h[:, 0] ** 2, ly[ell] / h[:, 1] ** 2, lz[ell] / h[:, 2] ** 2
    n = np.einsum("pij,pj->pi", rot, n).astype(F32)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), F32(1e-6))
    return n


def sky_radiance(dx, dy, dz, f, seed):
    """Smooth gradient with faint clouds on a plane 1 km up; dz is 'up', directions unnormalised."""
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    el = np.clip(dz / norm, 0.02, 1.0)
    base = HORIZON + 0.06 - 0.28 * np.clip(el / 0.7, 0, 1)
    k = F32(1000.0) / el
    cx, cy = dx / norm * k, dy / norm * k
    fc = f * k / np.maximum(el, 0.05)
    clouds = fbm2(cx, cy, seed, fc, (60.0, 150.0, 400.0, 1000.0), (0.06, 0.08, 0.08, 0.06))
    return (base + clouds * np.clip(el * 6, 0, 1)).astype(F32)


def shade(hits: Hits, prims: Prims, styles: np.ndarray, ground: GroundModel, fx: float,
          casters: list | None = None, seed: int = 0):
    """Radiance (float32, ~0..1) and trainId label per sub-pixel."""
    depth, pid, face, D, C = hits.depth, hits.pid, hits.face, hits.dirs, hits.origin
    shape = depth.shape
    rad = np.zeros(shape, F32)
    label = np.full(shape, SKY_LABEL, np.uint8)
    dx, dy, dz = D[0].reshape(-1), D[1].reshape(-1), D[2].reshape(-1)
    dep, pidf, facef = depth.reshape(-1), pid.reshape(-1), face.reshape(-1)
    radf, labf = rad.reshape(-1), label.reshape(-1)
    sun = sun_direction().astype(F32)
    dnorm = np.sqrt(dx * dx + dy * dy + dz * dz)
    pix = F32(1.0 / fx)

    # sky
    sk = np.nonzero(pidf == SKY)[0]
    if len(sk):
        radf[sk] = sky_radiance(dx[sk], dy[sk], dz[sk], np.full(len(sk), pix, F32), seed + 101)

    def finish(idx, alb, normal_dot_sun, light, dist):
        lit = AMBIENT + SUN * np.maximum(normal_dot_sun, 0) * light
        haze = np.exp(-dist / F32(HAZE_DISTANCE)).astype(F32)
        radf[idx] = alb * lit * haze + (1 - haze) * F32(HORIZON)

    # ground
    gi = np.nonzero(pidf == GROUND)[0]
    if len(gi):
        t = dep[gi]
        x = F32(C[0]) + t * dx[gi]
        y = F32(C[1]) + t * dy[gi]
        dist = t * dnorm[gi]
        cosi = np.abs(dz[gi]) / dnorm[gi]
        f = dist * pix / np.sqrt(np.maximum(cosi, F32(0.05)))
        alb, lab = ground_albedo(x, y, f, ground)
        light = ground_light(x, y, ground)
        if casters:
            light = light * dynamic_shadow(x, y, casters)
        labf[gi] = lab
        finish(gi, alb, np.full(len(gi), sun[2], F32), light, dist)

    # primitives
    pi = np.nonzero(pidf >= 0)[0]
    if len(pi):
        pp = pidf[pi]
        t = dep[pi]
        hx = F32(C[0]) + t * dx[pi]
        hy = F32(C[1]) + t * dy[pi]
        hz = F32(C[2]) + t * dz[pi]
        rel = np.stack([hx, hy, hz], axis=1) - prims.center[pp].astype(F32)
        rot = prims.rot[pp].astype(F32)
        loc = np.einsum("pji,pj->pi", rot, rel)  # R^T (p - c)
        lx, ly, lz = loc[:, 0], loc[:, 1], loc[:, 2]
        fc = facef[pi]
        half = prims.half[pp].astype(F32)
        kind = prims.kind[pp]
        nrm = prim_normals(kind, lx, ly, lz, fc, half, rot)
        dist = t * dnorm[pi]
        cosi = np.abs(nrm[:, 0] * dx[pi] + nrm[:, 1] * dy[pi] + nrm[:, 2] * dz[pi]) / dnorm[pi]
        f = dist * pix / np.sqrt(np.maximum(cosi, F32(0.05)))
        mats = prims.material[pp]
        alb = np.zeros(len(pi), F32)
        params = prims.params[pp]
        for m in np.unique(mats):
            sel = np.nonzero(mats == m)[0]
            alb[sel] = prim_albedo(int(m), kind[sel], lx[sel], ly[sel], lz[sel], fc[sel], half[sel],
                                   params[sel], f[sel], styles)
        labf[pi] = prims.label[pp]
        ndots = nrm @ sun
        finish(pi, np.clip(alb, 0.02, 1.0), ndots, F32(1.0), dist)
    return rad, label


def dynamic_shadow(x, y, casters) -> np.ndarray:
    """Sun visibility of ground points under moving objects' shadow polygons (convex, CCW)."""
    light = np.ones(x.shape, F32)
    for poly in casters:
        lo, hi = poly.min(axis=0), poly.max(axis=0)
        sel = np.nonzero((x > lo[0]) & (x < hi[0]) & (y > lo[1]) & (y < hi[1]))[0]
        if not len(sel):
            continue
        px, py = x[sel], y[sel]
        inside = np.full(len(sel), np.inf, F32)
        for k in range(len(poly)):
            ax_, ay_ = poly[k]
            bx, by = poly[(k + 1) % len(poly)]
            ex, ey = bx - ax_, by - ay_
            en = np.hypot(ex, ey)
            # signed distance to the edge's line, positive inside (CCW polygon)
            sd = (ex * (py - ay_) - ey * (px - ax_)) / en
            inside = np.minimum(inside, sd.astype(F32))
        shadow = np.clip(inside / 0.25 + 0.5, 0, 1)
        light[sel] = np.minimum(light[sel], 1 - shadow)
    return light
