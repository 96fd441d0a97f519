"""Where the prior can be non-zero: cubature points of the predicted pose and their pixel windows.

The prior (6) of a hypothesis is the average of the model's silhouettes over
points spread around the predicted state, so it is zero outside the union of
their image boxes. Every per-pixel stage works in that window: a fixed size
``(Hc, Wc)`` for the whole batch (the largest needed, rounded up to a multiple
of ``multiple``), placed per hypothesis at ``(x0, y0)``.

**[choice]** (docs/method.md section 8) the spherical cubature rule over the free *pose*
components (the rates do not move the silhouette): ``2 m`` points
``mean +- sqrt(m / (1 - w0)) L e_j`` (``L`` the Cholesky factor of the pose
covariance) of weight ``(1 - w0) / (2 m)`` each, plus the mean of weight
``w0``. The weights sum to one and the points reproduce the mean and the
covariance exactly.

Example:
    >>> import torch
    >>> mean = torch.zeros(1, 1, 8); cov = torch.eye(8).expand(1, 1, 8, 8)
    >>> pts, w = cubature_points(mean, cov, pose_dims=4, w0=0.2)
    >>> pts.shape, w.shape, round(float(w.sum()), 6)
    (torch.Size([1, 1, 9, 8]), torch.Size([9]), 1.0)
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchtrack.camera import Camera, transform_points
from torchtrack.config import Config, ModelConfig
from torchtrack.rigid import pose_matrix
from torchtrack.state import to_full

__all__ = [
    "Window",
    "cubature_points",
    "model_corners",
    "image_boxes",
    "hypothesis_window",
    "gather_window",
    "gather_windows",
    "size_groups",
]


class Window(NamedTuple):
    """Fixed-size pixel windows, one per hypothesis.

    Attributes:
        x0, y0: ``(B, K)`` long, top-left pixel of each window.
        uv: ``(B, K, Hc, Wc, 2)`` pixel coordinates ``(u, v)`` of the window's pixels.
        inside: ``(B, K, Hc, Wc)`` bool, in the image and in the hypothesis' own box.
    """

    x0: Tensor
    y0: Tensor
    uv: Tensor
    inside: Tensor

    @property
    def size(self) -> tuple[int, int]:
        return self.inside.shape[-2], self.inside.shape[-1]


def cubature_points(mean: Tensor, cov: Tensor, pose_dims: int, w0: float) -> tuple[Tensor, Tensor]:
    """Spherical cubature points over the first ``pose_dims`` components.

    Args:
        mean: ``(B, K, n)`` free states.
        cov: ``(B, K, n, n)``.
        pose_dims: ``m``, the number of free pose components (the first ``m`` of the state).
        w0: weight of the mean point.

    Returns:
        points ``(B, K, 2m + 1, n)`` (the mean first; rates copied from the mean) and
        weights ``(2m + 1,)``.
    """
    m = pose_dims
    pose_cov = cov[..., :m, :m]
    eye = torch.eye(m, dtype=cov.dtype, device=cov.device)
    chol = torch.linalg.cholesky(0.5 * (pose_cov + pose_cov.transpose(-1, -2)) + 1e-12 * eye)
    scale = math.sqrt(m / (1.0 - w0)) if w0 < 1.0 else 0.0
    offsets = scale * chol.transpose(-1, -2)  # rows: the columns of L
    offsets = torch.cat([offsets, -offsets], -2)  # (B, K, 2m, m)
    pad = torch.zeros(offsets.shape[:-1] + (mean.shape[-1] - m,), dtype=mean.dtype, device=mean.device)
    points = mean.unsqueeze(-2) + torch.cat([offsets, pad], -1)
    points = torch.cat([mean.unsqueeze(-2), points], -2)
    weights = torch.full((2 * m + 1,), (1.0 - w0) / (2 * m), dtype=mean.dtype, device=mean.device)
    weights[0] = w0
    return points, weights


def model_corners(model: ModelConfig, dtype=torch.float32, device=None) -> Tensor:
    """``(8, 3)`` body-frame corners of a box that holds the whole person model."""
    half_x = model.torso_w / 2 + model.r
    half_z = max(model.r, model.head_d / 2)
    bottom = -model.torso_h / 2
    top = model.torso_h / 2 + model.neck + model.head_h
    xs = torch.tensor([-half_x, half_x], dtype=dtype, device=device)
    ys = torch.tensor([bottom, top], dtype=dtype, device=device)
    zs = torch.tensor([-half_z, half_z], dtype=dtype, device=device)
    return torch.cartesian_prod(xs, ys, zs)


def image_boxes(cam: Camera, full_states: Tensor, model: ModelConfig) -> Tensor:
    """Image boxes ``(..., 4)`` ``(x0, y0, x1, y1)`` that hold the model at 12-D states ``(B, ..., 12)``.

    Corners behind the camera are clamped to a small positive depth, so the box
    is then conservative (it grows to the image border).
    """
    corners = model_corners(model, full_states.dtype, full_states.device)
    q_bw = pose_matrix(full_states[..., :6])  # (B, ..., 4, 4)
    lead = full_states.shape[:-1]
    q_wc = cam.Q_wc.reshape(cam.Q_wc.shape[:1] + (1,) * (len(lead) - 1) + (4, 4))
    q_bc = q_wc @ q_bw
    p_c = transform_points(q_bc.unsqueeze(-3), corners)  # (B, ..., 8, 3)
    z = p_c[..., 2].clamp_min(1e-3)
    shape = (-1,) + (1,) * (p_c.dim() - 2)
    f, cx, cy = (v.reshape(shape) for v in (cam.f, cam.cx, cam.cy))
    u = f * p_c[..., 0] / z + cx
    v = f * p_c[..., 1] / z + cy
    return torch.stack([u.amin(-1), v.amin(-1), u.amax(-1), v.amax(-1)], -1)


def hypothesis_window(cam: Camera, mean: Tensor, cov: Tensor, cfg: Config,
                      image_size: tuple[int, int], *, pad: int = 2, multiple: int = 8,
                      max_size: tuple[int, int] | None = None) -> Window:
    """The window of each hypothesis: union of the model's boxes at the cubature points.

    Args:
        cam: ``B`` cameras (one per target).
        mean, cov: ``(B, K, n)``, ``(B, K, n, n)`` predicted free states.
        cfg: configuration (free components, model, cubature weight).
        image_size: ``(H, W)``.
        pad: pixels added on every side.
        multiple: the window size is rounded up to a multiple of this.
        max_size: optional ``(Hc, Wc)`` cap (the image size by default).

    Returns:
        :class:`Window` with one ``(Hc, Wc)`` for the batch.
    """
    H, W = image_size
    m = _pose_dims(cfg)
    points, _ = cubature_points(mean, cov, m, cfg.region.cubature_w0)
    full = to_full(points, cfg.state.free)
    boxes = image_boxes(cam, full, cfg.model)  # (B, K, P, 4)
    x0 = boxes[..., 0].amin(-1).floor() - pad
    y0 = boxes[..., 1].amin(-1).floor() - pad
    x1 = boxes[..., 2].amax(-1).ceil() + pad
    y1 = boxes[..., 3].amax(-1).ceil() + pad
    seen = (x1 >= 0) & (x0 <= W - 1) & (y1 >= 0) & (y0 <= H - 1)  # any part in the image
    x0, x1 = x0.clamp(0, W - 1), x1.clamp(0, W - 1)
    y0, y1 = y0.clamp(0, H - 1), y1.clamp(0, H - 1)
    cap_h, cap_w = max_size or (H, W)
    # One host sync per frame: the window size of the batch.
    need_w = int((x1 - x0 + 1).amax().item()) if x0.numel() else 1
    need_h = int((y1 - y0 + 1).amax().item()) if y0.numel() else 1
    wc = min(-(-need_w // multiple) * multiple, cap_w, W)
    hc = min(-(-need_h // multiple) * multiple, cap_h, H)
    # Keep the window inside the image while it holds the box.
    x0 = torch.minimum(x0, torch.full_like(x0, W - wc)).long()
    y0 = torch.minimum(y0, torch.full_like(y0, H - hc)).long()
    dev = mean.device
    gu = torch.arange(wc, device=dev)
    gv = torch.arange(hc, device=dev)
    u = x0[..., None, None] + gu.view(1, 1, 1, wc)
    v = y0[..., None, None] + gv.view(1, 1, hc, 1)
    inside = (u <= x1.long()[..., None, None]) & (v <= y1.long()[..., None, None]) & seen[..., None, None]
    uv = torch.stack(torch.broadcast_tensors(u, v), -1).to(mean.dtype)
    return Window(x0, y0, uv, inside)


def gather_window(image: Tensor, seq: Tensor, window: Window) -> Tensor:
    """Per-hypothesis windows ``(B, K, Hc, Wc, ...)`` of per-sequence maps ``(S, H, W, ...)``.

    ``seq (B,)`` says which sequence each target belongs to.
    """
    return gather_windows((image,), seq, window)[0]


def gather_windows(images, seq: Tensor, window: Window) -> list[Tensor]:
    """:func:`gather_window` of several per-sequence maps ``(S, H, W, ...)`` of one image size."""
    S, H, W = images[0].shape[:3]
    u = window.uv[..., 0].long().clamp(0, W - 1)
    v = window.uv[..., 1].long().clamp(0, H - 1)
    B, K, hc, wc = u.shape
    # One flat index per window pixel into all sequences' maps (no per-target copy of a map).
    idx = (seq.view(B, 1, 1, 1) * (H * W) + v * W + u).reshape(-1)
    return [im.reshape((S * H * W,) + im.shape[3:]).index_select(0, idx).reshape((B, K, hc, wc) + im.shape[3:])
            for im in images]


def size_groups(window: Window, fill: float, multiple: int = 8) -> list[Tensor]:
    """Hypotheses grouped so that each group's own window size wastes little.

    Every per-pixel stage costs in proportion to the window's area, and one batch
    shares one window size (the largest needed). Hypotheses are ordered by the area
    of their own box (rounded up to ``multiple``) and cut into groups greedily: a
    hypothesis joins the current group while its area is at least ``fill`` times the
    group's window (the largest height by the largest width of its members);
    ``fill = 0`` keeps one group. The results of a hypothesis do not depend on the
    window size (batch invariance), so running the groups apart changes nothing
    but the work.

    Args:
        window: a :class:`Window` of ``(B, K)`` hypotheses.
        fill: the smallest share of a group's window that a member's box fills.
        multiple: the rounding of the window sizes (as :func:`hypothesis_window`).

    Returns:
        flat indices into ``B * K`` (``long``, ascending), one tensor per group, the
        largest windows first. One host sync.

    Example:
        >>> import torch
        >>> inside = torch.zeros(3, 1, 40, 40, dtype=torch.bool)
        >>> inside[0, 0, :40, :40] = True; inside[1, 0, :10, :12] = True; inside[2, 0, :9, :9] = True
        >>> win = Window(torch.zeros(3, 1).long(), torch.zeros(3, 1).long(), torch.zeros(3, 1, 40, 40, 2), inside)
        >>> [g.tolist() for g in size_groups(win, 0.5)]
        [[0], [1, 2]]
    """
    inside = window.inside.flatten(0, 1)
    rows = inside.any(-1).sum(-1).clamp_min(1)
    cols = inside.any(-2).sum(-1).clamp_min(1)
    hm = ((rows + multiple - 1) // multiple * multiple).tolist()
    wm = ((cols + multiple - 1) // multiple * multiple).tolist()
    order = sorted(range(len(hm)), key=lambda i: -hm[i] * wm[i])
    groups: list[list[int]] = []
    gh = gw = 0
    for i in order:
        nh, nw = max(gh, hm[i]), max(gw, wm[i])
        if not groups or hm[i] * wm[i] < fill * nh * nw:
            groups.append([])
            nh, nw = hm[i], wm[i]
        groups[-1].append(i)
        gh, gw = nh, nw
    dev = window.inside.device
    return [torch.tensor(sorted(g), dtype=torch.long, device=dev) for g in groups]


def _pose_dims(cfg: Config) -> int:
    return len(cfg.state.free)
