"""Vectorised numpy ray casting of the ground plane and the primitives of :mod:`.prims`.

Rays go through ``supersample x supersample`` sub-pixel centres of every output
pixel (OpenCV convention: pixel (j, i) is centred at u = j, v = i). Each primitive is
ray-tested only inside the image rectangle that its (near-plane clipped) bounding
box projects to; hits are z-buffered by camera depth. The ray parameter is the
camera-frame depth Z (world ray = R_cw @ ((u - cx) / fx, (v - cy) / fy, 1)).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...sequence import Camera
from .prims import BOX, CONVEX, CYLINDER, SHAPE_PLANES, Prims

F32 = np.float32
NEAR = 0.05
SKY, GROUND = -1, -2

_SIGNS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
_EDGES = np.array([(i, j) for i in range(8) for j in range(i + 1, 8)
                   if np.sum(_SIGNS[i] != _SIGNS[j]) == 1])


@dataclass
class Hits:
    depth: np.ndarray  # (Hs, Ws) float32 camera depth Z, inf for sky
    pid: np.ndarray  # (Hs, Ws) int32 primitive index, SKY or GROUND
    face: np.ndarray  # (Hs, Ws) int8 face of the primitive that was hit
    dirs: np.ndarray  # (3, Hs, Ws) float32 world ray directions (camera z component = 1)
    origin: np.ndarray  # (3,) camera centre


class RayCaster:
    def __init__(self, camera: Camera, supersample: int = 2):
        self.camera = camera
        self.ss = int(supersample)
        ss = self.ss
        self.Hs, self.Ws = camera.height * ss, camera.width * ss
        sub = (np.arange(ss) + 0.5) / ss - 0.5
        u = (np.arange(camera.width)[:, None] + sub[None, :]).reshape(-1)
        v = (np.arange(camera.height)[:, None] + sub[None, :]).reshape(-1)
        self.u, self.v = u, v
        xd = ((u - camera.cx) / camera.fx).astype(F32)
        yd = ((v - camera.cy) / camera.fy).astype(F32)
        self._xd = np.broadcast_to(xd[None, :], (self.Hs, self.Ws))
        self._yd = np.broadcast_to(yd[:, None], (self.Hs, self.Ws))

    def world_dirs(self, R_cw: np.ndarray) -> np.ndarray:
        R = R_cw.astype(F32)
        return np.stack([R[i, 0] * self._xd + R[i, 1] * self._yd + R[i, 2] for i in range(3)])

    # -- culling ------------------------------------------------------------------------
    def rects(self, prims: Prims, R_cw, C, max_depth: float):
        """Sub-pixel rectangles (x0, x1, y0, y1, exclusive ends) and distance of visible prims."""
        if len(prims) == 0:
            return np.zeros(0, int), np.zeros((0, 4), int), np.zeros(0)
        cam = self.camera
        dist = np.linalg.norm(prims.center - C, axis=1) - prims.bounding_radius()
        cand = np.nonzero(dist < max_depth)[0]
        local = _SIGNS[None, :, :] * prims.half[cand, None, :]
        world = prims.center[cand, None, :] + np.einsum("pij,pkj->pki", prims.rot[cand], local)
        pc = (world - C) @ R_cw  # camera coordinates (P, 8, 3)
        z = pc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            front = z > NEAR
            zs = np.where(front, z, 1.0)
            u = np.where(front, cam.fx * pc[..., 0] / zs + cam.cx, np.nan)
            v = np.where(front, cam.fy * pc[..., 1] / zs + cam.cy, np.nan)
            a, b = pc[:, _EDGES[:, 0]], pc[:, _EDGES[:, 1]]
            za, zb = a[..., 2], b[..., 2]
            cross = (za - NEAR) * (zb - NEAR) < 0
            t = np.where(cross, (NEAR - za) / (zb - za), 0.0)
            p = a + t[..., None] * (b - a)
            ue = np.where(cross, cam.fx * p[..., 0] / NEAR + cam.cx, np.nan)
            ve = np.where(cross, cam.fy * p[..., 1] / NEAR + cam.cy, np.nan)
        uu = np.concatenate([u, ue], axis=1)
        vv = np.concatenate([v, ve], axis=1)
        ok = front.any(axis=1)
        uu, vv, cand = uu[ok], vv[ok], cand[ok]
        dist = dist[cand]
        ss = self.ss
        umin, umax = np.nanmin(uu, axis=1), np.nanmax(uu, axis=1)
        vmin, vmax = np.nanmin(vv, axis=1), np.nanmax(vv, axis=1)
        x0 = np.floor((umin + 0.5) * ss - 0.5) - 1
        x1 = np.ceil((umax + 0.5) * ss - 0.5) + 2
        y0 = np.floor((vmin + 0.5) * ss - 0.5) - 1
        y1 = np.ceil((vmax + 0.5) * ss - 0.5) + 2
        x0, x1 = np.clip(x0, 0, self.Ws), np.clip(x1, 0, self.Ws)
        y0, y1 = np.clip(y0, 0, self.Hs), np.clip(y1, 0, self.Hs)
        vis = (x1 > x0) & (y1 > y0)
        order = np.argsort(dist[vis], kind="stable")
        r = np.stack([x0, x1, y0, y1], axis=1)[vis][order].astype(int)
        return cand[vis][order], r, dist[vis][order]

    # -- casting ------------------------------------------------------------------------
    def cast(self, prims: Prims, R_cw: np.ndarray, C: np.ndarray, max_depth: float,
             ground: bool = True) -> Hits:
        C = np.asarray(C, float)
        D = self.world_dirs(R_cw)
        depth = np.full((self.Hs, self.Ws), np.inf, F32)
        pid = np.full((self.Hs, self.Ws), SKY, np.int32)
        face = np.zeros((self.Hs, self.Ws), np.int8)
        if ground and C[2] > 0:
            with np.errstate(divide="ignore"):
                tg = F32(-C[2]) / D[2]
            g = (D[2] < 0)
            depth[g] = tg[g]
            pid[g] = GROUND
        idx, rects, _ = self.rects(prims, R_cw, C, max_depth)
        for p, (x0, x1, y0, y1) in zip(idx, rects):
            Rt = prims.rot[p].T
            o = (Rt @ (C - prims.center[p])).astype(F32)
            R32 = Rt.astype(F32)
            dx, dy, dz = D[0, y0:y1, x0:x1], D[1, y0:y1, x0:x1], D[2, y0:y1, x0:x1]
            lx = R32[0, 0] * dx + R32[0, 1] * dy + R32[0, 2] * dz
            ly = R32[1, 0] * dx + R32[1, 1] * dy + R32[1, 2] * dz
            lz = R32[2, 0] * dx + R32[2, 1] * dy + R32[2, 2] * dz
            h = prims.half[p].astype(F32)
            kind = prims.kind[p]
            if kind == BOX:
                t, f = _box(o, lx, ly, lz, h)
            elif kind == CYLINDER:
                t, f = _cylinder(o, lx, ly, lz, h)
            elif kind >= CONVEX:
                t, f = _convex(o, lx, ly, lz, h, SHAPE_PLANES[kind - CONVEX])
            else:
                t, f = _ellipsoid(o, lx, ly, lz, h)
            zb = depth[y0:y1, x0:x1]
            upd = t < zb
            if upd.any():   # masked copies: one pass each, no gathered temporaries
                np.copyto(zb, t, where=upd)
                np.copyto(pid[y0:y1, x0:x1], p, where=upd)
                np.copyto(face[y0:y1, x0:x1], f if f is not None else 0, where=upd)
        return Hits(depth, pid, face, D, C)


def _box(o, lx, ly, lz, h):
    with np.errstate(divide="ignore", invalid="ignore"):
        ix, iy, iz = F32(1) / lx, F32(1) / ly, F32(1) / lz
        t1, t2 = (-h[0] - o[0]) * ix, (h[0] - o[0]) * ix
        txn, txf = np.minimum(t1, t2), np.maximum(t1, t2)
        t1, t2 = (-h[1] - o[1]) * iy, (h[1] - o[1]) * iy
        tyn, tyf = np.minimum(t1, t2), np.maximum(t1, t2)
        t1, t2 = (-h[2] - o[2]) * iz, (h[2] - o[2]) * iz
        tzn, tzf = np.minimum(t1, t2), np.maximum(t1, t2)
    tn = np.maximum(np.maximum(txn, tyn), tzn)
    tf = np.minimum(np.minimum(txf, tyf), tzf)
    ok = (tn <= tf) & (tn > NEAR)
    t = np.where(ok, tn, F32(np.inf))
    # face = 2 * axis + (entered through the + side)
    axis = np.where(tn == txn, 0, np.where(tn == tyn, 1, 2)).astype(np.int8)
    dsel = np.where(axis == 0, lx, np.where(axis == 1, ly, lz))
    f = (2 * axis + (dsel < 0)).astype(np.int8)
    return t, f


def _cylinder(o, lx, ly, lz, h):
    r, hh = h[0], h[2]
    a = lx * lx + ly * ly
    b = o[0] * lx + o[1] * ly
    c = o[0] * o[0] + o[1] * o[1] - r * r
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = (-b - np.sqrt(np.maximum(disc, 0))) / a
        zs = o[2] + ts * lz
        side = (disc >= 0) & (ts > NEAR) & (np.abs(zs) <= hh)
        t = np.where(side, ts, F32(np.inf))
        f = np.zeros(t.shape, np.int8)
        for k, zc in ((1, hh), (2, -hh)):
            if (zc - o[2]) * (1 if k == 1 else -1) < 0:  # camera beyond this cap's plane
                tc = (zc - o[2]) / lz
                px, py = o[0] + tc * lx, o[1] + tc * ly
                cap = (tc > NEAR) & (px * px + py * py <= r * r) & (tc < t)
                t = np.where(cap, tc, t)
                f[cap] = k
    return t, f


def _ellipsoid(o, lx, ly, lz, h):
    inv = F32(1) / h
    ox, oy, oz = o * inv
    dx, dy, dz = lx * inv[0], ly * inv[1], lz * inv[2]
    a = dx * dx + dy * dy + dz * dz
    b = ox * dx + oy * dy + oz * dz
    c = ox * ox + oy * oy + oz * oz - 1
    disc = b * b - a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(np.maximum(disc, 0))) / a
    ok = (disc >= 0) & (t > NEAR)
    return np.where(ok, t, F32(np.inf)), None


def _convex(o, lx, ly, lz, h, planes):
    """Ray vs convex polyhedron {p : n_k . (p / h) <= d_k}; face = index of the entry plane."""
    tn = np.full(lx.shape, -np.inf, F32)
    tf = np.full(lx.shape, np.inf, F32)
    face = np.zeros(lx.shape, np.int8)
    for k, (nx, ny, nz, d) in enumerate(planes):
        a0, a1, a2 = nx / h[0], ny / h[1], nz / h[2]
        denom = a0 * lx + a1 * ly + a2 * lz
        num = F32(d - (a0 * o[0] + a1 * o[1] + a2 * o[2]))
        with np.errstate(divide="ignore", invalid="ignore"):
            t = num / denom
        enter = (denom < 0) & (t > tn)
        tn = np.where(enter, t, tn)
        face[enter] = k
        tf = np.where(denom > 0, np.minimum(tf, t), tf)
        if num < 0:  # outside this plane: rays parallel to it miss
            tf = np.where(denom == 0, F32(-np.inf), tf)
    ok = (tn <= tf) & (tn > NEAR)
    return np.where(ok, tn, F32(np.inf)), face
