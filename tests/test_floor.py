"""The floor found from disparity (``torchtrack.floor``): the camera's height, tilt and roll.

Oracles: planes written down (a disparity map made from a known floor, walls and boxes on it,
noise), the renderer's camera for rendered scenes, and a scene without a floor in view (it is
refused, with the reason and the keys to give instead).
"""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest
import torch

from torchtrack.cli.batch_track import main
from torchtrack.cli.outputs import read_tracks
from torchtrack.config import Config
from torchtrack.floor import FloorNotFound, estimate_floor, fit_floor
from torchtrack.io import Calibration, DatasetError, Frame, read_dataset, write_dataset
from torchtrack.synth.scenarios import load_scenario
from torchtrack.synth.sequence import calibration, init_box, iter_frames, to_dataset_frame

H, W, F, CX, CY, B = 240, 320, 300.0, 160.0, 120.0, 0.12


def floor_disparity(height, tilt, roll, f=F, cx=CX, cy=CY, b=B, size=(H, W)):
    """``d(u, v)`` of the floor seen by a camera ``height`` m above it, tilted and rolled (radians)."""
    g = np.array([math.cos(tilt) * math.sin(roll), math.cos(tilt) * math.cos(roll), math.sin(tilt)])
    v, u = np.mgrid[0:size[0], 0:size[1]].astype(np.float64)
    return b / height * (g[0] * (u - cx) + g[1] * (v - cy) + g[2] * f)


