import json

import numpy as np
import pytest

from drivesfm import artifacts
from drivesfm.io import InputError, atomic_path, read_image, write_json
from drivesfm.sequence import Camera, Sequence, read_poses, write_sequence_meta


def test_atomic_dir_leaves_nothing_on_failure(tmp_path):
    out = tmp_path / "artifact"
    with pytest.raises(RuntimeError):
        with atomic_path(out, is_dir=True) as tmp:
            (tmp / "half.txt").write_text("partial")
            raise RuntimeError("boom")
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_atomic_dir_replaces_old_output(tmp_path):
    out = tmp_path / "artifact"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with atomic_path(out, is_dir=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]


def test_json_nan_becomes_null(tmp_path):
    write_json(tmp_path / "m.json", {"ate": float("nan"), "n": np.int64(3), "x": np.float32(0.5)})
    assert json.loads((tmp_path / "m.json").read_text()) == {"ate": None, "n": 3, "x": 0.5}


def test_features_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    feats = {f"{i:06d}.png": {"keypoints": rng.random((5, 2), dtype=np.float32),
                              "scales": rng.random(5, dtype=np.float32),
                              "orientations": rng.random(5, dtype=np.float32),
                              "descriptors": rng.integers(0, 255, (5, 128), dtype=np.uint8),
                              "image_size": np.array([64, 32])} for i in range(2)}
    artifacts.write_features(tmp_path / "f.h5", feats, {"coordinates": "colmap"})
    back = artifacts.read_features(tmp_path / "f.h5")
    for name in feats:
        for key in artifacts.FEATURE_KEYS:
            np.testing.assert_array_equal(back[name][key], feats[name][key])
    with pytest.raises(InputError, match="no features for image"):
        artifacts.read_features(tmp_path / "f.h5", ["missing.png"])


def test_matches_round_trip(tmp_path):
    res = {("a.png", "b.png"): {"matches": np.array([[0, 1], [2, 3]], np.int32),
                                "scores": np.array([0.9, 0.8], np.float32), "num_putative": 5,
                                "config": "CALIBRATED"},
           ("a.png", "c.png"): {"matches": np.zeros((0, 2), np.int32), "scores": np.zeros(0, np.float32),
                                "num_putative": 2, "config": "UNDEFINED"}}
    artifacts.write_matches(tmp_path / "m.h5", dict(reversed(res.items())))
    back = artifacts.read_matches(tmp_path / "m.h5")
    assert set(back) == set(res)
    np.testing.assert_array_equal(back[("a.png", "b.png")]["matches"], res[("a.png", "b.png")]["matches"])
    assert back[("a.png", "c.png")]["num_putative"] == 2
    assert back[("a.png", "c.png")]["matches"].shape == (0, 2)
    assert back[("a.png", "b.png")]["config"] == "CALIBRATED"
    np.testing.assert_array_equal(back[("a.png", "b.png")]["scores"], res[("a.png", "b.png")]["scores"])
    assert list(back) == sorted(res)  # ordered by (name0, name1), whatever the input order


def test_matches_of_the_earlier_group_per_pair_layout_are_still_read(tmp_path):
    import h5py

    with h5py.File(tmp_path / "old.h5", "w") as f:  # a group per pair, no "format"
        g = f.create_group("a.png").create_group("b.png")
        g.create_dataset("matches", data=np.array([[0, 1]], np.int32))
        g.create_dataset("scores", data=np.array([0.5], np.float32))
        g.attrs.update({"num_putative": 4, "config": "CALIBRATED", "tri_angle": 2.0})
    back = artifacts.read_matches(tmp_path / "old.h5")
    assert list(back) == [("a.png", "b.png")] and back[("a.png", "b.png")]["num_putative"] == 4
    with h5py.File(tmp_path / "future.h5", "w") as f:
        f.attrs["format"] = "drivesfm.matches/99"
    with pytest.raises(InputError, match="future.h5.*drivesfm.matches/99"):
        artifacts.read_matches(tmp_path / "future.h5")


def test_sequence_round_trip(tmp_path):
    cam = Camera(100, 50, 80.0, 81.0, 50.0, 25.0)
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    (tmp_path / "images").mkdir()
    write_sequence_meta(tmp_path, ["000000.png", "000001.png"], cam, {"000001.png": T}, {"x": 1})
    seq = Sequence.load(tmp_path)
    assert seq.names == ["000000.png", "000001.png"]
    assert seq.camera == cam
    np.testing.assert_allclose(seq.poses["000001.png"], T)
    assert "000000.png" not in seq.poses


def test_bad_pose_line_names_the_file_and_line(tmp_path):
    (tmp_path / "poses.txt").write_text("a.png 1 0 0 0 0 1 0 0 0 0 1 0\nb.png 1 2 3\n")
    with pytest.raises(InputError, match=r"poses.txt:2"):
        read_poses(tmp_path / "poses.txt")


def test_unreadable_image_names_the_file(tmp_path):
    bad = tmp_path / "000000.png"
    bad.write_bytes(b"not a png")
    with pytest.raises(InputError, match="000000.png: cannot decode"):
        read_image(bad)
    with pytest.raises(InputError, match="missing.png: image file not found"):
        read_image(tmp_path / "missing.png")


def test_debris_of_killed_stages_is_swept_and_nothing_else(tmp_path):
    from drivesfm.io import remove_debris

    keep = [tmp_path / "models" / "mapped" / "semantic" / "sparse", tmp_path / "data" / ".gitignore",
            tmp_path / "eval" / "x" / "trajectory.txt"]
    junk = [tmp_path / "models" / "mapped" / ".semantic.k3j_x9.tmp", tmp_path / "metrics" / ".semantic.json.abc123.tmp.json",
            tmp_path / "data" / ".sequence.q1w2e3.tmp"]
    for p in keep + junk:
        p.parent.mkdir(parents=True, exist_ok=True)
        if p.suffix in (".tmp", "") and "sparse" not in p.name and p.name != ".gitignore":
            p.mkdir()
            (p / "database.db").write_bytes(b"x")
        else:
            p.write_text("x")
    removed = remove_debris([tmp_path / r for r in ("data", "models", "metrics", "eval")])
    assert sorted(removed) == sorted(junk)
    assert all(p.exists() for p in keep) and not any(p.exists() for p in junk)


@pytest.mark.parametrize("is_dir", [True, False])
def test_a_signal_while_the_temporary_is_created_leaves_no_debris(tmp_path, monkeypatch, is_dir):
    """SIGTERM's handler raising right after the temporary is made (a stage stopped just after
    its mkdir, as seen under load) still finds the temporary to remove: no debris."""
    import os

    class Stop(BaseException):   # what a signal handler raises (drivesfm.stage.Terminated)
        pass

    name = "mkdir" if is_dir else "open"
    real = getattr(os, name)

    def make_then_stop(*args, **kwargs):
        made = real(*args, **kwargs)
        if not is_dir:
            os.close(made)
        raise Stop()   # the earliest bytecode after the creation, where a handler can run

    monkeypatch.setattr(os, name, make_then_stop)
    with pytest.raises(Stop):
        with atomic_path(tmp_path / "out", is_dir=is_dir):
            pass
    monkeypatch.undo()
    assert list(tmp_path.iterdir()) == []
