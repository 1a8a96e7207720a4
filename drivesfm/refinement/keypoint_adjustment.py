"""Featuremetric keypoint adjustment (KA) on tentative tracks, before mapping.

Tentative tracks are the connected components of the graph whose nodes are
(image, keypoint) and whose edges are the verified matches. A component with two
keypoints in one image is split: its edges are merged again greedily, strongest
match first, skipping any merge that would put two keypoints of one image in one
track (edges left out are dropped). Tracks longer than ``max_kps_per_problem`` are
cut into pieces of consecutive images.

Per track, the keypoint with the highest connectivity (number of matches; ties:
summed match score, then lowest image/keypoint) is held fixed and the others move
by at most ``bound`` pixels per coordinate to minimise

    sum_edges w_ij * rho(|f_i(x_i) - f_j(x_j)|^2)

(``featuremetric``), or ``sum_i rho(|f_i(x_i) - f_root(x_root)|^2)``
(``topological_reference``), with ``f`` the interpolated dense features and
``rho`` the robust loss, plus a weak prior ``0.5 * prior_weight * sum(w) * |x - x0|^2``
per keypoint (``sum(w)``: the summed weights of its residuals) that keeps keypoints
from sliding along directions the features do not constrain (edges, blob interiors);
``prior_weight: 0`` is Pixel-Perfect SfM's cost. All tracks are solved together by a batched
Levenberg-Marquardt: residuals and Jacobians are computed for every edge at once;
each track is an independent dense block of the normal equations, solved in
batches of equal size; damping, step acceptance and convergence are per track.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..config import boolean, choice, integer, merge, number
from ..io import InputError
from .dense import FeaturePatches
from .levenberg import update_damping
from .losses import check_loss, loss_rules, make_loss

log = logging.getLogger(__name__)

default_conf: dict[str, Any] = {
    "apply": True,
    "strategy": "featuremetric",        # featuremetric | topological_reference
    "bound": 4.0,                       # max displacement per coordinate (pixels)
    "loss": {"name": "cauchy", "params": [0.25]},
    "weight_by": "score",               # score (match confidence) | sim (feature similarity) | none
    "max_iterations": 100,
    "function_tolerance": 0.0,          # Ceres semantics: |dcost| / cost
    "parameter_tolerance": 1.0e-5,      # Ceres semantics: |dx| <= tol * (|x| + tol), per track
    "split_in_subproblems": True,
    "max_kps_per_problem": 50,          # longer tracks are cut into pieces of consecutive images
    "min_track_length": 2,
    "prior_weight": 0.01,               # pull to the initial keypoint, per match (0: as pixsfm)
}

rules = {
    "strategy": choice("featuremetric", "topological_reference"),
    "bound": number(above=0),
    "loss": loss_rules,
    "weight_by": choice("score", "sim", "none"),
    "max_iterations": integer(min=0),
    "function_tolerance": number(min=0),
    "parameter_tolerance": number(min=0),
    "split_in_subproblems": boolean(),
    "max_kps_per_problem": integer(min=2),
    "min_track_length": integer(min=2),
    "prior_weight": number(min=0),
}


def load_conf(conf: Mapping[str, Any] | None = None, where: str = "refine.KA") -> Any:
    c = merge(default_conf, conf, where=where, rules=rules)
    check_loss(c.loss, f"{where}.loss")
    return c


# --------------------------------------------------------------------------------------
# Tracks
# --------------------------------------------------------------------------------------

@dataclass
class Tracks:
    """Tentative tracks over (image, keypoint) nodes; at most one keypoint per image per track."""

    names: list[str]          # image names, sorted
    node_image: np.ndarray    # (K,) int64 index into names
    node_kp: np.ndarray       # (K,) int64 keypoint index in its image
    node_track: np.ndarray    # (K,) int64 track id in 0..T-1
    edges: np.ndarray         # (E, 2) int64 node indices, both ends in one track
    edge_score: np.ndarray    # (E,) float64 match score
    fixed: np.ndarray         # (T,) int64 node held fixed in each track
    num_split: int = 0        # components that had two keypoints in one image
    num_dropped_edges: int = 0

    @property
    def num_tracks(self) -> int:
        return int(len(self.fixed))

    @property
    def lengths(self) -> np.ndarray:
        return np.bincount(self.node_track, minlength=self.num_tracks)

    def track_nodes(self, t: int) -> np.ndarray:
        return np.flatnonzero(self.node_track == t)


def _components(n: int, edges: np.ndarray) -> np.ndarray:
    if n == 0:
        return np.zeros(0, np.int64)
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    g = sp.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr()
    _, lab = connected_components(g, directed=False)
    return lab.astype(np.int64)


def _relabel(labels: np.ndarray) -> np.ndarray:
    """Labels 0..T-1 ordered by the smallest node of each label (deterministic)."""
    _, first = np.unique(labels, return_index=True)
    order = np.argsort(first, kind="stable")
    uniq = np.unique(labels)[order]
    lut = np.empty(uniq.max() + 1 if len(uniq) else 0, np.int64)
    lut[uniq] = np.arange(len(uniq))
    return lut[labels]


def _has_conflict(labels: np.ndarray, node_image: np.ndarray) -> np.ndarray:
    """Boolean per label: two nodes of one image."""
    nl = labels.max() + 1 if len(labels) else 0
    order = np.lexsort((node_image, labels))
    l_s, i_s = labels[order], node_image[order]
    dup = (l_s[1:] == l_s[:-1]) & (i_s[1:] == i_s[:-1])
    bad = np.zeros(nl, bool)
    bad[l_s[1:][dup]] = True
    return bad


def _greedy_split(nodes: np.ndarray, edges: np.ndarray, weights: np.ndarray,
                  node_image: np.ndarray) -> np.ndarray:
    """Union-find over ``edges`` (strongest first) refusing merges that repeat an image.

    Returns a label per node of ``nodes`` (global node ids) - only used on the few
    components with a conflict, so the Python loop is over a small set of edges.
    """
    local = {int(v): i for i, v in enumerate(nodes)}
    parent = list(range(len(nodes)))
    images = [{int(node_image[v])} for v in nodes]

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    order = np.lexsort((np.arange(len(edges)), -weights))
    for e in order:
        a, b = find(local[int(edges[e, 0])]), find(local[int(edges[e, 1])])
        if a == b or images[a] & images[b]:
            continue
        if len(images[a]) < len(images[b]):
            a, b = b, a
        parent[b] = a
        images[a] |= images[b]
        images[b] = set()
    return np.array([find(i) for i in range(len(nodes))], np.int64)


def _match_edges(matches, scores, num_keypoints, img_id):
    """Per match: source and destination node keys (image << 32 | keypoint) and its score."""
    src, dst, wts = [], [], []
    for key in sorted(matches):
        a, b = key
        m = np.asarray(matches[key]).reshape(-1, 2).astype(np.int64)
        if a == b or len(m) == 0:
            continue
        if num_keypoints is not None:
            for col, n in ((0, a), (1, b)):
                if n not in num_keypoints:
                    raise InputError(f"refinement: matches name image {n!r} without keypoints")
                if m[:, col].min() < 0 or m[:, col].max() >= num_keypoints[n]:
                    raise InputError(f"refinement: matches {key} index keypoints outside "
                                     f"0..{num_keypoints[n] - 1} of {n!r}")
        s = (np.ones(len(m)) if scores is None or key not in scores
             else np.asarray(scores[key], np.float64).reshape(-1))
        if len(s) != len(m):
            raise InputError(f"refinement: {len(s)} scores for {len(m)} matches of {key}")
        src.append(img_id[a] * (1 << 32) + m[:, 0])
        dst.append(img_id[b] * (1 << 32) + m[:, 1])
        wts.append(s)
    return src, dst, wts


def build_tracks(matches: Mapping[tuple[str, str], np.ndarray],
                 scores: Mapping[tuple[str, str], np.ndarray] | None = None,
                 num_keypoints: Mapping[str, int] | None = None,
                 max_kps_per_problem: int | None = 50,
                 min_track_length: int = 2) -> Tracks:
    """Tentative tracks from verified matches (see the module docstring)."""
    names = set()
    for a, b in matches:
        names.update((a, b))
    if num_keypoints is not None:
        names.update(num_keypoints)
    names = sorted(names)
    src, dst, wts = _match_edges(matches, scores, num_keypoints, {n: i for i, n in enumerate(names)})
    empty = Tracks(names, *(np.zeros(0, np.int64) for _ in range(3)), np.zeros((0, 2), np.int64),
                   np.zeros(0), np.zeros(0, np.int64))
    if not src:
        return empty
    src, dst, wts = np.concatenate(src), np.concatenate(dst), np.concatenate(wts)
    keys, inv = np.unique(np.concatenate([src, dst]), return_inverse=True)
    node_image = keys >> 32
    node_kp = keys & ((1 << 32) - 1)
    e = inv.reshape(2, -1).T
    e = np.sort(e, axis=1)
    # undirected duplicates (a,b) and (b,a), or a pair listed twice: keep the best score
    order = np.lexsort((-wts, e[:, 1], e[:, 0]))
    e, wts = e[order], wts[order]
    first = np.ones(len(e), bool)
    first[1:] = np.any(e[1:] != e[:-1], axis=1)
    e, wts = e[first], wts[first]
    n = len(keys)

    labels, num_split = _split_conflicts(_components(n, e), e, wts, node_image)
    if max_kps_per_problem and len(labels):
        labels = _cut_long(labels, node_image, max_kps_per_problem)
    # keep only edges inside one label, then re-derive connected pieces
    keep = labels[e[:, 0]] == labels[e[:, 1]]
    dropped = int((~keep).sum())
    e, wts = e[keep], wts[keep]
    labels = _components(n, e)
    size = np.bincount(labels)
    in_track = size[labels] >= max(2, min_track_length)
    # compact nodes
    nodes = np.flatnonzero(in_track)
    remap = np.full(n, -1, np.int64)
    remap[nodes] = np.arange(len(nodes))
    ekeep = in_track[e[:, 0]]
    e, wts = remap[e[ekeep]], wts[ekeep]
    node_image, node_kp = node_image[nodes], node_kp[nodes]
    if len(nodes) == 0:
        return Tracks(names, node_image, node_kp, np.zeros(0, np.int64), e, wts,
                      np.zeros(0, np.int64), num_split, dropped)
    node_track = _relabel(labels[nodes])
    return Tracks(names, node_image, node_kp, node_track, e, wts, _fixed_nodes(node_track, e, wts),
                  num_split, dropped)


def _split_conflicts(labels: np.ndarray, e: np.ndarray, wts: np.ndarray,
                     node_image: np.ndarray) -> tuple[np.ndarray, int]:
    """Components with two keypoints of one image re-split greedily; (labels, how many split)."""
    bad = _has_conflict(labels, node_image)
    num_split = int(bad.sum())
    if num_split:
        base = labels.max() + 1
        bad_nodes = np.flatnonzero(bad[labels])
        bad_edges = np.flatnonzero(bad[labels[e[:, 0]]])
        sub = _greedy_split(bad_nodes, e[bad_edges], wts[bad_edges], node_image)
        labels = labels.copy()
        labels[bad_nodes] = base + sub
    return labels, num_split


def _cut_long(labels: np.ndarray, node_image: np.ndarray, max_kps: int) -> np.ndarray:
    """Labels with every track longer than ``max_kps`` cut into pieces of consecutive images."""
    n = len(labels)
    labels = _relabel(labels)
    size = np.bincount(labels)
    big = size[labels] > max_kps
    if big.any():
        order = np.lexsort((node_image, labels))
        rank = np.empty(n, np.int64)
        starts = np.concatenate([[0], np.cumsum(size)[:-1]])
        rank[order] = np.arange(n) - starts[labels[order]]
        chunk = np.where(big, rank // max_kps, 0)
        labels = labels * (n + 1) + chunk
    return labels


def _fixed_nodes(node_track: np.ndarray, e: np.ndarray, wts: np.ndarray) -> np.ndarray:
    """Per track the node held fixed: highest degree, then summed score, then lowest id."""
    k = len(node_track)
    deg = np.bincount(e.ravel(), minlength=k)
    wsum = np.bincount(e.ravel(), weights=np.repeat(wts, 2), minlength=k)
    order = np.lexsort((np.arange(k), -wsum, -deg, node_track))
    first = np.ones(len(order), bool)
    first[1:] = node_track[order][1:] != node_track[order][:-1]
    fixed = np.empty(node_track.max() + 1, np.int64)
    fixed[node_track[order][first]] = order[first]
    return fixed


# --------------------------------------------------------------------------------------
# Batched Levenberg-Marquardt over independent blocks
# --------------------------------------------------------------------------------------

class _BlockLayout:
    """Dense normal-equation blocks, one per track, grouped by block size.

    Free nodes of track ``t`` get local indices 0..n_t-1; the block of track ``t``
    occupies ``(2 n_t)^2`` entries of a flat buffer at ``offset[t]``; tracks are laid
    out by increasing ``n_t`` so that each size group is one contiguous slice.
    """

    def __init__(self, node_track: np.ndarray, free: np.ndarray, num_tracks: int):
        n_free = np.bincount(node_track[free], minlength=num_tracks)
        self.n_free = n_free
        self.track_order = np.lexsort((np.arange(num_tracks), n_free))
        sizes = (2 * n_free[self.track_order]) ** 2
        off_sorted = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        self.offset = np.empty(num_tracks, np.int64)
        self.offset[self.track_order] = off_sorted
        self.total = int(sizes.sum())
        # local index of free nodes (by node id within the track)
        fn = np.flatnonzero(free)
        order = np.lexsort((fn, node_track[fn]))
        fn = fn[order]
        start = np.concatenate([[0], np.cumsum(n_free)[:-1]])
        self.local = np.full(len(node_track), -1, np.int64)
        self.local[fn] = np.arange(len(fn)) - start[node_track[fn]]
        self.groups = []   # (n, tracks (G,), nodes (G, n), flat slice start)
        nt_sorted = n_free[self.track_order]
        rank = np.zeros(num_tracks, np.int64)
        fn_n = n_free[node_track[fn]]
        for n in np.unique(nt_sorted):
            if n == 0:
                continue
            sel = self.track_order[nt_sorted == n]
            rank[sel] = np.arange(len(sel))
            m = fn_n == n
            nodes = np.empty((len(sel), n), np.int64)
            nodes[rank[node_track[fn[m]]], self.local[fn[m]]] = fn[m]
            self.groups.append((int(n), sel, nodes, int(self.offset[sel[0]])))

    def flat_index(self, node_a, node_b, track):
        """(E, 2, 2) flat indices of the block (a, b) of each edge, -1 where a or b is fixed."""
        la, lb = self.local[node_a], self.local[node_b]
        n2 = 2 * self.n_free[track]
        ii = 2 * la[:, None, None] + np.arange(2)[None, :, None]
        jj = 2 * lb[:, None, None] + np.arange(2)[None, None, :]
        idx = self.offset[track][:, None, None] + ii * n2[:, None, None] + jj
        bad = (la < 0) | (lb < 0)
        idx[bad] = -1
        return idx


def spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b for a batch of symmetric positive definite A (g, m, m), b (g, m).

    Gaussian elimination without pivoting in elementwise numpy steps (no reduction, no BLAS or
    LAPACK), so each rounding is the same whatever kernel the CPU makes OpenBLAS select:
    ``np.linalg.solve``'s LAPACK gave other last bits per kernel (docs/architecture.md,
    Determinism)."""
    M = np.concatenate([A, b[..., None]], axis=2)
    m = A.shape[1]
    for k in range(m - 1):
        factor = M[:, k + 1:, k] / M[:, k, k][:, None]
        M[:, k + 1:, k + 1:] -= factor[:, :, None] * M[:, k, None, k + 1:]
    c = M[:, :, m].copy()
    x = np.empty_like(c)
    for k in range(m - 1, -1, -1):
        x[:, k] = c[:, k] / M[:, k, k]
        c[:, :k] -= M[:, :k, k] * x[:, k, None]
    return x


