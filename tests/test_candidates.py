"""Candidates of docs/method.md section 11: extrema of W_s(r_y), mirrored candidates (14),
elimination by the criterion (15), reported candidate."""
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchtrack.candidates import (CandidateTrack, Extrema, extrema_of_width, inherit, mirror_candidates,
                                   nearest_extremum, new_track, reported_candidate,
                                   select_candidate, step_candidates, realign, update_elimination,
                                   walking_backwards)
from torchtrack.state import wrap_angle
from torchtrack.config import Config
from torchtrack.ekf import GaussianState

try:
    from tests.golden import ekf as golden
    from tests.rounding import assert_rounding_close, batch_invariance, rounding_tol
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import ekf as golden
    from rounding import assert_rounding_close, batch_invariance, rounding_tol

F64 = torch.float64
CFG = Config()            # free = (ry, tx, ty, tz): r_y at 0, its rate at 4
I_RY, I_RATE, N = 0, 4, 8
GRID = torch.linspace(-math.pi, math.pi, 361, dtype=F64)[:-1]


def shoulder_width(ry, tx=0.1, tz=3.0, f=300.0, half=0.11, r=0.11):
    """Small-angle (A.4): f |X_r/Z_r - X_l/Z_l| + f r (1/Z_l + 1/Z_r)."""
    xl, zl = tx - half * torch.cos(ry), tz + half * torch.sin(ry)
    xr, zr = tx + half * torch.cos(ry), tz - half * torch.sin(ry)
    return f * (xr / zr - xl / zl).abs() + f * r * (1 / zl + 1 / zr)


def single_extremum(ry, K, B=1, is_max=True):
    """Extrema with one valid slot at ``ry`` for every (b, k)."""
    e = torch.zeros(B, K, 4, dtype=F64)
    e[..., 0] = ry
    valid = torch.zeros(B, K, 4, dtype=torch.bool)
    valid[..., 0] = True
    return Extrema(e, torch.full((B, K, 4), is_max), valid)


def random_state(gen, B, K):
    mean = torch.randn(B, K, N, generator=gen, dtype=F64)
    mean[..., I_RY] = (torch.rand(B, K, generator=gen, dtype=F64) * 2 - 1) * math.pi
    A = torch.randn(B, K, N, N, generator=gen, dtype=F64)
    return GaussianState(mean, A @ A.transpose(-1, -2) + 0.1 * torch.eye(N, dtype=F64))


def vicinity_margin(ry, alive, ext, cfg=CFG):
    """Smallest distance, rad, of an alive candidate's angular distance to its nearest extremum from
    the vicinity's edge: a margin above the rounding bound keeps the vicinity test off a tie."""
    d = wrap_angle(ry.unsqueeze(-1) - ext.ry).abs()
    d = torch.where(ext.valid, d, torch.full_like(d, math.inf)).amin(-1)
    gap = (d - math.radians(cfg.candidates.vicinity_deg)).abs()
    return float(torch.where(alive & torch.isfinite(d), gap, torch.full_like(gap, math.inf)).min())


def extrema_lists(ext, b, k):
    return [(ext.ry[b, k, e].item(), bool(ext.is_max[b, k, e]))
            for e in range(ext.ry.shape[-1]) if ext.valid[b, k, e]]


class TestWrapAngle:
    @settings(max_examples=200, deadline=None)
    @given(st.floats(-50.0, 50.0))
    def test_range_and_equivalence(self, a):
        w = wrap_angle(torch.tensor(a, dtype=F64)).item()
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
        assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
        assert w == pytest.approx(golden.wrap(a), abs=1e-9) or abs(abs(w) - math.pi) < 1e-9


class TestExtrema:
    def test_smoke_shapes(self):
        ext = extrema_of_width(torch.cos(2 * GRID).expand(2, 3, 360), GRID)
        assert ext.ry.shape == ext.is_max.shape == ext.valid.shape == (2, 3, 8)
        assert (ext.valid.sum(-1) == 4).all()

    @pytest.mark.parametrize("phase", [0.0, 0.1, -0.7, 1.3])
    def test_equals_golden_and_analytic(self, phase):
        grid = torch.linspace(-math.pi, math.pi, 73, dtype=F64)[:-1]
        width = 50 + 5 * torch.cos(2 * (grid - phase)) + torch.cos(grid - phase)
        ext = extrema_of_width(width, grid)
        got = [(ext.ry[e].item(), bool(ext.is_max[e])) for e in range(8) if ext.valid[e]]
        want = golden.extrema(width.tolist(), grid.tolist())
        assert len(got) == len(want) == 4
        for (a, ma), (b, mb) in zip(got, want):
            assert a == pytest.approx(b, abs=1e-12) and ma == mb
        # the exact maximum of the largest lobe is at `phase` (derivative zero there)
        M, dist, found = nearest_extremum(torch.tensor(phase, dtype=F64), ext)
        assert found and dist < math.radians(1.0)

    def test_shoulder_width_maxima_frontal_minima_side(self):
        ext = extrema_of_width(shoulder_width(GRID), GRID)
        assert ext.valid.sum() == 4
        for deg, is_max in [(0, True), (180, True), (90, False), (-90, False)]:
            M, dist, found = nearest_extremum(torch.tensor(math.radians(deg), dtype=F64), ext)
            kind = ext.is_max[ext.valid][(ext.ry[ext.valid] == M).nonzero()[0, 0]].item()
            assert found and math.degrees(dist) < 3 and kind == is_max

    def test_not_periodic_ignores_ends(self):
        grid = torch.linspace(-1.0, 1.0, 21, dtype=F64)
        width = -(grid ** 2)
        ext = extrema_of_width(width, grid, periodic=False)
        assert ext.valid.sum() == 1 and ext.is_max[ext.valid].item()
        assert ext.ry[ext.valid].item() == pytest.approx(0.0, abs=1e-12)
        assert extrema_of_width(grid, grid, periodic=False).valid.sum() == 0

    def test_max_extrema_keeps_grid_order(self):
        ext = extrema_of_width(torch.cos(4 * (GRID - 0.1)), GRID, max_extrema=3)
        assert ext.ry.shape == (3,) and ext.valid.all()
        assert (ext.ry.diff() > 0).all()

    @batch_invariance
    def test_batch_equals_loop(self):
        gen = torch.Generator().manual_seed(0)
        widths = torch.randn(2, 3, 40, generator=gen, dtype=F64).cumsum(-1)
        grid = torch.linspace(-math.pi, math.pi, 41, dtype=F64)[:-1]
        ext = extrema_of_width(widths, grid, max_extrema=40)
        for b in range(2):
            for k in range(3):
                one = extrema_of_width(widths[b, k], grid, max_extrema=40)
                # valid compares the input samples themselves (no rounding): exact. r_y: the
                # parabola's offset and the wrapped grid step, about 8 roundings of values up to pi.
                assert torch.equal(ext.valid[b, k], one.valid)
                assert_rounding_close(ext.ry[b, k][one.valid], one.ry[one.valid], 8, math.pi, msg="ry")
                want = golden.extrema(widths[b, k].tolist(), grid.tolist())
                assert [(round(a, 12), m) for a, m in extrema_lists(ext, b, k)] == \
                       [(round(a, 12), m) for a, m in want]

    def test_exceptions(self):
        with pytest.raises(ValueError, match="G >= 3"):
            extrema_of_width(torch.zeros(2), torch.zeros(2))
        with pytest.raises(ValueError, match="must end in G=5"):
            extrema_of_width(torch.zeros(5), torch.zeros(4))
        with pytest.raises(ValueError, match="max_extrema must be >= 1"):
            extrema_of_width(torch.zeros(5), torch.zeros(5), max_extrema=0)


