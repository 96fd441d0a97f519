"""EKF of docs/method.md sections 6 and 10: prediction (9)-(10), information-form update
against the literal gain form (12)-(13), criterion (15)."""
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchtrack.config import Config
from torchtrack.state import free_pose_names
from torchtrack.ekf import (GaussianState, innovation, marginal, motion_model, regate, stride_mask, within_gate,
                            with_nuisance,
                            predict, return_to_level, turn_velocity, update_information, update_level, update_restricted,
                            inflate_to_innovation)

try:
    from tests.golden import ekf as golden
    from tests.rounding import assert_rounding_close, batch_invariance
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import ekf as golden
    from rounding import assert_rounding_close, batch_invariance

F64 = torch.float64
M_CRIT_DEPTH = 64   # (15) sums at most 64 terms r^2 / W (each 2 roundings) in these tests
FREE_SETS = [("ry", "tx", "ty", "tz"), ("ry",), ("tx", "tz"), ("rx", "ry", "rz", "tx", "ty", "tz"),
             ("tz", "ry")]


def cfg_for(free, acc_rot=0.01, acc_trans=0.02):
    return Config().replace(**{"state.free": list(free), "ekf.acc_rot": acc_rot,
                               "ekf.acc_trans": acc_trans})


def random_spd(gen, shape, n, scale=1.0):
    A = torch.randn(*shape, n, n, generator=gen, dtype=F64)
    return scale * (A @ A.transpose(-1, -2) / n + 0.1 * torch.eye(n, dtype=F64))


def random_problem(gen, shape, n, M, p_valid=0.7):
    state = GaussianState(torch.randn(*shape, n, generator=gen, dtype=F64), random_spd(gen, shape, n))
    H = torch.randn(*shape, M, n, generator=gen, dtype=F64)
    W = torch.rand(*shape, M, generator=gen, dtype=F64) * 2 + 0.05
    r = torch.randn(*shape, M, generator=gen, dtype=F64)
    valid = torch.rand(*shape, M, generator=gen) < p_valid
    return state, H, W, r, valid


def update_rounding(s, H, W, r, valid):
    """``(depth, scale)`` of an information update's outputs for :func:`assert_rounding_close`.

    ``J`` and ``g`` sum ``M`` terms (M roundings); the Cholesky factor of ``X~``, the inner
    matrix ``I + L^T J L``, its factor and inverse and the products with ``L`` are each about
    ``n`` deep: depth ``M + 4 n``. Their relative error is amplified by the condition number
    ``kappa`` of the information matrix ``X~^-1 + J``, so the covariance's scale is
    ``kappa max|X~|`` and the mean's ``kappa max|X~| max|g|`` (plus ``max|x~|``).
    """
    M, n = H.shape[-2:]
    Hm = torch.where(valid.unsqueeze(-1), H.expand(valid.shape + (n,)), 0.0)
    w_inv = torch.where(valid, 1.0 / W, 0.0)
    J = Hm.transpose(-1, -2) @ (w_inv.unsqueeze(-1) * Hm)
    g = (Hm * (w_inv * torch.where(valid, r, 0.0)).unsqueeze(-1)).sum(-2)
    kappa = float(torch.linalg.cond(torch.linalg.inv(s.cov) + J).max())
    cov_scale = kappa * float(s.cov.abs().max())
    return M + 4 * n, cov_scale, cov_scale * float(g.abs().max()) + float(s.mean.abs().max())


def assert_spd(cov, sym_tol=1e-12):
    assert torch.allclose(cov, cov.transpose(-1, -2), atol=sym_tol, rtol=0)
    assert torch.linalg.eigvalsh(cov).min() > 0


class TestGaussianState:
    def test_smoke_and_helpers(self):
        s = GaussianState(torch.zeros(3, 2, 4), torch.eye(4).expand(3, 2, 4, 4))
        assert s.dim == 4 and s.batch_shape == (3, 2)
        assert s.to(F64).mean.dtype == F64 and s.to(F64).cov.dtype == F64
        assert s.select(1).mean.shape == (2, 4)
        x = torch.ones(3, 2, 4)
        assert torch.allclose(s.mahalanobis_squared(x), torch.full((3, 2), 4.0))

    def test_unpacks_like_a_tuple(self):
        mean, cov = GaussianState(torch.zeros(2), torch.eye(2))
        assert mean.shape == (2,) and cov.shape == (2, 2)


