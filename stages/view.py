"""Stage ``view@<variant>``: the variant's run as a rerun recording, ``reports/<variant>.rrd``.

Open it with ``rerun reports/<variant>.rrd``. Reads the frames, timestamps (``times.txt``) and
ground truth of ``data/sequence``, the segment stage's labels and masks (``data/masks``), every
keypoint (``features/all``) and the policy-moving states (``features/moving``), the final model
(``models/refined/<variant>``), the evaluation's trajectory and per-frame ATE
(``eval/<variant>/trajectory.txt``, ``frames.csv``) and the road stage's scale, surface and
drift-corrected path (``road/<variant>``). What the recording holds: :mod:`drivesfm.view`.
A variant without a model gets the frames, masks and keypoints, and the recording's notes say
why there is no 3D. Params: ``view``, ``variants.<variant>.keypoints``, ``variants.<variant>.label``.
"""
import json
from pathlib import Path

import h5py
import numpy as np
import pandas as pd

from drivesfm import artifacts, view
from drivesfm.io import atomic_path, read_image, read_label_image
from drivesfm.sequence import Sequence, read_poses
from drivesfm.stage import run, variant_arg

REPORTS = Path("reports")


def recording_path(variant: str) -> Path:
    return REPORTS / f"{variant}.rrd"


def read_times(path: Path) -> dict[str, float] | None:
    """``times.txt`` (``<name> <seconds>`` a line) as name -> seconds, or None without one."""
    if not path.is_file():
        return None
    out = {}
    for line in path.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2:
            out[parts[0]] = float(parts[1])
    return out


def read_frame_ate(path: Path) -> dict[str, float]:
    frames = pd.read_csv(path)
    ate = frames[frames["error"] == "ATE"]
    return {str(n): float(e) for n, e in zip(ate["name"], ate["error_m"])}


def main(params, args):
    name, variant = variant_arg(params, args)
    sequence = Sequence.load(artifacts.SEQUENCE)
    conf = params.view
    all_kps = artifacts.keypoints_dir("all") / artifacts.FEATURES
    states_path = artifacts.keypoints_dir("moving") / artifacts.KEYPOINT_STATES
    road_dir = artifacts.road_dir(name)
    road = artifacts.read_summary(road_dir)
    inputs = view.Inputs(
        variant=name, label=variant.label, policy=variant.keypoints, names=sequence.names,
        camera=sequence.camera,
        image=lambda n: read_image(sequence.image_path(n), grayscale=False),
        labels=lambda n: read_label_image(artifacts.LABELS / n) if (artifacts.LABELS / n).is_file() else None,
        mask=lambda n: artifacts.read_mask(artifacts.MASKS / n) if (artifacts.MASKS / n).is_file() else None,
        keypoints=lambda n: keypoints.get(n, np.zeros((0, 2), np.float32)),  # a frame without features
        times=read_times(artifacts.SEQUENCE / "times.txt"),
        gt=sequence.poses,
        road_scale=road.get("scale"))
    with h5py.File(all_kps, "r") as f:
        keypoints = {n: f[n]["keypoints"][()] for n in sequence.names if n in f}
    if variant.keypoints == "moving":
        with h5py.File(states_path, "r") as f:
            inputs.moving_states = json.loads(f.attrs["states"])
        states = artifacts.read_keypoint_states(states_path, sequence.names)
        inputs.states = lambda n: states[n]
    if conf.enabled:
        inputs.rec = artifacts.read_model(artifacts.refined_dir(name))
        if inputs.rec is None:
            inputs.no_model_reason = (f"{artifacts.refined_dir(name)} has no model (mapping registered no "
                                      f"frames: {artifacts.mapped_dir(name) / artifacts.SUMMARY})")
        inputs.target = read_poses(artifacts.eval_dir(name) / "trajectory.txt")
        inputs.ate = read_frame_ate(artifacts.eval_dir(name) / "frames.csv")
        if (road_dir / artifacts.SURFACE).is_file():
            inputs.surface, inputs.surface_intensity = artifacts.read_surface(road_dir / artifacts.SURFACE)
        if (road_dir / artifacts.ROAD_TRAJECTORY).is_file():
            inputs.drift = read_poses(road_dir / artifacts.ROAD_TRAJECTORY)
    with atomic_path(recording_path(name)) as tmp:
        summary = view.write_recording(tmp, inputs, conf)
    print(f"view@{name}: {recording_path(name)} ({recording_path(name).stat().st_size / 1e6:.1f} MB): "
          + ", ".join(f"{k} {v}" for k, v in summary.items() if isinstance(v, int) and not isinstance(v, bool)))
    return {"recording_mb": recording_path(name).stat().st_size / 1e6}


if __name__ == "__main__":
    run(main, "view")
