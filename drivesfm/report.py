"""The markdown report: Table 1 (the paper's columns), then scale, drift, details, figures, masking.

Everything here reads finished artifacts (metrics, aligned trajectories, road
results, masks, features); nothing is recomputed. :func:`write_report` is the
``report`` stage: the figures (:mod:`drivesfm.figures`), the document, and what it was
made from (:mod:`drivesfm.provenance`).
"""
from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from . import artifacts, datasets, evaluation, figures
from .io import atomic_path, read_json, remove_output
from .provenance import UNPRINTED_PARAMS, params_digest, printed_params, stamp, stamp_line
from .sequence import Sequence, read_poses

if TYPE_CHECKING:
    import pandas as pd

default_conf = {
    "title": "Temporal matching and semantic masking for monocular SfM",
}

PACKAGES = ("pycolmap", "numpy", "scipy", "opencv-python-headless", "onnxruntime", "evo",
            "dvc", "hydra-core", "pandas", "matplotlib", "plyfile", "rerun-sdk")


def fmt(x, digits: int = 3) -> str:
    """A number for a table cell; missing values (failed runs) as an em dash."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "—"
    return f"{x:.{digits}f}"


#: Names of the ATE alignments (``evaluation.alignment``) in the report.
ALIGNMENT_NAMES = {"sim3": "Sim(3)", "se3_road_scale": "SE(3) at the road scale",
                   "se3_path_length": "SE(3) at the path-length scale"}

#: Table 1 as the paper prints it: one ATE (the headline alignment), the time, registered frames, pairs.
TABLE_COLUMNS = ["Method", "ATE (m)", "Time (min)", "Registered", "Pairs"]


def table_rows(metrics: list[dict]) -> pd.DataFrame:
    """Table 1: Method | ATE (m) (the headline alignment, ``evaluation.alignment``) | Time (min) |
    Registered | Pairs."""
    import pandas as pd

    return pd.DataFrame([{"Method": m["label"], "ATE (m)": fmt(m["ate_rmse_m"], 4),
                          "Time (min)": fmt(m["time_min"], 2),
                          "Registered": f"{m['num_registered']}/{m['num_frames']}",
                          "Pairs": str(m["num_pairs"])} for m in metrics], columns=TABLE_COLUMNS)


#: The ATE under each alignment (``evaluation.alignment``), as metrics key and column.
ALIGNMENT_COLUMNS = {"sim3": ("ate_sim3_rmse_m", "ATE Sim(3) (m)"),
                     "se3_road_scale": ("ate_se3_road_scale_rmse_m", "ATE SE(3) road scale (m)"),
                     "se3_path_length": ("ate_se3_path_length_rmse_m", "ATE path length (m)")}


def scale_rows(metrics: list[dict], headline: str = "sim3") -> pd.DataFrame:
    """The scale table: Method | Road scale (or "no scale") | its error against the Sim(3) scale | the ATE
    under the two alignments that are not Table 1's (``headline``)."""
    import pandas as pd

    others = [a for a in ALIGNMENT_COLUMNS if a != headline]
    columns = ["Method", "Road scale", "Scale error (%)", *(ALIGNMENT_COLUMNS[a][1] for a in others)]
    rows = [{"Method": m["label"],
             "Road scale": "no scale" if m.get("road_scale") is None else fmt(m["road_scale"], 4),
             "Scale error (%)": fmt(m.get("road_scale_error_pct"), 2),
             **{ALIGNMENT_COLUMNS[a][1]: fmt(m.get(ALIGNMENT_COLUMNS[a][0]), 4) for a in others}}
            for m in metrics]
    return pd.DataFrame(rows, columns=columns)


DRIFT_COLUMNS = ["Method", "ATE Sim(3) (m)", "ATE SE(3) at its own scale (m)"]


def drift_rows(metrics: list[dict]) -> pd.DataFrame:
    """The ATE of the path drift-corrected with the camera-height prior (not the SfM result:
    :mod:`drivesfm.road.drift`), after Sim(3) and at its own metric scale (its scale error: :func:`drift_table`)."""
    import pandas as pd

    return pd.DataFrame([{"Method": m["label"], DRIFT_COLUMNS[1]: fmt(m.get("ate_drift_corrected_sim3_rmse_m"), 4),
                          DRIFT_COLUMNS[2]: fmt(m.get("ate_drift_corrected_se3_rmse_m"), 4)}
                         for m in metrics], columns=DRIFT_COLUMNS)


