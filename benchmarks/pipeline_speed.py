"""The whole ``+temporal+semantic`` pipeline, refinement included, stage by stage, on routes of several lengths.

Usage (from the repository root):

    .venv/bin/python benchmarks/pipeline_speed.py [--frames 100 200 411 1000] [--size 1408 376]
        [--segment labels|onnx] [--kitti 07:0-159] [--anchor] [--workdir DIR] [--keep]
        [--set KEY=VALUE ...] [--json FILE]

Each route is one workspace (a scratch folder with its own ``params.yaml``, composed from
``conf/`` like ``python -m drivesfm.params``) in which the DVC stages of the
``semantic`` variant run one after the other in a fresh subprocess, through the very
functions ``dvc repro`` runs (``stages/<stage>.py``'s ``main`` under
:func:`drivesfm.stage.run`, which validates the params and writes ``timings/``):
``download`` (data preparation, not counted), ``segment``, ``extract``,
``mask_keypoints``, ``pair``, ``match``, ``refine_keypoints``, ``map``, ``refine_bundle``
(these are the variant's time, :func:`drivesfm.variants.method_stages`, as in the
report), then ``road`` and ``evaluate`` (after the final model; printed apart).
Per stage: wall time, CPU time of the whole process tree (the stage's process, its
executor's worker processes, onnxruntime's and COLMAP's threads), the core utilisation
CPU / (cores x wall), seconds per frame and the load average. Per route: the total, the peak memory (max RSS of the largest process of the
route's process tree, from ``os.wait4`` as in ``benchmarks/chunked_mapping.py``) and the
ATE of the final model (``metrics/semantic.json``, :mod:`drivesfm.evaluation`: Sim(3), over the
registered frames), with the registered frames, so that a speed-up is never bought with
accuracy unseen. Over the synthetic routes it fits the growth exponent b of
total time ~ frames^b (least squares on log-log, wall and CPU).

Routes:

- ``--frames N ...``: the synthetic route (``conf/dataset/synthetic.yaml``, the generator
  extends it for more frames) rendered at ``--size`` (default 1408x376, KITTI-360's camera),
  segmented with its ground-truth labels (``--segment labels``, the synthetic default) or
  with the network of ``conf/segment/penet.yaml`` (``--segment onnx``);
- ``--kitti SEQ:FIRST-LAST``: KITTI odometry frames (``--frames`` with no length: KITTI only) from ``--kitti-root`` (default
  ``../shared/data/kitti_odometry``), ``conf/dataset/kitti_odometry.yaml`` (segmented with
  P-ENet, the dataset's preset).

``--set`` adds Hydra overrides to every route (e.g. ``segment.onnx.input_scale=0.75``,
``executor.workers=1``). ``--anchor`` also runs plain pycolmap on the same frames
(``benchmarks/colmap_anchor.py``'s defaults: its incremental and global mappers on one database)
in the route's process, timed the same way.
On a shared machine wall times are provisional: the CPU times and the load average are
printed beside them.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import print_machine  # noqa: E402

from drivesfm.timing import cpu_time_s as tree_cpu_s  # noqa: E402

VARIANT = "semantic"
KITTI_ROOT = REPO / ".." / "shared" / "data" / "kitti_odometry"
PENET = REPO / ".." / "shared" / "models" / "penet_cityscapes_plain_dynHW.onnx"
#: (stage module, counted in the variant's time); the order of dvc.yaml for one variant
STAGES = [("download", False), ("segment_model", False), ("segment", True), ("extract", True), ("mask_keypoints", True),
          ("pair", True), ("match", True), ("refine_keypoints", True), ("map", True),
          ("refine_bundle", True), ("road", False), ("evaluate", False)]
PER_VARIANT = {"pair", "match", "refine_keypoints", "map", "refine_bundle", "road", "evaluate"}


# --------------------------------------------------------------------------- one route, in its subprocess
def run_route(workspace: Path, anchor: bool) -> dict:
    """In the route's subprocess (cwd = workspace with params.yaml): every stage in order."""
    os.chdir(workspace)
    from drivesfm import stage as stage_runner

    rows = []
    for name, counted in STAGES:
        module = importlib.import_module(f"stages.{name}")
        argv = [VARIANT] if name in PER_VARIANT else []
        load = os.getloadavg()[0]
        t, cpu = time.perf_counter(), tree_cpu_s()
        stage_runner.run(module.main, name, argv=argv)
        rows.append({"stage": name, "counted": counted, "wall_s": time.perf_counter() - t,
                     "cpu_s": tree_cpu_s() - cpu, "load": load})
        print(f"    {name:<17} {rows[-1]['wall_s']:8.1f} s wall {rows[-1]['cpu_s']:8.1f} s CPU  "
              f"(load {load:.1f})", flush=True)
    metrics = json.loads(Path(f"metrics/{VARIANT}.json").read_text())
    result = {"stages": rows, "ate_rmse_m": metrics["ate_rmse_m"], "num_registered": metrics["num_registered"],
              "num_frames": metrics["num_frames"], "num_models": metrics["num_models"],
              "ate_rmse_m_before_ba": metrics["ate_rmse_m_before_ba"], "num_pairs": metrics["num_pairs"]}
    if anchor:
        sys.path.insert(0, str(REPO / "benchmarks"))
        from colmap_anchor import run_anchor

        from drivesfm.sequence import Sequence

        t, cpu = time.perf_counter(), tree_cpu_s()
        a = run_anchor(Sequence.load(Path("data/sequence")))
        result["anchor"] = {"wall_s": time.perf_counter() - t, "cpu_s": tree_cpu_s() - cpu, **a}
    return result


