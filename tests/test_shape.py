"""Shape observations of docs/method.md section 9 against the NumPy golden, and the no-shape cases."""
import math

import numpy as np
import pytest
import torch

from torchtrack.config import Config
from torchtrack.shape import (REASON_MERGED, REASON_OCCLUDED, REASON_REGION_FAILED, REASON_USED,
                              bridge_gaps, mean_and_variance, nearest_run, observe_shape)
from torchtrack.window import Window

try:
    from tests.golden import shape as golden
    from tests.rounding import assert_rounding_close, batch_invariance
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import shape as golden
    from rounding import assert_rounding_close, batch_invariance

F64 = torch.float64


def make_window(B, K, Hc, Wc, x0, y0):
    v, u = torch.meshgrid(torch.arange(Hc, dtype=F64), torch.arange(Wc, dtype=F64), indexing="ij")
    x0 = torch.as_tensor(x0).long().expand(B, K)
    y0 = torch.as_tensor(y0).long().expand(B, K)
    uv = torch.stack([u + x0[..., None, None], v + y0[..., None, None]], -1)
    return Window(x0, y0, uv, torch.ones(B, K, Hc, Wc, dtype=torch.bool))


def person_mask(Hc, Wc, top=3, head=(9, 14), shoulder=12, torso=(5, 19)):
    m = np.zeros((Hc, Wc), dtype=bool)
    m[top:, head[0]:head[1]] = True
    m[shoulder - 2:, torso[0]:torso[1]] = True
    return m


class Inputs:
    """One hypothesis' inputs in NumPy (window coords) with sensible defaults."""

    def __init__(self, region, x0=40, y0=30, **kw):
        Hc, Wc = region.shape
        self.region = region
        self.x0, self.y0 = x0, y0
        self.shoulder_row = kw.get("shoulder_row", y0 + 13.2)
        self.shoulder_centre = kw.get("shoulder_centre", x0 + 11.3)
        self.shoulder_width_pred = kw.get("shoulder_width_pred", 14.0)
        self.head_band = np.array(kw.get("head_band", (x0 + 8.5, x0 + 14.5)))
        self.d_tc = kw.get("d_tc", 20.0)
        self.silhouette = kw.get("silhouette", region.copy())
        self.disp_pred = kw.get("disp_pred", np.full((Hc, Wc), 10.0))
        self.disp_var_pred = kw.get("disp_var_pred", np.full((Hc, Wc), 1.0))
        self.disp_obs = kw.get("disp_obs", self.disp_pred.copy())
        self.disp_valid = kw.get("disp_valid", np.ones((Hc, Wc), dtype=bool))

    def golden(self, cfg):
        s = cfg.shape
        return golden.observe_shape(
            self.region, self.x0, self.y0, self.shoulder_row, self.shoulder_centre, self.shoulder_width_pred,
            self.head_band, self.d_tc, self.silhouette, self.disp_obs, self.disp_valid, self.disp_pred,
            self.disp_var_pred, n_rows=s.n_shoulder_rows, gap=s.gap, var_floor=s.var_floor, n_top=s.n_top,
            occl_ratio=s.occl_ratio, occl_front_ratio=s.occl_front_ratio, occl_sigma=s.occl_sigma,
            merge_ratio=s.merge_ratio)


def run_torch(items, cfg, B=None, K=None):
    """Stack a list of Inputs (same window size) into (B, K) and call observe_shape."""
    B = B or 1
    K = K or len(items) // B
    Hc, Wc = items[0].region.shape

    def stack(name, dtype=F64):
        a = np.stack([np.asarray(getattr(it, name)) for it in items]).reshape((B, K) + np.shape(getattr(items[0], name)))
        return torch.as_tensor(a, dtype=dtype)

    x0 = stack("x0", torch.long)
    y0 = stack("y0", torch.long)
    v, u = torch.meshgrid(torch.arange(Hc, dtype=F64), torch.arange(Wc, dtype=F64), indexing="ij")
    uv = torch.stack([u + x0[..., None, None], v + y0[..., None, None]], -1)
    win = Window(x0, y0, uv, torch.ones(B, K, Hc, Wc, dtype=torch.bool))
    return observe_shape(stack("region", torch.bool), win, stack("shoulder_row"), stack("shoulder_centre"),
                         stack("shoulder_width_pred"), stack("head_band"), stack("d_tc"),
                         stack("silhouette", torch.bool), stack("disp_obs"), stack("disp_valid", torch.bool),
                         stack("disp_pred"), stack("disp_var_pred"), cfg)