class TestMotionModel:
    @pytest.mark.parametrize("free", FREE_SETS)
    def test_equals_golden(self, free):
        F, U = motion_model(cfg_for(free), dtype=F64)
        Fg, Ug = golden.motion_model(free, 0.01, 0.02)
        np.testing.assert_allclose(F.numpy(), Fg, rtol=0, atol=0)
        np.testing.assert_allclose(U.numpy(), Ug, rtol=1e-15, atol=1e-20)

    def test_vertical_rate_decay(self):
        cfg = cfg_for(("ry", "tx", "ty", "tz")).replace(**{"ekf.vertical_rate_decay": 0.8})
        F, U = motion_model(cfg, dtype=F64)
        Fg, Ug = golden.motion_model(("ry", "tx", "ty", "tz"), 0.01, 0.02, 0.8)
        np.testing.assert_allclose(F.numpy(), Fg, rtol=0, atol=0)
        assert F[6, 6].item() == pytest.approx(0.8) and F[2, 6].item() == 1.0   # ty's rate decays
        assert torch.equal(F.diagonal()[[4, 5, 7]], torch.ones(3, dtype=F64))   # the others persist
        np.testing.assert_allclose(U.numpy(), Ug, rtol=1e-15, atol=1e-20)
        # Prediction only: the t_y drift of a rate v is bounded by v / (1 - decay).
        x = torch.zeros(8, dtype=F64)
        x[6] = 0.01
        for _ in range(200):
            x = F @ x
        assert x[2].item() == pytest.approx(0.01 / 0.2, rel=1e-9)

    @pytest.mark.parametrize("free", FREE_SETS)
    def test_unobserved_noise_equals_golden(self, free):
        cfg = cfg_for(free).replace(**{"ekf.acc_trans_unobserved": 0.003, "ekf.vertical_rate_decay_unobserved": 0.8,
                                       "ekf.acc_rot_unobserved": 0.004})
        F, U = motion_model(cfg, dtype=F64, unobserved=True)
        Fg, Ug = golden.motion_model(free, 0.004, 0.003, 0.8)
        np.testing.assert_allclose(F.numpy(), Fg, rtol=0, atol=0)
        np.testing.assert_allclose(U.numpy(), Ug, rtol=1e-15, atol=1e-20)
        # Only the noise and t_y's rate change; with acc_rot_unobserved = acc_rot the rotations keep theirs.
        F_obs, U_obs = motion_model(cfg, dtype=F64)
        names = free_pose_names(free)
        iy = len(names) + names.index("ty") if "ty" in names else None
        diff = (F != F_obs).nonzero().tolist()
        assert diff == ([[iy, iy]] if iy is not None else [])
        assert (U != U_obs).any(0).all()
        same_rot = cfg.replace(**{"ekf.acc_rot_unobserved": cfg.ekf.acc_rot})
        changed = (motion_model(same_rot, dtype=F64, unobserved=True)[1] != U_obs).any(0).tolist()
        assert changed == [not c.startswith("r") for c in names] * 2

    def test_layout_is_canonical_order(self):
        assert free_pose_names(("tz", "ry", "tx")) == ("ry", "tx", "tz")
        _, U = motion_model(cfg_for(("tz", "ry"), acc_rot=0.1, acc_trans=1.0), dtype=F64)
        assert U[0, 0].item() == pytest.approx(0.01 / 4)   # ry first
        assert U[1, 1].item() == pytest.approx(1.0 / 4)    # then tz
        assert U[0, 2].item() == pytest.approx(0.01 / 2) and U[1, 3].item() == pytest.approx(0.5)

    def test_default_shapes_dtype(self):
        F, U = motion_model(Config(), 4, dtype=torch.float32, device="cpu")
        assert F.shape == U.shape == (8, 8) and F.dtype == torch.float32
        assert torch.equal(U, U.T) and torch.linalg.eigvalsh(U.double()).min() > -1e-12

    def test_n_free_mismatch(self):
        with pytest.raises(ValueError, match="n_free=3 does not match"):
            motion_model(Config(), 3)


