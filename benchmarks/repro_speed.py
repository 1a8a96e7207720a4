"""The whole ``dvc repro`` of one variant, DVC included, beside plain pycolmap in the same invocation.

Usage (from the repository root):

    .venv/bin/python benchmarks/repro_speed.py [--kitti 07:0-159 | --frames 411 [--size 1408 376] | --default]
        [--variant semantic | all] [--rev HEAD ...] [--anchors [incremental] [global] | --anchors none] [--set KEY=VALUE ...]
        [--workdir DIR] [--keep] [--json FILE]

``--default`` is ``make repro``'s run: the embedded default dataset and every variant, with no
override (``--variant`` and the dataset options are then ignored).

For each ``--rev`` (a commit of this repository; several compare code side by side, e.g.
``--rev 0dfec47 HEAD``) the benchmark clones the repository at that commit into a scratch
folder, links this checkout's ``.venv``, composes ``params.yaml`` with
``python -m drivesfm.params`` (the dataset, only ``--variant`` kept in ``variants``, the
``--set`` overrides), byte-compiles the code as ``make repro`` does (untimed) and times
``dvc repro`` as a user runs it: download to report, every
stage in its own process, DVC's hashing and ``dvc.lock`` writes included. Printed per
revision: the wall and CPU time of the whole ``dvc repro`` (``os.wait4`` on the DVC
process: every stage and pool worker it reaped), each stage's wall and CPU time and core
utilisation CPU / (cores x wall) from ``timings/<stage>.json``, the time outside the stages
(DVC, interpreter start-up, imports before a stage's clock starts), the variant's ATE and
registered frames (``metrics/<variant>.json``).

Then, in the same invocation and on the same frames (the first revision's
``data/sequence``), the anchors of ``benchmarks/colmap_anchor.py``: plain pycolmap's
incremental mapper at COLMAP's defaults (8192 features, ``first_octave`` -1) and its global
mapper at this pipeline's extraction (2048 features, ``first_octave`` 0, its fastest
setting), both with COLMAP's default thread count (all cores) as a user would run them, and
the ratios anchor time / pipeline time.
Run it on an otherwise idle machine: the load average is printed before and after each run.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("GLOG_minloglevel", "2")  # COLMAP's per-image log lines, before pycolmap loads
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

from machine import print_machine  # noqa: E402
from pipeline_speed import fmt_load, kitti_overrides, synthetic_overrides  # noqa: E402

KITTI_ROOT = REPO / ".." / "shared" / "data" / "kitti_odometry"
PENET = REPO / ".." / "shared" / "models" / "penet_cityscapes_plain_dynHW.onnx"
VARIANTS = ("baseline", "temporal", "semantic", "moving")


def dataset_overrides(args) -> list[str]:
    if args.default:
        return []
    if args.kitti:
        return kitti_overrides(args.kitti, args.kitti_root, args.model)
    return synthetic_overrides(args.frames, args.size)


def checkout(rev: str, workspace: Path) -> str:
    """A clone of this repository at ``rev`` in ``workspace``, with this checkout's .venv; its commit."""
    if workspace.exists():
        shutil.rmtree(workspace)
    subprocess.run(["git", "clone", "-q", "--no-checkout", str(REPO), str(workspace)], check=True)
    subprocess.run(["git", "-C", str(workspace), "checkout", "-q", rev], check=True)
    (workspace / ".venv").symlink_to(REPO / ".venv")
    return subprocess.run(["git", "-C", str(workspace), "rev-parse", "--short", "HEAD"], check=True,
                          capture_output=True, text=True).stdout.strip()


