"""Shape observations of SPEC section 6: shoulder width, shoulder centre, vertex and ``p_B``.

From the target region ``S_t`` of each hypothesis (in its window) this stage
measures the three shape components of the observation vector (11),
``y = [W_s, p_B.x, p_B.y]``, and their variances, and says when they must not
be used this frame.

Shoulder line. On ``N_S`` rows (``n_shoulder_rows``), spaced 1 px and centred
on the rounded predicted shoulder row ``L_s`` (offsets ``j - (N_S - 1) // 2``,
so an even ``N_S`` has one more row below), the run of ``S_t`` pixels nearest
to the predicted shoulder centre column is taken, after bridging gaps of up to
``gap`` pixels. **[choice]** "nearest" is the run holding the region pixel
nearest to the centre column (the run containing the centre when there is
one; ties to the left). Its ends ``x_L, x_R`` give::

    W_si = x_R - x_L + 1,       m_i = (x_L + x_R) / 2
    W_s = mean_i W_si,          p_s.x = mean_i m_i
    V_Ws^2 = sum_i (W_si - W_s)^2 / (N (N - 1))     (Eq. after (8), variance of the mean)
    V_x^2  = sum_i (m_i - p_s.x)^2 / (N (N - 1))

both floored at ``var_floor``. **[choice]** A row without any region pixel
has no run; the ``N`` rows that have one are used when ``N >= 2``, otherwise
the region has failed.

Vertex. ``l_t`` is the uppermost window row with more than ``N_t``
(``n_top``) region pixels in the predicted head's column band (the columns
whose centre lies in ``[x_left, x_right]``). Every column of the band whose
topmost region pixel is at or above ``l_t`` gives that pixel's row ``v_c``::

    L_t = mean_c v_c,   V_y^2 = sum_c (v_c - L_t)^2 / (n (n - 1))  (floored)
    p_B = (p_s.x, L_t + d_tc)

No shape observation (``used = False``) when, in this order of precedence
(``reason``):

2. occluded **[choice]**: fewer than ``occl_ratio`` of the predicted
   silhouette's pixels are in ``S_t``, or more than ``occl_front_ratio`` of
   them see a valid disparity above ``d~ + occl_sigma sqrt(var)`` (something
   is in front; ``var`` by ``occl_front_var``, by default the observed
   disparity's ``V_d^2``: :func:`front_variance`);
1. the region failed: fewer than 2 shoulder rows with a run, or no band row
   with more than ``N_t`` pixels;
3. merged persons: ``W_s > merge_ratio x`` the predicted ``W_s``.

Coordinates are returned in full-image pixels (``u`` right, ``v`` down).

Example:
    >>> import torch
    >>> from torchtrack.config import Config
    >>> from torchtrack.window import Window
    >>> region = torch.zeros(1, 1, 20, 20, dtype=torch.bool)
    >>> region[0, 0, 2:, 8:12] = True          # head: 4 columns from row 2
    >>> region[0, 0, 8:, 4:16] = True          # torso: 12 columns from row 8
    >>> v, u = torch.meshgrid(torch.arange(20.), torch.arange(20.), indexing="ij")
    >>> win = Window(torch.tensor([[100]]), torch.tensor([[50]]),
    ...              torch.stack([u + 100, v + 50], -1)[None, None], torch.ones_like(region))
    >>> f = lambda x: torch.tensor([[x]])
    >>> obs = observe_shape(region, win, f(60.0), f(110.0), f(12.0), torch.tensor([[[107.0, 112.0]]]),
    ...                     f(6.0), region, torch.zeros(1, 1, 20, 20), torch.zeros_like(region),
    ...                     torch.zeros(1, 1, 20, 20), torch.ones(1, 1, 20, 20), Config())
    >>> obs.y[0, 0].tolist(), obs.used.tolist(), obs.reason.tolist()
    ([12.0, 109.5, 58.0], [[True]], [[0]])
    >>> obs.var[0, 0].tolist()
    [4.0, 4.0, 4.0]
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from torchtrack.config import Config
from torchtrack.window import Window

__all__ = [
    "ShapeObservation",
    "REASON_USED",
    "REASON_REGION_FAILED",
    "REASON_OCCLUDED",
    "REASON_MERGED",
    "bridge_gaps",
    "nearest_run",
    "mean_and_variance",
    "shoulder_rows",
    "measure_shoulder",
    "measure_vertex",
    "in_front",
    "front_variance",
    "occlusion_shares",
    "occlusion",
    "agrees_with_target",
    "update_region",
    "observe_shape",
]

REASON_USED = 0
REASON_REGION_FAILED = 1
REASON_OCCLUDED = 2
REASON_MERGED = 3


class ShapeObservation(NamedTuple):
    """Shape components of (11) per hypothesis.

    Attributes:
        y: ``(B, K, 3)`` observed ``[W_s, p_B.x, p_B.y]`` in image pixels (0 where the
            region failed).
        var: ``(B, K, 3)`` variances ``[V_Ws^2, V_x^2, V_y^2]`` (``var_floor`` where failed).
        used: ``(B, K)`` bool, the shape is observed this frame.
        reason: ``(B, K)`` int8, 0 used, 1 region failed, 2 occluded, 3 merged persons.
        front: ``(B, K, Hc, Wc)`` bool, pixels that see something nearer than the target.
        front_share: ``(B, K)`` share of the silhouette in front (see :func:`occlusion_shares`).
        seen: ``(B, K)`` share of the silhouette seen as the target (see :func:`occlusion_shares`).
    """

    y: Tensor
    var: Tensor
    used: Tensor
    reason: Tensor
    front: Tensor | None = None
    front_share: Tensor | None = None
    seen: Tensor | None = None


def bridge_gaps(mask: Tensor, gap: int) -> Tensor:
    """Fill runs of at most ``gap`` False pixels between True pixels along the last dim.

    Args:
        mask: ``(..., W)`` bool.
        gap: the widest gap bridged, px.

    Returns:
        ``(..., W)`` bool; the ends of every run are pixels of ``mask``.

    Example:
        >>> m = torch.tensor([0, 1, 0, 0, 1, 0, 0, 0, 1, 0], dtype=torch.bool)
        >>> bridge_gaps(m, 2).int().tolist()
        [0, 1, 1, 1, 1, 0, 0, 0, 1, 0]
    """
    W = mask.shape[-1]
    col = torch.arange(W, device=mask.device).expand_as(mask)
    left = torch.where(mask, col, torch.full_like(col, -1)).cummax(-1).values
    right = torch.where(mask, col, torch.full_like(col, W)).flip(-1).cummin(-1).values.flip(-1)
    inner = (left >= 0) & (right < W) & (right - left - 1 <= gap)
    return mask | inner


def nearest_run(mask: Tensor, centre: Tensor, gap: int) -> tuple[Tensor, Tensor, Tensor]:
    """The run (gaps up to ``gap`` bridged) holding the ``mask`` pixel nearest to ``centre``.

    Args:
        mask: ``(..., W)`` bool.
        centre: ``(...)`` float column.
        gap: widest gap bridged, px.

    Returns:
        ``x_left``, ``x_right`` (``(...)`` long, inclusive ends; 0 where none) and
        ``found (...)`` bool (the row has a pixel).

    Example:
        >>> m = torch.tensor([1, 1, 0, 0, 0, 1, 0, 1, 1, 0], dtype=torch.bool)
        >>> [t.item() for t in nearest_run(m, torch.tensor(6.0), 1)]
        [5, 8, True]
    """
    W = mask.shape[-1]
    filled = bridge_gaps(mask, gap)
    col = torch.arange(W, device=mask.device).expand_as(mask)
    prev = torch.cat([torch.zeros_like(filled[..., :1]), filled[..., :-1]], -1)
    nxt = torch.cat([filled[..., 1:], torch.zeros_like(filled[..., :1])], -1)
    starts = torch.where(filled & ~prev, col, torch.full_like(col, -1)).cummax(-1).values
    ends = torch.where(filled & ~nxt, col, torch.full_like(col, W)).flip(-1).cummin(-1).values.flip(-1)
    dist = (col.to(centre.dtype) - centre.unsqueeze(-1)).abs()
    dist = torch.where(mask, dist, torch.full_like(dist, float("inf")))
    nearest = dist.argmin(-1, keepdim=True)  # first minimum: ties to the left
    found = mask.any(-1)
    x_left = torch.where(found, starts.gather(-1, nearest).squeeze(-1), torch.zeros_like(found, dtype=col.dtype))
    x_right = torch.where(found, ends.gather(-1, nearest).squeeze(-1), torch.zeros_like(found, dtype=col.dtype))
    return x_left, x_right, found


def mean_and_variance(values: Tensor, valid: Tensor, floor: float) -> tuple[Tensor, Tensor, Tensor]:
    """Mean of the valid ``values (..., N)`` and the variance of that mean, floored.

    ``V^2 = sum_i (v_i - mean)^2 / (n (n - 1))`` over the ``n`` valid entries
    (Eq. after (8)), at least ``floor``. Returns ``(mean, var, n)``; ``mean`` is 0
    and ``var`` is ``floor`` where ``n < 2``.
    """
    w = valid.to(values.dtype)
    n = w.sum(-1)
    mean = (values * w).sum(-1) / n.clamp_min(1)
    ss = ((values - mean.unsqueeze(-1)) ** 2 * w).sum(-1)
    var = (ss / (n * (n - 1)).clamp_min(1)).clamp_min(floor)
    enough = n >= 2
    mean = torch.where(enough, mean, torch.zeros_like(mean))
    var = torch.where(enough, var, torch.full_like(var, floor))
    return mean, var, n


def shoulder_rows(shoulder_row: Tensor, n_rows: int) -> Tensor:
    """Image rows ``(..., N_S)`` long: ``round(L_s) + j - (N_S - 1) // 2``."""
    offsets = torch.arange(n_rows, device=shoulder_row.device) - (n_rows - 1) // 2
    return torch.round(shoulder_row).long().unsqueeze(-1) + offsets


