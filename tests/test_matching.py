"""The vectorised SIFT matching rule (drivesfm.matching.mutual_nearest_neighbours) against a plain loop."""
from __future__ import annotations

import numpy as np
import pytest

from drivesfm import matching


def reference(d0, d1, max_ratio, max_distance, cross_check):
    """COLMAP's rule, one descriptor at a time, in float64."""
    u0, u1 = (d / np.linalg.norm(d, axis=1, keepdims=True) for d in (d0.astype(float), d1.astype(float)))
    out = []
    dist = np.sqrt(np.maximum(2 - 2 * (u0 @ u1.T), 0))
    for i in range(len(u0)):
        order = np.argsort(dist[i], kind="stable")
        j, d1, d2 = order[0], dist[i, order[0]], dist[i, order[1]]
        if not (d1 < max_distance and d1 < max_ratio * d2):
            continue
        if cross_check and np.argmin(dist[:, j]) != i:
            continue
        out.append((i, j))
    return np.array(out, np.int64).reshape(-1, 2)


@pytest.mark.parametrize("cross_check", [True, False])
def test_mutual_nearest_neighbours_is_colmaps_rule(cross_check):
    rng = np.random.default_rng(0)
    d1 = rng.integers(0, 255, (300, 128)).astype(np.uint8)
    d0 = d1[rng.permutation(300)[:200]].astype(int) + rng.integers(-20, 21, (200, 128))
    d0 = np.concatenate([np.clip(d0, 0, 255), rng.integers(0, 255, (100, 128))]).astype(np.uint8)
    got = matching.mutual_nearest_neighbours(matching.Descriptors.of(d0), matching.Descriptors.of(d1), 0.8, 0.7,
                                             cross_check)
    want = reference(d0, d1, 0.8, 0.7, cross_check)
    np.testing.assert_array_equal(got, want)
    assert 150 < len(got) <= 200  # the perturbed copies match, the random ones do not


def test_mutual_nearest_neighbours_cross_check_drops_a_shared_nearest_neighbour():
    u1 = matching.Descriptors.of(np.array([[255] + [0] * 127, [0, 255] + [0] * 126], np.uint8))
    u0 = matching.Descriptors.of(np.array([[255, 10] + [0] * 126, [255, 20] + [0] * 126], np.uint8))
    # both of u0 are nearest to u1[0] (ratio test passes); only the nearer keeps it when cross-checked
    np.testing.assert_array_equal(matching.mutual_nearest_neighbours(u0, u1, 0.9, 0.9, True), [[0, 0]])
    assert len(matching.mutual_nearest_neighbours(u0, u1, 0.9, 0.9, False)) == 2
    one = matching.Descriptors(u0.values[:1], u0.inv_norm[:1])
    assert len(matching.mutual_nearest_neighbours(one, u1)) == 0  # fewer than 2 descriptors


def test_descriptor_similarity_does_not_depend_on_the_blas_kernel():
    """The cosine of SIFT descriptors is the same bits whatever the summation order (CPU kernel):
    the integer products are exact, the normalisation elementwise. Simulated here by summing the
    128 products in three different orders."""
    rng = np.random.default_rng(1)
    d0 = rng.integers(0, 256, (50, 128)).astype(np.uint8)
    d1 = rng.integers(0, 256, (60, 128)).astype(np.uint8)
    a, b = matching.Descriptors.of(d0), matching.Descriptors.of(d1)
    ref = a.cosine(b)
    products = a.values[:, None, :] * b.values[None, :, :]  # exact in float32
    for order in (np.arange(128), np.arange(128)[::-1], rng.permutation(128)):
        acc = np.zeros((50, 60), np.float32)
        for k in order:
            acc += products[:, :, k]
        acc *= a.inv_norm[:, None]
        acc *= b.inv_norm[None, :]
        assert np.array_equal(acc, ref)
    pairs = np.array([[0, 0], [3, 7], [49, 59]])
    assert np.array_equal(a.pair_cosine(b, pairs), ref[pairs[:, 0], pairs[:, 1]])
    # unit vectors do not have that property: their float32 products round differently per order
    u0, u1 = matching.unit_descriptors(d0), matching.unit_descriptors(d1)
    fwd = np.zeros((50, 60), np.float32)
    bwd = np.zeros((50, 60), np.float32)
    for k in range(128):
        fwd += u0[:, None, k] * u1[None, :, k]
        bwd += u0[:, None, 127 - k] * u1[None, :, 127 - k]
    assert not np.array_equal(fwd, bwd)
