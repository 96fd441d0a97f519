"""The target region of docs/method.md section 8: prior (6), likelihood (4)-(5), posterior (3), (7)-(8).

For each hypothesis and each pixel ``p_i`` of its window:

- (6) prior ``P(p_i in T)``: the model's silhouette averaged over the cubature
  points of the predicted state (:func:`torchtrack.window.cubature_points`),
  or over ``S`` random samples with ``cfg.region.prior = "mc"``.
- (4)-(5) likelihood ``N(o_i; h_i(x~), O_i)`` with
  ``O_i = H_i X~ H_i^T + W_i`` and ``W_i = diag(V_u^2, V_v^2, V_d^2)``.
- (7)-(8) ``P(o_i) = P(o_i | T) P(T) + U(o_i) (1 - P(T))`` with ``U`` uniform
  over flow ``[-a, a]^2`` and disparity ``[0, b]`` (scaled with image width).
- (3) posterior ``P(p_i in T | o_i)``; the region ``S_t`` is where it exceeds ``t_T``.

Missing components: the Gaussian and the uniform use only the valid
components of ``o_i``; with none valid the posterior equals the prior.
``cfg.region.cues`` restricts the observations to flow or to disparity (the
paper's ablations).

Example:
    >>> import torch
    >>> prior = torch.full((1, 1, 1, 2), 0.5)
    >>> obs = torch.tensor([[[[[1.0, 0.0, 10.0], [-6.0, 5.0, 40.0]]]]])
    >>> valid = torch.ones(1, 1, 1, 2, 3, dtype=torch.bool)
    >>> var = torch.ones(1, 1, 1, 2, 3)
    >>> h = torch.tensor([[[[[1.0, 0.0, 10.0], [1.0, 0.0, 10.0]]]]])
    >>> Hj = torch.zeros(1, 1, 1, 2, 3, 8)
    >>> post = posterior(prior, obs, valid, var, h, Hj, torch.eye(8).expand(1, 1, 8, 8),
    ...                  flow_range=10.0, disp_range=130.0)
    >>> (post[..., 0] > 0.99).item(), (post[..., 1] < 0.01).item()
    (True, True)
"""
from __future__ import annotations

import math

import torch
from torch import Tensor

from torchtrack.camera import Camera, back_project
from torchtrack.config import Config
from torchtrack.person import silhouette
from torchtrack.state import to_full
from torchtrack.window import Window, cubature_points

__all__ = ["prior", "window_rays", "posterior", "likelihood_variance", "model_disparity_variance", "cue_mask",
           "uniform_ranges",
           "fully_observed"]

_LOG_2PI = math.log(2.0 * math.pi)


def uniform_ranges(cfg, image_width: int) -> tuple[float, float]:
    """``(a, b)``: flow half-range and disparity range of ``U`` (8), scaled with the image width."""
    scale = image_width / cfg.matching.reference_width if cfg.matching.scale_with_width else 1.0
    return cfg.region.uniform_flow * scale, cfg.region.uniform_disp * scale


def cue_mask(cues: str, dtype=torch.bool, device=None) -> Tensor:
    """``(3,)`` which of ``(u, v, d)`` the likelihood uses: ``both``, ``flow`` or ``disparity``."""
    table = {"both": (True, True, True), "flow": (True, True, False), "disparity": (False, False, True)}
    if cues not in table:
        raise ValueError(f"cues must be one of {list(table)}, got {cues!r}")
    return torch.tensor(table[cues], dtype=dtype, device=device)


def fully_observed(obs_valid: Tensor, cues: str) -> Tensor:
    """``(...)`` bool: every component of ``obs_valid (..., 3)`` among the cues in use is valid."""
    used = cue_mask(cues, device=obs_valid.device)
    return (obs_valid | ~used).all(-1)


def window_rays(cam: Camera, window: Window) -> tuple[Camera, Tensor]:
    """Cameras repeated per hypothesis ``(B*K,)`` and their window rays ``(B*K, Hc, Wc, 3)`` (z = 1)."""
    B, K = window.x0.shape
    rep = torch.arange(B, device=window.x0.device).repeat_interleave(K)
    cam_bk = cam.index(rep)
    uv = window.uv.reshape((B * K,) + window.uv.shape[2:])
    ones = torch.ones(uv.shape[:-1], dtype=uv.dtype, device=uv.device)
    return cam_bk, back_project(cam_bk, uv, ones)