class TestMirror:
    def leaving_case(self, ry_deg=12.0, M_deg=0.0, K=4):
        mean = torch.zeros(1, K, N, dtype=F64)
        mean[0, 0] = torch.tensor([math.radians(ry_deg), 0.5, 0.9, 4.0, 0.03, 0.01, 0.0, -0.02],
                                  dtype=F64)
        A = torch.arange(N * N, dtype=F64).reshape(N, N) / 100
        cov = (A @ A.T + torch.eye(N, dtype=F64)).expand(1, K, N, N).clone()
        alive = torch.zeros(1, K, dtype=torch.bool)
        alive[0, 0] = True
        return GaussianState(mean, cov), alive, single_extremum(math.radians(M_deg), K)

    def test_leaving_creates_mirrored_candidate(self):
        state, alive, ext = self.leaving_case()
        out = mirror_candidates(state, alive, ext, alive.clone(), CFG)
        assert out.alive[0].tolist() == [True, True, False, False]
        assert out.added[0].tolist() == [False, True, False, False]
        assert out.source[0].tolist() == [-1, 0, -1, -1] and not out.dropped.any()
        new, old = out.state.mean[0, 1], state.mean[0, 0]
        assert math.degrees(new[I_RY].item()) == pytest.approx(-12.0)
        assert new[I_RATE].item() == pytest.approx(-0.03)
        assert torch.equal(new[[1, 2, 3, 5, 6, 7]], old[[1, 2, 3, 5, 6, 7]])
        D = torch.ones(N, dtype=F64)
        D[[I_RY, I_RATE]] = -1
        assert torch.equal(out.state.cov[0, 1], state.cov[0, 0] * D[:, None] * D)
        assert torch.equal(out.state.cov[0, 1].diagonal(), state.cov[0, 0].diagonal())
        assert torch.equal(out.state.mean[0, 0], old)   # the source is untouched
        assert out.inside[0].tolist() == [False] * 4

    def test_matches_golden(self):
        state, alive, ext = self.leaving_case(ry_deg=-171.0, M_deg=178.0)  # across +-pi
        out = mirror_candidates(state, alive, ext, alive.clone(), CFG)
        g = golden.mirror(list(state.mean[0].numpy()), list(state.cov[0].numpy()), alive[0].tolist(),
                          [extrema_lists(ext, 0, k) for k in range(4)], alive[0].tolist(),
                          CFG.candidates.vicinity_deg, I_RY, I_RATE)
        assert out.added[0].tolist() == g[4] and out.alive[0].tolist() == g[2]
        np.testing.assert_allclose(out.state.mean[0].numpy(), np.array(g[0]), atol=1e-12)
        np.testing.assert_allclose(out.state.cov[0].numpy(), np.array(g[1]), atol=1e-12)
        # 2 x 178 - (-171) = 527 deg = 167 deg
        assert math.degrees(out.state.mean[0, 1, I_RY].item()) == pytest.approx(167.0)

    @pytest.mark.parametrize("was_inside, ry_deg, spawns", [
        (True, 12.0, True),     # leaves
        (True, 9.0, False),     # still inside
        (False, 12.0, False),   # was already outside
        (False, 9.0, False),    # enters
        (True, -10.5, True),    # leaves on the other side
    ])
    def test_only_leaving_spawns(self, was_inside, ry_deg, spawns):
        state, alive, ext = self.leaving_case(ry_deg=ry_deg)
        out = mirror_candidates(state, alive, ext, alive & was_inside, CFG)
        assert out.added.any().item() == spawns
        assert out.inside[0, 0].item() == (abs(ry_deg) <= 10.0)

    def test_no_extremum_no_spawn(self):
        state, alive, ext = self.leaving_case()
        ext = ext._replace(valid=torch.zeros_like(ext.valid))
        out = mirror_candidates(state, alive, ext, alive.clone(), CFG)
        assert not out.added.any() and not out.inside.any()

    def test_no_free_slot_is_reported(self):
        state, alive, ext = self.leaving_case(K=2)
        alive[0, 1] = True
        state.mean[0, 1, I_RY] = 2.0       # far from the extremum, was not inside
        out = mirror_candidates(state, alive, ext, torch.tensor([[True, False]]), CFG)
        assert out.dropped[0].tolist() == [True, False] and not out.added.any()
        assert torch.equal(out.state.mean, state.mean) and torch.equal(out.state.cov, state.cov)

    def test_several_leaving_fill_free_slots_in_order(self):
        gen = torch.Generator().manual_seed(1)
        state = random_state(gen, 1, 5)
        state.mean[0, :, I_RY] = torch.tensor([0.3, 2.0, -0.3, 0.25, 0.0], dtype=F64)
        alive = torch.tensor([[True, False, True, True, False]])
        was = torch.tensor([[True, False, True, True, False]])
        out = mirror_candidates(state, alive, single_extremum(0.0, 5), was, CFG)
        # three leave, two slots free: slots 1 and 4 get the mirrors of 0 and 2; 3 is dropped
        assert out.source[0].tolist() == [-1, 0, -1, -1, 2]
        assert out.dropped[0].tolist() == [False, False, False, True, False]
        assert out.state.mean[0, 1, I_RY].item() == pytest.approx(-0.3)
        assert out.state.mean[0, 4, I_RY].item() == pytest.approx(0.3)

    @batch_invariance
    def test_random_against_golden_and_batch_invariance(self):
        gen = torch.Generator().manual_seed(2)
        B, K = 6, 6
        state = random_state(gen, B, K)
        ext = extrema_of_width(shoulder_width(GRID).expand(B, K, 360), GRID)
        # put r_y just outside random extrema
        pick = torch.randint(0, 4, (B, K), generator=gen)
        M = ext.ry.gather(-1, pick.unsqueeze(-1)).squeeze(-1)
        off = torch.rand(B, K, generator=gen, dtype=F64) * 0.4 - 0.2
        state.mean[..., I_RY] = wrap_angle(M + off)
        alive = torch.rand(B, K, generator=gen) < 0.6
        was = torch.rand(B, K, generator=gen) < 0.7
        out = mirror_candidates(state, alive, ext, was, CFG)
        assert out.added.any() and out.dropped.any()
        for b in range(B):
            g = golden.mirror(list(state.mean[b].numpy()), list(state.cov[b].numpy()),
                              alive[b].tolist(), [extrema_lists(ext, b, k) for k in range(K)],
                              was[b].tolist(), CFG.candidates.vicinity_deg, I_RY, I_RATE)
            assert out.alive[b].tolist() == g[2] and out.added[b].tolist() == g[4]
            assert out.dropped[b].tolist() == g[5]
            assert out.inside[b].tolist() == [g[3][k] and not g[4][k] for k in range(K)]
            np.testing.assert_allclose(out.state.mean[b].numpy(), np.array(g[0]), atol=1e-12)
            np.testing.assert_allclose(out.state.cov[b].numpy(), np.array(g[1]), atol=1e-12)
            one = mirror_candidates(state.select(slice(b, b + 1)), alive[b:b + 1],
                                    Extrema(*(t[b:b + 1] for t in ext)), was[b:b + 1], CFG)
            # The mirror 2 M - r_y, wrapped, and its rate: about 6 roundings of values up to
            # pi (and the state's own, up to 4 here); alive is exact, the vicinity test being
            # away from a tie (checked below).
            assert_rounding_close(one.state.mean[0], out.state.mean[b], 6, 4.0, msg="mean")
            assert torch.equal(one.alive[0], out.alive[b])
        assert vicinity_margin(state.mean[..., I_RY], alive, ext) > 1e3 * rounding_tol(F64, 6, 4.0)

    def test_exceptions(self):
        state, alive, ext = self.leaving_case()
        cfg = Config().replace(**{"state.free": ["tx", "tz"]})
        with pytest.raises(ValueError, match="r_y, which is not in state.free"):
            mirror_candidates(state, alive, ext, alive, cfg)
        with pytest.raises(ValueError, match=r"alive \(1, 3\)"):
            mirror_candidates(state, alive[:, :3], ext, alive[:, :3], CFG)
        with pytest.raises(ValueError, match=r"extrema \(1, 3, 4\) must be \(1, 4\)"):
            mirror_candidates(state, alive, Extrema(*(t[:, :3] for t in ext)), alive, CFG)
        with pytest.raises(ValueError, match=r"must be \(\.\.\., K, 8\)"):
            mirror_candidates(GaussianState(state.mean[..., :6], state.cov), alive, ext, alive, CFG)


