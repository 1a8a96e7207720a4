"""Sequence-aware incremental mapping: a video is mapped in its temporal order.

COLMAP's incremental pipeline treats the frames as an unordered collection: it
seeds a model from the pair with most correspondences anywhere in the route and
registers whichever image sees most of the model next, so a long route grows
from its middle outwards, the first frames are added last, and a weak link
(fast motion, a car filling the view, a turn) ends one model and starts
another. Here the frames' order is used instead, on pycolmap's
``IncrementalMapper`` (the same registration, triangulation and bundle
adjustment as COLMAP):

1. **Initial pair** in the first ``init_window`` frames of the model: the widest
   pair (``init_min_gap`` to ``init_max_gap`` frames apart) that passes COLMAP's
   two-view checks, trying the triangulation-angle thresholds
   ``init_min_tri_angles`` in turn (a forward-moving camera rarely gives 4 degrees
   between near frames). Pairs closer than ``init_min_gap`` are tried only when no
   wider one passes: between near frames of a forward-moving camera, a large
   two-view angle is more often a wrong relative pose that fits the matches within
   RANSAC's threshold (road plane and distant facades, near cars masked) than true
   parallax, and a model seeded from it stays stretched where it began.
2. **Frames in order**: those between the initial pair, then forward to the
   route's end, then backward to its start. A frame is registered by PnP
   against the model; if that fails, by PnP with the ``relaxed`` thresholds;
   then by structure-less resectioning from its 2D-2D correspondences with the
   registered frames. A frame that still fails is skipped and retried after each
   later registration (its neighbours on both sides then see its points).
   ``max_skipped`` consecutive failures end the model; the next one starts after
   the last registered frame.
3. **Bundle adjustment**: local BA after every frame (``ba_local_num_images``,
   mapper config), global BA every ``global_ba_every`` frames (0: COLMAP's
   growth-ratio rule), and once at the end of each model.
4. **Merging**: consecutive models are merged when the verified matches between
   their frames give enough 3D-3D correspondences: a robust Sim(3) (LO-RANSAC)
   maps the later model into the earlier one, its frames and points are added,
   and the merged model is bundle-adjusted.

The result is a list of models, largest first, with per-frame registration
statistics.
"""
from __future__ import annotations

import itertools
import logging
from typing import Any

import numpy as np

from ..config import ConfigError, integer, list_of, merge, number
from ..progress import progress

log = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "init_window": 10,          # frames at the start of a model searched for its initial pair
    "init_max_gap": 10,         # initial pair at most this many frames apart (matches limit it too)
    "init_min_gap": 3,          # ... and at least this many, unless no wider pair passes
    "init_min_tri_angles": [4.0, 3.0, 2.0, 1.5, 1.0],  # degrees, tried in turn
    # inlier counts tried in turn for the initial pair, after mapper.init_min_num_inliers
    # (small or low-texture frames: no pair of the window reaches the mapper's count)
    "init_relaxed_min_num_inliers": [50],
    "relaxed": {                # second PnP attempt for a frame that fails the mapper's thresholds
        "abs_pose_min_num_inliers": 15,
        "abs_pose_max_error": 16.0,
        "abs_pose_min_inlier_ratio": 0.1,
    },
    "structure_less": True,     # third attempt: resectioning from 2D-2D correspondences
    "max_skipped": 8,           # consecutive unregistrable frames that end a model
    # A new pose must continue the motion of its registered neighbours: its step from the
    # nearest one at most `max_step_ratio` x their recent step (plus half the route's median
    # step, for a car that stands still) and its rotation at most `max_rotation_deg` per frame.
    "max_step_ratio": 3.0,
    "max_rotation_deg": 15.0,
    "global_ba_every": 0,       # frames between global BAs; 0 = COLMAP's growth-ratio rule
    "merge": True,              # merge consecutive models through their shared matches
    "merge_min_points": 30,     # 3D-3D correspondences needed for a merge
    "merge_max_error": 0.05,    # Sim(3) inlier threshold, relative to the median point depth
}


rules = {
    "init_window": integer(min=2),
    "init_max_gap": integer(min=1),
    "init_min_gap": integer(min=1),
    "init_min_tri_angles": list_of(number(above=0), min_len=1),
    "init_relaxed_min_num_inliers": list_of(integer(min=8)),
    "relaxed": {"abs_pose_min_num_inliers": integer(min=4), "abs_pose_max_error": number(above=0),
                "abs_pose_min_inlier_ratio": number(min=0, max=1)},
    "max_skipped": integer(min=1),
    "max_step_ratio": number(above=0),
    "max_rotation_deg": number(above=0),
    "global_ba_every": integer(min=0),
    "merge_min_points": integer(min=3),
    "merge_max_error": number(above=0),
}


