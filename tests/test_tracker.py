"""The per-frame step (docs/method.md section 2) on short synthetic clips: accuracy, batch invariance, bad frames.

The long scenario runs of the paper's experiments are in ``test_scenarios.py`` (slow).
"""
import math

import numpy as np
import pytest
import torch

from torchtrack.camera import Camera
from torchtrack.candidates import explained_criterion, well_observed
from torchtrack import ekf
from torchtrack.config import Config
from torchtrack.metrics import heading_error_deg, position_error_m
from torchtrack.state import free_pose_names
from torchtrack.synth.scenarios import load_scenario
from torchtrack.synth.sequence import init_box, iter_frames
from torchtrack.tracker import (FLAG_INCONSISTENT, FLAG_NO_OBSERVATION, FLAG_OUT_OF_IMAGE, FrameOutput, Tracker,
                                describe_flags)

try:
    from tests.rounding import batch_invariance, rounding_tol
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from rounding import batch_invariance, rounding_tol

CFG = Config()
FRAMES = 8
# The defaults' cubature weights, 0.2 and 16 x 0.05, add up to exactly t_T = 0.5 over the centre
# and six sigma points (0.2 + 6 x 0.05): such a pixel's prior sits on the region's threshold, and
# which side of it float32 puts the sum depends on the summation order. The batch comparisons
# run with w0 = 0.21 (the others 0.049375), whose sums all stay 0.006 or more from 0.5. Likewise
# the elimination's ratio test (15): with the extrema of W_s(r_y) as further initial candidates
# (init.extrema) the demo's first frames hold 6-8 candidates, and some pair's criterion ratio
# falls within float32 rounding of any elimination ratio tried (1.5, 1.6, 1.7); with the up to 4
# solutions alone the ratios stay clear of 1.6 (with the walking direction at 6 degrees one pair of
# the demo's candidates sits at 1.528, too near the default 1.5). Batching depends neither on how many
# slots are alive nor on the ratio, so the batch comparisons run without the extra candidates, at 1.6.
TIE_FREE = CFG.replace(**{"region.cubature_w0": 0.21, "init.extrema": False, "candidates.elim_ratio": 1.6})


def _render(size, name="demo"):
    sc = load_scenario(name, frames=FRAMES, size=size)
    frames = list(iter_frames(sc))
    b = init_box(frames[0].mask, sc.target)
    box = torch.tensor(b, dtype=torch.float32)  # inclusive pixel rectangle
    return {
        "camera": sc.camera(),
        "left": torch.stack([f.left for f in frames]),
        "right": torch.stack([f.right for f in frames]),
        "truth": np.stack([f.states[sc.target] for f in frames]),
        "box": box,
    }


@pytest.fixture(scope="module")
def demo():
    """The demo scenario at 160x120, a few frames: images, truth of the target, its first rectangle."""
    return _render((160, 120))


@pytest.fixture(scope="module")
def demo_full():
    """The same at the method's reference size, 320x240."""
    return _render((320, 240))


def _run(tracker: Tracker, left: torch.Tensor, right: torch.Tensor, keys: list | None = None) -> list[FrameOutput]:
    """Feed the clips; ``keys`` (a list) receives each frame's mean criterion per slot, the ranking
    of :func:`torchtrack.candidates.reported_candidate` (inf where not ranked)."""
    outs = []
    for t in range(left.shape[1]):
        out = tracker.update(left[:, t], right[:, t])
        if out is not None:
            outs.append(out)
            if keys is not None:
                tr = tracker.state.track
                n = tr.history_valid.sum(-1)
                mean = (tr.history * tr.history_valid).sum(-1) / n.clamp(min=1)
                keys.append(torch.where(tr.alive & (n > 0), mean, torch.full_like(mean, math.inf)))
    return outs


