"""A variant's run as a rerun recording (``reports/<variant>.rrd``): scrub through the drive in time.

``rerun reports/<variant>.rrd`` opens it in rerun's viewer (the ``rerun`` command comes with
the pinned ``rerun-sdk``). What it holds, on the timeline ``frame`` (the frame index) and,
where the dataset has timestamps (``data/sequence/times.txt``), the timeline ``time`` (seconds):

- ``world/camera/image``: the frame, encoded (``view.image_format``), scaled by
  ``view.image_scale``; below it ``segmentation`` (the segment stage's Cityscapes trainIds as a
  segmentation image, Cityscapes colours and class names), ``dynamic_mask`` (the mask the
  semantic variants drop keypoints on) and ``keypoints`` (every SIFT keypoint of
  ``features/all``, a class per keypoint: :data:`KEYPOINT_CLASSES`, what this variant's policy
  did with it);
- ``world/camera``: the estimated camera of every registered frame, a pinhole with the
  sequence's intrinsics, posed in the frame of ``eval/<variant>/trajectory.txt`` (aligned to the
  ground truth; without ground truth the estimate's own model frame);
  ``world/path/estimate`` its path so far, ``world/path/ground_truth`` the ground truth's path
  (static), ``world/path/drift_corrected`` the road stage's drift-corrected path so far (where
  it made one), ``plots/ate`` the per-frame ATE (m, ``eval/<variant>/frames.csv``);
- ``world/points``: the final model's 3D points, coloured from the images, and
  ``world/road``: the road surface points (``road/<variant>/surface.ply``), both static and
  placed by the same similarity as the cameras;
- ``notes``: what the recording holds and what it lacks (no model, no ground truth, ...).

The model frame is brought to the view frame by the similarity that maps the model's camera
poses onto the evaluation's trajectory (:func:`fit_similarity`; exact up to rounding, since
the evaluation applies one similarity). A variant without a model still gets the frames, the
masks and the keypoints, and its notes say why there is nothing in 3D.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

from .cityscapes import TRAIN_ID_NAMES, VOID
from .config import choice, integer, number

default_conf = {
    "enabled": True,        # false: the recording holds only a note saying so (no frames)
    "image_scale": 1.0,     # frames, masks, keypoints and the pinhole are scaled by this (0 < s <= 1)
    "image_format": "jpeg",  # how the frames are stored: jpeg (small) or png (lossless)
    "jpeg_quality": 85,
}
rules = {
    "image_scale": number(above=0, max=1),
    "image_format": choice("jpeg", "png"),
    "jpeg_quality": integer(min=1, max=100),
}

#: Cityscapes colours of trainIds 0..18 (cityscapesScripts' labels.py), in TRAIN_ID_NAMES order.
CITYSCAPES_COLORS = (
    (128, 64, 128), (244, 35, 232), (70, 70, 70), (102, 102, 156), (190, 153, 153), (153, 153, 153),
    (250, 170, 30), (220, 220, 0), (107, 142, 35), (152, 251, 152), (70, 130, 180), (220, 20, 60),
    (255, 0, 0), (0, 0, 142), (0, 0, 70), (0, 60, 100), (0, 80, 100), (0, 0, 230), (119, 11, 32),
)

#: Keypoint classes of ``world/camera/image/keypoints``: id -> (label, colour). The policy-moving
#: ones are 10 + the state index of ``features/moving/states.h5`` (labelled with its state names).
KEPT, KEPT_ON_MASK, DROPPED_DYNAMIC = 0, 1, 2
MOVING_BASE = 10
KEYPOINT_CLASSES = {
    KEPT: ("kept", (40, 220, 40)),
    KEPT_ON_MASK: ("kept, on the dynamic mask (policy all keeps every keypoint)", (255, 220, 0)),
    DROPPED_DYNAMIC: ("dropped: dynamic class (on the mask)", (255, 30, 30)),
}
#: Colours of the policy-moving states 0..3 (static class, kept, dropped moving, dropped unsure),
#: as the report's masking figure draws them.
MOVING_COLORS = ((40, 220, 40), (0, 220, 255), (255, 30, 30), (255, 150, 0))

ENTITIES = {
    "image": "world/camera/image",
    "segmentation": "world/camera/image/segmentation",
    "mask": "world/camera/image/dynamic_mask",
    "keypoints": "world/camera/image/keypoints",
    "camera": "world/camera",
    "estimate": "world/path/estimate",
    "ground_truth": "world/path/ground_truth",
    "drift_corrected": "world/path/drift_corrected",
    "points": "world/points",
    "road": "world/road",
    "ate": "plots/ate",
    "notes": "notes",
}


@dataclass
class Similarity:
    """``x -> scale * R @ x + t``: the model frame to the view frame."""

    scale: float = 1.0
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    t: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def points(self, xyz: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(xyz, float).reshape(-1, 3) @ self.R.T + self.t

    def pose(self, T: np.ndarray) -> np.ndarray:
        """A camera-to-world pose (4x4) of the model frame in the view frame."""
        out = np.eye(4)
        out[:3, :3] = self.R @ T[:3, :3]
        out[:3, 3] = self.points(T[:3, 3])[0]
        return out


def fit_similarity(model: dict[str, np.ndarray], target: dict[str, np.ndarray]) -> tuple[Similarity, float]:
    """The similarity taking the model's camera poses (name -> 4x4) onto ``target``'s, from the frames
    both have: the rotation from the camera orientations, then scale and translation from the centres
    by least squares. Returns it and the largest centre residual (view units)."""
    common = [n for n in model if n in target]
    if not common:
        raise ValueError("no frame in common")
    M = sum(target[n][:3, :3] @ model[n][:3, :3].T for n in common)
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    cm = np.array([model[n][:3, 3] for n in common])
    ct = np.array([target[n][:3, 3] for n in common])
    dm, dt = (cm - cm.mean(0)) @ R.T, ct - ct.mean(0)
    denom = float((dm * dm).sum())
    scale = float((dm * dt).sum() / denom) if denom > 1e-18 else 1.0
    if not (math.isfinite(scale) and scale > 0):
        scale = 1.0
    t = ct.mean(0) - scale * cm.mean(0) @ R.T
    sim = Similarity(scale, R, t)
    residual = float(np.linalg.norm(sim.points(cm) - ct, axis=1).max())
    return sim, residual


def annotation_context():
    """Cityscapes trainIds with their names and colours; 255 void (transparent)."""
    import rerun as rr

    infos = [rr.AnnotationInfo(id=i, label=name, color=CITYSCAPES_COLORS[i])
             for i, name in enumerate(TRAIN_ID_NAMES)]
    infos.append(rr.AnnotationInfo(id=VOID, label="void", color=(0, 0, 0, 0)))
    return rr.AnnotationContext(infos)


def keypoint_context(moving_states: list[str] | None):
    import rerun as rr

    infos = [rr.AnnotationInfo(id=i, label=label, color=colour) for i, (label, colour) in KEYPOINT_CLASSES.items()]
    for i, name in enumerate(moving_states or []):
        infos.append(rr.AnnotationInfo(id=MOVING_BASE + i, label=f"policy moving: {name}",
                                       color=MOVING_COLORS[i % len(MOVING_COLORS)]))
    return rr.AnnotationContext(infos)


def keypoint_classes(policy: str, on_mask: np.ndarray, states: np.ndarray | None) -> np.ndarray:
    """One class per keypoint of ``features/all``: what policy ``policy`` (a variant's ``keypoints``:
    all, static, moving) did with it. ``on_mask``: the keypoint lies on the dynamic mask;
    ``states``: its policy-moving state (``features/moving/states.h5``)."""
    if policy == "moving":
        if states is None or len(states) != len(on_mask):
            raise ValueError("policy moving needs one state per keypoint")
        return (MOVING_BASE + np.asarray(states, np.int64)).astype(np.uint16)
    out = np.full(len(on_mask), KEPT, np.uint16)
    out[on_mask] = KEPT_ON_MASK if policy == "all" else DROPPED_DYNAMIC
    return out


def encode_frame(img: np.ndarray, conf) -> tuple[bytes, str]:
    """(bytes, media type) of an 8-bit RGB or grayscale frame in ``conf.image_format``."""
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    if conf.image_format == "png":
        ok, buf = cv2.imencode(".png", bgr)
        media = "image/png"
    else:
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(conf.jpeg_quality)])
        media = "image/jpeg"
    if not ok:
        raise OSError(f"could not encode a {img.dtype} {img.shape} frame as {conf.image_format}")
    return buf.tobytes(), media


def scaled_size(width: int, height: int, scale: float) -> tuple[int, int]:
    return max(1, round(width * scale)), max(1, round(height * scale))


def resize(img: np.ndarray, size: tuple[int, int], nearest: bool = False) -> np.ndarray:
    if (img.shape[1], img.shape[0]) == size:
        return img
    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST if nearest else cv2.INTER_AREA)


def model_cameras(rec) -> dict[str, np.ndarray]:
    """Registered image name -> 4x4 camera-to-world of a pycolmap reconstruction."""
    poses = {}
    for img in rec.images.values():
        if img.has_pose:
            T = np.eye(4)
            T[:3, :4] = img.cam_from_world().inverse().matrix()
            poses[img.name] = T
    return poses


def model_points(rec, rgb_image: Callable[[str], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(xyz (N, 3), colours (N, 3) uint8) of a model's 3D points, each coloured from the RGB frame
    of its first observation (the model's own colours are grey when it was mapped from grayscale)."""
    ids = sorted(rec.points3D)
    xyz = np.array([rec.points3D[i].xyz for i in ids], float).reshape(-1, 3)
    colours = np.zeros((len(ids), 3), np.uint8)
    by_image: dict[int, list[tuple[int, int]]] = {}
    for row, pid in enumerate(ids):
        el = rec.points3D[pid].track.elements[0]
        by_image.setdefault(el.image_id, []).append((row, el.point2D_idx))
    for image_id, items in by_image.items():
        image = rec.images[image_id]
        img = rgb_image(image.name)
        rows = np.array([r for r, _ in items])
        uv = np.array([image.points2D[k].xy for _, k in items], float)
        c = np.clip(np.floor(uv[:, 0]).astype(int), 0, img.shape[1] - 1)
        r = np.clip(np.floor(uv[:, 1]).astype(int), 0, img.shape[0] - 1)
        px = img[r, c]
        colours[rows] = px if px.ndim == 2 else np.repeat(px[:, None], 3, axis=1)
    return xyz, colours


