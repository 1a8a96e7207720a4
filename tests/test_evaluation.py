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


def _scaled_loop():
    """Ground truth on a circle of radius 20 m, and the estimate as a Sim(3) of it with scale 4 to metric."""
    gt = _loop()
    est = _sim3(gt, 0.25, _rot_z(0.7) @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]]), np.array([3, -2, 5.0]))
    return gt, est


def test_all_three_alignments_at_the_right_scale_give_zero_ate():
    gt, est = _scaled_loop()
    res = evaluate_trajectory(list(gt), gt, est, road_scale=4.0)
    assert set(res["ate_by_alignment"]) == {"sim3", "se3_road_scale", "se3_path_length"}
    for stats in res["ate_by_alignment"].values():
        assert stats["rmse"] < 1e-9
    assert res["path_length_scale"] == pytest.approx(4.0)
    assert res["road_scale_error_pct"] == pytest.approx(0.0, abs=1e-9)
    assert res["path_length_scale_error_pct"] == pytest.approx(0.0, abs=1e-9)
    assert res["alignment"] == "sim3" and res["ate"] == res["ate_by_alignment"]["sim3"]


def test_wrong_road_scale_gives_its_scale_error_and_ate():
    # 10 % too large: a concentric circle of radius 22 m after the best rigid alignment, 2 m off everywhere.
    gt, est = _scaled_loop()
    res = evaluate_trajectory(list(gt), gt, est, {"alignment": "se3_road_scale"}, road_scale=4.4)
    assert res["road_scale_error_pct"] == pytest.approx(10.0)
    assert res["ate"]["rmse"] == pytest.approx(2.0, rel=1e-6)
    assert res["ate"]["max"] == pytest.approx(2.0, rel=1e-6)
    assert res["ate_by_alignment"]["sim3"]["rmse"] < 1e-9
    # the headline's aligned trajectory is the scaled, rigidly aligned estimate
    radii = [np.linalg.norm(T[:2, 3]) for T in res["aligned"].values()]
    assert np.allclose(radii, 22.0)
    assert [f["ate_m"] for f in res["frames"]] == pytest.approx([2.0] * len(gt), rel=1e-6)


def test_no_road_scale_gives_no_headline_and_no_made_up_number():
    gt, est = _scaled_loop()
    res = evaluate_trajectory(list(gt), gt, est, {"alignment": "se3_road_scale"}, road_scale=None)
    assert np.isnan(res["ate"]["rmse"]) and np.isnan(res["road_scale"]) and np.isnan(res["road_scale_error_pct"])
    assert res["aligned"] == {}
    assert res["ate_by_alignment"]["sim3"]["rmse"] < 1e-9  # the others are still there
    assert res["rpe_translation"]["rmse"] < 1e-9


def test_unknown_alignment_is_an_error_naming_it():
    from drivesfm.config import ConfigError

    gt, est = _scaled_loop()
    with pytest.raises(ConfigError, match="evaluation.alignment.*sim4"):
        evaluate_trajectory(list(gt), gt, est, {"alignment": "sim4"})


def test_drift_corrected_path_is_evaluated_at_its_own_metric_scale():
    from drivesfm.evaluation import drift_corrected_ate

    gt = _loop()
    R, t = _rot_z(0.3), np.array([1.0, 2.0, 0.5])
    rigid = drift_corrected_ate(list(gt), gt, _sim3(gt, 1.0, R, t))
    assert rigid["sim3"] < 1e-9 and rigid["se3"] < 1e-9 and abs(rigid["scale_error_pct"]) < 1e-6
    big = drift_corrected_ate(list(gt), gt, _sim3(gt, 1.1, R, t))  # metric path 10 % too large
    assert big["sim3"] < 1e-9 and big["se3"] > 0.5 and big["scale_error_pct"] == pytest.approx(10.0)
    assert big["num_evaluated"] == len(gt)
    none = drift_corrected_ate(list(gt), gt, {})  # no corrected path: no number
    assert np.isnan(none["sim3"]) and np.isnan(none["se3"]) and np.isnan(none["scale_error_pct"])
    assert none["num_evaluated"] == 0


def test_without_ground_truth_variants_are_compared_with_each_other():
    """cross_ate: a Sim(3) copy of a trajectory agrees with it exactly; a bent one does not, in the
    reference's units; frames registered by one variant only are left out."""
    from drivesfm.evaluation import cross_ate, path_length, scaled_poses

    a = _loop()
    b = _sim3(a, 3.0, _rot_z(0.3), np.array([1.0, 2.0, 0.0]))
    c = {n: T.copy() for n, T in a.items()}
    for i, T in enumerate(c.values()):
        T[2, 3] += 0.5 * np.sin(i)  # bumps of up to 0.5 m
    del c["000000.png"]
    cross = cross_ate(list(a), {"a": a, "b": b, "c": c})
    assert cross[("a", "b")] < 1e-9 and cross[("b", "a")] < 1e-9
    assert 0.1 < cross[("a", "c")] < 0.5 and cross[("b", "c")] == pytest.approx(3 * cross[("a", "c")], rel=0.05)
    assert path_length(list(b), b) == pytest.approx(3 * path_length(list(a), a))
    assert path_length(list(a), scaled_poses(a, 2.0)) == pytest.approx(2 * path_length(list(a), a))
    assert path_length(list(a), scaled_poses(a, None)) == pytest.approx(path_length(list(a), a))