def repro(workspace: Path, overrides: list[str]) -> dict:
    """Compose params.yaml in ``workspace`` and time its ``dvc repro``; the per-stage timings."""
    venv_bin = REPO / ".venv" / "bin"
    env = {**os.environ, "PATH": f"{venv_bin}{os.pathsep}{os.environ.get('PATH', '')}",
           "GLOG_minloglevel": "2", "DRIVESFM_PROGRESS": "0"}
    subprocess.run([str(venv_bin / "python"), "-m", "drivesfm.params", *overrides], cwd=workspace, env=env,
                   check=True, stdout=subprocess.DEVNULL)
    # as `make repro` does before its `dvc repro`: where PYTHONDONTWRITEBYTECODE is set (this
    # machine), every stage process would otherwise compile the package again (0.15-0.2 s each)
    subprocess.run([str(venv_bin / "python"), "-m", "compileall", "-q", "drivesfm", "stages"], cwd=workspace,
                   env=env, check=True)
    load = os.getloadavg()[0]
    log = open(workspace / "repro.log", "w")
    started = time.time()
    t = time.perf_counter()
    proc = subprocess.Popen([str(venv_bin / "dvc"), "repro"], cwd=workspace, env=env, stdout=log,
                            stderr=subprocess.STDOUT)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    log.close()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"error: dvc repro failed in {workspace} (exit {os.waitstatus_to_exitcode(status)}); "
                         f"see {workspace / 'repro.log'}")
    stages = []
    fresh = [p for p in (workspace / "timings").glob("*.json") if p.stat().st_mtime >= started]
    for path in sorted(fresh, key=lambda p: p.stat().st_mtime):  # the stages this run ran, in order
        t_ = json.loads(path.read_text())
        stages.append({"stage": t_["stage"], "wall_s": t_["wall_time_s"], "cpu_s": t_.get("cpu_time_s")})
    return {"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime, "stages": stages, "load_before": load,
            "load_after": os.getloadavg()[0]}


