"""The height-prior BA on the 411-frame synthetic route: stable under rounding-level changes of its input.

Issue 24: on an AVX-512 machine the moving variant of this route ended at 0.66 m against 0.12-0.14 m
for the others, from a mapped model no worse than theirs. Here the mapped model of every variant
is perturbed by 1e-6 relative (camera centres and points), refined again (featuremetric BA, then
the height prior: what ``refine_bundle`` runs) and evaluated (the headline Sim(3) ATE): the ATE
must move by less than 5 %, and every variant's ATE must lie within 1.5x of +temporal+semantic's.

About an hour on a 2-core machine (the route's mapping is most of it): marked slow, not in CI.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest

from drivesfm.config import compose_yaml
from tests.test_pipeline import make_workspace, sh

VARIANTS = ("temporal", "semantic", "moving")


def perturb(rec, eps: float, seed: int) -> None:
    """Every camera centre and point coordinate times (1 + u), u uniform in [-eps, eps]; rotations kept."""
    import pycolmap

    rng = np.random.default_rng(seed)
    for i in sorted(rec.reg_image_ids()):
        im = rec.images[i]
        R = im.cam_from_world().rotation.matrix()
        c = -R.T @ np.asarray(im.cam_from_world().translation)
        c = c * (1 + eps * rng.uniform(-1, 1, 3))
        rec.frame(im.frame_id).set_cam_from_world(im.camera_id, pycolmap.Rigid3d(pycolmap.Rotation3d(R), -R @ c))
    for p in sorted(rec.points3D):
        rec.points3D[p].xyz = np.asarray(rec.points3D[p].xyz) * (1 + eps * rng.uniform(-1, 1, 3))


@pytest.mark.slow
def test_411_frame_route_is_stable_under_a_1e6_perturbation(tmp_path, monkeypatch):
    from omegaconf import OmegaConf

    from drivesfm import artifacts, evaluation, refinement
    from drivesfm.io import read_label_image
    from drivesfm.poses import camera_poses
    from drivesfm.sequence import Sequence

    ws = make_workspace(tmp_path / "ws", {"num_frames": 411})
    (ws / "params.yaml").write_text(compose_yaml(["~variants.baseline"], config_dir=ws / "conf"))
    sh([sys.executable, "-m", "dvc", "repro", *(f"map@{v}" for v in VARIANTS)], ws)
    monkeypatch.chdir(ws)   # artifacts' paths are relative to the workspace
    params = OmegaConf.load(ws / "params.yaml")
    seq = Sequence.load(artifacts.SEQUENCE)
    images = {n: seq.image_path(n) for n in seq.names}

    def labels(name):
        return read_label_image(artifacts.LABELS / name)

    ate = {}
    for v in VARIANTS:
        for eps in (0.0, 1e-6):
            rec = artifacts.read_model(artifacts.mapped_dir(v))
            assert rec is not None and len(rec.reg_image_ids()) == 411, v
            if eps:
                perturb(rec, eps, seed=1)
            stats = refinement.refine_reconstruction(rec, images, params.refine, labels=labels, road_conf=params.road)
            assert stats["height_prior"]["applied"], (v, stats["height_prior"])
            res = evaluation.evaluate_trajectory(seq.names, seq.poses, camera_poses(rec),
                                                 {**params.evaluation, "alignment": "sim3"})
            ate[v, eps] = res["ate"]["rmse"]
    for v in VARIANTS:
        assert abs(ate[v, 1e-6] - ate[v, 0.0]) < 0.05 * ate[v, 0.0], (v, ate)
        assert ate[v, 0.0] <= 1.5 * ate["semantic", 0.0], (v, ate)
