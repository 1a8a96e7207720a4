"""Chunked mapping for long routes: overlapping chunks mapped independently, aligned, merged.

The sequential mapper's cost grows faster than the number of frames (every global
bundle adjustment is over the whole model so far), so a long route is split into
overlapping chunks of at most ``length`` frames (consecutive chunks share at least
``overlap`` frames, all chunks of about the same length, :func:`chunk_ranges`):

1. **Chunks**: each is mapped on its own by :class:`~drivesfm.mapping.sequential.SequentialMapper`
   from the route's COLMAP database restricted to the chunk's frames (only the matches
   between two frames of the chunk), by :func:`map_chunk`: a pure function of plain,
   picklable inputs (:class:`ChunkTask`: the frame range, the database path, the config)
   that writes its model to its own folder, so chunks can run in any order or process.
   Its largest model is kept; the frames it misses are reported.
2. **Alignment**: chunk models are taken in route order; each is mapped into the
   merged model so far by a robust Sim(3) (LO-RANSAC, ``pycolmap.estimate_sim3d_robust``)
   from the 3D points both observe at the same keypoints of their shared frames
   (``align: points``; the chunks share the database, so a shared frame's keypoints
   are the same in both), or from the shared frames' camera centres (``align: centres``).
3. **Merge**: frames already in the merged model keep its pose (the earlier chunk's);
   the others take the aligned chunk's. Each aligned 3D point is added with the part of
   its track the merged model does not observe yet; COLMAP's track completion and
   merging (``IncrementalMapper.iterative_global_refinement``: complete and merge tracks,
   global bundle adjustment, filtering) then joins the two chunks' points of one scene
   point through the route's correspondences and refines everything.

A chunk that cannot be aligned (too few inliers) starts a new merged model: the
result is a list of models, largest first, like the single mapper's. Statistics
record each chunk's range, registered and unregistered frames, and its alignment
(correspondences, inliers, residuals).
"""
from __future__ import annotations

import logging
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import choice, integer, number
from . import sequential
from .colmap import pipeline_options

log = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "length": 200,       # most frames per chunk; 0 = never chunk (one model over the route)
    "overlap": 30,       # least frames shared by consecutive chunks
    "align": "points",   # points: shared 3D points at shared keypoints; centres: shared camera centres
    "min_inliers": 30,   # Sim(3) inliers needed to merge a chunk (points: 3D points; centres: frames)
    # Sim(3) inlier threshold: points, relative to their median depth; centres, relative to the
    # median distance between consecutive frames
    "max_error": 0.05,
    # after the merge: junctions = bundle adjustment around each chunk junction only (the
    # chunks were adjusted on their own; memory bounded by the junction, not the route);
    # global = COLMAP's iterative global refinement of the whole merged model
    "refine": "junctions",
    "junction_frames": 60,  # frames adjusted around each junction (refine: junctions)
}
rules = {
    "length": integer(min=0),
    "overlap": integer(min=2),
    "align": choice("points", "centres"),
    "min_inliers": integer(min=3),
    "max_error": number(above=0),
    "refine": choice("junctions", "global"),
    "junction_frames": integer(min=2),
}


def check(conf, where: str = "mapper.chunks") -> None:
    """The relations between keys that their rules alone cannot check."""
    from ..config import ConfigError

    if conf.length and conf.overlap >= conf.length:
        raise ConfigError(f"{where}.overlap: {conf.overlap} must be below {where}.length = {conf.length}")
    if conf.align == "centres" and conf.min_inliers > conf.overlap:
        raise ConfigError(f"{where}.min_inliers: {conf.min_inliers} camera-centre inliers cannot come from "
                          f"{conf.overlap} shared frames ({where}.overlap)")


def uses_chunks(num_frames: int, conf) -> bool:
    """Is a route of ``num_frames`` mapped in chunks (longer than one chunk, chunking on)?"""
    return bool(conf.length) and num_frames > int(conf.length)


def chunk_ranges(num_frames: int, length: int, overlap: int) -> list[tuple[int, int]]:
    """``[start, stop)`` frame ranges: as few chunks of at most ``length`` frames as cover the
    route with at least ``overlap`` frames shared by neighbours, all of about the same length."""
    if num_frames <= length:
        return [(0, num_frames)]
    count = math.ceil((num_frames - overlap) / (length - overlap))
    size = math.ceil((num_frames + (count - 1) * overlap) / count)
    starts = np.round(np.linspace(0, num_frames - size, count)).astype(int)
    return [(int(s), int(s) + size) for s in starts]