def _tracker_tolerances(outs: list[FrameOutput]) -> tuple[float, float, float]:
    """float32 bounds (:mod:`tests.rounding`) on the state, covariance and criterion of a tracked clip.

    A frame's update sums up to ``M = max n_obs`` scalar observations into ``J`` and ``g``, each
    predicted through about 100 roundings (window, ray casting, Jacobian); the filter carries
    a frame's error into the next, so over ``T`` frames the depth is ``T (M + 100)``, of values
    up to the scene's 4 m (state), the largest covariance entry and the largest criterion.
    """
    depth = len(outs) * (max(int(o.n_obs.max()) for o in outs) + 100)
    cov = max(float(o.cov.abs().max()) for o in outs)
    crit = max(float(o.criterion.abs().max()) for o in outs)
    f32 = torch.float32
    return rounding_tol(f32, depth, 4.0), rounding_tol(f32, depth, cov), rounding_tol(f32, depth, crit)


def _assert_same_decisions(a: FrameOutput, b: FrameOutput, key: torch.Tensor, crit_tol: float) -> None:
    """alive equal, the elimination ratio away from a tie, and the reported slot equal unless the
    ranking ties the two slots within ``crit_tol`` (mirror candidates of one person have nearly the
    same criterion; near a side view they differ by less than float32 rounding of (15))."""
    # the candidates elimination compares: alive and well observed (candidates.observed_share)
    obs = a.alive & well_observed(a.n_obs, TIE_FREE.candidates.observed_share)
    cc = TIE_FREE.candidates   # elimination compares the criterion over the best-observed rival's observations
    crit = explained_criterion(a.criterion, a.n_obs, a.state[..., 1], cc.unexplained_cost, cc.unexplained_heading)
    for i in range(a.alive.shape[0]):
        c = crit[i][obs[i]]
        if c.numel() > 1:
            ratio = c / c.min()
            margin = float((ratio - TIE_FREE.candidates.elim_ratio).abs().min())
            assert margin > 2 * crit_tol / float(c.min()), margin   # the ratio's own rounding, twice
    assert torch.equal(b.alive, a.alive)
    for i in range(a.alive.shape[0]):
        ra, rb = int(a.reported[i]), int(b.reported[i])
        if ra != rb:
            assert bool(a.alive[i, rb]) and abs(float(key[i, ra] - key[i, rb])) <= crit_tol, (i, ra, rb)


@pytest.fixture(scope="module")
def alone(demo):
    trk = Tracker(CFG, demo["camera"], boxes=demo["box"][None])
    return _run(trk, demo["left"][None], demo["right"][None])


def test_follows_the_target(demo_full):
    trk = Tracker(CFG, demo_full["camera"], boxes=demo_full["box"][None])
    alone = _run(trk, demo_full["left"][None], demo_full["right"][None])
    assert len(alone) == FRAMES - 1  # frame 1 gives the initial state
    truth = demo_full["truth"][1:]
    est = np.stack([o.state[0, int(o.reported[0])].numpy() for o in alone])
    err = position_error_m(est, truth)
    # The first frame's depth rests on one disparity map (at the demo's 4-5 m, 0.3 px of
    # disparity is 15 cm): 12 cm from the moving pixels alone, 15 cm from the rectangle's
    # depth layer (initialisation), 5 cm once the velocity is learnt. With the pixels' shared
    # heading offsets (ekf.pixel_heading_std, pixel_turn_std) the heading is freer on the first
    # updates and the error reaches 21 cm on frame 3 (15-19 cm on frames 2-6), 4 cm from frame 7.
    assert err.max() < 0.25, err
    # After a few frames the velocity is learnt: the error stays small (from frame 5 on without
    # the offsets, from frame 7 with them).
    assert err[5:].max() < 0.06, err
    # A reported candidate's heading is within reach of the truth (the model is front/back
    # symmetric, so this also checks that the walking direction picked the right twin, which
    # would be 180 degrees off). In these first frames the heading is still converging
    # (20-40 degrees off on frames 3-7 with either sub-pixel fit of the disparity); the
    # accuracy targets are checked over whole scenarios in test_scenarios.py.
    head = heading_error_deg(est[3:, 1], truth[3:, 1])
    assert np.median(head) < 45, head
    for o in alone:
        assert torch.isfinite(o.state).all() and torch.isfinite(o.cov).all()
        assert o.alive[0, o.reported[0]]


