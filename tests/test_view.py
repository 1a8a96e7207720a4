"""The rerun recording of a variant (drivesfm/view.py), read back with rerun's own dataframe API.

A small pycolmap model (``synthesize_dataset``) stands in for a variant's final model; the
evaluation's trajectory is that model under a known similarity, so the recorded cameras and
points must land exactly where the similarity puts them. Checked: every entity is there, one
image per frame, one camera pose per registered frame, one ATE value per evaluated frame, the
model's point count, the keypoint classes of each policy, the timestamps timeline, and the
degenerate recordings (no model, no ground truth, view disabled).
"""
from __future__ import annotations

import numpy as np
import pycolmap
import pytest
from omegaconf import OmegaConf
from rerun import chunk as rr_chunk
from scipy.spatial.transform import Rotation

from drivesfm import view
from drivesfm.config import ConfigError, merge
from drivesfm.sequence import Camera
from drivesfm.params import GROUPS

W, H = 96, 48
SIM = view.Similarity(2.5, Rotation.from_euler("xyz", [10, -30, 5], degrees=True).as_matrix(),
                      np.array([1.0, -2.0, 0.5]))


def conf(**overrides):
    return merge(view.default_conf, overrides, where="view", rules=view.rules)


def model():
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs, opts.num_frames_per_rig, opts.num_points3D = 1, 6, 40
    opts.camera_width, opts.camera_height = W, H
    opts.camera_model_id = pycolmap.CameraModelId.PINHOLE
    opts.camera_params = [80.0, 80.0, W / 2, H / 2]
    return pycolmap.synthesize_dataset(opts)


def inputs(rec, policy="static", gt=True, **extra):
    poses = view.model_cameras(rec) if rec is not None else {}
    names = sorted(poses) if poses else [f"frame{i:06d}.png" for i in range(6)]
    names = names + ["unregistered.png"]  # a frame the model left out
    target = {n: SIM.pose(T) for n, T in poses.items()} if gt else {n: T.copy() for n, T in poses.items()}
    rng = np.random.default_rng(0)
    kps = {n: rng.uniform([0, 0], [W, H], size=(30, 2)).astype(np.float32) for n in names}
    mask = np.zeros((H, W), bool)
    mask[:, : W // 2] = True  # left half dynamic
    labels = np.where(mask, 13, 0).astype(np.uint8)  # car / road
    return view.Inputs(
        variant="semantic", label="+temporal+semantic", policy=policy, names=names,
        camera=Camera(W, H, 80.0, 80.0, W / 2, H / 2),
        image=lambda n: np.full((H, W, 3), 120, np.uint8), labels=lambda n: labels, mask=lambda n: mask,
        keypoints=lambda n: kps[n], rec=rec, target=target,
        gt={n: T for n, T in target.items()} if gt else {},
        ate={n: 0.01 * i for i, n in enumerate(sorted(target))} if gt else {}, **extra)


def read(path):
    """(per-frame table, static table) of a recording, through rerun's dataframe API."""
    store = rr_chunk.RrdReader(path).stream().collect()
    frames = store.reader(index="frame").to_arrow_table().to_pandas()
    static = store.reader(index=None).to_arrow_table().to_pandas()
    return frames, static


def column(table, entity, component):
    key = f"/{entity}:{component}"
    assert key in table.columns, f"no {key} in {sorted(table.columns)}"
    return table[key]


def count(table, entity, component):
    return int(column(table, entity, component).notna().sum())


def test_recording_holds_every_entity_per_frame(tmp_path):
    rec = model()
    data = inputs(rec, road_scale=2.0, surface=np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0]]),
                  surface_intensity=np.array([10, 200], np.uint8),
                  drift={n: T.copy() for n, T in view.model_cameras(rec).items()})
    path = tmp_path / "semantic.rrd"
    summary = view.write_recording(path, data, conf())
    frames, static = read(path)
    registered = len(view.model_cameras(rec))
    assert len(frames) == len(data.names) == registered + 1
    E = view.ENTITIES
    assert count(frames, E["image"], "EncodedImage:blob") == len(data.names)
    assert count(frames, E["segmentation"], "SegmentationImage:buffer") == len(data.names)
    assert count(frames, E["mask"], "SegmentationImage:buffer") == len(data.names)
    assert count(frames, E["keypoints"], "Points2D:positions") == len(data.names)
    assert count(frames, E["camera"], "Transform3D:translation") == registered
    assert count(frames, E["estimate"], "LineStrips3D:strips") == registered
    assert count(frames, E["drift_corrected"], "LineStrips3D:strips") == registered
    assert count(frames, E["ate"], "Scalars:scalars") == registered
    assert summary["camera_poses"] == registered and summary["images"] == len(data.names)
    # static: intrinsics at the image size, the model's points, the road, the ground truth, the notes
    K = np.asarray(column(static, E["camera"], "Pinhole:image_from_camera")[0][0]).reshape(3, 3)
    assert np.allclose(sorted(K.ravel()), sorted([80.0, 0, W / 2, 0, 80.0, H / 2, 0, 0, 1]))
    points = np.stack(column(static, E["points"], "Points3D:positions")[0])
    assert len(points) == rec.num_points3D() == summary["points"]
    xyz = np.array([rec.points3D[i].xyz for i in sorted(rec.points3D)])
    assert np.allclose(points, SIM.points(xyz), atol=1e-4)  # the model brought into the aligned frame
    assert len(np.stack(column(static, E["road"], "Points3D:positions")[0])) == 2
    assert len(np.stack(column(static, E["ground_truth"], "LineStrips3D:strips")[0][0])) == registered
    notes = column(static, E["notes"], "TextDocument:text")[0][0]
    assert "+temporal+semantic" in notes and f"{registered} of {len(data.names)} frames registered" in notes
    # each registered frame's camera is where the evaluation's trajectory has it
    names = frames["frame"].map(dict(enumerate(data.names)))
    for name, t in zip(names, column(frames, E["camera"], "Transform3D:translation")):
        if name in data.target:
            assert np.allclose(np.asarray(t[0]), data.target[name][:3, 3], atol=1e-4)
        else:
            assert t is None


