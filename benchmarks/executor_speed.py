"""Where the per-frame and per-pair work runs: in the stage's process, a local pool, or Dask.

Usage (from the repository root):

    .venv/bin/python benchmarks/executor_speed.py [--frames 150] [--workers 2]
        [--segment-frames 40] [--segment-model PATH] [--sequence DIR] [--exhaustive]

Renders the default synthetic sequence (``--frames`` frames; or reads an already
rendered ``data/sequence`` given by ``--sequence``) and runs, on each executor,

- ``extract``: SIFT on every frame (``drivesfm.features.extract_images``);
- ``match``: the temporal window's pairs (K = 5; all pairs with ``--exhaustive``),
  mutual NN + RANSAC (``drivesfm.matching.match_pairs``);
- ``segment``: the ESPNetv2 ONNX network of ``conf/segment/espnetv2.yaml`` on the first
  ``--segment-frames`` frames, when that model is present;

with the executors

- ``in-process``: ``executor.workers=1``, the stage's own process, libraries with their
  configured threads (SIFT 2, onnxruntime 2);
- ``pool``: ``executor.workers=N``, a local process pool, 1 library thread per worker;
- ``dask``: ``executor=dask executor.n_workers=N``, a ``LocalCluster`` of N processes.

The pool or cluster is started once per executor and its start-up is timed apart
(each stage of the pipeline starts its own: add it once per stage). The outputs of
every executor are compared with the in-process ones (they must be identical). It
prints seconds per stage, per item and per task, the work the stage does itself
(reading inputs, writing the artifact) that no worker can take, and from the Dask
per-item cost a prediction for a cluster of M machines.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from machine import print_machine  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from drivesfm import artifacts, datasets, executor, features, matching, pairs, segmentation  # noqa: E402
from drivesfm.config import compose_yaml, to_dict  # noqa: E402
from drivesfm.io import ImageFile  # noqa: E402
from drivesfm.sequence import Sequence  # noqa: E402
from drivesfm.params import validate_params  # noqa: E402


def load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def executors(workers: int) -> dict[str, dict]:
    return {"in-process": {"workers": 1},
            f"pool of {workers}": {"workers": workers},
            f"dask LocalCluster of {workers}": {"backend": "dask", "n_workers": workers}}


def sequence_dir(args, params) -> Path:
    if args.sequence:
        return Path(args.sequence)
    out = Path(tempfile.mkdtemp(prefix="executor_speed_")) / "sequence"
    out.mkdir()
    t = time.perf_counter()
    datasets.materialize(params.dataset, out)
    print(f"rendered {args.frames} synthetic frames into {out} in {time.perf_counter() - t:.1f} s")
    return out


def same(a, b) -> bool:
    """Equal values, arrays equal in dtype, shape and every element (bitwise for floats)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    return type(a) is type(b) and a == b


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--segment-frames", type=int, default=40)
    parser.add_argument("--segment-model", default=None,
                        help="ONNX model (default: ../shared/models/espnetv2_s2.0_city1024x512w_1216x352.onnx)")
    parser.add_argument("--sequence", default=None, help="a rendered data/sequence folder to reuse")
    parser.add_argument("--exhaustive", action="store_true", help="match all pairs (baseline)")
    parser.add_argument("--machines", default="1,2,4,8,16", help="cluster sizes to predict")
    args = parser.parse_args()

    os.chdir(REPO)  # model paths in conf/ are relative to the repository root
    os.environ.setdefault("DRIVESFM_PROGRESS", "0")
    info = print_machine()
    print(f"os.cpu_count() {os.cpu_count()}, usable cores {executor.usable_cores()}, {load()}")
    params = validate_params(OmegaConf.create(compose_yaml([f"dataset.num_frames={args.frames}"])))
    seq = Sequence.load(sequence_dir(args, params), with_poses=False)
    names = seq.names
    pair_conf = {"method": "exhaustive"} if args.exhaustive else {"method": "window", "k": 5}
    pair_list = pairs.make_pairs(names, pair_conf)

    seg_conf = segmentation.load_conf(to_dict(OmegaConf.load(REPO / "conf/segment/espnetv2.yaml")))
    seg_dict = to_dict(seg_conf)
    # the preset names no file (ESPNetv2's publisher has no ONNX): the one beside the checkout by default
    model = Path(args.segment_model or REPO / ".." / "shared" / "models" /
                 "espnetv2_s2.0_city1024x512w_1216x352.onnx")
    seg_dict["onnx"] = {**seg_dict["onnx"], "path": str(model), "sha256": None}
    seg_names = names[:args.segment_frames] if model.is_file() else []
    if not seg_names:
        print(f"segment: skipped ({model} not found; --segment-model names one)")

    # the work the stage does itself, whatever the executor: read inputs, write the artifact
    images, read_s = timed(lambda: [ImageFile.read(seq.image_path(n)) for n in names])
    print(f"{len(names)} frames {seq.camera.width}x{seq.camera.height}, {len(pair_list)} pairs "
          f"({pair_conf['method']}); reading the image files: {read_s:.2f} s")

    sift = executor.Setup(features.worker_extractor, to_dict(features.load_conf(params.features)))
    matcher = executor.Setup(matching.worker_matcher, to_dict(params.matching), seq.camera.to_dict(),
                             int(params.seed))
    labeller = executor.Setup(segmentation.Labeller, seg_dict, "")
    reference: dict[str, list] = {}
    rows = []
    for label, conf in executors(args.workers).items():
        print(f"\n== {label} ({load()})")
        with executor.start(conf) as ex:
            _, start_s = timed(lambda: ex.open(["drivesfm.features", "drivesfm.matching",
                                                "drivesfm.segmentation"]))
            print(f"start-up: {start_s:.2f} s, parallelism {ex.parallelism}")
            feats, t_extract = timed(lambda: ex.map(features.extract_images, images, sift))
            tasks = [(a, feats[names.index(a)], b, feats[names.index(b)]) for a, b in pair_list]
            matches, t_match = timed(lambda: ex.map(matching.match_pairs, tasks, matcher))
            seg_images = images[:len(seg_names)]
            masks, t_segment = timed(lambda: ex.map(segmentation.label_frames, seg_images, labeller)
                                     if seg_names else [])
            chunks = {"extract": ex.chunk_size(len(images)), "match": ex.chunk_size(len(tasks)),
                      "segment": ex.chunk_size(len(seg_images))}
            parallelism = ex.parallelism
        outputs = {"extract": feats, "match": matches, "segment": masks}
        for stage, out in outputs.items():
            if label == "in-process":
                reference[stage] = out
            else:
                equal = same(out, reference[stage])
                print(f"{stage}: {'identical to' if equal else 'DIFFERS FROM'} in-process")
        for stage, t, n in (("extract", t_extract, len(images)), ("match", t_match, len(tasks)),
                            ("segment", t_segment, len(seg_names))):
            if not n:
                continue
            n_tasks = -(-n // chunks[stage])
            row = {"executor": label, "stage": stage, "items": n, "tasks": n_tasks, "wall_s": t,
                   "per_item_s": t / n, "per_task_s": t / n_tasks, "parallelism": parallelism,
                   "worker_s_per_item": t * parallelism / n, "start_s": start_s}
            rows.append(row)
            print(f"{stage}: {t:7.2f} s for {n} items in {n_tasks} tasks of {chunks[stage]}: "
                  f"{t / n * 1e3:7.1f} ms/item wall, {t / n_tasks:6.3f} s/task wall, "
                  f"{t * parallelism / n * 1e3:7.1f} worker-ms/item  ({load()})")

    # writing the artifacts (the stage's own work, after the results are gathered)
    with tempfile.TemporaryDirectory() as tmp:
        feats = dict(zip(names, reference["extract"]))
        _, write_f = timed(lambda: artifacts.write_features(Path(tmp) / "f.h5", feats))
        _, write_m = timed(lambda: artifacts.write_matches(Path(tmp) / "m.h5",
                                                           dict(zip(pair_list, reference["match"]))))
    serial = {"extract": read_s + write_f, "match": write_m, "segment": 0.0}
    print(f"\nthe stage's own work: read images {read_s:.2f} s + write features {write_f:.2f} s; "
          f"write matches {write_m:.2f} s")

    print("\nsummary (s):")
    print("| stage | " + " | ".join(executors(args.workers)) + " |")
    print("|---|" + "---|" * len(executors(args.workers)))
    for stage in ("extract", "match", "segment"):
        got = [r for r in rows if r["stage"] == stage]
        if got:
            print(f"| {stage} | " + " | ".join(f"{r['wall_s']:.2f}" for r in got) + " |")
    starts = {r["executor"]: r["start_s"] for r in rows}
    print("| start-up (per stage) | " + " | ".join(f"{s:.2f}" for s in starts.values()) + " |")

    # prediction: the Dask per-item cost on one worker (measured here, pessimistic on a shared
    # 2-core machine where the client and the workers compete) spread over M machines of
    # `cores` workers, plus what the stage does itself and the cluster's start-up
    cores = info.get("affinity") or os.cpu_count()
    dask_rows = [r for r in rows if r["executor"].startswith("dask")]
    print(f"\nprediction for M machines of {cores} cores each running {cores} dask workers "
          "(per-item worker time from the dask run above; + the stage's own work):")
    machines = [int(m) for m in args.machines.split(",")]
    print("| stage | items | worker-ms/item | " + " | ".join(f"M={m}" for m in machines) + " |")
    print("|---|---|---|" + "---|" * len(machines))
    for r in dask_rows:
        t1 = r["worker_s_per_item"]
        preds = [r["items"] * t1 / (m * cores) + serial[r["stage"]] for m in machines]
        print(f"| {r['stage']} | {r['items']} | {t1 * 1e3:.1f} | " +
              " | ".join(f"{p:.1f} s" for p in preds) + " |")
    print(f"\n{load()}")


if __name__ == "__main__":
    main()