def _solve_blocks(layout: _BlockLayout, hflat: np.ndarray, g_node: np.ndarray,
                  lam: np.ndarray, min_diag: float = 1e-6) -> np.ndarray:
    """LM steps per node (K, 2): (H + lam * clip(diag H)) dx = -g, one batch per block size."""
    step = np.zeros_like(g_node)
    for n, tracks, nodes, start in layout.groups:
        m = 2 * n
        H = hflat[start:start + len(tracks) * m * m].reshape(len(tracks), m, m)
        g = g_node[nodes].reshape(-1, m)
        d = np.clip(np.einsum("gii->gi", H), min_diag, 1e32)
        A = H + (lam[tracks][:, None] * d)[:, :, None] * np.eye(m)
        step[nodes] = -spd_solve(A, g).reshape(-1, n, 2)
    return step


def _predicted_decrease(layout: _BlockLayout, hflat: np.ndarray, g_node: np.ndarray,
                        dx: np.ndarray, num_tracks: int) -> np.ndarray:
    """-(g.dx + 0.5 dx' H dx) per track for the step actually taken."""
    pred = np.zeros(num_tracks)
    for n, tracks, nodes, start in layout.groups:
        m = 2 * n
        H = hflat[start:start + len(tracks) * m * m].reshape(len(tracks), m, m)
        g = g_node[nodes].reshape(-1, m)
        d = dx[nodes].reshape(-1, m)
        pred[tracks] = -(np.einsum("gi,gi->g", g, d) + 0.5 * np.einsum("gi,gij,gj->g", d, H, d))
    return pred