def prior(cam: Camera, mean: Tensor, cov: Tensor, window: Window, cfg: Config,
          generator: torch.Generator | None = None) -> Tensor:
    """Prior (6) ``P(p_i in T)`` of every window pixel: the silhouette averaged over ``p(x)``.

    **[choice]** ``cfg.region.prior = "cubature"``: the spherical cubature rule over
    the free pose components (:func:`torchtrack.window.cubature_points`); ``"mc"``:
    the mean over ``cfg.region.mc_samples`` draws from ``N(x~, X~)`` (the test oracle).

    Args:
        cam: ``(B,)`` cameras.
        mean, cov: ``(B, K, n)``, ``(B, K, n, n)`` predicted free states.
        window: the hypotheses' windows.
        cfg: configuration.
        generator: random generator for ``"mc"``.

    Returns:
        ``(B, K, Hc, Wc)`` prior in ``[0, 1]``, zero outside ``window.inside``.
    """
    B, K, n = mean.shape
    m = len(cfg.state.free)
    if cfg.region.prior == "cubature":
        points, weights = cubature_points(mean, cov, m, cfg.region.cubature_w0)
    else:
        S = cfg.region.mc_samples
        chol = torch.linalg.cholesky(cov)
        noise = torch.randn((B, K, S, n), dtype=mean.dtype, device=mean.device, generator=generator)
        points = mean.unsqueeze(-2) + torch.einsum("bkij,bksj->bksi", chol, noise)
        weights = torch.full((S,), 1.0 / S, dtype=mean.dtype, device=mean.device)
    P = points.shape[-2]
    cam_bk, rays = window_rays(cam, window)
    q = to_full(points, cfg.state.free)[..., :6].reshape(B * K, P, 6)
    hit = silhouette(cam_bk, q, rays, cfg.model)  # (B*K, P, Hc, Wc)
    hc, wc = window.size
    p = torch.einsum("p,bphw->bhw", weights, hit.to(mean.dtype)).reshape(B, K, hc, wc)
    return torch.where(window.inside, p.clamp(0.0, 1.0), torch.zeros_like(p))


def likelihood_variance(obs_var: Tensor, cfg: Config, h_d: Tensor | None = None,
                        fb: Tensor | None = None) -> Tensor:
    """``W_i`` as the likelihood (5) sees it: ``max(obs_var_scale * W_i, var_min)`` (**[choice]**).

    The matcher's variance (18), ``k / s``, is kept for the EKF update (11), where the
    pixels' errors are correlated over the SAD window; the target/background test of a
    single pixel uses it scaled by ``cfg.region.obs_var_scale`` (evidence in
    docs/notes/2026-12-13-region-obs-var-scale.md). With ``cfg.region.model_depth_std > 0``
    the model's own depth error (:func:`model_disparity_variance`) is added to the
    disparity component; that needs the predicted disparity ``h_d (B, K, Hc, Wc)`` and
    ``fb (B,)``, focal length times baseline.
    """
    scale = cfg.region.obs_var_scale
    var = obs_var if scale == 1.0 else (obs_var * scale).clamp_min(cfg.matching.var_min)
    depth_std = cfg.region.model_depth_std
    if depth_std <= 0:
        return var
    if h_d is None or fb is None:
        raise ValueError("region.model_depth_std > 0 needs the predicted disparity h_d and f b")
    model = model_disparity_variance(h_d, fb, depth_std)
    return torch.cat([var[..., :2], var[..., 2:] + model.unsqueeze(-1)], dim=-1)


def model_disparity_variance(h_d: Tensor, fb: Tensor, depth_std: float) -> Tensor:
    """The disparity variance of the model's own error, ``(d^2 sigma_Z / f b)^2`` (**[choice]**),
    added to ``W_i`` of the likelihood (5) (docs/method.md section 8, ``region.model_depth_std``).

    The model's surface is a few centimetres from a real body's wherever the body is; in
    disparity that is ``d^2 / (f b)`` times as much, so it matters close to the camera
    (21 px of disparity at 0.8 m with f b = 17 px m: 1.3 px for 5 cm) and hardly at walking distances
    (4 px at 5 m: 0.04 px). ``h_d (B, K, Hc, Wc)`` is the predicted disparity, ``fb (B,)``
    focal length times baseline.
    """
    if depth_std <= 0:
        return torch.zeros_like(h_d)
    return (h_d.clamp_min(0) ** 2 * depth_std / fb.reshape(-1, 1, 1, 1)) ** 2


