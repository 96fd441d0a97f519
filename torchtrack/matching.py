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

import contextlib
import math
from typing import NamedTuple

import torch
import torch.nn.functional as F
from kornia.feature import gftt_response
from kornia.filters import spatial_gradient

from torchtrack.config import Config, MatchingConfig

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

_INF = float("inf")
# Beyond the window's half-size, the reach of the per-pixel maps computed on crops: the
# Sobel (1) and the 7 x 7 Gaussian (3) of the Shi-Tomasi response, and one pixel to spare.
_MAP_MARGIN = 5
# Grey level of the padding beyond the image: a window reaching into it costs at least _FAR - 255 >= _FAR / 2,
# above any real SAD (at most W^2 * 255 < _FAR / 2 for W <= 45), so it is never a best cost.
_FAR = 2.0 ** 20
_MAX_COMPILED_WINDOW = 45
_COMPILED: dict[str, object] = {}  # torch.compile'd search steps, made on first use


def _compiled(fn):
    if fn.__name__ not in _COMPILED:
        _COMPILED[fn.__name__] = torch.compile(fn, dynamic=False)
    return _COMPILED[fn.__name__]


class MatchingInputError(ValueError):
    """Images, region of interest or search range not valid for matching."""


class DisparityResult(NamedTuple):
    """Disparity on the left (reference) image's grid.

    Attributes:
        disp: ``(B, H, W)`` float32 disparity in px, ``left(x, y) ~ right(x - d, y)``; 0 where invalid.
        disp_valid: ``(B, H, W)`` bool.
        var_disp: ``(B, H, W)`` float32 variance ``V_d^2`` of Eq. (18), px^2; ``inf`` where invalid.
    """

    disp: torch.Tensor
    disp_valid: torch.Tensor
    var_disp: torch.Tensor


class FlowResult(NamedTuple):
    """Optical flow from frame ``t-1`` to frame ``t``, on frame ``t``'s grid.

    Attributes:
        flow: ``(B, H, W, 2)`` float32 ``(u, v)`` in px/frame: ``cur(p) ~ prev(p - (u, v))``; 0 where invalid.
        flow_valid: ``(B, H, W)`` bool (both components valid together).
        var_flow: ``(B, H, W, 2)`` float32 ``(V_u^2, V_v^2)`` of Eq. (18), px^2; ``inf`` where invalid.
    """

    flow: torch.Tensor
    flow_valid: torch.Tensor
    var_flow: torch.Tensor


class MatchResult(NamedTuple):
    """Both observations of one frame (docs/method.md section 5, "Output per frame")."""

    flow: torch.Tensor
    flow_valid: torch.Tensor
    var_flow: torch.Tensor
    disp: torch.Tensor
    disp_valid: torch.Tensor
    var_disp: torch.Tensor


# ---------------------------------------------------------------- public helpers


def search_range(cfg: Config | MatchingConfig, width: int) -> tuple[int, int]:
    """Effective ``(d_max, R)`` for images ``width`` pixels wide.

    With ``scale_with_width`` the configured values refer to ``reference_width``
    (320 px) and scale linearly, rounded half up: ``d_max * width / reference_width``.

    Example:
        >>> search_range(Config(), 640)
        (256, 20)
        >>> search_range(Config(), 320)
        (128, 10)
    """
    m = cfg.matching if isinstance(cfg, Config) else cfg
    if not m.scale_with_width:
        return m.d_max, m.flow_radius
    s = width / m.reference_width
    return int(math.floor(m.d_max * s + 0.5)), int(math.floor(m.flow_radius * s + 0.5))


def contrast(image: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Window means of the squared image derivatives, the contrast of Eqs. (16)-(17).

    ``f_x, f_y`` are kornia's normalised Sobel derivatives (``spatial_gradient``,
    replicated border; a ramp of slope ``s`` grey levels/px gives ``s``), and
    ``s_x = mean_window(f_x^2)``, ``s_y = mean_window(f_y^2)`` over the ``window x window``
    window centred on each pixel (zeros beyond the image; only pixels whose
    window lies inside the image are ever used).

    Args:
        image: ``(B, H, W)`` float32.
        window: odd window size ``W``.

    Returns:
        ``(s_x, s_y)``, each ``(B, H, W)``.

    Example:
        >>> ramp = torch.arange(16.).repeat(1, 16, 1) * 10   # slope 10 in x
        >>> s_x, s_y = contrast(ramp, 7)
        >>> s_x[0, 8, 8].item(), s_y[0, 8, 8].item()
        (100.0, 0.0)
    """
    return _contrast(_gradient(image), window, _box_mean)


def _contrast(grad: torch.Tensor, window: int, box) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`contrast` from the derivatives ``(B, 2, H, W)``, with the window mean ``box``."""
    s = box(grad ** 2, window)
    return s[:, 0], s[:, 1]


def _box_for(m: MatchingConfig):
    """The window mean of the mode: compiled with the search, or eager."""
    return _for_mode(_box_mean, m)