class _SubProblem:
    """The still-active tracks, renumbered: nodes, edges and block layout of the normal equations."""

    def __init__(self, tracks: np.ndarray, node_track, free, ea, eb, etrack):
        t_lut = np.full(int(node_track.max()) + 1, -1, np.int64)
        t_lut[tracks] = np.arange(len(tracks))
        self.tracks = tracks
        self.nodes = np.flatnonzero(t_lut[node_track] >= 0)
        n_lut = np.full(len(node_track), -1, np.int64)
        n_lut[self.nodes] = np.arange(len(self.nodes))
        self.node_track = t_lut[node_track[self.nodes]]
        self.free = free[self.nodes]
        self.edges = np.flatnonzero(t_lut[etrack] >= 0)
        self.ea, self.eb = n_lut[ea[self.edges]], n_lut[eb[self.edges]]
        self.etrack = t_lut[etrack[self.edges]]
        self.layout = _BlockLayout(self.node_track, self.free, len(tracks))
        L = self.layout
        self.idx = np.concatenate([L.flat_index(self.ea, self.ea, self.etrack),
                                   L.flat_index(self.eb, self.eb, self.etrack),
                                   L.flat_index(self.ea, self.eb, self.etrack),
                                   L.flat_index(self.eb, self.ea, self.etrack)], 1).reshape(-1)
        self.idx_ok = self.idx >= 0
        self.idx = self.idx[self.idx_ok]
        fn = np.flatnonzero(self.free)
        pidx = L.flat_index(fn, fn, self.node_track[fn])
        self.prior_nodes = fn
        self.prior_idx = np.stack([pidx[:, 0, 0], pidx[:, 1, 1]], 1).reshape(-1)


