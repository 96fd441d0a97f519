"""Windows, the prior (6) and the posterior (3)-(8): batched torch against the NumPy golden."""
import math

import numpy as np
import pytest
import torch

from torchtrack.camera import Camera
from torchtrack.config import Config
from torchtrack.person import render_person
from torchtrack.region import likelihood_variance, model_disparity_variance, posterior, prior, uniform_ranges
from torchtrack.state import to_full
from torchtrack.window import Window, cubature_points, gather_window, hypothesis_window, size_groups

try:
    from tests.golden import person as golden_person
    from tests.golden import region as golden
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import person as golden_person
    from golden import region as golden

CFG = Config()
F64 = torch.float64


def _camera(B=1, dtype=torch.float32):
    cam = Camera.create(f=120.0, cx=64.3, cy=47.8, baseline=0.12, height=1.2, tilt=0.06, dtype=dtype)
    return cam.index(torch.zeros(B, dtype=torch.long))


def _state(B, K, dtype=torch.float32, seed=0):
    g = torch.Generator().manual_seed(seed)
    mean = torch.zeros(B, K, 8, dtype=dtype)
    mean[..., 0] = (torch.rand(B, K, generator=g, dtype=dtype) - 0.5) * 6  # r_y
    mean[..., 1] = (torch.rand(B, K, generator=g, dtype=dtype) - 0.5) * 1.0  # t_x
    mean[..., 2] = 1.0 + (torch.rand(B, K, generator=g, dtype=dtype) - 0.5) * 0.2
    mean[..., 3] = 3.5 + torch.rand(B, K, generator=g, dtype=dtype)
    mean[..., 4:] = (torch.rand(B, K, 4, generator=g, dtype=dtype) - 0.5) * 0.1
    a = torch.randn(B, K, 8, 8, generator=g, dtype=dtype) * 0.03
    cov = a @ a.transpose(-1, -2) + torch.diag(torch.tensor([0.02, 4e-4, 4e-4, 4e-4, 1e-4, 1e-4, 1e-4, 1e-4],
                                                            dtype=dtype))
    return mean, cov


class TestCubature:
    def test_points_reproduce_mean_and_covariance(self):
        mean, cov = _state(2, 3, F64)
        pts, w = cubature_points(mean, cov, 4, 0.2)
        assert pts.shape == (2, 3, 9, 8) and torch.isclose(w.sum(), torch.tensor(1.0, dtype=F64))
        d = pts - mean.unsqueeze(-2)
        torch.testing.assert_close(torch.einsum("p,bkpi->bki", w, d), torch.zeros_like(mean), atol=1e-12, rtol=0)
        second = torch.einsum("p,bkpi,bkpj->bkij", w, d[..., :4], d[..., :4])
        torch.testing.assert_close(second, cov[..., :4, :4], atol=1e-12, rtol=1e-10)
        # The rates are not spread: the silhouette does not depend on them.
        torch.testing.assert_close(d[..., 4:], torch.zeros_like(d[..., 4:]))

    def test_points_equal_golden(self):
        mean, cov = _state(1, 1, F64, seed=3)
        pts, w = cubature_points(mean, cov, 4, 0.2)
        g_pts, g_w = golden.cubature(mean[0, 0].numpy(), cov[0, 0].numpy(), 4, 0.2)
        np.testing.assert_allclose(pts[0, 0].numpy(), np.stack(g_pts), atol=1e-12)
        np.testing.assert_allclose(w.numpy(), np.array(g_w), atol=1e-15)


