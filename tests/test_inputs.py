"""Local inputs as DVC dependencies (drivesfm.inputs): what is tracked, and that DVC sees edits."""
from __future__ import annotations

import shutil
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf

from drivesfm import datasets, inputs
from drivesfm.config import ConfigError, compose_yaml
from drivesfm.params import validate_params

REPO = Path(__file__).resolve().parents[1]


def kitti_layout(root: Path, frames: int = 8) -> Path:
    """A KITTI odometry folder (sequence 06, camera 0) of small random frames."""
    images = root / "sequences" / "06" / "image_0"
    images.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(frames):
        cv2.imwrite(str(images / f"{i:06d}.png"), rng.integers(0, 255, (48, 96), dtype=np.uint8))
    (root / "sequences" / "06" / "calib.txt").write_text(
        "P0: 60 0 48 0 0 60 24 0 0 0 1 0\n")
    (root / "poses").mkdir()
    (root / "poses" / "06.txt").write_text(
        "".join(f"1 0 0 0 0 1 0 0 0 0 1 {0.5 * i}\n" for i in range(frames)))
    return root


def composed(*overrides: str):
    return OmegaConf.create(compose_yaml(list(overrides), config_dir=REPO / "conf"))


def test_the_synthetic_dataset_reads_no_file():
    assert OmegaConf.to_container(composed().inputs) == {}


def test_kitti_inputs_are_its_folders_and_files(tmp_path):
    root = kitti_layout(tmp_path / "kitti")
    params = composed("dataset=kitti_odometry", f"dataset.root={root}", "dataset.last=3")
    seq = root / "sequences" / "06"
    assert OmegaConf.to_container(params.inputs) == {
        "frames": str(seq / "image_0"), "calibration": str(seq / "calib.txt"),
        "poses": str(root / "poses" / "06.txt")}
    validate_params(params)  # the computed key is valid params


def test_a_local_model_is_an_input_only_when_masks_are_needed(tmp_path):
    model = tmp_path / "net.onnx"
    model.write_bytes(b"onnx")
    masked = composed("segment=penet", f"segment.onnx.path={model}")
    assert masked.inputs == {"segment_model": str(model)}
    unmasked = composed("segment=penet", f"segment.onnx.path={model}", "segment.network=needed",
                        "~variants.semantic", "~variants.moving")
    assert OmegaConf.to_container(unmasked.inputs) == {}


def test_composition_validates_before_it_computes(tmp_path):
    with pytest.raises(Exception, match=r"temporal\.k: expected an integer >= 1, got 2\.7"):
        composed("temporal.k=2.7")


def test_the_manifest_hashes_the_selected_files_only(tmp_path):
    root = kitti_layout(tmp_path / "kitti")
    params = validate_params(composed("dataset=kitti_odometry", f"dataset.root={root}", "dataset.last=3"))
    def manifest(name):
        return inputs.manifest(params, name, datasets.selected_files(params.dataset, name))

    first = manifest("frames")
    assert sorted(first["files"]) == [f"{i:06d}.png" for i in range(4)]
    frames = root / "sequences" / "06" / "image_0"
    shutil.copy(frames / "000007.png", frames / "000006.png")  # outside the selection
    assert manifest("frames") == first
    shutil.copy(frames / "000007.png", frames / "000002.png")
    assert manifest("frames")["files"]["000002.png"] != first["files"]["000002.png"]
    assert manifest("poses")["files"].keys() == {"06.txt"}


def test_inputs_that_are_not_the_configs_are_refused(tmp_path):
    root = kitti_layout(tmp_path / "kitti")
    other = kitti_layout(tmp_path / "other")
    params = validate_params(composed("dataset=kitti_odometry", f"dataset.root={root}"))
    params.dataset.root = str(other)  # params.yaml edited by hand, not recomposed
    with pytest.raises(ConfigError, match=r"recompose it with `make params`"):
        inputs.check_current(params, datasets.sources(params.dataset))


def sh(cmd: list[str], cwd: Path) -> str:
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return proc.stdout + proc.stderr


@pytest.mark.skipif(shutil.which("git") is None, reason="git is needed by DVC")
def test_dvc_sees_a_frame_edited_in_place(tmp_path):
    """The issue's case: an image replaced under dataset.root was 'up to date'. Now `dvc status`
    names the input, `dvc repro` re-runs download; a frame outside the selection re-runs only
    its manifest."""
    root = kitti_layout(tmp_path / "kitti")
    ws = tmp_path / "ws"
    for item in ["dvc.yaml", "conf", "stages", "drivesfm", ".dvcignore", "data/inputs/README.md"]:
        src, dst = REPO / item, ws / item
        dst.parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(src, dst)
    (ws / "params.yaml").write_text(compose_yaml(
        ["dataset=kitti_odometry", f"dataset.root={root}", "dataset.last=3", "segment=labels"],
        config_dir=ws / "conf"))
    dvc = [sys.executable, "-m", "dvc"]
    sh(["git", "init", "-q"], ws)
    sh(dvc + ["init", "-q"], ws)
    sh(dvc + ["repro", "download"], ws)
    assert "up to date" in sh(dvc + ["status", "download"], ws)
    frames = root / "sequences" / "06" / "image_0"
    shutil.copy(frames / "000007.png", frames / "000006.png")
    out = sh(dvc + ["repro", "download"], ws)
    assert "Running stage 'input@frames'" in out and "Running stage 'download'" not in out
    shutil.copy(frames / "000007.png", frames / "000001.png")
    status = sh(dvc + ["status"], ws)
    assert "input@frames" in status and str(frames) in status
    out = sh(dvc + ["repro", "download"], ws)
    assert "Running stage 'download'" in out
    seq = ws / "data" / "sequence" / "images"
    assert (seq / "000001.png").read_bytes() == (frames / "000007.png").read_bytes()