def print_repro(label: str, r: dict, cores: int) -> None:
    m = r["metrics"]
    n = m["num_frames"]
    staged = sum(s["wall_s"] for s in r["stages"])
    print(f"\n{label}: dvc repro {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU "
          f"({r['wall_s'] / n:.3f} s wall per frame; load {r['load_before']:.1f} -> {r['load_after']:.1f}); "
          f"ATE {m['ate_rmse_m']:.4f} m, registered {m['num_registered']}/{n} in {m['num_models']} model(s)")
    print("| stage | wall (s) | CPU (s) | cores busy |")
    print("|---|---|---|---|")
    for s in r["stages"]:
        cpu = "" if s["cpu_s"] is None else f"{s['cpu_s']:.1f}"
        busy = "" if s["cpu_s"] is None else f"{100 * s['cpu_s'] / (cores * max(s['wall_s'], 1e-9)):.0f} %"
        print(f"| {s['stage']} | {s['wall_s']:.1f} | {cpu} | {busy} |")
    method = [s for s in r["stages"] if s["stage"] in r["method_stages"]]
    if method and all(s["cpu_s"] is not None for s in method):
        w, c = sum(s["wall_s"] for s in method), sum(s["cpu_s"] for s in method)
        print(f"| **the variant's stages** ({', '.join(s['stage'] for s in method)}) | **{w:.1f}** | **{c:.1f}** | "
              f"**{100 * c / (cores * w):.0f} %** |")
    print(f"| outside the stages (DVC, start-up, imports) | {r['wall_s'] - staged:.1f} | | |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    route = parser.add_mutually_exclusive_group()
    route.add_argument("--kitti", metavar="SEQ:FIRST-LAST", help="KITTI odometry frames, e.g. 07:0-159 (default)")
    route.add_argument("--frames", type=int, help="the synthetic route with this many frames")
    route.add_argument("--default", action="store_true", help="make repro's run: the default dataset, every variant")
    parser.add_argument("--size", type=int, nargs=2, default=[1408, 376], metavar=("W", "H"),
                        help="synthetic frame size (default 1408 376, KITTI-360's camera)")
    parser.add_argument("--kitti-root", type=Path, default=KITTI_ROOT)
    parser.add_argument("--model", type=Path, default=PENET, help="segment.onnx.path for KITTI")
    parser.add_argument("--variant", choices=(*VARIANTS, "all"), default="semantic",
                        help="the variant kept in params.yaml (all: every variant; its table shows the first)")
    parser.add_argument("--rev", nargs="+", default=["HEAD"], help="commits to time, one clone each")
    parser.add_argument("--anchors", nargs="*", choices=("incremental", "global", "none"), default=["incremental", "global"],
                        help="the plain pycolmap anchors (default, and --anchors alone: both; none: no anchor)")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="Hydra overrides")
    parser.add_argument("--workdir", type=Path, help="where the clones go (default: a temporary folder)")
    parser.add_argument("--keep", action="store_true", help="keep the clones")
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args()
    # --anchors with no name used to run none, silently: alone it means both, as by default
    args.anchors = [] if "none" in args.anchors else (args.anchors or ["incremental", "global"])
    if args.frames is None and args.kitti is None and not args.default:
        args.kitti = "07:0-159"
    if args.default:
        args.variant = "all"

    from drivesfm import variants as variant_lib
    from drivesfm.sequence import Sequence

    cores = len(os.sched_getaffinity(0))
    print_machine()
    removed = [] if args.variant == "all" else [f"~variants.{v}" for v in VARIANTS if v != args.variant]
    overrides = dataset_overrides(args) + removed + args.set
    route = ("the default dataset" if args.default else args.kitti
             or f"synthetic {args.frames} frames {args.size[0]}x{args.size[1]}")
    print(f"route: {route}; variant {args.variant}; overrides: {' '.join(overrides) or 'none'}; "
          f"load {fmt_load(os.getloadavg())}", flush=True)
    tmp = None
    if args.workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="repro-speed-")
        args.workdir = Path(tmp.name)
    results: dict = {"machine": None, "revisions": [], "anchors": {}}
    try:
        for i, rev in enumerate(args.rev):
            ws = args.workdir / f"rev{i}"
            commit = checkout(rev, ws)
            print(f"{rev} ({commit}): dvc repro in {ws} (load {fmt_load(os.getloadavg())})", flush=True)
            r = repro(ws, overrides)
            params = yaml.safe_load((ws / "params.yaml").read_text())
            shown = args.variant if args.variant != "all" else next(iter(params["variants"]))
            r["metrics"] = json.loads((ws / "metrics" / f"{shown}.json").read_text())
            r["all_metrics"] = {v: json.loads((ws / "metrics" / f"{v}.json").read_text()) for v in params["variants"]}
            r["method_stages"] = variant_lib.method_stages(shown, params["variants"][shown])
            r.update(rev=rev, commit=commit)
            print_repro(f"{rev} ({commit})", r, cores)
            if len(r["all_metrics"]) > 1:
                print("ATE per variant: " + ", ".join(f"{v} {m['ate_rmse_m']:.4f} m ({m['num_registered']}/"
                                                      f"{m['num_frames']})" for v, m in r["all_metrics"].items()))
            results["revisions"].append(r)
        sequence = Sequence.load(args.workdir / "rev0" / "data" / "sequence")
        from colmap_anchor import run_anchor

        settings = {"incremental": (8192, -1), "global": (2048, 0)}
        for mapper in args.anchors:
            features, octave = settings[mapper]
            print(f"\nplain pycolmap {mapper} ({features} features, first_octave {octave}, all cores; load "
                  f"{fmt_load(os.getloadavg())})", flush=True)
            t = time.perf_counter()
            a = run_anchor(sequence, max_features=features, first_octave=octave, num_threads=-1, mappers=(mapper,))
            a["wall_s"] = time.perf_counter() - t
            results["anchors"][mapper] = a
            print(f"  {a['wall_s']:.1f} s wall ({', '.join(f'{k} {v:.1f} s' for k, v in a['times_s'].items())}); "
                  f"ATE {a['ate_rmse_m']:.4f} m, registered {a['num_registered']}/{a['num_frames']} in "
                  f"{a['num_models']} model(s)", flush=True)
    finally:
        if tmp is not None and not args.keep:
            tmp.cleanup()
    print("\n| run | wall (s) | wall per frame (s) | ATE (m) | registered |"
          + "".join(f" {m} anchor / run |" for m in results["anchors"]))
    print("|---|---|---|---|---|" + "---|" * len(results["anchors"]))
    rows = [(f"dvc repro {r['rev']} ({r['commit']})", r["wall_s"], r["metrics"]) for r in results["revisions"]]
    rows += [(f"pycolmap {m}", a["wall_s"], a) for m, a in results["anchors"].items()]
    for label, wall, m in rows:
        ratios = "".join(f" {a['wall_s'] / wall:.2f} |" for a in results["anchors"].values())
        print(f"| {label} | {wall:.1f} | {wall / m['num_frames']:.3f} | {m['ate_rmse_m']:.4f} | "
              f"{m['num_registered']}/{m['num_frames']} |{ratios}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1, default=str))


if __name__ == "__main__":
    main()
