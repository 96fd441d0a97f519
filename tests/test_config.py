"""The typed configuration: defaults, YAML files, overrides and their errors."""
from pathlib import Path

import pytest
import yaml

from torchtrack.config import Config, ConfigError, config_to_dict, load_config, resolve_device

ROOT = Path(__file__).resolve().parents[1]


def test_default_yaml_equals_the_dataclass_defaults():
    data = yaml.safe_load((ROOT / "configs" / "default.yaml").read_text())
    assert data == config_to_dict(Config())
    assert load_config([ROOT / "configs" / "default.yaml"]) == Config()


def test_config_is_frozen():
    cfg = Config()
    with pytest.raises(Exception):
        cfg.ekf.acc_rot = 1.0  # type: ignore[misc]


def test_override_from_command_line_and_file(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("ekf:\n  acc_rot: 0.05\nmatching:\n  sad_window: 9\n")
    cfg = load_config([f], ["ekf.acc_rot=0.02", "state.free=[ry, tx, tz]"])
    assert cfg.ekf.acc_rot == 0.02  # the command line wins over the file
    assert cfg.matching.sad_window == 9
    assert cfg.state.free == ("ry", "tx", "tz")
    assert cfg.ekf.acc_trans == Config().ekf.acc_trans


def test_replace_validates():
    cfg = Config().replace(**{"region.t_T": 0.3})
    assert cfg.region.t_T == 0.3
    with pytest.raises(ConfigError, match="region.t_T"):
        Config().replace(**{"region.t_T": 1.5})


@pytest.mark.parametrize("override, message", [
    ("ekf.acc_rott=0.1", r"unknown config key 'ekf.acc_rott'; did you mean 'ekf.acc_rot'"),
    ("acc_rot=0.1", r"did you mean 'ekf.acc_rot'"),
    ("ekf.acc_rot=-1", r"'ekf.acc_rot' must be >= 0"),
    ("ekf.acc_rot=fast", r"'ekf.acc_rot' must be a number"),
    ("matching.sad_window=2.5", r"'matching.sad_window' must be an integer"),
    ("matching.sad_window=8", r"'matching.sad_window' must be odd"),
    ("matching.subpixel=1", r"'matching.subpixel' must be true or false"),
    ("region.prior=grid", r"'region.prior' must be one of"),
    ("state.free=[ry, qq]", r"'state.free' must be one of"),
    ("device=tpu", r"'device' must be one of"),
    ("ekf.acc_rot", r"must look like key=value"),
])
def test_bad_overrides_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(overrides=[override])


def test_bad_file_names_the_file(tmp_path):
    f = tmp_path / "bad.yaml"
    f.write_text("ekf:\n  acc_rott: 0.05\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: unknown config key 'ekf.acc_rott'"):
        load_config([f])
    with pytest.raises(ConfigError, match="config file not found"):
        load_config([tmp_path / "missing.yaml"])
    g = tmp_path / "list.yaml"
    g.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="list.yaml: a config file must hold a mapping"):
        load_config([g])


def test_device_resolution():
    assert resolve_device(Config()).type == "cpu"
    assert resolve_device(Config().replace(device="auto")).type in ("cpu", "cuda")