def load_conf(conf=None):
    return merge(default_conf, conf, where="mapper.sequential", rules=rules)


class SequentialMapper:
    """Registers the frames of one sequence in temporal order on a pycolmap IncrementalMapper.

    ``database_cache`` is a ``pycolmap.DatabaseCache`` of the sequence; ``image_ids`` its
    image ids in temporal order; ``options`` a ``pycolmap.IncrementalPipelineOptions``
    (the mapper's thresholds, BA and triangulation settings).
    """

    def __init__(self, database_cache, image_ids: list[int], options, conf=None,
                 desc: str = "map (sequential)"):
        import pycolmap

        self.conf = load_conf(conf)
        self.cache = database_cache
        self.order = list(image_ids)
        self.index = {iid: i for i, iid in enumerate(self.order)}
        self.options = options
        self.mapper_options = options.get_mapper()
        self.triangulation = options.get_triangulation()
        self.local_ba = options.get_local_bundle_adjustment()
        self.global_ba = options.get_global_bundle_adjustment()
        self.relaxed = options.get_mapper()
        for key, value in self.conf.relaxed.items():
            if not hasattr(self.relaxed, key):
                raise ConfigError(f"mapper.sequential.relaxed.{key}: not an IncrementalMapperOptions field")
            setattr(self.relaxed, key, type(getattr(self.relaxed, key))(value))
        self.mapper = pycolmap.IncrementalMapper(database_cache)
        graph = database_cache.correspondence_graph
        # frames with no verified match at all (no keypoints: black, a tunnel, a dropped frame):
        # COLMAP's calls on them fail (unordered_map::at), and nothing could register them anyway
        self.matchable = np.array([graph.exists_image(iid) and graph.num_correspondences_for_image(iid) > 0
                                   for iid in self.order], bool)
        self.registered = np.zeros(len(self.order), bool)
        self.how = {}  # frame index -> registration method
        self._route_steps: list[float] = []  # recent inter-frame steps, for the continuity check
        self.stats: dict[str, Any] = {"models": []}
        self.desc = desc

    # ------------------------------------------------------------------ one model
    def _initial_pair(self, start: int):
        """(i, j, cam2_from_cam1, angle) of the widest acceptable pair near ``start``, or None."""
        c = self.conf
        opts = self.options.get_mapper()
        counts = [opts.init_min_num_inliers] + [int(m) for m in c.init_relaxed_min_num_inliers
                                                if int(m) < opts.init_min_num_inliers]
        min_gaps = sorted({min(int(c.init_min_gap), int(c.init_max_gap)), 1}, reverse=True)
        for min_gap, min_inliers, angle in itertools.product(min_gaps, counts, c.init_min_tri_angles):
            opts.init_min_num_inliers = int(min_inliers)
            opts.init_min_tri_angle = float(angle)
            for i, j in self._initial_candidates(start, min_gap):
                pose = self.mapper.estimate_initial_two_view_geometry(opts, self.order[i], self.order[j])
                if pose is not None:
                    if min_inliers != counts[0] or min_gap != min_gaps[0]:
                        log.info("initial pair %d-%d with inlier count %d, gap %d", i, j, min_inliers, j - i)
                    return i, j, pose, float(angle)
        return None

    def _initial_candidates(self, start: int, min_gap: int):
        """Unregistered pairs (i, j) in search order: i from ``start`` on, j from the widest gap down."""
        c, n = self.conf, len(self.order)
        for i in range(start, min(start + int(c.init_window), n - 1)):
            if self.registered[i] or not self.matchable[i]:
                continue
            for j in range(min(i + int(c.init_max_gap), n - 1), i + min_gap - 1, -1):
                if not self.registered[j] and self.matchable[j]:
                    yield i, j

    def _register(self, rec, f: int) -> str | None:
        """Register frame ``f`` (PnP, relaxed PnP, structure-less); the method used or None.

        A pose that breaks the motion continuity of its neighbours is undone and the next
        method tried.
        """
        if not self.matchable[f]:
            return None
        iid = self.order[f]
        attempts = [("pnp", lambda: self.mapper.register_next_image(self.mapper_options, iid)),
                    ("relaxed", lambda: self.mapper.register_next_image(self.relaxed, iid))]
        if self.conf.structure_less:
            attempts.append(("structure_less",
                             lambda: self.mapper.register_next_structure_less_image(self.mapper_options, iid)))
        for how, attempt in attempts:
            if not attempt():
                continue
            if self._continues_motion(rec, f):
                return how
            self.stats["rejected_poses"] = self.stats.get("rejected_poses", 0) + 1
            self.mapper.observation_manager.deregister_frame(rec.image(iid).frame_id)
        return None

    def _centre(self, rec, f: int) -> np.ndarray:
        return rec.image(self.order[f]).projection_center()

    def _continues_motion(self, rec, f: int) -> bool:
        """Is frame ``f``'s new pose a plausible continuation of its registered neighbours?"""
        near = [g for g in range(f - 6, f + 7)
                if g != f and 0 <= g < len(self.order) and self.matchable[g] and rec.image(self.order[g]).has_pose]
        if not near:
            return True
        p = min(near, key=lambda g: abs(g - f))
        steps = [np.linalg.norm(self._centre(rec, a) - self._centre(rec, b))
                 for a, b in zip(near, near[1:]) if b - a == 1]
        gap = abs(f - p)
        step = np.linalg.norm(self._centre(rec, f) - self._centre(rec, p))
        if not steps:
            self._route_steps.append(step / gap)
            return True
        slack = 0.5 * float(np.median(self._route_steps)) if self._route_steps else 0.0
        rotation = rec.image(self.order[f]).cam_from_world().rotation.angle_to(
            rec.image(self.order[p]).cam_from_world().rotation)
        ok = (step <= gap * (float(self.conf.max_step_ratio) * float(np.median(steps)) + slack)
              and np.degrees(rotation) <= gap * float(self.conf.max_rotation_deg))
        if ok:
            self._route_steps.append(step / gap)
        return ok

    def _after_registration(self, f: int, how: str) -> None:
        iid = self.order[f]
        self.registered[f] = True
        self._current.add(f)
        self.how[f] = how
        self.mapper.triangulate_image(self.triangulation, iid)
        self.mapper.iterative_local_refinement(
            self.options.ba_local_max_refinements, self.options.ba_local_max_refinement_change,
            self.mapper_options, self.local_ba, self.triangulation, iid)

    def _global_refinement(self, rec) -> None:
        # No re-normalisation: the model keeps the scale of its initial pair, so that the
        # continuity check's step lengths stay comparable along the route.
        self.mapper.iterative_global_refinement(
            self.options.ba_global_max_refinements, self.options.ba_global_max_refinement_change,
            self.mapper_options, self.global_ba, self.triangulation, False)
        self.mapper.filter_frames(self.mapper_options)
        for f in list(self._current):  # frames the filter dropped are free again
            if not rec.image(self.order[f]).has_pose:
                self.registered[f] = False
                self._current.discard(f)

    def _due_global(self, rec, last: tuple[int, int]) -> bool:
        every = int(self.conf.global_ba_every)
        frames, points = rec.num_reg_frames(), rec.num_points3D()
        if every:
            return frames >= last[0] + every
        return (frames >= self.options.ba_global_frames_ratio * last[0]
                or points >= self.options.ba_global_points_ratio * last[1])

    def map_model(self, start: int, bar=None):
        """Grow one model from the first acceptable pair at or after ``start``; None if none."""
        import pycolmap

        n = len(self.order)
        rec = pycolmap.Reconstruction()
        self.mapper.begin_reconstruction(rec)
        self._route_steps = []
        self._current: set[int] = set()
        init = self._initial_pair(start)
        if init is None:
            self.mapper.end_reconstruction(True)
            return None, start + int(self.conf.init_window)
        i, j, pose, angle = init
        self.mapper.register_initial_image_pair(self.mapper_options, self.order[i], self.order[j], pose)
        tri = self.options.get_triangulation()
        tri.min_angle = angle
        for f in (i, j):
            self.mapper.triangulate_image(tri, self.order[f])
        self.mapper.adjust_global_bundle(self.mapper_options, self.global_ba)
        rec.normalize()
        self.mapper.filter_points(self.mapper_options)
        self.mapper.filter_frames(self.mapper_options)
        for f in (i, j):
            self.registered[f] = True
            self._current.add(f)
            self.how[f] = "init"
        model = {"init_pair": [i, j], "init_min_tri_angle": angle}
        queue = list(range(i + 1, j)) + list(range(j + 1, n))
        backward = list(range(i - 1, start - 1, -1))
        pending: list[int] = []
        skipped = 0
        last_global = (rec.num_reg_frames(), rec.num_points3D())
        while queue or backward:
            forward = bool(queue) and skipped < int(self.conf.max_skipped)
            if not forward and not backward:
                break
            f = queue.pop(0) if forward else backward.pop(0)
            if self.registered[f]:
                continue
            how = self._register(rec, f)
            if how is None:
                pending.append(f)
                if forward and f > j:
                    skipped += 1
                elif not forward:
                    break  # backward growth stops at the first gap
                continue
            skipped = 0 if forward else skipped
            self._after_registration(f, how)
            if bar is not None:
                bar.update(1)
            for p in list(pending):  # skipped frames now have registered neighbours on both sides
                retry = self._register(rec, p)
                if retry is not None:
                    pending.remove(p)
                    self._after_registration(p, retry)
                    if bar is not None:
                        bar.update(1)
            if self._due_global(rec, last_global):
                self._global_refinement(rec)
                last_global = (rec.num_reg_frames(), rec.num_points3D())
        self._global_refinement(rec)
        self.mapper.end_reconstruction(False)
        frames = sorted(self.index[iid] for iid in rec.reg_image_ids())
        self.registered[:] = False
        for m in self.stats["models"]:
            self.registered[m["frames"]] = True
        self.registered[frames] = True
        model["frames"] = frames
        self.stats["models"].append(model)
        end = frames[-1] + 1 if frames else start + 1
        return rec, end

    # ------------------------------------------------------------------ merging
    def _shared_points(self, rec_a, rec_b) -> tuple[np.ndarray, np.ndarray]:
        """3D-3D correspondences of two models through the verified matches between their frames."""
        graph = self.cache.correspondence_graph
        reg_a, reg_b = set(rec_a.reg_image_ids()), set(rec_b.reg_image_ids())
        pairs: dict[tuple[int, int], None] = {}
        for a in reg_a:
            img_a = rec_a.image(a)
            for b in reg_b:
                if not graph.num_matches_between_images(a, b):
                    continue
                img_b = rec_b.image(b)
                for p, q in np.asarray(graph.extract_matches_between_images(a, b)).reshape(-1, 2):
                    pa, pb = img_a.points2D[int(p)], img_b.points2D[int(q)]
                    if pa.has_point3D() and pb.has_point3D():
                        pairs[(pa.point3D_id, pb.point3D_id)] = None
        if not pairs:
            return np.zeros((0, 3)), np.zeros((0, 3))
        ids = np.array(list(pairs))
        xa = np.array([rec_a.point3D(int(i)).xyz for i in ids[:, 0]])
        xb = np.array([rec_b.point3D(int(i)).xyz for i in ids[:, 1]])
        return xa, xb

    def merge(self, rec_a, rec_b) -> bool:
        """Merge ``rec_b`` into ``rec_a`` (in place) if their shared points give a Sim(3)."""
        import pycolmap

        xa, xb = self._shared_points(rec_a, rec_b)
        if len(xa) < int(self.conf.merge_min_points):
            return False
        centres = np.array([rec_a.image(i).projection_center() for i in rec_a.reg_image_ids()])
        depth = np.median(np.linalg.norm(xa[:, None, :] - centres[None, :, :], axis=2).min(axis=1))
        ransac = pycolmap.RANSACOptions()
        ransac.max_error = float(self.conf.merge_max_error) * float(depth)
        ransac.random_seed = int(self.options.random_seed)
        estimate = pycolmap.estimate_sim3d_robust(xb, xa, ransac)
        if estimate is None or int(estimate["num_inliers"]) < int(self.conf.merge_min_points):
            return False
        rec_b.transform(estimate["tgt_from_src"])
        # rec_a holds its registered frames only (end_reconstruction tears the others down):
        # beginning a reconstruction on it loads the route's other frames back from the cache.
        self.mapper.begin_reconstruction(rec_a)
        obs = self.mapper.observation_manager
        for frame_id in rec_b.reg_frame_ids():
            rec_a.frame(frame_id).rig_from_world = rec_b.frame(frame_id).rig_from_world
            obs.register_frame(frame_id)
        for point in rec_b.points3D.values():
            track = pycolmap.Track()
            for el in point.track.elements:
                track.add_element(el.image_id, el.point2D_idx)
            obs.add_point3D(point.xyz, track)
        self._current = set()
        self._global_refinement(rec_a)
        self.mapper.end_reconstruction(False)
        return True

    # ------------------------------------------------------------------ whole sequence
    def run(self) -> tuple[list, dict]:
        """Map the whole sequence: models largest first, and statistics (JSON-ready)."""
        n = len(self.order)
        models, start = [], 0
        with progress(None, total=n, desc=self.desc, unit="frame") as bar:
            while start < n - 1:
                rec, start = self.map_model(start, bar)
                if rec is not None and rec.num_reg_images() > 0:
                    models.append(rec)
        merged = 0
        if self.conf.merge:
            out = models[:1]
            for rec in models[1:]:
                if self.merge(out[-1], rec):
                    merged += 1
                else:
                    out.append(rec)
            models = out
        models.sort(key=lambda r: (-r.num_reg_images(), -r.num_points3D()))
        methods = {}
        for f, how in self.how.items():
            methods[how] = methods.get(how, 0) + 1
        self.stats.update({
            "num_merged": merged,
            "unmatchable_frames": [int(f) for f in np.nonzero(~self.matchable)[0]],
            "registration_methods": methods,
            "unregistered_frames": [int(f) for f in np.nonzero(~self.registered)[0]],
        })
        return models, self.stats
