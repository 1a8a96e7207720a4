"""Verified revisits: far-apart frames that see the same place, kept only when geometry and time agree.

A route that comes back along a street it drove before sees the same facades again, long
after they left the temporal window. Exhaustive matching finds such pairs (and pays for
every other pair), but it also accepts look-alikes: a repeated facade, the same shop front
in another street. Here (``pairs.revisits``, run by the match stage since it needs the
features and the matcher):

1. **Global descriptor** (:func:`global_descriptors`): VLAD over a vocabulary of
   ``vocabulary`` words, k-means (``scipy.cluster.vq.kmeans2``, ``kmeans_iterations``
   iterations from ``vocabulary`` random descriptors) on at most ``train_descriptors`` of the
   sequence's own SIFT descriptors (L2-normalised, float32), sampled and initialised from
   ``seed``. A frame's VLAD sums, per word, the residuals of its
   descriptors to the word, then is intra-normalised (each word's block to unit length) and
   L2-normalised, so that the dot product of two frames is their cosine similarity.
2. **Candidates** (:func:`retrieve`): for every frame, its ``top_n`` most similar frames
   among those more than ``min_gap`` frames away (``|i - j| > min_gap``); the union of these,
   as unordered pairs.
3. **Verification**: every candidate is matched by the project's matcher
   (:class:`drivesfm.matching.PairMatcher`: mutual nearest neighbours, ratio test, calibrated
   RANSAC, the ``matching`` config and ``seed``); it *verifies* with at least
   ``min_inliers`` inliers.
4. **Temporal consistency** (:func:`consistency_support`): consecutive frames revisit
   consecutive frames. Each frame's *revisit* is its verified candidate partner with the
   most inliers (:func:`best_partners`). A verified candidate (i, j) is supported by a
   neighbour i + d of i (0 < |d| <= ``window``) whose revisit lies within ``tolerance``
   frames of j + s * d, with s = +1 (the street driven in the same direction) or s = -1
   (the opposite one), and likewise by a neighbour j + d of j whose revisit lies near
   i + s * d. Its support is the smaller of the two counts (both passes must agree), for
   the better direction; it is **accepted** with a support of at least ``min_support``.
   A look-alike seen by fewer consecutive frames than that is rejected, and so is an
   isolated verified pair or one whose neighbours revisit elsewhere. The tolerance
   absorbs a different speed on the two passes and neighbouring frames that match equally
   well; taking each neighbour's best revisit, rather than any verified one near the
   expected frame, keeps the tolerance from collecting chance support.
5. **A return, not a view along the route** (``midway``): a forward-looking camera on a
   straight road sees, far ahead, what it will pass tens of frames later, so frames more
   than ``min_gap`` apart can match, consistently, without the route ever coming back
   (KITTI 07: 25 m apart). A route that returns has been elsewhere in between, so a
   consistent pair (i, j) is rejected when the frame halfway, (i + j) // 2, verifies
   (``min_inliers``) with i or with j. Two verifications per consistent pair.

Accepted pairs join the variant's pair list with their verified matches. Each candidate
is recorded (:func:`find_revisits`): accepted with its inliers and support, rejected with
the reason (``verification``: fewer than ``min_inliers``; ``consistency``: verified, too
little support; ``midway``: consistent, but the halfway frame sees the place too). What
this cannot tell apart: a look-alike that stays in view as long as a revisit (a whole
street of identical facades), which geometry and time both accept.
"""
from __future__ import annotations

import warnings
from typing import Callable

import numpy as np

from ..config import ConfigError, boolean, integer, merge

default_conf = {
    "enabled": False,           # search verified revisits (the window's pairs are unchanged)
    "vocabulary": 64,           # k-means words of the VLAD vocabulary
    "train_descriptors": 50000,  # SIFT descriptors sampled (seeded) to train the vocabulary
    "kmeans_iterations": 20,
    "top_n": 3,                 # candidates per frame: its most similar frames beyond min_gap
    "min_gap": 30,              # frames: a candidate pair (i, j) has |i - j| > min_gap
    "min_inliers": 40,          # verified inliers of the project's matcher for a candidate to count
    "window": 3,                # consistency: the neighbours i - window .. i + window of a candidate
    "tolerance": 2,             # frames: how far from j + d (or j - d) a neighbour's revisit may be
    "min_support": 4,           # neighbours that must revisit consistently for a candidate to be accepted
    "midway": True,             # reject a pair whose halfway frame verifies with either end (not a return)
    "seed": 0,                  # the vocabulary's descriptor sample and k-means initialisation
}
rules = {
    "enabled": boolean(),
    "vocabulary": integer(min=2),
    "train_descriptors": integer(min=2),
    "kmeans_iterations": integer(min=1),
    "top_n": integer(min=1),
    "min_gap": integer(min=1),
    "min_inliers": integer(min=1),
    "window": integer(min=1),
    "tolerance": integer(min=0),
    "min_support": integer(min=1),
    "midway": boolean(),
    "seed": integer(min=0),
}