def _for_mode(fn, m: MatchingConfig):
    """``fn`` compiled (``m.compile``) or as it is."""
    return _compiled(fn) if m.compile else fn


def _gradient(image: torch.Tensor) -> torch.Tensor:
    """kornia's normalised Sobel derivatives ``(B, 2, H, W)`` (``f_x``, ``f_y``), replicated border."""
    with _plain_conv():
        return spatial_gradient(image[:, None], mode="sobel", normalized=True)[:, 0]


@contextlib.contextmanager
def _plain_conv():
    """Context for kornia's small single-channel filters: ATen's own convolution, not oneDNN's.

    On CPU oneDNN runs these 3x3 / 1-channel convolutions 2.5x slower than
    the native kernel (56 ms against 22 ms for 32 images of 320x240, 2 threads).
    """
    before = torch.backends.mkldnn.enabled
    torch.backends.mkldnn.enabled = False
    try:
        yield
    finally:
        torch.backends.mkldnn.enabled = before


def _box_mean(x: torch.Tensor, window: int) -> torch.Tensor:
    """Mean over the ``window x window`` window centred on each pixel of ``(..., H, W)``, zeros beyond the image.

    Separable shifted-slice sums (``avg_pool2d`` with ``count_include_pad``, 3x faster on CPU).
    """
    r = window // 2
    h, w = x.shape[-2:]
    p = F.pad(x, (r, r, r, r))
    sx = p[..., 0:w]
    for j in range(1, window):
        sx = sx + p[..., j:j + w]
    s = sx[..., 0:h, :]
    for i in range(1, window):
        s = s + sx[..., i:i + h, :]
    return s / (window * window)


def prefilter(image: torch.Tensor, cap: float) -> torch.Tensor:
    """Clipped horizontal derivative, the images the disparity SAD compares when ``prefilter_cap > 0``.

    ``clip(sobel_x(image), -cap, cap) + cap`` with kornia's raw (unnormalised)
    Sobel kernel and a replicated border, like OpenCV StereoBM's ``XSOBEL``
    prefilter: it removes the brightness offsets between the two cameras and
    keeps integer grey levels integer.

    Args:
        image: ``(B, H, W)`` float32.
        cap: clipping level, > 0.

    Returns:
        ``(B, H, W)`` float32 in ``[0, 2 cap]``.

    Example:
        >>> ramp = torch.arange(8.).repeat(1, 5, 1)   # slope 1: raw Sobel 8
        >>> prefilter(ramp, 31.)[0, 2, 1:-1].tolist()
        [39.0, 39.0, 39.0, 39.0, 39.0, 39.0]
    """
    return _clip(_gradient(image)[:, 0], cap)


def _clip(f_x: torch.Tensor, cap: float) -> torch.Tensor:
    """:func:`prefilter` from the normalised derivative: the raw Sobel is ``8 f_x`` exactly (a power of two)."""
    return (8 * f_x).clamp(-cap, cap) + cap


def corner_strength(image: torch.Tensor, window: int, window_max=None) -> torch.Tensor:
    """Largest Shi-Tomasi response (kornia ``gftt_response``) within the window around each pixel.

    The corner test of docs/method.md section 5: flow is invalid where this is below ``c_corner``.

    Args:
        image: ``(B, H, W)`` float32 in [0, 255].
        window: odd window size ``W``.
        window_max: the window maximum ``(x, window) -> x`` (default the eager one; the
            compiled mode passes its compiled twin).

    Returns:
        ``(B, H, W)`` float32.

    Example:
        >>> img = torch.zeros(1, 21, 21); img[:, 10:, 10:] = 255.
        >>> bool(corner_strength(img, 7)[0, 10, 10] > 100), bool(corner_strength(img, 7)[0, 3, 3] > 0)
        (True, False)
    """
    with _plain_conv():
        r = gftt_response(image[:, None], grads_mode="sobel")[:, 0]
    return (window_max or _window_max)(r, window)


def _window_max(x: torch.Tensor, window: int) -> torch.Tensor:
    """Largest value in the ``window x window`` window centred on each pixel of ``(..., H, W)``.

    Separable shifted-slice maxima (``max_pool2d`` with the same padding gives the
    same numbers, 20x slower on CPU at 7 x 7).
    """
    r = window // 2
    h, w = x.shape[-2:]
    p = F.pad(x, (r, r, r, r), value=-math.inf)
    mx = p[..., 0:w]
    for j in range(1, window):
        mx = torch.maximum(mx, p[..., j:j + w])
    out = mx[..., 0:h, :]
    for i in range(1, window):
        out = torch.maximum(out, mx[..., i:i + h, :])
    return out


# ---------------------------------------------------------------- input checks


