"""Embedded synthetic driving sequence: a seeded procedural town rendered by numpy ray casting.

No external assets, no GPU. Everything (textures, building layout, parked and moving
objects, speeds, sensor noise) follows from ``seed``; the same config gives
byte-identical PNGs.

* Route (:mod:`.route`): modelled on KITTI-360 drive 0000 frames 2130-2540 -- a
  straight, a U-turn (radius ``uturn_radius``) in an intersection, back along the same
  street in the other lane past the start, a 90 degree left turn (radius ``turn_radius``)
  and a last straight. Its length is ``(num_frames - 1) * frame_spacing`` (411 frames:
  307.5 m); the radii are fixed and only the straights scale with the length, so a short
  sequence (150 frames, 112 m) still holds straight + U-turn + turn. Frames are equally
  spaced in time (``fps``); the car slows to ~40 % in the U-turn and ~60 % in the turn,
  as in the reference, and the mean spacing stays ``frame_spacing``.
* Camera: forward looking, tilted down by ``camera_pitch_deg``, ``camera_height`` above
  the road, KITTI-360 camera 0 intrinsics (1408x376, f=552.554, c=(682.049, 238.769))
  scaled to ``width`` x ``height``, with a small smooth pitch/roll/yaw vibration
  (``camera_jitter_deg``, std). The tilt and vibration are the reference drive's
  (optical axis 5.9 deg below the horizon, median; 0.4 deg std).
* Scene (:mod:`.world`): road with lane markings, crosswalks, stop lines, patches and
  manholes; curbs and tiled sidewalks; facades from ``facade_styles`` reused styles;
  trees, street lights, signs, hedges; parked cars/vans; a lead car following the route
  7-16 m ahead; oncoming and crossing vehicles; pedestrians and cyclists.
* Rendering (:mod:`.render`, :mod:`.materials`): ``supersample``^2 rays per pixel,
  band-limited procedural textures, sun + sky lighting with static and moving-object
  ground shadows, haze, sensor noise ``noise_sigma`` (8-bit levels).

Outputs: grayscale 8-bit images, uint8 Cityscapes trainId labels (everything is
labelled; no void), camera-to-world poses (OpenCV camera axes), and ``motion/``: per
pixel whether a dynamic-class object moves (2) or stays put (1: parked vehicles,
standing pedestrians; ids in :mod:`drivesfm.sequence`).
"""
from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from ...cityscapes import DEFAULT_DYNAMIC_CLASSES, train_ids_of
from ...config import ConfigError, integer, merge, number
from ...progress import progress
from ...sequence import MOTION_MOVING, MOTION_PARKED, MOTION_STATIC, Camera, write_sequence_meta
from .materials import mode_rows, shade
from .prims import Prims, rot_x, rot_y, rot_z
from .render import RayCaster
from .route import STEP, build_route
from .world import build_world

