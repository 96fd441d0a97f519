"""A real person, standing still: the one real stereo pair of a person (``oakd-selfie``), repeated.

A seated person 0.6-0.8 m from an OAK-D (no floor in view, camera height unknown), the pair
downscaled to 320x240 and fed as 20 identical frames with a rectangle around head and torso, a
guessed camera height of 1.1 m and no tilt. On identical frames nothing moves, so the estimate
must stay where it is, the region must keep the visible body and the heading should say that the
person faces the camera. Targets not reached today are ``xfail`` with the figure measured
(docs/notes/2026-12-17-body-size.md), so that a regression and an improvement both show.
"""
import json
import math

import numpy as np
import pytest
import torch

from torchtrack.camera import Camera
from torchtrack.state import wrap_angle
from torchtrack.config import Config
from torchtrack.tracker import FLAG_NO_SHAPE, Tracker

cv2 = pytest.importorskip("cv2")

FRAMES = 20
BOX = (120.0, 40.0, 290.0, 239.0)      # head and torso, 320x240 pixels
# Not reached on 2026-12-23 (today's defaults, the first frame's layer connected across the neck): the
# region is empty by the last frame and the reported heading 122 degrees from facing the camera, the
# estimate 20 cm from where it was at frame 3. With init.depth_estimate=median S_t keeps 6,152 of S_0's
# 8,639 px and the heading is 146 degrees off. Which of the two front/back twins is reported can flip
# with the number of CPU threads (docs/notes/2026-12-23-offsets-and-speed.md).
NOT_YET = {"still", "region", "facing"}


def _track(data_root, cfg):
    d = data_root / "oakd-selfie"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    calib = json.loads((d / "stereodemo_calibration.json").read_text())
    imgs = []
    for side in ("left", "right"):
        img = cv2.imread(str(d / f"selfie_{side}.png"), cv2.IMREAD_GRAYSCALE)
        assert img is not None and img.shape == (480, 640), side
        imgs.append(torch.from_numpy(cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA).astype(np.float32)))
    fx, cx, cy = (float(calib[k]) for k in ("fx", "cx0", "cy"))
    cam = Camera.create(f=fx / 2, cx=cx / 2, cy=cy / 2, baseline=float(calib["baseline_meters"]), height=1.1,
                        tilt=0.0)
    trk = Tracker(cfg, cam, boxes=torch.tensor([BOX]))
    outs = [trk.update(imgs[0][None], imgs[1][None]) for _ in range(FRAMES)]
    return outs[1:]   # frame 1 on


@pytest.fixture(scope="module")
def run(data_root):
    return _track(data_root, Config())


@pytest.fixture(scope="module")
def run_model_error(data_root):
    # region.model_depth_std, an option: the model's surface may lie 5 cm from the real body's
    # (docs/notes/2026-12-24-model-depth.md).
    return _track(data_root, Config().replace(**{"region.model_depth_std": 0.05}))


def _check(what, ok, figure):
    if what in NOT_YET and not ok:
        pytest.xfail(f"oakd-selfie: {what} not reached yet ({figure})")
    assert ok, f"oakd-selfie: {what}: {figure}"


def _reported(out):
    return out.state[0, int(out.reported[0])]


def test_starts_on_the_person(run):
    first = run[0]
    assert bool(first.alive[0].any())
    t = _reported(first)[3:6]
    # In front of the camera at about the person's distance (0.5-1 m).
    depth = float(t[2])
    assert 0.4 < depth < 1.2, depth


def test_estimate_stays_on_identical_frames(run):
    ref = _reported(run[2])            # frame 3
    pos = max(float((_reported(o)[3:6] - ref[3:6]).norm()) for o in run[2:])
    head = max(abs(math.degrees(float(wrap_angle(_reported(o)[1] - ref[1])))) for o in run[2:])
    _check("still", pos <= 0.01 and head <= 2.0, f"moved {100 * pos:.1f} cm and {head:.1f} deg from frame 3")


def test_region_keeps_the_visible_body(run):
    s0 = int(run[0].region[0, int(run[0].reported[0])].sum())
    last = run[-1]
    s_t = int(last.region[0, int(last.reported[0])].sum())
    _check("region", s_t >= 0.8 * s0, f"S_t {s_t} px against S_0 {s0} px")


def test_faces_the_camera(run):
    # Facing the camera: the chest towards it, r_y = pi for a camera looking along +Z.
    off = abs(math.degrees(float(wrap_angle(_reported(run[-1])[1] - math.pi))))
    _check("facing", off <= 30.0, f"{off:.0f} deg from facing the camera")


def test_a_model_depth_error_keeps_the_region(run_model_error):
    """With the model's own depth error in the likelihood the region keeps the body to the last frame
    (measured: 14,810 px against S_0's 8,645) and the shape is observed on most frames."""
    s0 = int(run_model_error[0].region[0, int(run_model_error[0].reported[0])].sum())
    last = run_model_error[-1]
    s_t = int(last.region[0, int(last.reported[0])].sum())
    assert s_t >= 0.8 * s0, f"S_t {s_t} px against S_0 {s0} px"
    shaped = sum(not (int(o.flags[0]) & FLAG_NO_SHAPE) for o in run_model_error[2:])
    assert shaped >= 0.8 * len(run_model_error[2:]), f"shape observed on {shaped} of {len(run_model_error[2:])} frames"
