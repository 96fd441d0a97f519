"""Exact ray intersections with the convex primitives that bodies are made of.

Each primitive sits at the origin of its own local frame; callers transform ray
origins and directions into that frame. Every function is batched by
broadcasting over leading dims, differentiable in the ray and the primitive's
size (``torch.func`` friendly: no in-place writes, no data-dependent branches),
and returns the ray parameter ``t`` of the first hit in front of the origin
(``inf`` where the ray misses) with the outward unit normal there.

Example:
    >>> import torch
    >>> o = torch.tensor([0.0, 0.0, -5.0]); d = torch.tensor([0.0, 0.0, 1.0])
    >>> t, n = ray_box(o, d, torch.tensor([0.5, 0.5, 0.5]))
    >>> float(t), n.tolist()
    (4.5, [0.0, 0.0, -1.0])
    >>> t, n = ray_capped_cylinder(o, d, 0.5, 1.0)
    >>> float(t)
    4.5
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["ray_box", "ray_capped_cylinder", "nearest_hit"]

_EPS = 1e-9


def _safe_inverse(d: Tensor) -> Tensor:
    """``1/d`` with exact zeros nudged to a tiny value of positive sign."""
    tiny = torch.where(d >= 0, torch.full_like(d, _EPS), torch.full_like(d, -_EPS))
    return 1.0 / torch.where(d.abs() < _EPS, tiny, d)


def ray_box(origin: Tensor, direction: Tensor, half: Tensor) -> Tensor:
    """First hit of rays with the axis-aligned box ``|x| <= half`` (slab method).

    Args:
        origin, direction: ``(..., 3)`` in the box frame.
        half: ``(..., 3)`` half extents (broadcast).

    Returns:
        ``t (...)`` (``inf`` on a miss) and the outward normal ``(..., 3)``.
    """
    inv = _safe_inverse(direction)
    t1 = (-half - origin) * inv
    t2 = (half - origin) * inv
    t_near = torch.minimum(t1, t2)
    t_far = torch.maximum(t1, t2)
    t_enter, axis = t_near.max(-1)
    t_exit = t_far.min(-1).values
    hit = (t_enter <= t_exit) & (t_enter > 0)
    t = torch.where(hit, t_enter, torch.full_like(t_enter, float("inf")))
    # Comparison instead of F.one_hot, which is data-dependent under torch.func.vmap.
    onehot = (axis.unsqueeze(-1) == torch.arange(3, device=axis.device)).to(origin.dtype)
    normal = onehot * -torch.sign(direction) + 0.0
    return t, normal


def ray_capped_cylinder(origin: Tensor, direction: Tensor, radius: Tensor | float,
                        half_height: Tensor | float) -> Tensor:
    """First hit of rays with the capped cylinder ``x^2 + z^2 <= r^2, |y| <= h`` (axis = local y).

    Args:
        origin, direction: ``(..., 3)`` in the cylinder frame.
        radius, half_height: scalars or ``(...)`` tensors (broadcast).

    Returns:
        ``t (...)`` (``inf`` on a miss) and the outward normal ``(..., 3)``.
    """
    radius = torch.as_tensor(radius, dtype=origin.dtype, device=origin.device)
    half_height = torch.as_tensor(half_height, dtype=origin.dtype, device=origin.device)
    ox, oy, oz = origin.unbind(-1)
    dx, dy, dz = direction.unbind(-1)
    inf = torch.full_like(ox, float("inf"))
    # Side: a t^2 + 2 b t + c = 0, solved about the ray's closest approach to the axis,
    # t0 = -b / a: b^2 - a c = -a c0 with c0 the squared distance there minus r^2. This
    # avoids the cancellation in b^2 - a c when the origin is far (float32 depth at metres).
    a = dx * dx + dz * dz
    b = ox * dx + oz * dz
    a_safe = torch.where(a > _EPS, a, torch.ones_like(a))
    t0 = -b / a_safe
    mx, mz = ox + t0 * dx, oz + t0 * dz
    disc = -a * (mx * mx + mz * mz - radius * radius)
    t_side = t0 - torch.sqrt(disc.clamp_min(_EPS)) / a_safe
    y_side = oy + t_side * dy
    side_ok = (a > _EPS) & (disc > 0) & (t_side > 0) & (y_side.abs() <= half_height)
    t_side = torch.where(side_ok, t_side, inf)
    # Caps: the one facing the ray.
    cap_y = torch.where(dy > 0, -half_height, half_height).expand_as(oy)
    t_cap = (cap_y - oy) * _safe_inverse(dy)
    px, pz = ox + t_cap * dx, oz + t_cap * dz
    cap_ok = (t_cap > 0) & (px * px + pz * pz <= radius * radius)
    t_cap = torch.where(cap_ok, t_cap, inf)
    use_side = t_side <= t_cap
    t = torch.where(use_side, t_side, t_cap)
    hx, hz = ox + t_side * dx, oz + t_side * dz
    rad = radius.expand_as(hx)
    side_normal = torch.stack([hx / rad, torch.zeros_like(hx), hz / rad], -1)
    cap_normal = torch.stack([torch.zeros_like(hx), torch.sign(cap_y), torch.zeros_like(hx)], -1)
    normal = torch.where(use_side.unsqueeze(-1), side_normal, cap_normal)
    return t, normal


def nearest_hit(ts: list[Tensor]) -> tuple[Tensor, Tensor]:
    """Elementwise nearest of several hit distances: ``(t_min, index of the part)``."""
    stacked = torch.stack(ts, -1)
    t, part = stacked.min(-1)
    return t, part
