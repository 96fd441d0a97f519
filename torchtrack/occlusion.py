"""Occlusion reasoning (docs/method.md sections 9 and 10): is a hypothesis occluded, which pixels of its
region are the target's, and does the update as a whole contradict it.

The paper's occlusion test compares the predicted silhouette with the region ``S_t``. Where the
prior (6) is 1 a pixel is in ``S_t`` whatever it observes, so the test here counts what the
observations say (**[choice]**, docs/method.md section 16.5):

- :func:`agrees_with_target`: a pixel whose every cue is within ``occl_sigma`` of the
  prediction sees the target;
- :func:`in_front`: a pixel with a valid disparity above ``d~ + occl_sigma sqrt(V_d^2)`` (the
  observed disparity's variance, :func:`front_variance`) sees something nearer;
- :func:`occlusion_shares`: the shares of the predicted silhouette seen (among its pixels with every
  cue observed) and in front (among those with a valid disparity); :func:`occluded` applies the rule
  ``seen < occl_ratio`` or ``front_share > occl_front_ratio``;
- :func:`update_region`: the pixels of ``S_t`` of an occluded hypothesis that enter (11), and when it is
  prediction only;
- :func:`inconsistent`: the whole-update consistency test of an occluded, blind hypothesis.

Example:
    >>> import torch
    >>> from torchtrack.config import Config
    >>> sil = torch.ones(1, 1, 4, 4, dtype=torch.bool)
    >>> disp = torch.full((1, 1, 4, 4), 10.0)
    >>> disp[..., :, :2] = 16.0                    # the left half sees something nearer
    >>> valid = torch.ones_like(sil)
    >>> front = in_front(disp, valid, torch.full_like(disp, 10.0), torch.ones_like(disp), Config())
    >>> seen, front_share, n = occlusion_shares(sil, sil, front, valid, valid, ~front)
    >>> seen.item(), front_share.item(), occluded(seen, front_share, n, Config()).item()
    (0.5, 0.5, True)
"""
from __future__ import annotations

import torch
from torch import Tensor

from torchtrack import ekf
from torchtrack.config import Config

__all__ = [
    "in_front",
    "front_variance",
    "agrees_with_target",
    "occlusion_shares",
    "occluded",
    "update_region",
    "inconsistent",
]


def in_front(disp_obs: Tensor, disp_valid: Tensor, disp_pred: Tensor, disp_var: Tensor, cfg: Config) -> Tensor:
    """``(...)`` bool: a valid disparity above ``d~ + occl_sigma sqrt(var)``: something nearer than the target."""
    return disp_valid & (disp_obs > disp_pred + cfg.shape.occl_sigma * disp_var.clamp_min(0).sqrt())


def front_variance(disp_var_obs: Tensor, disp_valid: Tensor) -> Tensor:
    """The variance of "nearer than predicted": the observed disparity's ``V_d^2`` (0 where invalid).

    **[choice]** Not the prediction's spread: the test must not loosen while the prediction's
    covariance grows through a long occlusion.
    """
    return torch.where(disp_valid, disp_var_obs, torch.zeros_like(disp_var_obs))


def agrees_with_target(obs: Tensor, obs_valid: Tensor, pred: Tensor, var: Tensor, observed: Tensor,
                       cfg: Config) -> Tensor:
    """``(...)`` bool: every cue observed and each within ``occl_sigma`` of its prediction (**[choice]**).

    The test of a single pixel that it sees the target, whatever its prior: every component of
    ``obs (..., 3)`` used by the cues (``observed``) satisfies ``|o_c - h_c| <= occl_sigma sqrt(var_c)``,
    where ``var`` is the innovation variance of the region's likelihood (5),
    ``H_c X~ H_c^T + max(obs_var_scale x (18), var_min)``. The occluder in front and the static
    background behind it fail it in disparity or in flow; the uniform (8) is no alternative
    here: over the full flow and disparity ranges it is so flat that a pixel 4 standard
    deviations off still favours the Gaussian.

    Example:
        >>> o = torch.tensor([[1.0, 0.0, 10.0], [1.0, 0.0, 16.0]])
        >>> h = torch.tensor([[1.2, 0.1, 10.5], [1.2, 0.1, 10.5]])
        >>> agrees_with_target(o, torch.ones(2, 3, dtype=torch.bool), h, torch.ones(2, 3),
        ...                    torch.ones(2, dtype=torch.bool), Config()).tolist()
        [True, False]
    """
    k = cfg.shape.occl_sigma
    r = torch.where(obs_valid, obs - pred, torch.zeros_like(obs))
    ok = ~obs_valid | (r * r <= k * k * var.clamp_min(0))
    return observed & ok.all(-1)