def run_golden_elimination(alive0, criteria, observed, cfg):
    alive, count = list(alive0), [0] * len(alive0)
    history = [[] for _ in alive0]
    log = []
    for C, obs in zip(criteria, observed):
        alive, count, history, removed = golden.eliminate(
            alive, count, history, C, obs, cfg.candidates.elim_frames, cfg.candidates.elim_ratio)
        log.append((list(alive), list(count), removed, golden.reported(alive, history)))
    return log


class TestElimination:
    def test_bad_candidate_removed_after_exactly_elim_frames(self):
        L = CFG.candidates.elim_frames
        track = new_track(torch.tensor([[True, True, True]]), L, F64)
        C = torch.tensor([[1.0, 2.0, 1.4]], dtype=F64)      # slot 1 over 1.5 x best, slot 2 not
        obs = torch.ones(1, 3, dtype=torch.bool)
        for frame in range(1, L + 1):
            out = update_elimination(track, C, obs, CFG)
            track = out.track
            assert out.removed[0].tolist() == [False, frame == L, False]
            assert track.alive[0].tolist() == [True, frame < L, True]
        assert track.over_count[0].tolist() == [0, 0, 0]
        assert not track.history_valid[0, 1].any()

    def test_run_broken_by_a_good_frame_restarts(self):
        L = CFG.candidates.elim_frames
        track = new_track(torch.tensor([[True, True]]), L, F64)
        bad, good = torch.tensor([[1.0, 3.0]], dtype=F64), torch.tensor([[1.0, 1.2]], dtype=F64)
        obs = torch.ones(1, 2, dtype=torch.bool)
        for C in [bad] * (L - 1) + [good] + [bad] * (L - 1):
            track = update_elimination(track, C, obs, CFG).track
        assert track.alive[0].tolist() == [True, True] and track.over_count[0, 1] == L - 1
        # frames without a criterion neither count nor break the run
        track = update_elimination(track, bad, torch.tensor([[True, False]]), CFG).track
        assert track.alive[0, 1] and track.over_count[0, 1] == L - 1
        out = update_elimination(track, bad, obs, CFG)
        assert out.removed[0].tolist() == [False, True]

    def test_single_candidate_never_removed(self):
        track = new_track(torch.tensor([[True, False]]), 5, F64)
        for _ in range(20):
            track = update_elimination(track, torch.tensor([[1e6, 0.0]], dtype=F64),
                                       torch.ones(1, 2, dtype=torch.bool), CFG).track
        assert track.alive[0].tolist() == [True, False]

    @pytest.mark.parametrize("seed", range(4))
    def test_random_sequences_against_golden(self, seed):
        gen = torch.Generator().manual_seed(seed)
        B, K, T = 5, 6, 40
        cfg = Config().replace(**{"candidates.elim_frames": 3, "candidates.elim_ratio": 1.3})
        alive0 = torch.rand(B, K, generator=gen) < 0.8
        base = torch.rand(B, K, 1, generator=gen, dtype=F64) * 2 + 0.5
        criteria = base * (1 + 0.3 * torch.rand(B, K, T, generator=gen, dtype=F64))
        observed = torch.rand(B, K, T, generator=gen) < 0.85
        track = new_track(alive0, 3, F64)
        logs = [run_golden_elimination(alive0[b].tolist(), criteria[b].T.tolist(),
                                       observed[b].T.tolist(), cfg) for b in range(B)]
        for t in range(T):
            out = update_elimination(track, criteria[..., t], observed[..., t], cfg)
            track = out.track
            reported, found = reported_candidate(track)
            for b in range(B):
                alive, count, removed, rep = logs[b][t]
                assert track.alive[b].tolist() == alive
                assert track.over_count[b].tolist() == count
                assert out.removed[b].tolist() == removed
                assert reported[b].item() == rep
        assert (~track.alive & alive0).any()   # something was eliminated

    def test_exceptions(self):
        track = new_track(torch.ones(2, 3, dtype=torch.bool), 5)
        with pytest.raises(ValueError, match=r"criterion \(2, 4\)"):
            update_elimination(track, torch.zeros(2, 4), torch.ones(2, 4, dtype=torch.bool), CFG)
        with pytest.raises(ValueError, match="history holds 4 frames"):
            update_elimination(new_track(torch.ones(2, 3, dtype=torch.bool), 4), torch.zeros(2, 3),
                               torch.ones(2, 3, dtype=torch.bool), CFG)
        with pytest.raises(TypeError, match="alive must be a bool tensor"):
            new_track(torch.ones(2, 3))


