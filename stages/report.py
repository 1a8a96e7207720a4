"""Stage ``report``: ``reports/report.md`` and ``reports/figures/`` from all variants' results.

Params: the whole ``params.yaml`` but ``executor`` (the report prints them: ``report.printed_params``).
"""
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from drivesfm import artifacts, datasets, evaluation, report
from drivesfm.params import params_path
from drivesfm.features import on_mask
from drivesfm.io import atomic_path, read_image, read_json, remove_output
from drivesfm.segmentation import moving
from drivesfm.sequence import Sequence, read_poses
from drivesfm.stage import run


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
    report.plot_masking(path, images, masks, groups, titles)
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


def main(params, args):
    sequence = Sequence.load(artifacts.SEQUENCE)
    variants = list(params.variants)
    # policy-moving keypoint states only when a variant uses them (features/moving is made anyway)
    with_moving = any(params.variants[v].keypoints == "moving" for v in variants)
    metrics = [read_json(artifacts.metrics_path(v)) for v in variants]
    labels = {v: params.variants[v].label for v in variants}
    aligned = {v: read_poses(artifacts.eval_dir(v) / "trajectory.txt") for v in variants}
    frames = {v: pd.read_csv(artifacts.eval_dir(v) / "frames.csv") for v in variants}
    roads = [artifacts.read_summary(artifacts.road_dir(v)) for v in variants]
    data_summary = artifacts.read_summary(artifacts.SEQUENCE)
    alignment = params.evaluation.alignment
    camera_height = params.dataset.get("camera_height")
    with_gt = any(m.get("ground_truth", True) for m in metrics)
    remove_output(artifacts.REPORT)
    with atomic_path(artifacts.FIGURES, is_dir=True) as fig_dir:
        report.plot_trajectories(fig_dir / "trajectories.png", sequence.poses, aligned, labels,
                                 report.ALIGNMENT_NAMES[alignment] if with_gt else "no ground truth")
        report.plot_frame_errors(fig_dir / "frame_errors.png", frames, labels)
        mask_fig = masking_figure(fig_dir / "masking.png", sequence, with_moving)
        report.plot_road_surfaces(fig_dir / "road_surface.png", road_surfaces(variants, roads), labels)
        report.plot_camera_heights(fig_dir / "camera_heights.png",
                                   {v: artifacts.read_road_frames(artifacts.road_dir(v) / artifacts.ROAD_FRAMES)
                                    for v in variants},
                                   sequence.names, labels, camera_height)
    height_text = "not known (`dataset.camera_height`: null)" if camera_height is None else f"{camera_height:g} m"
    lines = [f"# {params.report.title}", "",
             f"Dataset: **{params.dataset.name}** ({datasets.describe(params.dataset)}), {len(sequence.names)} frames "
             f"({data_summary.get('num_frames_with_pose', len(sequence.poses))} with ground truth).", ""]
    lines += report.camera_lines(data_summary, sequence.camera, metrics)
    if with_gt:
        lines += [f"ATE is the RMSE of camera positions after {report.ALIGNMENT_NAMES[alignment]} alignment "
                  f"(`evaluation.alignment: {alignment}`), over the registered frames that have ground truth "
                  "(their number is in the details); Time counts every stage a variant needs (segmentation, "
                  "extraction, pairing, matching, refinement, mapping), shared ones included. "
                  "Road scale: metres per model unit from the road plane and the camera's known height "
                  f"({height_text}), without ground truth; its error is against the Sim(3) scale. The next "
                  "three columns are the ATE after Sim(3), after scaling by the road scale and an SE(3) "
                  "alignment, and after scaling to the ground truth's path length and SE(3) (the reference "
                  "protocol). The two drift-corrected columns are not the SfM result: they are the ATE of the "
                  "camera path re-scaled frame by frame with the camera-height prior (`road.drift`, its own "
                  "table under Details), after Sim(3) and at its own metric scale with SE(3).", "",
                  report.markdown_table(report.table_rows(metrics)), ""]
    else:
        units = {v: m.get("path_length_units", "m") for v, m in zip(variants, metrics)}
        cross = evaluation.cross_ate(sequence.names, aligned, params.evaluation.min_frames)
        lines += ["No ground truth: no ATE. The table shows what is measured without it: registered frames "
                  "and models, COLMAP's mean reprojection error of the final model, the length of the camera "
                  "path (metres at the road scale, from the road plane and the camera height "
                  f"{height_text}; model units without a scale), the road scale and its spread over the "
                  "frames, and the time per variant.", "",
                  report.markdown_table(report.no_gt_table_rows(metrics)), "",
                  "### The variants against each other", "", *report.cross_ate_lines(cross, labels, units)]
    lines += report.unregistered_lines(metrics, sequence.names) + (
        [""] if report.unregistered_lines(metrics, sequence.names) else [])
    lines += report.no_scale_lines(metrics) + ([""] if report.no_scale_lines(metrics) else [])
    lines += report.no_drift_lines(metrics) + ([""] if report.no_drift_lines(metrics) else [])
    reference = getattr(datasets.dataset_module(params.dataset.name), "reference_results", None)
    ref = reference(params.dataset) if reference else None
    if ref:
        lines += report.reference_table(ref, labels)
    lines += ["## Details", "", *report.details_table(metrics), "",
              "Refinement: featuremetric keypoint adjustment before mapping (KA) and bundle "
              "adjustment after (BA), then a geometric BA in which the camera's height above the "
              "road is the same in every frame (height, `refine.height_prior`: it holds the scale "
              "along the route); `-S refine=off` switches all three off. \"ATE before BA\" is the "
              "model as mapped. Reprojection errors mapped → final are COLMAP's mean over 3D points; "
              "BA's own are the featuremetric BA's means over the observations it refines.", ""]
    lines += report.road_table(metrics, roads)
    lines += report.drift_table(metrics, roads)
    lines += ["## Trajectories (top view)", "", "![trajectories](figures/trajectories.png)", "",
              "## Road surface (top view, metres at the road scale)", "",
              "Road pixels of every frame projected onto the frame's local road plane, seen from above "
              "(the sample seen from closest per 5 cm cell); red: the estimated camera path. Straight, "
              "unbroken lane markings mean that poses and scale agree along the route.", "",
              "![road surface](figures/road_surface.png)", "",
              "![camera heights](figures/camera_heights.png)", "",
              "Camera height above the local road plane per frame, in metres at the road scale (the "
              "median equals the known height by construction; a trend is scale drift).", "",
              "## Per-frame errors", "", "![frame errors](figures/frame_errors.png)", ""]
    if (artifacts.MASKS / artifacts.SUMMARY).is_file():
        moving_dir = artifacts.keypoints_dir("moving")
        moving_summary = artifacts.read_summary(moving_dir) if with_moving else None
        lines += ["## Semantic masking", "", "Which masks and which policy made each variant's keypoints:", "",
                  *report.mask_provenance({v: dict(params.variants[v]) for v in variants},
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
    lines += report.recording_lines(variants, labels, params.view.enabled)
    lines += ["## Provenance", "", "| Package | Version |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in report.versions().items()]
    lines += ["", "<details><summary>params.yaml</summary>", "", "```yaml",
              yaml.safe_dump(report.printed_params(yaml.safe_load(params_path().read_text())),
                             sort_keys=False).rstrip(),
              "```", "", "</details>", ""]
    with atomic_path(artifacts.REPORT) as tmp:
        tmp.write_text("\n".join(lines))


if __name__ == "__main__":
    run(main, "report")
