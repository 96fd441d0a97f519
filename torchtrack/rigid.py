"""Rigid transforms of the state, Eqs. (1)-(2) (docs/method.md sections 4.1 and 4.3).

The 12-D state is ``x = [q, q_dot]`` with ``q = (r_x, r_y, r_z, t_x, t_y, t_z)``:
rotation of the body about its origin ``O_b`` and translation of ``O_b`` in the
world. **[choice]** The rotation is ``R_bw = R_y(r_y) R_x(r_x) R_z(r_z)`` (heading
first), so for an upright walker only ``r_y`` is non-zero. With the camera
looking along world +Z, ``r_y = 0`` shows the person's back and ``r_y = pi``
their chest (``Z_b`` points out of the chest).

The filter runs on the free components only (``cfg.state.free``; default
``ry, tx, ty, tz`` and their rates, n = 8): the layout is :mod:`torchtrack.state`.

Example:
    >>> import torch
    >>> q = torch.tensor([0.0, 0.5, 0.0, 1.0, 0.5, 4.0])
    >>> Q = pose_matrix(q)
    >>> Q[:3, 3].tolist()
    [1.0, 0.5, 4.0]
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

from torchtrack.state import STATE_NAMES, free_indices

__all__ = [
    "scale_translation",
    "rotation_matrix",
    "rotation_matrix_rate",
    "pose_matrix",
    "pose_matrix_rate",
]

def scale_translation(x12: Tensor, cov: Tensor, free: Sequence[str], scale: Tensor) -> tuple[Tensor, Tensor]:
    """Full states ``(B, K, 12)`` and free covariances ``(B, K, n, n)`` with the translation and its rate times
    ``scale (B,)`` (the state of :func:`torchtrack.camera.scale_world`'s world back in metres)."""
    s = scale.to(x12.dtype).reshape(-1, *(1,) * (x12.dim() - 1))              # (B, 1, .., 1)
    one = torch.ones_like(s)
    # Factors built from tensors already on the device (no host list copied per frame); times 1 is exact.
    full = x12 * torch.cat([s if n.startswith("t") else one for n in STATE_NAMES], -1)
    d = torch.cat([s if STATE_NAMES[i].startswith("t") else one for i in free_indices(free)], -1)  # (B, 1.., n)
    return full, cov * d[..., :, None] * d[..., None, :]


def _axis_rotations(r: Tensor):
    """The three elementary rotations and their derivatives, each ``(..., 3, 3)``."""
    c, s = torch.cos(r), torch.sin(r)
    zero, one = torch.zeros_like(c[..., 0]), torch.ones_like(c[..., 0])

    def mat(rows):
        return torch.stack([torch.stack(row, -1) for row in rows], -2)

    cx, sx, cy, sy, cz, sz = c[..., 0], s[..., 0], c[..., 1], s[..., 1], c[..., 2], s[..., 2]
    rx = mat([[one, zero, zero], [zero, cx, -sx], [zero, sx, cx]])
    ry = mat([[cy, zero, sy], [zero, one, zero], [-sy, zero, cy]])
    rz = mat([[cz, -sz, zero], [sz, cz, zero], [zero, zero, one]])
    drx = mat([[zero, zero, zero], [zero, -sx, -cx], [zero, cx, -sx]])
    dry = mat([[-sy, zero, cy], [zero, zero, zero], [-cy, zero, -sy]])
    drz = mat([[-sz, -cz, zero], [cz, -sz, zero], [zero, zero, zero]])
    return (rx, ry, rz), (drx, dry, drz)


def rotation_matrix(r: Tensor) -> Tensor:
    """``R = R_y(r_y) R_x(r_x) R_z(r_z)`` for rotations ``r = (r_x, r_y, r_z)`` of shape ``(..., 3)``."""
    (rx, ry, rz), _ = _axis_rotations(r)
    return ry @ rx @ rz


def rotation_matrix_rate(r: Tensor, r_dot: Tensor) -> Tensor:
    """Time derivative ``dR/dt`` of :func:`rotation_matrix` given the rates ``r_dot (..., 3)``."""
    (rx, ry, rz), (drx, dry, drz) = _axis_rotations(r)
    w = r_dot[..., :, None, None]
    return (dry @ rx @ rz) * w[..., 1, :, :] + (ry @ drx @ rz) * w[..., 0, :, :] \
        + (ry @ rx @ drz) * w[..., 2, :, :]


def _homogeneous(rot: Tensor, t: Tensor, last: float) -> Tensor:
    top = torch.cat([rot, t.unsqueeze(-1)], -1)
    bottom = torch.zeros(rot.shape[:-2] + (1, 4), dtype=rot.dtype, device=rot.device)
    bottom[..., 0, 3] = last
    return torch.cat([top, bottom], -2)


def pose_matrix(q: Tensor) -> Tensor:
    """Body-to-world transform ``Q_bw (..., 4, 4)`` of poses ``q (..., 6)`` (Eqs. (1)-(2))."""
    return _homogeneous(rotation_matrix(q[..., :3]), q[..., 3:6], 1.0)


def pose_matrix_rate(q: Tensor, q_dot: Tensor) -> Tensor:
    """``Q'_bw = dQ_bw/dt (..., 4, 4)``: ``[[dR/dt, t_dot], [0, 0]]``, used by (A.1)."""
    return _homogeneous(rotation_matrix_rate(q[..., :3], q_dot[..., :3]), q_dot[..., 3:6], 0.0)
