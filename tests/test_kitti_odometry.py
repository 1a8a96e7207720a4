"""KITTI odometry reader and the temporal variant on real frames (../shared, skipped when absent)."""
import shutil

import numpy as np
import pytest
from omegaconf import OmegaConf

from conftest import KITTI_ODOMETRY, needs_kitti_odometry
from drivesfm import datasets, evaluation, mapping, pairs
from drivesfm.config import ConfigError
from drivesfm.features import SiftExtractor
from drivesfm.io import InputError, read_image
from drivesfm.matching import PairMatcher
from drivesfm.poses import camera_poses
from drivesfm.sequence import Sequence


def materialize(out, **conf):
    out.mkdir()
    datasets.materialize(OmegaConf.create({"name": "kitti_odometry", **conf}), out)
    return Sequence.load(out)


def test_root_is_required(tmp_path):
    with pytest.raises(ConfigError, match="dataset.root is not set"):
        materialize(tmp_path / "seq")


@needs_kitti_odometry
def test_reader_gets_intrinsics_and_poses(tmp_path):
    seq = materialize(tmp_path / "seq", root=str(KITTI_ODOMETRY), first=0, last=4)
    assert seq.names == [f"{i:06d}.png" for i in range(5)]
    assert seq.camera.fx == pytest.approx(707.0912) and seq.camera.cx == pytest.approx(601.8873)
    assert (seq.camera.width, seq.camera.height) == (1226, 370)
    np.testing.assert_allclose(seq.poses["000000.png"], np.eye(4), atol=1e-6)


@needs_kitti_odometry
def test_missing_frame_is_named(tmp_path):
    with pytest.raises(InputError, match="000051.png"):
        materialize(tmp_path / "seq", root=str(KITTI_ODOMETRY), first=40, last=60)


@needs_kitti_odometry
def test_corrupt_frame_is_named(tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(KITTI_ODOMETRY / "poses", root / "poses")
    img_dir = root / "sequences" / "06" / "image_0"
    img_dir.mkdir(parents=True)
    shutil.copy(KITTI_ODOMETRY / "sequences" / "06" / "calib.txt", root / "sequences" / "06")
    for i in range(3):
        shutil.copy(KITTI_ODOMETRY / "sequences" / "06" / "image_0" / f"{i:06d}.png", img_dir)
    (img_dir / "000001.png").write_bytes(b"\x89PNG truncated")
    with pytest.raises(InputError, match="000001.png: cannot decode"):
        materialize(tmp_path / "seq", root=str(root), first=0, last=2)


@needs_kitti_odometry
def test_temporal_variant_registers_all_frames_accurately(tmp_path):
    seq = materialize(tmp_path / "seq", root=str(KITTI_ODOMETRY))
    extractor = SiftExtractor()
    feats = {n: extractor(read_image(seq.image_path(n))) for n in seq.names}
    pair_list = pairs.make_pairs(seq.names, {"method": "window", "k": 5})
    matcher = PairMatcher(None, seq.camera, seed=0)
    matches = {(a, b): matcher.match(a, feats[a], b, feats[b]) for a, b in pair_list}
    rec, stats = mapping.reconstruct(seq.images_dir, seq.names, seq.camera, feats, matches, seed=0)
    assert stats["num_registered"] == 51
    result = evaluation.evaluate_trajectory(seq.names, seq.poses, camera_poses(rec))
    assert result["num_evaluated"] == 51
    assert result["ate"]["rmse"] <= 0.05
    # Same config, same numbers: a second mapping run gives the identical model.
    again, _ = mapping.reconstruct(seq.images_dir, seq.names, seq.camera, feats, matches, seed=0)
    first, second = camera_poses(rec), camera_poses(again)
    assert first.keys() == second.keys()
    for name in first:
        np.testing.assert_array_equal(first[name], second[name])


@needs_kitti_odometry
def test_a_calibration_of_zeros_fails_at_download_naming_the_file(tmp_path):
    """P0 of twelve zeros parses; fx = 0 is caught at download, not later as a singular matrix."""
    root = tmp_path / "kitti"
    (root / "sequences" / "06" / "image_0").mkdir(parents=True)
    (root / "poses").mkdir()
    for i in range(3):
        shutil.copy(KITTI_ODOMETRY / "sequences" / "06" / "image_0" / f"{i:06d}.png",
                    root / "sequences" / "06" / "image_0")
    shutil.copy(KITTI_ODOMETRY / "poses" / "06.txt", root / "poses")
    (root / "sequences" / "06" / "calib.txt").write_text("P0: " + " ".join(["0"] * 12) + "\n")
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(InputError, match=r"calib.txt \(P0\): focal lengths must be positive, got fx=0"):
        datasets.materialize(OmegaConf.create({"name": "kitti_odometry", "root": str(root), "last": 2}), out)
