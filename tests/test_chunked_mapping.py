"""Chunked mapping of a long route: overlapping chunks mapped on their own, aligned, merged.

The street of tests/street_scene.py (sparser than the sequential mapper's, for speed),
100 frames, in chunks of at most 40 frames that overlap by 10: every frame must end in
one merged model, as accurate as the single mapper's. Its first 70 frames (two chunks)
check determinism and a route cut inside the overlap; a route shorter than one chunk
is mapped by the single mapper.
"""
from __future__ import annotations

import pickle

import numpy as np
import pytest

from drivesfm import evaluation, mapping
from drivesfm.config import ConfigError
from drivesfm.io import write_png
from drivesfm.poses import camera_poses
from street_scene import CAMERA, observations, street, window_matches

NUM_FRAMES, K, POINTS_PER_M = 100, 5, 6.0
CHUNKS = {"length": 40, "overlap": 10}


def test_chunk_ranges_cover_the_route_with_the_overlap():
    assert mapping.chunked.chunk_ranges(100, 40, 10) == [(0, 40), (30, 70), (60, 100)]
    assert mapping.chunked.chunk_ranges(150, 200, 30) == [(0, 150)]
    for n, length, overlap in [(411, 200, 30), (1000, 200, 30), (201, 200, 30), (97, 40, 10)]:
        ranges = mapping.chunked.chunk_ranges(n, length, overlap)
        assert ranges[0][0] == 0 and ranges[-1][1] == n
        assert all(e - s <= length for s, e in ranges), ranges
        assert all(a[1] - b[0] >= overlap for a, b in zip(ranges, ranges[1:])), ranges
        assert max(e - s for s, e in ranges) - min(e - s for s, e in ranges) <= 1, ranges


def test_chunk_config_is_checked():
    with pytest.raises(ConfigError, match="mapper.chunks.overlap"):
        mapping.load_conf({"chunks": {"length": 30, "overlap": 30}})
    with pytest.raises(ConfigError, match="mapper.chunks.align"):
        mapping.load_conf({"chunks": {"align": "poses"}})
    assert not mapping.chunked.uses_chunks(1000, mapping.load_conf({"chunks": {"length": 0}}).chunks)


@pytest.fixture(scope="module")
def long_street(tmp_path_factory):
    points, poses = street(NUM_FRAMES, points_per_m=POINTS_PER_M)
    names = sorted(poses)
    feats, point_of = observations(points, poses)
    matches = window_matches(names, point_of, K)
    image_dir = tmp_path_factory.mktemp("long_street")
    for name in names:
        write_png(image_dir / name, np.zeros((CAMERA.height, CAMERA.width), np.uint8))
    return image_dir, names, poses, feats, matches


@pytest.fixture(scope="module")
def single(long_street):
    image_dir, names, poses, feats, matches = long_street
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"chunks": {"length": 0}})
    return rec, stats


@pytest.fixture(scope="module", params=["junctions", "global"])
def chunked(long_street, request):
    """Merged, then refined around each junction (the default) or over the whole model."""
    image_dir, names, poses, feats, matches = long_street
    conf = {"chunks": {**CHUNKS, "refine": request.param}}
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, conf)
    return rec, stats


def ate(names, poses, rec) -> float:
    result = evaluation.evaluate_trajectory(names, poses, camera_poses(rec))
    assert result["num_evaluated"] == len(names)
    return result["ate"]["rmse"]


def test_chunks_merge_into_one_model_as_accurate_as_the_single_mapper(long_street, single, chunked):
    image_dir, names, poses, feats, matches = long_street
    rec, stats = chunked
    assert "chunks" not in single[1]
    assert stats["num_chunks"] == 3 and [c["range"] for c in stats["chunks"]] == [[0, 40], [30, 70], [60, 100]]
    assert stats["num_models"] == 1 and stats["num_registered"] == len(names), stats
    assert stats["unregistered_frames"] == [] and stats["num_merged"] == 2
    for chunk in stats["chunks"]:
        assert chunk["num_registered"] == 40 and chunk["unregistered_frames"] == [], chunk
        (i, j), = chunk["init_pairs"]  # route frames, inside the chunk
        assert chunk["range"][0] <= i < j < chunk["range"][1], chunk
    for chunk in stats["chunks"][1:]:
        assert chunk["alignment"]["shared_frames"] == 10
        assert chunk["alignment"]["num_inliers"] >= 0.8 * chunk["alignment"]["correspondences"], chunk
        assert chunk["alignment"]["centre_rmse_steps"] < 1.5, chunk  # before the global BA
    # the two chunks' points of one scene point were joined: tracks run across the overlaps
    assert rec.compute_mean_track_length() > 0.9 * single[0].compute_mean_track_length()
    assert ate(names, poses, rec) < max(1.2 * ate(names, poses, single[0]), 0.05)