def _normal_equations(sub: _SubProblem, dfs, r, irls, free_f, mu, dx0):
    """Block-diagonal Gauss-Newton system (flat blocks, per-node gradient) of the active tracks.

    ``dfs``: feature gradients per node; ``r``: edge residuals; ``irls``: edge weights
    times the loss derivative; ``free_f``: 1 for free nodes; ``mu``, ``dx0``: the prior
    weight and the displacement from the initial keypoint per node.
    """
    # Jacobians of r = f_a - f_b: d/dx_a = df_a, d/dx_b = -df_b (zero if fixed), as
    # contiguous (E, C) components: far cheaper than batched 2 x C products
    dfa = dfs[sub.ea] * free_f[sub.ea, :, None]     # (E, C, 2)
    dfb = dfs[sub.eb] * free_f[sub.eb, :, None]
    a0, a1 = np.ascontiguousarray(dfa[:, :, 0]), np.ascontiguousarray(dfa[:, :, 1])
    b0, b1 = np.ascontiguousarray(dfb[:, :, 0]), np.ascontiguousarray(dfb[:, :, 1])

    def dot(u, v):
        return np.einsum("ec,ec->e", u, v)

    aa01, ab00, ab01, ab10, ab11 = dot(a0, a1), -dot(a0, b0), -dot(a0, b1), -dot(a1, b0), \
        -dot(a1, b1)
    bb01 = dot(b0, b1)
    blocks = np.stack([dot(a0, a0), aa01, aa01, dot(a1, a1),
                       dot(b0, b0), bb01, bb01, dot(b1, b1),
                       ab00, ab01, ab10, ab11,
                       ab00, ab10, ab01, ab11], 1) * irls[:, None]
    blocks = blocks.reshape(-1)[sub.idx_ok]
    hflat = np.bincount(sub.idx, weights=blocks, minlength=sub.layout.total)
    hflat[sub.prior_idx] += np.repeat(mu[sub.prior_nodes], 2)
    ga = irls[:, None] * np.stack([dot(a0, r), dot(a1, r)], 1)
    gb = -irls[:, None] * np.stack([dot(b0, r), dot(b1, r)], 1)
    ab = np.concatenate([sub.ea, sub.eb])
    gab = np.concatenate([ga, gb])
    nn = len(sub.nodes)
    g = np.stack([np.bincount(ab, weights=gab[:, 0], minlength=nn),
                  np.bincount(ab, weights=gab[:, 1], minlength=nn)], axis=1)
    g += mu[:, None] * dx0
    return hflat, g


