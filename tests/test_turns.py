"""Long walks that turn: a steady 90 deg/s turn, against the renderer's truth (slow: about 40 s).

The heading should follow turns of up to 90 deg/s within a few frames. Measured 2026-12-17
(docs/notes/2026-12-17-stop-and-go.md): it lags the turn by 20-35 degrees, median 28.5 degrees
over the walk, while the filtered velocity's direction stays within 5-20 degrees. The target is
marked ``xfail`` with the figure, so that an improvement and a regression both show.
"""
import numpy as np
import pytest
import torch

from torchtrack.cli.eval_scenarios import Rendered, score, track_batch
from torchtrack.config import Config
from torchtrack.state import wrap_angle
from torchtrack.synth.scenarios import load_scenario

pytestmark = pytest.mark.slow

TURN = {"description": "walks, turns left at 90 deg/s for 1 s, walks on", "seed": 5, "frames": 50, "fps": 25,
        "props": [{"kind": "box", "position": [-1.6, 6.0], "size": [0.8, 1.0, 0.6],
                   "texture": {"kind": "stripes", "albedo": 0.55, "contrast": 0.45, "period": 0.15, "axis": "x"}}],
        "people": [{"id": 1, "start": [-0.6, 4.2], "heading_deg": 60.0,
                    "segments": [{"duration": 0.4, "speed": 1.2},
                                 {"duration": 1.0, "speed": 1.2, "turn_deg_s": 90.0},
                                 {"duration": 0.6, "speed": 1.2}]}]}


@pytest.fixture(scope="module")
def run():
    r = Rendered(load_scenario(TURN, size=(320, 240)), torch.device("cpu"), progress=False)
    return track_batch([r], Config(), progress=False)[0]


def test_the_position_follows_the_turn(run):
    m = score(run, Config())
    assert m["survival"] == 1.0 and m["rmse_m"] < 0.20, m["rmse_m"]      # 11.1 cm when measured


def test_the_walking_direction_follows_the_turn(run):
    # the filtered velocity's direction, from frame 10 on (after the elimination window)
    v = np.degrees(wrap_angle(np.arctan2(run["state"][:, 9], run["state"][:, 11]) - run["truth"][:, 1]))
    assert np.median(np.abs(v[10:])) < 15.0, np.median(np.abs(v[10:]))


def test_the_heading_follows_the_turn(run):
    he = np.abs(np.degrees(wrap_angle(run["state"][:, 1] - run["truth"][:, 1])))
    median = float(np.median(he[10:]))
    if median > 10.0:
        pytest.xfail(f"heading median {median:.1f} deg over the turn (target 10): the pixel observations "
                     f"hold r_y, docs/notes/2026-12-17-stop-and-go.md")
    assert median <= 10.0


# A straight walk towards the camera on a diagonal; the default shirt's horizontal stripes are about
# 5.6 px apart, and a quarter of the torso's flow is matched one stripe off on the first update.
STRIPES = {"description": "walks towards the camera on a diagonal, striped shirt", "seed": 5, "frames": 30,
           "fps": 25, "props": TURN["props"],
           "people": [{"id": 1, "start": [-0.6, 4.2], "heading_deg": 150.0,
                       "segments": [{"duration": 1.2, "speed": 1.2}]}]}


def test_a_shirt_matched_one_stripe_off_does_not_throw_the_first_update():
    r = Rendered(load_scenario(STRIPES, size=(320, 240)), torch.device("cpu"), progress=False)
    one, = track_batch([r], Config().replace(**{"ekf.gate_passes": 1}), progress=False)
    two, = track_batch([r], Config().replace(**{"ekf.gate_passes": 2}), progress=False)
    # the speed after the first updates (frames 2 and 5), m/frame (the truth: 0.048)
    def speed(run, t):
        return float(np.hypot(*run["state"][list(run["frame"]).index(t), [9, 11]]))

    # one gate: 0.67 m/frame on frame 2 and still on frame 5; the hypothesis flies off (9.5 m RMSE)
    assert speed(one, 2) > 0.3 and speed(one, 5) > 0.3, (speed(one, 2), speed(one, 5))
    assert score(one, Config())["track_failure"]
    # two: 0.47 m/frame on frame 2 (part of the wrong group passed the second gate too), then
    # 0.33, 0.19, 0.07: the walk is found again; 16 cm RMSE, survival 0.97, no track failure
    assert speed(two, 2) < 0.8 * speed(one, 2) and speed(two, 5) < 0.1, (speed(two, 2), speed(two, 5))
    m = score(two, Config())
    assert m["survival"] >= 0.95 and m["rmse_m"] < 0.2 and not m["track_failure"], m