def test_estimate_top_view_without_ground_truth_starts_at_the_origin():
    from drivesfm.evaluation import estimate_top_view_rows

    poses = _loop()
    rows = estimate_top_view_rows(list(poses), poses)
    assert len(rows) == len(poses) and {r["path"] for r in rows} == {"estimate"}
    assert rows[0]["x_m"] == pytest.approx(0) and rows[0]["y_m"] == pytest.approx(0)
    assert estimate_top_view_rows(list(poses), {}) == []


def test_collinear_cameras_have_no_sim3_and_do_not_crash():
    """Cameras on one straight line (a short straight stretch mapped): Umeyama has no unique
    rotation; the ATE is null with the reason, not an exception."""
    gt = {}
    for i in range(6):
        T = np.eye(4)
        T[2, 3] = float(i)
        gt[f"{i:06d}.png"] = T
    est = {n: T.copy() for n, T in gt.items()}
    res = evaluate_trajectory(list(gt), gt, est, road_scale=1.0)
    assert np.isnan(res["ate"]["rmse"]) and "collinear" in res["reason"] and res["num_evaluated"] == 6


def _drive(n=60, step=1.0, yaw_deg_per_frame=1.0):
    """A camera driving on a gentle curve at a constant step (camera-to-world, z forward)."""
    poses, pos, yaw = {}, np.zeros(3), 0.0
    for i in range(n):
        T = np.eye(4)
        T[:3, :3] = _rot_z(np.radians(yaw))
        T[:3, 3] = pos
        poses[f"{i:06d}.png"] = T
        yaw += yaw_deg_per_frame
        pos = pos + step * T[:3, 0]
    return poses


def test_a_broken_step_is_found_without_ground_truth_and_a_drive_has_none():
    from drivesfm.poses import motion_breaks

    drive = _drive()
    names = list(drive)
    assert motion_breaks(names, drive, 10.0, 20.0) == []
    # the car stands still for 40 frames, then drives off: no break where it starts
    still = {n: drive[names[0]].copy() for n in names[:40]}
    still.update({n: drive[m] for n, m in zip(names[40:], names[1:])})
    assert motion_breaks(names, still, 10.0, 20.0) == []
    # one frame thrown 50 steps off the path: the steps into and out of it break
    thrown = {n: T.copy() for n, T in drive.items()}
    thrown[names[30]][:3, 3] += [0.0, 50.0, 0.0]
    found = motion_breaks(names, thrown, 10.0, 20.0)
    assert [(b["from"], b["to"]) for b in found] == [(names[29], names[30]), (names[30], names[31])]
    assert all(b["step_ratio"] > 40 for b in found)
    # a 36 degree turn between two frames (the rest of the path turned with it)
    turned = {n: T.copy() for n, T in drive.items()}
    for n in names[45:]:
        turned[n] = np.eye(4)
        turned[n][:3, :3] = _rot_z(np.radians(36)) @ drive[n][:3, :3]
        turned[n][:3, 3] = _rot_z(np.radians(36)) @ (drive[n][:3, 3] - drive[names[44]][:3, 3]) + drive[names[44]][:3, 3]
    found = motion_breaks(names, turned, 10.0, 20.0)
    assert [(b["from"], b["to"]) for b in found] == [(names[44], names[45])]
    assert found[0]["turn_deg"] == pytest.approx(37.0)  # the curve's own degree and the jump
    # a frame not registered: no step is taken across the gap
    gap = {n: T for n, T in thrown.items() if n != names[30]}
    assert motion_breaks(names, gap, 10.0, 20.0) == []
    # the first 12 frames at 100 times the scale of the rest (a global mapper's weak link): each
    # step is like its neighbours but where the scale jumps, and that one step is the break
    scaled = {n: T.copy() for n, T in drive.items()}
    origin = drive[names[12]][:3, 3]
    for n in names[:12]:
        scaled[n][:3, 3] = origin + 100.0 * (drive[n][:3, 3] - origin)
    found = motion_breaks(names, scaled, 10.0, 20.0)
    assert [(b["from"], b["to"]) for b in found] == [(names[11], names[12])]
    assert found[0]["scale_ratio"] > 50
    # a car that slows from 1.5 to 0.3 steps per frame within a few frames: no break
    braking = {names[0]: drive[names[0]].copy()}
    speed = np.r_[np.full(30, 1.5), np.linspace(1.5, 0.3, 5), np.full(len(names) - 36, 0.3)]
    for k, n in enumerate(names[1:]):
        braking[n] = drive[n].copy()
        braking[n][:3, 3] = braking[names[k]][:3, 3] + speed[k] * drive[n][:3, 0]
    assert motion_breaks(names, braking, 10.0, 20.0) == []
