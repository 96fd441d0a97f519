"""Sub-pixel fits of the best displacement: parabola and equiangular (V) vertex offsets (docs/method.md section 5)."""
from __future__ import annotations

import torch

from torchtrack.matching.constants import _FAR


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