def _check_image(name: str, x: object) -> None:
    if not isinstance(x, torch.Tensor):
        raise MatchingInputError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() != 3:
        raise MatchingInputError(f"{name} must have shape (B, H, W), got {tuple(x.shape)}")
    if x.dtype != torch.float32:
        raise MatchingInputError(f"{name} must be float32 grey levels in [0, 255], got {x.dtype}")
    if x.numel() == 0:
        raise MatchingInputError(f"{name} is empty: shape {tuple(x.shape)}")
    if not bool(torch.isfinite(x).all()):
        raise MatchingInputError(f"{name} holds NaN or inf values")


def _check_inputs(names: tuple[str, ...], images: tuple[torch.Tensor, ...], cfg: Config,
                  roi: torch.Tensor | None, kind: str) -> None:
    if not isinstance(cfg, Config):
        raise MatchingInputError(f"cfg must be a torchtrack Config, got {type(cfg).__name__}")
    for n, x in zip(names, images):
        _check_image(n, x)
    ref_name, ref = names[0], images[0]
    for n, x in zip(names[1:], images[1:]):
        if x.shape != ref.shape:
            raise MatchingInputError(
                f"{n} and {ref_name} must have the same shape, got {tuple(x.shape)} and {tuple(ref.shape)}")
        if x.device != ref.device:
            raise MatchingInputError(f"{n} is on {x.device} but {ref_name} is on {ref.device}")
    _, h, w = ref.shape
    win = cfg.matching.sad_window
    if win > h or win > w:
        raise MatchingInputError(f"sad_window {win} is larger than the {w}x{h} images")
    if cfg.matching.compile and win > _MAX_COMPILED_WINDOW:
        raise MatchingInputError(f"sad_window {win} is above {_MAX_COMPILED_WINDOW}, the largest the compiled "
                                 "search supports (its padding must cost more than any real SAD); use compile: false")
    d_max, radius = search_range(cfg, w)
    if kind in ("disparity", "match"):
        if d_max < 1:
            raise MatchingInputError(
                f"effective d_max is {d_max} at width {w}: nothing to search (raise matching.d_max)")
        if d_max > w - win:
            raise MatchingInputError(
                f"effective d_max {d_max} leaves no pixel with a full search range in a {w} px wide image "
                f"with sad_window {win} (at most {w - win})")
    if kind in ("flow", "match"):
        if radius < 1:
            raise MatchingInputError(
                f"effective flow_radius is {radius} at width {w}: nothing to search (raise matching.flow_radius)")
        if radius > min(h, w) - win:
            raise MatchingInputError(
                f"effective flow_radius {radius} leaves no pixel with a full search range in {w}x{h} images "
                f"with sad_window {win} (at most {min(h, w) - win})")
    if roi is not None:
        if not isinstance(roi, torch.Tensor) or roi.shape != (ref.shape[0], 4):
            shape = tuple(roi.shape) if isinstance(roi, torch.Tensor) else type(roi).__name__
            raise MatchingInputError(f"roi must be a (B, 4) tensor of boxes x0, y0, x1, y1 with B={ref.shape[0]}, "
                                     f"got {shape}")
        if roi.is_floating_point() and not bool(torch.isfinite(roi).all()):
            raise MatchingInputError("roi holds NaN or inf values")


# ---------------------------------------------------------------- cost volume


def _window_sad(ref: torch.Tensor, shifted: torch.Tensor, win: int) -> torch.Tensor:
    """SAD over every full ``win x win`` window: ``(B, hh, ww)`` vs ``(B, n, hh, ww)`` -> ``(B, n, hh-win+1, ww-win+1)``.

    Absolute differences, then separable running sums with a zero first
    column/row so that each window is one subtraction. On integer-valued
    images every partial sum is an integer below 2^24 for any realistic image
    width and height, so the costs are exact.
    """
    b, n, hh, ww = shifted.shape
    a = torch.empty((b, n, hh, ww + 1), dtype=ref.dtype, device=ref.device)
    a[..., 0] = 0
    torch.sub(ref[:, None], shifted, out=a[..., 1:])
    a.abs_().cumsum_(-1)
    s = torch.empty((b, n, hh + 1, ww - win + 1), dtype=ref.dtype, device=ref.device)
    s[:, :, 0] = 0
    torch.sub(a[..., win:], a[..., :-win], out=s[:, :, 1:])
    del a
    s.cumsum_(-2)
    return s[:, :, win:] - s[:, :, :-win]


def _gather_clamped(t: torch.Tensor, idx: torch.Tensor, dim: int) -> torch.Tensor:
    """``t`` gathered at ``idx`` along ``dim`` (idx without that axis); ``inf`` where idx is out of range."""
    n = t.shape[dim]
    ok = (idx >= 0) & (idx < n)
    v = t.gather(dim, idx.clamp(0, n - 1).unsqueeze(dim)).squeeze(dim)
    return torch.where(ok, v, _INF)


