"""SAD optical flow and stereo disparity with validity and variances (docs/method.md section 5).

The first stage of the pipeline: for ``B`` sequences at once, the disparity
between the left and right images and the optical flow from frame ``t-1`` to
frame ``t``, each with a validity mask and a per-pixel variance, Eqs. (16)-(18)
of Okada et al. (2001).

How the costs are built. For a chunk of displacements, the displaced image is
a strided ``unfold`` view of the (zero padded) other image, so the stack of
absolute differences ``|I(p) - J(p - delta)|`` is one subtraction; the
``W x W`` window sums are then two separable running sums (``cumsum`` along x
and along y) of that stack, so a window costs four additions whatever ``W``.
Only one chunk of ``cfg.matching.chunk`` displacements is alive at a time; the
best displacement, the two neighbouring costs (sub-pixel parabola) and the
smallest cost of the displacements more than one step away (uniqueness test)
are carried from chunk to chunk. Costs of displacements whose window leaves
the image are set to ``inf`` (never wrapped); pixels whose own window leaves
the image are invalid.

Tie-breaking and order. Displacements are visited in increasing ``d`` and, for
flow, in increasing ``(v, u)`` (row-major); the first smallest cost wins. To
keep that order with plain forward ``unfold`` views, the search runs on images
flipped in x (disparity) or in x and y (flow); outputs are flipped back.

With ``cfg.matching.compile`` the search instead runs a step written for
``torch.compile``: window sums by shifted-slice additions and the per-pixel
state updated one displacement at a time, so no cost volume is kept.

Exactness. On integer-valued images (8-bit input) every SAD cost is an exact
integer in float32, so the integer disparities and flows, and the masks, do
not depend on chunking, on the region of interest, on the batch or on
``compile``.

The package: :mod:`~torchtrack.matching.results` (result types, the input error),
:mod:`~torchtrack.matching.checks` (search range, input checks), :mod:`~torchtrack.matching.filters`
(per-pixel maps), :mod:`~torchtrack.matching.search` (SAD search kernels, eager and compiled),
:mod:`~torchtrack.matching.subpixel` (sub-pixel fits), :mod:`~torchtrack.matching.tiles` (tiles and
crops) and :mod:`~torchtrack.matching.constants`; this module holds the public stages.

Example:
    >>> g = torch.Generator().manual_seed(0)
    >>> right = torch.randint(0, 256, (1, 24, 40), generator=g).float()
    >>> left = torch.roll(right, 3, dims=-1)          # true disparity 3
    >>> cfg = Config().replace(**{"matching.scale_with_width": False, "matching.d_max": 8})
    >>> res = disparity(left, right, cfg)
    >>> res.disp[0, 12, 20].round().item(), bool(res.disp_valid[0, 12, 20])
    (3.0, True)
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from torchtrack.config import Config
from torchtrack.matching.checks import _check_inputs, search_range
from torchtrack.matching.constants import _FAR, _INF
from torchtrack.matching.filters import (
    _MAP_MARGIN,
    _box_mean,
    _clip,
    _gradient,
    _window_max,
    contrast,
    corner_strength,
    prefilter,
)
from torchtrack.matching.results import DisparityResult, FlowResult, MatchingInputError, MatchResult
from torchtrack.matching.search import (
    _box_for,
    _compiled,
    _disparity_search,
    _disparity_step_streaming,
    _flow_row_streaming,
    _flow_search,
    _for_mode,
    _pad_value,
    _search_tiles,
)
from torchtrack.matching.subpixel import _equiangular, _parabola
from torchtrack.matching.tiles import _crops, _cut, _on_crops, _paste, _tiles

# Also here for the tests, which import them from torchtrack.matching: _FAR, _crops, _parabola,
# _equiangular, _disparity_search, _disparity_step_streaming, _flow_search, _flow_row_streaming.

__all__ = [
    "DisparityResult",
    "FlowResult",
    "MatchResult",
    "MatchingInputError",
    "search_range",
    "contrast",
    "prefilter",
    "corner_strength",
    "disparity",
    "optical_flow",
    "match",
]


def _disparity(left: torch.Tensor, right: torch.Tensor, cfg: Config,
               roi: torch.Tensor | None, grad: torch.Tensor | None = None) -> DisparityResult:
    m = cfg.matching
    b, h, w = left.shape
    win, r = m.sad_window, m.sad_window // 2
    d_max, _ = search_range(cfg, w)
    tiles = _tiles(roi, b, h, w, win, False, m.tile_rows, m.tile_cols, left.device)
    disp = torch.zeros((b, h, w), device=left.device)
    valid = torch.zeros((b, h, w), dtype=torch.bool, device=left.device)
    f_x = (_gradient(left) if grad is None else grad)[:, 0]
    if tiles.seq.numel():
        lp, rp = (_clip(f_x, m.prefilter_cap), prefilter(right, m.prefilter_cap)) if m.prefilter_cap > 0 \
            else (left, right)
        lf, rf = lp.flip(-1), F.pad(rp.flip(-1), (0, d_max), value=_pad_value(m))
        hh, ww = tiles.hc + win - 1, tiles.wc + win - 1
        step = _compiled(_disparity_step_streaming) if m.compile else None
        best = _search_tiles(tiles, m, lambda s, y, x: _disparity_search(
            _cut(lf, s, y - r, x - r, hh, ww), _cut(rf, s, y - r, x - r, hh, ww + d_max), x - r, w, d_max, win,
            m.chunk, step=step))
        d = best.index.float()
        if m.subpixel:
            fit = _equiangular if m.disparity_subpixel == "equiangular" else _parabola
            d = d + fit(best.prev, best.cost, best.next)
        ok = best.cost <= m.c_sad * win * win
        if m.uniqueness >= 0:
            ok &= best.far > best.cost * (1 + m.uniqueness)
        disp = _paste(d, tiles, h, w, 0.0).flip(-1)
        valid = (_paste(ok, tiles, h, w, False) & tiles.inside).flip(-1)
    crops = _crops(roi, b, h, w, _MAP_MARGIN + r, left.device)
    box = _box_for(m) if crops is None else _box_mean  # crops change size: eager there
    s_x = _on_crops(lambda f: box(f ** 2, win), crops, f_x)
    valid &= s_x >= m.c_d  # (17)
    var = torch.clamp(m.k_d / s_x, min=m.var_min)  # (18)
    return DisparityResult(torch.where(valid, disp, 0.0), valid, torch.where(valid, var, _INF))


def _flow(prev: torch.Tensor, cur: torch.Tensor, cfg: Config, roi: torch.Tensor | None,
          grad: torch.Tensor | None = None) -> FlowResult:
    m = cfg.matching
    b, h, w = cur.shape
    win, r = m.sad_window, m.sad_window // 2
    _, radius = search_range(cfg, w)
    tiles = _tiles(roi, b, h, w, win, True, m.flow_tile_rows, m.flow_tile_cols, cur.device)
    flow = torch.zeros((b, h, w, 2), device=cur.device)
    valid = torch.zeros((b, h, w), dtype=torch.bool, device=cur.device)
    if tiles.seq.numel():
        cf = cur.flip(-1, -2)
        pf = F.pad(prev.flip(-1, -2), (radius, radius, radius, radius), value=_pad_value(m))
        hh, ww = tiles.hc + win - 1, tiles.wc + win - 1
        step = _compiled(_flow_row_streaming) if m.compile else None
        best = _search_tiles(tiles, m, lambda s, y, x: _flow_search(
            _cut(cf, s, y - r, x - r, hh, ww), _cut(pf, s, y - r, x - r, hh + 2 * radius, ww + 2 * radius),
            y - r, x - r, h, w, radius, win, m.chunk, step=step))
        nb = 2 * radius + 1
        u = (best.index % nb - radius).float()
        v = (best.index // nb - radius).float()
        if m.subpixel:
            u = u + _parabola(best.prev, best.cost, best.next)
            v = v + _parabola(best.up, best.cost, best.down)
        ok = best.cost <= m.c_sad * win * win
        if m.uniqueness >= 0:
            ok &= best.far > best.cost * (1 + m.uniqueness)
        flow = torch.stack([_paste(u, tiles, h, w, 0.0), _paste(v, tiles, h, w, 0.0)], -1).flip(1, 2)
        valid = (_paste(ok, tiles, h, w, False) & tiles.inside).flip(-1, -2)
    grad = _gradient(cur) if grad is None else grad
    crops = _crops(roi, b, h, w, _MAP_MARGIN + r, cur.device)
    box = _box_for(m) if crops is None else _box_mean  # crops change size: eager there
    window_max = _for_mode(_window_max, m) if crops is None else _window_max
    s_x = _on_crops(lambda g: box(g ** 2, win), crops, grad[:, 0])
    s_y = _on_crops(lambda g: box(g ** 2, win), crops, grad[:, 1])
    valid &= torch.minimum(s_x, s_y) >= m.c_v  # (16)
    valid &= _on_crops(lambda c: corner_strength(c, win, window_max), crops, cur) >= m.c_corner
    var = torch.stack([m.k_v / s_x, m.k_v / s_y], -1).clamp(min=m.var_min)  # (18)
    return FlowResult(torch.where(valid[..., None], flow, 0.0), valid,
                      torch.where(valid[..., None], var, _INF))


def disparity(left: torch.Tensor, right: torch.Tensor, cfg: Config,
              roi: torch.Tensor | None = None) -> DisparityResult:
    r"""SAD disparity on the left image with validity (17) and variance (18).

    For every left pixel ``p`` the cost of ``d = 0..d_max`` is
    ``SAD(p, d) = sum_{o in W x W} |L(p + o) - R(p + o - (d, 0))|``, where ``L, R`` are the
    images themselves, or their :func:`prefilter` when ``cfg.matching.prefilter_cap > 0``
    (**[choice]**, default 31: the clipped x-derivative, as OpenCV StereoBM); the
    disparity is the first smallest cost, refined by a parabola through the
    neighbouring costs when ``cfg.matching.subpixel``. ``d_max`` is
    :func:`search_range` of the image width. A pixel is valid when

    - its window lies inside the image, and the best SAD is at most ``c_sad * W^2``;
    - (17) ``s_x >= c_d``, with ``s_x = mean_window(f_x^2)`` (:func:`contrast`);
    - uniqueness (``uniqueness >= 0``): every ``d'`` with ``|d' - d| > 1`` costs more than
      ``SAD(p, d) * (1 + uniqueness)``;
    - it lies in its sequence's ``roi`` box when one is given.

    Displacements whose right window leaves the image are not candidates.
    (18) ``V_d^2 = max(k_d / s_x, var_min)``.

    Args:
        left: ``(B, H, W)`` float32 reference image, grey levels in [0, 255].
        right: ``(B, H, W)`` float32, same shape and device.
        cfg: configuration (``cfg.matching``).
        roi: optional ``(B, 4)`` boxes ``x0, y0, x1, y1`` (half-open, pixels): only the
            costs of pixels inside are computed, the rest is invalid.

    Returns:
        :class:`DisparityResult` with ``disp``, ``disp_valid``, ``var_disp``, each ``(B, H, W)``.

    Raises:
        MatchingInputError: for images of other shapes, dtype or rank, NaN or inf, a window
            larger than the image, a search range that leaves nothing to search, a bad ``roi``.

    Example:
        >>> g = torch.Generator().manual_seed(1)
        >>> right = torch.randint(0, 256, (2, 30, 48), generator=g).float()
        >>> left = torch.roll(right, 5, dims=-1)   # columns 0..4 have no match
        >>> cfg = Config().replace(**{"matching.scale_with_width": False, "matching.d_max": 10})
        >>> res = disparity(left, right, cfg)
        >>> seen = res.disp_valid[..., 8:]
        >>> res.disp.shape, res.disp[..., 8:][seen].round().unique().tolist()
        (torch.Size([2, 30, 48]), [5.0])
    """
    _check_inputs(("left", "right"), (left, right), cfg, roi, "disparity")
    return _disparity(left, right, cfg, roi)


def optical_flow(prev: torch.Tensor, cur: torch.Tensor, cfg: Config,
                 roi: torch.Tensor | None = None) -> FlowResult:
    r"""SAD optical flow from ``prev`` (frame t-1) to ``cur`` (frame t) with validity (16) and variances (18).

    Sampled on frame t's grid: the cost of ``(u, v) in [-R, R]^2`` at ``p`` is
    ``SAD(p, u, v) = sum_{o in W x W} |cur(p + o) - prev(p + o - (u, v))|``; the flow is
    the first smallest cost in row-major ``(v, u)`` order, each component refined by
    a parabola when ``cfg.matching.subpixel``. ``R`` is :func:`search_range` of the
    width. A pixel is valid when

    - its window lies inside the image, and the best SAD is at most ``c_sad * W^2``;
    - (16) ``min(s_x, s_y) >= c_v`` (:func:`contrast` of ``cur``);
    - the window holds a corner: :func:`corner_strength` ``>= c_corner``;
    - uniqueness: every ``(u', v')`` with ``max(|u' - u|, |v' - v|) > 1`` costs more than
      ``SAD * (1 + uniqueness)``;
    - it lies in its sequence's ``roi`` box when one is given.

    (18) ``V_u^2 = max(k_v / s_x, var_min)``, ``V_v^2 = max(k_v / s_y, var_min)``.

    Args:
        prev: ``(B, H, W)`` float32 frame t-1, grey levels in [0, 255].
        cur: ``(B, H, W)`` float32 frame t.
        cfg: configuration (``cfg.matching``).
        roi: optional ``(B, 4)`` boxes ``x0, y0, x1, y1`` on frame t.

    Returns:
        :class:`FlowResult`: ``flow`` ``(B, H, W, 2)``, ``flow_valid`` ``(B, H, W)``,
        ``var_flow`` ``(B, H, W, 2)``.

    Raises:
        MatchingInputError: as :func:`disparity`.

    Example:
        >>> g = torch.Generator().manual_seed(2)
        >>> prev = torch.randint(0, 256, (1, 32, 32), generator=g).float()
        >>> cur = torch.roll(prev, (1, -2), dims=(1, 2))   # moves by u=-2, v=1
        >>> cfg = Config().replace(**{"matching.scale_with_width": False, "matching.flow_radius": 3})
        >>> res = optical_flow(prev, cur, cfg)
        >>> res.flow[0, 16, 16].round().tolist(), bool(res.flow_valid[0, 16, 16])
        ([-2.0, 1.0], True)
    """
    _check_inputs(("prev", "cur"), (prev, cur), cfg, roi, "flow")
    return _flow(prev, cur, cfg, roi)


def match(prev_left: torch.Tensor, left: torch.Tensor, right: torch.Tensor, cfg: Config,
          roi: torch.Tensor | None = None) -> MatchResult:
    """Flow (``prev_left`` -> ``left``) and disparity (``left`` / ``right``) of one frame.

    See :func:`optical_flow` and :func:`disparity`; all three images ``(B, H, W)`` float32.

    Example:
        >>> g = torch.Generator().manual_seed(3)
        >>> right = torch.randint(0, 256, (1, 32, 48), generator=g).float()
        >>> left = torch.roll(right, 4, dims=-1)
        >>> prev_left = torch.roll(left, 1, dims=-1)
        >>> cfg = Config().replace(**{"matching.scale_with_width": False,
        ...                           "matching.d_max": 8, "matching.flow_radius": 2})
        >>> out = match(prev_left, left, right, cfg)
        >>> out.flow.shape, out.disp.shape
        (torch.Size([1, 32, 48, 2]), torch.Size([1, 32, 48]))
    """
    _check_inputs(("left", "right", "prev_left"), (left, right, prev_left), cfg, roi, "match")
    grad = _gradient(left)  # both use the left image's derivatives: computed once
    fl = _flow(prev_left, left, cfg, roi, grad)
    dp = _disparity(left, right, cfg, roi, grad)
    return MatchResult(fl.flow, fl.flow_valid, fl.var_flow, dp.disp, dp.disp_valid, dp.var_disp)