def world_coordinates(poses: list[np.ndarray]):
    """The view coordinates of the world: up is the signed axis nearest the cameras' mean up
    (-y of the camera), so the 3D view starts level."""
    import rerun as rr

    if not poses:
        return rr.ViewCoordinates.RIGHT_HAND_Y_DOWN
    up = -np.mean([T[:3, 1] for T in poses], axis=0)
    axis = int(np.argmax(np.abs(up)))
    sign = "UP" if up[axis] > 0 else "DOWN"
    return getattr(rr.ViewCoordinates, f"RIGHT_HAND_{'XYZ'[axis]}_{sign}")


@dataclass
class Inputs:
    """What a recording is made of (the view stage reads it from the artifacts).

    ``poses``: the model's camera-to-world poses (model frame); ``target``: the evaluation's
    trajectory (``eval/<variant>/trajectory.txt``), ``gt``: the ground truth, ``ate``: name ->
    per-frame ATE (m); ``road_scale``: metres per model unit of the road stage (None without);
    ``surface``: road points in the model frame scaled to metres; ``drift``: the drift-corrected
    path (metres, model frame). ``keypoints(name)`` -> (N, 2) COLMAP coordinates of features/all,
    ``states(name)`` -> policy-moving states or None, ``image(name)`` RGB/grey frame,
    ``labels(name)`` trainIds or None, ``mask(name)`` bool mask or None.
    """

    variant: str
    label: str
    policy: str
    names: list[str]
    camera: object  # drivesfm.sequence.Camera
    image: Callable[[str], np.ndarray]
    labels: Callable[[str], np.ndarray | None]
    mask: Callable[[str], np.ndarray | None]
    keypoints: Callable[[str], np.ndarray]
    states: Callable[[str], np.ndarray | None] | None = None
    moving_states: list[str] | None = None
    times: dict[str, float] | None = None
    rec: object | None = None  # pycolmap.Reconstruction, None when mapping failed
    no_model_reason: str | None = None
    target: dict[str, np.ndarray] = field(default_factory=dict)
    gt: dict[str, np.ndarray] = field(default_factory=dict)
    ate: dict[str, float] = field(default_factory=dict)
    road_scale: float | None = None
    surface: np.ndarray | None = None
    surface_intensity: np.ndarray | None = None
    drift: dict[str, np.ndarray] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def blueprint():
    """3D scene on the left; the frame with mask and keypoints, and the ATE plot, on the right."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="world", name="3D: cameras, points, road, paths"),
            rrb.Vertical(
                rrb.Spatial2DView(origin=ENTITIES["image"], name="frame: segmentation, mask, keypoints"),
                rrb.TimeSeriesView(origin="plots", name="per-frame ATE (m)"),
                rrb.TextDocumentView(origin=ENTITIES["notes"], name="notes"),
                row_shares=[3, 2, 1]),
            column_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="frame"))


def write_recording(path, inputs: Inputs, conf) -> dict:
    """Write the recording of ``inputs`` to ``path`` (a temporary path: the caller renames it);
    returns the counts it logged (the stage's summary)."""
    import rerun as rr

    stream = rr.RecordingStream("drivesfm", recording_id=f"drivesfm-{inputs.variant}", send_properties=False)
    stream.set_log_time_enabled(False)
    stream.set_log_tick_enabled(False)
    stream.save(str(path), default_blueprint=blueprint())
    try:
        summary = _log(stream, inputs, conf)
    finally:
        stream.flush()
        stream.disconnect()
    return summary


def _log(stream, inputs: Inputs, conf) -> dict:
    """The recording of ``inputs`` into ``stream`` (the scene, then the frames); returns what it holds."""
    import rerun as rr

    notes = [f"# {inputs.label} (`{inputs.variant}`)", "",
             f"Keypoint policy `{inputs.policy}`; {len(inputs.names)} frames."]
    counts = {"frames": len(inputs.names), "images": 0, "camera_poses": 0, "ate_values": 0, "points": 0,
              "road_points": 0, "drift_corrected_poses": 0}
    if not conf.enabled:
        notes += ["", "`view.enabled` is false: no frames, cameras or points recorded "
                      "(`-S view.enabled=true` records them)."]
        stream.log(ENTITIES["notes"], rr.TextDocument("\n".join(notes), media_type="text/markdown"), static=True)
        return {**counts, "enabled": False}
    width, height = scaled_size(inputs.camera.width, inputs.camera.height, conf.image_scale)
    view_poses, drift_view, radius, frame_name = _log_scene(stream, inputs, (width, height), notes, counts)
    _log_frames(stream, inputs, conf, (width, height), view_poses, drift_view, radius, counts)
    return {**counts, "enabled": True, "frame": frame_name, "image_size": [width, height]}


def _log_scene(stream, inputs: Inputs, size: tuple[int, int], notes: list[str], counts: dict) -> tuple:
    """The static 3D scene in the view frame (the model aligned to the evaluation's frame), the camera, the
    annotation contexts, the paths, points and road surface, and the notes; returns (view poses, drift-
    corrected view poses, the line radius, the name of the view frame)."""
    import rerun as rr

    cam = inputs.camera
    width, height = size
    sx, sy = width / cam.width, height / cam.height
    poses = model_cameras(inputs.rec) if inputs.rec is not None else {}
    sim, frame_name = Similarity(), "the model's own frame (model units)"
    common = [n for n in poses if n in inputs.target]
    if poses and common:
        sim, residual = fit_similarity(poses, inputs.target)
        frame_name = ("the evaluation's frame, aligned to the ground truth (metres)" if inputs.gt else
                      "the evaluation's frame: the estimate itself, no ground truth")
        if inputs.road_scale is not None and not inputs.gt:
            frame_name += ", metres at the road scale"
        notes.append(f"3D in {frame_name} (model -> view: scale {sim.scale:.6g}, largest camera residual "
                     f"{residual:.2e}).")
    elif poses:
        notes.append("3D in the model's own frame (model units): the evaluation has no trajectory for this "
                     "variant (too few frames, or no scale for the headline alignment), so the ground truth "
                     "is not shown.")
    view_poses = {n: sim.pose(T) for n, T in poses.items()}
    show_gt = bool(inputs.gt) and bool(common)
    stream.log("world", world_coordinates(list(inputs.gt.values()) if show_gt else list(view_poses.values())),
               static=True)
    centres = np.array([T[:3, 3] for T in view_poses.values()]).reshape(-1, 3)
    extent = float(np.ptp(centres, axis=0).max()) if len(centres) > 1 else 1.0
    stream.log(ENTITIES["camera"], rr.Pinhole(
        image_from_camera=[[cam.fx * sx, 0, cam.cx * sx], [0, cam.fy * sy, cam.cy * sy], [0, 0, 1]],
        resolution=[width, height], camera_xyz=rr.ViewCoordinates.RDF,
        image_plane_distance=max(0.03 * extent, 1e-3)), static=True)
    stream.log(ENTITIES["segmentation"], annotation_context(), static=True)
    stream.log(ENTITIES["mask"], rr.AnnotationContext([rr.AnnotationInfo(id=0, label="not masked", color=(0, 0, 0, 0)),
                                                       rr.AnnotationInfo(id=1, label="dynamic (masked)",
                                                                         color=(255, 255, 255, 100))]), static=True)
    stream.log(ENTITIES["keypoints"], keypoint_context(inputs.moving_states if inputs.policy == "moving" else None),
               static=True)
    radius = max(0.002 * extent, 1e-4)
    if show_gt:
        gt_path = np.array([inputs.gt[n][:3, 3] for n in inputs.names if n in inputs.gt])
        stream.log(ENTITIES["ground_truth"], rr.LineStrips3D([gt_path], colors=[(200, 200, 200)], radii=[radius],
                                                             labels=["ground truth"]), static=True)
    elif inputs.gt:
        notes.append("Ground truth exists but is not in this frame: not shown.")
    else:
        notes.append("No ground truth: no ground-truth path and no ATE.")
    if inputs.rec is not None:
        xyz, colours = model_points(inputs.rec, lambda n: inputs.image(n))
        stream.log(ENTITIES["points"], rr.Points3D(sim.points(xyz), colors=colours, radii=[radius]), static=True)
        counts["points"] = len(xyz)
        notes.append(f"{len(poses)} of {len(inputs.names)} frames registered; {len(xyz)} 3D points.")
    else:
        notes.append(f"No model: {inputs.no_model_reason or 'mapping registered no frames'}. "
                     "Only the frames, their segmentation, masks and keypoints are recorded.")
    if inputs.surface is not None and inputs.road_scale and len(inputs.surface):
        grey = inputs.surface_intensity if inputs.surface_intensity is not None else np.full(len(inputs.surface), 128)
        road = sim.points(np.asarray(inputs.surface) / inputs.road_scale)
        stream.log(ENTITIES["road"], rr.Points3D(road, colors=np.repeat(np.asarray(grey, np.uint8)[:, None], 3, 1),
                                                  radii=[0.5 * radius]), static=True)
        counts["road_points"] = len(road)
    else:
        notes.append("No road surface (the road stage found no scale, or the surface is off).")
    drift = {n: T for n, T in inputs.drift.items() if n in poses} if inputs.road_scale else {}
    if drift:
        drift_view = {n: sim.pose(_unscaled(T, inputs.road_scale)) for n, T in drift.items()}
        notes.append("Drift-corrected path (road stage, camera-height prior): `world/path/drift_corrected`, "
                     "placed by the model's similarity.")
    else:
        drift_view = {}
        notes.append("No drift-corrected path for this variant.")
    if inputs.times:
        notes.append("Timelines: `frame` (index) and `time` (seconds, data/sequence/times.txt).")
    notes += inputs.notes
    stream.log(ENTITIES["notes"], rr.TextDocument("\n".join(notes), media_type="text/markdown"), static=True)
    return view_poses, drift_view, radius, frame_name


def _log_frames(stream, inputs: Inputs, conf, size: tuple[int, int], view_poses: dict, drift_view: dict,
                radius: float, counts: dict) -> None:
    """Per frame, on the ``frame`` (and ``time``) timeline: the image, segmentation, mask and keypoints,
    the camera and the paths so far, the frame's ATE."""
    import rerun as rr

    width, height = size
    sx, sy = width / inputs.camera.width, height / inputs.camera.height
    path_so_far, drift_so_far = [], []
    for index, name in enumerate(inputs.names):
        stream.set_time("frame", sequence=index)
        if inputs.times and name in inputs.times:
            stream.set_time("time", duration=float(inputs.times[name]))
        img = resize(inputs.image(name), (width, height))
        data, media = encode_frame(img, conf)
        stream.log(ENTITIES["image"], rr.EncodedImage(contents=data, media_type=media))
        counts["images"] += 1
        labels = inputs.labels(name)
        if labels is not None:
            stream.log(ENTITIES["segmentation"], rr.SegmentationImage(resize(labels, (width, height), nearest=True),
                                                                      opacity=0.35))
        mask = inputs.mask(name)
        kps = np.asarray(inputs.keypoints(name), float).reshape(-1, 2)
        if mask is not None:
            stream.log(ENTITIES["mask"], rr.SegmentationImage(
                resize(mask.astype(np.uint8), (width, height), nearest=True), opacity=1.0))
            h, w = mask.shape
            hit = mask[np.clip(np.floor(kps[:, 1]).astype(int), 0, h - 1),
                       np.clip(np.floor(kps[:, 0]).astype(int), 0, w - 1)]
        else:
            hit = np.zeros(len(kps), bool)
        states = inputs.states(name) if inputs.states is not None else None
        stream.log(ENTITIES["keypoints"], rr.Points2D(kps * [sx, sy], class_ids=keypoint_classes(
            inputs.policy, hit, states), radii=[1.5]))
        if name in view_poses:
            T = view_poses[name]
            stream.log(ENTITIES["camera"], rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            counts["camera_poses"] += 1
            path_so_far.append(T[:3, 3])
            stream.log(ENTITIES["estimate"], rr.LineStrips3D([np.array(path_so_far)], colors=[(230, 40, 40)],
                                                             radii=[radius], labels=["estimate"]))
        if name in drift_view:
            drift_so_far.append(drift_view[name][:3, 3])
            stream.log(ENTITIES["drift_corrected"], rr.LineStrips3D(
                [np.array(drift_so_far)], colors=[(40, 120, 255)], radii=[radius], labels=["drift-corrected"]))
            counts["drift_corrected_poses"] += 1
        if name in inputs.ate and math.isfinite(inputs.ate[name]):
            stream.log(ENTITIES["ate"], rr.Scalars(float(inputs.ate[name])))
            counts["ate_values"] += 1


def _unscaled(T: np.ndarray, scale: float) -> np.ndarray:
    """A pose in metres (model frame scaled by ``scale``) back in model units."""
    out = T.copy()
    out[:3, 3] = T[:3, 3] / scale
    return out
