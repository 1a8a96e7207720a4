"""Sequence-aware mapping on a street built to break COLMAP's unordered mapper.

A camera drives down a corridor of wall and ground points; a stretch of frames sees
only 20 matchable points (a car filling the view, a turn): fewer than the 30 inliers
COLMAP's PnP needs, so its mapper splits the route there. The sequential mapper
bridges the stretch (relaxed PnP, structure-less resectioning) and keeps one model.
"""
from __future__ import annotations

from functools import reduce

import numpy as np
import pytest

from drivesfm import evaluation, mapping
from drivesfm.io import write_png
from drivesfm.poses import camera_poses
from street_scene import CAMERA, observations, street, window_matches

NUM_FRAMES, K = 40, 5
STRETCH = range(18, 23)  # frames that see only the few shared points


@pytest.fixture(scope="module")
def cut_street(tmp_path_factory):
    points, poses = street(NUM_FRAMES)
    names = sorted(poses)
    feats, point_of = observations(points, poses)
    # 20 points seen all through the stretch: enough for relaxed PnP (15), not for COLMAP's (30)
    seen = reduce(np.intersect1d, [point_of[names[f]] for f in range(STRETCH[0] - 1, STRETCH[-1] + 2)])
    shared = np.random.default_rng(3).choice(seen, 20, replace=False)
    matches = window_matches(names, point_of, K, STRETCH, shared)
    image_dir = tmp_path_factory.mktemp("street")
    for name in names:
        write_png(image_dir / name, np.zeros((CAMERA.height, CAMERA.width), np.uint8))
    return image_dir, names, poses, feats, matches


def test_colmap_mapper_splits_the_cut_route(cut_street):
    image_dir, names, poses, feats, matches = cut_street
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"strategy": "colmap"})
    assert stats["num_registered"] < len(names), stats


def test_sequential_mapper_bridges_the_cut_in_one_model(cut_street):
    image_dir, names, poses, feats, matches = cut_street
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"strategy": "sequential"})
    assert stats["num_models"] == 1 and stats["num_registered"] == len(names), stats
    assert stats["registration_methods"].get("relaxed", 0) + stats["registration_methods"].get(
        "structure_less", 0) >= 1, stats
    result = evaluation.evaluate_trajectory(names, poses, camera_poses(rec))
    assert result["num_evaluated"] == len(names)
    assert result["ate"]["rmse"] < 0.1, result["ate"]  # metres, on a 40 m route


def test_sequential_mapper_is_deterministic(cut_street):
    image_dir, names, poses, feats, matches = cut_street
    first, _ = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"strategy": "sequential"})
    second, _ = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"strategy": "sequential"})
    a, b = camera_poses(first), camera_poses(second)
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


class _TwoViewOracle:
    """Stands in for IncrementalMapper's two-view check: ``passes[(i, j)]`` is the largest
    ``init_min_tri_angle`` (degrees) the pair passes."""

    def __init__(self, passes):
        self.passes = passes

    def estimate_initial_two_view_geometry(self, opts, i, j):
        return "pose" if self.passes.get((i, j), -1.0) >= opts.init_min_tri_angle else None


def _initial_pair(passes, num_frames=12, **conf):
    import pycolmap

    from drivesfm.mapping.sequential import SequentialMapper, load_conf

    mapper = SequentialMapper.__new__(SequentialMapper)  # no database: only the pair search runs
    mapper.conf = load_conf(conf)
    mapper.order = list(range(num_frames))
    mapper.registered = np.zeros(num_frames, bool)
    mapper.matchable = np.ones(num_frames, bool)
    mapper.options = mapping.pipeline_options(mapping.load_conf(), seed=0)
    mapper.mapper = _TwoViewOracle(passes)
    return mapper._initial_pair(0)


def test_initial_pair_prefers_wider_gaps_to_a_large_angle_between_near_frames():
    # frames 0-1 and 3-5 pass the 4 degree threshold (a wrong pose fitting the matches), 2-6 only 2 degrees
    passes = {(0, 1): 6.0, (3, 5): 6.0, (2, 6): 2.0}
    i, j, _, angle = _initial_pair(passes)
    assert (i, j, angle) == (2, 6, 2.0)
    i, j, _, angle = _initial_pair(passes, init_min_gap=1)  # the previous rule: first frame, widest pair
    assert (i, j, angle) == (0, 1, 4.0)


def test_initial_pair_falls_back_to_near_frames_when_no_wider_pair_passes():
    i, j, _, _ = _initial_pair({(4, 5): 1.0})
    assert (i, j) == (4, 5)
    assert _initial_pair({}) is None


@pytest.mark.parametrize("blank", [0, 10])
def test_a_frame_without_keypoints_is_left_unregistered(cut_street, blank):
    """An all-black frame (a tunnel, a lens cap, a dropped frame), first or in the middle: no
    keypoints, no matches. It is reported unregistered and mapping goes on past it."""
    image_dir, names, poses, feats, matches = cut_street
    feats = dict(feats)
    feats[names[blank]] = {k: v[:0] for k, v in feats[names[blank]].items()}
    matches = {p: m for p, m in matches.items() if names[blank] not in p}
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"strategy": "sequential"})
    registered = set(camera_poses(rec))
    assert names[blank] not in registered and len(registered) >= len(names) - 2, stats
    assert blank in stats["unregistered_frames"]


def test_nothing_verifies_is_a_result(cut_street):
    image_dir, names, poses, feats, matches = cut_street
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, {}, {"strategy": "sequential"})
    assert rec is None and stats["num_registered"] == 0 and stats["num_models"] == 0
