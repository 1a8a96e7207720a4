"""The whole params.yaml is checked at the door: each error names the key as typed and the value."""
from pathlib import Path

import pytest
import yaml
from omegaconf import OmegaConf

from drivesfm import config
from drivesfm import params as param_file
from drivesfm.config import ConfigError, compose_yaml

REPO = Path(__file__).resolve().parents[1]


def check(*overrides):
    return param_file.validate_params(OmegaConf.create(compose_yaml(list(overrides), config_dir=REPO / "conf")))


def test_the_committed_params_are_valid():
    check()
    param_file.validate_params(OmegaConf.load(REPO / "params.yaml"))


@pytest.mark.parametrize("override,message", [
    ("temporal.k=2.7", "temporal.k: expected an integer >= 1, got 2.7 (float)"),
    ("temporal.k=abc", "temporal.k: expected an integer >= 1, got 'abc' (str)"),
    ("temporal.k=0", "temporal.k: expected an integer >= 1, got 0 (int)"),
    ("seed=abc", "seed: expected an integer >= 0, got 'abc' (str)"),
    ("dataset.num_frames=abc", "dataset.num_frames: expected an integer >= 1, got 'abc' (str)"),
    ("features.max_num_features=0", "features.max_num_features: expected an integer >= 1, got 0"),
    ("segment.dilation=-1", "segment.dilation: expected an integer >= 0, got -1 (int)"),
    ("+refine.KA.bogus=1", "refine.KA: unknown key 'bogus' (allowed keys: apply, bound,"),
    ("refine.BA.loss.name=l2", "refine.BA.loss.name: expected one of cauchy, huber, soft_l1, trivial"),
    ("refine.enabled=yes", "refine.enabled: expected true or false, got 'yes' (str)"),
    ("matching.max_ratio=1.5", "matching.max_ratio: expected a number > 0 and <= 1, got 1.5"),
    ("segment.classes=[cars]", "segment.classes: expected a list of Cityscapes class names"),
    ("variants.temporal.keypoints=moved", "variants.temporal.keypoints: expected one of all, static, moving"),
    ("evaluation.min_frames=2", "evaluation.min_frames: expected an integer >= 3, got 2"),
    ("evaluation.alignment=sim4", "evaluation.alignment: expected one of sim3, se3_road_scale, se3_path_length"),
    ("dataset.camera_height=0", "dataset.camera_height: expected a number > 0, got 0 (int)"),
    ("road.window=-1", "road.window: expected an integer >= 0, got -1 (int)"),
    ("road.scale_method=mean", "road.scale_method: expected one of trajectory, median, got 'mean'"),
    ("road.classes=[rood]", "road.classes: expected a list of 1+ Cityscapes class names"),
    ("road.ransac.threshold=0", "road.ransac.threshold: expected a number > 0, got 0 (int)"),
    ("+road.surface.bogus=1", "road.surface: unknown key 'bogus' (allowed keys: enabled,"),
    ("+road.drift.bogus=1", "road.drift: unknown key 'bogus' (allowed keys: enabled,"),
    ("road.drift.smoothness=-1", "road.drift.smoothness: expected a number >= 0, got -1 (int)"),
    ("road.drift.prior=0", "road.drift.prior: expected a number > 0, got 0 (int)"),
    ("road.drift.enabled=maybe", "road.drift.enabled: expected true or false, got 'maybe' (str)"),
    ("mapper.chunks.length=-1", "mapper.chunks.length: expected an integer >= 0, got -1 (int)"),
    ("mapper.chunks.align=poses", "mapper.chunks.align: expected one of points, centres"),
])
def test_bad_values_are_named_with_the_key_typed(override, message):
    with pytest.raises(ConfigError) as err:
        check(override)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("override,message", [
    ("segment.onnx.sink_upsampling=yes", "segment.onnx.sink_upsampling: expected true or false, got 'yes' (str)"),
    ("segment.onnx.allow_spinning=3", "segment.onnx.allow_spinning: expected true or false, got 3 (int)"),
    ("segment.onnx.conv_transpose_as_conv=0.5",
     "segment.onnx.conv_transpose_as_conv: expected true or false, got 0.5 (float)"),
    ("segment.onnx.input_scale=abc", "segment.onnx.input_scale: expected a number"),
])
def test_segmentation_speed_options_are_checked_at_the_door(override, message):
    with pytest.raises(ConfigError) as err:
        check("dataset=kitti_odometry", override)
    assert message in str(err.value)