def measure_shoulder(region: Tensor, y0: Tensor, x0: Tensor, shoulder_row: Tensor,
                     shoulder_centre: Tensor, cfg: Config) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Shoulder width and centre on the ``N_S`` rows (SPEC 6).

    Args:
        region: ``(..., Hc, Wc)`` bool ``S_t`` in window coords (False outside the window's ``inside``).
        y0, x0: ``(...)`` long window origin.
        shoulder_row, shoulder_centre: ``(...)`` float image row / column.
        cfg: configuration (``cfg.shape``).

    Returns:
        ``W_s, V_Ws^2, p_s.x (image column), V_x^2, ok`` each ``(...)``; ``ok`` needs >= 2 rows with a run.
    """
    sc = cfg.shape
    Hc = region.shape[-2]
    rows = shoulder_rows(shoulder_row, sc.n_shoulder_rows) - y0.unsqueeze(-1)  # window rows (..., N)
    in_rows = (rows >= 0) & (rows < Hc)
    idx = rows.clamp(0, Hc - 1).unsqueeze(-1).expand(rows.shape + region.shape[-1:])
    lines = region.gather(-2, idx) & in_rows.unsqueeze(-1)  # (..., N, Wc)
    centre = (shoulder_centre - x0.to(shoulder_centre.dtype)).unsqueeze(-1).expand(rows.shape)
    x_left, x_right, found = nearest_run(lines, centre, sc.gap)
    dtype = shoulder_centre.dtype
    widths = (x_right - x_left + 1).to(dtype)
    mids = 0.5 * (x_left + x_right).to(dtype)
    w, var_w, n = mean_and_variance(widths, found, sc.var_floor)
    m, var_m, _ = mean_and_variance(mids, found, sc.var_floor)
    ok = n >= 2
    m = torch.where(ok, m + x0.to(dtype), m)
    return w, var_w, m, var_m, ok


def measure_vertex(region: Tensor, y0: Tensor, x0: Tensor, head_band: Tensor,
                   cfg: Config) -> tuple[Tensor, Tensor, Tensor]:
    """Vertex row ``L_t`` (image row) and its variance ``V_y^2`` (SPEC 6).

    Args:
        region: ``(..., Hc, Wc)`` bool.
        y0, x0: ``(...)`` long window origin.
        head_band: ``(..., 2)`` image columns ``[x_left, x_right]`` of the predicted head.
        cfg: configuration (``n_top``, ``var_floor``).

    Returns:
        ``L_t, V_y^2, ok`` each ``(...)``; ``ok`` is False when no band row has more than ``N_t`` pixels.
    """
    sc = cfg.shape
    Hc, Wc = region.shape[-2:]
    dtype = head_band.dtype
    cols = torch.arange(Wc, device=region.device, dtype=dtype) + x0.to(dtype).unsqueeze(-1)  # (..., Wc)
    band = (cols >= head_band[..., :1]) & (cols <= head_band[..., 1:])
    in_band = region & band.unsqueeze(-2)
    counts = in_band.sum(-1)  # (..., Hc)
    enough = counts > sc.n_top
    ok = enough.any(-1)
    l_t = enough.to(torch.uint8).argmax(-1)  # first (uppermost) such row
    has = in_band.any(-2)  # (..., Wc)
    top = in_band.to(torch.uint8).argmax(-2)  # topmost region row of each column
    take = has & (top <= l_t.unsqueeze(-1))
    L, var, _ = mean_and_variance(top.to(dtype), take, sc.var_floor)
    L = torch.where(ok, L + y0.to(dtype), torch.zeros_like(L))
    var = torch.where(ok, var, torch.full_like(var, sc.var_floor))
    return L, var, ok


def in_front(disp_obs: Tensor, disp_valid: Tensor, disp_pred: Tensor, disp_var: Tensor, cfg: Config) -> Tensor:
    """``(...)`` bool: a valid disparity above ``d~ + occl_sigma sqrt(var)``: something nearer than the target."""
    return disp_valid & (disp_obs > disp_pred + cfg.shape.occl_sigma * disp_var.clamp_min(0).sqrt())


def front_variance(spread: Tensor, disp_var_obs: Tensor, disp_valid: Tensor, cfg: Config) -> Tensor:
    """The variance of "nearer than predicted" (``cfg.shape.occl_front_var``, **[choice]**).

    ``prediction``: the predicted disparity's spread ``H_d X~ H_d^T`` alone; ``innovation``: that
    plus the observation's ``V_d^2``; ``observation`` (default): ``V_d^2`` alone, so that the test
    does not loosen while the prediction's covariance grows through a long occlusion.
    """
    mode = cfg.shape.occl_front_var
    obs_var = torch.where(disp_valid, disp_var_obs, torch.zeros_like(disp_var_obs))
    if mode == "prediction":
        return spread
    if mode == "innovation":
        return spread + obs_var
    return obs_var


def occlusion_shares(region: Tensor, silhouette: Tensor, front: Tensor, disp_valid: Tensor,
                     observed: Tensor | None, cfg: Config,
                     likely: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """``(seen, front_share, n)``: the shares of the predicted silhouette seen and in front, and its size.

    ``cfg.shape.occl_basis = "all"`` (SPEC 6): both shares are of all ``n`` silhouette pixels, and
    ``seen`` counts those in ``S_t``. ``"observed"`` (**[choice]**): ``seen`` is over the silhouette
    pixels with every cue observed (``observed``), ``front_share`` over those with a valid
    disparity: a pixel that keeps its prior (``region.partial = prior``) says nothing about what is
    seen there. ``"likely"`` (**[choice]**, the default): as ``observed``, but ``seen`` counts the pixels
    that agree with the target by their observation alone (``likely``, :func:`agrees_with_target`) instead
    of those in ``S_t``: where the prior (6) is 1 a pixel is in ``S_t`` whatever it observes, so an
    occluder or a wall covering the predicted silhouette still counts as "in ``S_t``". Without
    ``likely`` it acts as ``observed``.
    """
    dt = front.dtype if front.is_floating_point() else torch.get_default_dtype()
    n = silhouette.sum((-2, -1))
    n_front = (silhouette & front).sum((-2, -1)).to(dt)
    if cfg.shape.occl_basis in ("observed", "likely") and observed is not None:
        base = silhouette & observed
        hit = likely if cfg.shape.occl_basis == "likely" and likely is not None else region
        seen = (base & hit).sum((-2, -1)).to(dt) / base.sum((-2, -1)).to(dt).clamp_min(1)
        front_share = n_front / (silhouette & disp_valid).sum((-2, -1)).to(dt).clamp_min(1)
    else:
        nf = n.to(dt).clamp_min(1)
        seen = (silhouette & region).sum((-2, -1)).to(dt) / nf
        front_share = n_front / nf
    return seen, front_share, n


def occlusion(region: Tensor, silhouette: Tensor, disp_obs: Tensor, disp_valid: Tensor,
              disp_pred: Tensor, disp_var_pred: Tensor, cfg: Config, observed: Tensor | None = None,
              likely: Tensor | None = None) -> Tensor:
    """``(...)`` bool: the hypothesis is occluded (SPEC 6 **[choice]**).

    With the shares of :func:`occlusion_shares`: occluded when ``seen < occl_ratio`` or
    ``front_share > occl_front_ratio``, where a pixel is in front when its valid disparity is
    above ``d~ + occl_sigma sqrt(disp_var_pred)`` (:func:`in_front`; the variance is chosen by
    :func:`front_variance`). An empty silhouette counts as occluded.
    """
    front = in_front(disp_obs, disp_valid, disp_pred, disp_var_pred, cfg)
    return _occluded(*occlusion_shares(region, silhouette, front, disp_valid, observed, cfg, likely), cfg)


def _occluded(seen: Tensor, front_share: Tensor, n: Tensor, cfg: Config) -> Tensor:
    """The occlusion rule on the shares of :func:`occlusion_shares`."""
    sc = cfg.shape
    return (n == 0) | (seen < sc.occl_ratio) | (front_share > sc.occl_front_ratio)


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


def update_region(region: Tensor, observed: Tensor, front: Tensor, occluded: Tensor, front_share: Tensor,
                  cfg: Config, likely: Tensor | None = None, seen: Tensor | None = None) -> Tensor:
    """The pixels of ``S_t`` whose observations enter (11) (**[choice]**, ``cfg.shape.occl_pixels``).

    ``region`` (SPEC 6): all of ``S_t`` whatever the occlusion test says. ``observed``: for an
    occluded hypothesis only the pixels of ``S_t`` with every cue observed and not in front (a
    pixel that kept its prior, or sees the occluder, is not evidence of the target); it is
    prediction only when more than ``occl_predict_ratio`` of the silhouette's disparities are in
    front (1: never) or less than ``occl_min_seen`` of it is seen (``seen``,
    :func:`occlusion_shares`; 0: never).

    ``likely`` (default) tells two kinds of occluded hypothesis apart. *Behind an occluder* (more
    than ``occl_front_ratio`` of the silhouette in front): only the observed pixels not in front
    that also agree with the target by their observation alone (``likely``,
    :func:`agrees_with_target`) -- where the prior is 1 the posterior is 1 whatever is observed, so
    ``S_t`` holds the occluder and the background behind it, and only the observation can tell
    the target's visible part from them; prediction only when less than ``occl_min_seen`` of the
    silhouette is seen (a sliver at the occluder's edge, where a few pixels would turn the state).
    *Otherwise* (the silhouette is poorly seen with less in front, e.g. a prediction that is
    off, or an occluder's edge only entering): the observed pixels not in front, prediction only
    when more than ``occl_predict_ratio`` is in front. Without ``likely`` the mode acts as
    ``observed``.

    Args:
        region: ``(..., Hc, Wc)`` bool ``S_t``.
        observed: ``(..., Hc, Wc)`` bool, every cue observed.
        front: ``(..., Hc, Wc)`` bool, a disparity nearer than the target's (:func:`in_front`).
        occluded: ``(...)`` bool, the occlusion test of :func:`observe_shape`.
        front_share: ``(...)`` share of the silhouette in front.
        cfg: configuration (``cfg.shape``).
        likely: optional ``(..., Hc, Wc)`` bool, the observation agrees with the target.
        seen: optional ``(...)`` share of the silhouette seen (:func:`occlusion_shares`).

    Example:
        >>> reg = torch.ones(1, 1, 1, 3, dtype=torch.bool)
        >>> obs = torch.tensor([[[[True, True, False]]]])
        >>> lik = torch.tensor([[[[True, False, True]]]])
        >>> occ = torch.tensor([[True]])
        >>> cfg = Config().replace(**{"shape.occl_pixels": "likely"})
        >>> update_region(reg, obs, ~reg, occ, torch.full((1, 1), 0.5), cfg, lik).int().tolist()  # behind
        [[[[1, 0, 0]]]]
        >>> update_region(reg, obs, ~reg, occ, torch.zeros(1, 1), cfg, lik).int().tolist()  # nothing in front
        [[[[1, 1, 0]]]]
    """
    mode = cfg.shape.occl_pixels
    if mode == "region":
        return region
    sc = cfg.shape
    keep = region & observed & ~front
    few_seen = torch.zeros_like(occluded) if seen is None else occluded & (seen < sc.occl_min_seen)
    by_front = occluded & (front_share > sc.occl_predict_ratio)
    if mode == "likely" and likely is not None:
        behind = occluded & (front_share > sc.occl_front_ratio)
        keep = keep & (likely | ~behind[..., None, None])
        hidden = torch.where(behind, few_seen, by_front)
    else:
        hidden = by_front | few_seen
    out = torch.where(occluded[..., None, None], keep, region)
    return out & ~hidden[..., None, None]


def observe_shape(region: Tensor, window: Window, shoulder_row: Tensor, shoulder_centre: Tensor,
                  shoulder_width_pred: Tensor, head_band: Tensor, d_tc: Tensor, silhouette: Tensor,
                  disp_obs: Tensor, disp_valid: Tensor, disp_pred: Tensor, disp_var_pred: Tensor,
                  cfg: Config, observed: Tensor | None = None, likely: Tensor | None = None) -> ShapeObservation:
    """Shape observation ``[W_s, p_B]`` of every hypothesis (SPEC 6); see the module docstring.

    Args:
        region: ``(B, K, Hc, Wc)`` bool ``S_t`` in window coords.
        window: the hypotheses' :class:`~torchtrack.window.Window`.
        shoulder_row: ``(B, K)`` image row of the predicted shoulder line ``L_s``.
        shoulder_centre: ``(B, K)`` image column of the predicted shoulder centre.
        shoulder_width_pred: ``(B, K)`` predicted ``W_s`` (A.4), px.
        head_band: ``(B, K, 2)`` image columns ``[x_left, x_right]`` of the predicted head.
        d_tc: ``(B, K)`` predicted image distance vertex -> ``O_b``, px.
        silhouette: ``(B, K, Hc, Wc)`` bool model silhouette at the predicted mean.
        disp_obs, disp_valid: ``(B, K, Hc, Wc)`` observed disparity and its validity.
        disp_pred, disp_var_pred: ``(B, K, Hc, Wc)`` predicted disparity and the variance of the
            "in front" test (:func:`front_variance`).
        cfg: configuration (``cfg.shape``).
        observed: optional ``(B, K, Hc, Wc)`` bool, pixels with every cue observed (the basis of the
            occlusion shares with ``occl_basis = "observed"`` or ``"likely"``).
        likely: optional ``(B, K, Hc, Wc)`` bool, pixels that agree with the target (what
            counts as seen with ``occl_basis = "likely"``).

    Returns:
        :class:`ShapeObservation`.
    """
    inside = window.inside
    region = region & inside
    silhouette = silhouette & inside
    x0, y0 = window.x0, window.y0
    w, var_w, px, var_x, ok_s = measure_shoulder(region, y0, x0, shoulder_row, shoulder_centre, cfg)
    L, var_y, ok_v = measure_vertex(region, y0, x0, head_band, cfg)
    failed = ~(ok_s & ok_v)
    py = torch.where(failed, torch.zeros_like(L), L + d_tc)
    y = torch.stack([w, px, py], -1)
    var = torch.stack([var_w, var_x, var_y], -1)
    y = torch.where(failed.unsqueeze(-1), torch.zeros_like(y), y)
    var = torch.where(failed.unsqueeze(-1), torch.full_like(var, cfg.shape.var_floor), var)
    observed = None if observed is None else observed & inside
    front = in_front(disp_obs, disp_valid & inside, disp_pred, disp_var_pred, cfg)
    likely = None if likely is None else likely & inside
    seen, front_share, n_sil = occlusion_shares(region, silhouette, front, disp_valid & inside, observed, cfg,
                                                likely)
    occluded = _occluded(seen, front_share, n_sil, cfg)
    merged = ~failed & (w > cfg.shape.merge_ratio * shoulder_width_pred)
    reason = torch.full_like(failed, REASON_USED, dtype=torch.int8)
    reason = torch.where(merged, torch.full_like(reason, REASON_MERGED), reason)
    reason = torch.where(failed, torch.full_like(reason, REASON_REGION_FAILED), reason)
    reason = torch.where(occluded, torch.full_like(reason, REASON_OCCLUDED), reason)
    return ShapeObservation(y, var, reason == REASON_USED, reason, front, front_share, seen)