def load_conf(conf=None, where: str = "pairs.revisits"):
    """The revisit config, checked; ``min_support`` must be reachable within the window."""
    c = merge(default_conf, conf, where=where, rules=rules)
    if c.min_support > 2 * c.window:
        raise ConfigError(f"{where}.min_support: a candidate has at most 2 x window = {2 * c.window} "
                          f"neighbours, so min_support {c.min_support} accepts nothing")
    return c


# --------------------------------------------------------------------------- global descriptors

def _unit(desc: np.ndarray) -> np.ndarray:
    from ..matching import unit_descriptors

    return unit_descriptors(np.asarray(desc).reshape(-1, 128))


def train_vocabulary(descriptors: list[np.ndarray], words: int, max_train: int, iterations: int,
                     seed: int) -> np.ndarray:
    """(words, 128) k-means centres of a seeded sample of the frames' unit descriptors.

    Fewer distinct descriptors than ``words`` give that many words."""
    from scipy.cluster.vq import kmeans2

    data = np.concatenate([_unit(d) for d in descriptors]) if descriptors else np.zeros((0, 128), np.float32)
    rng = np.random.default_rng(seed)
    if len(data) > max_train:
        data = data[np.sort(rng.choice(len(data), max_train, replace=False))]
    distinct = len(np.unique(data, axis=0))
    if distinct == 0:
        return np.zeros((0, 128), np.float32)
    k = min(words, distinct)
    with warnings.catch_warnings():  # an empty cluster keeps its centre: one unused word
        warnings.simplefilter("ignore", UserWarning)
        # k-means++ would start better but its start costs k passes over the sample (in scipy:
        # k^2 distance rows); random descriptors as the start, seeded, are enough for retrieval
        centres, _ = kmeans2(data, k, iter=iterations, minit="points", missing="warn", rng=rng)
    return centres


