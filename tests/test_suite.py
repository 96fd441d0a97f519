"""The randomised benchmark: the scene generator (geometry only) and eval_suite on two tiny scenes."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from torchtrack.cli import eval_suite
from torchtrack.config import Config
from torchtrack.synth.random_scenes import (EVALUATION_SEEDS, LIMITS, PATH_KINDS, TUNING_SEEDS, random_scenario,
                                            scenario_hash, scene_problems, write_yaml)
from torchtrack.synth.scenarios import load_scenario

SEEDS = list(TUNING_SEEDS) + list(EVALUATION_SEEDS)


@pytest.fixture(scope="module")
def drawn():
    return {s: random_scenario(s) for s in SEEDS}


def _height(p: dict) -> float:
    return p["body"]["leg_len"] + p["model"]["torso_h"] + p["model"]["neck"] + p["model"]["head_h"]


def test_every_scene_of_both_sets_is_valid(drawn):
    for seed, d in drawn.items():
        sc = load_scenario(d)
        assert scene_problems(sc) == [], seed


def test_drawn_parameters_within_the_limits(drawn):
    sizes = set()
    for seed, d in drawn.items():
        cam, tgt = d["camera"], d["people"][0]
        assert LIMITS["camera_height"][0] <= cam["height"] <= LIMITS["camera_height"][1]
        assert 0.0 <= cam["tilt_deg"] <= 25.0
        assert 0.08 <= cam["baseline"] <= 0.25
        assert 1.1 - 1e-3 <= _height(tgt) <= 2.0 + 1e-3, seed
        speeds = [s["speed"] for s in tgt["segments"]]
        assert max(speeds) <= 1.8 * 1.2 + 1e-6 and max(speeds) >= 0.3 * 0.8 - 1e-6
        assert 0 <= len(d["people"]) - 1 <= 3
        kind = d["name"].split("-", 1)[1]
        lo, hi = LIMITS["wander_frames"] if kind == "wander" else LIMITS["frames"]
        assert lo <= d["frames"] <= hi
        w, h = d["image"]["width"], d["image"]["height"]
        assert 320 <= w <= 640 and 240 <= h <= 480
        sizes.add((w, h))
    assert len(sizes) >= 3


def test_all_path_kinds_and_passers_occur(drawn):
    kinds = {d["name"].split("-", 1)[1] for s, d in drawn.items() if s in TUNING_SEEDS}
    assert kinds == set(PATH_KINDS)
    passers = {len(d["people"]) - 1 for d in drawn.values()}
    assert passers == {0, 1, 2, 3}


def test_target_depth_and_view_at_every_frame(drawn):
    # Independently of scene_problems: the torso centre's camera depth from the scenario's own camera.
    import torch

    from torchtrack.camera import project, transform_points, rigid_inverse

    for seed in list(TUNING_SEEDS)[:30]:
        sc = load_scenario(drawn[seed])
        cam = sc.camera()
        p = next(q for q in sc.scene.people if q.id == sc.target)
        xyz = torch.tensor(np.array([p.state(k, sc.scene.fps)[3:6] for k in range(sc.frames)]),
                           dtype=torch.float32)
        pc = transform_points(rigid_inverse(cam.Q_cw[0]), xyz)
        assert bool((pc[:, 2] > 1.5).all() and (pc[:, 2] < 7.0).all()), seed
        uv = project(cam, pc[None])[0]
        assert bool((uv[:, 0] > 0).all() and (uv[:, 0] < sc.width).all()), seed
        assert bool((uv[:, 1] > 0).all() and (uv[:, 1] < sc.height).all()), seed


def test_deterministic_by_seed():
    a, b = random_scenario(7), random_scenario(7)
    assert a == b and scenario_hash(a) == scenario_hash(b)
    assert random_scenario(8) != a


def test_limits_are_honoured():
    d = random_scenario(5, passers=(0, 0), frames=(20, 20))
    assert len(d["people"]) == 1
    assert d["frames"] == 20 or d["name"].endswith("wander")
    with pytest.raises(TypeError):
        random_scenario(5, speedd=(1, 2))


def test_model_keys_kept_at_default_on_request():
    from torchtrack.config import ModelConfig

    d = random_scenario(11, scale_model=False)
    m = ModelConfig()
    assert d["people"][0]["model"]["torso_h"] == pytest.approx(m.torso_h)
    assert scene_problems(load_scenario(d)) == []


def test_yaml_round_trip(tmp_path):
    d = random_scenario(1003)
    path = write_yaml(d, tmp_path / f"{d['name']}.yaml")
    a, b = load_scenario(d), load_scenario(path)
    assert a.spec == b.spec
    assert a.scene.people[0].state(17, a.scene.fps).tolist() == b.scene.people[0].state(17, b.scene.fps).tolist()


def test_scene_problems_finds_bad_scenes():
    d = random_scenario(2)
    d["people"][0]["start"] = [30.0, 3.0]           # far outside the view
    assert any("image" in p for p in scene_problems(load_scenario(d)))
    d = random_scenario(2)
    d["people"].append(dict(d["people"][0], id=9))  # a twin walking through the target
    assert any("close" in p for p in scene_problems(load_scenario(d)))


def test_targets_by_hand():
    good = {"rmse_m": 0.03, "heading_median_deg": 4.0, "correct_share": 0.97, "track_failure": False}
    bad = {"rmse_m": 0.4, "heading_median_deg": 80.0, "correct_share": 0.0, "track_failure": True}
    t = {x["target"]: x["pass"] for x in eval_suite.check_targets([good] * 9 + [bad])}
    assert t["median position RMSE <= 5 cm"] and t["median correct share >= 0.90"]
    assert t["90th percentile of position RMSE <= 10 cm"]    # 6.7 cm: the 90th percentile interpolates
    assert t["heading median <= 10 deg in >= 90 % of the scenes"]
    assert not t["track failure in <= 2 % of the scenes"]
    t = {x["target"]: x["pass"] for x in eval_suite.check_targets([good] * 8 + [bad] * 2)}
    assert t["median position RMSE <= 5 cm"]
    assert not t["90th percentile of position RMSE <= 10 cm"]
    assert not t["heading median <= 10 deg in >= 90 % of the scenes"]
    assert not t["correct share >= 0.75 in >= 90 % of the scenes"]
    assert all(eval_suite.check_targets([good] * 10)[i]["pass"] for i in range(len(eval_suite.TARGETS)))


def test_silent_failures_and_false_alarms_by_hand():
    base = {"rmse_m": 0.03, "heading_median_deg": 4.0, "correct_share": 0.97}
    fine = dict(base, track_failure=False, verdict="tracked")
    silent = dict(base, track_failure=True, verdict="tracked")
    declared = dict(base, track_failure=True, verdict="lost")
    alarm = dict(base, track_failure=False, verdict="lost")
    d = eval_suite.distribution([fine, silent, declared, alarm, alarm])
    assert d["track_failure"]["n"] == 2 and d["track_failure"]["silent"] == 1
    assert d["declared"] == {"tracked": 2, "lost": 3, "failed_to_start": 0, "false_alarms": 2}
    assert "2 on scenes without a track failure" in eval_suite.distribution_table(d)
    t = {x["target"]: x["pass"] for x in eval_suite.check_targets([fine, declared, alarm])}
    assert t["no track failure silent (each declared lost or failed to start by the tool)"]
    t = {x["target"]: x["pass"] for x in eval_suite.check_targets([fine, silent])}
    assert not t["no track failure silent (each declared lost or failed to start by the tool)"]


def test_eval_suite_on_two_tiny_scenes(tmp_path, capsys):
    args = ["--n", "2", "--seed", "3", "--frames", "6", "--size", "128x96", "--cache", str(tmp_path / "cache"),
            "--quiet", "--threads", "1", "--dump-yaml", str(tmp_path / "yaml")]
    assert eval_suite.main(args + ["--json", str(tmp_path / "a.json")]) == 0
    out = capsys.readouterr().out
    assert "Targets:" in out and "Worst 2 scenes" in out and "--scenario" in out
    a = json.loads((tmp_path / "a.json").read_text())
    assert a["seeds"] == [3, 4] and len(a["scenes"]) == 2
    for e in a["scenes"].values():
        for key in ("rmse_m", "heading_median_deg", "survival", "correct_share", "candidate_choice", "lost_share",
                    "track_failure", "failure_frame", "seed", "hash"):
            assert key in e
        assert e["size"] == [128, 96] and e["scene_frames"] == 6 and e["render_seconds"] > 0
        assert len(e["positions_m"]) == len(e["errors_m"]) == len(e["flags"]) and len(e["positions_m"][0]) == 3
        assert len(e["headings_deg"]) == len(e["true_headings_deg"]) == len(e["errors_m"])
        assert len(e["reported_slots"]) == len(e["errors_m"])
        assert all(0 <= k < Config().candidates.max_candidates for k in e["reported_slots"])
        head = np.abs((np.subtract(e["headings_deg"], e["true_headings_deg"]) + 180) % 360 - 180)
        assert np.median(head[-e["scored_frames"]:]) == pytest.approx(e["heading_median_deg"], abs=0.02)
    assert {t["target"] for t in a["targets"]} == {t[0] for t in eval_suite.TARGETS}
    assert len(list((tmp_path / "cache").glob("*.npz"))) == 2
    assert len(list((tmp_path / "yaml").glob("*.yaml"))) == 2
    # Again from the cache: nothing rendered, the same figures.
    assert eval_suite.main(args + ["--json", str(tmp_path / "b.json")]) == 0
    b = json.loads((tmp_path / "b.json").read_text())
    for name, e in b["scenes"].items():
        assert e["render_seconds"] is None
        assert e["rmse_m"] == pytest.approx(a["scenes"][name]["rmse_m"], abs=1e-9)
        assert e["correct_share"] == a["scenes"][name]["correct_share"] or (
            e["correct_share"] is None and a["scenes"][name]["correct_share"] is None)
    # The same two scenes as two runs side by side (one scene each), merged: the report of both.
    parts = []
    for seed in ("3", "4"):
        part = [*args, "--json", str(tmp_path / f"part{seed}.json")]
        part[1], part[3] = "1", seed
        assert eval_suite.main(part) == 0
        parts.append(str(tmp_path / f"part{seed}.json"))
    capsys.readouterr()
    assert eval_suite.main(["--merge", *parts, "--json", str(tmp_path / "m.json"),
                            "--markdown", str(tmp_path / "m.md")]) == 0
    assert "## Suite: seeds 3-4 (2 scenes)" in capsys.readouterr().out
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["seeds"] == [3, 4] and list(m["scenes"]) == list(a["scenes"]) and len(m["commands"]) == 2
    # (the parts' scenes, each tracked alone, need not equal the batch of two to the bit: the merge is
    # checked against the figures of the parts' own scenes)
    both = [json.loads(Path(p).read_text())["scenes"] for p in parts]
    assert m["scenes"] == {**both[0], **both[1]}
    ref = json.loads(json.dumps(eval_suite.plain_json(eval_suite.distribution([*both[0].values(), *both[1].values()]))))
    assert m["distribution"] == ref
    assert "| scene |" in (tmp_path / "m.md").read_text()
    # A scene in two parts, or a file that is not a report, is refused with the file's name.
    assert eval_suite.main(["--merge", parts[0], parts[0]]) == 2
    assert f"{parts[0]}: scene" in capsys.readouterr().err
    (tmp_path / "x.json").write_text("[1, 2]")
    assert eval_suite.main(["--merge", str(tmp_path / "x.json")]) == 2
    assert "x.json: not a report" in capsys.readouterr().err
    (tmp_path / "empty.json").write_text('{"scenes": {}}')
    assert eval_suite.main(["--merge", str(tmp_path / "empty.json")]) == 2
    assert "empty.json: not a report" in capsys.readouterr().err


def test_cache_file_written_under_a_name_of_its_own(tmp_path, monkeypatch):
    # Two runs that share a cache may render the same scene at once: each writes a temporary file
    # named after its process, so neither replaces or deletes the other's half-written one.
    import os

    import torch

    from torchtrack.cli.eval_scenarios import Rendered

    sc = load_scenario(eval_suite.suite_scenes(3, 1, frames=3, size=(128, 96))[0])
    r = Rendered(sc, "cpu", progress=False)
    written, real = [], np.savez_compressed
    monkeypatch.setattr(np, "savez_compressed", lambda f, **kw: (written.append(f), real(f, **kw)))
    other = tmp_path / f"scene.npz.{os.getpid() + 1}.tmp.npz"
    other.write_bytes(b"another run, half-way")
    r.save(tmp_path / "scene.npz")
    assert str(os.getpid()) in written[0].name and written[0] != other
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["scene.npz", other.name])
    assert other.read_bytes() == b"another run, half-way"
    back = Rendered.load(tmp_path / "scene.npz", sc, "cpu")
    assert torch.equal(back.left, r.left) and torch.equal(back.right, r.right)


def test_bad_arguments():
    assert eval_suite.main(["--n", "0"]) == 2
