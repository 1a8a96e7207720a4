import numpy as np
import pytest

from drivesfm.evaluation import evaluate_trajectory


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _loop(n=40, radius=20.0):
    """Camera-to-world poses on a circle, each position visited by two consecutive frames."""
    poses = {}
    for i in range(n):
        a = 2 * np.pi * (i // 2) / (n // 2)
        T = np.eye(4)
        T[:3, :3] = _rot_z(a)
        T[:3, 3] = [radius * np.cos(a), radius * np.sin(a), 0.0]
        poses[f"{i:06d}.png"] = T
    return poses


def _sim3(poses, s, R, t):
    out = {}
    for n, T in poses.items():
        U = np.eye(4)
        U[:3, :3] = R @ T[:3, :3]
        U[:3, 3] = s * R @ T[:3, 3] + t
        out[n] = U
    return out


def test_sim3_transformed_ground_truth_has_zero_ate_and_recovers_scale():
    gt = _loop()
    est = _sim3(gt, 0.25, _rot_z(0.7) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]), np.array([3, -2, 5.0]))
    res = evaluate_trajectory(list(gt), gt, est)
    assert res["ate"]["rmse"] < 1e-9
    assert res["rpe_translation"]["rmse"] < 1e-9
    assert res["scale"] == pytest.approx(4.0)
    assert res["num_evaluated"] == len(gt)


def test_known_perturbation_gives_its_ate():
    # Two frames per position on a circle of radius r, offset by +d and -d along z.
    # By symmetry Umeyama's rotation and translation are the identity; its scale is
    # var(gt) / var(est) = r^2 / (r^2 + d^2), so every frame's error is
    # sqrt((1 - s)^2 r^2 + s^2 d^2).
    d, r = 0.3, 20.0
    s = r**2 / (r**2 + d**2)
    expected = np.sqrt((1 - s) ** 2 * r**2 + s**2 * d**2)
    gt = _loop(radius=r)
    est = {}
    for i, (n, T) in enumerate(gt.items()):
        U = T.copy()
        U[2, 3] += d if i % 2 == 0 else -d
        est[n] = U
    res = evaluate_trajectory(list(gt), gt, est)
    assert res["ate"]["rmse"] == pytest.approx(expected, rel=1e-9)
    assert res["ate"]["max"] == pytest.approx(expected, rel=1e-9)
    assert res["scale"] == pytest.approx(s, rel=1e-9)


def test_unregistered_and_unposed_frames_are_counted_not_evaluated():
    gt = _loop()
    names = list(gt)
    est = {n: T for n, T in gt.items() if n not in names[:5]}
    gt_partial = {n: T for n, T in gt.items() if n not in names[-3:]}
    res = evaluate_trajectory(names, gt_partial, est)
    assert res["num_registered"] == len(names) - 5
    assert res["num_with_gt"] == len(names) - 3
    assert res["num_evaluated"] == len(names) - 8
    assert res["registered_ratio"] == pytest.approx((len(names) - 5) / len(names))


def test_failed_reconstruction_is_a_result():
    gt = _loop()
    res = evaluate_trajectory(list(gt), gt, {})
    assert res["num_registered"] == 0
    assert np.isnan(res["ate"]["rmse"])
