from pathlib import Path

import pytest
import yaml

from drivesfm import features, mapping, matching, pairs, road, segmentation
from drivesfm.segmentation import onnx_model
from drivesfm.config import ConfigError, compose_yaml, merge

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"


def compose(*overrides):
    return yaml.safe_load(compose_yaml(list(overrides), config_dir=CONF))


def test_params_yaml_is_the_composition_of_conf():
    """dvc repro reads params.yaml as committed; it must equal what dvc exp run would write."""
    assert (REPO / "params.yaml").read_text() == compose_yaml(config_dir=CONF), \
        "params.yaml is out of sync with conf/: run `make params`"


def test_one_window_key_drives_every_windowed_variant():
    cfg = compose("temporal.k=7")
    windowed = [v for v in cfg["variants"].values() if v["pairs"]["method"] == "window"]
    assert len(windowed) == 3 and all(v["pairs"]["k"] == 7 for v in windowed)
    assert cfg["variants"]["baseline"]["pairs"] == {"method": "exhaustive", "k": None}


def test_default_ablation_has_the_three_variants_and_moving():
    cfg = compose()
    assert list(cfg["variants"]) == ["baseline", "temporal", "semantic", "moving"]
    assert cfg["variants"]["semantic"]["keypoints"] == "static"  # the reference: policy all
    assert cfg["variants"]["moving"]["keypoints"] == "moving"
    assert cfg["dataset"]["name"] == "synthetic" and cfg["segment"]["backend"] == "labels"


@pytest.mark.parametrize("dataset", ["kitti_odometry", "kitti360"])
def test_real_datasets_default_to_the_onnx_network(dataset):
    cfg = compose(f"dataset={dataset}")
    assert cfg["segment"]["backend"] == "onnx"
    assert compose(f"dataset={dataset}", "segment=labels")["segment"]["backend"] == "labels"


def test_revisits_variant_is_the_ablation_plus_one():
    """`variants=revisits`: the four variants unchanged, and the semantic one with verified revisits."""
    base, cfg = compose()["variants"], compose("variants=revisits")["variants"]
    assert list(cfg) == [*base, "revisits"] and all(cfg[v] == base[v] for v in base)
    revisits = cfg["revisits"]
    assert revisits["keypoints"] == "static" and revisits["pairs"]["revisits"]["enabled"] is True
    assert {k: v for k, v in revisits["pairs"].items() if k != "revisits"} == base["semantic"]["pairs"]
    assert all("revisits" not in base[v]["pairs"] for v in base)


def test_variant_can_be_removed_from_a_sweep():
    assert list(compose("~variants.baseline")["variants"]) == ["temporal", "semantic", "moving"]


@pytest.mark.parametrize("module,group", [(features, "features"), (matching, "matching"),
                                          (mapping, "mapper"), (road, "road")])
def test_conf_groups_match_code_defaults(module, group):
    """Presets may only set keys the code knows; the default preset restates the code defaults,
    value by value, nested ones too (a user reads the preset and sees what runs)."""
    cfg = compose()[group]
    merge(module.default_conf, cfg, where=group, rules=getattr(module, "rules", None))  # known keys only
    differ = differing_keys(cfg, module.default_conf, group)
    assert not differ, f"conf/{group} preset and {module.__name__}.default_conf differ: {differ}"


def differing_keys(preset, default, where: str) -> list[str]:
    """Keys (dotted) whose preset value is not the code default's, or that only one of them has."""
    if isinstance(preset, dict) and isinstance(default, dict):
        return [k for key in sorted(set(preset) | set(default), key=str)
                for k in (differing_keys(preset[key], default[key], f"{where}.{key}")
                          if key in preset and key in default else [f"{where}.{key}"])]
    same = list(preset) == list(default) if isinstance(default, (list, tuple)) and isinstance(
        preset, (list, tuple)) else preset == default
    return [] if same else [f"{where}: {preset!r} != {default!r}"]


