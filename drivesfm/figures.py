"""The report's figures: trajectories, per-frame errors, road surfaces, camera heights, masking.

Each reads finished artifacts (aligned trajectories, road results, masks, features) and
draws; nothing is recomputed. :func:`write_figures` makes them all in ``reports/figures/``.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import artifacts
from .evaluation import top_view, top_view_axes
from .features import on_mask
from .io import read_image
from .segmentation import moving
from .sequence import Sequence, read_poses

if TYPE_CHECKING:
    import pandas as pd


def pyplot():
    """matplotlib's pyplot on the Agg backend (imported on first use: it is slow to import)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures(fig_dir: Path, sequence: Sequence, variants: list[str], labels: dict[str, str],
                  alignment: str, camera_height: float | None, with_moving: bool) -> dict[str, str | None]:
    """Every figure of the report in ``fig_dir``; returns the file name of each (None: not made)."""
    import pandas as pd

    aligned = {v: read_poses(artifacts.eval_dir(v) / artifacts.EVAL_TRAJECTORY) for v in variants}
    frames = {v: pd.read_csv(artifacts.eval_dir(v) / artifacts.EVAL_FRAMES) for v in variants}
    roads = [artifacts.read_summary(artifacts.road_dir(v)) for v in variants]
    plot_trajectories(fig_dir / "trajectories.png", sequence.poses, aligned, labels, alignment)
    plot_frame_errors(fig_dir / "frame_errors.png", frames, labels)
    plot_road_surfaces(fig_dir / "road_surface.png", road_surfaces(variants, roads), labels)
    plot_camera_heights(fig_dir / "camera_heights.png",
                        {v: artifacts.read_road_frames(artifacts.road_dir(v) / artifacts.ROAD_FRAMES) for v in variants},
                        sequence.names, labels, camera_height)
    return {"trajectories": "trajectories.png", "frame_errors": "frame_errors.png",
            "road_surface": "road_surface.png", "camera_heights": "camera_heights.png",
            "masking": masking_figure(fig_dir / "masking.png", sequence, with_moving)}


def masking_figure(path: Path, sequence: Sequence, with_moving: bool, num_frames: int = 3) -> str | None:
    """Keypoints on the frames (one per part of the sequence) with most dynamic-class keypoints:
    kept and dropped, and with policy `moving` (``features/moving``) kept-static, dropped-moving
    and dropped-unsure ones in their own colours."""
    static = artifacts.keypoints_dir("static")
    if not (static / artifacts.SUMMARY).is_file():
        return None
    dropped = artifacts.read_summary(static)["dropped_per_frame"]
    chosen = [max(part, key=lambda n: dropped[n])
              for part in np.array_split(np.array(sequence.names), num_frames) if len(part)]
    feats = artifacts.read_features(artifacts.keypoints_dir("all") / artifacts.FEATURES, chosen)
    states_path = artifacts.keypoints_dir("moving") / artifacts.KEYPOINT_STATES
    states = artifacts.read_keypoint_states(states_path, chosen) if with_moving else None
    images, masks, groups, titles = [], [], [], []
    for name in chosen:
        mask = artifacts.read_mask(artifacts.MASKS / name)
        kps = feats[name]["keypoints"]
        hit = on_mask(kps, mask)
        images.append(read_image(sequence.image_path(name), grayscale=False))
        masks.append(mask)
        title = (f"{name}: {int(hit.sum())} of {len(hit)} keypoints on the mask "
                 f"({100 * mask.mean():.1f} % of the image masked)")
        if states is None:
            groups.append({"kept": kps[~hit], "dropped": kps[hit]})
        else:
            st = states[name]
            groups.append({"kept": kps[st == moving.STATIC],
                           "kept (dynamic class, agrees with the static scene)": kps[st == moving.KEPT],
                           "dropped: moving": kps[st == moving.MOVING],
                           "dropped: unsure": kps[st == moving.UNSURE]})
            title += (f"; policy moving keeps {int((st == moving.KEPT).sum())}, drops "
                      f"{int((st == moving.MOVING).sum())} moving, {int((st == moving.UNSURE).sum())} unsure")
        titles.append(title)
    plot_masking(path, images, masks, groups, titles)
    return path.name


def road_surfaces(variants: list[str], roads: list[dict]) -> dict[str, dict]:
    """Each variant's orthophoto, its extent and camera path (top view, m), or why there is none."""
    out = {}
    for v, summary in zip(variants, roads):
        folder = artifacts.road_dir(v)
        if summary.get("surface") is None or not (folder / artifacts.ORTHOPHOTO).is_file():
            out[v] = {"image": None, "reason": summary.get("surface_reason") or summary.get("reason")}
            continue
        frames = artifacts.read_road_frames(folder / artifacts.ROAD_FRAMES).dropna(subset=["u_m", "v_m"])
        out[v] = {"image": read_image(folder / artifacts.ORTHOPHOTO), "extent": summary["surface"]["extent_m"],
                  "path": frames[["u_m", "v_m"]].to_numpy()}
    return out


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
