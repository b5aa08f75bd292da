"""The shared config reader checks every value against its field's annotation."""

import pytest
import yaml

from data.config import DatasetConfig, NoiseConfig, ObjectsConfig, from_dict


@pytest.mark.parametrize("raw, message", [
    ({"noise": {"enabled": "no"}}, "cfg.yaml:noise:enabled: expected true or false, got 'no'"),
    ({"noise": {"enabled": 1}}, "cfg.yaml:noise:enabled: expected true or false, got 1"),
    ({"render": {"width": 640.5}}, "cfg.yaml:render:width: expected an integer, got 640.5"),
    ({"render": {"width": True}}, "cfg.yaml:render:width: expected an integer, got True"),
    ({"sets": {"train": {"count": "two"}}}, "cfg.yaml:sets.train:count: expected an integer, got 'two'"),
    ({"objects": {"counts_scale": "0.1"}}, "cfg.yaml:objects:counts_scale: expected a number, got '0.1'"),
    ({"objects": {"root": 3}}, "cfg.yaml:objects:root: expected a string or None, got 3"),
    ({"sampler": {"region": [0.4]}}, "cfg.yaml:sampler:region: expected a list of 2 items, each a number"),
    ({"sampler": {"region": "wide"}}, "cfg.yaml:sampler:region: expected a list of 2 items"),
    ({"noise": True}, "cfg.yaml:noise: expected a mapping for NoiseConfig, got True"),
    ({"seed": None}, "cfg.yaml:seed: expected an integer, got None"),
])
def test_wrong_types_are_errors_naming_section_field_type_and_value(raw, message):
    with pytest.raises(ValueError) as err:
        from_dict(DatasetConfig, raw, "cfg.yaml")
    assert message in str(err.value)


def test_right_types_pass_and_convert():
    cfg = from_dict(DatasetConfig, {
        "objects": {"counts_scale": 1, "root": None},  # an int is a number
        "sampler": {"region": [0.4, 0.5], "table": {"size": [1, 1.0]}},
        "noise": {"enabled": False},
        "sets": {"train": {"count": 3, "views": [0, 4]}},
    }, "cfg.yaml")
    assert cfg.objects == ObjectsConfig(root=None, counts_scale=1)
    assert cfg.sampler.region == (0.4, 0.5) and cfg.sampler.table.size == (1, 1.0)
    assert cfg.noise == NoiseConfig(enabled=False)
    assert cfg.sets["train"].view_indices(10) == [0, 4]


def test_from_yaml_names_the_file(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump({"noise": {"enabled": "no"}}))
    with pytest.raises(ValueError, match=r"bad.yaml:noise:enabled: expected true or false, got 'no' \(str\)"):
        DatasetConfig.from_yaml(path)


def test_grasp_config_goes_through_the_same_checks():
    from grasp.benchmark import config_from_dict

    with pytest.raises(ValueError, match=r"g.yaml:planner:planning_time: expected a number, got 'fast'"):
        config_from_dict({"planner": {"planning_time": "fast"}}, "g.yaml")


def test_shipped_configs_still_read():
    from pathlib import Path

    from grasp.benchmark import load_config
    from recon.reconstruct import ReconConfig

    root = Path(__file__).resolve().parents[2] / "configs"
    for p in sorted((root / "data").glob("*.yaml")):
        DatasetConfig.from_yaml(p)
    for p in sorted((root / "recon").glob("*.yaml")):
        ReconConfig.from_yaml(p)
    for p in sorted((root / "grasp").glob("*.yaml")):
        load_config(p)
