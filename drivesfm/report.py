"""The markdown report: ablation table, road scale, trajectory plots, road surface, per-frame errors, masking.

Everything here reads finished artifacts (metrics, aligned trajectories, road
results, masks, features); nothing is recomputed.
"""
from __future__ import annotations

import importlib.metadata
import platform
import subprocess
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np

from .evaluation import top_view, top_view_axes

if TYPE_CHECKING:
    import pandas as pd

default_conf = {
    "title": "Temporal matching and semantic masking for monocular SfM",
}

PACKAGES = ("pycolmap", "numpy", "scipy", "opencv-python-headless", "onnxruntime", "evo",
            "dvc", "hydra-core", "pandas", "matplotlib", "plyfile", "rerun-sdk")


def pyplot():
    """matplotlib's pyplot on the Agg backend (imported on first use: it is slow to import)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fmt(x, digits: int = 3) -> str:
    """A number for a table cell; missing values (failed runs) as an em dash."""
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "—"
    return f"{x:.{digits}f}"


#: Names of the ATE alignments (``evaluation.alignment``) in the report.
ALIGNMENT_NAMES = {"sim3": "Sim(3)", "se3_road_scale": "SE(3) at the road scale",
                   "se3_path_length": "SE(3) at the path-length scale"}

TABLE_COLUMNS = ["Method", "ATE (m)", "Time (min)", "Registered", "Pairs", "Road scale", "Scale error (%)",
                 "ATE Sim(3) (m)", "ATE SE(3) road scale (m)", "ATE path length (m)",
                 "Drift-corrected by camera height: ATE Sim(3) (m)", "Drift-corrected by camera height: ATE SE(3) (m)"]


def table_rows(metrics: list[dict]) -> pd.DataFrame:
    """The ablation table: Method | ATE (m) (the headline alignment) | Time (min) | Registered | Pairs,
    then the metric scale from the road (or "no scale"), its error against the Sim(3) scale,
    and the ATE under each alignment; last, the ATE of the path drift-corrected with the camera-height
    prior (not the SfM result: :mod:`drivesfm.scale_drift`), after Sim(3) and at its own metric scale."""
    import pandas as pd

    rows = []
    for m in metrics:
        road_scale = m.get("road_scale")
        rows.append({
            "Method": m["label"],
            "ATE (m)": fmt(m["ate_rmse_m"], 4),
            "Time (min)": fmt(m["time_min"], 2),
            "Registered": f"{m['num_registered']}/{m['num_frames']}",
            "Pairs": str(m["num_pairs"]),
            "Road scale": "no scale" if road_scale is None else fmt(road_scale, 4),
            "Scale error (%)": fmt(m.get("road_scale_error_pct"), 2),
            "ATE Sim(3) (m)": fmt(m.get("ate_sim3_rmse_m"), 4),
            "ATE SE(3) road scale (m)": fmt(m.get("ate_se3_road_scale_rmse_m"), 4),
            "ATE path length (m)": fmt(m.get("ate_se3_path_length_rmse_m"), 4),
            TABLE_COLUMNS[-2]: fmt(m.get("ate_drift_corrected_sim3_rmse_m"), 4),
            TABLE_COLUMNS[-1]: fmt(m.get("ate_drift_corrected_se3_rmse_m"), 4),
        })
    return pd.DataFrame(rows, columns=TABLE_COLUMNS)


NO_GT_COLUMNS = ["Method", "Registered", "Models", "Reproj. error (px)", "Path length", "Road scale",
                 "Scale spread (%)", "Time (min)"]


def no_gt_table_rows(metrics: list[dict]) -> pd.DataFrame:
    """The table of a run without ground truth: what can be measured without it. Path length in metres
    at the road scale (model units without one)."""
    import pandas as pd

    rows = []
    for m in metrics:
        units = m.get("path_length_units", "m")
        length = fmt(m.get("path_length"), 2)
        rows.append({
            "Method": m["label"], "Registered": f"{m['num_registered']}/{m['num_frames']}",
            "Models": str(m["num_models"]), "Reproj. error (px)": fmt(m.get("reprojection_error_px")),
            "Path length": length if length == "—" else f"{length} {units}",
            "Road scale": "no scale" if m.get("road_scale") is None else fmt(m["road_scale"], 4),
            "Scale spread (%)": fmt(m.get("road_scale_spread_pct"), 2),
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

def plot_trajectories(path: Path, gt: dict[str, np.ndarray], aligned: dict[str, dict],
                      labels: dict[str, str], alignment: str = "Sim(3)") -> None:
    """Top view of ground truth vs each variant's aligned estimate, side by side."""
    gt_poses = np.array([gt[n] for n in gt]).reshape(-1, 4, 4)
    axes2 = top_view_axes(gt_poses)
    origin = gt_poses[0, :3, 3] if len(gt_poses) else np.zeros(3)
    gt_2d = top_view(gt_poses[:, :3, 3], axes2, origin)
    own_view = not len(gt_poses)  # no ground truth: each estimate in its own top view
    plt = pyplot()
    fig, axs = plt.subplots(1, len(aligned), figsize=(5 * len(aligned), 4.6), squeeze=False)
    for ax, (variant, traj) in zip(axs[0], aligned.items()):
        if len(gt_2d):
            ax.plot(gt_2d[:, 0], gt_2d[:, 1], "-", color="0.3", lw=2, label="ground truth")
        if traj:
            poses = np.array([traj[n] for n in traj])
            if own_view:
                axes2, origin = top_view_axes(poses), poses[0, :3, 3]
            est_2d = top_view(poses[:, :3, 3], axes2, origin)
            ax.plot(est_2d[:, 0], est_2d[:, 1], ".", ms=3, color="tab:red", label=f"estimate ({alignment})")
        else:
            ax.text(0.5, 0.5, "no estimate" if not len(gt_2d) else "no aligned estimate",
                    transform=ax.transAxes, ha="center")
        ax.set_title(labels[variant])
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("m")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_road_surfaces(path: Path, surfaces: dict[str, dict], labels: dict[str, str]) -> None:
    """Each variant's orthophoto (metres, contrast-stretched) with its camera path, or why there is none.

    ``surfaces[variant]``: ``{"image": (H, W) uint8 or None, "extent": [l, r, b, t], "path": (F, 2),
    "reason": str}``.
    """
    plt = pyplot()
    fig, axs = plt.subplots(len(surfaces), 1, figsize=(10, 4.2 * len(surfaces)), squeeze=False)
    for ax, (variant, s) in zip(axs[:, 0], surfaces.items()):
        ax.set_title(labels[variant])
        if s.get("image") is None:
            ax.text(0.5, 0.5, f"no road surface: {s.get('reason')}", transform=ax.transAxes, ha="center",
                    wrap=True)
            ax.axis("off")
            continue
        img = s["image"].astype(float)
        seen = img > 0
        lo, hi = np.percentile(img[seen], [1, 99.5]) if seen.any() else (0, 255)
        shown = np.clip((img - lo) / max(hi - lo, 1), 0, 1)
        rgba = np.dstack([shown] * 3 + [seen.astype(float)])
        ax.set_facecolor("black")
        ax.imshow(rgba, extent=s["extent"], interpolation="antialiased")
        if len(s["path"]):
            ax.plot(s["path"][:, 0], s["path"][:, 1], "-", color="tab:red", lw=0.8, label="camera path")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_aspect("equal")
        ax.set_xlabel("m")
        ax.set_ylabel("m")
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)


