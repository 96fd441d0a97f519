"""init: detect on the renderer's people (slow): HOG and the stereo check on rendered scenes, through batch_track.

The oracle is the renderer's person mask of frame 0: each true person's box is ``init_box`` around
its pixels, and a detected target matches a person when their boxes overlap by at least 0.5
(intersection over union). The figures over many random scenes are ``scripts/eval_detect.py``'s
(docs/notes/2026-12-17-detect-init.md); here a few scenes whose outcome is known.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from torchtrack.cli import batch_track as bt
from torchtrack.cli import evaluate
from torchtrack.cli.eval_detect import score_scene, summarise, truth_boxes
from torchtrack.cli.make_synthetic import write_scenario
from torchtrack.cli.starts import BECAUSE_ASKED, BECAUSE_STILL, BECAUSE_UNSTARTED
from torchtrack.config import Config
from torchtrack.detection import box_overlap
from torchtrack.io import read_dataset
from torchtrack.synth.random_scenes import random_scenario
from torchtrack.synth.scenarios import load_scenario
from torchtrack.synth.sequence import calibration, render_frames

pytestmark = pytest.mark.slow

FAST = ["--quiet", "--set", "candidates.max_candidates=4"]
FRAMES = 3
# Two people standing still (no motion to start from) and a box by the back wall; person 2 on the
# left, so that the targets found (numbered left to right) are not the persons' ids.
STANDING = {"name": "standing", "seed": 5, "frames": FRAMES,
            "props": [{"kind": "box", "position": [1.8, 6.5], "size": [0.8, 1.0, 0.6]}],
            "people": [{"id": 1, "start": [0.8, 5.0], "heading_deg": 90, "speed": 0.0},
                       {"id": 2, "start": [-0.9, 4.0], "heading_deg": 180, "speed": 0.0}]}


def _dataset(root: Path, spec, init: str | None) -> Path:
    path = write_scenario(load_scenario(spec, frames=FRAMES), root, progress=False)
    (path / "init.yaml").unlink()
    if init is not None:
        (path / "init.yaml").write_text(init)
    return path


def _truth(path: Path) -> dict[int, tuple]:
    mask = torch.from_numpy(read_dataset(path).frame_truth(0).mask.astype("int64"))
    return {p: b for p, (b, _) in truth_boxes(mask, Config().detect.min_height).items()}


def _matches(targets: list[dict], truth: dict[int, tuple]) -> torch.Tensor:
    """``(targets, persons)`` overlaps of the targets' boxes with the true persons' boxes."""
    return box_overlap(torch.tensor([t["box"] for t in targets], dtype=torch.float32),
                       torch.tensor(list(truth.values()), dtype=torch.float32))


def test_standing_people_are_found_and_tracked(tmp_path):
    """No init.yaml and nobody moves: each standing person becomes a target, from a box that matches it,
    and is tracked."""
    data = tmp_path / "data"
    path = _dataset(data / "standing", STANDING, None)
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_OK
    s = json.loads((out / "standing" / "summary.json").read_text())
    # The render's sensor noise moves a few dozen background pixels: "motion" that starts no target.
    assert s["detection"]["because"] in (BECAUSE_STILL, BECAUSE_UNSTARTED) and s["detection"]["found"] == 2
    targets = s["targets"]
    assert [(t["id"], t["init"], t["status"]) for t in targets] == [(1, "detect", "tracked"), (2, "detect", "tracked")]
    truth = _truth(path)
    ov = _matches(targets, truth)
    assert ov.shape == (2, 2) and bool((ov.max(1).values >= 0.5).all()), ov
    persons = [list(truth)[int(i)] for i in ov.argmax(1)]
    assert persons == [2, 1]                                  # left to right
    for t in targets:   # the renderer's people are the model's height, 1.70 m
        assert t["detection"]["height_m"] == pytest.approx(1.7, abs=0.15)
        assert 0 <= t["detection"]["frame"] < FRAMES
    # evaluate.py compares each target with the person it was found on, not the person of its id.
    assert evaluate.main([str(out), "--data", str(data), "--json", str(tmp_path / "eval.json"), "--quiet"]) == 0
    report = json.loads((tmp_path / "eval.json").read_text())
    per_target = report["sequences"]["standing"]["targets"]
    assert {tid: v["person"] for tid, v in per_target.items()} == {"1": 2, "2": 1}


def test_init_detect_finds_a_walker(tmp_path):
    """``init: detect`` also where there is motion: the demo's walker, found in its first frames."""
    data = tmp_path / "data"
    path = _dataset(data / "demo", "demo", "init: detect\n")
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_OK
    s = json.loads((out / "demo" / "summary.json").read_text())
    assert s["detection"]["because"] == BECAUSE_ASKED
    (target,) = s["targets"]
    assert target["init"] == "detect" and target["status"] == "tracked"
    assert float(_matches([target], _truth(path))[0, 0]) >= 0.5


# Evaluation seeds measured on 2026-12-17 (scripts/eval_detect.py --n 40 --seed 1000): every clear
# person found, no box on nobody.
SEEDS = (1000, 1001, 1002, 1003)   # 11 clear persons


def test_random_scenes_clear_persons_found_nothing_invented():
    cfg = Config()
    scenes = {}
    for seed in SEEDS:
        sc = load_scenario(random_scenario(seed), frames=FRAMES)
        frames = [render_frames([sc], t, flow=False)[0] for t in range(FRAMES)]
        scenes[seed] = score_scene(torch.cat([f.left for f in frames]).round(), torch.cat([f.right for f in frames]).round(),
                                   frames[0].mask[0], calibration(sc).to_camera(), cfg)
    figures = summarise(scenes)
    assert figures["clear"] == 11
    assert figures["found_clear"] == 1.0 and figures["on_nobody"] == 0, scenes
    assert figures["overlap_median"] >= 0.7