NO_GT_COLUMNS = ["Method", "Registered", "Models", "Reproj. error (px)", "Path length", "Time (min)"]


def no_gt_table_rows(metrics: list[dict]) -> pd.DataFrame:
    """Table 1 of a run without ground truth: what can be measured without it. Path length in metres
    at the road scale (model units without one); the scale and its spread are in the road table."""
    import pandas as pd

    rows = []
    for m in metrics:
        units = m.get("path_length_units", "m")
        length = fmt(m.get("path_length"), 2)
        rows.append({
            "Method": m["label"], "Registered": f"{m['num_registered']}/{m['num_frames']}",
            "Models": str(m["num_models"]), "Reproj. error (px)": fmt(m.get("reprojection_error_px")),
            "Path length": length if length == "—" else f"{length} {units}",
            "Time (min)": fmt(m["time_min"], 2),
        })
    return pd.DataFrame(rows, columns=NO_GT_COLUMNS)


def cross_ate_lines(cross: dict, labels: dict[str, str], units: dict[str, str]) -> list[str]:
    """Markdown lines: the ATE of each variant (column) against each other one (row) after Sim(3)."""
    variants = list(labels)
    lines = ["| against → | " + " | ".join(labels[v] for v in variants) + " |",
             "|---|" + "---|" * len(variants)]
    for ref in variants:
        cells = ["—" if other == ref else fmt(cross.get((ref, other)), 4) for other in variants]
        lines.append(f"| {labels[ref]} ({units[ref]}) | " + " | ".join(cells) + " |")
    return lines + ["", "Each cell: the RMSE of the column variant's camera positions after a Sim(3) alignment "
                    "onto the row variant's, over the frames both registered, in the row variant's units. "
                    "Without ground truth this says how far the variants are from each other: agreement, "
                    "not accuracy.", ""]


def camera_lines(data_summary: dict, camera, metrics: list[dict]) -> list[str]:
    """Markdown lines on where the intrinsics came from (own drives) and the focal length each run ended with."""
    info = data_summary.get("camera_source")
    if not info:
        return []
    how = {"intrinsics": "given (`dataset.camera.intrinsics`)", "file": "read from `dataset.camera.file`",
           "fov": "from the field of view (`dataset.camera.fov_deg`)",
           "self-calibration": "estimated from the frames (self-calibration)"}.get(info["source"], info["source"])
    lines = [f"Camera: {camera.width}x{camera.height}, fx = {camera.fx:.2f}, fy = {camera.fy:.2f}, "
             f"cx = {camera.cx:.2f}, cy = {camera.cy:.2f} px, {how}"
             + (f", from {info['num_pairs']} frame pairs" if info.get("num_pairs") else "")
             + ("; frames undistorted" if data_summary.get("undistorted") else "") + "."]
    finals = [f"{m['label']} {m['focal_px'][0]:.2f}" for m in metrics if m.get("focal_px")]
    if finals:
        lines.append("Focal length fx of each final model (px): " + ", ".join(finals) + ".")
    return lines + [""]


def frame_spans(names: list[str], order: list[str], limit: int = 8) -> str:
    """``000010.png, 000020.png-000024.png`` for frames (in ``order``), runs joined, at most ``limit`` runs."""
    index = {n: i for i, n in enumerate(order)}
    idx = sorted(index[n] for n in names if n in index)
    runs: list[list[int]] = []
    for i in idx:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    text = [order[a] if a == b else f"{order[a]}–{order[b]}" for a, b in runs[:limit]]
    return ", ".join(text) + (f" and {len(runs) - limit} more runs" if len(runs) > limit else "")


def unregistered_lines(metrics: list[dict], names: list[str]) -> list[str]:
    """One line per variant that left frames out: which, and which of them had no verified match."""
    lines = []
    for m in metrics:
        missing = m.get("unregistered_frames") or []
        if not missing:
            continue
        line = f"- {m['label']}: {len(missing)} frame(s) not registered: {frame_spans(missing, names)}"
        unmatched = m.get("unmatched_frames") or []
        if unmatched:
            line += f"; without any verified match (no features: black, blurred, featureless): " \
                    f"{frame_spans(unmatched, names)}"
        lines.append(line + ".")
    return lines