def test_outputs_have_their_shapes(alone):
    o = alone[-1]
    K = CFG.candidates.max_candidates
    n = 2 * len(CFG.state.free)
    assert o.state.shape == (1, K, 12) and o.cov.shape == (1, K, n, n)
    assert o.criterion.shape == o.alive.shape == o.n_obs.shape == (1, K)
    assert o.reported.shape == o.flags.shape == (1,)
    assert o.region.shape[:2] == (1, K) and o.region.dtype == torch.bool
    assert o.region_mask((120, 160)).shape == (1, 120, 160)
    # The last observed frame has a region (at 160x120 the sharp likelihood of
    # region.obs_var_scale leaves some frames without one: prediction only).
    seen = [f for f in alone if int(f.n_obs[0, f.reported[0]]) > 0]
    assert seen and seen[-1].region_mask((120, 160)).any()


@batch_invariance
def test_batch_invariance(demo):
    """The target tracked among 7 others gives the same numbers as alone."""
    keys = []
    alone = _run(Tracker(TIE_FREE, demo["camera"], boxes=demo["box"][None]), demo["left"][None],
                 demo["right"][None], keys)
    g = torch.Generator().manual_seed(0)
    left, right = demo["left"], demo["right"]
    others_l, others_r, boxes = [left], [right], [demo["box"]]
    for i in range(7):
        if i % 2 == 0:  # the same person walking the other way (time reversed)
            others_l.append(left.flip(0)), others_r.append(right.flip(0))
        else:  # the scene with a brightness change and noise
            noise = torch.randn(left.shape, generator=g) * 3
            others_l.append((left * 0.9 + noise + 10).clamp(0, 255))
            others_r.append((right * 0.9 + noise + 10).clamp(0, 255))
        boxes.append(demo["box"] + torch.tensor([i - 3.0, 1.0, i - 3.0, 1.0]))
    cams = Camera.cat([demo["camera"]] * 8)
    trk = Tracker(TIE_FREE, cams, boxes=torch.stack(boxes))
    batch = _run(trk, torch.stack(others_l), torch.stack(others_r))
    state_tol, cov_tol, crit_tol = _tracker_tolerances(alone)
    for a, b, key in zip(alone, batch, keys):
        # No pixel of S_t on the threshold: the regions cannot differ by a flipped pixel.
        post = a.posterior[a.alive.unsqueeze(-1).unsqueeze(-1).expand_as(a.posterior)]
        post = post[torch.isfinite(post)]
        assert post.numel() == 0 or float((post - CFG.region.t_T).abs().min()) > 1e-4
        torch.testing.assert_close(b.state[:1], a.state, rtol=0, atol=state_tol)
        torch.testing.assert_close(b.cov[:1], a.cov, rtol=0, atol=cov_tol)
        torch.testing.assert_close(b.criterion[:1], a.criterion, rtol=0, atol=crit_tol)
        sub = FrameOutput(*(None if x is None else x[:1] for x in b))
        _assert_same_decisions(a, sub, key, crit_tol)