class TestPredict:
    def test_equals_golden(self):
        gen = torch.Generator().manual_seed(0)
        cfg = cfg_for(("ry", "tx", "ty", "tz"))
        F, U = motion_model(cfg, dtype=F64)
        s = GaussianState(torch.randn(8, generator=gen, dtype=F64), random_spd(gen, (), 8))
        p = predict(s, F, U)
        xg, Xg = golden.predict(s.mean.numpy(), s.cov.numpy(), F.numpy(), U.numpy())
        np.testing.assert_allclose(p.mean.numpy(), xg, rtol=1e-14)
        np.testing.assert_allclose(p.cov.numpy(), Xg, rtol=1e-13, atol=1e-15)

    @batch_invariance
    def test_batch_shapes_and_loop(self):
        gen = torch.Generator().manual_seed(1)
        F, U = motion_model(Config(), dtype=F64)
        s = GaussianState(torch.randn(3, 4, 8, generator=gen, dtype=F64), random_spd(gen, (3, 4), 8))
        p = predict(s, F, U)
        assert p.mean.shape == (3, 4, 8) and p.cov.shape == (3, 4, 8, 8)
        for b in range(3):
            for k in range(4):
                one = predict(s.select((b, k)), F, U)
                # F x: 8-term sums; F X F^T + U: two 8-term products and a sum, 17 deep, of
                # values up to |F|^2 |X| (|F| <= 2 entries per row of size <= 1).
                assert_rounding_close(p.mean[b, k], one.mean, 8, 2 * float(s.mean.abs().max()), msg="mean")
                assert_rounding_close(p.cov[b, k], one.cov, 17, 4 * float(s.cov.abs().max()), msg="cov")

    def test_grows_covariance(self):
        gen = torch.Generator().manual_seed(2)
        F, U = motion_model(Config(), dtype=F64)
        s = GaussianState(torch.zeros(16, 8, dtype=F64), random_spd(gen, (16,), 8, scale=1e-3))
        p = predict(s, F, U)
        # X~ - F X F^T = U is PSD, and det F = 1 so det X~ >= det X.
        assert torch.linalg.eigvalsh(p.cov - F @ s.cov @ F.T).min() > -1e-15
        assert (torch.logdet(p.cov) > torch.logdet(s.cov)).all()
        diag = GaussianState(torch.zeros(8, dtype=F64), torch.eye(8, dtype=F64) * 1e-2)
        assert (predict(diag, F, U).cov.diagonal() > diag.cov.diagonal()).all()

    def test_return_to_level(self):
        gen = torch.Generator().manual_seed(3)
        s = GaussianState(torch.randn(5, 3, 8, generator=gen, dtype=F64), random_spd(gen, (5, 3), 8))
        level = torch.randn(5, 3, generator=gen, dtype=F64)
        where = torch.rand(5, 3, generator=gen) < 0.5
        r = return_to_level(s, 2, level, 0.25, where)
        # Only component 2 where asked: level + 0.25 (x - level); the covariance is left as it is.
        expected = s.mean.clone()
        expected[..., 2] = torch.where(where, 0.75 * level + 0.25 * s.mean[..., 2], s.mean[..., 2])
        torch.testing.assert_close(r.mean, expected, rtol=1e-14, atol=1e-15)
        assert r.cov is s.cov
        assert return_to_level(s, 2, level, 1.0, where) is s   # 1: off, exactly the prediction

    def test_turn_velocity_equals_golden(self):
        # The golden turns the direction angle and takes a central-difference Jacobian (its
        # truncation error ~1e-12 relative for these sizes); the torch form is the closed rotation.
        gen = torch.Generator().manual_seed(4)
        for _ in range(5):
            s = GaussianState(torch.randn(8, generator=gen, dtype=F64) * 0.3, random_spd(gen, (), 8, 1e-2))
            got = turn_velocity(s, 4, 5, 7)   # free ry, tx, ty, tz: r_y's rate 4, t'_x 5, t'_z 7
            xg, Xg = golden.turn_velocity(s.mean.numpy(), s.cov.numpy(), 4, 5, 7)
            np.testing.assert_allclose(got.mean.numpy(), xg, rtol=1e-12, atol=1e-14)
            np.testing.assert_allclose(got.cov.numpy(), Xg, rtol=1e-7, atol=1e-10)

    def test_turn_velocity_turns_the_walk(self):
        gen = torch.Generator().manual_seed(5)
        s = GaussianState(torch.randn(6, 4, 8, generator=gen, dtype=F64) * 0.3, random_spd(gen, (6, 4), 8, 1e-2))
        got = turn_velocity(s, 4, 5, 7)
        v0, v1 = s.mean[..., [5, 7]], got.mean[..., [5, 7]]
        # The speed is kept, the direction atan2(t'_x, t'_z) moves by the rate, nothing else changes.
        torch.testing.assert_close(v1.norm(dim=-1), v0.norm(dim=-1), rtol=1e-13, atol=0)
        turned = torch.atan2(v1[..., 0], v1[..., 1]) - torch.atan2(v0[..., 0], v0[..., 1]) - s.mean[..., 4]
        torch.testing.assert_close(torch.remainder(turned + torch.pi, 2 * torch.pi) - torch.pi,
                                   torch.zeros_like(turned), rtol=0, atol=1e-12)
        rest = [0, 1, 2, 3, 4, 6]
        assert torch.equal(got.mean[..., rest], s.mean[..., rest])
        assert torch.linalg.eigvalsh(got.cov).min() > 0
        still = GaussianState(s.mean.clone(), s.cov)
        still.mean[..., 4] = 0.0       # no turn: the same mean; the rate's uncertainty enters the velocity's
        same = turn_velocity(still, 4, 5, 7)
        assert torch.equal(same.mean, still.mean)
        torch.testing.assert_close(same.cov[..., rest, :][..., rest], s.cov[..., rest, :][..., rest], rtol=0, atol=0)

    def test_update_level(self):
        level = torch.tensor([[1.0, 2.0, 3.0]], dtype=F64)
        value = torch.tensor([[3.0, 4.0, 5.0]], dtype=F64)
        got = update_level(level, value, 0.1, torch.tensor([[True, False, True]]))
        torch.testing.assert_close(got, torch.tensor([[1.2, 2.0, 3.2]], dtype=F64))

    def test_bad_model_shape(self):
        F, U = motion_model(Config())
        s = GaussianState(torch.zeros(4), torch.eye(4))
        with pytest.raises(ValueError, match=r"must end in \(4, 4\)"):
            predict(s, F, U)


def ill_conditioned_problem(seed, n=8, M=4000):
    """A float32 update like that of a hypothesis drifted close to the camera: Jacobians of
    thousands of pixels per unit in some directions, so ``I + L^T J L`` has a condition
    number of 1e8-1e9."""
    gen = torch.Generator().manual_seed(seed)
    Q, _ = torch.linalg.qr(torch.randn(n, n, generator=gen, dtype=F64))
    ev = torch.tensor([1e-5, 1e-5, 2e-5, 3e-5, 2e-3, 2e-3, 3e-3, 3e-3], dtype=F64)
    cov = Q @ torch.diag(ev) @ Q.T
    scale = torch.tensor([5e3, 3e3, 1e3, 1e2, 1.0, 1e-2, 1e-3, 1e-3], dtype=F64)
    R, _ = torch.linalg.qr(torch.randn(n, n, generator=gen, dtype=F64))
    H = (torch.randn(M, n, generator=gen, dtype=F64) * scale) @ R.T
    W = torch.rand(M, generator=gen, dtype=F64) + 0.1
    r = torch.randn(M, generator=gen, dtype=F64)
    mean = torch.randn(n, generator=gen, dtype=F64) * 0.1
    return GaussianState(mean.float(), cov.float()), H.float(), W.float(), r.float()


def plain_float32_inner(state, H, W):
    """``I + L^T J L`` as float32 gives it, and whether float32 Cholesky factorises it."""
    L = torch.linalg.cholesky(state.cov)
    inner = torch.eye(state.cov.shape[-1]) + L.T @ ((H.T / W) @ H) @ L
    return inner, torch.linalg.cholesky_ex(0.5 * (inner + inner.T)).info.item() == 0


