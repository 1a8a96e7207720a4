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


def test_top_view_uses_the_ground_plane():
    t = np.linspace(0, 10, 50)
    path = np.stack([t, 0.01 * np.sin(t), np.cos(t)], axis=1)  # y is "down": nearly constant
    axes = report.top_view_axes(path)
    assert abs(axes[:, 1]).max() < 0.1