def occlusion_shares(region: Tensor, silhouette: Tensor, front: Tensor, disp_valid: Tensor,
                     observed: Tensor | None = None, likely: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """``(seen, front_share, n)``: the shares of the predicted silhouette seen and in front, and its size.

    The tracker gives ``observed`` (every cue observed) and ``likely`` (:func:`agrees_with_target`):
    ``seen`` is the share of the silhouette's observed pixels that agree with the target, and
    ``front_share`` the share of its pixels with a valid disparity that are in front (**[choice]**:
    a pixel that keeps its prior, ``region.partial = prior``, says nothing). Without ``likely``,
    ``seen`` counts the observed pixels in ``S_t``; without ``observed`` either, both shares are of
    all ``n`` silhouette pixels and ``seen`` counts those in ``S_t`` (the paper's test).
    """
    dt = front.dtype if front.is_floating_point() else torch.get_default_dtype()
    n = silhouette.sum((-2, -1))
    n_front = (silhouette & front).sum((-2, -1)).to(dt)
    if observed is None:
        nf = n.to(dt).clamp_min(1)
        return (silhouette & region).sum((-2, -1)).to(dt) / nf, n_front / nf, n
    base = silhouette & observed
    hit = region if likely is None else likely
    seen = (base & hit).sum((-2, -1)).to(dt) / base.sum((-2, -1)).to(dt).clamp_min(1)
    front_share = n_front / (silhouette & disp_valid).sum((-2, -1)).to(dt).clamp_min(1)
    return seen, front_share, n


def occluded(seen: Tensor, front_share: Tensor, n: Tensor, cfg: Config) -> Tensor:
    """The occlusion rule on the shares of :func:`occlusion_shares`; an empty silhouette is occluded."""
    sc = cfg.shape
    return (n == 0) | (seen < sc.occl_ratio) | (front_share > sc.occl_front_ratio)


def update_region(region: Tensor, observed: Tensor, front: Tensor, occluded: Tensor, front_share: Tensor,
                  cfg: Config, likely: Tensor, seen: Tensor) -> Tensor:
    """The pixels of ``S_t`` whose observations enter (11) (**[choice]**; the paper: all of ``S_t``).

    A hypothesis that is not occluded keeps ``S_t``. Two kinds of occluded hypothesis:

    - *Behind an occluder* (more than ``occl_front_ratio`` of the silhouette in front): only the
      observed pixels not in front that also agree with the target by their observation alone
      (``likely``, :func:`agrees_with_target`) -- where the prior is 1 the posterior is 1 whatever is
      observed, so ``S_t`` holds the occluder and the background behind it, and only the
      observation can tell the target's visible part from them; prediction only when less than
      ``occl_min_seen`` of the silhouette is seen (a sliver at the occluder's edge, where a few
      pixels would turn the state).
    - *Otherwise* (the silhouette is poorly seen with less in front, e.g. a prediction that is off, or
      an occluder's edge only entering): the observed pixels not in front, prediction only when more
      than ``occl_predict_ratio`` is in front.

    Args:
        region: ``(..., Hc, Wc)`` bool ``S_t``.
        observed: ``(..., Hc, Wc)`` bool, every cue observed.
        front: ``(..., Hc, Wc)`` bool, a disparity nearer than the target's (:func:`in_front`).
        occluded: ``(...)`` bool, the occlusion test (:func:`occluded`).
        front_share: ``(...)`` share of the silhouette in front.
        cfg: configuration (``cfg.shape``).
        likely: ``(..., Hc, Wc)`` bool, the observation agrees with the target.
        seen: ``(...)`` share of the silhouette seen (:func:`occlusion_shares`).

    Example:
        >>> reg = torch.ones(1, 1, 1, 3, dtype=torch.bool)
        >>> obs = torch.tensor([[[[True, True, False]]]])
        >>> lik = torch.tensor([[[[True, False, True]]]])
        >>> occ, seen = torch.tensor([[True]]), torch.ones(1, 1)
        >>> behind, clear = torch.full((1, 1), 0.5), torch.zeros(1, 1)      # front shares
        >>> update_region(reg, obs, ~reg, occ, behind, Config(), lik, seen).int().tolist()
        [[[[1, 0, 0]]]]
        >>> update_region(reg, obs, ~reg, occ, clear, Config(), lik, seen).int().tolist()  # nothing in front
        [[[[1, 1, 0]]]]
    """
    sc = cfg.shape
    behind = occluded & (front_share > sc.occl_front_ratio)
    keep = region & observed & ~front & (likely | ~behind[..., None, None])
    hidden = torch.where(behind, occluded & (seen < sc.occl_min_seen),
                         occluded & (front_share > sc.occl_predict_ratio))
    out = torch.where(occluded[..., None, None], keep, region)
    return out & ~hidden[..., None, None]


def inconsistent(r2: Tensor, innov: Tensor, valid: Tensor, occluded: Tensor, blind: Tensor, n_pixel: int,
                 cfg: Config, front_share: Tensor | None = None) -> Tensor:
    """``(N, K)`` bool: an occluded, blind hypothesis whose pixel observations contradict it as a whole.

    **[choice]** (docs/method.md section 10) The gate tests each observation alone. Behind an
    occluder, after the blind frames that widen the prediction, the occluder's own pixels can
    pass it one by one (each at 2-3 innovation stds, with the large variances (18) of poorly
    textured windows) and together pull the state onto the occluder. The mean of
    ``r^2 / (H X~ H^T + W)`` over an update's pixel observations (``r2``, ``innov`` of
    :func:`torchtrack.ekf.innovation`; the first ``n_pixel`` are the pixels) is 0.09-0.16 (median)
    on the synthetic scenarios and at most 0.67, against 1.1-1.5 where an occluder took the state: a
    hypothesis that the occlusion test calls ``occluded``, that had no observation on the previous
    frame (``blind``, ``(N, K)`` bool) and whose mean is above ``ekf.consistency_max`` is not updated
    this frame (prediction only). 0 turns it off. A hypothesis observed on the previous frame is not
    tested: when a standing person starts to walk, the prediction (still standing) disagrees with
    every pixel of the person, which the occlusion test then calls occluded, and the test would keep
    the hypothesis blind for good (it did on 3 of the 30 tuning scenes of the suite,
    docs/notes/2026-12-17-stop-and-go.md).

    With ``front_share`` (``(N, K)``, the share of the silhouette in front, :func:`occlusion_shares`)
    and ``ekf.consistency_behind``, only a hypothesis *behind an occluder* (a share above
    ``shape.occl_front_ratio``) is tested: one that the occlusion test calls occluded because its
    prediction is off the person (after an occlusion, the person turned on) sees the person's own
    pixels, which disagree with it as a whole too, and the test would keep it blind for good
    (docs/notes/2026-12-24-turns.md).
    """
    limit = cfg.ekf.consistency_max
    if limit <= 0:
        return torch.zeros(occluded.shape, dtype=torch.bool, device=occluded.device)
    if front_share is not None and cfg.ekf.consistency_behind:
        occluded = occluded & (front_share > cfg.shape.occl_front_ratio)
    pix = valid[..., :n_pixel]
    mean = ekf.mean_ratio(r2[..., :n_pixel], innov[..., :n_pixel], pix)
    return occluded & blind & pix.any(-1) & (mean > limit)