@dataclass
class ChunkTask:
    """Everything one chunk's mapping needs, as plain data (picklable)."""

    index: int
    start: int
    stop: int
    database: str          # the route's COLMAP database (read only: each chunk maps from a copy)
    image_ids: list[int]   # the chunk's frames, in temporal order
    names: list[str]
    conf: dict             # the mapper config (drivesfm.mapping), merged
    seed: int
    out_dir: str           # where the chunk's model is written (created)
    stats: dict = field(default_factory=dict)


def map_chunk(task: ChunkTask) -> dict:
    """Map one chunk with the sequential mapper; returns plain data: its model folder (None if
    no model) and statistics. The model holds the route database's image ids."""
    import pycolmap
    from omegaconf import OmegaConf

    conf = OmegaConf.create(task.conf)
    pycolmap.set_random_seed(int(task.seed))
    # each chunk reads its own copy: COLMAP opens a database read-write and sets up its schema,
    # and two pool workers opening the route's one file at once failed ("database is locked")
    with tempfile.TemporaryDirectory(prefix="chunk-db-", dir=Path(task.database).parent) as tmp:
        private = Path(tmp) / Path(task.database).name
        shutil.copyfile(task.database, private)
        with pycolmap.Database.open(str(private)) as db:
            cache_opts = pycolmap.DatabaseCacheOptions()
            cache_opts.min_num_matches = int(conf.min_num_matches)
            cache_opts.image_names = set(task.names)
            cache = pycolmap.DatabaseCache.create(db, cache_opts)
    mapper = sequential.SequentialMapper(cache, task.image_ids, pipeline_options(conf, task.seed),
                                         conf.sequential, desc=f"map chunk {task.index}")
    models, extra = mapper.run()
    out = {"index": task.index, "range": [task.start, task.stop], "num_models": len(models),
           "model_sizes": [rec.num_reg_images() for rec in models], "model_dir": None,
           "registration_methods": extra["registration_methods"], "num_merged": extra["num_merged"],
           # initial pair of each model the chunk grew, as route frame indices
           "init_pairs": [[task.start + f for f in m["init_pair"]] for m in extra["models"]]}
    best = models[0] if models else None
    registered = set(best.reg_image_ids()) if best is not None else set()
    out["num_registered"] = len(registered)
    out["unregistered_frames"] = [task.start + i for i, iid in enumerate(task.image_ids)
                                  if iid not in registered]
    if best is not None:
        path = Path(task.out_dir)
        path.mkdir(parents=True, exist_ok=True)
        best.write_binary(str(path))
        out["model_dir"] = str(path)
    return out


# ---------------------------------------------------------------------------- alignment

def _observed_point_ids(rec, image_ids) -> dict[int, np.ndarray]:
    """Image id -> point3D id of each keypoint (-1 where none), for the registered ``image_ids``."""
    out = {}
    for iid in image_ids:
        img = rec.image(iid)
        ids = np.full(img.num_points2D(), -1, np.int64)
        idx = np.asarray(img.get_observation_point2D_idxs(), np.int64)
        if len(idx):
            ids[idx] = [img.points2D[int(i)].point3D_id for i in idx]
        out[iid] = ids
    return out


def shared_points(rec_a, rec_b, image_ids) -> tuple[np.ndarray, np.ndarray]:
    """(xyz in ``rec_a``, xyz in ``rec_b``) of the 3D point pairs observed at the same keypoint
    of one of the shared ``image_ids`` (each pair once)."""
    obs_a, obs_b = _observed_point_ids(rec_a, image_ids), _observed_point_ids(rec_b, image_ids)
    pairs = [np.stack([obs_a[i], obs_b[i]], axis=1) for i in image_ids]
    pairs = np.concatenate(pairs) if pairs else np.zeros((0, 2), np.int64)
    pairs = np.unique(pairs[(pairs >= 0).all(axis=1)], axis=0)
    xa = np.array([rec_a.point3D(int(i)).xyz for i in pairs[:, 0]]).reshape(-1, 3)
    xb = np.array([rec_b.point3D(int(i)).xyz for i in pairs[:, 1]]).reshape(-1, 3)
    return xa, xb


def _centres(rec, image_ids) -> np.ndarray:
    return np.array([rec.image(i).projection_center() for i in image_ids]).reshape(-1, 3)