def _solve_tracks(x0, bound, free, node_track, t_count, ea, eb, w, mu, pid, features, loss, c):
    """Batched LM over all tracks; the problem is re-compacted as tracks converge."""
    etrack = node_track[ea]
    lo, hi = x0 - bound, x0 + bound
    x = x0.copy()
    f, df, _ = features.interpolate(pid, x0)
    free_f = free.astype(np.float32)[:, None]

    def costs(sub, fv, xv):
        """Cost per sub-problem track of features ``fv`` / positions ``xv`` (sub-local rows)."""
        r = fv[sub.ea] - fv[sub.eb]
        s = np.einsum("ec,ec->e", r, r).astype(np.float64)
        rho, drho = loss(s)
        we = w[sub.edges]
        cost = np.bincount(sub.etrack, weights=0.5 * we * rho, minlength=len(sub.tracks))
        d2 = ((xv - x0[sub.nodes]) ** 2).sum(1)
        cost += np.bincount(sub.node_track, weights=0.5 * mu[sub.nodes] * d2,
                            minlength=len(sub.tracks))
        return cost, r, we * drho

    lam = np.full(t_count, 1e-4)
    nu = np.full(t_count, 2.0)
    iters = np.zeros(t_count, np.int64)
    n_free = np.bincount(node_track[free], minlength=t_count)
    active = n_free > 0
    ftol, ptol = float(c.function_tolerance), float(c.parameter_tolerance)
    sub = _SubProblem(np.arange(t_count), node_track, free, ea, eb, etrack)
    cost0, _, _ = costs(sub, f[sub.nodes], x[sub.nodes])
    cost = cost0.copy()
    for _ in range(int(c.max_iterations)):
        act = active[sub.tracks]
        if not act.any():
            break
        if act.mean() < 0.5:   # re-compact on the active tracks
            sub = _SubProblem(sub.tracks[act], node_track, free, ea, eb, etrack)
        T = sub.tracks
        nodes = sub.nodes
        fs, dfs, xs = f[nodes], df[nodes], x[nodes]
        cost_s, r, irls = costs(sub, fs, xs)
        hflat, g = _normal_equations(sub, dfs, r, irls, free_f[nodes], mu[nodes], xs - x0[nodes])
        L = sub.layout
        step = _solve_blocks(L, hflat, g, lam[T])
        x_new = np.where(sub.free[:, None], np.clip(xs + step, lo[nodes], hi[nodes]), xs)
        dx = x_new - xs
        fn = np.flatnonzero(sub.free)
        f_new, df_new = fs.copy(), dfs.copy()
        f_new[fn], df_new[fn], _ = features.interpolate(pid[nodes[fn]], x_new[fn])
        new_cost, _, _ = costs(sub, f_new, x_new)
        pred = _predicted_decrease(L, hflat, g, dx, len(T))
        actual = cost_s - new_cost
        rho_q = np.where(pred > 0, actual / np.where(pred > 0, pred, 1.0), -1.0)
        accept = (actual > 0) & (rho_q > 1e-3)
        an = accept[sub.node_track]
        upd = nodes[an]
        x[upd], f[upd], df[upd] = x_new[an], f_new[an], df_new[an]
        lam[T], nu[T] = update_damping(lam[T], nu[T], accept, rho_q)
        iters[T] += 1
        cost[T] = np.where(accept, new_cost, cost_s)
        # convergence per track (Ceres' parameter and function tolerances)
        nt = len(T)
        step_norm = np.sqrt(np.bincount(sub.node_track, weights=(dx ** 2).sum(1), minlength=nt))
        x_norm = np.sqrt(np.bincount(sub.node_track, weights=(x[nodes] ** 2).sum(1), minlength=nt))
        conv = step_norm <= ptol * (x_norm + ptol)   # as Ceres: the computed step, accepted or not
        if ftol > 0:
            conv |= accept & (actual <= ftol * np.maximum(cost_s, 1e-300))
        conv |= lam[T] > 1e16
        active[T[conv]] = False
    return x, iters, cost0, cost