def measure(label: str, overrides: list[str], workdir: Path, anchor: bool, keep: bool) -> dict:
    """Compose the route's params.yaml, run it in a fresh subprocess; its rows, peak RSS, ATE."""
    from drivesfm.config import compose_yaml

    workspace = workdir / label
    if workspace.exists():
        shutil.rmtree(workspace)
    workspace.mkdir(parents=True)
    (workspace / "params.yaml").write_text(compose_yaml(overrides, config_dir=REPO / "conf"))
    out = workspace / "bench_result.json"
    print(f"{label}: {' '.join(overrides)} (load {fmt_load(os.getloadavg())})", flush=True)
    env = {**os.environ, "GLOG_minloglevel": "2", "DRIVESFM_PROGRESS": "0", "DRIVESFM_LOG": "WARNING",
           "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    t = time.perf_counter()
    proc = subprocess.Popen([sys.executable, __file__, "--run-route", str(workspace), "--out", str(out)]
                            + (["--anchor"] if anchor else []), env=env)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"error: route {label} failed (exit {os.waitstatus_to_exitcode(status)}); "
                         f"workspace {workspace}")
    result = json.loads(out.read_text())
    if not keep:
        shutil.rmtree(workspace)
    return {**result, "label": label, "overrides": overrides, "process_s": wall,
            "max_rss_mib": usage.ru_maxrss / 1024, "load_after": os.getloadavg()}


# --------------------------------------------------------------------------- routes
def synthetic_overrides(frames: int, size) -> list[str]:
    """Hydra overrides of the synthetic route with ``frames`` frames at ``size`` (W, H)."""
    return ["dataset=synthetic", f"dataset.num_frames={frames}", f"+dataset.width={size[0]}",
            f"+dataset.height={size[1]}"]


def kitti_overrides(spec: str, root: Path, model: Path) -> list[str]:
    """Hydra overrides of KITTI odometry ``SEQ:FIRST-LAST`` under ``root``, P-ENet from ``model``."""
    seq, _, span = spec.partition(":")
    first, _, last = span.partition("-")
    return ["dataset=kitti_odometry", f"dataset.root={root.resolve()}", f"dataset.sequence='{seq}'",
            f"dataset.first={int(first)}", f"dataset.last={int(last)}", f"segment.onnx.path={model.resolve()}"]


# --------------------------------------------------------------------------- printing
def fmt_load(load) -> str:
    return "/".join(f"{x:.1f}" for x in load)


def totals(r: dict) -> tuple[float, float]:
    counted = [s for s in r["stages"] if s["counted"]]
    return sum(s["wall_s"] for s in counted), sum(s["cpu_s"] for s in counted)


def growth_exponent(frames: list[int], seconds: list[float]) -> float | None:
    """b of seconds ~ a * frames^b, least squares on log-log (None with fewer than 2 lengths)."""
    if len(set(frames)) < 2:
        return None
    x = [math.log(f) for f in frames]
    y = [math.log(s) for s in seconds]
    mx, my = sum(x) / len(x), sum(y) / len(y)
    return sum((a - mx) * (b - my) for a, b in zip(x, y)) / sum((a - mx) ** 2 for a in x)