def test_fit_similarity_recovers_the_alignment():
    poses = view.model_cameras(model())
    sim, residual = view.fit_similarity(poses, {n: SIM.pose(T) for n, T in poses.items()})
    assert sim.scale == pytest.approx(SIM.scale) and np.allclose(sim.R, SIM.R) and np.allclose(sim.t, SIM.t)
    assert residual < 1e-9


@pytest.mark.parametrize("policy, expected", [
    ("all", {view.KEPT, view.KEPT_ON_MASK}),
    ("static", {view.KEPT, view.DROPPED_DYNAMIC}),
    ("moving", {view.MOVING_BASE + s for s in range(4)}),
])
def test_keypoints_carry_the_policys_classes(tmp_path, policy, expected):
    rec = model()
    states = {}
    def state(n):  # noqa: E306 - cycle the four policy-moving states
        states.setdefault(n, np.arange(30) % 4)
        return states[n]
    data = inputs(rec, policy=policy, states=state if policy == "moving" else None,
                  moving_states=["static class", "kept", "dropped: moving", "dropped: unsure"])
    path = tmp_path / f"{policy}.rrd"
    view.write_recording(path, data, conf())
    frames, _ = read(path)
    classes = column(frames, view.ENTITIES["keypoints"], "Points2D:class_ids")
    seen = set(np.concatenate([np.asarray(c) for c in classes]).tolist())
    assert seen == expected
    if policy != "moving":  # the left half of every frame is on the mask
        kps = data.keypoints(data.names[0])
        on = np.asarray(classes[0]) != view.KEPT
        assert np.array_equal(on, kps[:, 0] < W / 2)


def test_no_model_still_records_frames_and_masks_and_says_so(tmp_path):
    data = inputs(None, no_model_reason="mapping registered no frames")
    path = tmp_path / "baseline.rrd"
    summary = view.write_recording(path, data, conf(image_scale=0.5, image_format="png"))
    frames, static = read(path)
    E = view.ENTITIES
    assert count(frames, E["image"], "EncodedImage:blob") == len(data.names)
    assert count(frames, E["mask"], "SegmentationImage:buffer") == len(data.names)
    assert f"/{E['camera']}:Transform3D:translation" not in frames.columns
    assert f"/{E['points']}:Points3D:positions" not in static.columns
    assert summary["camera_poses"] == 0 and summary["image_size"] == [W // 2, H // 2]
    assert "No model: mapping registered no frames" in column(static, E["notes"], "TextDocument:text")[0][0]
    media = column(frames, E["image"], "EncodedImage:media_type").dropna()
    assert all(m[0] == "image/png" for m in media)


def test_without_ground_truth_the_estimate_is_shown_in_its_own_frame(tmp_path):
    rec = model()
    data = inputs(rec, gt=False, times={n: 0.1 * i for i, n in enumerate(sorted(view.model_cameras(rec)))})
    path = tmp_path / "video.rrd"
    view.write_recording(path, data, conf())
    frames, static = read(path)
    E = view.ENTITIES
    assert "time" in frames.columns  # the timestamps' timeline
    assert f"/{E['ground_truth']}:LineStrips3D:strips" not in static.columns
    assert f"/{E['ate']}:Scalars:scalars" not in frames.columns
    assert count(frames, E["camera"], "Transform3D:translation") == len(view.model_cameras(rec))
    points = np.stack(column(static, E["points"], "Points3D:positions")[0])
    assert np.allclose(points, [rec.points3D[i].xyz for i in sorted(rec.points3D)], atol=1e-5)
    assert "No ground truth" in column(static, E["notes"], "TextDocument:text")[0][0]


def test_disabled_view_writes_a_note_only(tmp_path):
    path = tmp_path / "semantic.rrd"
    view.write_recording(path, inputs(model()), conf(enabled=False))
    store = rr_chunk.RrdReader(path).stream().collect()
    static = store.reader(index=None).to_arrow_table().to_pandas()
    assert "view.enabled` is false" in column(static, view.ENTITIES["notes"], "TextDocument:text")[0][0]
    with pytest.raises(ValueError, match="Index 'frame' does not exist"):  # nothing on the timeline
        store.reader(index="frame")


def test_config_is_a_validated_group():
    assert GROUPS["view"] == "drivesfm.view"
    with pytest.raises(ConfigError, match=r"view.image_scale"):
        conf(image_scale=0)
    with pytest.raises(ConfigError, match=r"view.image_format"):
        conf(image_format="gif")
    with pytest.raises(ConfigError, match=r"view: unknown key 'bogus'|view.bogus|bogus"):
        conf(bogus=1)
    assert OmegaConf.to_container(conf()) == view.default_conf


def test_stage_reads_timestamps_and_frame_errors(tmp_path):
    from stages.view import read_frame_ate, read_times

    (tmp_path / "times.txt").write_text("000000.png 0.000000\n000001.png 0.103600\n")
    assert read_times(tmp_path / "times.txt") == {"000000.png": 0.0, "000001.png": 0.1036}
    assert read_times(tmp_path / "missing.txt") is None
    (tmp_path / "frames.csv").write_text("frame,name,error,error_m\n0,000000.png,ATE,0.5\n"
                                         "0,000000.png,RPE,0.1\n1,000001.png,ATE,0.25\n")
    assert read_frame_ate(tmp_path / "frames.csv") == {"000000.png": 0.5, "000001.png": 0.25}
