"""Scale-drift correction from the camera height (drivesfm.road.drift): smoothing, re-integration, levels."""
from types import SimpleNamespace

import numpy as np
import pytest

from drivesfm.road import drift as scale_drift
from drivesfm.config import merge


def drifting_route(n=300):
    """A metric route with a slow turn, and a model of it whose scale drifts by 25 % in the turn."""
    heading = np.radians(np.r_[np.zeros(100), np.linspace(0, 90, 100), np.full(100, 90)])
    steps_m = np.c_[np.cos(heading), np.sin(heading), np.zeros(n)][1:] * 1.0
    metric = np.vstack([np.zeros((1, 3)), np.cumsum(steps_m, axis=0)])
    per_frame = np.r_[np.full(100, 0.2), np.linspace(0.2, 0.25, 100), np.full(100, 0.25)]  # metres per unit
    steps = steps_m / (0.5 * (per_frame[1:] + per_frame[:-1]))[:, None]
    model = np.vstack([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    return metric, model, per_frame


def test_integrate_with_the_true_scales_gives_the_metric_path():
    metric, model, per_frame = drifting_route()
    np.testing.assert_allclose(scale_drift.integrate(model, per_frame), metric, atol=1e-9)
    one = scale_drift.integrate(model, np.full(len(model), 0.22))  # one scale: the drift stays
    assert np.abs(one - metric).max() > 5.0
    assert scale_drift.integrate(np.zeros((0, 3)), np.zeros(0)).shape == (0, 3)


def test_smoothing_rejects_outliers_and_follows_the_drift():
    metric, model, per_frame = drifting_route()
    rng = np.random.default_rng(0)
    noisy = per_frame * np.exp(rng.normal(0, 0.02, len(per_frame)))
    bad = rng.choice(len(noisy), 30, replace=False)
    noisy[bad] *= rng.choice([0.7, 1.4], len(bad))  # 10 % of the heights are 30-40 % off
    noisy[140:150] = np.nan                          # and some frames have none
    c = scale_drift.default_conf
    s = scale_drift.smooth_scale(noisy, 0.22, c["smoothness"], c["huber"], c["prior"], c["iterations"])
    assert np.median(np.abs(s / per_frame - 1)) < 0.01 and np.abs(s / per_frame - 1).max() < 0.06
    corrected = scale_drift.integrate(model, s)
    err = np.linalg.norm(corrected - metric, axis=1)
    uncorrected = np.linalg.norm(scale_drift.integrate(model, np.full(len(model), 0.22)) - metric, axis=1)
    assert err.max() < 0.1 * uncorrected.max()
    # without the robust weights the outliers pull the scale
    plain = scale_drift.smooth_scale(noisy, 0.22, c["smoothness"], 1e3, c["prior"], c["iterations"])
    assert np.abs(plain / per_frame - 1).max() > np.abs(s / per_frame - 1).max()


def test_no_measurement_is_the_global_scale():
    s = scale_drift.smooth_scale(np.full(20, np.nan), 0.3, 200.0, 0.03, 0.001)
    np.testing.assert_allclose(s, 0.3, rtol=1e-9)
    assert scale_drift.smooth_scale(np.zeros(0), 0.3, 200.0, 0.03, 0.001).shape == (0,)
    np.testing.assert_allclose(scale_drift.smooth_scale(np.array([0.5]), 0.3, 200.0, 0.03, 0.001), 0.5, rtol=0.01)


def test_correct_sets_the_level_from_the_road_stage_heights():
    """Local heights 5 % too high everywhere (extrapolated planes): the level takes it out."""
    metric, model, per_frame = drifting_route()
    F = len(model)
    frames = SimpleNamespace(names=[f"{k:06d}.png" for k in range(F)], centres=model,
                             R=np.tile(np.eye(3), (F, 1, 1)))
    H = 1.6
    true_h = H / per_frame
    road_h = np.full(F, np.median(true_h))  # the road stage's heights: lagged, right on average
    conf = merge(scale_drift.default_conf, {})
    out = scale_drift.correct(frames, road_h, 1.05 * true_h, np.full(F, 50), H, 0.22, conf)
    assert out.applied and out.stats["level"] == pytest.approx(np.median(road_h / (1.05 * true_h)))
    assert np.median(np.abs(out.scale / per_frame - 1)) < 0.01
    poses = out.poses()
    assert list(poses) == frames.names and np.allclose(poses[frames.names[-1]][:3, 3], out.centres_m[-1])
    few = np.full(F, np.nan)
    few[:4] = true_h[:4]
    kept = scale_drift.correct(frames, road_h, few, np.full(F, 5), H, 0.22, conf)
    assert not kept.applied and "4 frames with a local road height (min 5)" in kept.reason
    np.testing.assert_allclose(kept.centres_m, model * 0.22)
    s = kept.summary(conf)
    assert s["num_frames_with_local_height"] == 4 and s["num_frames_without_local_height"] == F - 4
    assert s["config"]["smoothness"] == conf.smoothness