def print_route(r: dict) -> None:
    n = r["num_frames"]
    print(f"\n{r['label']}: {n} frames, registered {r['num_registered']}/{n} in {r['num_models']} model(s), "
          f"{r['num_pairs']} pairs; ATE {r['ate_rmse_m']:.4f} m (before BA {r['ate_rmse_m_before_ba']:.4f} m); "
          f"peak RSS {r['max_rss_mib']:.0f} MiB; subprocess {r['process_s']:.0f} s wall")
    cores = len(os.sched_getaffinity(0))
    print("| stage | wall (s) | CPU (s) | cores busy | wall per frame (s) | CPU per frame (s) | load |")
    print("|---|---|---|---|---|---|---|")
    for s in r["stages"]:
        name = s["stage"] if s["counted"] else f"({s['stage']})"
        busy = 100 * s["cpu_s"] / (cores * max(s["wall_s"], 1e-9))
        print(f"| {name} | {s['wall_s']:.1f} | {s['cpu_s']:.1f} | {busy:.0f} % | {s['wall_s'] / n:.3f} | "
              f"{s['cpu_s'] / n:.3f} | {s['load']:.1f} |")
    wall, cpu = totals(r)
    print(f"| **total** (segment .. refine_bundle) | **{wall:.1f}** | **{cpu:.1f}** | "
          f"**{100 * cpu / (cores * wall):.0f} %** | **{wall / n:.3f}** | **{cpu / n:.3f}** | |")
    if "anchor" in r:
        a = r["anchor"]
        steps = ", ".join(f"{k} {v:.1f} s" for k, v in a["times_s"].items())
        print(f"plain pycolmap incremental_mapping on the same frames: {a['wall_s']:.1f} s wall ({steps}), "
              f"{a['cpu_s']:.1f} s CPU, "
              f"ATE {a['ate_rmse_m']:.4f} m, registered {a['num_registered']}/{n} in {a['num_models']} model(s)")
        if "global" in a:
            g = a["global"]
            print(f"plain pycolmap global_mapping on the same database: map {g['times_s']['map']:.1f} s, "
                  f"ATE {g['ate_rmse_m']:.4f} m, registered {g['num_registered']}/{n} in {g['num_models']} model(s)"
                  + (f", error: {g['error']}" if g.get("error") else ""))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="*", default=[100], help="synthetic route lengths")
    parser.add_argument("--size", type=int, nargs=2, default=[1408, 376], metavar=("W", "H"))
    parser.add_argument("--segment", choices=["labels", "onnx"], default="labels",
                        help="synthetic routes: ground-truth labels or the P-ENet preset")
    parser.add_argument("--kitti", nargs="*", default=[], metavar="SEQ:FIRST-LAST", help="e.g. 07:0-159")
    parser.add_argument("--kitti-root", type=Path, default=KITTI_ROOT)
    parser.add_argument("--model", type=Path, default=PENET, help="segment.onnx.path for the onnx routes")
    parser.add_argument("--anchor", action="store_true", help="also plain pycolmap on the same frames")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="Hydra overrides, every route")
    parser.add_argument("--workdir", type=Path, help="where the workspaces go (default: a temporary folder)")
    parser.add_argument("--keep", action="store_true", help="keep the workspaces")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--run-route", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.run_route:
        result = run_route(args.run_route, args.anchor)
        args.out.write_text(json.dumps(result))
        return

    print_machine()
    print(f"load average {fmt_load(os.getloadavg())}; variant {VARIANT} (+temporal+semantic), refinement on")
    routes = []
    for n in args.frames:
        over = synthetic_overrides(n, args.size)
        if args.segment == "onnx":
            over += ["segment=penet", f"segment.onnx.path={args.model.resolve()}"]
        routes.append((f"synthetic{n}_{args.size[0]}x{args.size[1]}_{args.segment}", n, over))
    for spec in args.kitti:
        seq, _, span = spec.partition(":")
        first, _, last = span.partition("-")
        routes.append((f"kitti{seq}_{int(first)}-{int(last)}", None, kitti_overrides(spec, args.kitti_root, args.model)))
    tmp = None
    if args.workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="pipeline-speed-")
        args.workdir = Path(tmp.name)
    results = []
    try:
        for label, frames, over in routes:
            r = measure(label, over + list(args.set), args.workdir, args.anchor, args.keep)
            r["synthetic_frames"] = frames
            print_route(r)
            results.append(r)
    finally:
        if tmp is not None:
            tmp.cleanup()
    print("\n| route | frames | registered | ATE (m) | total wall (s) | total CPU (s) | wall/frame (s) | "
          "CPU/frame (s) | peak RSS (MiB) | load after |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        wall, cpu = totals(r)
        n = r["num_frames"]
        print(f"| {r['label']} | {n} | {r['num_registered']}/{n} | {r['ate_rmse_m']:.4f} | {wall:.0f} | {cpu:.0f} | "
              f"{wall / n:.2f} | {cpu / n:.2f} | {r['max_rss_mib']:.0f} | {fmt_load(r['load_after'])} |")
    syn = [r for r in results if r["synthetic_frames"]]
    frames = [r["num_frames"] for r in syn]
    for what, i in (("wall", 0), ("CPU", 1)):
        b = growth_exponent(frames, [totals(r)[i] for r in syn])
        print(f"growth exponent of the total {what} time over the synthetic routes {frames}: "
              + ("needs two route lengths" if b is None else f"{b:.2f}"))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
