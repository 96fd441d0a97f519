"""Per-pixel image maps of matching: derivatives, window means and maxima, contrast, prefilter, corners.

The contrast of Eqs. (16)-(17) and the corner test of docs/method.md section 5.
"""
from __future__ import annotations

import contextlib
import math

import torch
import torch.nn.functional as F
from kornia.feature import gftt_response
from kornia.filters import spatial_gradient

# Beyond the window's half-size, the reach of the per-pixel maps computed on crops: the
# Sobel (1) and the 7 x 7 Gaussian (3) of the Shi-Tomasi response, and one pixel to spare.
_MAP_MARGIN = 5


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