class TestIllConditionedUpdate:
    """A lost hypothesis far off (near the camera) must not stop a batch nor come out as garbage."""

    @pytest.mark.parametrize("seed", [0, 1, 2, 4])
    def test_float32_equals_float64_of_the_same_inputs(self, seed):
        s, H, W, r = ill_conditioned_problem(seed)
        inner, factorises = plain_float32_inner(s, H, W)
        assert inner.diagonal().sum() > 1e6  # beyond what float32 solves reliably
        valid = torch.ones(H.shape[0], dtype=torch.bool)
        out = update_information(s, H, W, r, valid)
        ref = update_information(GaussianState(s.mean.double(), s.cov.double()), H.double(), W.double(),
                                 r.double(), valid)
        assert torch.isfinite(out.state.mean).all() and torch.isfinite(out.state.cov).all()
        torch.testing.assert_close(out.state.cov, out.state.cov.T, rtol=0, atol=0)
        assert torch.linalg.eigvalsh(out.state.cov.double()).min() > 0
        scale = ref.state.mean.abs().max().item()
        torch.testing.assert_close(out.state.mean.double(), ref.state.mean, rtol=0, atol=1e-5 * scale)
        torch.testing.assert_close(out.state.cov.double(), ref.state.cov, rtol=0,
                                   atol=1e-5 * ref.state.cov.abs().max().item())

    def test_a_failing_factorisation_is_exercised(self):
        # seed 1: float32 Cholesky of the inner matrix fails outright (it stopped a batch before)
        s, H, W, r = ill_conditioned_problem(1)
        assert not plain_float32_inner(s, H, W)[1]
        out = update_information(s, H, W, r, torch.ones(H.shape[0], dtype=torch.bool))
        assert torch.isfinite(out.state.mean).all() and torch.isfinite(out.state.cov).all()

    def test_well_conditioned_neighbours_unchanged(self):
        # the redone element does not touch the others of the batch
        bad, Hb, Wb, rb = ill_conditioned_problem(1)
        gen = torch.Generator().manual_seed(7)
        good, H, W, r, _ = random_problem(gen, (), 8, Hb.shape[0])
        good = GaussianState(good.mean.float(), good.cov.float())
        H, W, r = H.float(), W.float(), r.float()
        valid = torch.ones(2, Hb.shape[0], dtype=torch.bool)
        both = update_information(GaussianState(torch.stack([good.mean, bad.mean]), torch.stack([good.cov, bad.cov])),
                                  torch.stack([H, Hb]), torch.stack([W, Wb]), torch.stack([r, rb]), valid)
        alone = update_information(good, H, W, r, valid[0])
        torch.testing.assert_close(both.state.mean[0], alone.state.mean)
        torch.testing.assert_close(both.state.cov[0], alone.state.cov)
        assert torch.isfinite(both.state.cov[1]).all()