class TestWindow:
    def test_window_holds_every_silhouette_of_the_cubature_points(self):
        B, K, H, W = 2, 3, 96, 128
        mean, cov = _state(B, K)
        cam = _camera(B)
        win = hypothesis_window(cam, mean, cov, CFG, (H, W))
        assert win.uv.shape[:2] == (B, K) and win.size[0] % 8 == 0 or win.size[0] == H
        pts, _ = cubature_points(mean, cov, 4, CFG.region.cubature_w0)
        q = to_full(pts, CFG.state.free)[..., :6]
        for k in range(K):
            hit = render_person(cam, q[:, k], CFG.model, H, W).hit.any(1)  # (B, H, W)
            inside = torch.zeros(B, H, W, dtype=torch.bool)
            for b in range(B):
                uv = win.uv[b, k][win.inside[b, k]].long()
                inside[b, uv[:, 1], uv[:, 0]] = True
            assert hit.any()
            assert not (hit & ~inside).any(), "a silhouette pixel lies outside its window"

    def test_gather_equals_indexing(self):
        B, K = 3, 2
        mean, cov = _state(B, K)
        cam = _camera(B)
        win = hypothesis_window(cam, mean, cov, CFG, (96, 128))
        maps = torch.randn(2, 96, 128, 3)
        seq = torch.tensor([1, 0, 1])
        got = gather_window(maps, seq, win)
        for b in range(B):
            for k in range(K):
                u, v = win.uv[b, k, ..., 0].long(), win.uv[b, k, ..., 1].long()
                torch.testing.assert_close(got[b, k], maps[seq[b]][v, u])

    @pytest.mark.parametrize("fill", [0.0, 0.3, 0.6, 0.9, 1.0])
    def test_size_groups_partition_and_fill(self, fill):
        g = torch.Generator().manual_seed(int(fill * 10))
        N, H, W = 40, 60, 70
        inside = torch.zeros(N, 1, H, W, dtype=torch.bool)
        hs = torch.randint(0, H + 1, (N,), generator=g).tolist()
        ws = torch.randint(0, W + 1, (N,), generator=g).tolist()
        for i in range(N):
            y, x = i % 5, i % 7
            inside[i, 0, y:y + hs[i], x:x + ws[i]] = True
        win = Window(torch.zeros(N, 1).long(), torch.zeros(N, 1).long(), torch.zeros(N, 1, H, W, 2), inside)
        groups = size_groups(win, fill)
        assert sorted(torch.cat(groups).tolist()) == list(range(N))  # a partition
        def size(i):  # the rounded box of hypothesis i (an empty box counts as one pixel)
            h, w = min(hs[i], H - i % 5), min(ws[i], W - i % 7)
            if h == 0 or w == 0:
                h = w = 1
            return -(-h // 8) * 8, -(-w // 8) * 8

        for grp in groups:
            idx = grp.tolist()
            assert idx == sorted(idx)
            gh, gw = max(size(i)[0] for i in idx), max(size(i)[1] for i in idx)
            for i in idx:  # every member fills at least `fill` of its group's window
                assert size(i)[0] * size(i)[1] >= fill * gh * gw
        if fill == 0.0:
            assert len(groups) == 1
        if fill == 1.0:  # only equal rounded sizes share a window
            assert all(len({size(i) for i in grp.tolist()}) == 1 for grp in groups)
        else:
            assert len(groups) < N

    def test_window_outside_the_image_is_empty(self):
        mean, cov = _state(1, 1)
        mean[..., 1] = 40.0  # 40 m to the side
        win = hypothesis_window(_camera(1), mean, cov * 1e-3, CFG, (96, 128))
        assert not win.inside.any()


class TestPrior:
    def test_cubature_prior_equals_golden(self):
        B, K, H, W = 1, 2, 96, 128
        mean, cov = _state(B, K, F64, seed=5)
        cam = _camera(B, F64)
        win = hypothesis_window(cam, mean, cov, CFG, (H, W))
        p = prior(cam, mean, cov, win, CFG)
        for k in range(K):
            pts, wts = golden.cubature(mean[0, k].numpy(), cov[0, k].numpy(), 4, CFG.region.cubature_w0)
            sel = win.inside[0, k].nonzero()[::7]  # a sample of the window's pixels
            pixels = [(float(win.uv[0, k, y, x, 0]), float(win.uv[0, k, y, x, 1])) for y, x in sel.tolist()]
            expect = golden.prior(120.0, 64.3, 47.8, cam.Q_cw[0].numpy(), pts, wts,
                                  lambda s: np.array([0.0, s[0], 0.0, s[1], s[2], s[3]]), CFG.model, pixels)
            got = p[0, k][sel[:, 0], sel[:, 1]].numpy()
            np.testing.assert_allclose(got, expect, atol=1e-9)
        assert (p[~win.inside] == 0).all()

    def test_cubature_agrees_with_monte_carlo(self):
        B, K, H, W = 1, 2, 96, 128
        mean, cov = _state(B, K, seed=7)
        cam = _camera(B)
        win = hypothesis_window(cam, mean, cov, CFG, (H, W))
        p_cub = prior(cam, mean, cov, win, CFG)
        mc = CFG.replace(**{"region.prior": "mc", "region.mc_samples": 1000})
        p_mc = prior(cam, mean, cov, win, mc, generator=torch.Generator().manual_seed(0))
        support = win.inside & ((p_cub > 0) | (p_mc > 0))
        err = (p_cub - p_mc).abs()[support]
        # Nine silhouettes quantise the prior in steps of 0.1; on its support it follows the
        # MC integral to within a step on average (two MC runs of 1000 samples differ by ~0.01 here).
        assert err.mean() < 0.08, float(err.mean())
        # Both are ~1 deep inside and ~0 far outside; their masses agree.
        mass_c, mass_m = p_cub.sum((-1, -2)), p_mc.sum((-1, -2))
        torch.testing.assert_close(mass_c, mass_m, rtol=0.05, atol=0)


class TestPosterior:
    def _random(self, seed, Hc=4, Wc=5):
        g = torch.Generator().manual_seed(seed)
        B, K, n = 2, 2, 8
        prior_ = torch.rand(B, K, Hc, Wc, generator=g, dtype=F64)
        prior_[0, 0, 0, :2] = torch.tensor([0.0, 1.0], dtype=F64)
        h = torch.randn(B, K, Hc, Wc, 3, generator=g, dtype=F64) * 2
        h[..., 2] = h[..., 2].abs() + 10
        obs = h + torch.randn(B, K, Hc, Wc, 3, generator=g, dtype=F64) * 1.5
        obs[0, 1] += 8.0  # an outlying hypothesis
        valid = torch.rand(B, K, Hc, Wc, 3, generator=g) > 0.25
        valid[1, 0, 0, 0] = False  # a pixel with nothing valid
        var = torch.rand(B, K, Hc, Wc, 3, generator=g, dtype=F64) + 0.1
        jac = torch.randn(B, K, Hc, Wc, 3, n, generator=g, dtype=F64) * 0.5
        a = torch.randn(B, K, n, n, generator=g, dtype=F64) * 0.1
        cov = a @ a.transpose(-1, -2) + 0.01 * torch.eye(n, dtype=F64)
        return prior_, obs, valid, var, h, jac, cov

    @pytest.mark.parametrize("cues", ["both", "flow", "disparity"])
    def test_equals_golden(self, cues):
        prior_, obs, valid, var, h, jac, cov = self._random(1)
        a, b = uniform_ranges(CFG, 320)
        got = posterior(prior_, obs, valid, var, h, jac, cov, flow_range=a, disp_range=b, cues=cues)
        for bb in range(2):
            for k in range(2):
                expect = golden.posterior(prior_[bb, k].numpy(), obs[bb, k].numpy(), valid[bb, k].numpy(),
                                          var[bb, k].numpy(), h[bb, k].numpy(), jac[bb, k].numpy(),
                                          cov[bb, k].numpy(), a, b, cues)
                np.testing.assert_allclose(got[bb, k].numpy(), expect, atol=1e-12, rtol=1e-9)

    def test_invalid_components_may_hold_anything(self):
        """The matcher gives invalid components infinite variance; NaN must not leak either."""
        prior_, obs, valid, var, h, jac, cov = self._random(4)
        ref = posterior(prior_, obs, valid, var, h, jac, cov, flow_range=10.0, disp_range=130.0)
        bad_obs = torch.where(valid, obs, torch.full_like(obs, math.nan))
        bad_var = torch.where(valid, var, torch.full_like(var, math.inf))
        got = posterior(prior_, bad_obs, valid, bad_var, h, jac, cov, flow_range=10.0, disp_range=130.0)
        torch.testing.assert_close(got, ref)
        assert torch.isfinite(got).all()

    def test_missing_components_leave_the_prior(self):
        prior_, obs, valid, var, h, jac, cov = self._random(2)
        got = posterior(prior_, obs, torch.zeros_like(valid), var, h, jac, cov, flow_range=10.0, disp_range=130.0)
        torch.testing.assert_close(got, prior_)

    def test_agreeing_observation_raises_and_outlier_lowers(self):
        prior_, obs, valid, var, h, jac, cov = self._random(3)
        valid = torch.ones_like(valid)
        agree = posterior(prior_, h, valid, var, h, jac, cov, flow_range=10.0, disp_range=130.0)
        far = posterior(prior_, h + 30.0, valid, var, h, jac, cov, flow_range=10.0, disp_range=130.0)
        inner = (prior_ > 0) & (prior_ < 1)
        assert (agree[inner] > prior_[inner]).all()
        assert (far[inner] < prior_[inner]).all()

    def test_uniform_ranges_scale_with_width(self):
        assert uniform_ranges(CFG, 320) == (10.0, 130.0)
        assert uniform_ranges(CFG, 640) == (20.0, 260.0)
        fixed = CFG.replace(**{"matching.scale_with_width": False})
        assert uniform_ranges(fixed, 640) == (10.0, 130.0)


def test_prior_max_lets_observations_take_a_pixel_out():
    """With a prior of 1 the posterior ignores the observation; capped, a mismatch removes the pixel."""
    prior_ = torch.ones(1, 1, 1, 1)
    obs = torch.tensor([[[[[0.0, 0.0, 20.0]]]]])
    h = torch.tensor([[[[[3.0, 0.0, 10.0]]]]])
    valid = torch.ones(1, 1, 1, 1, 3, dtype=torch.bool)
    var = torch.full((1, 1, 1, 1, 3), 0.5)
    jac = torch.zeros(1, 1, 1, 1, 3, 8)
    cov = torch.eye(8).expand(1, 1, 8, 8)
    kw = dict(flow_range=10.0, disp_range=130.0)
    assert posterior(prior_, obs, valid, var, h, jac, cov, **kw).item() == 1.0
    assert posterior(prior_, obs, valid, var, h, jac, cov, prior_max=0.9, **kw).item() < 0.01
    assert posterior(prior_, h, valid, var, h, jac, cov, prior_max=0.9, **kw).item() > 0.99


def test_likelihood_variance_scales_and_floors():
    var = torch.tensor([100.0, 2.0, 0.1, float("inf")])
    assert torch.equal(likelihood_variance(var, CFG.replace(**{"region.obs_var_scale": 1.0})), var)
    got = likelihood_variance(var, CFG.replace(**{"region.obs_var_scale": 0.05}))
    floor = CFG.matching.var_min
    assert torch.allclose(got[:3], torch.tensor([5.0, max(0.1, floor), floor]))
    assert torch.isinf(got[3])  # invalid stays invalid


def test_a_sharper_likelihood_tells_a_faint_background_from_the_target():
    """A faint-texture pixel (W = 15 px^2 from (18)) observing the background's disparity, 4.5 px off
    the target's: with W as is the prior keeps it in S_t; with W scaled to its measured size it leaves."""
    prior_ = torch.full((1, 1, 1, 1), 0.6)
    h = torch.tensor([[[[[1.0, 0.0, 9.0]]]]])
    obs = torch.tensor([[[[[0.0, 0.0, 4.5]]]]])  # a static wall further away
    valid = torch.ones(1, 1, 1, 1, 3, dtype=torch.bool)
    var = torch.full((1, 1, 1, 1, 3), 15.0)
    jac = torch.zeros(1, 1, 1, 1, 3, 8)
    cov = torch.eye(8).expand(1, 1, 8, 8)
    kw = dict(flow_range=10.0, disp_range=130.0)
    assert posterior(prior_, obs, valid, var, h, jac, cov, **kw).item() > CFG.region.t_T
    sharp = likelihood_variance(var, CFG.replace(**{"region.obs_var_scale": 0.05}))
    assert posterior(prior_, obs, valid, sharp, h, jac, cov, **kw).item() < 0.01
    assert posterior(prior_, h, valid, sharp, h, jac, cov, **kw).item() > 0.99  # the target itself stays


def test_model_disparity_variance_is_a_depth_error_seen_in_disparity():
    """``(d^2 sigma_Z / f b)^2`` against the disparities d = f b / Z of the surface moved by +-sigma_Z / 2."""
    fb = torch.tensor([19.0, 36.0], dtype=F64)
    z = torch.tensor([0.8, 5.0], dtype=F64)
    d = (fb / z).reshape(2, 1, 1, 1)
    sigma = 0.01
    got = model_disparity_variance(d, fb, sigma).sqrt().flatten()
    spread = fb / (z - sigma / 2) - fb / (z + sigma / 2)
    assert torch.allclose(got, spread, rtol=1e-3)
    # Close to the camera it is pixels; at walking distances a small part of the 0.29 px floor of W_i.
    at5cm = model_disparity_variance(d, fb, 0.05).sqrt().flatten()
    assert at5cm[0] > 1.0 and at5cm[1] < 0.1
    assert torch.equal(model_disparity_variance(d, fb, 0.0), torch.zeros_like(d))


def test_model_depth_std_keeps_a_surface_off_the_model_in_the_region():
    """A pixel 2.4 px of disparity nearer than the model predicts at 0.8 m (8 cm, a real face in
    front of the model's head): out of S_t with the matcher's variance alone, in it with a model
    error of 5 cm."""
    fb = torch.tensor([19.0])
    h = torch.tensor([[[[[0.0, 0.0, 23.75]]]]])
    obs = torch.tensor([[[[[0.0, 0.0, 26.15]]]]])
    valid = torch.ones(1, 1, 1, 1, 3, dtype=torch.bool)
    var = torch.full((1, 1, 1, 1, 3), 0.29 ** 2)
    jac = torch.zeros(1, 1, 1, 1, 3, 8)
    cov = torch.eye(8).expand(1, 1, 8, 8)
    kw = dict(flow_range=10.0, disp_range=130.0)
    prior_ = torch.full((1, 1, 1, 1), 0.9)
    assert posterior(prior_, obs, valid, var, h, jac, cov, **kw).item() < CFG.region.t_T
    wider = var.clone()
    wider[..., 2] += model_disparity_variance(h[..., 2], fb, 0.05)
    assert posterior(prior_, obs, valid, wider, h, jac, cov, **kw).item() > CFG.region.t_T
    # likelihood_variance adds it to the disparity component alone (scale 1: W_i as given).
    cfg = CFG.replace(**{"region.obs_var_scale": 1.0, "region.model_depth_std": 0.05})
    assert torch.equal(likelihood_variance(var, cfg, h[..., 2], fb), wider)
    with pytest.raises(ValueError, match="model_depth_std"):
        likelihood_variance(var, cfg)
