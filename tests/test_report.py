import numpy as np
from omegaconf import OmegaConf

from drivesfm import report
from drivesfm.datasets import kitti360


def test_table_reports_failed_runs_without_crashing():
    metrics = [{"label": "Baseline", "ate_rmse_m": None, "time_min": 1.5, "num_registered": 0,
                "num_frames": 10, "num_pairs": 45},
               {"label": "+temporal", "ate_rmse_m": 0.12345, "time_min": 0.5, "num_registered": 10,
                "num_frames": 10, "num_pairs": 9}]
    md = report.markdown_table(report.table_rows(metrics))
    assert "| Baseline | — | 1.50 | 0/10 | 45 |" in md
    assert "| +temporal | 0.1235 | 0.50 | 10/10 | 9 |" in md


def test_reference_values_shown_for_the_reference_range_only():
    labels = {"baseline": "Baseline", "temporal": "+temporal", "semantic": "+temporal+semantic"}
    ref = kitti360.reference_results(OmegaConf.create({"name": "kitti360"}))
    lines = "\n".join(report.reference_table(ref, labels))
    assert "| Baseline (reference) | 22.7819 | 31.47 |" in lines
    assert "| +temporal (reference) | 0.6351 | 11.54 |" in lines
    assert "| +temporal+semantic (reference) | 0.4801 | 6.13 |" in lines
    assert kitti360.reference_results(OmegaConf.create({"name": "kitti360", "last": 2300})) is None


def test_top_view_is_the_ground_plane_even_on_a_straight_route():
    """KITTI-like poses: camera y down, driving along z with small bumps; the view is x/z."""
    from drivesfm.evaluation import top_view_axes

    t = np.linspace(0, 10, 50)
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, :3, 3] = np.stack([0.02 * np.sin(t), 0.05 * np.sin(3 * t), t], axis=1)  # straight
    axes = top_view_axes(poses)
    np.testing.assert_allclose(axes, [[0, 0, 1], [-1, 0, 0]], atol=1e-9)  # forward, then left (-x)
    # the synthetic world is z-up: cameras look along +x with image rows (y) pointing down -z
    cam = np.array([[0, 0, 1.0], [-1, 0, 0], [0, -1, 0]])  # columns: camera x, y, z in the world
    poses[:, :3, :3] = cam
    np.testing.assert_allclose(top_view_axes(poses), [[1, 0, 0], [0, 1, 0]], atol=1e-9)


def test_table1_is_the_papers_and_no_column_is_there_twice():
    metrics = [{"label": "+temporal", "ate_rmse_m": 0.1, "ate_sim3_rmse_m": 0.1, "time_min": 1.0,
                "num_registered": 10, "num_frames": 10, "num_pairs": 9, "road_scale": 5.0}]
    assert list(report.table_rows(metrics).columns) == ["Method", "ATE (m)", "Time (min)", "Registered", "Pairs"]
    for headline in report.ALIGNMENT_COLUMNS:  # the scale table shows the two alignments Table 1 does not
        columns = list(report.scale_rows(metrics, headline).columns)
        assert report.ALIGNMENT_COLUMNS[headline][1] not in columns and len(columns) == len(set(columns)) == 5


def test_scale_table_shows_the_road_scale_and_says_when_there_is_none():
    base = {"time_min": 1.0, "num_registered": 10, "num_frames": 10, "num_pairs": 9}
    metrics = [{**base, "label": "+temporal", "ate_rmse_m": 0.1, "road_scale": 5.98765, "road_scale_error_pct": -0.4,
                "ate_sim3_rmse_m": 0.1, "ate_se3_road_scale_rmse_m": 0.11, "ate_se3_path_length_rmse_m": 0.12},
               {**base, "label": "Baseline", "ate_rmse_m": 0.2, "road_scale": None,
                "road_scale_reason": "12 road points in the model (min 100)", "ate_sim3_rmse_m": 0.2,
                "ate_se3_road_scale_rmse_m": None, "ate_se3_path_length_rmse_m": 0.3}]
    md = report.markdown_table(report.scale_rows(metrics))
    assert "| Method | Road scale | Scale error (%) | ATE SE(3) road scale (m) | ATE path length (m) |" in md
    assert "| +temporal | 5.9877 | -0.40 | 0.1100 | 0.1200 |" in md
    assert "| Baseline | no scale | — | — | 0.3000 |" in md
    assert "| Baseline | no scale | — | 0.2000 | 0.3000 |" in report.markdown_table(
        report.scale_rows(metrics, "se3_road_scale"))
    assert report.no_scale_lines(metrics) == ["- Baseline: no scale: 12 road points in the model (min 100)."]