def test_the_window_is_reported_as_typed_not_as_the_variants_copy():
    with pytest.raises(ConfigError, match=r"^temporal\.k:"):
        check("temporal.k=2.7")


def test_kitti_sequence_given_as_a_number_is_formatted():
    params = check("dataset=kitti_odometry", "dataset.sequence=6")
    assert params.dataset.sequence == "06"
    with pytest.raises(ConfigError, match="dataset.sequence: expected a two-digit sequence such as 06"):
        check("dataset=kitti_odometry", "dataset.sequence=123")


def test_cross_key_checks_run_at_the_door_too():
    with pytest.raises(ConfigError, match="dataset.last: 2 is before dataset.first = 5"):
        check("dataset=kitti_odometry", "dataset.first=5", "dataset.last=2")
    with pytest.raises(ConfigError, match="variants.temporal.pairs.k is required for method=window"):
        check("variants.temporal.pairs.k=null")
    with pytest.raises(ConfigError, match="refine.KA.loss.params: cauchy takes one positive scale"):
        check("refine.KA.loss.params=[1,2]")
    with pytest.raises(ConfigError, match="mapper.chunks.overlap: 40 must be below mapper.chunks.length = 40"):
        check("mapper.chunks.length=40", "mapper.chunks.overlap=40")
    check("mapper.chunks.length=0", "mapper.chunks.overlap=40")  # chunking off: the overlap is unused
    with pytest.raises(ConfigError, match="road.surface.max_range_m: 1 is not above road.surface.min_range_m = 2.0"):
        check("road.surface.max_range_m=1")


@pytest.mark.parametrize("dataset", ["kitti_odometry", "kitti360"])
def test_every_dataset_checks_its_camera_height(dataset):
    assert check(f"dataset={dataset}").dataset.camera_height > 0
    with pytest.raises(ConfigError, match="dataset.camera_height: expected a number > 0, got -1.6"):
        check(f"dataset={dataset}", "dataset.camera_height=-1.6")


def test_unknown_and_missing_top_level_keys():
    tree = yaml.safe_load((REPO / "params.yaml").read_text())
    with pytest.raises(ConfigError, match="unknown top-level key"):
        param_file.validate_params({**tree, "mapping": {}})
    del tree["refine"]
    with pytest.raises(ConfigError, match="no refine section"):
        param_file.validate_params(tree)


def test_every_group_has_rules_only_for_keys_it_has():
    """A rule for a key the defaults do not have is a typo; each group's rules are checked here."""
    import importlib

    def walk(defaults, rules, where):
        for key, rule in rules.items():
            assert key in defaults, f"{where}.{key}: rule without a default"
            if isinstance(rule, dict):
                walk(defaults[key], rule, f"{where}.{key}")

    walk(param_file.default_conf, param_file.rules, "")
    for group, module in param_file.GROUPS.items():
        mod = importlib.import_module(module)
        if hasattr(mod, "rules") and hasattr(mod, "default_conf"):
            walk(mod.default_conf, mod.rules, group)


def test_rules_accept_what_they_should():
    assert config.integer(min=1)(3, "k") == 3
    assert config.number(above=0)(1, "x") == 1  # an int where a float is expected
    with pytest.raises(ConfigError, match="k: expected an integer, got True"):
        config.integer()(True, "k")
    with pytest.raises(ConfigError, match="x: expected a number, got nan"):
        config.number()(float("nan"), "x")
    assert config.optional(config.integer())(None, "k") is None
    merged = config.merge({"a": 1, "b": {"c": 0.5}}, {"b": {"c": 2}}, where="g")
    assert merged.b.c == 2 and merged.a == 1