class TestReported:
    def make(self, alive, history, valid):
        alive = torch.tensor(alive)
        return CandidateTrack(alive, torch.zeros_like(alive), torch.zeros(alive.shape, dtype=torch.long),
                              torch.tensor(history, dtype=F64), torch.tensor(valid))

    def test_lowest_mean_over_the_window(self):
        t = self.make([[True, True, True]],
                      [[[1.0, 1.0, 4.0], [2.0, 2.0, 2.0], [0.1, 0.0, 0.0]]],
                      [[[True] * 3, [True] * 3, [True, False, False]]])
        idx, found = reported_candidate(t)
        assert idx.tolist() == [2] and found.tolist() == [True]   # mean 0.1 over its one frame
        t = t._replace(alive=torch.tensor([[True, True, False]]))
        assert reported_candidate(t)[0].tolist() == [0]           # 6/3 = 2.0 ties slot 1: lower slot
        t = t._replace(history=t.history.clone())
        t.history[0, 0, 2] = 4.5
        assert reported_candidate(t)[0].tolist() == [1]

    def test_ties_go_to_the_lower_slot_and_fallbacks(self):
        t = self.make([[False, True, True]], [[[1.0], [1.0], [1.0]]], [[[True], [True], [True]]])
        assert reported_candidate(t)[0].tolist() == [1]
        t = self.make([[False, True, True]], [[[0.0], [0.0], [0.0]]], [[[False], [False], [False]]])
        assert reported_candidate(t)[0].tolist() == [1]           # no history: first alive
        t = self.make([[False, False]], [[[0.0], [0.0]]], [[[False], [False]]])
        idx, found = reported_candidate(t)
        assert idx.tolist() == [0] and found.tolist() == [False]

    def test_select_candidate(self):
        gen = torch.Generator().manual_seed(3)
        state = random_state(gen, 3, 4)
        idx = torch.tensor([2, 0, 3])
        sel = select_candidate(state, idx)
        for b in range(3):
            assert torch.equal(sel.mean[b], state.mean[b, idx[b]])
            assert torch.equal(sel.cov[b], state.cov[b, idx[b]])


