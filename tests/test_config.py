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


@pytest.mark.parametrize("kind, content, message", [
    ("folder", None, r"is a folder, not a config file"),
    ("png", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", r"a PNG image, not a YAML config file"),
    ("latin-1", "ekf:\n  acc_rot: 0.02  # réglé\n".encode("latin-1"),
     r"not a YAML config file: not UTF-8 text \(byte 0xe9 at offset 25\)"),
    ("binary", bytes([0x7f, 0x45, 0x4c, 0x46, 0x02, 0x01, 0x01, 0x00, 0xff]),
     r"not a YAML config file: not UTF-8 text \(byte 0xff at offset 8\)"),
])
def test_config_file_that_is_not_yaml_text_names_the_file(tmp_path, kind, content, message):
    path = tmp_path / "cfg.yaml"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(ConfigError, match=str(path).replace(".", r"\.") + ": " + message):
        load_config([path])


def test_e_notation_numbers_in_files_and_overrides(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("ekf:\n  acc_trans: 2E-3\n  gate_sigma: 25e-1\ncandidates:\n  elim_frames: 1e1\n")
    cfg = load_config([f], ["ekf.acc_rot=1e-3", "region.t_T=5e-1", "candidates.max_candidates=1.6e1"])
    assert (cfg.ekf.acc_rot, cfg.ekf.acc_trans, cfg.ekf.gate_sigma) == (0.001, 0.002, 2.5)
    assert cfg.region.t_T == 0.5
    assert cfg.candidates.elim_frames == 10 and isinstance(cfg.candidates.elim_frames, int)
    assert cfg.candidates.max_candidates == 16
    # What Python's float() reads, also quoted
    assert load_config(overrides=['ekf.acc_rot="2.5e-2"']).ekf.acc_rot == 0.025
    with pytest.raises(ConfigError, match=r"'candidates.elim_frames' must be an integer, got 1.5"):
        load_config(overrides=["candidates.elim_frames=15e-1"])


def test_every_integer_key_has_an_upper_bound():
    import dataclasses
    import typing

    for section in dataclasses.fields(Config):
        tp = typing.get_type_hints(Config)[section.name]
        if not dataclasses.is_dataclass(tp):
            continue
        hints = typing.get_type_hints(tp)
        for f in dataclasses.fields(tp):
            if hints[f.name] is int:
                key = f"{section.name}.{f.name}"
                hi = f.metadata["hi"]
                assert hi is not None, key
                with pytest.raises(ConfigError, match=rf"'{key}' must be <= {hi}"):
                    load_config(overrides=[f"{key}={hi + 1}"])


def test_candidate_slots_bounded():
    with pytest.raises(ConfigError, match=r"'candidates.max_candidates' must be <= 64, got 1000000"):
        load_config(overrides=["candidates.max_candidates=1000000"])
    with pytest.raises(ConfigError, match=r"'candidates.max_candidates' must be >= 4"):
        load_config(overrides=["candidates.max_candidates=3"])  # the initialisation's 4 r_y solutions


def test_lost_after_is_a_validated_key():
    assert Config().candidates.lost_after == 50
    assert load_config(overrides=["candidates.lost_after=5"]).candidates.lost_after == 5
    with pytest.raises(ConfigError, match=r"'candidates.lost_after' must be >= 1"):
        load_config(overrides=["candidates.lost_after=0"])


def test_stature_range_must_be_ordered():
    with pytest.raises(ConfigError, match="init.stature_min"):
        Config().replace(**{"init.stature_min": 2.0, "init.stature_max": 1.5})