@batch_invariance
def test_window_groups_change_nothing_but_work(demo, monkeypatch):
    """Hypotheses of different window sizes run in groups of their own size: the same numbers."""
    import torchtrack.tracker as tracker_module

    near = _render((160, 120), "approach")  # a person near the camera: a larger window
    cams = Camera.cat([demo["camera"], near["camera"]])
    left, right = torch.stack([demo["left"], near["left"]]), torch.stack([demo["right"], near["right"]])
    boxes = torch.stack([demo["box"], near["box"]])
    counts = []

    def counted(win, fill):
        groups = tracker_module.size_groups.__wrapped__(win, fill)
        counts.append(len(groups))
        return groups

    counted.__wrapped__ = tracker_module.size_groups
    monkeypatch.setattr(tracker_module, "size_groups", counted)
    runs = {}
    keys = []
    for fill in (0.0, 1.0):
        cfg = TIE_FREE.replace(**{"region.window_fill": fill})
        counts.clear()
        runs[fill] = _run(Tracker(cfg, cams, boxes=boxes), left, right, keys if fill == 0.0 else None)
        if fill == 0.0:
            assert set(counts) == {1}
        else:
            assert max(counts) > 1, counts  # the groups were really formed
    state_tol, cov_tol, crit_tol = _tracker_tolerances(runs[0.0])
    for a, b, key in zip(runs[0.0], runs[1.0], keys):
        post = a.posterior[a.alive.unsqueeze(-1).unsqueeze(-1).expand_as(a.posterior)]
        post = post[torch.isfinite(post)]
        assert post.numel() == 0 or float((post - CFG.region.t_T).abs().min()) > 1e-4
        torch.testing.assert_close(b.state, a.state, rtol=0, atol=state_tol)
        torch.testing.assert_close(b.cov, a.cov, rtol=0, atol=cov_tol)
        _assert_same_decisions(a, b, key, crit_tol)
        assert b.region.shape == a.region.shape  # padded to the frame's largest window
        for k in range(a.alive.shape[1]):
            slot = torch.full((2,), k)
            # With the tie-free weights no pixel sits on t_T: the regions are the same.
            assert torch.equal(a.region_mask((120, 160), slot), b.region_mask((120, 160), slot))


def test_region_mask_ignores_padding_beyond_the_image():
    """A window padded past the image's edge writes nothing there (nor clamped onto the edge)."""
    B, K, hc, wc = 1, 1, 6, 8
    region_ = torch.zeros(B, K, hc, wc, dtype=torch.bool)
    region_[0, 0, :2, :3] = True   # in the image (columns 17..19 of a 20-wide image)
    z = torch.zeros(B, K)
    out = FrameOutput(state=torch.zeros(B, K, 12), cov=torch.zeros(B, K, 1, 1), criterion=z,
                      alive=torch.ones(B, K, dtype=torch.bool), reported=torch.zeros(B, dtype=torch.long),
                      flags=torch.zeros(B, dtype=torch.long), shape_reason=z, n_obs=z, region=region_,
                      window_x0=torch.tensor([[17]]), window_y0=torch.tensor([[8]]), shape_obs=torch.zeros(B, K, 3))
    mask = out.region_mask((12, 20))
    assert mask[0, 8:10, 17:20].all() and int(mask.sum()) == 6
    region_[0, 0, 3, 4] = True  # column 21: outside; clamped, it would land on (11, 19)
    mask = out.region_mask((12, 20))
    assert int(mask.sum()) == 6 and not mask[0, 11, 19]


def _started(demo, frames=4):
    trk = Tracker(CFG, demo["camera"], boxes=demo["box"][None])
    for t in range(frames):
        trk.update(demo["left"][None, t], demo["right"][None, t])
    return trk


@pytest.mark.parametrize("kind", ["textureless", "all_invalid"])
def test_bad_frame_is_prediction_only(demo, kind):
    trk = _started(demo)
    before = trk.state.est
    F = trk.motion[0]
    left, right = demo["left"][None, 4], demo["right"][None, 4]
    if kind == "textureless":
        left = right = torch.full((1, 120, 160), 128.0)
    else:  # the matcher finds nothing valid (and leaves garbage in the invalid values)
        real = trk.match

        def invalid(left_, right_, roi=None):
            m = real(left_, right_, roi)
            return m._replace(flow=m.flow + 1e6, flow_valid=torch.zeros_like(m.flow_valid),
                              disp=m.disp * math.nan, disp_valid=torch.zeros_like(m.disp_valid))

        trk.match = invalid
    out = trk.update(left, right)
    assert out.flags[0] & FLAG_NO_OBSERVATION, describe_flags(out.flags)
    r = int(out.reported[0])
    torch.testing.assert_close(trk.state.est.mean[0, r], (F @ before.mean[0, r].unsqueeze(-1)).squeeze(-1))
    assert torch.isfinite(trk.state.est.cov).all()
    # and the track goes on with the next real frame
    trk.match = Tracker.match.__get__(trk)
    nxt = trk.update(demo["left"][None, 5], demo["right"][None, 5])
    assert torch.isfinite(nxt.state).all()


