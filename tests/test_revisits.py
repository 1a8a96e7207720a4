"""Verified revisits (drivesfm.pairs.revisits): retrieval, verification, temporal consistency, the match stage.

The scene is rendered (tests/plane_scene.py) and goes through the real SIFT and the project's
matcher: a camera passes four facades of 8 frames each, looking at them side-on --

- frames 0-7: facade A;
- frames 8-15: facade B, another place with a texture of the same kind (same generator,
  other seed): similar global statistics, nothing in common;
- frames 16-23: facade C, another place again, but with a patch of A's facade (the
  look-alike shop front) that three consecutive frames see;
- frames 24-31: facade A again (the route comes back along the same street), from a
  different distance, height, heading and half a step offset along the street.

A slow pass along one facade stands for the view along a straight road, where far frames
match without a return.

The true revisits (A's first pass with its second) must be accepted, the look-alike's
verified pairs rejected for consistency, B's candidates rejected for verification.
"""
from __future__ import annotations

import json
from functools import lru_cache

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf

from drivesfm import artifacts, pairs
from drivesfm.pairs import revisits
from drivesfm.config import ConfigError, compose_yaml
from drivesfm.features import SiftExtractor
from drivesfm.matching import PairMatcher
from drivesfm.sequence import Camera, write_sequence_meta
from drivesfm.params import validate_params
from plane_scene import PlaneScene, rotation
from test_executor import REPO

W, H, F = 320, 240, 300.0
CAMERA = Camera(W, H, F, F, W / 2, H / 2)
PER_PLACE = 8
STEP = 150  # texels (= pixels at the first pass's distance) between frames: 47 % of the image
TEX_W, TEX_H = 2 * 160 + 120 + STEP * (PER_PLACE - 1), 400
XS = [220 + STEP * i for i in range(PER_PLACE)]
PATCH = 55  # half width of the look-alike patch (texels): three C frames see it
LOOKALIKE_FROM, LOOKALIKE_AT = 3, 4  # A's frame whose facade C copies, C's frame centred on the copy
FIRST, OTHER, LOOKALIKE, SECOND = range(0, 8), range(8, 16), range(16, 24), range(24, 32)
CONF = {"enabled": True, "vocabulary": 32, "top_n": 5, "min_gap": 6, "min_inliers": 25,
        "window": 3, "tolerance": 2, "min_support": 4, "seed": 0}


def texture(seed: int) -> np.ndarray:
    """A (TEX_H, TEX_W) multi-scale noise facade (plane_scene.noise_texture, not square)."""
    rng = np.random.default_rng(seed)
    tex = np.zeros((TEX_H, TEX_W), np.float32)
    for s in (1.5, 3.0, 6.0, 12.0):
        b = cv2.GaussianBlur(rng.standard_normal((TEX_H, TEX_W)).astype(np.float32), (0, 0), s)
        tex += b / (b.std() + 1e-9)
    tex = (tex - tex.mean()) / (tex.std() + 1e-9)
    return np.clip(128 + 40 * tex, 0, 255).astype(np.uint8)


def pass_by(tex: np.ndarray, xs, depth: float = F, height: float = TEX_H / 2, yaw: float = 0.0):
    """Views of a facade (the plane z = F, one texel per unit) from cameras at x = ``xs``."""
    K = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
    R = rotation(0.0, yaw, 0.0)
    ts = [-R @ np.array([x, height, F - depth]) for x in xs]
    scene = PlaneScene(K, W, H, [R] * len(xs), ts, np.array([0.0, 0.0, F]), np.array([1.0, 0, 0]),
                       np.array([0, 1.0, 0]), tex)
    return [scene.render(i) for i in range(len(xs))]