# --------------------------------------------------------------------------------------
# Keypoint adjustment
# --------------------------------------------------------------------------------------

def keypoint_adjustment(keypoints: Mapping[str, np.ndarray],
                        matches: Mapping[tuple[str, str], np.ndarray],
                        features: FeaturePatches,
                        conf: Mapping[str, Any] | None = None,
                        scores: Mapping[tuple[str, str], np.ndarray] | None = None,
                        ) -> tuple[dict[str, np.ndarray], dict]:
    """Refine keypoints so that their dense features agree along the matches.

    ``keypoints``: name -> (N, 2) COLMAP coordinates; ``matches``: (name0, name1) ->
    (M, 2) keypoint indices; ``scores``: (name0, name1) -> (M,) confidences in [0, 1]
    (default 1); ``features``: patches covering the matched keypoints (see
    :func:`drivesfm.refinement.dense.extract_features`). Returns the refined keypoints
    (same names, shapes; float32; keypoints in no track unchanged) and statistics.
    """
    c = load_conf(conf)
    t0 = time.perf_counter()
    out = {n: np.array(k, np.float32, copy=True).reshape(-1, 2) for n, k in keypoints.items()}
    tracks = build_tracks(matches, scores, {n: len(k) for n, k in out.items()},
                          int(c.max_kps_per_problem) if c.split_in_subproblems else None,
                          int(c.min_track_length))
    stats = {"num_tracks": tracks.num_tracks, "num_keypoints": int(len(tracks.node_kp)),
             "num_edges": int(len(tracks.edges)), "num_split_components": tracks.num_split,
             "num_dropped_edges": tracks.num_dropped_edges}
    if tracks.num_tracks == 0:
        stats.update(_empty_stats(time.perf_counter() - t0))
        return out, stats

    x0, pid, has_patch = _track_keypoints(tracks, out, features)
    pid_safe = np.maximum(pid, 0)
    k = len(x0)
    free = np.ones(k, bool)
    free[tracks.fixed] = False
    free &= has_patch
    t_count = tracks.num_tracks
    node_track = tracks.node_track
    ea, eb, w = _residual_edges(tracks, free, has_patch, c, features, pid_safe, x0)
    # prior 0.5 * mu_i * |x_i - x0_i|^2, mu_i = prior_weight * (summed weight of the
    # residuals of keypoint i), so that it is relative to how many terms constrain x_i
    wdeg = np.bincount(np.concatenate([ea, eb]), weights=np.concatenate([w, w]), minlength=k)
    mu = float(c.prior_weight) * wdeg * free

    x, iters, cost0, cost = _solve_tracks(x0, float(c.bound), free, node_track, t_count, ea, eb,
                                          w, mu, pid_safe, features, make_loss(c.loss), c)

    for i, name in enumerate(tracks.names):
        sel = np.flatnonzero(tracks.node_image == i)
        if len(sel):
            out[name][tracks.node_kp[sel]] = x[sel].astype(np.float32)
    stats.update(_displacement_stats(x, x0, free, float(c.bound)))
    stats.update({
        "initial_cost": float(cost0.sum()),
        "final_cost": float(cost.sum()),
        "iterations": int(iters.max()),
        "mean_track_iterations": float(iters.mean()),
        "time_s": time.perf_counter() - t0,
    })
    log.info("KA: %d tracks, %d keypoints, mean displacement %.3f px, cost %.4g -> %.4g, %.2f s",
             stats["num_tracks"], stats["num_keypoints"], stats["mean_displacement_px"],
             stats["initial_cost"], stats["final_cost"], stats["time_s"])
    return out, stats