default_conf = {
    "name": "synthetic",
    "seed": 0,
    "num_frames": 150,          # 411 = the full ~310 m reference route
    "frame_spacing": 0.75,      # mean metres between frames
    "speed_variation": 0.1,     # relative smooth speed variation on the straights
    "fps": 10.0,                # frame rate: sets the time base of moving objects
    "width": 704,               # KITTI-360 camera 0 is 1408x376; intrinsics are scaled
    "height": 188,
    "camera_height": 1.6,       # metres above the road (+ 1 cm std smooth jitter); also the road
                                # stage's known height (dataset.camera_height)
    "camera_pitch_deg": 5.9,    # downward tilt of the optical axis (KITTI-360 cam 0: 5.9, median)
    "camera_jitter_deg": 0.3,   # std of the smooth pitch/roll/yaw vibration (KITTI-360: ~0.4)
    "turn_radius": 15.0,        # m, the 90 degree left turn (fixed, not scaled)
    "uturn_radius": 6.0,        # m, the U-turn circle (fixed, not scaled)
    "supersample": 2,           # rays per pixel side (2: 4 rays/pixel, box filtered)
    "max_depth": 150.0,         # m, objects farther than this are not drawn (ground is)
    "noise_sigma": 1.5,         # Gaussian sensor noise, 8-bit levels
    "facade_styles": 8,         # palette of facade styles reused along the streets
    "gable_roofs": 0.4,         # fraction of buildings with a pitched roof
    "tree_rows": 0.6,           # probability that a street side has a row of trees
    "parking_sides": 0.85,      # probability that a street side has parking
    "parking_occupancy": 0.8,   # fraction of parking slots taken
    "lead_vehicle": True,       # a car driving ahead on the route at about the camera's speed
    "moving_vehicles_per_100m": 12.0,  # oncoming / crossing traffic met per 100 m of route
    "pedestrians_per_100m": 25.0,
    "cyclists_per_100m": 1.5,
}
rules = {
    "seed": integer(min=0),
    "num_frames": integer(min=1),
    "frame_spacing": number(above=0),
    "speed_variation": number(min=0, max=1),
    "fps": number(above=0),
    "width": integer(min=16),
    "height": integer(min=16),
    "camera_height": number(above=0),
    "camera_jitter_deg": number(min=0),
    "turn_radius": number(above=0),
    "uturn_radius": number(above=0),
    "supersample": integer(min=1),
    "max_depth": number(above=0),
    "noise_sigma": number(min=0),
    "facade_styles": integer(min=1),
    "gable_roofs": number(min=0, max=1),
    "tree_rows": number(min=0, max=1),
    "parking_sides": number(min=0, max=1),
    "parking_occupancy": number(min=0, max=1),
    "moving_vehicles_per_100m": number(min=0),
    "pedestrians_per_100m": number(min=0),
    "cyclists_per_100m": number(min=0),
}

#: KITTI-360 perspective camera 0 (rectified).
KITTI360_CAMERA = Camera(1408, 376, 552.554261, 552.554261, 682.049453, 238.769549)
#: Camera axes (x right, y down, z forward) in the vehicle frame (x forward, y left, z up).
CAM_IN_VEHICLE = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _smooth_noise(rng, t, freqs=(0.15, 1.2), n=3):
    """Zero-mean, unit-std smooth random signal of time t (sum of sines)."""
    f = rng.uniform(*freqs, n)
    a = rng.uniform(0.5, 1.0, n)
    ph = rng.uniform(0, 2 * np.pi, n)
    sig = (a[None, :] * np.sin(2 * np.pi * f[None, :] * np.asarray(t)[:, None] + ph[None, :])).sum(1)
    return sig / np.sqrt(np.sum(a ** 2) / 2)


def camera_schedule(route, n: int, conf, rng) -> np.ndarray:
    """Arc length of each frame: equally spaced in time, slower in curves, ends at route.length."""
    if n == 1:
        return np.zeros(1)
    kappa = np.abs(route.curvature())
    win = int(round(8.0 / STEP))
    kappa = np.convolve(kappa, np.ones(win) / win, mode="same")
    g = 1.0 / (1.0 + 9.0 * kappa)  # relative speed: 0.4 in the U-turn loop, 0.63 in the turn
    g *= 1.0 + conf.speed_variation * np.clip(_smooth_noise(rng, route.s, (1 / 80, 1 / 25), 2) / 2, -1.5, 1.5)
    g = np.maximum(g, 0.2)
    tau = np.concatenate([[0.0], np.cumsum(np.diff(route.s) / (0.5 * (g[1:] + g[:-1])))])
    tau_end = np.interp(route.length, route.s, tau)
    return np.interp(np.linspace(0.0, tau_end, n), tau, route.s)


def describe(conf) -> str:
    """The synthetic sequence a config renders (see :func:`drivesfm.datasets.describe`)."""
    extra = {k: v for k, v in conf.items() if k not in ("name", "seed", "num_frames")
             and v != default_conf.get(k)}
    return (f"synthetic seed {conf['seed']}, {conf['num_frames']} frames"
            + "".join(f", {k}={v}" for k, v in sorted(extra.items())))