class TestUpdate:
    @pytest.mark.parametrize("seed", range(12))
    def test_information_form_equals_gain_form(self, seed):
        gen = torch.Generator().manual_seed(seed)
        n = 2 * int(torch.randint(1, 7, (1,), generator=gen))
        M = int(torch.randint(1, 40, (1,), generator=gen))
        s, H, W, r, valid = random_problem(gen, (), n, M)
        out = update_information(s, H, W, r, valid)
        xg, Xg, Cg, ng = golden.update_gain(s.mean.numpy(), s.cov.numpy(), H.numpy(), W.numpy(),
                                            r.numpy(), valid.numpy())
        np.testing.assert_allclose(out.state.mean.numpy(), xg, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(out.state.cov.numpy(), Xg, rtol=1e-9, atol=1e-12)
        assert out.n_obs.item() == ng
        assert out.criterion.item() == pytest.approx(Cg, rel=1e-12, abs=0)

    def test_many_observations_equal_gain_form(self):
        # m in the thousands, as for a region of pixels
        gen = torch.Generator().manual_seed(99)
        s, H, W, r, valid = random_problem(gen, (), 8, 3000, p_valid=0.5)
        out = update_information(s, H, W, r, valid)
        xg, Xg, Cg, ng = golden.update_gain(s.mean.numpy(), s.cov.numpy(), H.numpy(), W.numpy(),
                                            r.numpy(), valid.numpy())
        np.testing.assert_allclose(out.state.mean.numpy(), xg, rtol=1e-8, atol=1e-12)
        # the gain form inverts a 1500 x 1500 matrix: compare relative to the matrix norm
        np.testing.assert_allclose(out.state.cov.numpy(), Xg, rtol=0, atol=1e-8 * np.abs(Xg).max())
        assert out.n_obs.item() == ng and out.criterion.item() == pytest.approx(Cg, rel=1e-12)

    @batch_invariance
    def test_batch_equals_per_element_loop(self):
        gen = torch.Generator().manual_seed(3)
        s, H, W, r, valid = random_problem(gen, (3, 4), 8, 25)
        valid[1, 2] = False  # one element with no observation
        out = update_information(s, H, W, r, valid)
        assert out.state.mean.shape == (3, 4, 8) and out.state.cov.shape == (3, 4, 8, 8)
        assert out.criterion.shape == out.n_obs.shape == (3, 4)
        depth, cov_scale, mean_scale = update_rounding(s, H, W, r, valid)
        for b in range(3):
            for k in range(4):
                one = update_information(s.select((b, k)), H[b, k], W[b, k], r[b, k], valid[b, k])
                assert_rounding_close(out.state.mean[b, k], one.state.mean, depth, mean_scale, msg="mean")
                assert_rounding_close(out.state.cov[b, k], one.state.cov, depth, cov_scale, msg="cov")
                # (15): a mean of the 25 terms r^2 / W, two roundings each.
                crit_scale = float((r ** 2 / W).abs().max())
                assert_rounding_close(out.criterion[b, k], one.criterion, M_CRIT_DEPTH, crit_scale, msg="C")
                assert out.n_obs[b, k] == one.n_obs

    @batch_invariance
    def test_broadcast_shared_jacobian(self):
        gen = torch.Generator().manual_seed(4)
        s, H, W, r, valid = random_problem(gen, (2, 3), 4, 10)
        out = update_information(s, H[0, 0], W, r, valid)  # H (M, n) shared
        ref = update_information(s, H[0, 0].expand(2, 3, 10, 4), W, r, valid)
        # One computation at two shapes: the batched products may run another BLAS kernel.
        depth, cov_scale, mean_scale = update_rounding(s, H[0, 0], W, r, valid)
        assert_rounding_close(out.state.cov, ref.state.cov, depth, cov_scale, msg="cov")
        assert_rounding_close(out.state.mean, ref.state.mean, depth, mean_scale, msg="mean")

    @batch_invariance
    def test_prediction_only_passes_through_exactly(self):
        gen = torch.Generator().manual_seed(5)
        s, H, W, r, valid = random_problem(gen, (2, 3), 8, 12)
        valid[0] = False
        H[0], W[0], r[0] = float("nan"), 0.0, float("inf")   # garbage where invalid
        out = update_information(s, H, W, r, valid)
        assert torch.equal(out.state.mean[0], s.mean[0]) and torch.equal(out.state.cov[0], s.cov[0])
        assert (out.n_obs[0] == 0).all() and (out.criterion[0] == 0).all()
        assert torch.isfinite(out.state.cov).all() and torch.isfinite(out.state.mean).all()
        ref = update_information(s.select(1), H[1], W[1], r[1], valid[1])
        depth, cov_scale, _ = update_rounding(s.select(1), H[1], W[1], r[1], valid[1])
        assert_rounding_close(out.state.cov[1], ref.state.cov, depth, cov_scale, msg="cov")

    def test_zero_observations(self):
        s = GaussianState(torch.ones(2, 4), torch.eye(4).expand(2, 4, 4))
        out = update_information(s, torch.zeros(2, 0, 4), torch.zeros(2, 0), torch.zeros(2, 0),
                                 torch.zeros(2, 0, dtype=torch.bool))
        assert torch.equal(out.state.mean, s.mean) and (out.n_obs == 0).all()

    def test_invalid_entries_ignored(self):
        gen = torch.Generator().manual_seed(6)
        s, H, W, r, valid = random_problem(gen, (5,), 6, 20)
        H2, W2, r2 = H.clone(), W.clone(), r.clone()
        H2[~valid], W2[~valid], r2[~valid] = float("nan"), -1.0, float("nan")
        a = update_information(s, H, W, r, valid)
        b = update_information(s, H2, W2, r2, valid)
        assert torch.equal(a.state.mean, b.state.mean) and torch.equal(a.criterion, b.criterion)

    def test_update_shrinks_covariance(self):
        gen = torch.Generator().manual_seed(7)
        s, H, W, r, valid = random_problem(gen, (10,), 8, 15)
        out = update_information(s, H, W, r, valid)
        assert torch.linalg.eigvalsh(s.cov - out.state.cov).min() > -1e-12
        assert (torch.logdet(out.state.cov) < torch.logdet(s.cov)).all()

    def test_sequential_equals_joint(self):
        # with a linear model, updating with A then B equals updating with A and B
        gen = torch.Generator().manual_seed(8)
        s, H, W, r, valid = random_problem(gen, (4,), 8, 30, p_valid=1.0)
        joint = update_information(s, H, W, r, valid)
        first = update_information(s, H[:, :12], W[:, :12], r[:, :12], valid[:, :12])
        r2 = r[:, 12:] - (H[:, 12:] @ (first.state.mean - s.mean).unsqueeze(-1)).squeeze(-1)
        second = update_information(first.state, H[:, 12:], W[:, 12:], r2, valid[:, 12:])
        torch.testing.assert_close(second.state.mean, joint.state.mean, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(second.state.cov, joint.state.cov, rtol=1e-10, atol=1e-12)

    def test_float32_close_to_float64(self):
        gen = torch.Generator().manual_seed(9)
        s, H, W, r, valid = random_problem(gen, (2, 2), 8, 200)
        ref = update_information(s, H, W, r, valid)
        out = update_information(s.to(torch.float32), H.float(), W.float(), r.float(), valid)
        assert out.state.mean.dtype == torch.float32
        torch.testing.assert_close(out.state.mean.double(), ref.state.mean, rtol=1e-3, atol=1e-4)
        torch.testing.assert_close(out.state.cov.double(), ref.state.cov, rtol=1e-3, atol=1e-5)

    def test_exceptions(self):
        s = GaussianState(torch.zeros(2, 4), torch.eye(4).expand(2, 4, 4))
        H, W, r = torch.zeros(2, 5, 4), torch.ones(2, 5), torch.zeros(2, 5)
        v = torch.ones(2, 5, dtype=torch.bool)
        with pytest.raises(ValueError, match=r"H \(2, 5, 3\) must be \(\.\.\., M, 4\)"):
            update_information(s, torch.zeros(2, 5, 3), W, r, v)
        with pytest.raises(ValueError, match=r"W_diag \(2, 4\) must be \(\.\.\., 5\)"):
            update_information(s, H, torch.ones(2, 4), r, v)
        with pytest.raises(ValueError, match=r"residual .* must be"):
            update_information(s, H, W, torch.zeros(2, 6), v)
        with pytest.raises(TypeError, match="valid must be a bool tensor"):
            update_information(s, H, W, r, v.float())
        with pytest.raises(ValueError, match="cov"):
            update_information(GaussianState(torch.zeros(2, 4), torch.eye(3)), H, W, r, v)

    @pytest.mark.slow
    def test_torch_compile(self):
        gen = torch.Generator().manual_seed(10)
        s, H, W, r, valid = random_problem(gen, (2, 3), 8, 20)
        compiled = torch.compile(update_information)
        a, b = compiled(s, H, W, r, valid), update_information(s, H, W, r, valid)
        torch.testing.assert_close(a.state.cov, b.state.cov)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1),
       free=st.sampled_from(FREE_SETS),
       acc=st.floats(1e-4, 1.0),
       log_w=st.floats(-4.0, 4.0),
       p_valid=st.sampled_from([0.0, 0.05, 0.5, 1.0]))
