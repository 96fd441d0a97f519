"""The layout of the state (docs/method.md section 4.3): names, free and full indices, slots, angles.

The 12-D state is ``x = [q, q_dot]`` with ``q = (r_x, r_y, r_z, t_x, t_y, t_z)``. The filter
runs on the free components only (``cfg.state.free``; default ``ry, tx, ty, tz`` and their
rates, ``n = 8``), always in the canonical order of :data:`POSE_NAMES` whatever order the
configuration lists them in: the free pose components first, then their rates.

Example:
    >>> free = ("tz", "ry", "tx", "ty")
    >>> free_pose_names(free)
    ('ry', 'tx', 'ty', 'tz')
    >>> free_indices(free)
    [1, 3, 4, 5, 7, 9, 10, 11]
    >>> pose_slot(free, "ty"), rate_slot(free, "ty"), pose_slot(free, "rx")
    (2, 6, None)
"""
from __future__ import annotations

import math
from typing import Sequence, TypeVar

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "POSE_NAMES",
    "STATE_NAMES",
    "free_pose_names",
    "free_indices",
    "pose_slot",
    "rate_slot",
    "to_full",
    "to_free",
    "wrap_angle",
]

POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")
STATE_NAMES = POSE_NAMES + tuple(n + "_dot" for n in POSE_NAMES)


def free_pose_names(free: Sequence[str]) -> tuple[str, ...]:
    """The free pose components in the canonical order (the order of the free state).

    Raises:
        ValueError: a name that is not a pose component.
    """
    unknown = [c for c in free if c not in POSE_NAMES]
    if unknown:
        raise ValueError(f"unknown state components {unknown}; valid: {list(POSE_NAMES)}")
    return tuple(c for c in POSE_NAMES if c in free)


def free_indices(free: Sequence[str]) -> list[int]:
    """Indices into the 12-D state of the free pose components followed by their rates."""
    pose = [POSE_NAMES.index(c) for c in free_pose_names(free)]
    return pose + [i + 6 for i in pose]


def pose_slot(free: Sequence[str], component: str) -> int | None:
    """Index of a pose component (``"ry"``, ``"ty"``, ...) in the free state; ``None`` when it is not free."""
    names = free_pose_names(free)
    if component not in POSE_NAMES:
        raise ValueError(f"unknown state component {component!r}; valid: {list(POSE_NAMES)}")
    return names.index(component) if component in names else None


def rate_slot(free: Sequence[str], component: str) -> int | None:
    """Index of a pose component's rate in the free state; ``None`` when the component is not free."""
    i = pose_slot(free, component)
    return None if i is None else len(free_pose_names(free)) + i


def to_full(x: Tensor, free: Sequence[str], fill: Tensor | None = None) -> Tensor:
    """12-D states ``(..., 12)`` from free states ``(..., n)``; others taken from ``fill`` (zeros)."""
    idx = free_indices(free)
    if x.shape[-1] != len(idx):
        raise ValueError(f"free state has {x.shape[-1]} components, expected {len(idx)} for {list(free)}")
    # Out of place (a selection matrix), so that torch.func.vmap/jacfwd can trace through it.
    select = torch.zeros(len(idx), 12, dtype=x.dtype, device=x.device)
    select[torch.arange(len(idx)), torch.tensor(idx)] = 1.0
    full = x @ select
    if fill is not None:
        keep = 1.0 - select.sum(0)
        full = full + fill.to(dtype=x.dtype, device=x.device) * keep
    return full


def to_free(x12: Tensor, free: Sequence[str]) -> Tensor:
    """Free components ``(..., n)`` of 12-D states ``(..., 12)``."""
    return x12[..., free_indices(free)]


A = TypeVar("A")


def wrap_angle(angle: A) -> A:
    """Angles wrapped to ``(-pi, pi]``: a tensor stays a tensor, anything else becomes a float64 array.

    Example:
        >>> x = torch.tensor([3 * math.pi / 2, -math.pi, math.pi, 0.5], dtype=torch.float64)
        >>> (wrap_angle(x) / math.pi).tolist()
        [-0.5, 1.0, 1.0, 0.15915494309189535]
        >>> float(wrap_angle(-math.pi) / math.pi)
        1.0
    """
    if isinstance(angle, Tensor):
        return math.pi - torch.remainder(math.pi - angle, 2 * math.pi)
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=np.float64), 2 * np.pi)
