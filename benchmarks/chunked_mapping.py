"""Chunked mapping against the single-model mapper on long synthetic routes.

Usage (from the repository root):

    .venv/bin/python benchmarks/chunked_mapping.py --cache DIR [--frames 411 1000]
        [--modes single chunked] [--length 200] [--overlap 30] [--align points]
        [--refine junctions|global]

For each route length it prepares the mapper's inputs once and caches them in
``DIR/syn<frames>/`` (the synthetic route of the default dataset config extended to
``frames`` frames; the pipeline's ``+temporal+semantic`` inputs with the settings of
``params.yaml``: SIFT ``features``, the dataset's labels as masks (``segment``), the
adaptive ``temporal`` window, ``matching``; keypoint refinement (KA) is left out, as
with ``-S refine=off``, since it would be the same for both mappers). ``--inputs
PKL`` uses an input file prepared before (same format) instead.

Each mapping runs in its own subprocess: wall time of the mapping call, the
subprocess's peak memory and CPU time (max RSS, user + system time, from
``os.wait4``: the per-child form of ``getrusage(RUSAGE_CHILDREN)``), the mapping
call's wall and CPU time (``time.process_time``), registered frames, models, chunks and the ATE of
the largest model (``drivesfm.evaluation``, Sim(3)-aligned). The single mapper is
``mapper.chunks.length: 0``. Prints the machine and the load average beside each
run: on a shared machine wall times are provisional, CPU times less so (the mapper
runs on one thread, ``mapper.num_threads: 1``).
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from machine import print_machine  # noqa: E402

INPUTS = "mapper_inputs.pkl"


def prepare(frames: int, cache: Path, params) -> Path:
    """Materialise the route and compute the mapper's inputs (cached); the input file's path."""
    from omegaconf import OmegaConf

    from drivesfm import datasets, features, matching, pairs, segmentation
    from drivesfm.io import read_image
    from drivesfm.sequence import Sequence

    out = cache / f"syn{frames}"
    path = out / INPUTS
    if path.exists():
        return path
    seq_dir = out / "sequence"
    if not (seq_dir / "frames.txt").exists():
        t = time.perf_counter()
        conf = OmegaConf.to_container(params.dataset)
        if conf["name"] != "synthetic":
            raise SystemExit(f"error: params.yaml dataset.name: the benchmark needs the synthetic dataset, "
                             f"got {conf['name']!r}")
        datasets.materialize(OmegaConf.create({**conf, "num_frames": frames}), seq_dir)
        print(f"  rendered {frames} frames in {time.perf_counter() - t:.0f} s", flush=True)
    seq = Sequence.load(seq_dir)
    t = time.perf_counter()
    extractor = features.SiftExtractor(params.features)
    labeller, _ = segmentation.make_labeller(params.segment, seq)
    feats = {}
    for name in seq.names:
        mask = segmentation.frame_mask(labeller, name, segmentation.load_conf(params.segment))[1]
        feats[name] = features.drop_masked(extractor(read_image(seq.image_path(name))), mask)[0]
    print(f"  extracted and masked in {time.perf_counter() - t:.0f} s", flush=True)
    t = time.perf_counter()
    window = {"method": "window", "k": params.temporal.k, "max_k": params.temporal.max_k,
              "weak_fraction": params.temporal.weak_fraction}
    matcher = matching.PairMatcher(params.matching, seq.camera, seed=params.seed)

    def match(a, b):
        return matcher.match(a, feats[a], b, feats[b])

    results = {(a, b): match(a, b) for a, b in pairs.make_pairs(seq.names, window)}
    pairs.widen_window(seq.names, results, match, window)
    print(f"  matched {len(results)} pairs in {time.perf_counter() - t:.0f} s", flush=True)
    data = {"images_dir": str(seq.images_dir), "names": seq.names, "camera": seq.camera.to_dict(),
            "poses": seq.poses, "keypoints": {n: f["keypoints"] for n, f in feats.items()},
            "matches": {p: r["matches"] for p, r in results.items()}}
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        pickle.dump(data, f)
    os.replace(tmp, path)
    return path


def run_one(inputs: Path, conf: dict, seed: int, out: Path) -> None:
    """In the subprocess: map, evaluate, write the result as JSON."""
    import logging

    os.environ.setdefault("DRIVESFM_PROGRESS", "0")
    logging.basicConfig(level=logging.WARNING, format="    %(name)s: %(message)s")
    logging.getLogger("drivesfm.mapping.chunked").setLevel(logging.INFO)
    from drivesfm import evaluation, mapping
    from drivesfm.poses import camera_poses
    from drivesfm.sequence import Camera

    with open(inputs, "rb") as f:
        data = pickle.load(f)
    feats = {n: {"keypoints": k} for n, k in data["keypoints"].items()}
    matches = {p: {"matches": m} for p, m in data["matches"].items()}
    t, cpu = time.perf_counter(), time.process_time()
    rec, stats = mapping.reconstruct(Path(data["images_dir"]), data["names"], Camera.from_dict(data["camera"]),
                                     feats, matches, conf, seed=seed)
    wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    poses = camera_poses(rec) if rec is not None else {}
    result = evaluation.evaluate_trajectory(data["names"], data["poses"], poses)
    chunks = [{k: c[k] for k in ("range", "num_registered", "unregistered_frames", "alignment")}
              for c in stats.get("chunks", [])]
    out.write_text(json.dumps({
        "map_s": wall, "map_cpu_s": cpu, "ate_rmse_m": result["ate"]["rmse"], "num_registered": stats["num_registered"],
        "num_frames": len(data["names"]), "num_models": stats["num_models"], "model_sizes": stats["model_sizes"],
        "num_chunks": stats.get("num_chunks", 1), "chunks": chunks}))


def measure(inputs: Path, conf: dict, seed: int) -> dict:
    """One mapping in a fresh subprocess: its result, wall time and peak RSS."""
    with tempfile.TemporaryDirectory(prefix="chunked-bench-") as tmp:
        out, conf_path = Path(tmp) / "result.json", Path(tmp) / "conf.json"
        conf_path.write_text(json.dumps(conf))
        load = os.getloadavg()
        t = time.perf_counter()
        proc = subprocess.Popen([sys.executable, __file__, "--run-one", str(inputs), "--conf", str(conf_path),
                                 "--seed", str(seed), "--out", str(out)],
                                env={**os.environ, "GLOG_minloglevel": "2"})
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t
        if os.waitstatus_to_exitcode(status) != 0:
            raise SystemExit(f"error: mapping subprocess failed (exit {os.waitstatus_to_exitcode(status)})")
        result = json.loads(out.read_text())
    return {**result, "process_s": wall, "process_cpu_s": usage.ru_utime + usage.ru_stime,
            "max_rss_mib": usage.ru_maxrss / 1024, "load_before": load,
            "load_after": os.getloadavg()}


def fmt_load(load) -> str:
    return "/".join(f"{x:.1f}" for x in load)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cache", type=Path, help="folder for the prepared routes (required unless --inputs)")
    parser.add_argument("--frames", type=int, nargs="+", default=[411, 1000])
    parser.add_argument("--inputs", type=Path, nargs="+", help="prepared input files, instead of --frames")
    parser.add_argument("--modes", nargs="+", default=["single", "chunked"], choices=["single", "chunked"])
    parser.add_argument("--length", type=int, help="mapper.chunks.length (default: params.yaml)")
    parser.add_argument("--overlap", type=int, help="mapper.chunks.overlap (default: params.yaml)")
    parser.add_argument("--align", choices=["points", "centres"], help="mapper.chunks.align")
    parser.add_argument("--refine", choices=["junctions", "global"], help="mapper.chunks.refine")
    parser.add_argument("--json", type=Path, help="also write the results here")
    parser.add_argument("--run-one", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--conf", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.run_one:
        run_one(args.run_one, json.loads(args.conf.read_text()), args.seed, args.out)
        return

    from omegaconf import OmegaConf

    from drivesfm.config import to_dict
    from drivesfm.params import load_params, validate_params

    params = validate_params(load_params(REPO / "params.yaml"))
    print_machine()
    if args.inputs:
        inputs = args.inputs
    elif args.cache is None:
        parser.error("--cache is required to prepare routes (or give --inputs)")
    else:
        inputs = []
        for frames in args.frames:
            print(f"preparing {frames} frames (load {fmt_load(os.getloadavg())})", flush=True)
            inputs.append(prepare(frames, args.cache, params))
    mapper = to_dict(params.mapper)
    for key in ("length", "overlap", "align", "refine"):
        if getattr(args, key) is not None:
            mapper["chunks"][key] = getattr(args, key)
    rows = []
    for path in inputs:
        for mode in args.modes:
            conf = json.loads(json.dumps(mapper))
            if mode == "single":
                conf["chunks"]["length"] = 0
            r = measure(path, conf, int(params.seed))
            r.update({"inputs": str(path), "mode": mode, "chunks_conf": conf["chunks"]})
            rows.append(r)
            print(f"{r['num_frames']} frames, {mode}: map {r['map_s']:.0f} s wall, {r['map_cpu_s']:.0f} s CPU "
                  f"(process {r['process_s']:.0f} s wall, {r['process_cpu_s']:.0f} s CPU), "
                  f"peak RSS {r['max_rss_mib']:.0f} MiB, registered {r['num_registered']}/{r['num_frames']} "
                  f"in {r['num_models']} model(s) {r['model_sizes'][:5]}, chunks {r['num_chunks']}, "
                  f"ATE {r['ate_rmse_m']:.4f} m; load {fmt_load(r['load_before'])} -> "
                  f"{fmt_load(r['load_after'])}", flush=True)
            for c in r["chunks"]:
                a = c["alignment"] or {}
                print(f"    chunk {c['range']}: registered {c['num_registered']}, unregistered "
                      f"{len(c['unregistered_frames'])}; alignment: " +
                      (", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in a.items())
                       or "-"), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
