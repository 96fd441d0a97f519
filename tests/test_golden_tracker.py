"""The torch tracker's frame (docs/method.md section 2) against the NumPy golden of one frame.

The golden is ``tests/golden/tracker.py``.

A tiny clip of the demo scene; for each of two frames both start from the torch
tracker's previous state and use the same matching (the matching has its own
golden tests), so the comparison covers the composition of the stages: window,
prior, predicted observations, posterior, shape, gate, update and candidates.
"""
import numpy as np
import pytest
import torch

from torchtrack.config import Config
from torchtrack.matching import match
from torchtrack.synth.scenarios import load_scenario
from torchtrack.synth.sequence import init_box, iter_frames
from torchtrack.tracker import Tracker

try:
    from tests.golden import tracker as golden
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import tracker as golden

CFG = Config().replace(**{"candidates.max_candidates": 4})
SIZE = (120, 90)
FRAMES = 4


def _frames(name, size, n):
    sc = load_scenario(name, frames=n, size=size)
    fr = list(iter_frames(sc))
    b = init_box(fr[0].mask, sc.target)
    box = torch.tensor([b[0], b[1], b[2] + 1, b[3] + 1], dtype=torch.float32)
    return sc.camera(), torch.stack([f.left for f in fr]), torch.stack([f.right for f in fr]), box


def _golden_state(trk):
    est, track = trk.state.est, trk.state.track
    return golden.state_of(est.mean[0].double().numpy(), est.cov[0].double().numpy(),
                           *(t[0].numpy() for t in track), reported=int(trk.state.reported[0]),
                           unobserved=trk.state.unobserved[0].numpy(),
                           height=trk.state.height[0].double().numpy())


def _numpy_match(m):
    return {k: getattr(m, k)[0].double().numpy() for k in m._fields}


# (scenario, image size, frames compared, frames predicted as if the last ones had no observation):
# the demo's first frames, one of them predicted as if its slots had been hidden for a while; and
# occlude at the pillar's edge, where hypotheses are behind the occluder (updated from the pixels
# agreeing with the target, or prediction only once too little of them is seen).
# "offsets": the demo again with the pixels' shared one-frame offsets of r_y and its rate
# (ekf.pixel_heading_std, ekf.pixel_turn_std) on, scaled by the walking share of each hypothesis'
# speed: with ekf.pixel_offset_speed 0.1 m/frame every hypothesis of the demo (walking at
# 0.02-0.06 m/frame) has a share strictly between 0 and 1; and the velocity's offsets
# (ekf.pixel_velocity_std) on too.
# "turn": the demo with the predicted velocity turned by the turn rate (ekf.turn_velocity).
# "strays": the demo with candidates.max_spread at 1 cm, under the 2 cm its candidates stand apart on
# frame 2, so that slots are removed as strays.
# "inflate": the demo with ekf.facing_inflate at 0.5 stds, low enough that hypotheses of its first
# frames have their rotation's variance widened before the walking direction's update;
# "inflate_reported": the same for the reported candidate alone and only above 0.03 m/frame (the
# demo's hypotheses walk at 0.02-0.06 m/frame).
# "head": the demo with the head scaling as the square root of the size (init.head_exponent 0.5) and
# the model's stature at 1.4 m, so that the person is about 1.2 times the model and the head's top
# 2 cm lower than the uniformly scaled model's.
# "realign": the demo with candidates.realign_deg and realign_speed low enough that candidates of its
# first frames are set onto their walking direction and merged.
CASES = {"demo": ("demo", SIZE, (2, 3), (3,)), "occluder": ("occlude", (160, 120), (34, 35), ()),
         "offsets": ("demo", SIZE, (2, 3), ()), "realign": ("demo", SIZE, (2, 3), ()),
         "turn": ("demo", SIZE, (2, 3), ()), "strays": ("demo", SIZE, (2, 3), ()),
         "inflate": ("demo", SIZE, (2, 3), ()), "inflate_reported": ("demo", SIZE, (2, 3), ()),
         "head": ("demo", SIZE, (2, 3), ())}
OVERRIDES = {"offsets": {"ekf.pixel_heading_std": 15.0, "ekf.pixel_turn_std": 1.0, "ekf.pixel_offset_speed": 0.1,
                         "ekf.pixel_velocity_std": 0.01},
             "realign": {"candidates.realign_deg": 20.0, "candidates.realign_speed": 0.005},
             "occluder": {"ekf.facing_std": 10.0},
             "turn": {"ekf.turn_velocity": True}, "strays": {"candidates.max_spread": 0.01},
             "inflate": {"ekf.facing_inflate": 0.5},
             "head": {"init.head_exponent": 0.5, "model.stature": 1.4},
             "inflate_reported": {"ekf.facing_inflate": 0.5, "ekf.facing_inflate_reported": True,
                                  "ekf.facing_inflate_speed": 0.03}}
