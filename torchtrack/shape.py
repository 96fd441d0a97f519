"""Shape observations of docs/method.md section 9: shoulder width, shoulder centre, vertex and ``p_B``.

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
   silhouette's observed pixels agree with the target, or more than
   ``occl_front_ratio`` of those with a valid disparity see one above
   ``d~ + occl_sigma sqrt(V_d^2)`` (something is in front): :mod:`torchtrack.occlusion`;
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

from torchtrack import occlusion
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
        front_share: ``(B, K)`` share of the silhouette in front
            (:func:`torchtrack.occlusion.occlusion_shares`).
        seen: ``(B, K)`` share of the silhouette seen as the target (the same).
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
    """Shoulder width and centre on the ``N_S`` rows (docs/method.md section 9).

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
    """Vertex row ``L_t`` (image row) and its variance ``V_y^2`` (docs/method.md section 9).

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


def observe_shape(region: Tensor, window: Window, shoulder_row: Tensor, shoulder_centre: Tensor,
                  shoulder_width_pred: Tensor, head_band: Tensor, d_tc: Tensor, silhouette: Tensor,
                  disp_obs: Tensor, disp_valid: Tensor, disp_pred: Tensor, disp_var_pred: Tensor,
                  cfg: Config, observed: Tensor | None = None, likely: Tensor | None = None) -> ShapeObservation:
    """Shape observation ``[W_s, p_B]`` of every hypothesis (docs/method.md section 9); see the module docstring.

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
            "in front" test (:func:`torchtrack.occlusion.front_variance`).
        cfg: configuration (``cfg.shape``).
        observed: optional ``(B, K, Hc, Wc)`` bool, pixels with every cue observed, and
        likely: optional ``(B, K, Hc, Wc)`` bool, pixels that agree with the target: the bases of
            the occlusion shares (:func:`torchtrack.occlusion.occlusion_shares`).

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
    front = occlusion.in_front(disp_obs, disp_valid & inside, disp_pred, disp_var_pred, cfg)
    likely = None if likely is None else likely & inside
    seen, front_share, n_sil = occlusion.occlusion_shares(region, silhouette, front, disp_valid & inside,
                                                          observed, likely)
    occluded = occlusion.occluded(seen, front_share, n_sil, cfg)
    merged = ~failed & (w > cfg.shape.merge_ratio * shoulder_width_pred)
    reason = torch.full_like(failed, REASON_USED, dtype=torch.int8)
    reason = torch.where(merged, torch.full_like(reason, REASON_MERGED), reason)
    reason = torch.where(failed, torch.full_like(reason, REASON_REGION_FAILED), reason)
    reason = torch.where(occluded, torch.full_like(reason, REASON_OCCLUDED), reason)
    return ShapeObservation(y, var, reason == REASON_USED, reason, front, front_share, seen)
