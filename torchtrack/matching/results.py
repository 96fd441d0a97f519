"""Result types and the input error of the matching functions (docs/method.md section 5, "Output per frame")."""
from __future__ import annotations

from typing import NamedTuple

import torch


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