def test_differing_keys_names_each_difference():
    assert differing_keys({"a": 1, "b": {"c": [1, 2]}}, {"a": 1, "b": {"c": (1, 2)}}, "g") == []
    assert differing_keys({"a": 1, "b": {"c": 2}}, {"a": 1.5, "b": {"c": 2, "d": 0}}, "g") == [
        "g.a: 1 != 1.5", "g.b.d"]


def test_unknown_key_is_an_error_naming_it():
    with pytest.raises(ConfigError, match="max_num_feature"):
        merge(features.default_conf, {"max_num_feature": 10}, where="features")
    with pytest.raises(ConfigError, match="verification"):
        merge(matching.default_conf, {"verification": {"max_eror": 1}}, where="matching")
    with pytest.raises(ConfigError):
        pairs.make_pairs(["a", "b"], {"metod": "window"})


@pytest.mark.parametrize("preset", ["labels", "espnetv2", "penet"])
def test_segment_presets_restate_every_key(preset):
    """Each preset sets every key of the segment group (and of its ONNX model description)."""
    cfg = compose(f"segment={preset}")["segment"]
    assert set(cfg) == set(segmentation.default_conf)
    segmentation.load_conf(cfg)
    if cfg["onnx"] is not None:
        assert set(cfg["onnx"]) == set(onnx_model.default_conf)
@pytest.mark.parametrize("dataset", ["synthetic", "kitti_odometry", "kitti360"])
def test_every_dataset_has_a_camera_height_equal_to_its_code_default(dataset):
    from drivesfm.datasets import dataset_module

    cfg = compose(f"dataset={dataset}")["dataset"]
    assert cfg["camera_height"] == dataset_module(dataset).default_conf["camera_height"] > 0


@pytest.mark.parametrize("dataset", ["video", "images"])
def test_own_drive_presets_restate_the_code_defaults(dataset):
    """conf/dataset/{video,images}.yaml list every key (nested camera and ground truth too) with the
    code's default: a user reads the preset and sees everything there is to set."""
    from drivesfm.datasets import dataset_module

    cfg = compose(f"dataset={dataset}")["dataset"]
    assert cfg == dataset_module(dataset).default_conf
    assert compose(f"dataset={dataset}")["segment"]["backend"] == "onnx"


@pytest.mark.parametrize("args, message", [
    (["dataset=kitti"], "error: dataset=kitti: no such preset in conf/dataset/; choose one of images, kitti360, "
                        "kitti_odometry, synthetic, video (params.yaml not written)"),
    (["temporl.k=3"], "error: temporl.k: no such key in conf/"),
    (["temporal.k=2.7"], "error: temporal.k: expected an integer >= 1, got 2.7 (float) (params.yaml not written)"),
    ([f"~variants.{v}" for v in ("baseline", "temporal", "semantic", "moving")],
     "error: variants: no variant left; at least one is needed"),
])
def test_make_params_errors_are_one_line_and_write_nothing(tmp_path, args, message):
    """`python -m drivesfm.params` (make params) on bad overrides: one line naming the key or choice,
    no traceback, params.yaml untouched; --help is a usage text."""
    import shutil
    import subprocess
    import sys

    from conftest import REPO

    shutil.copytree(REPO / "conf", tmp_path / "conf")
    (tmp_path / "params.yaml").write_text("untouched\n")
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(REPO)}
    proc = subprocess.run([sys.executable, "-m", "drivesfm.params", *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True)
    assert proc.returncode != 0 and proc.stderr.strip().startswith(message), proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr
    assert (tmp_path / "params.yaml").read_text() == "untouched\n"
    usage = subprocess.run([sys.executable, "-m", "drivesfm.params", "--help"], cwd=tmp_path, env=env,
                           capture_output=True, text=True)
    assert usage.returncode == 0 and usage.stdout.startswith("usage: python -m drivesfm.params")