class TestStep:
    def test_mirror_then_wrong_one_eliminated(self):
        """Fig. 7 in miniature: the mirrored candidate is worse and goes after elim_frames."""
        L = CFG.candidates.elim_frames
        mean = torch.zeros(1, 3, N, dtype=F64)
        mean[0, 0, I_RY] = math.radians(5.0)
        state = GaussianState(mean, torch.eye(N, dtype=F64).expand(1, 3, N, N))
        track = new_track(torch.tensor([[True, False, False]]), L, F64)
        ext = single_extremum(0.0, 3)
        C = torch.tensor([[1.0, 5.0, 0.0]], dtype=F64)
        history = []
        for frame in range(12):
            state.mean[0, 0, I_RY] = math.radians(5.0 + 2 * frame)     # walks out of the vicinity
            out = step_candidates(state, track, ext, C, torch.ones(1, 3, dtype=torch.bool), CFG)
            state, track = out.state, out.track
            history.append((out.added[0].tolist(), track.alive[0].tolist(), out.reported.item()))
        born = [i for i, (a, _, _) in enumerate(history) if any(a)]
        assert born == [3]                           # 5 + 2*3 = 11 deg > 10 deg
        assert math.degrees(state.mean[0, 1, I_RY].item()) == pytest.approx(-11.0)
        died = [i for i, (_, al, _) in enumerate(history) if i > 3 and not al[1]]
        assert died[0] == 3 + L                      # first criterion on frame 4, L frames over
        assert all(rep == 0 for _, _, rep in history)

    @batch_invariance
    def test_batch_invariance(self):
        """A target in a batch of 8 gives the same numbers as alone, whatever the others do."""
        gen = torch.Generator().manual_seed(4)
        B, K, T = 8, 4, 15
        state = random_state(gen, B, K)
        state.mean[..., I_RY] = 0.05 * torch.randn(B, K, generator=gen, dtype=F64)
        drift = 0.04 * torch.randn(T, B, K, generator=gen, dtype=F64)
        criteria = torch.rand(T, B, K, generator=gen, dtype=F64) * 3
        observed = torch.rand(T, B, K, generator=gen) < 0.9
        ext = extrema_of_width(shoulder_width(GRID).expand(B, K, 360), GRID)

        def run(sl, margins=None):
            s = state.select(sl)
            tr = new_track(torch.rand(B, K, generator=torch.Generator().manual_seed(5))[sl] < 0.5, 5, F64)
            e = Extrema(*(x[sl] for x in ext))
            outs = []
            for t in range(T):
                s = GaussianState(s.mean.clone(), s.cov)
                s.mean[..., I_RY] += drift[t][sl]
                o = step_candidates(s, tr, e, criteria[t][sl], observed[t][sl], CFG)
                if margins is not None:
                    margins.append(vicinity_margin(s.mean[..., I_RY], tr.alive, e))
                    n = o.track.history_valid.sum(-1)
                    mean = (o.track.history * o.track.history_valid).sum(-1) / n.clamp(min=1)
                    key = torch.where(o.track.alive & (n > 0), mean, torch.full_like(mean, math.inf)).sort(-1).values
                    gap = key[..., 1] - key[..., 0]
                    margins.append(float(torch.where(torch.isfinite(gap), gap, math.inf).min()))
                s, tr = o.state, o.track
                outs.append(o)
            return outs

        margins = []
        full = run(slice(None), margins)
        assert any(o.added.any() for o in full) and any(o.removed.any() for o in full)
        # Floats: 15 frames of drift and mirrors, about 6 roundings each, of values up to pi and
        # the state's (up to 4); the criterion history and walk are copies of inputs or
        # exponential averages of them (2 roundings a frame). Everything discrete (alive,
        # counts, validity, the reported slot) is exact: the elimination compares the input
        # criteria themselves, and the vicinity test and the ranking by mean criterion are away
        # from a tie by far more than that bound (margins checked here).
        depth = 6 * T
        assert min(margins) > 1e3 * rounding_tol(F64, depth, 4.0), min(margins)
        for b in (0, 3, 7):
            alone = run(slice(b, b + 1))
            for a, f in zip(alone, full):
                assert_rounding_close(a.state.mean[0], f.state.mean[b], depth, 4.0, msg="mean")
                assert_rounding_close(a.state.cov[0], f.state.cov[b], depth, float(state.cov.abs().max()),
                                      msg="cov")
                for name in ("alive", "was_inside", "over_count", "history", "history_valid", "walk"):
                    assert_rounding_close(getattr(a.track, name)[0], getattr(f.track, name)[b], depth, 4.0,
                                          msg=name)
                assert a.reported[0] == f.reported[b]


def test_reported_candidate_is_kept_while_nothing_is_observed():
    """No alive candidate has a criterion over the window: the previous report stands (keep_reported)."""
    track = new_track(torch.tensor([[True, True, True]]), 5, torch.float64)
    assert reported_candidate(track)[0].tolist() == [0]
    assert reported_candidate(track, previous=torch.tensor([2]))[0].tolist() == [2]
    dead = track._replace(alive=torch.tensor([[True, True, False]]))
    assert reported_candidate(dead, previous=torch.tensor([2]))[0].tolist() == [0]
    seen = track._replace(history=torch.tensor([[[0.0] * 5, [1.0] * 5, [2.0] * 5]], dtype=torch.float64),
                          history_valid=torch.tensor([[[False] * 5, [True] * 5, [True] * 5]]))
    assert reported_candidate(seen, previous=torch.tensor([0]))[0].tolist() == [1]


def test_reported_candidate_is_kept_on_a_frame_without_observations():
    """The window holds criteria, but nothing was observed this frame: the report does not change."""
    track = new_track(torch.tensor([[True, True, True]]), 5, torch.float64)
    track = track._replace(history=torch.tensor([[[3.0] * 5, [1.0] * 5, [2.0] * 5]], dtype=torch.float64),
                           history_valid=torch.ones(1, 3, 5, dtype=torch.bool))
    none = torch.zeros(1, 3, dtype=torch.bool)
    prev = torch.tensor([2])
    assert reported_candidate(track, previous=prev)[0].tolist() == [1]            # the ranking alone
    assert reported_candidate(track, previous=prev, observed=none)[0].tolist() == [2]
    # One candidate observed: the ranking decides again.
    assert reported_candidate(track, previous=prev, observed=torch.tensor([[False, False, True]]))[0].tolist() == [1]
    # The previous one is dead: the ranking decides.
    dead = track._replace(alive=torch.tensor([[True, True, False]]))
    assert reported_candidate(dead, previous=prev, observed=none)[0].tolist() == [1]


