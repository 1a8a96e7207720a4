"""The same bytes whatever BLAS kernel the CPU selects, for the stages that can promise it.

OpenBLAS picks its kernel by CPU (Haswell on AVX2, SkylakeX on AVX-512 ...); float32 products
of unit descriptors round differently per kernel and used to flip nearest-neighbour and ratio
decisions, so ``matches/`` differed between machines. The matcher now multiplies the integer
descriptor values (exact in float32, :class:`drivesfm.matching.Descriptors`). Here the tiny
synthetic sequence runs from ``download`` to ``match`` under two forced kernels (both run on
any AVX2 CPU) and every output is compared byte for byte, through ``refine_keypoints`` (its
interpolation and block solves avoid BLAS and LAPACK) and ``map``. The 8-frame map is the same
under both kernels, but on the 150-frame default pycolmap's statically linked OpenBLAS does give
another Baseline model per kernel: that is why the package pins one (last test).
``refine_bundle`` onwards are not covered (docs/architecture.md, Determinism).
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from drivesfm.config import compose_yaml

REPO = Path(__file__).resolve().parents[1]
STAGES = [["download"], ["segment_model"], ["segment"], ["extract"], ["mask_keypoints"],
          ["pair", "baseline"], ["match", "baseline"], ["pair", "semantic"], ["match", "semantic"],
          ["refine_keypoints", "baseline"], ["refine_keypoints", "semantic"],
          ["map", "baseline"], ["map", "semantic"]]
OUTPUTS = ["data/sequence", "data/masks", "features/all", "features/static", "pairs/baseline",
           "matches/baseline", "pairs/semantic", "matches/semantic", "features/refined/baseline",
           "features/refined/semantic", "models/mapped/baseline", "models/mapped/semantic"]


def digest(folder: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in folder.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(folder)).encode() + path.read_bytes())
    return h.hexdigest()


def run_under(kernel: str, ws: Path, threads: int | None = None) -> dict[str, str]:
    ws.mkdir()
    for item in ("conf", "stages", "drivesfm"):
        shutil.copytree(REPO / item, ws / item, ignore=shutil.ignore_patterns("__pycache__"))
    (ws / "params.yaml").write_text(compose_yaml(
        ["dataset.num_frames=8", "+dataset.width=352", "+dataset.height=94", "executor.workers=1",
         "~variants.temporal", "~variants.moving"], config_dir=ws / "conf"))
    env = {**os.environ, "PYTHONPATH": str(ws), "DRIVESFM_PROGRESS": "0", "OPENBLAS_CORETYPE": kernel}
    if threads is not None:
        env.update(OPENBLAS_NUM_THREADS=str(threads), OMP_NUM_THREADS=str(threads))
    for stage in STAGES:
        proc = subprocess.run([sys.executable, "-m", f"stages.{stage[0]}", *stage[1:]], cwd=ws, env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
    return {out: digest(ws / out) for out in OUTPUTS}


@pytest.mark.skipif(os.uname().machine != "x86_64", reason="OpenBLAS kernel names are x86-64's")
def test_stages_up_to_mapping_give_the_same_bytes_under_two_blas_kernels_and_thread_counts(tmp_path):
    first = run_under("Haswell", tmp_path / "haswell")
    second = run_under("Sandybridge", tmp_path / "sandybridge", threads=1)
    assert first == second


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as f:
            return set(next((ln.split(":", 1)[1].split() for ln in f if ln.startswith("flags")), []))
    except OSError:
        return set()


@pytest.mark.skipif(not {"avx2", "fma"} <= _cpu_flags(), reason="the pin needs an AVX2/FMA x86-64 CPU")
def test_stages_run_with_the_pinned_kernel_unless_one_is_set():
    """Mapping (pycolmap's static OpenBLAS) and the bundle adjustments (numpy's) round per
    kernel, so a stage pins Haswell's, the one every AVX2 and AVX-512 CPU runs: numpy reports it."""
    probe = ("import stages, os, numpy.__config__ as c, threadpoolctl as t; "
             "print(os.environ['OPENBLAS_CORETYPE'], "
             "[i.get('architecture') for i in t.threadpool_info() if i.get('internal_api') == 'openblas'])")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "Haswell" and "Haswell" in out.stdout, out.stdout
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True,
                         env={**env, "OPENBLAS_CORETYPE": "Sandybridge"})
    assert out.stdout.split()[0] == "Sandybridge" and "Sandybridge" in out.stdout, out.stdout


@pytest.mark.skipif(not {"avx2", "fma"} <= _cpu_flags(), reason="the pin needs an AVX2/FMA x86-64 CPU")
def test_stages_run_numpy_without_its_avx512_loops_unless_the_user_chooses():
    """numpy's AVX-512 loops round ``einsum`` and reductions otherwise than its AVX2 ones: on an
    AVX-512 CPU the keypoint adjustment wrote other bytes than on an AVX2 one (and the default's
    +temporal mapped to another model). A stage runs numpy's AVX2 loops, which every AVX2 CPU has."""
    probe = ("import stages, os; from numpy._core._multiarray_umath import __cpu_features__ as f, "
             "__cpu_dispatch__ as d; print(os.environ.get('NPY_DISABLE_CPU_FEATURES', '').replace(' ', ','), "
             "[k for k in d if f.get(k) and k.startswith('AVX512')], f.get('AVX2'))")
    env = {k: v for k, v in os.environ.items() if k not in ("NPY_DISABLE_CPU_FEATURES", "NPY_ENABLE_CPU_FEATURES")}
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    disabled, dispatched, avx2 = out.stdout.split()
    assert "AVX512F" in disabled.split(",") and dispatched == "[]" and avx2 == "True", out.stdout
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True,
                         env={**env, "NPY_DISABLE_CPU_FEATURES": "AVX512_ICL"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "AVX512_ICL", out.stdout