def _min_away_from(c: torch.Tensor, centre: torch.Tensor, restore: bool) -> torch.Tensor:
    """Per pixel, the smallest of ``c`` (``(B, n, ...)``) outside indices ``centre - 1 .. centre + 1``.

    The three entries are set to ``inf`` in place (and put back when
    ``restore``): out-of-range neighbours clamp onto ``centre`` itself, or onto
    index 0 for ``centre == -1``, which excludes exactly what is near.
    """
    idx = (centre[:, None] + torch.arange(-1, 2, device=c.device).view(1, 3, *([1] * (c.dim() - 2))))
    idx = idx.clamp(0, c.shape[1] - 1)
    saved = c.gather(1, idx) if restore else None
    c.scatter_(1, idx, _INF)
    out = c.amin(1)
    if restore:
        c.scatter_(1, idx, saved)
    return out


class _Best(NamedTuple):
    """What the search keeps per pixel: best cost and index, neighbour costs, far minimum."""

    cost: torch.Tensor    # smallest SAD
    index: torch.Tensor   # its displacement index (int64), first in visiting order
    prev: torch.Tensor    # cost at index - 1 (d - 1, or u - 1)
    next: torch.Tensor    # cost at index + 1
    up: torch.Tensor      # flow only: cost at v - 1
    down: torch.Tensor    # flow only: cost at v + 1
    far: torch.Tensor     # smallest cost more than one step away from the best


def _disparity_step(ref: torch.Tensor, shifted: torch.Tensor, col: torch.Tensor, e: torch.Tensor, limit: int,
                    win: int, cost: torch.Tensor, index: torch.Tensor, far: torch.Tensor, prev: torch.Tensor,
                    nxt: torch.Tensor, last: torch.Tensor):
    """One chunk ``d = e .. e+n-1`` of :func:`_disparity_search`; returns the updated per-pixel state."""
    n = shifted.shape[1]
    c = _window_sad(ref, shifted, win)  # (B, n, Hc, Wc)
    c = c.masked_fill(col + (torch.arange(n, device=c.device)[:, None, None] + e) > limit, _INF)
    cmin, rel = c.min(1)
    new = cmin < cost
    adjacent = index == e - 1  # the old best is just before this chunk: its d + 1 is c[:, 0]
    # far from a new best at rel: the chunk outside rel-1..rel+1, and everything before when rel > 0,
    # or everything before but the last when rel == 0 (that is the old far/prev when the old best was last)
    before = torch.where((rel == 0) & adjacent, torch.minimum(far, prev), cost)
    prev_new = torch.where(rel == 0, last, _gather_clamped(c, rel - 1, 1))
    next_new = _gather_clamped(c, rel + 1, 1)  # inf at the chunk end: filled by the next chunk
    next_old = torch.where(adjacent, c[:, 0], nxt)
    last = c[:, n - 1].clone()
    far_in = _min_away_from(c, torch.where(new, rel, -1), restore=False)
    far = torch.where(new, torch.minimum(far_in, before),
                      torch.minimum(far, torch.where(adjacent, far_in, cmin)))
    prev = torch.where(new, prev_new, prev)
    nxt = torch.where(new, next_new, next_old)
    index = torch.where(new, rel + e, index)
    cost = torch.where(new, cmin, cost)
    return cost, index, far, prev, nxt, last


def _disparity_step_streaming(ref: torch.Tensor, slab: torch.Tensor, e: torch.Tensor, win: int, cost: torch.Tensor,
                              index: torch.Tensor, far: torch.Tensor, prev: torch.Tensor, nxt: torch.Tensor,
                              last: torch.Tensor, before: torch.Tensor):
    """One chunk of the search written for ``torch.compile``: one displacement at a time.

    ``slab`` ``(B, hh, ww + n - 1)`` holds the other image's columns for ``d = e .. e+n-1``,
    :data:`_FAR` beyond the image, so a displacement whose window leaves the
    image costs at least ``_FAR / 2`` without a mask (the results treat such
    costs as missing, like ``inf``). The window sums are
    shifted-slice additions and the state is updated per displacement with a
    few element-wise operations, so the compiler fuses the chunk into a few
    loops without a cost volume in memory. ``before`` is the smallest cost up
    to ``d - 2``. Equal to :func:`_disparity_step` on integer-valued images
    (exact window sums either way).
    """
    hh, ww = ref.shape[-2:]
    n = slab.shape[-1] - ww + 1
    hc, wc = hh - win + 1, ww - win + 1
    for i in range(n):
        a = (ref - slab[..., i:i + ww]).abs()
        bx = a[..., 0:wc]
        for j in range(1, win):
            bx = bx + a[..., j:j + wc]
        c = bx[:, 0:hc]
        for r in range(1, win):
            c = c + bx[:, r:r + hc]
        d = e + i
        adjacent = index == d - 1
        nxt = torch.where(adjacent, c, nxt)
        new = c < cost
        far = torch.where(new, before, torch.where(adjacent, far, torch.minimum(far, c)))
        prev = torch.where(new, last, prev)
        nxt = torch.where(new, _INF, nxt)
        index = torch.where(new, d, index)
        cost = torch.where(new, c, cost)
        before = torch.minimum(before, last)
        last = c
    return cost, index, far, prev, nxt, last, before