class TestFacing:
    """The facing tie-break of the reported candidate (``candidates.walk_smoothing``, ``facing_position``)."""

    def setup(self, ry_deg, crit, walk=(0.03, 0.0), shift=0.0):
        K = len(ry_deg)
        mean = torch.zeros(1, K, N, dtype=F64)
        mean[0, :, I_RY] = torch.tensor([math.radians(r) for r in ry_deg], dtype=F64)
        mean[0, :, 1] = torch.tensor([shift * k for k in range(K)], dtype=F64)       # t_x
        state = GaussianState(mean, torch.eye(N, dtype=F64).expand(1, K, N, N))
        track = new_track(torch.ones(1, K, dtype=torch.bool), 5, F64)
        track = track._replace(history=torch.tensor(crit, dtype=F64)[None, :, None].expand(1, K, 5).clone(),
                               history_valid=torch.ones(1, K, 5, dtype=torch.bool),
                               walk=torch.tensor(walk, dtype=F64).expand(1, K, 2).clone())
        return state, track

    def test_near_tied_mirrors_report_the_one_facing_the_walk(self):
        state, track = self.setup([70.0, 95.0], [1.0, 1.2])         # walking along +X: heading 90 deg
        assert reported_candidate(track)[0].tolist() == [0]          # the criterion alone
        assert reported_candidate(track, state=state, cfg=CFG)[0].tolist() == [1]

    def test_what_turns_it_off(self):
        state, track = self.setup([70.0, 95.0], [1.0, 1.6])          # separated by the criterion
        ratio = CFG.replace(**{"candidates.facing_ratio": 1.5})
        assert reported_candidate(track, state=state, cfg=ratio)[0].tolist() == [0]
        state, track = self.setup([70.0, 95.0], [1.0, 1.2], shift=0.2)   # 20 cm apart: not mirrors
        assert reported_candidate(track, state=state, cfg=CFG)[0].tolist() == [0]
        state, track = self.setup([70.0, 95.0], [1.0, 1.2], walk=(0.005, 0.0))   # standing
        assert reported_candidate(track, state=state, cfg=CFG)[0].tolist() == [0]
        state, track = self.setup([70.0, 95.0], [1.0, 1.2])
        off = CFG.replace(**{"candidates.walk_smoothing": 0.0})
        assert reported_candidate(track, state=state, cfg=off)[0].tolist() == [0]
        assert reported_candidate(track._replace(walk=None), state=state, cfg=CFG)[0].tolist() == [0]

    def test_facing_ratio_widens_the_tie(self):
        """``candidates.facing_ratio``: the criterion ratio of the tie-break, apart from elimination's."""
        state, track = self.setup([70.0, 95.0], [1.0, 1.6])
        wide = CFG.replace(**{"candidates.facing_ratio": 2.0})
        assert reported_candidate(track, state=state, cfg=wide)[0].tolist() == [1]
        state, track = self.setup([70.0, 95.0], [1.0, 9.0])          # far apart in criterion
        assert reported_candidate(track, state=state, cfg=wide)[0].tolist() == [0]
        every = CFG.replace(**{"candidates.facing_ratio": 0.0})       # 0: no criterion test
        assert reported_candidate(track, state=state, cfg=every)[0].tolist() == [1]
        narrow = CFG.replace(**{"candidates.facing_ratio": 1.1})
        state, track = self.setup([70.0, 95.0], [1.0, 1.2])          # tied at 1.5, not at 1.1
        assert reported_candidate(track, state=state, cfg=CFG.replace(**{"candidates.facing_ratio": 1.5})
                                  )[0].tolist() == [1]
        assert reported_candidate(track, state=state, cfg=narrow)[0].tolist() == [0]

    def test_implausible_ones_stay_passed_over(self):
        state, track = self.setup([70.0, 95.0, -90.0], [1.0, 1.2, 0.5])
        backwards = torch.tensor([[False, False, True]])
        assert reported_candidate(track, backwards, state=state, cfg=CFG)[0].tolist() == [1]

    def test_only_candidates_observed_this_frame(self):
        state, track = self.setup([70.0, 95.0], [1.0, 1.2])
        seen = torch.tensor([[True, False]])
        assert reported_candidate(track, state=state, cfg=CFG, observed=seen)[0].tolist() == [0]
        assert reported_candidate(track, state=state, cfg=CFG, observed=~seen | seen)[0].tolist() == [1]

    def test_smoothed_walk_and_mirrors_inherit_it(self):
        """walk <- (1 - a) walk + a v; a candidate added by (14) starts from its source's."""
        a = CFG.candidates.walk_smoothing
        mean = torch.zeros(1, 3, N, dtype=F64)
        mean[0, 0, I_RY] = math.radians(5.0)
        mean[0, 0, 5], mean[0, 0, 7] = 0.03, 0.01                     # v_x, v_z of slot 0
        state = GaussianState(mean, torch.eye(N, dtype=F64).expand(1, 3, N, N))
        track = new_track(torch.tensor([[True, False, False]]), 5, F64)
        track = track._replace(walk=torch.tensor([[[0.02, 0.0], [9.0, 9.0], [0.0, 0.0]]], dtype=F64))
        ext = single_extremum(0.0, 3)
        out = step_candidates(state, track, ext, torch.ones(1, 3, dtype=F64), track.alive, CFG)
        expect = (1 - a) * torch.tensor([0.02, 0.0], dtype=F64) + a * torch.tensor([0.03, 0.01], dtype=F64)
        assert torch.allclose(out.track.walk[0, 0], expect)
        assert torch.equal(out.track.walk[0, 1], torch.zeros(2, dtype=F64))   # dead slot
        track = out.track._replace(was_inside=torch.tensor([[True, False, False]]))
        state.mean[0, 0, I_RY] = math.radians(12.0)                   # leaves the vicinity: (14)
        out2 = step_candidates(state, track, ext, torch.ones(1, 3, dtype=F64), track.alive, CFG)
        assert out2.added[0].tolist() == [False, True, False]
        v = torch.tensor([0.03, 0.01], dtype=F64)
        assert torch.allclose(out2.track.walk[0, 1], (1 - a) * out.track.walk[0, 0] + a * v)
        assert torch.allclose(out2.track.walk[0, 0], out2.track.walk[0, 1])