def test_covariance_stays_spd_over_many_steps(seed, free, acc, log_w, p_valid):
    """200 predict/update steps x 6 filters per example: symmetric positive definite throughout."""
    gen = torch.Generator().manual_seed(seed)
    cfg = cfg_for(free, acc_rot=acc, acc_trans=acc)
    F, U = motion_model(cfg, dtype=F64)
    n = F.shape[0]
    s = GaussianState(torch.zeros(2, 3, n, dtype=F64),
                      torch.eye(n, dtype=F64).expand(2, 3, n, n) * 1e-2)
    M = 6
    for _ in range(200):
        s = predict(s, F, U)
        H = torch.randn(2, 3, M, n, generator=gen, dtype=F64) * 10 ** torch.empty(1).uniform_(-1, 2, generator=gen).item()
        W = 10 ** (log_w + torch.rand(2, 3, M, generator=gen, dtype=F64))
        r = torch.randn(2, 3, M, generator=gen, dtype=F64) * W.sqrt()
        valid = torch.rand(2, 3, M, generator=gen) < p_valid
        out = update_information(s, H, W, r, valid)
        s = out.state
        assert torch.equal(s.cov, s.cov.transpose(-1, -2))
        assert torch.isfinite(s.mean).all()
    assert torch.linalg.eigvalsh(s.cov).min() > 0


def test_stride_mask():
    v, u = torch.meshgrid(torch.arange(5), torch.arange(6), indexing="ij")
    m = stride_mask(u, v, 2)
    assert m.shape == (5, 6) and m.sum() == 9 and m[0, 0] and not m[1, 0] and m[4, 4]
    assert stride_mask(u, v, 1).all()
    # the image's grid: a window starting at an odd column keeps the image's even columns
    assert stride_mask(u[:, 1:], v[:, 1:], 2)[0].tolist() == [False, True, False, True, False]
    with pytest.raises(ValueError, match="stride must be >= 1"):
        stride_mask(u, v, 0)