def test_drift_corrected_table_says_what_was_corrected():
    base = {"time_min": 1.0, "num_registered": 10, "num_frames": 10, "num_pairs": 9, "ate_rmse_m": 0.4,
            "road_scale_error_pct": -0.4, "ate_sim3_rmse_m": 0.4, "ate_se3_road_scale_rmse_m": 0.5,
            "ate_se3_path_length_rmse_m": 0.45}
    metrics = [{**base, "label": "+temporal", "road_scale": 5.0, "drift_corrected": True,
                "ate_drift_corrected_sim3_rmse_m": 0.2, "ate_drift_corrected_se3_rmse_m": 0.25,
                "drift_corrected_scale_error_pct": -0.3},
               {**base, "label": "Baseline", "road_scale": 5.0, "drift_corrected": False,
                "drift_reason": "3 frames with a local road height (min 5): the global scale is kept",
                "ate_drift_corrected_sim3_rmse_m": 0.4, "ate_drift_corrected_se3_rmse_m": 0.5}]
    md = report.markdown_table(report.drift_rows(metrics))
    assert "| Method | ATE Sim(3) (m) | ATE SE(3) at its own scale (m) |" in md
    assert "| +temporal | 0.2000 | 0.2500 |" in md
    assert report.no_drift_lines(metrics) == [
        "- Baseline: no drift correction: 3 frames with a local road height (min 5): the global scale is kept."]
    roads = [{"drift": {"applied": True, "num_frames_with_local_height": 9, "num_frames": 10,
                        "scale_min_rel": 0.95, "scale_max_rel": 1.2, "level": 0.98}},
             {"drift": {"applied": False, "reason": "3 frames with a local road height (min 5): the global "
                        "scale is kept", "num_frames_with_local_height": 3, "num_frames": 10}}]
    lines = report.drift_table(metrics, roads)
    assert "| +temporal | yes | 9/10 | 0.950 – 1.200 | 0.980 | -0.30 |" in lines
    assert any(line.startswith("| Baseline | no: 3 frames with a local road height") and "| 3/10 |" in line
               for line in lines)
    assert any("camera-height prior" in line for line in lines)


def test_mask_provenance_names_backend_threshold_and_policy():
    from drivesfm import report

    variants = {"t": {"label": "+temporal", "keypoints": "all"},
                "s": {"label": "+temporal+semantic", "keypoints": "static"},
                "m": {"label": "+moving", "keypoints": "moving"}}
    masks = {"backend": {"backend": "onnx", "path": "m.onnx", "input_size": None, "input_scale": 0.75,
                         "quantize": "static", "fake_quant": "strip", "model_input_hw": [None, None]},
             "threshold": 0.5, "temporal": {"window": 1, "mode": "component"}, "dilation": 3}
    moving = {"config": {"window": 2, "max_epipolar_px": 2.0, "max_epipolar_fraction": 0.03,
                         "depth_ratio_range": [0.4, 1.3]}}
    lines = report.mask_provenance(variants, masks, moving)
    assert lines[2].startswith("| +temporal | all | none")
    assert "| +temporal+semantic | static | all:" in lines[3]
    for text in ("`m.onnx` at input scale 0.75", "static int8", "P(dynamic) >= 0.5", "window 1"):
        assert text in lines[3] and text in lines[4]
    assert "| +moving | moving | moving:" in lines[4] and "±2 frames" in lines[4]


def test_without_ground_truth_the_table_shows_what_needs_none():
    metrics = [{"label": "+temporal", "num_registered": 40, "num_frames": 41, "num_models": 1,
                "reprojection_error_px": 0.71234, "path_length": 123.456, "path_length_units": "m",
                "road_scale": 0.0123456, "road_scale_spread_pct": 2.345, "time_min": 1.25},
               {"label": "+temporal+semantic", "num_registered": 41, "num_frames": 41, "num_models": 2,
                "reprojection_error_px": 0.7, "path_length": 9.87, "path_length_units": "model units",
                "road_scale": None, "road_scale_spread_pct": None, "time_min": 1.5}]
    md = report.markdown_table(report.no_gt_table_rows(metrics))
    assert "| +temporal | 40/41 | 1 | 0.712 | 123.46 m | 1.25 |" in md
    assert "| +temporal+semantic | 41/41 | 2 | 0.700 | 9.87 model units | 1.50 |" in md
    assert "ATE" not in md
    labels = {"temporal": "+temporal", "semantic": "+temporal+semantic"}
    lines = "\n".join(report.cross_ate_lines({("temporal", "semantic"): 0.1234, ("semantic", "temporal"): 0.01},
                                             labels, {"temporal": "m", "semantic": "model units"}))
    assert "| +temporal (m) | — | 0.1234 |" in lines
    assert "| +temporal+semantic (model units) | 0.0100 | — |" in lines