def test_unobserved_hypotheses_are_predicted_with_their_own_noise(demo):
    """After a frame without observations a slot is predicted with ``ekf.acc_rot_unobserved``,
    ``ekf.acc_trans_unobserved`` and ``ekf.vertical_rate_decay_unobserved``; from
    ``ekf.height_return_after`` blind frames on, its ``t_y`` returns towards its mean height
    (``ekf.height_return_unobserved``), which observed frames average and blind ones leave alone."""
    trk = _started(demo, frames=3)
    names = free_pose_names(CFG.state.free)
    py = names.index("ty")
    iy = len(names) + py   # t_y's rate
    # An observed frame: the mean height is the exponential average of the filtered t_y.
    alive0 = trk.state.track.alive[0].clone()
    h0 = trk.state.height[0].clone()
    trk.update(demo["left"][None, 3], demo["right"][None, 3])
    both = alive0 & trk.state.track.alive[0] & (trk.state.unobserved[0] == 0)
    assert both.any()
    w = CFG.ekf.height_mean_weight
    torch.testing.assert_close(trk.state.height[0, both],
                               (1 - w) * h0[both] + w * trk.state.est.mean[0, both, py])
    assert (trk.state.unobserved[0][trk.state.track.alive[0]] == 0).all()   # observed
    F, U, F_hidden, U_hidden = trk.motion
    assert (U_hidden[1, 1] / U[1, 1]).item() == pytest.approx((0.003 / 0.01) ** 2)   # t_x
    assert (U_hidden[0, 0] / U[0, 0]).item() == pytest.approx((0.005 / 0.01) ** 2)   # r_y
    decay = CFG.ekf.vertical_rate_decay_unobserved
    assert decay < 1 and F[iy, iy].item() == 1.0 and F_hidden[iy, iy].item() == pytest.approx(decay)
    F_same = F_hidden.clone()
    F_same[iy, iy] = 1.0
    assert torch.equal(F_same, F)   # the rest of F is the same
    real = trk.match

    def invalid(left_, right_, roi=None):
        m = real(left_, right_, roi)
        return m._replace(flow_valid=torch.zeros_like(m.flow_valid), disp_valid=torch.zeros_like(m.disp_valid))

    trk.match = invalid
    before = trk.state.est
    height = trk.state.height.clone()
    trk.update(demo["left"][None, 4], demo["right"][None, 4])
    alive = trk.state.track.alive[0]
    cov1 = trk.state.est.cov[0, alive]
    # The first blind frame follows an observed one: the noise of plain (9)-(10).
    torch.testing.assert_close(cov1, F @ before.cov[0, alive] @ F.T + U)
    assert (trk.state.unobserved[0, alive] == 1).all()
    torch.testing.assert_close(trk.state.height, height)   # not observed: unchanged
    # The second: the hidden model, no return yet (one blind frame so far).
    mean1 = trk.state.est.mean[0, alive]
    trk.update(demo["left"][None, 5], demo["right"][None, 5])
    cov2 = trk.state.est.cov[0, alive]
    torch.testing.assert_close(cov2, F_hidden @ cov1 @ F_hidden.T + U_hidden)
    mean2 = trk.state.est.mean[0, alive]
    torch.testing.assert_close(mean2, mean1 @ F_hidden.T)
    assert CFG.ekf.height_return_after == 2 and (trk.state.unobserved[0, alive] == 2).all()
    # The third: t_y returns towards the mean height (set 5 cm below the constant-velocity
    # prediction, so that the return shows); the covariance is the hidden model's.
    low = trk.state.height.clone()
    low[0, alive] = (mean2 @ F_hidden.T)[:, py] - 0.05
    trk.state = trk.state._replace(height=low)
    trk.update(demo["left"][None, 6], demo["right"][None, 6])
    torch.testing.assert_close(trk.state.est.cov[0, alive], F_hidden @ cov2 @ F_hidden.T + U_hidden)
    expected = mean2 @ F_hidden.T
    keep = CFG.ekf.height_return_unobserved
    assert 0 < keep < 1
    h = low[0, alive]
    expected[:, py] = h + keep * (expected[:, py] - h)
    torch.testing.assert_close(trk.state.est.mean[0, alive], expected)
    torch.testing.assert_close(trk.state.est.mean[0, alive, py] - (mean2 @ F_hidden.T)[:, py],
                               torch.full_like(h, -0.05 * (1 - keep)))
    torch.testing.assert_close(trk.state.height, low)