class TestUpdateRestricted:
    """One scalar observation through a gain restricted to some components (the walking direction's update)."""

    def _state(self, seed=0, n=8):
        g = torch.Generator().manual_seed(seed)
        A = torch.randn(3, n, n, generator=g, dtype=torch.float64)
        cov = A @ A.transpose(-1, -2) / n + 0.1 * torch.eye(n, dtype=torch.float64)
        return GaussianState(torch.randn(3, n, generator=g, dtype=torch.float64), cov)

    def test_every_component_is_the_optimal_update(self):
        s = self._state()
        H = torch.zeros(3, 8, dtype=torch.float64)
        H[:, 0] = 1.0
        W = torch.full((3,), 0.3, dtype=torch.float64)
        r = torch.tensor([0.2, -0.5, 1.0], dtype=torch.float64)
        got = update_restricted(s, H, W, r, torch.ones(3, dtype=torch.bool), torch.ones(8, dtype=torch.bool))
        want = update_information(s, H[:, None], W[:, None], r[:, None], torch.ones(3, 1, dtype=torch.bool)).state
        torch.testing.assert_close(got.mean, want.mean, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(got.cov, want.cov, rtol=1e-10, atol=1e-12)

    def test_only_the_chosen_components_move(self):
        s = self._state(1)
        H = torch.zeros(3, 8, dtype=torch.float64)
        H[:, 0] = 1.0
        mask = torch.zeros(8, dtype=torch.bool)
        mask[[0, 4]] = True
        r = torch.tensor([0.2, -0.5, 1.0], dtype=torch.float64)
        valid = torch.tensor([True, True, False])
        got = update_restricted(s, H, torch.full((3,), 0.3, dtype=torch.float64), r, valid, mask)
        moved = (got.mean - s.mean).abs() > 0
        assert not moved[:, ~mask].any() and moved[:2, 0].all()
        assert torch.equal(got.mean[2], s.mean[2]) and torch.equal(got.cov[2], s.cov[2])   # not valid: kept
        # The Joseph form's covariance is that of the estimate made with this gain: check it by sampling.
        g = torch.Generator().manual_seed(2)
        L = torch.linalg.cholesky(s.cov[0])
        x = s.mean[0] + (L @ torch.randn(8, 200_000, generator=g, dtype=torch.float64)).T   # truths
        y = x[:, 0] + 0.3 ** 0.5 * torch.randn(200_000, generator=g, dtype=torch.float64)   # measurements
        ph = s.cov[0] @ H[0]
        K = torch.where(mask, ph, torch.zeros_like(ph)) / (H[0] @ ph + 0.3)
        est = s.mean[0] + (y - s.mean[0, 0])[:, None] * K
        sample = torch.cov((est - x).T)
        torch.testing.assert_close(got.cov[0], sample, atol=0.02, rtol=0.03)
        assert torch.linalg.eigvalsh(got.cov).min() > 0


class TestInflateToInnovation:
    """The rotation's variance widened until the walking direction is ``sigma`` innovation stds off
    (``ekf.facing_inflate``)."""

    def _case(self, r):
        g = torch.Generator().manual_seed(5)
        A = torch.randn(3, 8, 8, generator=g, dtype=torch.float64)
        cov = A @ A.transpose(-1, -2) / 8 + 0.01 * torch.eye(8, dtype=torch.float64)
        s = GaussianState(torch.randn(3, 8, generator=g, dtype=torch.float64), cov)
        H = torch.zeros(3, 8, dtype=torch.float64)
        H[:, 0] = 1.0
        mask = torch.zeros(8, dtype=torch.bool)
        mask[[0, 4]] = True                 # r_y and its rate
        W = torch.full((3,), 0.2, dtype=torch.float64)
        return s, H, W, torch.as_tensor(r, dtype=torch.float64), mask

    def test_a_far_observation_is_exactly_sigma_stds_off_after(self):
        s, H, W, r, mask = self._case([5.0, -4.0, 0.1])
        valid = torch.tensor([True, True, True])
        got = inflate_to_innovation(s, H, W, r, valid, mask, 2.0)
        S = got.cov[:, 0, 0] + W
        torch.testing.assert_close(r[:2] ** 2 / S[:2], torch.full((2,), 4.0, dtype=torch.float64))
        # within 2 stds already: kept exactly
        assert torch.equal(got.cov[2], s.cov[2])
        # the other components' covariance untouched, the correlation of r_y with them unchanged
        keep = ~mask
        assert torch.equal(got.cov[:, keep][:, :, keep], s.cov[:, keep][:, :, keep])
        corr = lambda c: c[:, 0, 1] / (c[:, 0, 0] * c[:, 1, 1]).sqrt()
        torch.testing.assert_close(corr(got.cov), corr(s.cov))
        assert torch.equal(got.mean, s.mean)
        assert torch.linalg.eigvalsh(got.cov).min() > 0

    def test_off_and_not_valid_keep_the_state(self):
        s, H, W, r, mask = self._case([5.0, -4.0, 3.0])
        assert inflate_to_innovation(s, H, W, r, torch.ones(3, dtype=torch.bool), mask, 0.0) is s
        got = inflate_to_innovation(s, H, W, r, torch.tensor([False, True, False]), mask, 2.0)
        assert torch.equal(got.cov[0], s.cov[0]) and torch.equal(got.cov[2], s.cov[2])
        assert not torch.equal(got.cov[1], s.cov[1])

    def test_the_following_update_takes_most_of_a_far_observation(self):
        # A confident, wrong r_y (std 0.03 rad) and a walking direction 0.6 rad off with std 0.1:
        # the plain update moves r_y by 8 %, after widening to 2 stds by 1 - 4 W / r^2 = 89 %.
        n = 8
        s = GaussianState(torch.zeros(1, n, dtype=torch.float64),
                          torch.diag(torch.full((n,), 0.03 ** 2, dtype=torch.float64))[None])
        H = torch.zeros(1, n, dtype=torch.float64)
        H[:, 0] = 1.0
        W, r = torch.full((1,), 0.01, dtype=torch.float64), torch.full((1,), 0.6, dtype=torch.float64)
        mask = torch.zeros(n, dtype=torch.bool)
        mask[[0, 4]] = True
        valid = torch.ones(1, dtype=torch.bool)
        plain = update_restricted(s, H, W, r, valid, mask)
        wide = update_restricted(inflate_to_innovation(s, H, W, r, valid, mask, 2.0), H, W, r, valid, mask)
        assert float(plain.mean[0, 0]) == pytest.approx(0.6 * 0.0009 / 0.0109)
        assert float(wide.mean[0, 0]) == pytest.approx(0.6 * (1 - 4 * 0.01 / 0.36))


class TestRegate:
    """The second gate at the posterior (``ekf.gate_passes = 2``) against an update of the right
    observations alone."""

    def case(self, wrong_share):
        g = torch.Generator().manual_seed(4)
        n, m = 4, 400
        truth = torch.tensor([0.3, -0.2, 0.1, 0.05], dtype=torch.float64)
        prior = GaussianState(torch.zeros(n, dtype=torch.float64), torch.eye(n, dtype=torch.float64) * 4.0)
        H = torch.randn(m, n, generator=g, dtype=torch.float64)
        W = torch.full((m,), 0.04, dtype=torch.float64)
        r = H @ truth + 0.2 * torch.randn(m, generator=g, dtype=torch.float64)
        wrong = torch.arange(m) < int(wrong_share * m)
        other = truth + torch.tensor([0.0, 0.0, 0.8, 0.6], dtype=torch.float64)
        r = torch.where(wrong, r + H @ (other - truth), r)      # a coherent group: another state's
        return prior, H, W, r, wrong, truth

    def test_a_coherent_wrong_group_is_removed(self):
        prior, H, W, r, wrong, truth = self.case(0.25)
        valid = torch.ones_like(wrong)
        first = within_gate(*innovation(prior, H, W, r, valid), valid, 3.0)
        assert bool(first[wrong].all())                        # the wide prediction lets them all in
        dragged = update_information(prior, H, W, r, first).state
        second = regate(prior, dragged, H, W, r, first, 3.0)
        assert float(second[wrong].float().mean()) < 0.6 and float(second[~wrong].float().mean()) > 0.9
        again = update_information(prior, H, W, r, second).state
        oracle = update_information(prior, H, W, r, ~wrong).state
        before = float((dragged.mean - oracle.mean).norm())     # 0.25 when written
        after = float((again.mean - oracle.mean).norm())        # 0.08
        assert before > 0.2 and after < 0.4 * before

    def test_no_majority_keeps_the_first_gate(self):
        prior, H, W, r, wrong, _ = self.case(0.5)
        r = torch.where(wrong, r + 4.0, r - 2.0)          # two halves, the posterior between them
        valid = torch.ones_like(wrong)
        post = update_information(prior, H, W, r, valid).state
        assert torch.equal(regate(prior, post, H, W, r, valid, 3.0), valid)


class TestNuisance:
    """A one-frame offset shared by some observations (``ekf.pixel_heading_std``): the augmented
    update, marginalised, against the gain form (12)-(13) with the full covariance
    ``W + std^2 h h^T`` in NumPy."""

    @pytest.mark.parametrize("std", [0.05, 0.3, 3.0])
    def test_equals_the_correlated_gain_form(self, std):
        g = torch.Generator().manual_seed(11)
        n, m, col = 5, 40, 1
        prior = GaussianState(torch.randn(n, generator=g, dtype=F64), random_spd(g, (), n))
        H = torch.randn(m, n, generator=g, dtype=F64)
        W = torch.rand(m, generator=g, dtype=F64) + 0.1
        r = torch.randn(m, generator=g, dtype=F64)
        rows = torch.arange(m) < 30                           # the last 10 (the "shape") do not see it
        valid = torch.rand(m, generator=g) < 0.8
        aug, Ha = with_nuisance(prior, H, rows, col, std)
        got = marginal(update_information(aug, Ha, W, r, valid).state, n)
        # oracle: the valid rows, R = diag(W) + std^2 h h^T, K = X H^T (H X H^T + R)^-1
        Hn, Wn, rn, v = H.numpy(), W.numpy(), r.numpy(), valid.numpy()
        h = np.where(rows.numpy(), Hn[:, col], 0.0)[v]
        Hv = Hn[v]
        R = np.diag(Wn[v]) + std ** 2 * np.outer(h, h)
        X = prior.cov.numpy()
        K = X @ Hv.T @ np.linalg.inv(Hv @ X @ Hv.T + R)
        np.testing.assert_allclose(got.mean.numpy(), prior.mean.numpy() + K @ rn[v], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(got.cov.numpy(), (np.eye(n) - K @ Hv) @ X, rtol=1e-9, atol=1e-10)

    def test_weight_scales_the_std_per_element(self):
        # ekf.pixel_offset_speed: per element of the batch the rows see weight * w. Weight 0 is the
        # plain update (a body at rest), weight 0.5 with std is weight 1 with std / 2.
        g = torch.Generator().manual_seed(5)
        n, m = 4, 30
        prior = GaussianState(torch.randn(3, n, generator=g, dtype=F64), random_spd(g, (3,), n))
        H = torch.randn(3, m, n, generator=g, dtype=F64)
        W = torch.rand(3, m, generator=g, dtype=F64) + 0.1
        r = torch.randn(3, m, generator=g, dtype=F64)
        valid, rows = torch.ones(3, m, dtype=torch.bool), torch.arange(m) < 20
        weight = torch.tensor([0.0, 0.5, 1.0], dtype=F64)
        aug, Ha = with_nuisance(prior, H, rows, 0, 0.4, weight)
        got = marginal(update_information(aug, Ha, W, r, valid).state, n)
        plain = update_information(prior, H, W, r, valid).state
        torch.testing.assert_close(got.mean[0], plain.mean[0], rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(got.cov[0], plain.cov[0], rtol=1e-10, atol=1e-12)
        for i, std in ((1, 0.2), (2, 0.4)):
            one = GaussianState(prior.mean[i], prior.cov[i])
            a1, H1 = with_nuisance(one, H[i], rows, 0, std)
            ref = marginal(update_information(a1, H1, W[i], r[i], valid[i]).state, n)
            torch.testing.assert_close(got.mean[i], ref.mean, rtol=1e-9, atol=1e-11)
            torch.testing.assert_close(got.cov[i], ref.cov, rtol=1e-9, atol=1e-11)
        assert not torch.allclose(got.mean[1], plain.mean[1])     # the offset did something there

    def test_many_observations_say_no_more_than_the_std(self):
        # 10,000 observations of x alone: without the offset the posterior std is 0.01; with it
        # it stays near the offset's std however many there are
        s = GaussianState(torch.zeros(1, dtype=F64), torch.eye(1, dtype=F64))
        H = torch.ones(10_000, 1, dtype=F64)
        W, r, v = torch.ones(10_000, dtype=F64), torch.zeros(10_000, dtype=F64), torch.ones(10_000, dtype=torch.bool)
        plain = update_information(s, H, W, r, v).state.cov.item()
        aug, Ha = with_nuisance(s, H, v, 0, 0.2)
        shared = marginal(update_information(aug, Ha, W, r, v).state, 1).cov.item()
        assert plain == pytest.approx(1 / 10_001)
        assert 0.19 ** 2 < shared < 0.2 ** 2       # 1 / (1 + 1 / (0.04 + 1e-4))