def assert_matches_golden(items, cfg, B=1):
    obs = run_torch(items, cfg, B=B)
    K = len(items) // B
    for i, it in enumerate(items):
        b, k = divmod(i, K)
        y, var, reason = it.golden(cfg)
        assert int(obs.reason[b, k]) == reason, f"item {i}"
        assert bool(obs.used[b, k]) == (reason == 0)
        np.testing.assert_allclose(obs.y[b, k].numpy(), y, atol=1e-9, err_msg=f"item {i}")
        np.testing.assert_allclose(obs.var[b, k].numpy(), var, atol=1e-9, err_msg=f"item {i}")
    return obs


class TestRuns:
    def test_bridge_gaps_matches_golden(self):
        gen = np.random.default_rng(0)
        for _ in range(200):
            row = gen.random(17) < gen.random()
            gap = int(gen.integers(0, 4))
            got = bridge_gaps(torch.as_tensor(row), gap).tolist()
            assert got == golden.bridge_gaps(row, gap)

    def test_nearest_run_matches_golden(self):
        gen = np.random.default_rng(1)
        rows = gen.random((300, 19)) < gen.random((300, 1))
        centres = gen.uniform(-3, 22, 300)
        gaps = [0, 1, 2, 3]
        for gap in gaps:
            xl, xr, found = nearest_run(torch.as_tensor(rows), torch.as_tensor(centres), gap)
            for i in range(300):
                want = golden.nearest_run(rows[i], centres[i], gap)
                assert bool(found[i]) == (want is not None)
                if want is not None:
                    assert (int(xl[i]), int(xr[i])) == want

    def test_gap_wider_than_the_limit_splits_the_run(self):
        m = torch.tensor([1, 1, 1, 0, 0, 0, 1, 1], dtype=torch.bool)
        assert [int(t) for t in nearest_run(m, torch.tensor(1.0), 2)[:2]] == [0, 2]
        assert [int(t) for t in nearest_run(m, torch.tensor(1.0), 3)[:2]] == [0, 7]
        assert [int(t) for t in nearest_run(m, torch.tensor(6.6), 2)[:2]] == [6, 7]

    def test_variance_of_the_mean(self):
        vals = torch.tensor([[10.0, 12.0, 11.0, 13.0, 14.0]], dtype=F64)
        mean, var, n = mean_and_variance(vals, torch.ones_like(vals, dtype=torch.bool), 0.25)
        assert float(mean) == 12.0
        assert float(var) == pytest.approx(10.0 / 20.0)     # sum (W_i - W)^2 / (N (N - 1))
        _, var, _ = mean_and_variance(torch.full((1, 5), 3.0), torch.ones(1, 5, dtype=torch.bool), 0.25)
        assert float(var) == 0.25                            # floored