def align(merged, rec, conf, seed: int, order: list[int]) -> tuple[Any, dict]:
    """Sim(3) ``merged_from_rec`` from the frames both register (None if it fails), and its stats."""
    import pycolmap

    reg = set(merged.reg_image_ids())
    shared = [i for i in order if i in reg and rec.exists_image(i) and rec.image(i).has_pose]
    stats: dict[str, Any] = {"shared_frames": len(shared), "method": conf.align}
    if len(shared) < 3:
        stats["failed"] = "fewer than 3 shared frames"
        return None, stats
    centres_a, centres_b = _centres(merged, shared), _centres(rec, shared)
    step = float(np.median(np.linalg.norm(np.diff(centres_a, axis=0), axis=1)))
    ransac = pycolmap.RANSACOptions()
    ransac.random_seed = int(seed)
    if conf.align == "points":
        src_tgt = shared_points(merged, rec, shared)[::-1]
        depth = np.median(np.linalg.norm(src_tgt[1][:, None, :] - centres_a[None], axis=2).min(axis=1)) \
            if len(src_tgt[1]) else 0.0
        ransac.max_error = float(conf.max_error) * float(depth)
    else:
        src_tgt = (centres_b, centres_a)
        ransac.max_error = float(conf.max_error) * step
    stats["correspondences"] = len(src_tgt[0])
    if len(src_tgt[0]) < max(3, int(conf.min_inliers)) or ransac.max_error <= 0:
        stats["failed"] = "too few correspondences"
        return None, stats
    estimate = pycolmap.estimate_sim3d_robust(src_tgt[0], src_tgt[1], ransac)
    if estimate is None:
        stats["failed"] = "no Sim(3)"
        return None, stats
    tgt_from_src = estimate["tgt_from_src"]
    inliers = np.asarray(estimate["inlier_mask"], bool)
    stats["num_inliers"] = int(estimate["num_inliers"])
    moved = np.asarray(tgt_from_src * src_tgt[0][inliers]).reshape(-1, 3)
    stats["inlier_rmse"] = float(np.sqrt(np.mean(np.sum((moved - src_tgt[1][inliers]) ** 2, axis=1))))
    # the shared frames' camera centres after the alignment, in frame steps of the merged model
    moved_centres = np.asarray(tgt_from_src * centres_b).reshape(-1, 3)
    stats["centre_rmse_steps"] = float(np.sqrt(np.mean(np.sum((moved_centres - centres_a) ** 2, axis=1)))
                                       / step) if step > 0 else None
    stats["scale"] = float(tgt_from_src.scale)
    if stats["num_inliers"] < int(conf.min_inliers):
        stats["failed"] = "too few inliers"
        return None, stats
    return tgt_from_src, stats


# ---------------------------------------------------------------------------- merging

def add_chunk(mapper, merged, rec) -> dict:
    """Add the (aligned) chunk ``rec`` to ``merged``, the mapper's current reconstruction.

    Frames ``merged`` registers keep their pose; the others take the chunk's. A point is
    added with the observations ``merged`` does not have yet (at least two), so that no
    keypoint observes two points; COLMAP's track merging joins it later with the merged
    model's point of the same keypoints."""
    import pycolmap

    obs = mapper.observation_manager
    added = 0
    registered = set(merged.reg_frame_ids())
    for frame_id in rec.reg_frame_ids():
        if frame_id in registered:
            continue
        merged.frame(frame_id).rig_from_world = rec.frame(frame_id).rig_from_world
        obs.register_frame(frame_id)
        added += 1
    taken = {iid: _observed_point_ids(merged, [iid])[iid] for iid in rec.reg_image_ids()}
    points = 0
    for point in rec.points3D.values():
        track = pycolmap.Track()
        for el in point.track.elements:
            if taken[el.image_id][el.point2D_idx] < 0:
                track.add_element(el.image_id, el.point2D_idx)
        if track.length() >= 2:
            obs.add_point3D(point.xyz, track)
            points += 1
    return {"added_frames": added, "added_points": points}


def map_chunks(_state, tasks: list[ChunkTask]) -> list[dict]:
    """:func:`map_chunk` of each task: an executor task (:meth:`drivesfm.executor.Executor.imap`)."""
    out = []
    for task in tasks:
        t = time.perf_counter()
        out.append({**map_chunk(task), "time_s": time.perf_counter() - t})
    return out