def motion_break_lines(metrics: list[dict], limit: int = 3) -> list[str]:
    """One line per variant whose final path breaks between consecutive frames (``motion_breaks``)."""
    lines = []
    for m in metrics:
        breaks = m.get("motion_breaks") or []
        if not breaks:
            continue
        shown = "; ".join(f"{b['from']} → {b['to']}: turn {b['turn_deg']:.1f}°, step {b['step_ratio']:.1f}x "
                          f"its neighbours', the steps before and after {b.get('scale_ratio', 0.0):.1f}x apart"
                          for b in breaks[:limit])
        more = f" and {len(breaks) - limit} more" if len(breaks) > limit else ""
        lines.append(f"- {m['label']}: the model breaks between {len(breaks)} pair(s) of consecutive frames, "
                     f"which no driving camera does ({shown}{more}); its trajectory is wrong there, however "
                     "many frames it registered.")
    return lines


def no_scale_lines(metrics: list[dict]) -> list[str]:
    """One line per variant without a road scale, saying why."""
    return [f"- {m['label']}: no scale: {m.get('road_scale_reason') or 'no road result'}."
            for m in metrics if m.get("road_scale") is None]


def no_drift_lines(metrics: list[dict]) -> list[str]:
    """One line per variant whose path was not drift-corrected (but had a road scale), saying why."""
    return [f"- {m['label']}: no drift correction: {m.get('drift_reason') or 'no road result'}."
            for m in metrics if m.get("road_scale") is not None and not m.get("drift_corrected")]


def drift_table(metrics: list[dict], roads: list[dict]) -> list[str]:
    """Markdown lines: per variant the scale-drift correction (``road/<variant>/summary.json``'s
    ``drift``): frames with a local height, the range of the smoothed scale relative to the road scale,
    the level, and the corrected path's scale error against the Sim(3) scale."""
    lines = ["| Variant | Drift-corrected | Frames with a local height | Scale range / road scale | Level | "
             "Scale error of the corrected path (%) |", "|---|---|---|---|---|---|"]
    for m, r in zip(metrics, roads):
        d = r.get("drift") or {}
        if d.get("applied"):
            lines.append(f"| {m['label']} | yes | {d['num_frames_with_local_height']}/{d['num_frames']} | "
                         f"{fmt(d.get('scale_min_rel'))} – {fmt(d.get('scale_max_rel'))} | {fmt(d.get('level'))} | "
                         f"{fmt(m.get('drift_corrected_scale_error_pct'), 2)} |")
        else:
            lines.append(f"| {m['label']} | no: {d.get('reason') or 'no road result'} | "
                         f"{d.get('num_frames_with_local_height', 0)}/{d.get('num_frames', m['num_registered'])} "
                         "| — | — | — |")
    return lines + [
        "", "Drift correction (`road.drift`): each frame's camera height above the road plane through the "
        "road points its neighbouring frames observe gives a local scale (known height / local height), "
        "smoothed by robust regularised least squares; each step of the camera path is re-scaled by it "
        "(rotations unchanged). It uses the camera-height prior, no ground truth; frames without a local "
        "height take their neighbours' scale. The SfM trajectory and its ATE above stay the result.", ""]