def test_inherit_takes_the_source_slot_with_trailing_dims():
    values = torch.arange(2 * 3 * 2).view(2, 3, 2)
    added = torch.tensor([[False, True, False], [False, False, True]])
    source = torch.tensor([[-1, 2, -1], [-1, -1, 0]])
    got = inherit(values, added, source)
    expected = values.clone()
    expected[0, 1] = values[0, 2]
    expected[1, 2] = values[1, 0]
    assert torch.equal(got, expected)


class TestRealign:
    """``candidates.realign_deg``: a candidate far from its smoothed walking direction is set onto it."""

    ON = CFG.replace(**{"candidates.realign_deg": 45.0})

    def setup(self, ry_deg, walk=(0.0, 0.03), shift=0.0):
        K = len(ry_deg)
        mean = torch.zeros(1, K, N, dtype=F64)
        mean[0, :, I_RY] = torch.tensor([math.radians(r) for r in ry_deg], dtype=F64)
        mean[0, :, I_RATE] = 0.1
        mean[0, :, 1] = torch.tensor([shift * k for k in range(K)], dtype=F64)       # t_x
        a = torch.rand(N, N, dtype=F64, generator=torch.Generator().manual_seed(0))
        cov = (a @ a.T + torch.eye(N, dtype=F64)).expand(1, K, N, N).clone()
        return GaussianState(mean, cov), torch.tensor(walk, dtype=F64).expand(1, K, 2).clone()

    def run(self, ry_deg, **kw):
        state, walk = self.setup(ry_deg, **kw)
        out, moved, merged = realign(state, walk, torch.ones(1, len(ry_deg), dtype=torch.bool), self.ON)
        return state, out, moved, merged

    def test_far_one_set_onto_the_walk(self):
        state, out, moved, merged = self.run([170.0, 20.0])          # walking along +Z: heading 0
        assert moved[0].tolist() == [True, False] and not merged.any()
        assert [round(math.degrees(float(r)), 6) for r in out.mean[0, :, I_RY]] == [0.0, 20.0]
        assert out.mean[0, :, I_RATE].tolist() == [0.0, 0.1]
        keep = [i for i in range(N) if i not in (I_RY, I_RATE)]
        assert torch.equal(out.mean[..., keep], state.mean[..., keep])
        c0, c = out.cov[0, 0], state.cov[0, 0]
        assert float(c0[I_RY, I_RY]) == pytest.approx(math.radians(CFG.ekf.facing_std) ** 2)
        assert c0[I_RY, keep].abs().max() == 0 and c0[keep, I_RATE].abs().max() == 0
        assert c0[I_RATE, I_RATE] == c[I_RATE, I_RATE] and c0[I_RY, I_RATE] == 0
        assert torch.equal(c0[keep][:, keep], c[keep][:, keep])
        assert torch.equal(out.cov[0, 1], state.cov[0, 1])
        assert bool((torch.linalg.eigvalsh(c0) > 0).all())

    def test_a_realigned_duplicate_is_merged(self):
        _, _, moved, merged = self.run([3.0, 178.0, -100.0])        # both land on 0, where slot 0 stands
        assert merged[0].tolist() == [False, True, True] and not moved.any()
        _, _, moved, merged = self.run([178.0, -100.0])              # both moved: the lower slot stays
        assert moved[0].tolist() == [True, False] and merged[0].tolist() == [False, True]
        _, _, moved, merged = self.run([3.0, 178.0], shift=0.2)      # 20 cm apart: not the same candidate
        assert moved[0].tolist() == [False, True] and not merged.any()

    def test_what_turns_it_off(self):
        assert not self.run([170.0], walk=(0.0, 0.015))[2].any()    # slower than realign_speed
        state, walk = self.setup([170.0])
        assert not realign(state, walk, torch.zeros(1, 1, dtype=torch.bool), self.ON)[1].any()   # dead
        out, moved, _ = realign(state, walk, torch.ones(1, 1, dtype=torch.bool), CFG)            # off
        assert not moved.any() and out is state

    def test_step_candidates_removes_the_merged_twin(self):
        state, walk = self.setup([3.0, 178.0])
        track = new_track(torch.ones(1, 2, dtype=torch.bool), 5, F64)._replace(walk=walk)
        ext = single_extremum(1.5, 2)
        out = step_candidates(state, track, ext, torch.ones(1, 2, dtype=F64), track.alive, self.ON)
        assert out.track.alive[0].tolist() == [True, False] and out.removed[0].tolist() == [False, True]
        out = step_candidates(state, track, ext, torch.ones(1, 2, dtype=F64), track.alive, CFG)
        assert out.track.alive[0].tolist() == [True, True]           # off: both alive (slot 1 is over)


def test_well_observed_is_a_share_of_the_targets_best():
    from torchtrack.candidates import well_observed
    n = torch.tensor([[1000, 249, 250, 0], [8, 2, 1, 0]])        # two targets: each against its own best
    assert well_observed(n, 0.25).tolist() == [[True, False, True, False], [True, True, False, False]]
    assert well_observed(n, 0.0).tolist() == [[True, True, True, False], [True, True, True, False]]
    assert well_observed(n, 1.0).tolist() == [[True, False, False, False], [True, False, False, False]]
    assert not well_observed(torch.zeros(1, 4, dtype=torch.long), 0.25).any()   # nothing seen