@pytest.fixture(scope="module")
def street():
    """(names, features) of the 32 frames: A, B, C with A's look-alike patch, A again."""
    a, b, c = texture(1), texture(2), texture(3).copy()
    src, dst = XS[LOOKALIKE_FROM], XS[LOOKALIKE_AT]
    c[100:300, dst - PATCH:dst + PATCH] = a[100:300, src - PATCH:src + PATCH]
    images = (pass_by(a, XS) + pass_by(b, XS) + pass_by(c, XS)
              + pass_by(a, [x + STEP // 2 for x in XS], depth=1.08 * F, height=TEX_H / 2 + 8, yaw=0.03))
    names = [f"{i:06d}.png" for i in range(len(images))]
    sift = SiftExtractor({"num_threads": 1})
    return names, {n: sift(im) for n, im in zip(names, images)}


def matcher_verify(feats):
    """The project's matcher on pairs of names, each pair matched once (shared by the tests)."""
    matcher = PairMatcher({}, CAMERA, seed=0)

    @lru_cache(maxsize=None)
    def one(a, b):
        return matcher.match(a, feats[a], b, feats[b])
    return lambda candidates: [one(a, b) for a, b in candidates]


@pytest.fixture(scope="module")
def verify(street):
    return matcher_verify(street[1])


@pytest.fixture(scope="module")
def found(street, verify):
    names, feats = street
    return revisits.find_revisits(names, [feats[n]["descriptors"] for n in names], verify, CONF)


def frames_of(entries):
    return [tuple(e["frames"]) for e in entries]


def test_the_return_along_the_same_street_is_accepted(found):
    accepted, record = found
    pairs_ = frames_of(record["accepted"])
    assert len(pairs_) >= 10, record["accepted"]
    # every accepted pair joins A's first pass to its second, at about the same place
    for i, j in pairs_:
        assert i in FIRST and j in SECOND, (i, j)
        assert abs((XS[i] + 0) - (XS[j - 24] + STEP // 2)) <= 2 * STEP, (i, j)
    assert {e["direction"] for e in record["accepted"]} == {"same"}
    assert all(e["num_inliers"] >= CONF["min_inliers"] and e["support"] >= CONF["min_support"]
               for e in record["accepted"])
    # most of the second pass is tied to the first
    assert len({j for _, j in pairs_}) >= 5 and len({i for i, _ in pairs_}) >= 5
    # the accepted pairs come back with their verified matches, named earlier frame first
    assert set(accepted) == {tuple(e["pair"]) for e in record["accepted"]}
    assert all(len(r["matches"]) >= CONF["min_inliers"] for r in accepted.values())


def test_the_look_alike_is_verified_but_rejected_for_consistency(found):
    _, record = found
    involved = {f for e in record["accepted"] for f in e["frames"]}
    assert not involved & (set(LOOKALIKE) | set(OTHER))
    lookalike = [e for e in record["rejected"] if e["frames"][0] in FIRST and e["frames"][1] in LOOKALIKE]
    # the patch is found and passes geometric verification ...
    verified = [e for e in lookalike if e["num_inliers"] >= CONF["min_inliers"]]
    assert verified, lookalike
    assert any(e["frames"] == [LOOKALIKE_FROM, LOOKALIKE[LOOKALIKE_AT]] for e in verified)
    # ... but its neighbours revisit nothing consistent: rejected for that reason
    assert {e["reason"] for e in verified} == {"consistency"}
    assert all(e["support"] < CONF["min_support"] for e in verified)


def test_the_other_place_of_the_same_kind_fails_verification(found):
    _, record = found
    other = [e for e in record["rejected"] if set(e["frames"]) & set(OTHER)]
    assert other and {e["reason"] for e in other} == {"verification"}
    assert all(e["num_inliers"] < CONF["min_inliers"] and e["support"] is None for e in other)
    counts = revisits.counts(record)
    assert counts["num_candidates"] == counts["num_accepted"] + sum(
        counts[f"num_rejected_{r}"] for r in revisits.REASONS) == len(record["accepted"]) + len(record["rejected"])
    assert counts["num_verified"] == counts["num_accepted"] + counts["num_rejected_consistency"] \
        + counts["num_rejected_midway"]
    # the accepted pairs went elsewhere in between: their halfway frame sees neither end
    assert counts["num_rejected_midway"] == 0
    assert all(max(e["midway_inliers"]) < CONF["min_inliers"] for e in record["accepted"])
    # candidates are the top_n per frame beyond the gap, each pair once
    frames = [tuple(e["frames"]) for e in record["accepted"] + record["rejected"]]
    assert len(set(frames)) == len(frames) and all(j - i > CONF["min_gap"] for i, j in frames)
    assert len(frames) <= CONF["top_n"] * 32


def test_a_return_in_the_opposite_direction_is_accepted_as_such(street, verify):
    """The second pass driven the other way: the same images in reverse order."""
    names, feats = street
    order = list(FIRST) + list(OTHER) + list(LOOKALIKE) + list(reversed(SECOND))
    shuffled = [names[k] for k in order]
    _, record = revisits.find_revisits(shuffled, [feats[n]["descriptors"] for n in shuffled], verify, CONF)
    assert len(record["accepted"]) >= 10
    assert {e["direction"] for e in record["accepted"]} == {"opposite"}
    assert all(e["frames"][0] in FIRST and e["frames"][1] in SECOND for e in record["accepted"])


def test_a_view_along_the_route_is_not_a_return(street):
    """A slow pass along one facade (a forward camera on a straight sees far ahead what it passes
    later): frames beyond the gap match, consecutively, but the route never came back; the
    halfway frame sees the place too and the pairs are rejected as `midway`."""
    a = texture(1)
    names = [f"{i:06d}.png" for i in range(14)]
    sift = SiftExtractor({"num_threads": 1})
    feats = {n: sift(im) for n, im in zip(names, pass_by(a, [220 + 25 * i for i in range(14)]))}
    desc = [feats[n]["descriptors"] for n in names]
    conf = {**CONF, "top_n": 2, "min_gap": 5, "window": 2, "min_support": 2}
    verify = matcher_verify(feats)
    _, record = revisits.find_revisits(names, desc, verify, conf)
    assert record["num_verified"] > 0 and record["num_accepted"] == 0
    midway = [e for e in record["rejected"] if e["reason"] == "midway"]
    assert midway and all(max(e["midway_inliers"]) >= conf["min_inliers"] for e in midway)
    # without the check the same pairs pass as revisits: it is the check that rejects them
    _, unchecked = revisits.find_revisits(names, desc, verify, {**conf, "midway": False})
    assert {tuple(e["frames"]) for e in unchecked["accepted"]} == {tuple(e["frames"]) for e in midway}


def test_same_seed_same_pairs(street, verify, found):
    names, feats = street
    desc = [feats[n]["descriptors"] for n in names]
    again = revisits.find_revisits(names, desc, verify, CONF)[1]
    assert json.dumps(again, sort_keys=True) == json.dumps(found[1], sort_keys=True)
    g = revisits.global_descriptors(desc, CONF)
    assert np.array_equal(g, revisits.global_descriptors(desc, CONF))
    assert not np.array_equal(g, revisits.global_descriptors(desc, {**CONF, "seed": 1}))
    assert np.allclose(np.linalg.norm(g, axis=1), 1.0)


# ---------------------------------------------------------------------------- the rule alone

def test_consistency_rule_on_known_verified_pairs():
    """Runs of consecutive revisits are accepted (ends with too few neighbours are not); an
    isolated verified pair and a short look-alike run are rejected."""
    inliers = {}
    for i in range(10):  # frames 0-9 revisited by 30-39, each also matching the next frame a little
        inliers[(i, 30 + i)] = 200
        inliers[(i, 31 + i)] = 60
    for i in range(8):  # frames 12-19 revisited in the other direction by 60..53
        inliers[(12 + i, 60 - i)] = 150
    inliers[(25, 48)] = 300  # a look-alike seen once
    inliers[(20, 45)] = inliers[(21, 46)] = 120  # ... and one seen by two consecutive frames
    verified = set(inliers)
    partner = revisits.best_partners(inliers, verified)
    support = {p: revisits.consistency_support(p, partner, window=3, tolerance=2) for p in verified}
    assert support[(5, 35)] == (6, 1) and support[(5, 36)] == (6, 1)
    assert support[(0, 30)] == (3, 1)  # the run's first frame has no earlier neighbours
    assert support[(15, 57)] == (6, -1)
    assert support[(25, 48)][0] == 0 and support[(20, 45)][0] == 1
    accepted = {p for p, (s, _) in support.items() if s >= 4}
    assert {i for i, _ in accepted} == set(range(1, 9)) | set(range(13, 19))


# ---------------------------------------------------------------------------- config

def params_with(*overrides: str):
    """The params of ``variants=revisits`` (the ablation plus the revisits variant) with ``overrides``."""
    return validate_params(OmegaConf.create(compose_yaml(["variants=revisits", *overrides],
                                                         config_dir=REPO / "conf")))


def test_the_revisits_variant_is_validated_with_clear_errors():
    params = params_with()
    assert params.variants.revisits.pairs.revisits.enabled
    assert not params.variants.semantic.pairs.revisits.enabled  # the paper's rows search none
    assert params.variants.revisits.keypoints == "static"
    key = "variants.revisits.pairs.revisits"
    with pytest.raises(ConfigError, match=rf"{key}.top_n: expected an integer >= 1, got 0 \(int\)"):
        params_with(f"{key}.top_n=0")
    with pytest.raises(ConfigError, match=rf"{key}: unknown key 'topn'"):
        params_with(f"+{key}.topn=3")
    with pytest.raises(ConfigError, match=rf"{key}.min_gap: expected at least the window's reach"):
        params_with(f"{key}.min_gap=8")  # temporal.max_k is 10
    with pytest.raises(ConfigError, match=rf"{key}.min_support: .* accepts nothing"):
        params_with(f"{key}.min_support=7")
    with pytest.raises(ConfigError, match="method=window"):
        pairs.load_conf({"method": "exhaustive", "revisits": {"enabled": True}})


# ---------------------------------------------------------------------------- the match stage

def test_match_stage_adds_the_accepted_revisits_and_records_every_candidate(street, tmp_path, monkeypatch):
    from stages import match, pair

    names, feats = street
    monkeypatch.chdir(tmp_path)
    seq = tmp_path / "data" / "sequence"
    seq.mkdir(parents=True)
    write_sequence_meta(seq, names, CAMERA, {}, {})
    (tmp_path / "features" / "static").mkdir(parents=True)
    artifacts.write_features(tmp_path / "features" / "static" / "features.h5", feats)
    key = "variants.revisits.pairs.revisits"
    params = params_with("executor.workers=1", "temporal.k=2", "temporal.max_k=null",
                         *(f"{key}.{k}={v}" for k, v in CONF.items() if k != "enabled"))
    for variant in ("revisits", "semantic"):
        pair.main(params, [variant])
        match.main(params, [variant])
    out = tmp_path / "matches" / "revisits"
    summary = json.loads((out / "summary.json").read_text())
    record = artifacts.read_revisits(out / artifacts.REVISITS)
    assert set(record) == set(revisits.RECORD_KEYS)
    assert summary["revisits"]["num_accepted"] == len(record["accepted"]) >= 10
    assert summary["revisits"]["pairs"] == [e["pair"] for e in record["accepted"]]
    window = artifacts.read_pairs(artifacts.pairs_dir("revisits") / artifacts.PAIRS)
    assert summary["num_pairs"] == len(window) + len(record["accepted"]) == summary["num_listed_pairs"] \
        + summary["revisits"]["num_accepted"]
    written = artifacts.read_matches(out / artifacts.MATCHES)
    assert set(written) == set(window) | {tuple(e["pair"]) for e in record["accepted"]}
    for e in record["accepted"]:
        assert len(written[tuple(e["pair"])]["matches"]) == e["num_inliers"]
    # a variant without revisits: its window pairs only, no revisit record
    plain = tmp_path / "matches" / "semantic"
    assert "revisits" not in json.loads((plain / "summary.json").read_text())
    assert not (plain / artifacts.REVISITS).exists()
    assert set(artifacts.read_matches(plain / artifacts.MATCHES)) == set(window)
