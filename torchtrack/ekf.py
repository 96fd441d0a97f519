"""Extended Kalman filter of docs/method.md sections 6 and 10, Eqs. (9)-(13) and (15).

The filter runs on the free state ``x = [q_free, q_dot_free]`` (``n = 2 n_free``):
the free pose components of ``cfg.state.free`` in the canonical order
``(rx, ry, rz, tx, ty, tz)`` (the order of the 12-D state), followed by their
rates. Units: metres, radians, per frame (dt = 1 frame).

Everything is batched by broadcasting over leading dimensions, typically
``(B, K)`` = targets x candidate slots: a mean is ``(..., n)``, a covariance
``(..., n, n)``, observations ``(..., M, ...)`` with ``M`` scalar observations
per element. There is no Python loop over filters and no branching on data;
an element without any valid observation simply keeps its prediction.

Prediction (9)-(10)::

    x~_t = F x^_{t-1},   X~_t = F X^_{t-1} F^T + U,   F = [[I, I], [0, I]]

Update **[choice]** in information form, exactly equivalent to the gain form
(12)-(13) for a diagonal ``W``::

    J = sum_i H_i^T W_i^-1 H_i,   g = sum_i H_i^T W_i^-1 r_i,   r_i = y_i - h_i(x~)
    X^ = (X~^-1 + J)^-1,          x^ = x~ + X^ g

Example:
    >>> import torch
    >>> from torchtrack.config import Config
    >>> F, U = motion_model(Config(), dtype=torch.float64)
    >>> F.shape, U.shape
    (torch.Size([8, 8]), torch.Size([8, 8]))
    >>> prior = GaussianState(torch.zeros(2, 3, 8, dtype=torch.float64),
    ...                       torch.eye(8, dtype=torch.float64).expand(2, 3, 8, 8))
    >>> pred = predict(prior, F, U)
    >>> H = torch.randn(2, 3, 50, 8, dtype=torch.float64)
    >>> W = torch.ones(2, 3, 50, dtype=torch.float64)
    >>> r = torch.randn(2, 3, 50, dtype=torch.float64)
    >>> valid = torch.ones(2, 3, 50, dtype=torch.bool)
    >>> out = update_information(pred, H, W, r, valid)
    >>> out.state.mean.shape, out.criterion.shape, out.n_obs[0, 0].item()
    (torch.Size([2, 3, 8]), torch.Size([2, 3]), 50)
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchtrack.config import Config
from torchtrack.state import free_pose_names

__all__ = [
    "GaussianState",
    "UpdateResult",
    "innovation",
    "mean_ratio",
    "motion_model",
    "turn_velocity",
    "predict",
    "regate",
    "return_to_level",
    "update_level",
    "update_information",
    "with_nuisance",
    "marginal",
    "within_gate",
    "inflate_to_innovation",
    "stride_mask",
]

class GaussianState(NamedTuple):
    """A batch of Gaussian states: ``mean (..., n)``, ``cov (..., n, n)``.

    Leading dimensions broadcast (``(B, K)`` targets x candidate slots).

    Example:
        >>> s = GaussianState(torch.zeros(4, 2, 8), torch.eye(8).expand(4, 2, 8, 8))
        >>> s.batch_shape, s.dim
        (torch.Size([4, 2]), 8)
        >>> s.select((slice(None), 1)).mean.shape
        torch.Size([4, 8])
    """

    mean: Tensor
    cov: Tensor

    @property
    def dim(self) -> int:
        """State dimension ``n``."""
        return self.mean.shape[-1]

    @property
    def batch_shape(self) -> torch.Size:
        """Broadcast leading dimensions of mean and covariance."""
        return torch.broadcast_shapes(self.mean.shape[:-1], self.cov.shape[:-2])

    def to(self, *args, **kwargs) -> "GaussianState":
        """Both tensors moved / cast like :meth:`torch.Tensor.to`."""
        return GaussianState(self.mean.to(*args, **kwargs), self.cov.to(*args, **kwargs))

    def select(self, index) -> "GaussianState":
        """Index the leading (batch) dimensions: ``state.select((b, k))``."""
        return GaussianState(self.mean[index], self.cov[index])

    def mahalanobis_squared(self, x: Tensor) -> Tensor:
        """``(x - mean)^T cov^-1 (x - mean)`` over the leading dimensions."""
        d = (x - self.mean).unsqueeze(-1)
        L = torch.linalg.cholesky(self.cov)
        z = torch.linalg.solve_triangular(L, d, upper=False)
        return z.squeeze(-1).pow(2).sum(-1)


class UpdateResult(NamedTuple):
    """Result of :func:`update_information`.

    Attributes:
        state: the filtered state ``(x^, X^)``; the prediction where ``n_obs == 0``.
        criterion: Eq. (15) ``C = (1/n_t) r^T W^-1 r`` over the valid observations,
            ``(...)``; 0 where ``n_obs == 0`` (use ``n_obs`` to tell).
        n_obs: number of valid observations ``n_t``, ``(...)`` int64.
    """

    state: GaussianState
    criterion: Tensor
    n_obs: Tensor


def motion_model(cfg: Config, n_free: int | None = None, dtype: torch.dtype | None = None,
                 device: torch.device | str | None = None, unobserved: bool = False) -> tuple[Tensor, Tensor]:
    """Constant-velocity model of Eq. (9): ``F (n, n)`` and ``U (n, n)``.

    ``F = [[I, I], [0, I]]`` (dt = 1 frame); ``U`` is the discrete white-noise
    acceleration covariance, per free component with acceleration std ``a``
    (``cfg.ekf.acc_rot`` for rotations, ``cfg.ekf.acc_trans`` for translations)::

        U[(p, v), (p, v)] = a^2 [[1/4, 1/2], [1/2, 1]]

    Args:
        cfg: configuration (``state.free``, ``ekf.acc_rot``, ``ekf.acc_trans``).
        n_free: number of free pose components; checked against ``cfg.state.free``
            when given.
        dtype, device: of the returned tensors (default dtype, CPU).
        unobserved: the model of a hypothesis that had no observation on the previous
            frame: ``cfg.ekf.acc_rot_unobserved`` and ``cfg.ekf.acc_trans_unobserved`` in ``U``, and in ``F``
            the ``t_y`` rate multiplied by ``cfg.ekf.vertical_rate_decay_unobserved`` instead of
            ``cfg.ekf.vertical_rate_decay`` (a walker's height does not trend: the bob's rate,
            extrapolated while hidden, would; see docs/ekf.md).

    Example:
        >>> F, U = motion_model(Config().replace(**{"state.free": ["ry"], "ekf.acc_rot": 0.1}))
        >>> F.tolist()
        [[1.0, 1.0], [0.0, 1.0]]
        >>> [[round(v, 6) for v in row] for row in U.tolist()]
        [[0.0025, 0.005], [0.005, 0.01]]
        >>> _, U_hidden = motion_model(Config().replace(**{"state.free": ["tx"]}), unobserved=True)
        >>> round(U_hidden[1, 1].item(), 9)  # acc_trans_unobserved^2
        9e-06
        >>> F_hidden, _ = motion_model(Config().replace(**{"state.free": ["ty"]}), unobserved=True)
        >>> F_hidden.tolist()  # vertical_rate_decay_unobserved on the t_y rate
        [[1.0, 1.0], [0.0, 0.6499999761581421]]
    """
    names = free_pose_names(cfg.state.free)
    if n_free is not None and n_free != len(names):
        raise ValueError(f"n_free={n_free} does not match state.free={list(cfg.state.free)} "
                         f"({len(names)} components)")
    nf = len(names)
    dtype = dtype or torch.get_default_dtype()
    eye = torch.eye(nf, dtype=dtype, device=device)
    zero = torch.zeros(nf, nf, dtype=dtype, device=device)
    vdecay = cfg.ekf.vertical_rate_decay_unobserved if unobserved else cfg.ekf.vertical_rate_decay
    decay = torch.tensor([vdecay if c == "ty" else 1.0 for c in names], dtype=dtype,
                         device=device)
    F = torch.cat([torch.cat([eye, eye], 1), torch.cat([zero, torch.diag(decay)], 1)], 0)
    a_trans = cfg.ekf.acc_trans_unobserved if unobserved else cfg.ekf.acc_trans
    a_rot = cfg.ekf.acc_rot_unobserved if unobserved else cfg.ekf.acc_rot
    acc = torch.tensor([a_rot if c.startswith("r") else a_trans for c in names],
                       dtype=dtype, device=device)
    # u = G a with G = [1/2, 1] per component (position gets a/2, rate gets a).
    G = torch.cat([torch.diag(0.5 * acc), torch.diag(acc)], 0)
    U = G @ G.T
    return F, U


def _symmetrise(A: Tensor) -> Tensor:
    return 0.5 * (A + A.transpose(-1, -2))


def predict(state: GaussianState, F: Tensor, U: Tensor) -> GaussianState:
    """Prediction of Eq. (10): ``x~ = F x^``, ``X~ = F X^ F^T + U`` (symmetrised).

    Args:
        state: ``mean (..., n)``, ``cov (..., n, n)``.
        F, U: ``(n, n)`` or broadcastable ``(..., n, n)``.

    Example:
        >>> F, U = motion_model(Config().replace(**{"state.free": ["tx"]}), dtype=torch.float64)
        >>> s = predict(GaussianState(torch.tensor([1.0, 0.5], dtype=torch.float64),
        ...                           torch.eye(2, dtype=torch.float64)), F, U)
        >>> s.mean.tolist()
        [1.5, 0.5]
    """
    n = state.mean.shape[-1]
    if F.shape[-2:] != (n, n) or U.shape[-2:] != (n, n):
        raise ValueError(f"F {tuple(F.shape)} and U {tuple(U.shape)} must end in ({n}, {n})")
    mean = (F @ state.mean.unsqueeze(-1)).squeeze(-1)
    cov = _symmetrise(F @ state.cov @ F.transpose(-1, -2) + U)
    return GaussianState(mean, cov)


def turn_velocity(state: GaussianState, i_rate: int, i_vx: int, i_vz: int) -> GaussianState:
    """The horizontal velocity of a prediction turned by its own turn rate: a walker's path bends with them.

    **[choice]** beyond Eq. (9), whose constant-velocity model keeps the direction of travel
    while ``r_y`` turns: on a curve the velocity then lags the heading, and the walking
    direction's observation of ``r_y`` (:func:`torchtrack.observation.observe_facing`) pulls the
    heading back by that lag. With the rate ``w`` (rad/frame) the velocity becomes
    ``(t'_x cos w + t'_z sin w, t'_z cos w - t'_x sin w)`` (the direction ``atan2(t'_x, t'_z)``
    plus ``w``, the speed kept), and the covariance ``J X J^T`` with ``J`` its Jacobian in
    ``(t'_x, t'_z, w)`` (docs/ekf.md, ``ekf.turn_velocity``).

    Args:
        state: predicted ``mean (..., n)``, ``cov (..., n, n)``.
        i_rate: slot of ``r_y``'s rate; i_vx, i_vz: slots of ``t'_x`` and ``t'_z``.

    Example:
        >>> import math
        >>> m = torch.tensor([0.0, 0.0, 0.0, math.radians(90.0), 0.0, 0.03], dtype=torch.float64)
        >>> s = turn_velocity(GaussianState(m, torch.eye(6, dtype=torch.float64) * 1e-4), 3, 4, 5)
        >>> [round(v, 4) for v in s.mean[4:].tolist()]     # heading straight on, then turned 90 deg
        [0.03, 0.0]
    """
    m = state.mean
    w, vx, vz = m[..., i_rate], m[..., i_vx], m[..., i_vz]
    c, s = torch.cos(w), torch.sin(w)
    nx, nz = vx * c + vz * s, vz * c - vx * s
    mean = m.clone()
    mean[..., i_vx], mean[..., i_vz] = nx, nz
    n = m.shape[-1]
    J = torch.eye(n, dtype=m.dtype, device=m.device).expand(*m.shape[:-1], n, n).clone()
    J[..., i_vx, i_vx], J[..., i_vx, i_vz], J[..., i_vx, i_rate] = c, s, nz
    J[..., i_vz, i_vx], J[..., i_vz, i_vz], J[..., i_vz, i_rate] = -s, c, -nx
    return GaussianState(mean, _symmetrise(J @ state.cov @ J.transpose(-1, -2)))


def return_to_level(state: GaussianState, index: int, level: Tensor, keep: float,
                    where: Tensor) -> GaussianState:
    """Mean reversion of one component of a prediction: ``x[index] <- level + keep (x[index] - level)``.

    **[choice]** beyond Eqs. (9)-(10), whose constant-velocity prediction it follows. Applied
    where ``where`` holds; the covariance is left as predicted (wider than the linear map's
    ``keep^2``, so the prediction is not made surer than (10) made it). The tracker uses it
    for a hidden walker's height, which bobs about a mean instead of trending
    (``ekf.height_return_unobserved``, docs/ekf.md).

    Args:
        state: predicted ``mean (..., n)``, ``cov (..., n, n)``.
        index: the component (e.g. ``t_y``'s slot in the state vector).
        level: ``(...)`` the level it returns to.
        keep: share of the offset from ``level`` kept, in ``(0, 1]`` (1: the state itself).
        where: ``(...)`` bool.

    Example:
        >>> s = GaussianState(torch.tensor([[1.0, 0.5], [1.0, 0.5]]), torch.eye(2).expand(2, 2, 2))
        >>> r = return_to_level(s, 0, torch.zeros(2), 0.5, torch.tensor([True, False]))
        >>> r.mean.tolist()
        [[0.5, 0.5], [1.0, 0.5]]
    """
    if keep == 1:
        return state
    x = state.mean[..., index]
    mean = state.mean.clone()
    mean[..., index] = torch.where(where, level + keep * (x - level), x)
    return GaussianState(mean, state.cov)


def update_level(level: Tensor, value: Tensor, weight: float, where: Tensor) -> Tensor:
    """Exponential average ``level <- (1 - weight) level + weight value`` where ``where`` holds.

    Example:
        >>> update_level(torch.tensor([1.0, 1.0]), torch.tensor([2.0, 2.0]), 0.25,
        ...              torch.tensor([True, False])).tolist()
        [1.25, 1.0]
    """
    return torch.where(where, (1 - weight) * level + weight * value, level)


_COND_EPS = 0.1  # see _posterior: float32 redoes an update whose inner matrix has a trace above ~8e5


def _inner(cov: Tensor, Hm: Tensor, w_inv: Tensor, rm: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``(I + L^T J L, g, L)`` of :func:`update_information` (``X~ = L L^T``), symmetrised."""
    J = torch.einsum("...mi,...m,...mj->...ij", Hm, w_inv, Hm)
    g = torch.einsum("...mi,...m->...i", Hm, w_inv * rm)
    L = torch.linalg.cholesky(cov)
    eye = torch.eye(cov.shape[-1], dtype=L.dtype, device=L.device)
    return _symmetrise(eye + L.transpose(-1, -2) @ J @ L), g, L


def _posterior(mean: Tensor, cov: Tensor, Hm: Tensor, w_inv: Tensor, rm: Tensor
               ) -> tuple[Tensor, Tensor, Tensor]:
    """``x^, X^`` of :func:`update_information` from the masked ``H``, ``W^-1``, ``r``; and where it factorised."""
    inner, g, L = _inner(cov, Hm, w_inv, rm)
    L_inner, info = torch.linalg.cholesky_ex(inner)
    # X^ = L inner^-1 L^T = (L_inner^-1 L^T)^T (L_inner^-1 L^T)
    A = torch.linalg.solve_triangular(L_inner, L.transpose(-1, -2).expand_as(inner), upper=False)
    cov_post = _symmetrise(A.transpose(-1, -2) @ A)
    mean_post = mean + (cov_post @ g.unsqueeze(-1)).squeeze(-1)
    # inner >= I, so its trace bounds its condition number; beyond _COND_EPS / eps the
    # float round-off of J and of the factor is no longer small against the posterior
    cond = inner.diagonal(dim1=-2, dim2=-1).sum(-1)
    ok = (info == 0) & (cond * torch.finfo(inner.dtype).eps <= _COND_EPS) & torch.isfinite(cond)
    return mean_post, cov_post, ok


def _redo_in_float64(state: GaussianState, Hm: Tensor, w_inv: Tensor, rm: Tensor, bad: Tensor,
                     mean_post: Tensor, cov_post: Tensor) -> tuple[Tensor, Tensor]:
    """The elements ``bad`` of the update again, in float64 and through an eigen-decomposition.

    **[choice]** (docs/method.md section 10) ``I + L^T J L`` is never below the identity, but a hypothesis that
    has drifted somewhere degenerate (tens of centimetres in front of the camera, where the
    Jacobians reach thousands of pixels per metre) gives it a condition number beyond 1e8;
    in float32 round-off then makes it indefinite, so that the factorisation fails and would
    stop the whole batch, or, where it still factorises, leaves a posterior many times off
    (measured on random problems of that conditioning). The elements whose inner matrix has
    a trace (a bound of its condition number, its eigenvalues being >= 1) above
    ``_COND_EPS / eps`` of the dtype (about 8e5 in float32), or that do not factorise, are
    recomputed, ``J`` and ``g`` included, in float64,
    with ``X^ = B B^T``, ``B = L V Lambda^-1/2`` from ``I + L^T J L = V Lambda V^T`` and the
    eigenvalues raised to 1 (their bound in exact arithmetic), so the result is symmetric
    positive definite whatever is left of the round-off. The others keep the plain factor.
    """
    batch = bad.shape
    n, M = state.mean.shape[-1], Hm.shape[-2]
    f64 = torch.float64
    mean = state.mean.expand(batch + (n,))[bad].to(f64)
    cov = state.cov.expand(batch + (n, n))[bad].to(f64)
    Hb = Hm.expand(batch + (M, n))[bad].to(f64)
    wb = w_inv.expand(batch + (M,))[bad].to(f64)
    rb = rm.expand(batch + (M,))[bad].to(f64)
    inner, g, L = _inner(cov, Hb, wb, rb)
    lam, V = torch.linalg.eigh(inner)
    B = L @ V * lam.clamp_min(1.0).rsqrt().unsqueeze(-2)
    cov_b = _symmetrise(B @ B.transpose(-1, -2))
    mean_b = mean + (cov_b @ g.unsqueeze(-1)).squeeze(-1)
    mean_post, cov_post = mean_post.clone(), cov_post.clone()
    mean_post[bad] = mean_b.to(mean_post.dtype)
    cov_post[bad] = cov_b.to(cov_post.dtype)
    return mean_post, cov_post


def update_information(state: GaussianState, H: Tensor, W_diag: Tensor, residual: Tensor,
                       valid: Tensor) -> UpdateResult:
    """EKF update (12)-(13) in information form, and the criterion (15).

    With ``r_i = y_i - h_i(x~)`` the residuals at the prediction and ``W``
    diagonal, over the valid scalar observations ``i``::

        J = sum_i H_i^T W_i^-1 H_i,     g = sum_i H_i^T W_i^-1 r_i
        X^ = (X~^-1 + J)^-1,            x^ = x~ + X^ g
        C = (1/n_t) sum_i r_i^2 / W_i                                  (15)

    equal to ``K = X~ H^T (H X~ H^T + W)^-1``, ``x^ = x~ + K r``,
    ``X^ = (I - K H) X~`` of (12)-(13) without forming the ``m x m`` matrix.
    **[choice]** ``X~^-1`` is never formed: with ``X~ = L L^T`` (Cholesky),
    ``X^ = L (I + L^T J L)^-1 L^T``, whose inner matrix is ``>= I``; where float32
    round-off still defeats its factorisation (a hypothesis drifted somewhere degenerate),
    that element is recomputed in float64 (:func:`_redo_in_float64`). The result is
    symmetrised.

    Elements with no valid observation keep the prediction exactly (masked,
    no branching). Values of ``H``, ``W_diag`` and ``residual`` where ``valid`` is
    False are ignored, even when not finite.

    Args:
        state: prediction ``mean (..., n)``, ``cov (..., n, n)`` (positive definite).
        H: Jacobians ``(..., M, n)``.
        W_diag: observation variances ``(..., M)``, > 0 where valid.
        residual: ``y - h(x~)``, ``(..., M)``.
        valid: ``(..., M)`` bool.

    Returns:
        :class:`UpdateResult` ``(state, criterion (...), n_obs (...))``.

    Example:
        >>> s = GaussianState(torch.zeros(2, dtype=torch.float64), torch.eye(2, dtype=torch.float64))
        >>> H = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
        >>> out = update_information(s, H, torch.ones(1, dtype=torch.float64),
        ...                          torch.tensor([2.0], dtype=torch.float64), torch.tensor([True]))
        >>> out.state.mean.round(decimals=6).tolist(), out.state.cov.diagonal().round(decimals=6).tolist()
        ([1.0, 0.0], [0.5, 1.0])
        >>> out.criterion.item(), out.n_obs.item()
        (4.0, 1)
    """
    n = state.mean.shape[-1]
    if state.cov.shape[-2:] != (n, n):
        raise ValueError(f"cov {tuple(state.cov.shape)} must end in ({n}, {n}) for mean "
                         f"{tuple(state.mean.shape)}")
    if H.ndim < 2 or H.shape[-1] != n:
        raise ValueError(f"H {tuple(H.shape)} must be (..., M, {n})")
    M = H.shape[-2]
    for name, t in (("W_diag", W_diag), ("residual", residual), ("valid", valid)):
        if t.ndim < 1 or t.shape[-1] != M:
            raise ValueError(f"{name} {tuple(t.shape)} must be (..., {M}) like H {tuple(H.shape)}")
    if valid.dtype != torch.bool:
        raise TypeError(f"valid must be a bool tensor, got {valid.dtype}")

    zero = torch.zeros((), dtype=H.dtype, device=H.device)
    w_inv = torch.where(valid, 1.0 / torch.where(valid, W_diag, torch.ones_like(W_diag)), zero)
    Hm = torch.where(valid.unsqueeze(-1), H, zero)
    rm = torch.where(valid, residual, zero)

    n_obs = valid.sum(-1)
    criterion = (w_inv * rm * rm).sum(-1) / n_obs.clamp(min=1).to(H.dtype)

    mean_post, cov_post, ok = _posterior(state.mean, state.cov, Hm, w_inv, rm)
    if not bool(ok.all()):
        mean_post, cov_post = _redo_in_float64(state, Hm, w_inv, rm, ~ok, mean_post, cov_post)

    observed = n_obs > 0
    mean = torch.where(observed.unsqueeze(-1), mean_post, state.mean)
    cov = torch.where(observed.unsqueeze(-1).unsqueeze(-1), cov_post, state.cov)
    return UpdateResult(GaussianState(mean, cov), criterion, n_obs)


def with_nuisance(state: GaussianState, H: Tensor, rows: Tensor, column: int, std: float,
                  weight: Tensor | None = None) -> tuple[GaussianState, Tensor]:
    """The state and ``H`` with one more component ``w ~ N(0, std^2)`` that the observations ``rows``
    see as they see component ``column`` **[choice]** (docs/method.md section 10).

    ``w`` is an offset of ``column`` that these observations share on this frame only: the model's
    mismatch to the real body (a torso that twists as the person walks, arms that swing) seen as
    the body's heading. Updating the augmented state and keeping its first ``n`` components (the
    marginal) is the update with the observation covariance ``W + std^2 h h^T`` (``h`` the rows'
    ``column`` of ``H``): the rows then say at most about ``std`` about ``column``'s absolute value,
    whatever their number, while a shift of all of them together still moves the other components.

    Args:
        state: ``mean (..., n)``, ``cov (..., n, n)``.
        H: ``(..., M, n)``.
        rows: ``(M,)`` bool, the observations that see ``w``.
        column: the component ``w`` is an offset of.
        std: ``w``'s prior std (> 0).
        weight: optional ``(...)`` factors in ``[0, 1]`` of ``std`` per element of the batch (the
            rows see ``weight * w``, so the covariance is ``W + (weight std)^2 h h^T``; 0 is no offset).

    Returns:
        ``(state (..., n + 1), H (..., M, n + 1))``; :func:`marginal` of the posterior is the update.

    Example:
        >>> s = GaussianState(torch.zeros(1, dtype=torch.float64), torch.eye(1, dtype=torch.float64))
        >>> H = torch.ones(100, 1, dtype=torch.float64)          # 100 observations of x, W = 1
        >>> aug, Ha = with_nuisance(s, H, torch.ones(100, dtype=torch.bool), 0, 0.5)
        >>> out = update_information(aug, Ha, torch.ones(100, dtype=torch.float64),
        ...                          torch.ones(100, dtype=torch.float64), torch.ones(100, dtype=torch.bool))
        >>> round(marginal(out.state, 1).cov.item(), 3)        # 0.26 / 1.26, not 1 / 101: w is not averaged away
        0.206
    """
    n = state.dim
    batch = state.batch_shape
    mean = torch.cat([state.mean.expand(batch + (n,)), state.mean.new_zeros(batch + (1,))], -1)
    cov = state.cov.new_zeros(batch + (n + 1, n + 1))
    cov[..., :n, :n] = state.cov
    cov[..., n, n] = float(std) ** 2
    zero = torch.zeros((), dtype=H.dtype, device=H.device)
    extra = torch.where(rows, H[..., column], zero)
    if weight is not None:
        extra = extra * weight.to(H.dtype).unsqueeze(-1)
    return GaussianState(mean, cov), torch.cat([H, extra.unsqueeze(-1)], -1)


def marginal(state: GaussianState, n: int) -> GaussianState:
    """The first ``n`` components of ``state`` (the augmented state of :func:`with_nuisance` back)."""
    return GaussianState(state.mean[..., :n], state.cov[..., :n, :n])


def update_restricted(state: GaussianState, H: Tensor, W: Tensor, residual: Tensor, valid: Tensor,
                      components: Tensor) -> GaussianState:
    """One scalar observation applied through a gain restricted to some components **[choice]**.

    With ``S = H X~ H^T + W`` the gain is ``K = M X~ H^T / S`` (``M`` the diagonal 0/1
    mask of ``components``), so the other components' means stay where they are; the
    covariance is the Joseph form ``(I - K H) X~ (I - K H)^T + K W K^T``, right for any
    gain. With every component it is the optimal update (12)-(13).

    Args:
        state: ``mean (..., n)``, ``cov (..., n, n)``.
        H: ``(..., n)`` the observation's row; W: ``(...)`` its variance; residual: ``(...)``.
        valid: ``(...)`` bool, where to update (elsewhere the state is kept exactly).
        components: ``(n,)`` bool, the components the gain may move.

    Example:
        >>> s = GaussianState(torch.zeros(2, dtype=torch.float64),
        ...                   torch.tensor([[1.0, 0.5], [0.5, 1.0]], dtype=torch.float64))
        >>> H = torch.tensor([1.0, 0.0], dtype=torch.float64)
        >>> one = torch.tensor(1.0, dtype=torch.float64)
        >>> out = update_restricted(s, H, one, 2 * one, torch.tensor(True), torch.tensor([True, False]))
        >>> out.mean.tolist(), out.cov.diagonal().tolist()
        ([1.0, 0.0], [0.5, 1.0])
    """
    cov = state.cov
    ph = (cov @ H.unsqueeze(-1)).squeeze(-1)                                   # X~ H^T
    S = (H * ph).sum(-1) + W
    K = torch.where(components, ph, torch.zeros_like(ph)) / S.unsqueeze(-1)    # (..., n)
    mean = state.mean + K * residual.unsqueeze(-1)
    n = H.shape[-1]
    A = torch.eye(n, dtype=cov.dtype, device=cov.device) - K.unsqueeze(-1) * H.unsqueeze(-2)
    new_cov = _symmetrise(A @ cov @ A.transpose(-1, -2) + W[..., None, None] * K.unsqueeze(-1) * K.unsqueeze(-2))
    keep = valid.unsqueeze(-1)
    return GaussianState(torch.where(keep, mean, state.mean), torch.where(keep.unsqueeze(-1), new_cov, cov))


def inflate_to_innovation(state: GaussianState, H: Tensor, W: Tensor, residual: Tensor, valid: Tensor,
                          components: Tensor, sigma: float) -> GaussianState:
    """The covariance of ``components`` widened until one scalar observation is ``sigma`` stds off **[choice]**.

    A filter whose prediction is confident and wrong (a heading that lags a turn by tens of
    degrees while its variance, built up over many frames, is a few degrees) takes a fifth or
    less of an observation that contradicts it, frame after frame. Where
    ``r^2 > sigma^2 S`` (``S = H X~ H^T + W``) the rows and columns of ``components`` are
    scaled by one factor ``s`` so that ``H X~' H^T = r^2 / sigma^2 - W``: the prediction is
    then exactly ``sigma`` stds from the observation, as wide as the evidence says it must be
    (an innovation-matched fading of memory; ``ekf.facing_inflate``, docs/method.md section 10,
    "The walking direction"). ``D X~ D`` with ``D`` diagonal keeps the
    covariance positive semi-definite; the means are unchanged. ``sigma <= 0`` or a row
    ``H`` that only touches other components keeps ``state``.

    Args:
        state: ``mean (..., n)``, ``cov (..., n, n)``.
        H: ``(..., n)`` the observation's row (nonzero on ``components`` only); W: ``(...)`` its variance.
        residual: ``(...)``; valid: ``(...)`` bool, where to widen.
        components: ``(n,)`` bool, the components whose rows and columns are scaled.
        sigma: innovation stds the prediction may be off (0: off).

    Example:
        >>> s = GaussianState(torch.zeros(2, dtype=torch.float64),
        ...                   torch.tensor([[1.0, 0.5], [0.5, 1.0]], dtype=torch.float64))
        >>> H = torch.tensor([1.0, 0.0], dtype=torch.float64)
        >>> one = torch.tensor(1.0, dtype=torch.float64)
        >>> out = inflate_to_innovation(s, H, one, 6 * one, torch.tensor(True), torch.tensor([True, False]), 2.0)
        >>> [round(v, 3) for v in out.cov.flatten().tolist()]
        [8.0, 1.414, 1.414, 1.0]
    """
    if sigma <= 0:
        return state
    cov = state.cov
    hph = (H * (cov @ H.unsqueeze(-1)).squeeze(-1)).sum(-1)
    want = residual * residual / (sigma * sigma) - W
    scale2 = torch.where(valid & (want > hph) & (hph > 0), want / hph.clamp_min(1e-30), torch.ones_like(hph))
    d = torch.where(components, scale2.sqrt().unsqueeze(-1), torch.ones_like(state.mean))      # (..., n)
    return GaussianState(state.mean, _symmetrise(d.unsqueeze(-1) * cov * d.unsqueeze(-2)))


def within_gate(r2: Tensor, innov: Tensor, valid: Tensor, sigma: float) -> Tensor:
    """Validation gate: ``valid`` without the observations beyond ``sigma`` innovation stds.

    **[choice]** (docs/method.md section 10) the pixels of ``S_t`` are not all the target's, and SAD
    matching has gross errors (a wrong disparity of a few pixels is metres of
    depth); a Gaussian update lets a few of them drag the state. Observation
    ``i`` is kept where ``r_i^2 <= sigma^2 (H_i X~ H_i^T + W_i)``, its own
    innovation variance (``r2`` and ``innov`` of :func:`innovation`), so the gate widens
    with the prediction's uncertainty. ``sigma <= 0`` keeps everything.

    Example:
        >>> s = GaussianState(torch.zeros(1), torch.eye(1))
        >>> valid = torch.tensor([True, True])
        >>> r2, v = innovation(s, torch.ones(2, 1), torch.ones(2), torch.tensor([1.0, 9.0]), valid)
        >>> within_gate(r2, v, valid, 3.0).tolist()
        [True, False]
    """
    return valid & (r2 <= sigma * sigma * innov) if sigma > 0 else valid


def regate(prediction: GaussianState, posterior: GaussianState, H: Tensor, W_diag: Tensor, residual: Tensor,
           valid: Tensor, sigma: float, keep_min: float = 0.5) -> Tensor:
    """The validation gate again, at the posterior: ``valid`` without the observations whose residual
    there is beyond ``sigma`` stds of ``H_i X^ H_i^T + W_i``.

    **[choice]** (docs/method.md section 10) where the prediction is uncertain (the first update, a
    hypothesis that was blind), :func:`within_gate` is wide, and a coherent group of wrong
    observations (a striped shirt matched one stripe off) passes it and drags the update. At the
    posterior of all of them the right ones, the majority, agree and the wrong ones stand out; the
    update is then redone from the prediction with the ones that pass (``ekf.gate_passes``). Where
    fewer than ``keep_min`` of them would pass, the posterior is no majority's, and ``valid`` is
    returned as it is. ``residual`` is ``y - h(x~)`` at the prediction; at the posterior it is
    ``residual - H (x^ - x~)``.

    Example:
        >>> s = GaussianState(torch.zeros(1), torch.eye(1) * 100.0)        # a wide prediction
        >>> H, W = torch.ones(5, 1), torch.ones(5) * 0.25
        >>> r, valid = torch.tensor([1.0, 1.1, 0.9, 1.0, 5.0]), torch.ones(5, dtype=torch.bool)
        >>> within_gate(*innovation(s, H, W, r, valid), valid, 3.0).tolist()          # all pass the first
        [True, True, True, True, True]
        >>> post = update_information(s, H, W, r, valid).state
        >>> regate(s, post, H, W, r, valid, 3.0).tolist()          # 5: 3.2 off the posterior, 6 stds
        [True, True, True, True, False]
        >>> regate(s, post, H, W * 0.01, r, valid, 3.0).tolist()   # all off the compromise: kept
        [True, True, True, True, True]
    """
    shift = (H @ (posterior.mean - prediction.mean).unsqueeze(-1)).squeeze(-1)
    r2, innov = innovation(posterior, H, W_diag, residual - shift, valid)
    kept = within_gate(r2, innov, valid, sigma)
    enough = kept.sum(-1) >= keep_min * valid.sum(-1)
    return torch.where(enough.unsqueeze(-1), kept, valid)


def innovation(state: GaussianState, H: Tensor, W_diag: Tensor, residual: Tensor,
               valid: Tensor) -> tuple[Tensor, Tensor]:
    """``(r_i^2, H_i X~ H_i^T + W_i)`` per scalar observation (``r_i^2 = 0`` where not ``valid``).

    The squared residual and its innovation variance: :func:`within_gate` keeps the observations
    with ``r_i^2 <= sigma^2`` times the variance, :func:`mean_ratio` averages their ratio.

    Example:
        >>> s = GaussianState(torch.zeros(1), torch.eye(1))
        >>> r2, v = innovation(s, torch.ones(2, 1), torch.ones(2), torch.tensor([2.0, 9.0]),
        ...                    torch.tensor([True, False]))
        >>> r2.tolist(), v.tolist()
        ([4.0, 0.0], [2.0, 1.0])
    """
    Hm = torch.where(valid.unsqueeze(-1), H, torch.zeros((), dtype=H.dtype, device=H.device))
    spread = torch.einsum("...mi,...ij,...mj->...m", Hm, state.cov, Hm)
    innov = spread + torch.where(valid, W_diag, torch.ones_like(W_diag))
    r = torch.where(valid, residual, torch.zeros_like(residual))
    return r * r, innov


def mean_ratio(r2: Tensor, innov: Tensor, valid: Tensor) -> Tensor:
    """Mean of ``r_i^2 / innovation_i`` (:func:`innovation`) over the ``valid`` ones ``(..., M) -> (...)``; 0: none."""
    n = valid.sum(-1)
    ratio = torch.where(valid, r2 / innov, torch.zeros_like(r2))
    return ratio.sum(-1) / n.clamp(min=1).to(r2.dtype)


def stride_mask(u: Tensor, v: Tensor, stride: int) -> Tensor:
    """Pixels used as observations: those at image columns ``u`` and rows ``v`` (integer tensors of one
    shape) on every ``stride``-th column and row of the image.

    **[choice]** SAD windows overlap, so neighbouring pixel observations are not
    independent; ``cfg.ekf.obs_stride`` (default 2) thins them (docs/method.md section 10). The grid
    is the image's, so the choice of pixels does not depend on where a window sits.

    Example:
        >>> v, u = torch.meshgrid(torch.arange(3), torch.arange(4), indexing="ij")
        >>> stride_mask(u, v, 2).int().tolist()
        [[1, 0, 1, 0], [0, 0, 0, 0], [1, 0, 1, 0]]
    """
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    return (u % stride == 0) & (v % stride == 0)