def markdown_table(df: pd.DataFrame) -> str:
    header = "| " + " | ".join(df.columns) + " |"
    sep = "|" + "|".join("---" for _ in df.columns) + "|"
    body = ["| " + " | ".join(str(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join([header, sep, *body])


def reference_table(reference: dict, labels: dict[str, str]) -> list[str]:
    """Markdown lines with a dataset's published reference results, labelled as such."""
    lines = ["Published reference values (not produced by this run):", "",
             "| Method | ATE (m) | Time (min) |", "|---|---|---|"]
    lines += [f"| {labels.get(k, k)} (reference) | {v['ate_m']} | {v['time_min']} |"
              for k, v in reference["rows"].items()]
    return lines + [""]


def refinement_status(m: dict) -> str:
    """Which refinement steps a variant's run applied, in order: KA, BA, height (the height-prior BA); or off."""
    steps = [name for name, key in (("KA", "keypoint_adjustment"), ("BA", "bundle_adjustment"),
                                    ("height", "height_prior")) if m.get(key)]
    return "+".join(steps) or "off"


def details_table(metrics: list[dict]) -> list[str]:
    """Markdown lines: per variant the ATE spread, RPE, scale, models, refinement and times."""
    lines = ["| Variant | ATE mean / median / max (m) | ATE over (frames) | RPE trans. RMSE (m) | "
             "Sim(3) scale | Models | Refinement | ATE before BA, Sim(3) (m) | Reproj. error mapped → final (px) | "
             "BA's own before / after (px) | Stage times (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in metrics:
        times = ", ".join(f"{k} {fmt(v, 1)}" for k, v in (m.get("stage_times_s") or {}).items())
        lines.append(f"| {m['label']} | {fmt(m['ate_mean_m'])} / {fmt(m['ate_median_m'])} / "
                     f"{fmt(m['ate_max_m'])} | {m['num_evaluated']} | {fmt(m['rpe_trans_rmse_m'])} | "
                     f"{fmt(m['scale'])} | {m['num_models']} | {refinement_status(m)} | "
                     f"{fmt(m['ate_rmse_m_before_ba'], 4)} | "
                     f"{fmt(m['reprojection_error_mapped_px'])} → {fmt(m['reprojection_error_px'])} | "
                     f"{fmt(m['reprojection_error_before_ba_px'])} / "
                     f"{fmt(m['reprojection_error_after_ba_px'])} | {times or '—'} |")
    return lines


def road_table(metrics: list[dict], roads: list[dict]) -> list[str]:
    """Markdown lines: per variant the road scale, its spread, frames with a road plane, road points,
    the camera height at the Sim(3) scale and the path-length scale error; then, per variant with
    frames that have no camera height, how many and why. ``roads``: each variant's
    ``road/<variant>/summary.json``, in the order of ``metrics``."""
    lines = ["| Variant | Road scale | Spread (%) | Frames with a road plane | Road points | "
             "Camera height at the Sim(3) scale (m) | Path-length scale error (%) |",
             "|---|---|---|---|---|---|---|"]
    for m in metrics:
        lines.append(f"| {m['label']} | {fmt(m.get('road_scale'), 4)} | {fmt(m.get('road_scale_spread_pct'), 2)} | "
                     f"{m.get('road_frames_with_height', 0)}/{m['num_registered']} | {m.get('num_road_points', 0)} | "
                     f"{fmt(m.get('road_camera_height_at_sim3_m'))} | {fmt(m.get('path_length_scale_error_pct'), 2)} |")
    missing = [f"- {m['label']}: frames without a camera height: "
               + ", ".join(f"{n} {kind}" for kind, n in r["frames_without_height"].items()) + "."
               for m, r in zip(metrics, roads) if r.get("frames_without_height")]
    return lines + ([""] + missing if missing else []) + [
        "", "Spread: 1.4826 x the median absolute deviation of the per-frame scales, in percent of the "
        "scale. The camera height at the Sim(3) scale is what the road planes measure once the ground "
        "truth fixes the scale: a check of the configured height.", ""]

def mask_provenance(variants: dict, masks_summary: dict, moving_summary: dict | None) -> list[str]:
    """Markdown lines: which backend, threshold and policy made each variant's keypoint set."""
    b = masks_summary.get("backend", {})
    model = f"`{b.get('path')}`" if b.get("backend") == "onnx" else f"labels ({b.get('source', '')})"
    size = ""
    if b.get("backend") == "onnx":
        hw = b.get("model_input_hw") or []
        size = (f" at input {b['input_size']}" if b.get("input_size")
                else f" at input {hw[1]}x{hw[0]}" if len(hw) == 2 and None not in hw
                else f" at input scale {b.get('input_scale', 1.0)}")
        if b.get("quantize"):
            size += f", {b['quantize']} int8" + (", fake-quant stripped" if b.get("fake_quant") == "strip" else "")
    threshold = masks_summary.get("threshold")
    temporal = masks_summary.get("temporal") or {}
    filt = (f"window {temporal['window']}, {temporal.get('mode')}" if temporal.get("window") else "off")
    how = (f"{model}{size}"
           + f"; {('argmax label' if b.get('backend') == 'onnx' else 'label') if threshold is None else f'P(dynamic) >= {threshold}'}"
           + f"; temporal filter {filt}; dilation {masks_summary.get('dilation')} px")
    lines = ["| Variant | Keypoints | Policy | Masks |", "|---|---|---|---|"]
    for key, v in variants.items():
        kp = v["keypoints"]
        if kp == "all":
            lines.append(f"| {v['label']} | all | none (no masking) | — |")
        elif kp == "static":
            lines.append(f"| {v['label']} | static | all: every dynamic-class keypoint dropped | {how} |")
        elif kp == "moving":
            cfg = (moving_summary or {}).get("config", {})
            pol = (f"moving: dynamic-class keypoints kept when their matches with ±{cfg.get('window')} "
                   f"frames agree with the static scene (epipolar ≤ {cfg.get('max_epipolar_px')} px "
                   f"+ {cfg.get('max_epipolar_fraction')} of the motion; inverse depth / ground's at "
                   f"the contact in {cfg.get('depth_ratio_range')}"
                   + (f"; votes pooled along tracks with weight {cfg['track_weight']}"
                      if cfg.get("track_weight") else "") + ")")
            lines.append(f"| {v['label']} | moving | {pol} | {how} |")
        else:
            lines.append(f"| {v['label']} | {kp} | — | — |")
    return lines
def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo (platform.processor() is empty on many Linux systems), with its
    widest SIMD: stages after matching round differently on AVX2 and AVX-512 CPUs (docs/architecture.md)."""
    name, flags = platform.processor() or "?", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and name in ("?", platform.processor()):
                name = line.split(":", 1)[1].strip()
            elif line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    simd = next((f for f in ("avx512f", "avx2", "avx", "sse4_2") if f in flags), None)
    return name + (f" ({simd.upper().replace('512F', '-512')})" if simd else "")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version(), "platform": platform.platform(), "cpu": cpu_model()}
    for pkg in PACKAGES:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    try:
        out["git commit"] = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                           text=True, timeout=10).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        out["git commit"] = "unknown"
    return out


def recording_lines(variants: list[str], labels: dict[str, str], enabled: bool) -> list[str]:
    """Markdown lines linking each variant's rerun recording (stage ``view@<variant>``,
    ``reports/<variant>.rrd``, beside this report) and the command that opens it."""
    if not variants:
        return []
    first = variants[-1] if "semantic" not in variants else "semantic"
    lines = ["## Recordings (rerun)", "",
             "Each variant's run as a [rerun](https://rerun.io) recording, scrubbable in time (timeline "
             "`frame`, and `time` where the dataset has timestamps): the frame with its segmentation, "
             "dynamic mask and keypoints (kept / dropped as dynamic / dropped as moving), the estimated "
             "camera and its path against the ground truth's, the per-frame ATE, the model's points and "
             "the road surface. Open one with the `rerun` command of the pinned rerun-sdk "
             "(in `.venv`):", "", "```bash", f"rerun reports/{first}.rrd", "```", ""]
    if not enabled:
        lines += ["`view.enabled` is false: the recordings hold only a note (`-S view.enabled=true` "
                  "records the frames, cameras and points).", ""]
    lines += [f"- {labels.get(v, v)}: [`{v}.rrd`]({v}.rrd)" for v in variants]
    return lines + [""]


# --------------------------------------------------------------------------- the document

def write_report(params, params_text: str) -> None:
    """``reports/report.md`` and ``reports/figures/`` from every variant's results (the ``report``
    stage); ``params_text``: the params.yaml the stage was run with (printed, and its digest recorded)."""
    sequence = Sequence.load(artifacts.SEQUENCE)
    variants = list(params.variants)
    metrics = [read_json(artifacts.metrics_path(v)) for v in variants]
    labels = {v: params.variants[v].label for v in variants}
    roads = [artifacts.read_summary(artifacts.road_dir(v)) for v in variants]
    with_gt = any(m.get("ground_truth", True) for m in metrics)
    # policy-moving keypoint states only when a variant uses them (features/moving is made anyway)
    with_moving = any(params.variants[v].keypoints == "moving" for v in variants)
    raw = yaml.safe_load(params_text)
    remove_output(artifacts.REPORT)
    with atomic_path(artifacts.FIGURES, is_dir=True) as fig_dir:
        figs = figures.write_figures(fig_dir, sequence, variants, labels,
                                     ALIGNMENT_NAMES[params.evaluation.alignment] if with_gt else "no ground truth",
                                     params.dataset.get("camera_height"), with_moving)
    lines = [stamp_line(stamp(raw, variants)), f"# {params.report.title}", "",
             *header_lines(params, sequence, metrics)]
    if with_gt:
        lines += table1_lines(params, metrics, labels, sequence.names)
        lines += scale_section(params, metrics, roads) + drift_section(metrics, roads)
    else:
        lines += no_gt_lines(params, sequence, metrics, labels, variants) + road_table(metrics, roads)
        lines += drift_table(metrics, roads)
    lines += details_section(metrics)
    lines += figure_section(figs) + masking_section(params, variants, with_moving, figs["masking"])
    lines += recording_lines(variants, labels, params.view.enabled)
    lines += provenance_section(raw)
    with atomic_path(artifacts.REPORT) as tmp:
        tmp.write_text("\n".join(lines))


def _height_text(params) -> str:
    height = params.dataset.get("camera_height")
    return "not known (`dataset.camera_height`: null)" if height is None else f"{height:g} m"


def header_lines(params, sequence: Sequence, metrics: list[dict]) -> list[str]:
    """The dataset, its frames and ground truth, and where the intrinsics came from."""
    data_summary = artifacts.read_summary(artifacts.SEQUENCE)
    return [f"Dataset: **{params.dataset.name}** ({datasets.describe(params.dataset)}), {len(sequence.names)} "
            f"frames ({data_summary.get('num_frames_with_pose', len(sequence.poses))} with ground truth).", "",
            *camera_lines(data_summary, sequence.camera, metrics)]


def _lines_if_any(lines: list[str]) -> list[str]:
    return lines + [""] if lines else []


def table1_lines(params, metrics: list[dict], labels: dict[str, str], names: list[str]) -> list[str]:
    """Table 1 as the paper prints it, what its columns are, the frames left out, the published values."""
    alignment = params.evaluation.alignment
    lines = ["## Table 1", "", markdown_table(table_rows(metrics)), "",
             f"ATE: the RMSE of camera positions after {ALIGNMENT_NAMES[alignment]} alignment "
             f"(`evaluation.alignment: {alignment}`), over the registered frames that have ground truth "
             "(their number is in the details). Time: every stage a variant needs (segmentation, extraction, "
             "pairing, matching, refinement, mapping), shared ones included.", ""]
    lines += _lines_if_any(unregistered_lines(metrics, names))
    lines += _lines_if_any(motion_break_lines(metrics))
    reference = getattr(datasets.dataset_module(params.dataset.name), "reference_results", None)
    ref = reference(params.dataset) if reference else None
    return lines + (reference_table(ref, labels) if ref else [])


def scale_section(params, metrics: list[dict], roads: list[dict]) -> list[str]:
    """The metric scale from the road, its error, the ATE under the other alignments, the road table."""
    return ["## Scale", "", markdown_table(scale_rows(metrics, params.evaluation.alignment)), "",
            "Road scale: metres per model unit from the road plane and the camera's known height "
            f"({_height_text(params)}), without ground truth; its error is against the Sim(3) scale. The ATE "
            "columns are the alignments Table 1 does not use: Sim(3); SE(3) after scaling by the road scale; "
            "SE(3) after scaling to the ground truth's path length (the reference protocol).", "",
            *_lines_if_any(no_scale_lines(metrics)), *road_table(metrics, roads)]


def drift_section(metrics: list[dict], roads: list[dict]) -> list[str]:
    """The camera path drift-corrected with the camera-height prior: its ATE and the correction."""
    return ["## Drift", "", markdown_table(drift_rows(metrics)), "",
            "Not the SfM result: the ATE of the camera path re-scaled frame by frame with the camera-height "
            "prior (`road.drift`), after Sim(3) and at its own metric scale with SE(3).", "",
            *_lines_if_any(no_drift_lines(metrics)), *drift_table(metrics, roads)]


def no_gt_lines(params, sequence: Sequence, metrics: list[dict], labels: dict[str, str],
                variants: list[str]) -> list[str]:
    """Without ground truth: what is measured without it, and the variants against each other."""
    aligned = {v: read_poses(artifacts.eval_dir(v) / artifacts.EVAL_TRAJECTORY) for v in variants}
    units = {v: m.get("path_length_units", "m") for v, m in zip(variants, metrics)}
    cross = evaluation.cross_ate(sequence.names, aligned, params.evaluation.min_frames)
    return ["## Table 1", "", markdown_table(no_gt_table_rows(metrics)), "",
            "No ground truth: no ATE. The table shows what is measured without it: registered frames "
            "and models, COLMAP's mean reprojection error of the final model, the length of the camera "
            "path (metres at the road scale, from the road plane and the camera height "
            f"{_height_text(params)}; model units without a scale) and the time per variant; the road "
            "scale and its spread are in the road table below.", "",
            *_lines_if_any(unregistered_lines(metrics, sequence.names)),
            *_lines_if_any(motion_break_lines(metrics)),
            "### The variants against each other", "", *cross_ate_lines(cross, labels, units),
            *_lines_if_any(no_scale_lines(metrics))]


def details_section(metrics: list[dict]) -> list[str]:
    return ["## Details", "", *details_table(metrics), "",
            "Refinement: featuremetric keypoint adjustment before mapping (KA) and bundle "
            "adjustment after (BA), then a geometric BA in which the camera's height above the "
            "road is the same in every frame (height, `refine.height_prior`: it holds the scale "
            "along the route); `-S refine=off` switches all three off. \"ATE before BA\" is the "
            "model as mapped. Reprojection errors mapped → final are COLMAP's mean over 3D points; "
            "BA's own are the featuremetric BA's means over the observations it refines.", ""]


def figure_section(figs: dict[str, str | None]) -> list[str]:
    return ["## Trajectories (top view)", "", f"![trajectories](figures/{figs['trajectories']})", "",
            "## Road surface (top view, metres at the road scale)", "",
            "Road pixels of every frame projected onto the frame's local road plane, seen from above "
            "(the sample seen from closest per 5 cm cell); red: the estimated camera path. Straight, "
            "unbroken lane markings mean that poses and scale agree along the route.", "",
            f"![road surface](figures/{figs['road_surface']})", "",
            f"![camera heights](figures/{figs['camera_heights']})", "",
            "Camera height above the local road plane per frame, in metres at the road scale (the "
            "median equals the known height by construction; a trend is scale drift).", "",
            "## Per-frame errors", "", f"![frame errors](figures/{figs['frame_errors']})", ""]


def masking_section(params, variants: list[str], with_moving: bool, mask_fig: str | None) -> list[str]:
    """Which masks and policy made each variant's keypoints, and the masking figure."""
    lines = []
    if (artifacts.MASKS / artifacts.SUMMARY).is_file():
        moving_summary = artifacts.read_summary(artifacts.keypoints_dir("moving")) if with_moving else None
        lines += ["## Semantic masking", "", "Which masks and which policy made each variant's keypoints:", "",
                  *mask_provenance({v: dict(params.variants[v]) for v in variants},
                                   artifacts.read_summary(artifacts.MASKS), moving_summary), ""]
        if moving_summary:
            t = moving_summary["counts_total"]
            lines += [f"Policy moving, all frames: {t['kept_static']} dynamic-class keypoints kept as "
                      f"static, {t['dropped_moving']} dropped as moving, {t['dropped_unsure']} dropped "
                      f"as unsure ({t['static_class']} static-class keypoints).", ""]
    if mask_fig:
        lines += ["Green: kept keypoints; red: dropped (policy all); with policy moving, cyan "
                  "circles: dynamic-class keypoints kept as static, red crosses: dropped as moving, "
                  "orange: dropped as unsure.", "", f"![masking](figures/{mask_fig})", ""]
    return lines


def provenance_section(raw_params: dict) -> list[str]:
    """Package versions, the CPU, the commit, and the params the report was made from."""
    lines = ["## Provenance", "",
             f"Made from the params below (md5 `{params_digest(raw_params)}` of every key but "
             f"{', '.join(UNPRINTED_PARAMS)}). After a failed run this report and `metrics/` are the last "
             "complete run's: `python -m drivesfm.provenance` says whether they are from the current "
             "params.yaml.", "", "| Package | Version |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in versions().items()]
    return lines + ["", "<details><summary>params.yaml</summary>", "", "```yaml",
                    yaml.safe_dump(printed_params(raw_params), sort_keys=False).rstrip(),
                    "```", "", "</details>", ""]