def first(long_street, num_frames: int, keep=lambda i, j: True):
    """The long street's first ``num_frames`` frames, with the matches ``keep(i, j)`` accepts."""
    image_dir, names, poses, feats, matches = long_street
    names = names[:num_frames]
    index = {n: i for i, n in enumerate(names)}
    sub = {p: r for p, r in matches.items() if p[0] in index and p[1] in index and keep(index[p[0]], index[p[1]])}
    return image_dir, names, poses, feats, sub


def test_chunked_mapping_is_deterministic(long_street):
    image_dir, names, poses, feats, matches = first(long_street, 70)
    runs = [mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"chunks": CHUNKS}) for _ in range(2)]
    assert runs[0][1]["num_chunks"] == 2 and runs[0][1] == runs[1][1]
    a, b = camera_poses(runs[0][0]), camera_poses(runs[1][0])
    assert len(a) == 70 and a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


def test_chunks_mapped_on_a_pool_give_the_model_mapped_in_process(long_street):
    """Two worker processes map the chunks side by side: the same poses to the bit, the same stats."""
    from drivesfm import executor

    image_dir, names, poses, feats, matches = first(long_street, 70)
    ref = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"chunks": CHUNKS})
    with executor.start({"workers": 2, "chunk_size": 1}) as ex:
        pooled = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"chunks": CHUNKS}, executor=ex)
        assert not ex.in_process
    assert pooled[1]["num_chunks"] == 2 and pooled[1] == ref[1]
    a, b = camera_poses(ref[0]), camera_poses(pooled[0])
    assert len(a) == 70 and a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])


def test_a_chunk_that_cannot_be_aligned_starts_a_new_model(long_street):
    """No match across frames 34|35, inside the overlap (30-39) of the two chunks: the second
    chunk's model shares no frame with the first's. The merge reports it and keeps both."""
    image_dir, names, poses, feats, matches = first(long_street, 70, keep=lambda i, j: not (i < 35 <= j))
    rec, stats = mapping.reconstruct(image_dir, names, CAMERA, feats, matches, {"chunks": CHUNKS})
    assert stats["num_chunks"] == 2 and stats["num_models"] == 2 and stats["model_sizes"] == [35, 35], stats
    assert stats["chunks"][0]["unregistered_frames"] == list(range(35, 40)), stats["chunks"][0]
    assert stats["chunks"][1]["unregistered_frames"] == list(range(30, 35)), stats["chunks"][1]
    assert stats["chunks"][1]["alignment"]["failed"] == "fewer than 3 shared frames", stats["chunks"][1]
    assert stats["num_merged"] == 0 and stats["unregistered_frames"] == []


def test_chunk_tasks_are_plain_data(tmp_path):
    task = mapping.chunked.ChunkTask(0, 0, 40, str(tmp_path / "db"), list(range(1, 41)),
                                     [f"{i:06d}.png" for i in range(40)], dict(mapping.default_conf), 0,
                                     str(tmp_path / "chunk"))
    assert pickle.loads(pickle.dumps(task)) == task


def test_each_chunk_maps_from_its_own_copy_of_the_database(long_street, tmp_path, monkeypatch):
    """Pool workers map chunks of one route database side by side. COLMAP opens a database
    read-write with no busy timeout, and on the 411-frame route two workers opening the one file
    at once failed with "database is locked"; so a chunk opens a private copy, never the route's."""
    import pycolmap

    image_dir, names, poses, feats, matches = first(long_street, 40)
    db_path = tmp_path / "route.db"
    ids = mapping.colmap.build_database(db_path, image_dir, names, CAMERA, feats, matches)
    task = mapping.chunked.ChunkTask(0, 0, 40, str(db_path), [ids[n] for n in names], names,
                                     dict(mapping.load_conf(None)), 0, str(tmp_path / "chunk"))
    opened, real_open = [], pycolmap.Database.open
    monkeypatch.setattr(pycolmap.Database, "open", lambda path, *a: opened.append(str(path)) or real_open(path, *a))
    out = mapping.chunked.map_chunk(task)
    assert out["num_registered"] == 40 and out["model_dir"] is not None, out
    assert opened and str(db_path) not in opened, opened


def test_short_route_uses_the_single_mapper(long_street):
    image_dir, short, poses, feats, sub = first(long_street, 30)
    rec, stats = mapping.reconstruct(image_dir, short, CAMERA, feats, sub, {"chunks": CHUNKS})
    ref, ref_stats = mapping.reconstruct(image_dir, short, CAMERA, feats, sub, {"chunks": {"length": 0}})
    assert "chunks" not in stats and stats == ref_stats
    a, b = camera_poses(rec), camera_poses(ref)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