def vlad(desc: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Intra-normalised, L2-normalised VLAD of one frame's descriptors (zeros without any)."""
    from scipy.cluster.vq import vq

    k = len(centres)
    out = np.zeros((k, 128), np.float32)
    u = _unit(desc)
    if len(u) and k:
        word, _ = vq(u, centres, check_finite=False)
        np.add.at(out, word, u - centres[word])
        norms = np.linalg.norm(out, axis=1, keepdims=True)
        out = np.divide(out, norms, out=np.zeros_like(out), where=norms > 0)
    flat = out.ravel()
    norm = np.linalg.norm(flat)
    return flat / norm if norm > 0 else flat


def global_descriptors(descriptors: list[np.ndarray], conf) -> np.ndarray:
    """(n, vocabulary * 128) VLAD per frame, on a vocabulary trained on these frames."""
    c = load_conf(conf)
    centres = train_vocabulary(descriptors, int(c.vocabulary), int(c.train_descriptors),
                               int(c.kmeans_iterations), int(c.seed))
    return np.stack([vlad(d, centres) for d in descriptors]) if descriptors else np.zeros((0, 0))


# --------------------------------------------------------------------------- candidates

def retrieve(similarity: np.ndarray, top_n: int, min_gap: int) -> dict[tuple[int, int], dict]:
    """Each frame's ``top_n`` most similar frames more than ``min_gap`` away, as unordered pairs.

    Returns ``{(i, j): {"similarity", "rank"}}`` (i < j; rank 1 = the best candidate of
    i or of j), in (i, j) order. Ties go to the earlier frame."""
    n = len(similarity)
    idx = np.arange(n)
    far = np.abs(idx[:, None] - idx[None, :]) > min_gap
    masked = np.where(far, similarity, -np.inf)
    ranks: dict[tuple[int, int], int] = {}
    for i in range(n):
        order = np.argsort(-masked[i], kind="stable")[:top_n]
        for rank, j in enumerate(order, 1):
            if far[i, j]:
                key = (min(i, int(j)), max(i, int(j)))
                ranks[key] = min(rank, ranks.get(key, rank))
    return {key: {"similarity": float(similarity[key]), "rank": ranks[key]} for key in sorted(ranks)}


# --------------------------------------------------------------------------- consistency

def best_partners(inliers: dict[tuple[int, int], int], verified: set[tuple[int, int]]) -> dict[int, int]:
    """Each frame's revisit: its verified candidate partner with the most inliers (ties: the
    earlier frame)."""
    best: dict[int, tuple[int, int]] = {}
    for i, j in sorted(verified):
        for a, b in ((i, j), (j, i)):
            if a not in best or (inliers[(i, j)], -b) > (best[a][0], -best[a][1]):
                best[a] = (inliers[(i, j)], b)
    return {a: b for a, (_, b) in best.items()}


def consistency_support(pair: tuple[int, int], partner: dict[int, int], window: int,
                        tolerance: int) -> tuple[int, int]:
    """(support, direction) of a verified candidate (i, j).

    For a direction s (+1: the street driven the same way, -1: the opposite way), a
    neighbour i + d (0 < |d| <= window) of i supports the pair when the frame it revisits
    (:func:`best_partners`) is within ``tolerance`` of j + s * d, and likewise a neighbour
    j + d of j when its revisit is within ``tolerance`` of i + s * d. The support is the
    smaller of the two sides' counts (both passes must agree), for the better direction
    (ties to +1)."""
    i, j = pair
    best = (0, 1)
    for s in (1, -1):
        sides = []
        for here, there in ((i, j), (j, i)):
            sides.append(sum(1 for d in range(-window, window + 1)
                             if d and here + d in partner and abs(partner[here + d] - (there + s * d)) <= tolerance))
        if min(sides) > best[0]:
            best = (min(sides), s)
    return best


# --------------------------------------------------------------------------- the search

def find_revisits(names: list[str], descriptors: list[np.ndarray],
                  verify: Callable[[list[tuple[str, str]]], list[dict]], conf
                  ) -> tuple[dict[tuple[str, str], dict], dict]:
    """Retrieve, verify and check the revisit candidates of a sequence.

    ``descriptors[i]``: frame ``names[i]``'s SIFT descriptors (N, 128) uint8; ``verify``
    matches a list of name pairs and returns one matcher result per pair
    (:meth:`drivesfm.matching.PairMatcher.match`). Returns the accepted pairs' matcher
    results ``{(name0, name1): result}`` and the record (:data:`RECORD_KEYS`): settings,
    counts, ``accepted`` and ``rejected`` (each candidate with its frames, similarity, rank,
    inliers, support, direction and halfway frame's inliers; a rejected one with its
    ``reason``, :data:`REASONS`).
    """
    c = load_conf(conf)
    n = len(names)
    record = {"settings": {k: c[k] for k in default_conf if k != "enabled"}, "num_frames": n}
    candidates: dict[tuple[int, int], dict] = {}
    if n > c.min_gap + 1:
        g = global_descriptors(descriptors, c)
        candidates = retrieve(g @ g.T, int(c.top_n), int(c.min_gap))
    keys = list(candidates)
    results = verify([(names[i], names[j]) for i, j in keys]) if keys else []
    if len(results) != len(keys):
        raise RuntimeError(f"verify returned {len(results)} results for {len(keys)} candidates")
    inliers = {key: int(len(r["matches"])) for key, r in zip(keys, results)}
    verified = {key for key in keys if inliers[key] >= c.min_inliers}
    partner = best_partners(inliers, verified)
    accepted, rejected, consistent = [], [], []
    for key, result in zip(keys, results):
        i, j = key
        entry = {"pair": [names[i], names[j]], "frames": [i, j],
                 "similarity": round(candidates[key]["similarity"], 6), "rank": candidates[key]["rank"],
                 "num_inliers": inliers[key], "support": None, "direction": None, "midway_inliers": None}
        if key not in verified:
            rejected.append({**entry, "reason": "verification"})
            continue
        support, direction = consistency_support(key, partner, int(c.window), int(c.tolerance))
        entry.update(support=support, direction="same" if direction > 0 else "opposite")
        if support >= c.min_support:
            consistent.append((key, entry, result))
        else:
            rejected.append({**entry, "reason": "consistency"})
    if c.midway and consistent:
        # the frame halfway between: a return has gone elsewhere in between, a stretched view has not
        probes = [(names[i], names[(i + j) // 2]) for (i, j), _, _ in consistent] + \
                 [(names[(i + j) // 2], names[j]) for (i, j), _, _ in consistent]
        seen = [int(len(r["matches"])) for r in verify(probes)]
        half = len(consistent)
        for k, (_, entry, _) in enumerate(consistent):
            entry["midway_inliers"] = [seen[k], seen[half + k]]
    out = {}
    for key, entry, result in consistent:
        if entry["midway_inliers"] is not None and max(entry["midway_inliers"]) >= c.min_inliers:
            rejected.append({**entry, "reason": "midway"})
        else:
            accepted.append(entry)
            out[tuple(entry["pair"])] = result
    rejected.sort(key=lambda e: e["frames"])
    record.update({
        "num_candidates": len(keys), "num_verified": len(verified), "num_accepted": len(accepted),
        **{f"num_rejected_{reason}": sum(r["reason"] == reason for r in rejected) for reason in REASONS},
        "accepted": accepted, "rejected": rejected,
    })
    return out, record


#: Why a candidate is rejected: too few inliers; too little consistent support; the frame
#: halfway between the two sees the same place too (not a return: a view along the route).
REASONS = ("verification", "consistency", "midway")
#: Counts of the record (also in the matches summary).
COUNT_KEYS = ("num_candidates", "num_verified", "num_accepted", *(f"num_rejected_{r}" for r in REASONS))
#: Keys of the record :func:`find_revisits` returns (``matches/<variant>/revisits.json``).
RECORD_KEYS = ("settings", "num_frames", *COUNT_KEYS, "accepted", "rejected")


def counts(record: dict) -> dict:
    """The record's counts (for the matches summary and the metrics)."""
    return {k: record[k] for k in COUNT_KEYS}