def _disparity_search(ref: torch.Tensor, other: torch.Tensor, x_origin: torch.Tensor, width: int,
                      d_max: int, win: int, chunk: int, step=None) -> _Best:
    """Streaming SAD search over ``d = 0..d_max`` on x-flipped images.

    ``ref`` ``(B, Hc+win-1, Wc+win-1)`` holds the windows of the ``Hc x Wc``
    centres; ``other`` ``(B, Hc+win-1, Wc+win-1+d_max)`` the same rows and
    columns extended by ``d_max`` (zeros beyond the image; :data:`_FAR` for ``step``). In flipped
    coordinates ``ref(x') ~ other(x' + d)``; the displacement is valid when the
    window at ``x' + d`` ends inside the image: ``x_origin + j + d <= width - win``
    for centre column ``j``.
    """
    b, hh, ww = ref.shape
    hc, wc = hh - win + 1, ww - win + 1
    dev = ref.device
    stack = other.unfold(-1, ww, 1).permute(0, 2, 1, 3)  # (B, d_max+1, hh, ww) view: [d] = other[x' + d]
    col = x_origin[:, None, None, None] + torch.arange(wc, device=dev)  # (B, 1, 1, Wc) absolute column
    inf = torch.full((b, hc, wc), _INF, device=dev)
    state = (inf, torch.full((b, hc, wc), -2, dtype=torch.long, device=dev), inf, inf, inf, inf)
    if step is None:
        for e in range(0, d_max + 1, chunk):
            n = min(chunk, d_max + 1 - e)
            state = _disparity_step(ref, stack[:, e:e + n], col, torch.tensor(e, device=dev), width - win, win,
                                    *state)
    else:
        # whole chunks and one shorter last chunk: two compiled graphs per tile shape; the state tensors
        # are distinct (aliasing is another graph); int32 indices keep float-width lanes in the compiled
        # loops (int64: 1.5x slower)
        state = (inf.clone(), state[1].int(), *(inf.clone() for _ in range(5)))
        for e in range(0, d_max + 1, chunk):
            n = min(chunk, d_max + 1 - e)
            state = step(ref, other[..., e:e + ww + n - 1], torch.tensor(e, dtype=torch.int32, device=dev), win,
                         *state)
        cost, index, far, prev, nxt = state[:5]
        return _Best(cost, index.long(), prev, nxt, inf, inf, far)
    cost, index, far, prev, nxt = state[:5]
    return _Best(cost, index, prev, nxt, inf, inf, far)


def _flow_row_streaming(ref: torch.Tensor, slab: torch.Tensor, a: torch.Tensor, win: int, cost: torch.Tensor,
                        best_a: torch.Tensor,
                        best_b: torch.Tensor, far: torch.Tensor, prev: torch.Tensor, nxt: torch.Tensor,
                        up: torch.Tensor, down: torch.Tensor, rows_before: torch.Tensor,
                        last_row: torch.Tensor):
    """One displacement row ``v = a - R`` of the flow search written for ``torch.compile``.

    ``slab`` ``(B, hh, ww + 2R)``: the other image's rows for this ``v`` (:data:`_FAR`
    beyond the image). Like :func:`_disparity_step_streaming`, one displacement at a time without a cost
    volume; the next row needs this one's costs ``(B, nb, Hc, Wc)`` (the v - 1
    neighbour, and its smallest cost outside columns ``b-1 .. b+1`` for the
    uniqueness test), so they are returned.
    """
    hh, ww = ref.shape[-2:]
    nb = slab.shape[-1] - ww + 1
    hc, wc = hh - win + 1, ww - win + 1
    inf = torch.full_like(cost, _INF)
    row, before_in_row, last_in_row = [], inf, inf
    suffix = [last_row[:, nb - 1]] * nb  # last row's smallest cost from column b on
    for b in range(nb - 2, -1, -1):
        suffix[b] = torch.minimum(suffix[b + 1], last_row[:, b])
    prefix = inf  # last row's smallest cost up to column b - 2
    for b in range(nb):
        d = (ref - slab[..., b:b + ww]).abs()
        bx = d[..., 0:wc]
        for j in range(1, win):
            bx = bx + d[..., j:j + wc]
        c = bx[:, 0:hc]
        for r in range(1, win):
            c = c + bx[:, r:r + hc]
        in_last_row = best_a == a - 1
        near = (in_last_row & ((best_b - b).abs() <= 1)) | ((best_a == a) & (best_b == b - 1))
        down = torch.where(in_last_row & (best_b == b), c, down)
        nxt = torch.where((best_a == a) & (best_b == b - 1), c, nxt)
        new = c < cost
        if b >= 2:
            prefix = torch.minimum(prefix, last_row[:, b - 2])
        away = torch.minimum(prefix, suffix[b + 2]) if b + 2 < nb else prefix
        far_new = torch.minimum(torch.minimum(rows_before, away), before_in_row)
        far = torch.where(new, far_new, torch.where(near, far, torch.minimum(far, c)))
        prev = torch.where(new, last_in_row, prev)
        nxt = torch.where(new, _INF, nxt)
        up = torch.where(new, last_row[:, b], up)
        down = torch.where(new, _INF, down)
        best_a = torch.where(new, a, best_a)
        best_b = torch.where(new, b, best_b)
        cost = torch.where(new, c, cost)
        before_in_row = torch.minimum(before_in_row, last_in_row)
        last_in_row = c
        row.append(c)
    rows_before = torch.minimum(rows_before, suffix[0])
    return cost, best_a, best_b, far, prev, nxt, up, down, rows_before, torch.stack(row, 1)