def reconstruct_chunked(db_path: Path, image_ids: list[int], names: list[str], conf, seed: int,
                        work_dir: Path, executor=None) -> tuple[list, dict]:
    """Map a route in chunks (``conf``: the mapper config, merged): models largest first, stats.

    The chunks are mapped as tasks of ``executor`` (a local pool: one chunk per worker process
    at a time, each on one COLMAP thread; default: one after the other in this process). Each
    chunk is a pure function of its task, so where it runs changes no byte of the result."""
    import pycolmap
    from omegaconf import OmegaConf

    from .. import executor as executors

    c = conf.chunks
    check(c)
    ranges = chunk_ranges(len(names), int(c.length), int(c.overlap))
    plain = OmegaConf.to_container(conf, resolve=True)
    tasks = [ChunkTask(k, s, e, str(db_path), image_ids[s:e], names[s:e], plain, int(seed),
                       str(Path(work_dir) / f"chunk_{k:03d}")) for k, (s, e) in enumerate(ranges)]
    results = []
    for task, res in zip(tasks, (executor or executors.in_process()).imap(
            map_chunks, tasks, desc="map chunks", unit="chunk")):
        log.info("chunk %d [%d, %d): %d frames registered in %.1f s", task.index, task.start, task.stop,
                 res["num_registered"], res.pop("time_s"))
        results.append(res)
    t = time.perf_counter()

    options = pipeline_options(conf, seed)
    with pycolmap.Database.open(db_path) as db:
        cache_opts = pycolmap.DatabaseCacheOptions()
        cache_opts.min_num_matches = int(conf.min_num_matches)
        cache = pycolmap.DatabaseCache.create(db, cache_opts)
    mapper = pycolmap.IncrementalMapper(cache)
    mapper_options = options.get_mapper()
    models: list = []
    for res in results:
        res["alignment"] = None
        if res["model_dir"] is None:
            continue
        rec = pycolmap.Reconstruction(res["model_dir"])
        transform = None
        if models:
            transform, res["alignment"] = align(models[-1], rec, c, seed, image_ids)
        if transform is None:
            models.append(pycolmap.Reconstruction())
        else:
            rec.transform(transform)
        merged = models[-1]
        mapper.begin_reconstruction(merged)
        res.update(add_chunk(mapper, merged, rec))
        mapper.end_reconstruction(False)
    log.info("chunks aligned and merged in %.1f s", time.perf_counter() - t)
    t = time.perf_counter()
    for merged in models:
        mapper.begin_reconstruction(merged)
        if c.refine == "global":
            mapper.iterative_global_refinement(
                options.ba_global_max_refinements, options.ba_global_max_refinement_change,
                mapper_options, options.get_global_bundle_adjustment(), options.get_triangulation(), False)
        else:
            refine_junctions(mapper, options, c, junction_frames(results, merged, image_ids))
        mapper.filter_frames(mapper_options)
        mapper.end_reconstruction(False)
    log.info("%s refinement of %d model(s) in %.1f s", c.refine, len(models), time.perf_counter() - t)
    models.sort(key=lambda r: (-r.num_reg_images(), -r.num_points3D()))
    registered = set().union(*(set(r.reg_image_ids()) for r in models)) if models else set()
    for res in results:
        res.pop("model_dir")
    stats = {"chunks": results, "num_chunks": len(results),
             "registration_methods": _sum_methods(results),
             "num_merged": sum(1 for r in results if r["alignment"] and "failed" not in r["alignment"]),
             "unregistered_frames": [i for i, iid in enumerate(image_ids) if iid not in registered]}
    return models, stats


def junction_frames(results: list[dict], merged, image_ids: list[int]) -> list[int]:
    """The image id at the middle of each overlap between consecutive chunks both in ``merged``."""
    reg = set(merged.reg_image_ids())
    out = []
    for prev, res in zip(results, results[1:]):
        if res["alignment"] is None or "failed" in res["alignment"]:
            continue
        start, stop = res["range"][0], prev["range"][1]
        middle = [iid for iid in image_ids[start:stop] if iid in reg]
        if middle:
            out.append(middle[len(middle) // 2])
    return out


def refine_junctions(mapper, options, conf, centres: list[int]) -> None:
    """Bundle adjustment of the ``conf.junction_frames`` frames most connected to each junction's
    middle frame (COLMAP's local refinement: adjust, merge and complete tracks, filter, repeat);
    the frames observing its points outside that set are held fixed, so every chunk keeps the
    gauge it was aligned to, and memory depends on the junction, not on the route. Then the
    tracks of the whole model are completed and merged through the route's correspondences
    (no adjustment) and the points filtered."""
    mapper_options = options.get_mapper()
    mapper_options.ba_local_num_images = int(conf.junction_frames)
    ba = options.get_local_bundle_adjustment()
    for image_id in centres:
        mapper.iterative_local_refinement(options.ba_local_max_refinements, options.ba_local_max_refinement_change,
                                          mapper_options, ba, options.get_triangulation(), image_id)
    # the chunks' points of one scene point outside the adjusted frames too (no adjustment)
    mapper.complete_and_merge_tracks(options.get_triangulation())
    mapper.filter_points(mapper_options)


def _sum_methods(results: list[dict]) -> dict:
    out: dict[str, int] = {}
    for r in results:
        for how, n in r["registration_methods"].items():
            out[how] = out.get(how, 0) + n
    return out