def test_target_leaving_the_image(demo):
    trk = _started(demo)
    mean = trk.state.est.mean.clone()
    mean[..., 1] += 30.0  # t_x: 30 m to the right, far outside the view
    trk.state = trk.state._replace(est=trk.state.est._replace(mean=mean))
    out = trk.update(demo["left"][None, 4], demo["right"][None, 4])
    assert out.flags[0] & FLAG_OUT_OF_IMAGE and out.flags[0] & FLAG_NO_OBSERVATION
    assert torch.isfinite(out.state).all() and torch.isfinite(out.cov).all()
    assert out.n_obs[0].sum() == 0


def test_inconsistent_occluded_hypothesis_is_not_updated():
    # the whole-update test of ekf.consistency_max: pixel observations (the first 6) whose mean
    # r^2 / innovation is above the limit stop the update of an occluded hypothesis that had no
    # observation on the previous frame (blind) only
    from torchtrack.occlusion import inconsistent as _inconsistent
    cfg = Config()
    limit = cfg.ekf.consistency_max
    assert limit > 0
    innov = torch.ones(5, 1, 9)
    r2 = torch.zeros(5, 1, 9)
    r2[0, 0, :6] = 2 * limit         # inconsistent, occluded, blind
    r2[1, 0, :6] = 2 * limit         # inconsistent, not occluded, blind
    r2[2, 0, :6] = 0.5 * limit       # consistent, occluded, blind
    r2[3, 0, 6:] = 100.0             # only the shape components (not pixels) are off, occluded, blind
    r2[4, 0, :6] = 2 * limit         # inconsistent, occluded, observed on the previous frame
    valid = torch.ones(5, 1, 9, dtype=torch.bool)
    reason = torch.tensor([[True], [False], [True], [True], [True]])       # occluded
    blind = torch.tensor([[True], [True], [True], [True], [False]])
    got = _inconsistent(r2, innov, valid, reason, blind, 6, cfg)
    assert got[:, 0].tolist() == [True, False, False, False, False]
    # the mean is over the valid pixel observations only
    valid2 = valid.clone()
    valid2[0, 0, :5] = False
    r2b = r2.clone()
    r2b[0, 0, 5] = 0.1 * limit
    assert not _inconsistent(r2b, innov, valid2, reason, blind, 6, cfg)[0, 0]
    assert not _inconsistent(r2, innov, torch.zeros_like(valid), reason, blind, 6, cfg).any()   # nothing observed
    off = cfg.replace(**{"ekf.consistency_max": 0.0})
    assert not _inconsistent(r2, innov, valid, reason, blind, 6, off).any()
    # ekf.consistency_behind: with the share of the silhouette in front, only behind an occluder
    front = cfg.shape.occl_front_ratio
    share = torch.tensor([[front + 0.1], [front + 0.1], [0.0], [0.0], [0.0]])
    assert _inconsistent(r2, innov, valid, reason, blind, 6, cfg, share)[:, 0].tolist() == [True] + [False] * 4
    share[0, 0] = front - 0.1                                      # off the person, nothing in front: updated
    assert not _inconsistent(r2, innov, valid, reason, blind, 6, cfg, share).any()
    anyway = cfg.replace(**{"ekf.consistency_behind": False})
    assert _inconsistent(r2, innov, valid, reason, blind, 6, anyway, share)[:, 0].tolist() == [True] + [False] * 4
    assert describe_flags(torch.tensor([FLAG_INCONSISTENT | FLAG_NO_OBSERVATION])) == ["no_observation|inconsistent"]