def _track_keypoints(tracks: Tracks, keypoints: dict[str, np.ndarray], features: FeaturePatches):
    """Initial position, feature patch row (-1: none) and has-a-patch of every track node."""
    k = len(tracks.node_kp)
    x0 = np.empty((k, 2), np.float64)
    pid = np.empty(k, np.int64)
    for i, name in enumerate(tracks.names):
        sel = np.flatnonzero(tracks.node_image == i)
        if len(sel) == 0:
            continue
        if name not in keypoints:
            raise InputError(f"refinement: no keypoints given for {name!r}")
        x0[sel] = keypoints[name][tracks.node_kp[sel]]
        pid[sel] = features.ids(name, tracks.node_kp[sel])
    # nodes without a stored patch cannot move (and do not constrain others)
    has_patch = pid >= 0
    if not has_patch.all():
        log.warning("KA: %d track keypoints have no feature patch; they are kept fixed",
                    int((~has_patch).sum()))
    return x0, pid, has_patch


def _residual_edges(tracks: Tracks, free, has_patch, c, features: FeaturePatches, pid, x0):
    """(ea, eb, w): the node pairs whose feature difference is a residual, and their weights.

    ``featuremetric``: every match edge of a track; ``topological_reference``: every free
    node against its track's fixed node. Weights by ``weight_by``.
    """
    if c.strategy == "featuremetric":
        ea, eb = tracks.edges[:, 0], tracks.edges[:, 1]
        score = tracks.edge_score
    else:  # topological_reference: every node against its track's root
        ea = np.flatnonzero(free)
        eb = tracks.fixed[tracks.node_track[ea]]
        score = np.ones(len(ea))
    emask = has_patch[ea] & has_patch[eb]
    ea, eb, score = ea[emask], eb[emask], score[emask]
    if c.weight_by == "score":
        w = score.astype(np.float64)
    elif c.weight_by == "sim":
        f_init, _, _ = features.interpolate(pid, x0, grad=False)
        w = np.clip(np.einsum("ec,ec->e", f_init[ea], f_init[eb]), 0.0, 1.0).astype(np.float64)
    else:
        w = np.ones(len(ea))
    return ea, eb, w


def _displacement_stats(x, x0, moved, bound: float) -> dict:
    disp = np.linalg.norm(x - x0, axis=1)
    d = disp[moved] if moved.any() else np.zeros(1)
    at_bound = np.any(np.abs(x - x0) >= bound - 1e-6, axis=1)[moved]
    return {
        "num_free_keypoints": int(moved.sum()),
        "mean_displacement_px": float(d.mean()),
        "median_displacement_px": float(np.median(d)),
        "max_displacement_px": float(d.max()),
        "fraction_at_bound": float(at_bound.mean()) if moved.any() else 0.0,
    }


def _empty_stats(dt: float) -> dict:
    return {"num_free_keypoints": 0, "mean_displacement_px": 0.0, "median_displacement_px": 0.0,
            "max_displacement_px": 0.0, "fraction_at_bound": 0.0, "initial_cost": 0.0,
            "final_cost": 0.0, "iterations": 0, "mean_track_iterations": 0.0, "time_s": dt}