def posterior(prior: Tensor, obs: Tensor, obs_valid: Tensor, obs_var: Tensor, h: Tensor,
              jac: Tensor, cov: Tensor, *, flow_range: float, disp_range: float,
              cues: str = "both", partial: str = "marginal", prior_max: float = 1.0) -> Tensor:
    """Posterior (3) that each window pixel belongs to the target.

    Args:
        prior: ``(B, K, Hc, Wc)`` prior (6).
        obs: ``(B, K, Hc, Wc, 3)`` observed ``(u, v, d)``.
        obs_valid: ``(B, K, Hc, Wc, 3)`` bool.
        obs_var: ``(B, K, Hc, Wc, 3)`` ``W_i`` diagonal (18).
        h: ``(B, K, Hc, Wc, 3)`` predicted observations ``h_i(x~)``.
        jac: ``(B, K, Hc, Wc, 3, n)`` Jacobians ``H_i``.
        cov: ``(B, K, n, n)`` predicted covariance ``X~``.
        flow_range, disp_range: ``a`` and ``b`` of the uniform (8).
        cues: ``both``, ``flow`` or ``disparity``.
        partial: a pixel with some of the cues' components invalid: ``marginal`` uses the
            valid ones (first choice), ``prior`` keeps its prior (**[choice]**, the default of
            ``cfg.region.partial``: evidence in docs/method.md section 16.4; ``marginal`` with the
            prior cap: docs/notes/2026-12-13-prior-cap.md).

    Returns:
        ``(B, K, Hc, Wc)`` posterior in ``[0, 1]``.
    """
    used = cue_mask(cues, device=obs.device)
    valid = obs_valid & used
    if partial == "prior":  # all of the cues' components, or none
        valid = valid & (valid | ~used).all(-1, keepdim=True)
    elif partial != "marginal":
        raise ValueError(f"partial must be 'prior' or 'marginal', got {partial!r}")
    m = valid.to(obs.dtype)
    # (5): O_i = H X~ H^T + W, restricted to the valid components (identity elsewhere).
    # Invalid components may hold anything (the matcher gives them infinite variance): select,
    # never multiply by the mask.
    var = torch.where(valid, obs_var, torch.ones_like(obs_var))
    o = torch.einsum("bkhwin,bknm,bkhwjm->bkhwij", jac, cov, jac) + torch.diag_embed(var)
    both = valid.unsqueeze(-1) & valid.unsqueeze(-2)
    eye = torch.eye(3, dtype=obs.dtype, device=obs.device).expand_as(o)
    o = torch.where(both, o, eye)
    r = torch.where(valid, obs - h, torch.zeros_like(obs))
    chol, info = torch.linalg.cholesky_ex(o)
    sol = torch.cholesky_solve(r.unsqueeze(-1), chol).squeeze(-1)
    maha = (r * sol).sum(-1)
    logdet = 2.0 * torch.log(torch.diagonal(chol, dim1=-2, dim2=-1)).sum(-1)
    n_valid = m.sum(-1)
    log_like = -0.5 * (maha + logdet + n_valid * _LOG_2PI)
    # (8): uniform over the valid components' ranges.
    log_range = torch.tensor([math.log(2 * flow_range), math.log(2 * flow_range), math.log(disp_range)],
                             dtype=obs.dtype, device=obs.device)
    log_uniform = -(m * log_range).sum(-1)
    # (3) in log-odds; no valid component leaves the prior unchanged (both terms 0).
    p = prior.clamp(0.0, 1.0).clamp_max(prior_max)
    logit_prior = torch.log(p) - torch.log1p(-p)
    logit = logit_prior + (log_like - log_uniform)
    post = torch.sigmoid(logit)
    post = torch.where(p <= 0, torch.zeros_like(post), torch.where(p >= 1, torch.ones_like(post), post))
    return torch.where(info.eq(0), post, p)