class Scene:
    """The world, camera and poses of one config; renders frames on demand."""

    def __init__(self, conf):
        conf = merge(default_conf, conf, where="dataset", rules=rules)
        self.conf = conf
        seed = int(conf.seed)
        n = int(conf.num_frames)
        self.camera = KITTI360_CAMERA.scaled(int(conf.width), int(conf.height))
        self.route = build_route((n - 1) * conf.frame_spacing, conf.turn_radius, conf.uturn_radius)
        rng = np.random.default_rng([seed, 1])
        self.s = camera_schedule(self.route, n, conf, rng)
        x, y, h = self.route.at(self.s)
        self.track = np.stack([x, y, h], axis=1)
        t = np.arange(n) / conf.fps
        jit = np.radians(conf.camera_jitter_deg)
        pitch, roll, yaw = (jit * _smooth_noise(rng, t) for _ in range(3))
        tilt = np.radians(conf.camera_pitch_deg)  # rot_y(+) turns the vehicle's x axis downwards
        z = conf.camera_height + 0.01 * _smooth_noise(rng, t)
        self.poses = np.tile(np.eye(4), (n, 1, 1))
        for i in range(n):
            self.poses[i, :3, :3] = (rot_z(h[i] + yaw[i]) @ rot_y(tilt + pitch[i]) @ rot_x(roll[i])
                                     @ CAM_IN_VEHICLE)
            self.poses[i, :3, 3] = (x[i], y[i], z[i])
        self.world = build_world(conf, self.route, self.s, self.track, np.random.default_rng([seed, 2]))
        self.caster = RayCaster(self.camera, int(conf.supersample))
        self.dynamic_ids = train_ids_of(DEFAULT_DYNAMIC_CLASSES)

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def colmap_camera(self) -> Camera:
        """The camera as ``camera.json`` has it, in COLMAP's pixel convention.

        The ray caster puts pixel (c, r)'s centre at image coordinates (c, r); COLMAP (and
        the rest of the pipeline) at (c + 0.5, r + 0.5): the principal point is shifted by
        half a pixel accordingly.
        """
        c = self.camera
        return Camera(c.width, c.height, c.fx, c.fy, c.cx + 0.5, c.cy + 0.5)

    def render(self, i: int, motion: bool = False):
        """Image (uint8 HxW), labels (uint8 trainIds) and depth (float32 camera Z, inf = sky);
        with ``motion``, also the ground truth of what moves (:meth:`motion_map`)."""
        conf = self.conf
        T = self.poses[i]
        dyn, casters, owners = self.world.dynamic_prims(i, T[:2, 3], conf.max_depth)
        prims = Prims.concat([self.world.static, dyn])
        hits = self.caster.cast(prims, T[:3, :3], T[:3, 3], conf.max_depth)
        ss, H, W = self.caster.ss, self.camera.height, self.camera.width
        rad, labels = shade(hits, prims, self.world.styles, self.world.ground, self.camera.fx, casters,
                            seed=int(conf.seed), ss=ss)
        img = rad * 255.0
        if conf.noise_sigma > 0:
            img = img + np.random.default_rng([int(conf.seed), 3, i]).normal(0, conf.noise_sigma, img.shape)
        img = np.clip(np.round(img), 0, 255).astype(np.uint8)
        depth = hits.depth.reshape(H, ss, W, ss).min(axis=(1, 3))
        if motion:
            return img, labels, depth, self.motion_map(hits.pid, prims, owners, labels)
        return img, labels, depth

    def motion_map(self, pid: np.ndarray, prims: Prims, owners: np.ndarray,
                   labels: np.ndarray) -> np.ndarray:
        """uint8 per pixel: 0 = not a dynamic-class object, 1 = dynamic-class object that does
        not move (parked vehicle, standing pedestrian), 2 = moving object (``Mover.moves``).

        Decided per sub-pixel ray like the labels (the most frequent state of a pixel's
        rays) and made consistent with ``labels``: a pixel labelled dynamic is 1 or 2."""
        n_static = len(self.world.static)
        moving_agent = np.array([m.moves for m in self.world.movers] + [False], bool)
        dyn_label = np.zeros(256, bool)
        dyn_label[self.dynamic_ids] = True
        state = np.zeros(pid.shape, np.uint8)
        hit = pid >= 0
        state[hit] = np.where(dyn_label[prims.label[pid[hit]]], MOTION_PARKED, MOTION_STATIC)
        agent = pid >= n_static
        owner = np.full(pid.shape, len(self.world.movers), np.int64)
        owner[agent] = owners[pid[agent] - n_static]
        state[agent & moving_agent[owner]] = MOTION_MOVING
        ss, (H, W) = self.caster.ss, labels.shape
        blocks = state.reshape(H, ss, W, ss).transpose(0, 2, 1, 3).reshape(H * W, ss * ss)
        out = mode_rows(blocks).reshape(H, W)
        is_dyn = dyn_label[labels]
        out[~is_dyn] = MOTION_STATIC
        out[is_dyn & (out == MOTION_STATIC)] = MOTION_PARKED
        return out

    def dynamic_fraction(self, labels: np.ndarray) -> float:
        return float(np.isin(labels, self.dynamic_ids).mean())