def plot_camera_heights(path: Path, heights: dict[str, pd.DataFrame], names: list[str], labels: dict[str, str],
                        known: float | None) -> None:
    """Each frame's camera height above its road plane, in metres at the variant's road scale;
    ``known`` None (no known height, no scale): relative to the variant's median height."""
    index = {n: i for i, n in enumerate(names)}
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 3.2))
    column = "height_m" if known is not None else "height"
    for variant, df in heights.items():
        df = df.dropna(subset=[column])
        if not df.empty:
            values = df[column] if known is not None else df[column] / df[column].median()
            ax.plot(df["name"].map(index), values, ".", ms=3, label=labels[variant])
    ax.axhline(1.0 if known is None else known, color="0.3", lw=1, ls="--",
               label="median" if known is None else f"known height {known:g} m")
    ax.set_xlabel("frame index")
    ax.set_ylabel("camera height (m)" if known is not None else "camera height / median")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_frame_errors(path: Path, frames: dict[str, pd.DataFrame], labels: dict[str, str]) -> None:
    """Per-frame ATE (after alignment) and translation RPE of each variant over the sequence.

    ``frames``: per variant the rows ``frame, name, error (ATE | RPE), error_m`` of
    ``eval/<variant>/frames.csv``.
    """
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    for variant, df in frames.items():
        for ax, error in ((ax1, "ATE"), (ax2, "RPE")):
            rows = df[df["error"] == error].dropna(subset=["error_m"])
            if len(rows):
                ax.plot(rows["frame"], rows["error_m"], lw=1, label=labels[variant])
    ax1.set_ylabel("ATE (m)")
    ax2.set_ylabel("RPE translation (m)")
    ax2.set_xlabel("frame index")
    for ax in (ax1, ax2):
        if ax.get_legend_handles_labels()[0]:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    if ax1.get_legend_handles_labels()[0]:
        ax1.legend(fontsize=8)
    else:
        ax1.text(0.5, 0.5, "no per-frame errors (no variant was evaluated)", transform=ax1.transAxes,
                 ha="center")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: How the masking figure draws each kind of keypoint: (colour, marker).