@pytest.mark.parametrize("depth", [0.25, -1.0])
def test_candidates_at_or_behind_the_camera(demo, depth):
    # a lost candidate that has drifted to the camera (or behind it): prediction only, flagged, finite
    trk = _started(demo)
    mean = trk.state.est.mean.clone()
    mean[..., 3] = depth  # t_z
    trk.state = trk.state._replace(est=trk.state.est._replace(mean=mean))
    for t in (4, 5):
        out = trk.update(demo["left"][None, t], demo["right"][None, t])
        assert out.flags[0] & FLAG_OUT_OF_IMAGE and out.flags[0] & FLAG_NO_OBSERVATION
        assert torch.isfinite(out.state).all() and torch.isfinite(out.cov).all()
        assert out.n_obs[0].sum() == 0


def test_nan_image_is_an_error_before_any_state_changes(demo):
    trk = _started(demo)
    before = trk.state
    bad = demo["left"][None, 4].clone()
    bad[0, 3, 5] = math.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        trk.update(bad, demo["right"][None, 4])
    assert trk.state is before
    with pytest.raises(ValueError, match="float tensors"):
        trk.update(demo["left"][4], demo["right"][4])


def test_bad_calibration_is_an_error(demo):
    cam = demo["camera"]
    bad = cam._replace(f=torch.tensor([math.nan]))
    with pytest.raises(ValueError, match="f must be finite"):
        Tracker(CFG, bad)
    with pytest.raises(ValueError, match="seq must index"):
        Tracker(CFG, cam, seq=torch.tensor([1]))


def test_static_target_without_rectangle_is_an_error(demo):
    trk = Tracker(CFG, demo["camera"])
    still_l, still_r = demo["left"][None, 0], demo["right"][None, 0]
    trk.update(still_l, still_r)
    with pytest.raises(ValueError, match="shows no motion"):
        trk.update(still_l, still_r)


def test_a_standing_person_who_starts_to_walk_is_followed():
    """Stands for 15 frames, then walks sideways at 1.3 m/s: the still-standing prediction disagrees
    with every pixel of the person on the first walking frame. The consistency test must not shut
    the hypothesis out there (it did before it was restricted to hypotheses blind on the previous
    frame: 1.5 m off by the end, a track failure at frame 10)."""
    from torchtrack.cli.eval_scenarios import evaluate
    scene = {"description": "stands, then walks sideways", "seed": 3, "frames": 35, "fps": 25,
             "props": [{"kind": "box", "position": [-1.6, 6.0], "size": [0.8, 1.0, 0.6],
                        "texture": {"kind": "stripes", "albedo": 0.55, "contrast": 0.45, "period": 0.15,
                                    "axis": "x"}}],
             "people": [{"id": 1, "start": [0.3, 4.0], "heading_deg": 90.0,
                         "segments": [{"duration": 0.6, "speed": 0.0}, {"duration": 0.8, "speed": 1.3}]}]}
    e = evaluate([load_scenario(scene, size=(240, 180))], Config(), ablations=False)["custom"]
    assert not e["track_failure"], e["failure_frame"]
    assert max(e["errors_m"]) < 0.15, max(e["errors_m"])      # 7.9 cm when measured
    assert e["rmse_m"] < 0.10