def worker_scene(conf: dict, threads: int | None = None) -> Scene:
    """An executor worker's scene (:mod:`drivesfm.executor`): built once, renders any frame."""
    from omegaconf import OmegaConf

    return Scene(OmegaConf.create(conf))


def render_frames(scene: Scene, indices: list[int]) -> list[tuple]:
    """Chunk function: (image, labels, motion, seconds) of each frame index.

    A frame depends only on the config and its index (its noise is seeded by both), so
    where and in which chunk it is rendered changes no pixel.
    """
    out = []
    for i in indices:
        t = time.perf_counter()
        img, labels, _, motion = scene.render(i, motion=True)
        out.append((img, labels, motion, time.perf_counter() - t))
    return out


def materialize(conf, out_dir: Path, ex=None) -> dict:
    """Render the sequence into ``out_dir``; the frames on ``ex`` (an executor) when given."""
    from ...config import to_dict
    from ...executor import Setup

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    scene = Scene(conf)
    setup_s = time.perf_counter() - t0
    for sub in ("images", "labels", "motion"):
        (out_dir / sub).mkdir()
    indices = range(len(scene))
    if ex is None:
        frames = (render_frames(scene, [i])[0] for i in indices)
    else:
        frames = ex.imap(render_frames, indices, Setup(worker_scene, to_dict(conf)))
    names, poses, fractions, times = [], {}, [], []
    moving_fractions = []
    for i, (img, labels, motion, seconds) in zip(indices, progress(frames, total=len(scene),
                                                                   desc="render synthetic", unit="frame")):
        name = f"{i:06d}.png"
        if not cv2.imwrite(str(out_dir / "images" / name), img):
            raise OSError(f"could not write {out_dir / 'images' / name}")
        cv2.imwrite(str(out_dir / "labels" / name), labels)
        cv2.imwrite(str(out_dir / "motion" / name), motion)
        moving_fractions.append(float((motion == MOTION_MOVING).mean()))
        names.append(name)
        poses[name] = scene.poses[i]
        fractions.append(scene.dynamic_fraction(labels))
        times.append(seconds)
    centres = scene.poses[:, :3, 3]
    route = scene.route
    summary = {
        "num_frames": len(names),
        "seed": int(conf.seed),
        "width": scene.camera.width,
        "height": scene.camera.height,
        "route_length_m": float(np.linalg.norm(np.diff(centres[:, :2], axis=0), axis=1).sum()),
        "route": {"straights_m": [round(float(s), 3) for s in route.straights],
                  "turn_radius_m": route.turn_radius, "uturn_radius_m": route.uturn_radius},
        "dynamic_fraction_mean": float(np.mean(fractions)),
        "dynamic_fractions": [round(f, 5) for f in fractions],
        "moving_fraction_mean": float(np.mean(moving_fractions)),
        "render_per_frame_time_s": float(np.mean(times)),
        "setup_time_s": setup_s,
        "objects": scene.world.stats,
    }
    write_sequence_meta(out_dir, names, scene.colmap_camera, poses, summary)
    return summary