# "occluder" runs with the walking direction at 10 degrees (the default until 2026-12-24): at today's
# 6 degrees the occluder's frames 34-35 hold no hypothesis behind the occluder (the case would not
# cover both outcomes).


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_tracker_frame_agrees_with_the_golden(case):
    name, size, compare, unobserved = CASES[case]
    cfg = CFG.replace(**OVERRIDES.get(case, {}))
    cam_t, left, right, box = _frames(name, size, max(compare) + 1)
    trk = Tracker(cfg, cam_t, boxes=box[None])
    for t in range(compare[0]):
        trk.update(left[t][None], right[t][None])
    # The tracker's own camera: that of the world in which the model has the person's size (init.body_size).
    c = trk.cam
    cam = golden.Camera(c.f[0], c.cx[0], c.cy[0], c.baseline[0], c.Q_cw[0].double().numpy())
    H, W = size[1], size[0]
    compared, behind, realigned, strayed, widened = 0, [], [], [], []
    for t in compare:
        if t in unobserved:  # as if the last frames had no observation: the unobserved motion model
            # and the height's return towards its mean (5 cm below, so that the return shows)
            blind = torch.full_like(trk.state.unobserved, cfg.ekf.height_return_after)
            trk.state = trk.state._replace(unobserved=blind, height=trk.state.height - 0.05)
        state = _golden_state(trk)
        m = _numpy_match(match(left[t - 1][None], left[t][None], right[t][None], cfg))
        g_state, g_out = golden.step(state, cam, m, H, W, cfg, head=0.0 if trk.head is None else float(trk.head[0]))
        out = trk.update(left[t][None], right[t][None])
        realigned += g_out["realigned"]
        strayed += g_out["strays"]
        widened += g_out["widened"]
        alive = out.alive[0].tolist()
        assert alive == g_state["alive"]
        assert trk.state.unobserved[0].tolist() == g_state["unobserved"]
        np.testing.assert_allclose(trk.state.height[0].double().numpy()[alive], np.array(g_state["height"])[alive],
                                   atol=2e-3, rtol=1e-2)
        assert int(out.reported[0]) == g_out["reported"]
        for k in range(len(alive)):
            if not state["alive"][k]:
                continue
            compared += 1
            if g_out["behind"][k]:
                behind.append((g_out["blind"][k], g_out["n_obs"][k]))
            n_t, n_g = int(out.n_obs[0, k]), g_out["n_obs"][k]
            # Thresholds (S_t, the gate) may flip for a pixel or two between float32 and float64.
            assert abs(n_t - n_g) <= max(3, 0.02 * n_g), (t, k, n_t, n_g)
            reg_t = out.region_mask((H, W), torch.tensor([k]))[0].nonzero().flip(-1).tolist()
            reg_t = {tuple(p) for p in reg_t}
            reg_g = g_out["region"][k]
            union = reg_t | reg_g
            assert len(reg_t ^ reg_g) <= max(2, 0.02 * len(union)), (t, k, len(reg_t ^ reg_g), len(union))
            assert int(out.shape_reason[0, k]) == g_out["reason"][k]
            if n_g:
                assert float(out.criterion[0, k]) == pytest.approx(g_out["criterion"][k], rel=0.03, abs=1e-3)
            mean_t = trk.state.est.mean[0, k].double().numpy()
            cov_t = trk.state.est.cov[0, k].double().numpy()
            np.testing.assert_allclose(mean_t, g_state["mean"][k], atol=2e-3, rtol=1e-2)
            np.testing.assert_allclose(cov_t, g_state["cov"][k], atol=1e-5, rtol=2e-2)
    assert compared >= 2
    if case == "realign":
        assert any(realigned)
    if case == "strays":
        assert any(strayed)
    if case.startswith("inflate"):
        assert any(widened)
    if case == "inflate_reported":
        assert sum(widened) < compared
    if case == "head":   # the case moves the head's top (a rise of 0 would not test it)
        assert trk.head is not None and float(trk.head[0]) < -0.01, trk.head
    if case == "occluder":   # the case covers both outcomes behind the occluder
        assert any(not b and n > 0 for b, n in behind) and any(b for b, _ in behind), behind