def _flow_search(ref: torch.Tensor, other: torch.Tensor, y_origin: torch.Tensor, x_origin: torch.Tensor,
                 height: int, width: int, radius: int, win: int, chunk: int, step=None) -> _Best:
    """Streaming SAD search over ``(v, u) in [-R, R]^2`` on images flipped in x and y.

    ``ref`` ``(B, Hc+win-1, Wc+win-1)``; ``other`` the same region extended by
    ``R`` on every side (zeros beyond the image; :data:`_FAR` for ``step``). In flipped coordinates
    ``ref(p') ~ other(p' + (u, v))``. Displacement rows (one ``v``, all ``u``)
    are visited in order, ``max(1, chunk // (2R+1))`` rows per chunk: the
    uniqueness test needs the previous row's costs.
    """
    b, hh, ww = ref.shape
    hc, wc = hh - win + 1, ww - win + 1
    nb = 2 * radius + 1
    dev = ref.device
    rows_per_chunk = max(1, chunk // nb)
    stack = other.unfold(1, hh, 1).unfold(2, ww, 1)  # (B, nb(v), nb(u), hh, ww) view
    row = y_origin[:, None, None] + torch.arange(hc, device=dev)[:, None]  # (B, Hc, 1)
    col = x_origin[:, None, None] + torch.arange(wc, device=dev)  # (B, 1, Wc)
    u = torch.arange(-radius, radius + 1, device=dev)[:, None, None]  # (nb, 1, 1)
    col_bad = ((col[:, None] + u < 0) | (col[:, None] + u > width - win))  # (B, nb, 1, Wc)
    inf = torch.full((b, hc, wc), _INF, device=dev)
    cost, far, rows_before = inf, inf, inf  # rows_before: min over rows <= a-2
    prev, nxt, up, down = inf, inf, inf, inf
    index = torch.full((b, hc, wc), -2 * nb, dtype=torch.long, device=dev)  # (v + R) * nb + (u + R)
    last_row, last_min = None, inf
    if step is not None:
        slab_rows = other.unfold(1, hh, 1)  # (B, nb, ww + 2R, hh): [a] = other rows a .. a+hh-1
        st = (inf.clone(), torch.full((b, hc, wc), -2, dtype=torch.int32, device=dev),
              torch.zeros((b, hc, wc), dtype=torch.int32, device=dev), *(inf.clone() for _ in range(6)),
              torch.full((b, nb, hc, wc), _INF, device=dev))
        for a in range(nb):
            st = step(ref, slab_rows[:, a].transpose(-1, -2), torch.tensor(a, dtype=torch.int32, device=dev), win,
                      *st)
        cost, best_a, best_b, far, prev, nxt, up, down = st[:8]
        return _Best(cost, best_a.long() * nb + best_b.long(), prev, nxt, up, down, far)
    for a0 in range(0, nb, rows_per_chunk):
        na = min(rows_per_chunk, nb - a0)
        cc = _window_sad(ref, stack[:, a0:a0 + na].flatten(1, 2), win).unflatten(1, (na, nb))
        for i in range(na):
            a = a0 + i
            c = cc[:, i]  # (B, nb, Hc, Wc)
            c.masked_fill_(col_bad, _INF)
            c.masked_fill_(((row + a - radius < 0) | (row + a - radius > height - win))[:, None], _INF)
            cmin, rel = c.min(1)
            new = cmin < cost
            kb = index % nb
            adjacent = index // nb == a - 1  # old best in the previous row: its u-1..u+1 here are near
            prev = torch.where(new, _gather_clamped(c, rel - 1, 1), prev)
            nxt = torch.where(new, _gather_clamped(c, rel + 1, 1), nxt)
            down = torch.where(new, inf, torch.where(adjacent, c.gather(1, kb.clamp(0)[:, None]).squeeze(1), down))
            # far from a new best at (a, rel): rows <= a-2, and rows a-1 and a outside columns rel-1..rel+1
            far_new = rows_before
            if last_row is not None:
                up = torch.where(new, last_row.gather(1, rel[:, None]).squeeze(1), up)
                far_new = torch.minimum(far_new, _min_away_from(last_row, rel, restore=False))
            far_in = _min_away_from(c, torch.where(new, rel, kb), restore=True)
            far = torch.where(new, torch.minimum(far_new, far_in),
                              torch.minimum(far, torch.where(adjacent, far_in, cmin)))
            index = torch.where(new, rel + a * nb, index)
            cost = torch.where(new, cmin, cost)
            rows_before = torch.minimum(rows_before, last_min)
            last_row, last_min = c, cmin
    return _Best(cost, index, prev, nxt, up, down, far)


def _parabola(lo: torch.Tensor, mid: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Vertex offset of the parabola through ``(-1, lo), (0, mid), (1, hi)``; 0 where a neighbour is missing.

    A neighbour is missing when its cost is ``inf`` or at least ``_FAR / 2`` (its window left the image).
    """
    return _vertex_offset(lo, hi, lo - 2 * mid + hi)


def _equiangular(lo: torch.Tensor, mid: torch.Tensor, hi: torch.Tensor) -> torch.Tensor:
    """Vertex offset of the two lines of opposite slopes through ``(-1, lo), (0, mid), (1, hi)``.

    The sub-pixel refinement of docs/method.md section 5, **[choice]** for the disparity
    (``matching.disparity_subpixel``). The equiangular (V) fit of Shimizu and
    Okutomi: a SAD cost is V-shaped near its minimum, and a parabola through it
    pulls the vertex towards the integer disparity (pixel-locking: a true offset of 0.3 px comes out as 0.21). The
    steeper side sets the slope: ``(lo - hi) / (2 (max(lo, hi) - mid))``, in
    ``[-0.5, 0.5]`` when ``mid`` is the smallest. 0 where a neighbour is missing
    (as :func:`_parabola`).
    """
    return _vertex_offset(lo, hi, torch.maximum(lo, hi) - mid)


def _vertex_offset(lo: torch.Tensor, hi: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    """``(lo - hi) / (2 den)`` where both neighbours exist (below ``_FAR / 2``) and ``den > 0``, else 0."""
    ok = (lo < _FAR / 2) & (hi < _FAR / 2) & (den > 0)
    return torch.where(ok, (lo - hi) / (2 * torch.where(ok, den, 1.0)), 0.0)


# ---------------------------------------------------------------- tiles and regions of interest


class _Tiles(NamedTuple):
    """Fixed-size tiles of pixel centres covering every sequence's box, in search coordinates."""

    seq: torch.Tensor     # (N,) sequence of each tile
    y0: torch.Tensor      # (N,) first centre row
    x0: torch.Tensor      # (N,) first centre column
    hc: int               # centre rows per tile
    wc: int               # centre columns per tile
    inside: torch.Tensor  # (B, H, W) bool: the centre is in its box and its window in the image


def _box_pixels(roi: torch.Tensor, device: torch.device) -> torch.Tensor:
    """``(B, 4)`` long half-open pixel boxes of a ROI, float corners rounded outwards."""
    box = roi.to(device)
    return torch.cat([box[:, :2].floor(), box[:, 2:].ceil()], 1).long() if box.is_floating_point() else box.long()


def _tiles(roi: torch.Tensor | None, b: int, h: int, w: int, win: int, flip_y: bool, rows: int, cols: int,
           device: torch.device) -> _Tiles:
    """Tiles of ``rows x cols`` centres (fewer when the image is smaller) covering each sequence's box.

    Each box (the whole image without ``roi``) is cut into a grid of tiles;
    the last tile of a row or column is moved back to end at the box's edge
    (it overlaps its neighbour, whose results it repeats exactly), and tiles
    are kept inside the image. So every sequence pays for its own box only,
    and every tile has the same shape (one compiled graph).
    """
    r = win // 2
    if roi is None:
        box = torch.tensor([[0, 0, w, h]], device=device).expand(b, 4)
    else:
        box = _box_pixels(roi, device)
    x0, y0, x1, y1 = box.unbind(1)
    x0, x1 = w - x1, w - x0  # the search runs on x-flipped images
    if flip_y:
        y0, y1 = h - y1, h - y0
    x0, y0 = x0.clamp(r, w - r), y0.clamp(r, h - r)
    x1, y1 = torch.maximum(x1.clamp(r, w - r), x0), torch.maximum(y1.clamp(r, h - r), y0)
    ys = torch.arange(h, device=device)
    xs = torch.arange(w, device=device)
    inside = ((ys[:, None] >= y0[:, None, None]) & (ys[:, None] < y1[:, None, None])
              & (xs >= x0[:, None, None]) & (xs < x1[:, None, None]))
    hc, wc = min(rows, h - 2 * r), min(cols, w - 2 * r)
    ny, nx = -(-(y1 - y0) // hc), -(-(x1 - x0) // wc)  # (B,) tiles per column / row; 0 for an empty box
    if int((ny * nx).sum()) == 0:
        e = torch.zeros(0, dtype=torch.long, device=device)
        return _Tiles(e, e, e, hc, wc, inside)
    i = torch.arange(int(ny.max()), device=device)
    j = torch.arange(int(nx.max()), device=device)
    ty = torch.minimum(y0[:, None] + i * hc, y1[:, None] - hc).clamp(r, h - r - hc)  # (B, NY)
    tx = torch.minimum(x0[:, None] + j * wc, x1[:, None] - wc).clamp(r, w - r - wc)  # (B, NX)
    keep = (i < ny[:, None])[:, :, None] & (j < nx[:, None])[:, None, :]  # (B, NY, NX)
    seq, a, c = keep.nonzero(as_tuple=True)
    return _Tiles(seq, ty[seq, a], tx[seq, c], hc, wc, inside)


def _cut(img: torch.Tensor, seq: torch.Tensor, y0: torch.Tensor, x0: torch.Tensor, hh: int,
         ww: int) -> torch.Tensor:
    """``(N, hh, ww)`` crops of ``img[seq]`` starting at ``(y0, x0)`` (indexing a view of all crops: 3x faster)."""
    return img.unfold(1, hh, 1).unfold(2, ww, 1)[seq, y0, x0]


def _paste(values: torch.Tensor, tiles: _Tiles, h: int, w: int, fill: float) -> torch.Tensor:
    """Tile values ``(N, hc, wc)`` into ``(B, H, W)`` (``fill`` elsewhere; overlaps agree exactly).

    Written through a view of all tile positions (4x faster than indexing every pixel).
    """
    out = torch.full((tiles.inside.shape[0], h, w), fill, dtype=values.dtype, device=values.device)
    out.unfold(1, tiles.hc, 1).unfold(2, tiles.wc, 1)[tiles.seq, tiles.y0, tiles.x0] = values
    return out


class _Crops(NamedTuple):
    """One crop per sequence, all of one size, holding its box and a margin (or the image's edge)."""

    y0: torch.Tensor  # (B,) long
    x0: torch.Tensor
    hh: int
    ww: int


def _crops(roi: torch.Tensor | None, b: int, h: int, w: int, margin: int, device: torch.device) -> _Crops | None:
    """Where the per-pixel maps are needed: each box grown by ``margin``; ``None`` for the whole image.

    A filter reaching less than ``margin`` pixels gives, inside the box, exactly its
    full-image values (a crop's edge is either the image's own edge or ``margin``
    away from the box). ``None`` without a ROI or when the crops would not be much
    smaller than the image.
    """
    if roi is None:
        return None
    box = _box_pixels(roi, device)
    x0, y0 = box[:, 0].clamp(0, w), box[:, 1].clamp(0, h)
    x1, y1 = torch.maximum(box[:, 2].clamp(0, w), x0), torch.maximum(box[:, 3].clamp(0, h), y0)
    hh = min(h, int((y1 - y0).max()) + 2 * margin)
    ww = min(w, int((x1 - x0).max()) + 2 * margin)
    if hh * ww * 2 > h * w:
        return None
    return _Crops((y0 - margin).clamp(0, h - hh), (x0 - margin).clamp(0, w - ww), hh, ww)


def _on_crops(fn, crops: _Crops | None, image: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """``fn``, a per-pixel map ``(B, h, w) -> (B, h, w)``, on each sequence's crop (``fill`` elsewhere).

    Without crops ``fn`` runs on the whole ``(B, H, W)`` image.
    """
    if crops is None:
        return fn(image)
    seq = torch.arange(image.shape[0], device=image.device)
    values = fn(_cut(image, seq, crops.y0, crops.x0, crops.hh, crops.ww))
    out = image.new_full(image.shape, fill, dtype=values.dtype)
    out.unfold(1, crops.hh, 1).unfold(2, crops.ww, 1)[seq, crops.y0, crops.x0] = values
    return out


def _pad_value(m: MatchingConfig) -> float:
    """Grey level beyond the image: :data:`_FAR` for the compiled search (no masks), 0 for the eager one.

    The eager search masks what leaves the image, and its running sums must
    not carry ``_FAR``: a sum along a column through rows of padding would
    pass 2^24 and lose the exactness of the windows after it.
    """
    return _FAR if m.compile else 0.0


def _search_tiles(tiles: _Tiles, m: MatchingConfig, search) -> _Best:
    """``search(seq, y0, x0)`` over groups of ``m.tile_batch`` tiles, concatenated.

    In compiled mode a short last group is padded with copies of its last tile,
    so that every call has one shape.
    """
    n, size, out = tiles.seq.shape[0], m.tile_batch, None
    for g in range(0, n, size):
        idx = torch.arange(g, min(g + size, n), device=tiles.seq.device)
        k = idx.shape[0]
        if m.compile and k < size:
            idx = torch.cat([idx, idx[-1:].expand(size - k)])
        best = search(tiles.seq[idx], tiles.y0[idx], tiles.x0[idx])
        if out is None:
            out = [x.new_empty((n, *x.shape[1:])) for x in best]
        for o, x in zip(out, best):
            o[g:g + k] = x[:k]
    return _Best(*out)


# ---------------------------------------------------------------- public stages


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