def test_camera_lines_say_where_the_intrinsics_came_from():
    from drivesfm.sequence import Camera

    cam = Camera(1226, 370, 702.35, 702.35, 613.0, 185.0)
    summary = {"camera_source": {"source": "self-calibration", "focal": 702.35, "num_pairs": 57}}
    lines = report.camera_lines(summary, cam, [{"label": "+temporal", "focal_px": [705.1, 705.1]}])
    assert lines[0].startswith("Camera: 1226x370, fx = 702.35") and "self-calibration" in lines[0]
    assert "from 57 frame pairs" in lines[0] and lines[1] == "Focal length fx of each final model (px): +temporal 705.10."
    assert report.camera_lines({}, cam, []) == []


def test_unregistered_frames_are_named_in_runs():
    names = [f"{i:06d}.png" for i in range(30)]
    metrics = [{"label": "+temporal", "unregistered_frames": [names[10], names[20], names[21], names[22]],
                "unmatched_frames": [names[10]]}, {"label": "Baseline", "unregistered_frames": []}]
    assert report.unregistered_lines(metrics, names) == [
        "- +temporal: 4 frame(s) not registered: 000010.png, 000020.png–000022.png; without any verified "
        "match (no features: black, blurred, featureless): 000010.png."]
    assert report.frame_spans(names[::2], names, limit=3) == "000000.png, 000002.png, 000004.png and 12 more runs"


def test_a_model_that_breaks_between_frames_is_named_in_the_report():
    breaks = [{"from": "000395.png", "to": "000396.png", "turn_deg": 24.9, "step_ratio": 82.8}]
    lines = report.motion_break_lines([{"label": "+t", "motion_breaks": []},
                                       {"label": "+t+s", "motion_breaks": breaks}])
    assert len(lines) == 1 and lines[0].startswith("- +t+s: the model breaks between 1 pair(s)")
    assert "000395.png → 000396.png: turn 24.9°, step 82.8x" in lines[0]


def test_provenance_says_when_the_report_and_metrics_are_not_from_the_current_params(tmp_path, monkeypatch):
    """A run that failed after a params change leaves the last report: the check names it and the keys."""
    import json

    from drivesfm import artifacts, provenance

    monkeypatch.chdir(tmp_path)
    params = {"seed": 0, "temporal": {"k": 5}, "variants": {"temporal": {"label": "+temporal"}},
              "executor": {"workers": 1}}
    artifacts.METRICS.mkdir()
    artifacts.metrics_path("temporal").write_text(json.dumps({"ate_rmse_m": 0.1}))
    assert provenance.stale_results(params) == [f"{artifacts.REPORT}: not made yet (dvc repro makes it)"]
    artifacts.REPORT.parent.mkdir()
    artifacts.REPORT.write_text("\n".join([provenance.stamp_line(provenance.stamp(params, ["temporal"])), "# r",
                                           *report.provenance_section(params)[-8:]]))
    assert provenance.stale_results(params) == []
    assert provenance.stale_results({**params, "executor": {"workers": 2}}) == []  # where it ran: no result
    stale = provenance.stale_results({**params, "temporal": {"k": 3}})
    assert len(stale) == 1 and "made from other params" in stale[0] and stale[0].endswith("keys: temporal.k")
    artifacts.metrics_path("temporal").write_text(json.dumps({"ate_rmse_m": 0.2}))  # evaluate ran, report not
    artifacts.metrics_path("baseline").write_text("{}")
    assert provenance.stale_results(params) == [
        "metrics/temporal.json: not the one the report was made from (a run stopped between evaluate and report)",
        "metrics/baseline.json: no variant 'baseline' in params.yaml (left by an earlier run)"]
