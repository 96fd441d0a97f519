"""How batch_track starts each sequence (torchtrack.cli.starts): rectangles, motion, or the persons found.

Fast cases: a textured wall moving sideways (motion) and the same wall still, with nobody in front
of it, where detection must end the sequence with a clear "no standing person" message, never a
crash or a target it invented. That sequences with motion start as before is in
``tests/test_batch_track.py`` (``seq_b``). The rendered scenes with standing people are in
``tests/test_detect_scenes.py`` (slow).
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from torchtrack.cli import batch_track as bt
from torchtrack.cli.starts import BECAUSE_ASKED, BECAUSE_STILL, NoStandingPerson, Start, settle_starts
from torchtrack.config import Config
from torchtrack.initialisation import shows_motion
from torchtrack.io import Calibration, Frame, read_dataset, write_dataset
from torchtrack.matching import match

SIZE = (160, 120)
FRAMES = 3
FAST = ["--quiet", "--set", "candidates.max_candidates=4"]
NOBODY = re.compile(r"no standing person found in frames? 0(-2)?: HOG proposed (no upright person|\d+ upright "
                    r"person\(s\), the stereo check rejected them \(.+\))")


def _wall(root: Path, shift: int = 0) -> Path:
    """A textured wall 4.5 m away filling the view (disparity 4 px), moved ``shift`` px to the left
    from frame to frame (0: the same pair in every frame)."""
    w, h = SIZE
    rng = np.random.default_rng(3)
    wide = w + 8 + shift * FRAMES
    tex = cv2.resize(rng.uniform(0, 255, (h // 4, wide // 4)).astype(np.float32), (wide, h),
                     interpolation=cv2.INTER_CUBIC)
    tex = np.clip(tex, 0, 255).astype(np.uint8)
    frames = []
    for t in range(FRAMES):
        o = shift * t
        frames.append(Frame(tex[:, o + 4:o + w + 4].copy(), tex[:, o + 8:o + w + 8].copy()))   # left(u) = right(u - 4)
    calib = Calibration.from_height_tilt(150.0, 79.5, 59.5, 0.12, height=1.2, tilt_rad=0.05)
    write_dataset(root, frames, calib)
    return root


@pytest.fixture(scope="module")
def wall(tmp_path_factory) -> Path:
    return _wall(tmp_path_factory.mktemp("wall") / "wall")


@pytest.fixture(scope="module")
def moving(tmp_path_factory) -> Path:
    return _wall(tmp_path_factory.mktemp("moving") / "moving", shift=2)


def _without_init(src: Path, dst: Path, init: str | None = None) -> Path:
    shutil.copytree(src, dst)
    (dst / "init.yaml").unlink(missing_ok=True)
    if init is not None:
        (dst / "init.yaml").write_text(init)
    return dst


def test_the_motion_test_is_the_trackers(moving, wall):
    """The tools decide motion by the rule the initialisation raises "no motion" by, on the tracker's flow."""
    cfg = Config()
    for path, expected in ((moving, True), (wall, False)):
        seq = read_dataset(path)
        (l0, _), (l1, r1) = (tuple(torch.from_numpy(a).float()[None] for a in seq.images(t)) for t in (0, 1))
        m = match(l0, l1, r1, cfg)
        assert shows_motion(m.flow, m.flow_valid, cfg).tolist() == [expected]


def test_settle_starts(tmp_path, moving, wall):
    boxed = _without_init(moving, tmp_path / "boxed", "targets:\n- {id: 3, box: [40, 10, 90, 110]}\n")
    seqs = [read_dataset(p) for p in (boxed, moving, wall, _without_init(wall, tmp_path / "asked", "init: detect\n"))]
    cfg = Config().replace(**{"detect.frames": 1})
    box, motion, still, asked = settle_starts(seqs, [FRAMES] * 4, cfg, torch.device("cpu"), batch_size=2)
    assert box == Start("box", [3], [(40.0, 10.0, 90.0, 110.0)])
    assert motion == Start("motion", [0], [None])
    for start, because in ((still, BECAUSE_STILL), (asked, BECAUSE_ASKED)):
        assert isinstance(start, NoStandingPerson)
        assert str(start).startswith(f"{start_path(start)}: {because}, and no standing person found")
        assert NOBODY.search(str(start)), str(start)
    assert str(still).endswith("; give the targets' rectangles in init.yaml")


def start_path(error: Exception) -> str:
    return str(error).split(": ", 1)[0]


def test_nobody_there_fails_the_sequence_with_a_clear_message(tmp_path, wall, capsys):
    """No init.yaml and nothing moves: detection looks, finds nobody, and the sequence fails, leaving
    no result (no invented target)."""
    data = tmp_path / "data"
    shutil.copytree(wall, data / "wall")
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_FAILED
    err = capsys.readouterr().err
    assert f"FAILED wall: {data / 'wall'}: {BECAUSE_STILL}, and no standing person found" in err
    (failure,) = json.loads((out / "failures.json").read_text())["failures"]
    assert (failure["sequence"], failure["type"], failure["frame"]) == ("wall", "NoStandingPerson", None)
    assert NOBODY.search(failure["error"])
    assert not (out / "wall").exists()