class TestObserveShape:
    def test_clean_person(self):
        cfg = Config()
        it = Inputs(person_mask(40, 28))
        obs = assert_matches_golden([it], cfg)
        assert obs.reason.tolist() == [[REASON_USED]]
        # torso columns 5..18: W_s = 14, centre 11.5 (+x0); head top row 3 (+y0) + d_tc.
        assert obs.y[0, 0].tolist() == [14.0, 51.5, 53.0]
        assert obs.var[0, 0].tolist() == [cfg.shape.var_floor] * 3  # the floor
        assert obs.reason.dtype == torch.int8

    def test_runs_with_gaps_missing_rows_and_ragged_vertex(self):
        cfg = Config()
        m = person_mask(40, 28)
        m[11, 8:10] = False          # a 2-px gap: bridged
        m[12, 16:19] = False         # shorter row
        m[13, 7:10] = False          # a 3-px gap: the run stops there
        m[14, :] = False             # a row with no run at all
        m[3, 9] = False              # the vertex row still has 4 > N_t pixels
        m[4:6, 9] = False
        m[2, 13] = True              # a column whose top is above l_t
        it = Inputs(m)
        obs = assert_matches_golden([it], cfg)
        assert obs.reason.tolist() == [[REASON_USED]]
        assert obs.var[0, 0, 0] > 0.25 and obs.var[0, 0, 1] > 0.25

    @pytest.mark.parametrize("seed", range(4))
    def test_random_masks_match_golden(self, seed):
        gen = np.random.default_rng(seed)
        cfg = Config().replace(**{"shape.gap": int(gen.integers(0, 4)),
                                  "shape.n_shoulder_rows": int(gen.integers(2, 7))})
        items = []
        for _ in range(6):
            m = person_mask(36, 30, top=int(gen.integers(0, 6)), shoulder=int(gen.integers(10, 16)),
                            torso=(int(gen.integers(2, 8)), int(gen.integers(18, 27))))
            m ^= gen.random(m.shape) < 0.12        # holes and specks
            sil = person_mask(36, 30)
            disp_obs = np.full(m.shape, 10.0) + gen.normal(0, 1, m.shape)
            disp_obs[gen.random(m.shape) < 0.2] = 20.0
            items.append(Inputs(m, x0=int(gen.integers(0, 100)), y0=int(gen.integers(0, 100)),
                                silhouette=sil, disp_obs=disp_obs,
                                disp_valid=gen.random(m.shape) < 0.9,
                                shoulder_width_pred=float(gen.uniform(10, 20))))
            it = items[-1]
            it.shoulder_row = it.y0 + gen.uniform(8, 18)
            it.shoulder_centre = it.x0 + gen.uniform(5, 25)
            it.head_band = np.array([it.x0 + gen.uniform(5, 12), it.x0 + gen.uniform(12, 20)])
        obs = assert_matches_golden(items, cfg, B=2)
        assert obs.y.shape == (2, 3, 3) and obs.used.shape == (2, 3)

    def test_shoulder_rows_outside_the_window(self):
        cfg = Config()
        m = person_mask(40, 28)
        it = Inputs(m, shoulder_row=30 + 39.0)     # rows 37..41: two outside the window
        assert_matches_golden([it], cfg)
        it = Inputs(m, shoulder_row=30 + 41.0)     # only row 39 inside: failed
        obs = assert_matches_golden([it], cfg)
        assert obs.reason.tolist() == [[REASON_REGION_FAILED]]

    def test_region_failed_no_run_on_shoulder_rows(self):
        cfg = Config()
        m = person_mask(40, 28)
        m[10:17] = False                           # shoulder rows 11..15 are empty except one
        m[13, 5:19] = True
        obs = assert_matches_golden([Inputs(m, silhouette=person_mask(40, 28) & m)], cfg)
        assert obs.reason.tolist() == [[REASON_REGION_FAILED]] and not obs.used.any()
        assert obs.y.abs().sum() == 0

    def test_region_failed_vertex(self):
        cfg = Config()
        m = person_mask(40, 28)
        m[:, 9:14] = False                         # nothing in the head band but stray pixels
        m[0, 9:12] = True                          # 3 = N_t pixels: not more than N_t
        obs = assert_matches_golden([Inputs(m, head_band=(40 + 9.5, 40 + 13.5))], cfg)
        assert obs.reason.tolist() == [[REASON_REGION_FAILED]]

    def test_occluded_by_missing_region(self):
        cfg = Config()
        sil = person_mask(40, 28)
        m = sil.copy()
        m[18:] = False                             # most of the torso is not in S_t
        obs = assert_matches_golden([Inputs(m, silhouette=sil)], cfg)
        assert obs.reason.tolist() == [[REASON_OCCLUDED]] and not obs.used.any()
        assert obs.y[0, 0, 0] == 14.0              # still measured, just not used

    def test_occluded_by_something_in_front(self):
        cfg = Config()
        sil = person_mask(40, 28)
        disp_obs = np.full(sil.shape, 10.0)
        disp_obs[20:, :] = 13.5                    # > 10 + 3 * 1: nearer than predicted
        it = Inputs(sil.copy(), silhouette=sil, disp_obs=disp_obs)
        obs = assert_matches_golden([it], cfg)
        assert obs.reason.tolist() == [[REASON_OCCLUDED]]
        it.disp_obs = np.where(disp_obs > 10, 12.5, disp_obs)   # within 3 sigma: not occluded
        obs = assert_matches_golden([it], cfg)
        assert obs.reason.tolist() == [[REASON_USED]]
        it.disp_obs, it.disp_valid = disp_obs, disp_obs < 11   # invalid disparity does not count
        assert assert_matches_golden([it], cfg).reason.tolist() == [[REASON_USED]]

    def test_merged_persons(self):
        cfg = Config()
        m = person_mask(40, 28)
        m[10:, 19:27] = True                       # another person touching the right shoulder
        obs = assert_matches_golden([Inputs(m, silhouette=person_mask(40, 28))], cfg)
        assert obs.reason.tolist() == [[REASON_MERGED]]
        assert obs.y[0, 0, 0] == 22.0              # 5..26 > 1.3 x 14

    @batch_invariance
    def test_batch_invariance(self):
        cfg = Config()
        gen = np.random.default_rng(7)
        items = []
        for _ in range(8):
            m = person_mask(36, 30) ^ (gen.random((36, 30)) < 0.1)
            items.append(Inputs(m, x0=int(gen.integers(0, 50)), y0=int(gen.integers(0, 50)),
                                silhouette=person_mask(36, 30)))
        batched = run_torch(items, cfg, B=4)
        for i, it in enumerate(items):
            alone = run_torch([it], cfg)
            b, k = divmod(i, 2)
            # The decisions (reason, used, runs) compare pixel counts, exact integers in float64,
            # and ratios of them (one division): the same bits in any batch. y and var: a few
            # roundings (16 at most) of pixel coordinates up to 100 px.
            for name, a, c in zip(alone._fields, alone, batched):
                assert_rounding_close(a[0, 0], c[b, k], 16, 100.0, msg=name)

    def test_window_inside_masks_pixels(self):
        cfg = Config()
        it = Inputs(person_mask(40, 28))
        obs = run_torch([it], cfg)
        win = make_window(1, 1, 40, 28, it.x0, it.y0)
        inside = win.inside.clone()
        inside[..., :, 13:] = False                # the right part is outside the hypothesis' box
        win = win._replace(inside=inside)
        t = lambda a, d=F64: torch.as_tensor(np.asarray(a), dtype=d)[None, None]
        out = observe_shape(t(it.region, torch.bool), win, t(it.shoulder_row), t(it.shoulder_centre),
                            t(it.shoulder_width_pred), t(it.head_band), t(it.d_tc),
                            t(it.silhouette, torch.bool), t(it.disp_obs), t(it.disp_valid, torch.bool),
                            t(it.disp_pred), t(it.disp_var_pred), cfg)
        assert out.y[0, 0, 0] == 8.0 and obs.y[0, 0, 0] == 14.0


