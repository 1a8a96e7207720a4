"""Featuremetric refinement: dense patches, tracks, keypoint adjustment, bundle adjustment.

Ground truth comes from a rendered textured plane (tests/plane_scene.py):
true keypoints are exact projections of 3D points on the plane.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf
from scipy.spatial.transform import Rotation

from drivesfm import refinement
from drivesfm.config import ConfigError
from drivesfm.refinement import dense
from plane_scene import make_plane_scene, make_reconstruction
from drivesfm.refinement import keypoint_adjustment as ka

REPO = Path(__file__).resolve().parents[1]
ONNX = REPO / ".." / "shared" / "models" / "disk_depth_dense_1248x384.onnx"
N_VIEWS, N_POINTS = 5, 300


@pytest.fixture(scope="module")
def scene():
    sc = make_plane_scene(N_VIEWS)
    names = [f"{i:06d}.png" for i in range(N_VIEWS)]
    images = {n: sc.render(i) for i, n in enumerate(names)}
    X = sc.sample_points(N_POINTS, seed=1)
    true = {n: sc.project(i, X).astype(np.float32) for i, n in enumerate(names)}
    return sc, names, images, X, true


def all_pairs(names, n):
    idx = np.stack([np.arange(n)] * 2, 1)
    return {(names[i], names[j]): idx for i in range(len(names)) for j in range(i + 1, len(names))}


def noisy_keypoints(names, true, tracks, sigma=1.0, seed=0):
    """True keypoints plus Gaussian noise; the fixed keypoint of each track stays exact."""
    rng = np.random.default_rng(seed)
    noisy = {n: true[n] + rng.normal(0, sigma, true[n].shape).astype(np.float32) for n in names}
    for node in tracks.fixed:
        n = tracks.names[tracks.node_image[node]]
        noisy[n][tracks.node_kp[node]] = true[n][tracks.node_kp[node]]
    return noisy


def errors(a, b, names):
    return np.concatenate([np.linalg.norm(a[n] - b[n], axis=1) for n in names])


# ------------------------------------------------------------------------------ dense

def test_patches_half_normalised_and_sparse(scene):
    _, names, images, _, true = scene
    keep = {n: np.arange(0, N_POINTS, 2) for n in names}
    fp = dense.extract_features(images, true, {}, keep=keep, progress_desc=None)
    assert fp.patches.dtype == np.float16
    assert fp.patches.shape == (N_VIEWS * N_POINTS // 2, 16, 16, 8)
    norms = np.linalg.norm(fp.patches.astype(np.float32), axis=3)
    np.testing.assert_allclose(norms, 1.0, atol=2e-3)
    assert (fp.ids(names[0], np.array([0, 1])) >= 0).tolist() == [True, False]
    # memory is set by the number of keypoints, not by the image area
    assert fp.nbytes < 1.2 * len(fp) * 16 * 16 * 8 * 2


def test_interpolation_exact_at_pixels_and_gradient(scene):
    _, names, images, _, true = scene
    ext = dense.DenseExtractor({"dtype": "float"})
    fmap, scale = ext(images[names[0]])
    kps = true[names[0]][:50].astype(np.float64)
    p, o = dense.extract_patches_from_map(fmap, scale, kps, 16, np.float32)
    fp = dense.FeaturePatches(p, o, np.tile(scale.astype(np.float32), (len(kps), 1)),
                              {names[0]: np.arange(len(kps))})
    ids = np.arange(len(kps))
    # at a pixel centre, the interpolant is the map value (COLMAP coords: centre at +0.5)
    centre = np.floor(kps) + 0.5
    f, _, inside = fp.interpolate(ids, centre)
    assert inside.all()
    cols, rows = np.floor(kps).astype(int).T
    np.testing.assert_allclose(f, fmap[rows, cols], atol=1e-5)
    # analytic derivative vs central differences at sub-pixel positions
    xy = kps + np.array([0.3, -0.2])
    _, df, _ = fp.interpolate(ids, xy)
    h = 1e-3
    for axis in range(2):
        e = np.zeros(2)
        e[axis] = h
        fd = (fp.interpolate(ids, xy + e, grad=False)[0]
              - fp.interpolate(ids, xy - e, grad=False)[0]) / (2 * h)
        np.testing.assert_allclose(df[:, :, axis], fd, atol=2e-3)
    # far outside the patch: clamped, flagged, zero derivative
    f_out, df_out, ins = fp.interpolate(ids[:3], kps[:3] + 20)
    assert not ins.any() and np.all(df_out == 0)


def test_save_load_roundtrip(tmp_path, scene):
    _, names, images, _, true = scene
    fp = dense.extract_features(images, true, {"patch_size": 8}, progress_desc=None)
    fp.save(tmp_path / "patches.h5")
    fp2 = dense.FeaturePatches.load(tmp_path / "patches.h5")
    assert np.array_equal(fp.patches, fp2.patches) and fp2.patch_size == 8
    assert all(np.array_equal(fp.index[n], fp2.index[n]) for n in names)


@pytest.mark.skipif(not ONNX.is_file(), reason="DISK ONNX model not available")
def test_onnx_backend_small_image(scene):
    _, names, images, _, true = scene
    conf = {"backend": "onnx", "max_edge": 160, "patch_size": 8, "onnx": {"path": str(ONNX)}}
    ext = dense.DenseExtractor(conf)
    fmap, scale = ext(images[names[0]])
    assert fmap.shape == (128, 160, 128)          # 320x240 -> 160x120 -> multiples of 16
    np.testing.assert_allclose(scale, [160 / 320, 128 / 240])
    np.testing.assert_allclose(np.linalg.norm(fmap, axis=2), 1.0, atol=1e-4)
    fp = dense.extract_features({names[0]: images[names[0]]}, {names[0]: true[names[0]][:10]},
                                conf, extractor=ext, progress_desc=None)
    assert fp.patches.shape == (10, 8, 8, 128)


# ------------------------------------------------------------------------------ tracks

def test_tracks_with_two_keypoints_in_one_image_are_split():
    # A0-B0 (0.9), B0-C0 (0.8), C0-A1 (0.3): one component holds A0 and A1
    matches = {("A", "B"): np.array([[0, 0]]), ("B", "C"): np.array([[0, 0]]),
               ("A", "C"): np.array([[1, 0]]), ("C", "D"): np.array([[5, 2]])}
    scores = {("A", "B"): np.array([0.9]), ("B", "C"): np.array([0.8]),
              ("A", "C"): np.array([0.3]), ("C", "D"): np.array([0.7])}
    tr = ka.build_tracks(matches, scores, {"A": 2, "B": 1, "C": 6, "D": 3})
    assert tr.num_split == 1 and tr.num_dropped_edges == 1
    for t in range(tr.num_tracks):
        imgs = tr.node_image[tr.node_track == t]
        assert len(imgs) == len(np.unique(imgs))
    members = {tuple(sorted((tr.names[tr.node_image[v]], int(tr.node_kp[v]))
                            for v in tr.track_nodes(t))) for t in range(tr.num_tracks)}
    assert (("A", 0), ("B", 0), ("C", 0)) in members      # strongest edges kept
    assert (("C", 5), ("D", 2)) in members
    assert not any(("A", 1) in m for m in members)        # left alone: no track
    # fixed keypoint: the best connected one (B0 has two matches)
    t_abc = tr.node_track[(tr.names.index("B") == tr.node_image) & (tr.node_kp == 0)][0]
    f = tr.fixed[t_abc]
    assert tr.names[tr.node_image[f]] == "B" and tr.node_kp[f] == 0


def test_long_tracks_are_cut():
    names = [f"{i:03d}" for i in range(12)]
    matches = {(names[i], names[i + 1]): np.array([[0, 0]]) for i in range(11)}
    tr = ka.build_tracks(matches, None, {n: 1 for n in names}, max_kps_per_problem=5)
    assert sorted(tr.lengths.tolist()) == [2, 5, 5]


# ------------------------------------------------------------------------------ KA

@pytest.fixture(scope="module")
def ka_setup(scene):
    _, names, images, _, true = scene
    matches = all_pairs(names, N_POINTS)
    tracks = ka.build_tracks(matches, None, {n: N_POINTS for n in names})
    noisy = noisy_keypoints(names, true, tracks, sigma=1.0)
    fp = dense.extract_features(images, noisy, {}, progress_desc=None)
    return matches, tracks, noisy, fp


def test_ka_moves_keypoints_towards_truth(scene, ka_setup):
    _, names, _, _, true = scene
    matches, tracks, noisy, fp = ka_setup
    refined, stats = ka.keypoint_adjustment(noisy, matches, fp, {})
    before, after = errors(noisy, true, names), errors(refined, true, names)
    assert after.mean() < 0.5 * before.mean(), (before.mean(), after.mean())
    assert np.median(after) < 0.35
    assert stats["num_tracks"] == N_POINTS and stats["mean_displacement_px"] > 0.5
    # fixed keypoints do not move, shapes and dtype are kept
    for node in tracks.fixed:
        n = tracks.names[tracks.node_image[node]]
        k = tracks.node_kp[node]
        assert np.array_equal(refined[n][k], noisy[n][k])
    assert all(refined[n].shape == noisy[n].shape and refined[n].dtype == np.float32 for n in names)


def test_ka_respects_bound(scene, ka_setup):
    _, names, _, _, true = scene
    matches, _, noisy, fp = ka_setup
    refined, stats = ka.keypoint_adjustment(noisy, matches, fp, {"bound": 0.4})
    disp = np.concatenate([np.abs(refined[n] - noisy[n]).ravel() for n in names])
    assert disp.max() <= 0.4 + 1e-5
    assert stats["fraction_at_bound"] > 0.1
    assert errors(refined, true, names).mean() < errors(noisy, true, names).mean()


def test_ka_topological_reference(scene, ka_setup):
    _, names, _, _, true = scene
    matches, _, noisy, fp = ka_setup
    refined, _ = ka.keypoint_adjustment(noisy, matches, fp, {"strategy": "topological_reference"})
    assert errors(refined, true, names).mean() < 0.5 * errors(noisy, true, names).mean()


def test_ka_deterministic(scene, ka_setup):
    _, names, images, _, _ = scene
    matches, _, noisy, _ = ka_setup
    runs = [refinement.refine_keypoints(images, noisy, matches, None, {}) for _ in range(2)]
    for n in names:
        assert np.array_equal(runs[0][0][n], runs[1][0][n])
    assert runs[0][1]["mean_displacement_px"] == runs[1][1]["mean_displacement_px"]


# ------------------------------------------------------------------------------ BA

def perturbed_reconstruction(sc, X, kps, seed=0, sigma_pose=0.02, sigma_rot=0.003, sigma_x=0.03):
    rng = np.random.default_rng(seed)
    Rs, ts = [sc.R[0]], [sc.t[0]]
    for i in range(1, sc.num_views):
        R = Rotation.from_rotvec(rng.normal(0, sigma_rot, 3)).as_matrix() @ sc.R[i]
        c = -sc.R[i].T @ sc.t[i] + rng.normal(0, sigma_pose, 3)
        Rs.append(R)
        ts.append(-R @ c)
    Xp = X + rng.normal(0, sigma_x, X.shape)
    return make_reconstruction(sc, Xp, kps, Rs, ts)


def test_ba_reduces_reprojection_error(scene):
    sc, names, images, X, true = scene
    kps = [true[n].astype(np.float64) for n in names]
    results = []
    for _ in range(2):
        rec = perturbed_reconstruction(sc, X, kps)
        pose0 = rec.images[1].cam_from_world().matrix()
        rec.update_point_3d_errors()
        colmap_before = rec.compute_mean_reprojection_error()
        stats = refinement.refine_reconstruction(rec, images, {})
        assert stats["applied"]
        assert stats["reprojection_error_before_px"] == pytest.approx(colmap_before, rel=1e-6)
        assert stats["reprojection_error_before_px"] > 1.0
        assert stats["reprojection_error_after_px"] < 0.3 * stats["reprojection_error_before_px"]
        # written back into the reconstruction; the first pose is the gauge
        assert rec.compute_mean_reprojection_error() == pytest.approx(
            stats["reprojection_error_after_px"], rel=1e-6)
        np.testing.assert_array_equal(rec.images[1].cam_from_world().matrix(), pose0)
        results.append((stats, np.array([rec.points3D[p].xyz for p in sorted(rec.points3D)])))
    # deterministic
    assert results[0][0]["final_cost"] == results[1][0]["final_cost"]
    assert np.array_equal(results[0][1], results[1][1])


def test_ba_refines_intrinsics(scene):
    sc, names, images, X, true = scene
    kps = [true[n].astype(np.float64) for n in names]
    after = {}
    for refine in (False, True):   # exact poses held fixed, focal length 2 % off
        rec = make_reconstruction(sc, X, kps)
        rec.cameras[1].params = [sc.K[0, 0] * 1.02, sc.K[1, 1] * 1.02, sc.K[0, 2], sc.K[1, 2]]
        conf = {"BA": {"refine_intrinsics": refine, "refine_extrinsics": False}}
        stats = refinement.refine_reconstruction(rec, images, conf)
        after[refine] = stats["reprojection_error_after_px"]
        fx = rec.cameras[1].params[0]
        if refine:
            assert abs(fx - sc.K[0, 0]) < 0.25 * 0.02 * sc.K[0, 0]
        else:
            assert fx == sc.K[0, 0] * 1.02
    assert after[True] < 0.5 * after[False]


# ------------------------------------------------------------------------------ config

def test_unknown_config_keys_raise():
    for bad in ({"foo": 1}, {"KA": {"boundd": 2.0}}, {"BA": {"references": {"itrs": 3}}},
                {"dense_features": {"filters": {"sigma": 1.0}}}):
        with pytest.raises(ConfigError):
            refinement.load_conf(bad)
    for bad in ({"KA": {"strategy": "magic"}}, {"BA": {"loss": {"name": "cauchy", "params": []}}},
                {"dense_features": {"backend": "onnx"}}):
        with pytest.raises(ConfigError):
            refinement.load_conf(bad)


@pytest.mark.parametrize("preset", ["default", "low_memory", "off"])
def test_presets_are_valid(preset):
    conf = refinement.load_conf(OmegaConf.load(REPO / "conf" / "refine" / f"{preset}.yaml"))
    if preset == "default":
        assert OmegaConf.to_container(conf) == OmegaConf.to_container(refinement.load_conf())
    if preset == "low_memory":
        assert conf.dense_features.patch_size == 8 and conf.KA.bound == 2.0
    if preset == "off":
        assert not conf.enabled


def test_off_changes_nothing(scene):
    _, names, images, _, true = scene
    conf = OmegaConf.load(REPO / "conf" / "refine" / "off.yaml")
    out, stats = refinement.refine_keypoints(images, true, all_pairs(names, 10), None, conf)
    assert stats == {"applied": False}
    assert all(np.array_equal(out[n], true[n]) for n in names)


@pytest.mark.parametrize("shared_focal, banded", [(False, False), (True, False), (False, True), (True, True)])
def test_schur_solver_matches_a_dense_solve(shared_focal, banded):
    """The pairwise Schur complement gives the step of the full damped system, solved densely,
    whether the reduced system is held dense or as a band matrix.

    Observations mix free, fixed (the dummy index) and shared (SIMPLE_PINHOLE's one focal
    length for fx and fy) camera parameters, as the two BAs' layouts do. Intrinsics shared
    by every camera couple all of them: such a system is never banded; the banded cases
    give the extra parameters to one camera each (a frame's road normal in the height prior).
    """
    from types import SimpleNamespace

    from drivesfm.refinement.levenberg import SchurSolver

    rng = np.random.default_rng(3)
    n_img, n_pts, nc = (40, 200, 8) if banded else (12, 60, 8)
    img, pt = [], []
    for p in range(n_pts):   # tracks of 1 to 6 consecutive frames
        s, m = rng.integers(0, n_img - 1), rng.integers(1, 7)
        frames = range(s, min(n_img, s + m))
        img += list(frames)
        pt += [p] * len(frames)
    img, pt = np.array(img), np.array(pt)
    nr = 6 * (n_img - 1) + (0 if banded else 2)
    pose = np.arange(n_img * 6).reshape(n_img, 6) - 6
    pose[0] = -1
    extra = np.full((len(img), 2), -1)
    if banded:   # two parameters of each third frame's own, the last of them shared when shared_focal
        own = {f: nr + 2 * k for k, f in enumerate(range(0, n_img, 3))}
        nr += 2 * len(own)
        for k, f in enumerate(img):
            if f in own:
                extra[k] = [own[f], own[f] if shared_focal else own[f] + 1]
    else:
        extra[img % 3 == 0] = [nr - 2, nr - 2 if shared_focal else nr - 1]
    ridx = np.c_[pose[img], extra]
    ridx = np.where(ridx >= 0, ridx, nr)
    m = len(pt)
    huv = rng.normal(size=(m, 2, 2))
    huv = huv @ huv.transpose(0, 2, 1) + 0.1 * np.eye(2)
    guv, a_r, a_x = rng.normal(size=(m, 2)), rng.normal(size=(m, 2, nc)), rng.normal(size=(m, 2, 3))
    solver = SchurSolver(SimpleNamespace(pt=pt), SimpleNamespace(ridx=ridx, nr=nr), n_pts,
                         banded_min_size=1 if banded else None)
    assert solver.banded == banded
    if not banded:   # intrinsics shared by all cameras: too wide a band, so dense however large
        assert not SchurSolver(SimpleNamespace(pt=pt), SimpleNamespace(ridx=ridx, nr=nr), n_pts,
                               banded_min_size=1).banded
    lam = 1e-2
    dr, dx = solver.solve(*solver.normal_equations(huv, guv, a_r, a_x), lam)

    # the full Jacobian of the image-space model: columns [camera params, dummy, points]
    size = nr + 1 + 3 * n_pts
    J = np.zeros((2 * m, size))
    for k in range(m):
        for c in range(nc):
            J[2 * k:2 * k + 2, ridx[k, c]] += a_r[k, :, c]
        J[2 * k:2 * k + 2, nr + 1 + 3 * pt[k]:nr + 4 + 3 * pt[k]] = a_x[k]
    Hb = np.zeros((2 * m, 2 * m))
    for k in range(m):
        Hb[2 * k:2 * k + 2, 2 * k:2 * k + 2] = huv[k]
    H, g = J.T @ Hb @ J, J.T @ guv.ravel()
    keep = np.r_[np.arange(nr), np.arange(nr + 1, size)]
    H, g = H[np.ix_(keep, keep)], g[keep]
    H = H + lam * np.diag(np.clip(np.diag(H), 1e-6, None))   # LM damping of the solver
    step = np.linalg.solve(H, -g)
    np.testing.assert_allclose(dr, step[:nr], rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(dx.ravel(), step[nr:], rtol=1e-8, atol=1e-10)


def test_schur_solver_gives_no_step_for_a_system_that_is_not_positive_definite():
    """An indefinite image-space block makes the reduced system indefinite: no step (the LM loop damps
    more), where a least-squares fallback gave a minimum-norm step that rounding decides."""
    from types import SimpleNamespace

    from drivesfm.refinement.levenberg import SchurSolver

    rng = np.random.default_rng(5)
    m, n_pts, nr = 40, 10, 12
    pt = np.repeat(np.arange(n_pts), 4)
    ridx = np.tile(np.arange(nr).reshape(2, 6), (m // 2, 1))
    huv = np.tile(np.diag([1.0, -1.0]), (m, 1, 1))           # indefinite
    a_r, a_x, guv = rng.normal(size=(m, 2, 6)), rng.normal(size=(m, 2, 3)), rng.normal(size=(m, 2))
    solver = SchurSolver(SimpleNamespace(pt=pt), SimpleNamespace(ridx=ridx, nr=nr), n_pts)
    assert solver.solve(*solver.normal_equations(huv, guv, a_r, a_x), 1e-4) is None
    huv = np.tile(np.eye(2), (m, 1, 1))
    dr, dx = solver.solve(*solver.normal_equations(huv, guv, a_r, a_x), 1e-4)
    assert np.all(np.isfinite(dr)) and np.all(np.isfinite(dx))


def test_minimise_damps_more_when_a_step_cannot_be_solved():
    """A problem whose damped system is solvable only with enough damping: the loop grows the damping
    as after a rejected step, counts the failures, and converges to the minimum."""
    from drivesfm.refinement.levenberg import Step, minimise

    target = np.array([3.0, -2.0])

    class Quadratic:
        def evaluate(self, x):
            return 0.5 * float(((x - target) ** 2).sum()), None

        def linearise(self, x, state):
            return x - target

        def propose(self, x, state, g, lam):
            if lam < 1e-2:
                return None
            d = -g / (1 + lam)
            return Step(x + d, float(-(g @ d) - 0.5 * d @ d), float(np.linalg.norm(d)), float(np.linalg.norm(x)))

    run = minimise(Quadratic(), np.zeros(2), 100, 1e-12)
    assert run.failed_solves > 0 and run.stop == "function_tolerance"
    np.testing.assert_allclose(run.params, target, atol=1e-5)
    # a problem that can never be solved stops at the largest damping
    never = Quadratic()
    never.propose = lambda *a: None
    run = minimise(never, np.zeros(2), 1000, 1e-12)
    assert run.stop == "max_damping" and run.accepted_steps == 0 and run.iterations < 100
