"""Time and peak memory of featuremetric refinement on real KITTI frames, against mapping.

Usage (from the repository root):

    .venv/bin/python benchmarks/refinement_speed.py [--sequence data/sequence] [--frames 51] [--k 5]
        [--preset conf/refine/default.yaml] [--set KA.bound=2.0 ...] [--cache /tmp/refbench]
        [--skip-ba-only] [--no-tracemalloc]

Pipeline (the project's own library code): SIFT (drivesfm.features, 2048 features,
first_octave 0) on KITTI odometry 06 image_0 frames 000000.. (or on any sequence in
the project's layout, e.g. the synthetic default in data/sequence), +-k window pairs
(drivesfm.pairs), mutual-NN + calibrated RANSAC (drivesfm.matching), incremental
mapping with fixed intrinsics (drivesfm.mapping). Then

1. baseline mapping on the SIFT keypoints (timed: the reference for "refinement
   takes no longer than mapping");
2. dense features + keypoint adjustment, mapping again on the refined keypoints;
3. featuremetric bundle adjustment of that reconstruction;
4. (unless --skip-ba-only) BA of the baseline reconstruction.

Reports wall time and tracemalloc peak (numpy allocations are traced) per step, the
process peak RSS, KA displacement, BA reprojection error before/after, and the
Sim(3)-aligned ATE against KITTI ground truth for each reconstruction.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import sys
import tempfile
import time
import tracemalloc
from contextlib import contextmanager
from pathlib import Path


os.environ.setdefault("GLOG_minloglevel", "2")   # quiet pycolmap (set before it is imported)
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from omegaconf import OmegaConf  # noqa: E402

from machine import describe  # noqa: E402

from drivesfm import datasets, refinement  # noqa: E402
from drivesfm.config import to_dict  # noqa: E402
from drivesfm.refinement import dense as dense_mod  # noqa: E402
from drivesfm.refinement.bundle_adjustment import observation_keypoints  # noqa: E402
from drivesfm.io import read_image  # noqa: E402
from drivesfm.sequence import Sequence  # noqa: E402

KITTI = REPO / ".." / "shared" / "data" / "kitti_odometry"


class Timer:
    def __init__(self, trace: bool):
        self.trace = trace
        self.results: dict[str, dict] = {}

    @contextmanager
    def step(self, name: str):
        if self.trace:
            tracemalloc.start()
        t0 = time.perf_counter()
        try:
            yield
        finally:
            dt = time.perf_counter() - t0
            peak = None
            if self.trace:
                _, peak = tracemalloc.get_traced_memory()
                tracemalloc.stop()
            self.results[name] = {"time_s": dt, "peak_mb": None if peak is None else peak / 2**20}
            print(f"  {name:<28s} {dt:8.2f} s" + ("" if peak is None else f"   peak {peak / 2**20:8.1f} MB"),
                  flush=True)


def ate(rec, seq: Sequence) -> dict:
    from drivesfm.evaluation import evaluate_trajectory
    from drivesfm.poses import camera_poses

    if rec is None:
        return {"num_registered": 0, "ate_rmse_m": float("nan")}
    r = evaluate_trajectory(seq.names, seq.poses, camera_poses(rec))
    return {"num_registered": r["num_registered"], "ate_rmse_m": r["ate"]["rmse"]}


def front_end(seq: Sequence, k, cache: Path | None):
    """SIFT + window matching (cached on disk if asked)."""
    from drivesfm.features import SiftExtractor
    from drivesfm.matching import PairMatcher
    from drivesfm.pairs import window_pairs

    if cache and (cache / "frontend.pkl").is_file():
        with open(cache / "frontend.pkl", "rb") as f:
            d = pickle.load(f)
        if d["names"] == seq.names and d["k"] == k:
            print("  front end: cached", flush=True)
            return d["features"], d["matches"], d["times"]
    t0 = time.perf_counter()
    sift = SiftExtractor({"max_num_features": 2048, "first_octave": 0})
    features = {n: sift(read_image(seq.image_path(n))) for n in seq.names}
    t1 = time.perf_counter()
    matcher = PairMatcher({}, seq.camera, seed=0)
    matches = {}
    for a, b in window_pairs(seq.names, k):
        matches[(a, b)] = matcher.match(a, features[a], b, features[b])
    t2 = time.perf_counter()
    times = {"sift_s": t1 - t0, "matching_s": t2 - t1}
    if cache:
        cache.mkdir(parents=True, exist_ok=True)
        with open(cache / "frontend.pkl", "wb") as f:
            pickle.dump({"names": seq.names, "k": k, "features": features, "matches": matches,
                         "times": times}, f)
    return features, matches, times


def load_sequence(args) -> tuple[Sequence, str]:
    """The sequence to benchmark on, read through the project's dataset layout."""
    if args.sequence:
        return Sequence.load(args.sequence), str(args.sequence)
    if not (KITTI / "sequences" / "06" / "image_0").is_dir():
        sys.exit(f"error: {KITTI}: KITTI odometry 06 not found; pass --sequence DIR")
    out = Path(tempfile.mkdtemp(prefix="refbench-"))
    datasets.materialize(OmegaConf.create({"name": "kitti_odometry", "root": str(KITTI),
                                           "last": args.frames - 1}), out)
    return Sequence.load(out), "KITTI odometry 06"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequence", default=None,
                    help="a materialised sequence (e.g. data/sequence after `dvc repro`: the synthetic "
                         "default); default: KITTI odometry 06 frames 0..frames-1 from ../shared")
    ap.add_argument("--frames", type=int, default=51)
    ap.add_argument("--k", type=int, default=5)
    ap.add_argument("--preset", default=str(REPO / "conf" / "refine" / "default.yaml"))
    ap.add_argument("--set", nargs="*", default=[], help="dotlist overrides, e.g. KA.bound=2.0")
    ap.add_argument("--cache", default=None, help="folder to cache SIFT + matches between runs")
    ap.add_argument("--skip-ba-only", action="store_true")
    ap.add_argument("--no-tracemalloc", action="store_true")
    ap.add_argument("--json", default=None, help="write the results here")
    args = ap.parse_args()

    from drivesfm.mapping import reconstruct

    seq, label = load_sequence(args)
    names = seq.names
    conf = OmegaConf.merge(OmegaConf.load(args.preset), OmegaConf.from_dotlist(args.set))
    conf = refinement.load_conf(conf)
    info = describe()
    print("machine:", json.dumps(info))
    print(f"{label}: {len(names)} frames, +-{args.k} window; refine preset {args.preset} {args.set}")
    timer = Timer(not args.no_tracemalloc)
    cache = Path(args.cache) if args.cache else None
    features, matches, fe_times = front_end(seq, args.k, cache)
    print(f"  SIFT {fe_times['sift_s']:.1f} s, matching {fe_times['matching_s']:.1f} s "
          f"({len(matches)} pairs, {sum(len(m['matches']) for m in matches.values())} verified matches)")
    images = {n: read_image(seq.image_path(n)) for n in names}
    kps = {n: features[n]["keypoints"] for n in names}
    mt = {p: m["matches"] for p, m in matches.items()}
    sc = {p: m["scores"] for p, m in matches.items()}
    res: dict = {"machine": info, "frames": len(names), "k": args.k, "front_end": fe_times,
                 "conf": to_dict(conf)}

    with timer.step("mapping (baseline)"):
        rec0, mstats0 = reconstruct(seq.images_dir, names, seq.camera, features, matches, seed=0)
    res["baseline"] = {**ate(rec0, seq),
                       "reprojection_error_px": mstats0.get("mean_reprojection_error_px"),
                       "num_points3D": mstats0.get("num_points3D")}

    keep = refinement.matched_keypoints(mt)
    with timer.step("dense features (KA)"):
        fp = dense_mod.extract_features(images, kps, conf.dense_features, keep=keep, progress_desc=None)
    with timer.step("keypoint adjustment"):
        kps_ref, ka_stats = refinement.keypoint_adjustment.keypoint_adjustment(kps, mt, fp, conf.KA, scores=sc)
    res["KA"] = {**ka_stats, "features_mb": fp.nbytes / 2**20, "num_patches": len(fp)}
    del fp
    feats_ref = {n: {**features[n], "keypoints": kps_ref[n]} for n in names}
    with timer.step("mapping (after KA)"):
        rec1, mstats1 = reconstruct(seq.images_dir, names, seq.camera, feats_ref, matches, seed=0)
    res["after_KA"] = {**ate(rec1, seq),
                       "reprojection_error_px": mstats1.get("mean_reprojection_error_px"),
                       "num_points3D": mstats1.get("num_points3D")}

    def run_ba(rec, label):
        keepb = refinement.observation_mask(rec)
        kpsb = observation_keypoints(rec)
        with timer.step(f"dense features (BA{label})"):
            fpb = dense_mod.extract_features(images, kpsb, conf.dense_features, keep=keepb,
                                             progress_desc=None)
        with timer.step(f"bundle adjustment{label}"):
            st = refinement.bundle_adjustment.bundle_adjustment(rec, fpb, conf.BA)
        return {**st, "features_mb": fpb.nbytes / 2**20, **ate(rec, seq)}

    if rec1 is not None:
        res["KA_BA"] = run_ba(rec1, "")
    if rec0 is not None and not args.skip_ba_only:
        res["BA_only"] = run_ba(rec0, " only")
    res["steps"] = timer.results
    res["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    st = timer.results
    refine_total = st["dense features (KA)"]["time_s"] + st["keypoint adjustment"]["time_s"]
    if "bundle adjustment" in st:
        refine_total += st["dense features (BA)"]["time_s"] + st["bundle adjustment"]["time_s"]
    res["refinement_total_s"] = refine_total
    res["refinement_total_reusing_patches_s"] = refine_total - st.get(
        "dense features (BA)", {"time_s": 0.0})["time_s"]
    res["mapping_s"] = st["mapping (baseline)"]["time_s"]

    print("\nresults")
    print(f"  mapping (baseline) {res['mapping_s']:.2f} s; refinement (dense+KA+dense+BA) "
          f"{refine_total:.2f} s -> ratio {refine_total / res['mapping_s']:.2f} "
          f"({res['refinement_total_reusing_patches_s']:.2f} s if BA reuses the KA patches)")
    ka = res["KA"]
    print(f"  KA: {ka['num_tracks']} tracks, {ka['num_keypoints']} keypoints, {ka['num_edges']} edges, "
          f"mean displacement {ka['mean_displacement_px']:.3f} px (median "
          f"{ka['median_displacement_px']:.3f}), at bound {100 * ka['fraction_at_bound']:.2f} %, "
          f"patches {ka['features_mb']:.1f} MB")
    for key in ("baseline", "after_KA"):
        r = res[key]
        print(f"  {key:<9s}: registered {r['num_registered']}/{len(names)}, points {r['num_points3D']}, "
              f"reproj {r['reprojection_error_px']:.3f} px, ATE {r['ate_rmse_m']:.4f} m")
    for key in ("KA_BA", "BA_only"):
        if key in res:
            r = res[key]
            print(f"  {key:<9s}: reproj {r['reprojection_error_before_px']:.3f} -> "
                  f"{r['reprojection_error_after_px']:.3f} px (median "
                  f"{r['median_reprojection_error_before_px']:.3f} -> "
                  f"{r['median_reprojection_error_after_px']:.3f}), {r['iterations']} it, "
                  f"ATE {r['ate_rmse_m']:.4f} m, patches {r['features_mb']:.1f} MB")
    print(f"  process peak RSS {res['peak_rss_mb']:.0f} MB")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