def scene_map(height, tilt, roll, seed=0):
    """The floor with a wall far away, two people and a box standing on it, 0.2 px noise and 40 %
    of the pixels valid: ``(disparity, valid)``."""
    rng = np.random.default_rng(seed)
    d = floor_disparity(height, tilt, roll)
    wall = F * B / 9.0
    d = np.where(d < wall, wall, d)                       # the back wall: constant disparity
    for x0, x1, z in ((60, 80, 3.0), (200, 230, 4.5), (250, 300, 6.0)):
        foot = np.argmax(d[:, (x0 + x1) // 2] >= F * B / z)
        d[max(foot - 90, 0):foot, x0:x1] = F * B / z        # a vertical body standing at depth z
    d = d + rng.normal(0, 0.2, d.shape)
    valid = (rng.random(d.shape) < 0.4) & (d > 0.3)
    return torch.from_numpy(np.where(valid, d, 0.0)), torch.from_numpy(valid)


def nearest_floor(height, tilt_deg, f=F, cy=CY) -> float:
    """How far (m) the nearest floor the image's bottom row sees is, along the optical axis' direction."""
    return height / math.tan(math.radians(tilt_deg) + math.atan(cy / f))


# The cameras that see the floor from less than 4 m on (at 1.8 m with no tilt the nearest floor seen is
# 4.5 m away, at 2.5 m with 0 and 10 deg 6.2 and 4.0 m: there the fit is left to the standard errors).
CASES = [(h, t, r) for h in (0.8, 1.2, 1.8, 2.5) for t in (0.0, 10.0, 25.0) for r in (0.0, 5.0, -4.0)
         if nearest_floor(h, t) < 4.0]


@pytest.mark.parametrize("height,tilt,roll", CASES[::4])
def test_planes_written_down(height, tilt, roll):
    """On a known floor with a wall and bodies standing on it: height to 5 mm, angles to 0.05 deg
    (measured at most 2.1 mm and 0.03 deg), standard errors of that size too."""
    d, valid = scene_map(height, math.radians(tilt), math.radians(roll))
    est = fit_floor(d, valid, F, CX, CY, B)
    assert est.height == pytest.approx(height, abs=0.005)
    assert math.degrees(est.tilt) == pytest.approx(tilt, abs=0.05)
    assert math.degrees(est.roll) == pytest.approx(roll, abs=0.05)
    assert est.height_sd < 0.005 and math.degrees(max(est.tilt_sd, est.roll_sd)) < 0.05
    assert 0.0 < est.share <= 1.0 and 0.15 < est.residual_px < 0.3


def test_refused():
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    every = torch.ones(H, W, dtype=torch.bool)
    with pytest.raises(FloorNotFound, match=r"only 0 pixels of the lower 50 % of the image have a disparity"):
        fit_floor(torch.zeros(H, W, dtype=torch.float64), torch.zeros(H, W, dtype=torch.bool), F, CX, CY, B)
    with pytest.raises(FloorNotFound, match=r"no plane below the camera"):     # a wall facing the camera
        fit_floor(torch.full((H, W), 9.0, dtype=torch.float64), every, F, CX, CY, B)
    ceiling = torch.from_numpy(-floor_disparity(1.0, 0.0, 0.0) + 40.0)        # grows up the image
    with pytest.raises(FloorNotFound, match=r"no plane below the camera"):
        fit_floor(ceiling, every, F, CX, CY, B)
    noise = torch.from_numpy(np.random.default_rng(0).uniform(2, 30, (H, W)))
    with pytest.raises(FloorNotFound, match=r"inlier pixels, fewer than the 1536 needed|too uncertain"):
        fit_floor(noise, every, F, CX, CY, B)


@pytest.fixture(scope="module")
def cross():
    """The first 10 frames of ``cross`` (what the estimate uses), as tensors."""
    scenario = load_scenario("cross", frames=10)
    frames = list(iter_frames(scenario))
    return scenario, frames


def test_rendered_scene(cross):
    """``cross``: within 2 cm and 0.3 deg of the renderer's camera (measured 0.5 cm, 0.14 deg)."""
    scenario, frames = cross
    s = scenario.scene
    est = estimate_floor(torch.stack([f.left for f in frames]), torch.stack([f.right for f in frames]),
                         s.f, s.cx, s.cy, s.baseline, Config())
    assert est.height == pytest.approx(s.camera_height, abs=0.02)
    assert math.degrees(est.tilt) == pytest.approx(math.degrees(s.tilt), abs=0.3)
    assert math.degrees(est.roll) == pytest.approx(0.0, abs=0.3)
    assert est.frames == 10


def test_no_floor_in_view(tmp_path, capsys):
    """A camera 1.2 m high facing a wall 1.6 m away sees no floor: the sequence is refused, with the
    reason and the calib.yaml keys that give the pose instead; batch_track fails it alone."""
    scenario = load_scenario("demo", frames=4, overrides=["room.wall_z=1.6", "camera.tilt_deg=0"])
    frames = [to_dataset_frame(f) for f in iter_frames(scenario)]
    s = scenario.scene
    d = write_dataset(tmp_path / "wall", frames, Calibration(s.f, s.cx, s.cy, s.baseline))
    message = r"calib\.yaml: no floor found in frames 0-3: .*camera_height .*camera_tilt_deg .*or Q_cw"
    with pytest.raises(DatasetError, match=message):
        read_dataset(d).estimate_floor(Config())
    # the same frames with the pose given, and a rectangle to start from (the person is behind the
    # wall: without one, no target would start, which is not what this test is about)
    w, h = s.width, s.height
    given = write_dataset(tmp_path / "given", frames, calibration(scenario),
                          init={1: (w // 3, h // 4, 2 * w // 3, 3 * h // 4)})
    assert main([str(d), str(given), "--out", str(tmp_path / "out"), "--quiet"]) == 1
    failures = json.loads((tmp_path / "out/failures.json").read_text())["failures"]
    assert [f["sequence"] for f in failures] == ["wall"] and re.search(message, failures[0]["error"])
    assert "FAILED wall:" in capsys.readouterr().err
    assert (tmp_path / "out/given/summary.json").is_file() and not (tmp_path / "out/wall").exists()


def test_real_pair_without_floor(data_root):
    """The oakd-selfie pair (a seated person, a desk, no floor in view) is refused."""
    import cv2
    d = data_root / "oakd-selfie"
    if not d.is_dir():
        pytest.skip(f"{d} not found")
    calib = json.loads((d / "stereodemo_calibration.json").read_text())
    left = torch.from_numpy(cv2.imread(str(d / "selfie_left.png"), cv2.IMREAD_GRAYSCALE)).float()
    right = torch.from_numpy(cv2.imread(str(d / "selfie_right.png"), cv2.IMREAD_GRAYSCALE)).float()
    with pytest.raises(FloorNotFound, match="inlier pixels, fewer than"):
        estimate_floor(left[None].repeat(3, 1, 1), right[None].repeat(3, 1, 1), calib["fx"], calib["cx0"],
                       calib["cy"], calib["baseline_meters"], Config())


def test_batch_track_with_the_floor_estimated(cross, tmp_path, capsys):
    """Without a pose in calib.yaml batch_track estimates it, prints it, records it, and tracks as
    with the true pose (position RMSE within 2 cm of it on these frames)."""
    scenario, frames = cross
    s = scenario.scene
    data = [to_dataset_frame(f) for f in frames]
    box = {scenario.target: init_box(frames[0].mask, scenario.target)}
    given = write_dataset(tmp_path / "given", data, calibration(scenario), init=box)
    estimated = write_dataset(tmp_path / "estimated", data, Calibration(s.f, s.cx, s.cy, s.baseline), init=box)
    out = tmp_path / "out"
    assert main([str(given), str(estimated), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "floor of estimated estimated from frames 0-9: camera height 1.1" in printed
    summary = json.loads((out / "estimated/summary.json").read_text())
    cam = summary["camera"]
    assert cam["floor"] == "estimated" and cam["floor_estimate"]["frames"] == 10
    assert cam["height_m"] == pytest.approx(cam["floor_estimate"]["height_m"]) == pytest.approx(1.2, abs=0.02)
    assert json.loads((out / "given/summary.json").read_text())["camera"]["floor"] == "given"
    truth = np.stack([s.states(k)[scenario.target] for k in range(len(frames))])

    def rmse(name):
        f, states = read_tracks(out / name / "tracks.csv").reported(scenario.target)
        return float(np.sqrt((np.linalg.norm(states[:, 3:6] - truth[f, 3:6], axis=1) ** 2).mean()))

    assert rmse("estimated") <= rmse("given") + 0.02, (rmse("estimated"), rmse("given"))


# --------------------------------------------------------------------------- slow: the scenarios and a camera grid

SCENARIOS = ("rotate", "cross", "overlap", "approach", "occlude")
# The grid's cameras see the floor of the 8 m room (cross) from h / tan(tilt + 21.8 deg) on; where that
# is 4 m or more the estimate may be refused as too uncertain (standard error over 2 cm or 0.5 deg:
# measured at 1.8 m with no tilt, at 2.5 m with none or 10 deg). Measured, not yet within 2 cm
# (docs/notes/2026-12-17-user-recordings.md): 1.2 m, no tilt, no roll: +2.1 cm, +0.25 deg (its standard
# error says 1.0 cm; the matcher's own error on that floor, every floor pixel taken, is +1.0 cm).
GRID = [(h, t, r) for h in (0.8, 1.2, 1.8, 2.5) for t in (0, 10, 25) for r in (0, 5)]
GRID_NOT_YET = {(1.2, 0, 0)}


def _estimate(scenario):
    s = scenario.scene
    frames = list(iter_frames(scenario, stop=10))
    return estimate_floor(torch.stack([f.left for f in frames]), torch.stack([f.right for f in frames]),
                          s.f, s.cx, s.cy, s.baseline, Config())


def _within(est, scene) -> tuple[bool, str]:
    err = (100 * (est.height - scene.camera_height), math.degrees(est.tilt - scene.tilt),
           math.degrees(est.roll - scene.roll))
    ok = abs(err[0]) <= 2.0 and abs(err[1]) <= 0.3 and abs(err[2]) <= 0.3
    return ok, "height %+.2f cm, tilt %+.3f deg, roll %+.3f deg" % err


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENARIOS)
def test_scenarios(name):
    """The five scenarios: within 2 cm and 0.3 deg (measured: 0.4 cm and 0.12 deg at most)."""
    scenario = load_scenario(name, frames=10)
    ok, figure = _within(_estimate(scenario), scenario.scene)
    assert ok, figure


@pytest.mark.slow
@pytest.mark.parametrize("height,tilt,roll", GRID)
def test_camera_grid(height, tilt, roll):
    """Heights 0.8-2.5 m, tilts 0-25 deg, rolls 0 and 5 deg in the room of ``cross``."""
    scenario = load_scenario("cross", frames=10, overrides=[f"camera.height={height}", f"camera.tilt_deg={tilt}",
                                                            f"camera.roll_deg={roll}"])
    s = scenario.scene
    nearest = height / math.tan(math.radians(tilt) + math.atan(s.cy / s.f))
    try:
        est = _estimate(scenario)
    except FloorNotFound as err:
        assert nearest >= 4.0 and "too uncertain" in str(err), (nearest, str(err))
        return
    ok, figure = _within(est, s)
    if (height, tilt, roll) in GRID_NOT_YET and not ok:
        pytest.xfail(f"not within 2 cm and 0.3 deg yet: {figure}")
    assert ok, figure


# A figure of a scenario that moves by more than its margin to the target when the camera changes by
# the estimate's error (under 0.4 cm and 0.12 deg here) would be listed here. With the second gate
# alone occlude's heading median was 5.9 deg with the true camera and 12.4 with the estimated one;
# with the pixels' heading offsets (the defaults since 2026-12-17) it is 5.5 and 5.8 (rotate 11.1 and
# 11.1, the RMSE of every scenario within 0.4 cm), so none is listed. Such a scene's heading moves as
# much with its batch-mates (docs/notes/2026-12-17-second-gate.md).
CAMERA_SENSITIVE: set[tuple[str, str]] = set()


@pytest.mark.slow
def test_tracking_with_the_estimated_floor():
    """The five scenarios tracked with the camera of the estimated floor meet every target that the
    true camera meets (tests/test_scenarios.py's targets; those it lists as not reached yet, which
    sit at their limit, are not asked), and their RMSE stays within 2 cm of it."""
    from test_scenarios import NOT_YET
    from test_scenarios import SCENARIOS as NAMES
    from torchtrack.cli.eval_scenarios import Rendered, score, track_batch
    from torchtrack.camera import Camera
    cfg = Config()
    scenarios = [load_scenario(n) for n in NAMES]
    rendered = [Rendered(sc, "cpu", progress=False) for sc in scenarios]
    true_runs = track_batch(rendered, cfg, progress=False)
    for r, sc in zip(rendered, scenarios):
        est = _estimate(sc)
        s = sc.scene
        r.camera = Camera.create(s.f, s.cx, s.cy, s.baseline, height=est.height, tilt=est.tilt, roll=est.roll)
    est_runs = track_batch(rendered, cfg, progress=False)
    for name, a, b in zip(NAMES, true_runs, est_runs):
        true, est = score(a, cfg), score(b, cfg)
        targets = {"survival": lambda e: e["survival"] == 1.0, "rmse": lambda e: e["rmse_m"] <= 0.05,
                   "heading": lambda e: e["heading_median_deg"] <= 10.0,
                   "correct": lambda e: e["correct_share"] >= 0.95, "failure": lambda e: not e["track_failure"]}
        print(name, {k: (round(true[k], 4), round(est[k], 4)) for k in ("rmse_m", "heading_median_deg",
                                                                           "survival", "correct_share")})
        for what, met in targets.items():
            if (name, what) in CAMERA_SENSITIVE and met(true) and not met(est):
                continue   # listed below, with the figures
            assert met(est) or not met(true) or (name, what) in NOT_YET, (name, what, true, est)
        assert est["rmse_m"] <= true["rmse_m"] + 0.02, (name, true["rmse_m"], est["rmse_m"])
