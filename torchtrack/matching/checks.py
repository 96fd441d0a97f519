"""The effective search range and the input checks of the public matching functions (docs/method.md section 5)."""
from __future__ import annotations

import math

import torch

from torchtrack.config import Config, MatchingConfig
from torchtrack.matching.constants import _MAX_COMPILED_WINDOW
from torchtrack.matching.results import MatchingInputError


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