class TestExplainedCriterion:
    """``candidates.unexplained_cost``: (15) over the observations of the best-observed rival."""

    def test_against_the_sum_written_out(self):
        from torchtrack.candidates import explained_criterion
        C = torch.tensor([[0.5, 0.3, 2.0, 0.0, 0.2], [0.2, 0.1, 0.0, 0.0, 0.0]], dtype=F64)
        n = torch.tensor([[2500, 1000, 2500, 0, 400], [40, 10, 0, 0, 0]])
        deg = torch.tensor([[10.0, 0.0, -4.0, 0.0, 40.0], [179.0, -175.0, 0.0, 0.0, 0.0]], dtype=F64)
        out = explained_criterion(C, n, torch.deg2rad(deg), 2.0, 15.0)
        # row 0: slots 0-2 are rivals (within 15 deg), slot 0 the first of the two best-observed
        # (ties: the lower slot), slot 3 has no observation, slot 4 no rival; row 1: 179 and -175 deg
        # are 6 deg apart across the wrap
        want = [[0.5, (0.3 * 1000 + 2 * 0.5 * 1500) / 2500, 2.0, 0.0, 0.2],
                [0.2, (0.1 * 10 + 2 * 0.2 * 30) / 40, 0.0, 0.0, 0.0]]
        assert torch.allclose(out, torch.tensor(want, dtype=F64), rtol=0, atol=1e-12)
        assert torch.equal(explained_criterion(C, n, torch.deg2rad(deg), 0.0, 15.0), C)   # the paper's (15)
        apart = explained_criterion(C, n, torch.deg2rad(deg), 2.0, 3.0)    # no rivals within 3 deg
        assert apart[0, 1] == C[0, 1] and apart[1, 1] == C[1, 1]

    def test_a_hypothesis_beside_the_person_is_no_longer_reported(self):
        """Slot 1, at the heading of slot 0, sees 40 % of the pixels slot 0 sees, with a lower mean
        over its own: (15) reports it and eliminates slot 0 (0.5 over 0.3 is above elim_ratio 1.5).
        At cost 1 (0.42) both are kept, at cost 2 (0.72) slot 0 is reported, at cost 3 (1.02) slot 1
        is the one eliminated."""
        from torchtrack.candidates import explained_criterion
        n = torch.tensor([[2500, 1000]])
        C = torch.tensor([[0.5, 0.3]], dtype=F64)
        ry = torch.deg2rad(torch.tensor([[3.0, -2.0]], dtype=F64))
        seen = torch.ones(1, 2, dtype=torch.bool)

        def run(cost):
            cfg = CFG.replace(**{"candidates.unexplained_cost": cost})
            track = new_track(seen.clone(), cfg.candidates.elim_frames, F64)
            for _ in range(cfg.candidates.elim_frames):
                crit = explained_criterion(C, n, ry, cost, cfg.candidates.unexplained_heading)
                track = update_elimination(track, crit, seen, cfg).track
            return reported_candidate(track)[0].item(), track.alive[0].tolist()

        assert run(0.0) == (1, [False, True])
        assert run(1.0) == (1, [True, True])
        assert run(2.0) == (0, [True, True])
        assert run(3.0) == (0, [True, False])


class TestStrays:
    """``candidates.max_spread``: a candidate metres from the previous report has left the person."""

    ON = CFG.replace(**{"candidates.max_spread": 1.0})
    OFF = CFG.replace(**{"candidates.max_spread": 0.0})

    def setup(self, tz):
        K = len(tz)
        mean = torch.zeros(1, K, N, dtype=F64)
        mean[0, :, 3] = torch.tensor(tz, dtype=F64)                       # t_z, m
        mean[0, :, I_RY] = torch.tensor([math.radians(10.0 * k) for k in range(K)], dtype=F64)
        cov = torch.eye(N, dtype=F64).expand(1, K, N, N).clone() * 1e-3
        return GaussianState(mean, cov), new_track(torch.ones(1, K, dtype=torch.bool), 5, F64)

    def test_only_beyond_the_spread_of_the_anchor(self):
        from torchtrack.candidates import strays
        state, track = self.setup([5.0, 5.9, 6.1, 3.8])
        alive = track.alive
        assert strays(state, alive, torch.tensor([0]), self.ON)[0].tolist() == [False, False, True, True]
        assert strays(state, alive, torch.tensor([2]), self.ON)[0].tolist() == [True, False, False, True]
        assert not strays(state, alive, torch.tensor([0]), self.OFF).any()                 # 0: off
        assert not strays(state, alive, None, self.ON).any()                               # no report yet
        dead = alive.clone()
        dead[0, 0] = False                                                                 # anchor dead
        assert not strays(state, dead, torch.tensor([0]), self.ON).any()
        dead = alive.clone()
        dead[0, 3] = False
        assert strays(state, dead, torch.tensor([0]), self.ON)[0].tolist() == [False, False, True, False]

    def test_step_candidates_never_reports_the_stray(self):
        # Slot 1 stands 2.4 m behind the report of the last frame (slot 0) and has the lowest criterion:
        # without the rule it is reported (a 2.4 m jump); with it, it is removed and slot 0 stays reported.
        state, track = self.setup([5.0, 7.4])
        ext = single_extremum(1.5, 2)
        crit = torch.tensor([[0.5, 0.1]], dtype=F64)
        off = step_candidates(state, track, ext, crit, track.alive, self.OFF, previous=torch.tensor([0]))
        assert off.reported.tolist() == [1] and off.track.alive[0].tolist() == [True, True]
        on = step_candidates(state, track, ext, crit, track.alive, self.ON, previous=torch.tensor([0]))
        assert on.reported.tolist() == [0]
        assert on.track.alive[0].tolist() == [True, False] and on.removed[0].tolist() == [False, True]