KEYPOINT_STYLES = {
    "kept": ("lime", "."), "dropped": ("red", "x"),
    "kept (dynamic class, agrees with the static scene)": ("cyan", "o"),
    "dropped: moving": ("red", "x"), "dropped: unsure": ("orange", "x"),
}


def plot_masking(path: Path, images: list[np.ndarray], masks: list[np.ndarray],
                 groups: list[dict[str, np.ndarray]], titles: list[str]) -> None:
    """Frames with the dynamic mask and their keypoints, one colour per kind
    (``groups[k]``: kind -> (N, 2) COLMAP keypoints, kinds of :data:`KEYPOINT_STYLES`)."""
    plt = pyplot()
    fig, axs = plt.subplots(len(images), 1, figsize=(10, 2.9 * len(images)), squeeze=False)
    for ax, img, mask, group, title in zip(axs[:, 0], images, masks, groups, titles):
        rgb = np.dstack([img] * 3) if img.ndim == 2 else img.copy()
        overlay = rgb.astype(float)
        overlay[mask] = 0.6 * overlay[mask] + 0.4 * np.array([255.0, 0, 255.0])
        ax.imshow(overlay.astype(np.uint8))
        for kind, pts in group.items():
            colour, marker = KEYPOINT_STYLES[kind]
            # COLMAP keypoints: pixel centres at +0.5; imshow puts them at integers.
            ax.plot(pts[:, 0] - 0.5, pts[:, 1] - 0.5, marker, ms=2.5 if marker == "." else 3,
                    color=colour, mfc="none" if marker == "o" else colour,
                    label=f"{kind} ({len(pts)})")
        ax.set_title(title, fontsize=9)
        ax.legend(loc="lower right", fontsize=7)
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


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
#: Top-level params the report neither prints nor declares: where the work ran changes no result.
UNPRINTED_PARAMS = ("executor",)


def printed_params(params: dict) -> dict:
    """The params the report prints (and declares in dvc.yaml): all but :data:`UNPRINTED_PARAMS`."""
    return {k: v for k, v in params.items() if k not in UNPRINTED_PARAMS}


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