# ---------------------------------------------------------------- occlusion ([choice]s of docs/method.md section 16.5;
# evidence in docs/notes/2026-12-13-occlusion.md and docs/notes/2026-12-13-behind-an-occluder.md)

def _occl_inputs():
    sil = torch.zeros(1, 1, 4, 10, dtype=torch.bool)
    sil[..., :, 1:9] = True                        # 32 silhouette pixels
    observed = torch.zeros_like(sil)
    observed[..., :, 1:5] = True                   # the left half fully observed
    region = sil.clone()                           # the prior keeps every pixel in S_t
    region[..., :, 3:5] = False                    # half of the observed ones fall out
    disp_valid = observed.clone()
    disp_obs = torch.full(sil.shape, 10.0)
    disp_obs[..., :, 3:5] = 16.0                   # those see something nearer
    return region, sil, observed, disp_obs, disp_valid


def test_occlusion_shares_over_the_observed_pixels():
    from torchtrack.occlusion import in_front, occlusion_shares
    region, sil, observed, disp_obs, disp_valid = _occl_inputs()
    front = in_front(disp_obs, disp_valid, torch.full(sil.shape, 10.0), torch.ones(sil.shape), Config())
    seen, share, n = occlusion_shares(region, sil, front, disp_valid, observed)
    assert n.item() == 32 and seen.item() == pytest.approx(0.5) and share.item() == pytest.approx(0.5)
    # without the observed basis: the paper's shares over all silhouette pixels
    seen_all, share_all, _ = occlusion_shares(region, sil, front, disp_valid)
    assert seen_all.item() == pytest.approx(24 / 32) and share_all.item() == pytest.approx(8 / 32)


def test_front_variance_is_the_observed_one():
    from torchtrack.occlusion import front_variance
    obs_var, valid = torch.tensor([4.0, 4.0]), torch.tensor([True, False])
    assert front_variance(obs_var, valid).tolist() == [4.0, 0.0]


def test_agrees_with_target_per_component():
    from torchtrack.occlusion import agrees_with_target
    obs = torch.tensor([[1.0, 0.0, 10.0], [-2.5, 0.0, 10.0], [1.0, 0.0, 16.0], [1.0, 0.0, 4.0], [9.0, 9.0, 9.0]])
    h = torch.tensor([[1.0, 0.0, 10.0]]).expand(5, 3)
    valid = torch.ones(5, 3, dtype=torch.bool)
    valid[4] = False                                # nothing valid: not observed either
    observed = valid.all(-1)
    got = agrees_with_target(obs, valid, h, torch.ones(5, 3), observed, Config()).tolist()
    # the target; a static background (flow 3.5 px off); an occluder in front; a wall behind; unobserved
    assert got == [True, False, False, False, False]
    wide = agrees_with_target(obs, valid, h, torch.full((5, 3), 9.0), observed, Config()).tolist()
    assert wide == [True, True, True, True, False]   # 3 sigma = 9 px: flow -3.5 and d +-6 pass


def test_occlusion_shares_likely_basis():
    from torchtrack.occlusion import in_front, occlusion_shares
    region, sil, observed, disp_obs, disp_valid = _occl_inputs()
    front = in_front(disp_obs, disp_valid, torch.full(sil.shape, 10.0), torch.ones(sil.shape), Config())
    likely = observed & (disp_obs < 12)
    seen, share, n = occlusion_shares(sil, sil, front, disp_valid, observed, likely)
    # S_t holds the whole silhouette (prior 1); what counts is the observation.
    assert seen.item() == pytest.approx(0.5) and share.item() == pytest.approx(0.5)
    seen_obs, _, _ = occlusion_shares(sil, sil, front, disp_valid, observed)     # in S_t instead
    assert seen_obs.item() == pytest.approx(1.0)


def test_update_region_behind_an_occluder_and_otherwise():
    from torchtrack.occlusion import update_region
    region, sil, observed, disp_obs, disp_valid = _occl_inputs()
    front = torch.zeros_like(region)
    likely = observed.clone()
    likely[..., 0, :] = False                      # one row's observations do not fit the target
    cfg = Config().replace(**{"shape.occl_front_ratio": 0.3, "shape.occl_predict_ratio": 0.2,
                              "shape.occl_min_seen": 0.05})
    yes, no = torch.tensor([[True]]), torch.tensor([[False]])
    behind, entering, little = torch.tensor([[0.9]]), torch.tensor([[0.25]]), torch.tensor([[0.1]])
    seen = lambda v: torch.tensor([[v]])
    assert torch.equal(update_region(region, observed, front, no, behind, cfg, likely, seen(0.0)),
                       region)                      # not occluded: all of S_t
    # Behind an occluder (more than occl_front_ratio in front): the pixels agreeing with the target,
    # however much is in front; prediction only once less than occl_min_seen is seen.
    got = update_region(region, observed, front, yes, behind, cfg, likely, seen(0.5))
    assert torch.equal(got, region & observed & likely)
    assert not update_region(region, observed, front, yes, behind, cfg, likely, seen(0.01)).any()
    # Occluded with less in front: the observed pixels (agreeing or not), prediction only above
    # occl_predict_ratio in front, and the seen share does not blind it.
    assert torch.equal(update_region(region, observed, front, yes, little, cfg, likely, seen(0.01)),
                       region & observed)
    assert not update_region(region, observed, front, yes, entering, cfg, likely, seen(0.5)).any()
    # pixels in front never enter
    front2 = disp_obs > 12
    assert torch.equal(update_region(region, observed, front2, yes, little, cfg, likely, seen(0.5)),
                       region & observed & ~front2)
