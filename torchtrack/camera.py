"""Rectified stereo camera: intrinsics, baseline and camera-to-world pose (docs/method.md sections 4.1 and 4.4).

Camera frame c follows OpenCV (x right, y down, z forward); the world frame w has
the floor as its XZ plane and Y up. Pixel coordinates are ``(u, v)`` with
``u = f X / Z + cx``; the left camera is the reference and ``d = f b / Z`` (A.3).

All functions are batched over leading dims and work on the inputs' device.

Example:
    >>> import torch
    >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.12,
    ...                     height=1.2, tilt=0.0)
    >>> uv = project(cam, torch.tensor([[0.0, 0.0, 3.0]]))
    >>> uv.tolist()
    [[160.0, 120.0]]
    >>> float(depth_to_disparity(cam, torch.tensor([3.0]))[0])
    12.0
"""
from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

__all__ = [
    "Camera",
    "scale_world",
    "camera_to_world_from_height_tilt",
    "roll_about_optical_axis",
    "project",
    "back_project",
    "depth_to_disparity",
    "disparity_to_depth",
    "transform_points",
    "check_camera",
    "rigid_inverse",
    "pixel_grid",
    "pixel_rays",
]


def camera_to_world_from_height_tilt(height: Tensor | float, tilt: Tensor | float,
                                     *, dtype=torch.float32, device=None) -> Tensor:
    """``Q_cw`` (4x4) of a camera at ``height`` metres above the floor, pitched down by ``tilt`` rad.

    The camera centre lies on the world Y axis; with ``tilt = 0`` the optical
    axis is the world +Z axis and the image's y (down) is world -Y.

    Args:
        height: ``(...)`` metres.
        tilt: ``(...)`` radians, positive looking down.

    Returns:
        ``(..., 4, 4)`` camera-to-world transforms.
    """
    height = torch.as_tensor(height, dtype=dtype, device=device)
    tilt = torch.as_tensor(tilt, dtype=height.dtype, device=height.device)
    height, tilt = torch.broadcast_tensors(height, tilt)
    c, s = torch.cos(tilt), torch.sin(tilt)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    # Columns: camera x, y, z axes expressed in the world.
    rot = torch.stack([
        torch.stack([one, zero, zero], -1),
        torch.stack([zero, -c, -s], -1),
        torch.stack([zero, -s, c], -1),
    ], -1)
    q = torch.zeros(height.shape + (4, 4), dtype=height.dtype, device=height.device)
    q[..., :3, :3] = rot
    q[..., 1, 3] = height
    q[..., 3, 3] = 1.0
    return q


def roll_about_optical_axis(q_cw: Tensor, roll: Tensor | float) -> Tensor:
    """``Q_cw (..., 4, 4)`` with the camera turned by ``roll`` rad about its own optical axis.

    The rotation becomes ``R_cw R_z(roll)``: a positive roll turns the camera's x axis
    (image right) towards its y axis (image down), clockwise as seen from behind the
    camera, so a level horizon rises to the right in the image. The camera centre stays.

    Example:
        >>> q = roll_about_optical_axis(camera_to_world_from_height_tilt(1.2, 0.0), 0.1)
        >>> [round(v, 4) for v in q[:3, 0].tolist()]      # image right, in the world: a little down
        [0.995, -0.0998, 0.0]
    """
    roll = torch.as_tensor(roll, dtype=q_cw.dtype, device=q_cw.device)
    c, s = torch.cos(roll), torch.sin(roll)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    rz = torch.stack([torch.stack([c, -s, zero], -1),
                      torch.stack([s, c, zero], -1),
                      torch.stack([zero, zero, one], -1)], -2)
    out = q_cw.clone()
    out[..., :3, :3] = q_cw[..., :3, :3] @ rz
    return out


class Camera(NamedTuple):
    """A batch of rectified stereo cameras; every field has leading dims ``(B,)``.

    Attributes:
        f: focal length in pixels.
        cx, cy: principal point in pixels.
        baseline: stereo baseline in metres (left camera is the reference).
        Q_cw: ``(B, 4, 4)`` camera-to-world transform.
    """

    f: Tensor
    cx: Tensor
    cy: Tensor
    baseline: Tensor
    Q_cw: Tensor

    @staticmethod
    def create(f, cx, cy, baseline, *, height=None, tilt=0.0, roll=None, Q_cw=None,
               dtype=torch.float32, device=None) -> "Camera":
        """Build a camera batch from scalars or ``(B,)`` values; pose from height/tilt (and
        ``roll`` about the optical axis, :func:`roll_about_optical_axis`) or ``Q_cw``."""
        f = torch.as_tensor(f, dtype=dtype, device=device).reshape(-1)
        dev = f.device
        cx = torch.as_tensor(cx, dtype=dtype, device=dev).reshape(-1)
        cy = torch.as_tensor(cy, dtype=dtype, device=dev).reshape(-1)
        baseline = torch.as_tensor(baseline, dtype=dtype, device=dev).reshape(-1)
        B = max(f.numel(), cx.numel(), cy.numel(), baseline.numel())
        if Q_cw is None:
            if height is None:
                raise ValueError("Camera.create needs either height (with tilt) or Q_cw")
            Q_cw = camera_to_world_from_height_tilt(
                torch.as_tensor(height, dtype=dtype, device=dev).reshape(-1),
                torch.as_tensor(tilt, dtype=dtype, device=dev).reshape(-1), dtype=dtype, device=dev)
            if roll is not None:
                Q_cw = roll_about_optical_axis(Q_cw, torch.as_tensor(roll, dtype=dtype, device=dev).reshape(-1))
        else:
            Q_cw = torch.as_tensor(Q_cw, dtype=dtype, device=dev)
            if Q_cw.shape[-2:] != (4, 4):
                raise ValueError(f"Q_cw must be 4x4, got shape {tuple(Q_cw.shape)}")
            Q_cw = Q_cw.reshape(-1, 4, 4)
        B = max(B, Q_cw.shape[0])
        cam = Camera(f.expand(B).clone(), cx.expand(B).clone(), cy.expand(B).clone(),
                     baseline.expand(B).clone(), Q_cw.expand(B, 4, 4).clone())
        check_camera(cam)
        return cam

    @property
    def Q_wc(self) -> Tensor:
        """World-to-camera transform ``Q_cw^{-1}``, ``(B, 4, 4)`` (rigid inverse)."""
        return rigid_inverse(self.Q_cw)

    def to(self, *args, **kwargs) -> "Camera":
        return Camera(*(t.to(*args, **kwargs) for t in self))

    def index(self, idx) -> "Camera":
        """Cameras of a subset of the batch (``idx`` a tensor or slice)."""
        return Camera(*(t[idx] for t in self))

    @staticmethod
    def cat(cams: "list[Camera]") -> "Camera":
        return Camera(*(torch.cat(parts, 0) for parts in zip(*cams)))


def scale_world(cam: Camera, scale: Tensor) -> Camera:
    """The cameras of a world shrunk by ``scale (B,)`` about the world origin (on the floor).

    A person ``scale`` times the model's size, seen by ``cam``, makes exactly the
    images (and disparities) of the model itself seen by ``scale_world(cam, scale)``:
    the intrinsics stay, the baseline and the camera's position are divided by
    ``scale``. Translations in that world are the real ones divided by ``scale``
    (docs/method.md, section 12, the person's size).

    Example:
        >>> cam = Camera.create(f=100.0, cx=0.0, cy=0.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> small = scale_world(cam, torch.tensor([0.5]))
        >>> round(small.baseline.item(), 3), round(small.Q_cw[0, 1, 3].item(), 3)
        (0.2, 2.4)
    """
    s = scale.to(dtype=cam.f.dtype, device=cam.f.device).reshape(-1)
    q = cam.Q_cw.clone()
    q[:, :3, 3] = q[:, :3, 3] / s[:, None]
    return Camera(cam.f, cam.cx, cam.cy, cam.baseline / s, q)


def check_camera(cam: Camera, where: str = "camera") -> None:
    """Raise ``ValueError`` naming ``where`` for non-finite or non-positive values."""
    for name in ("f", "baseline"):
        v = getattr(cam, name)
        if not torch.isfinite(v).all():
            raise ValueError(f"{where}: {name} must be finite, got {v.tolist()}")
        if not (v > 0).all():
            raise ValueError(f"{where}: {name} must be positive, got {v.tolist()}")
    for name in ("cx", "cy", "Q_cw"):
        v = getattr(cam, name)
        if not torch.isfinite(v).all():
            raise ValueError(f"{where}: {name} must be finite")
    rot = cam.Q_cw[..., :3, :3]
    eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
    if (rot @ rot.transpose(-1, -2) - eye).abs().amax() > 1e-3:
        raise ValueError(f"{where}: the rotation part of Q_cw is not orthonormal")


def rigid_inverse(q: Tensor) -> Tensor:
    """Inverse of rigid 4x4 transforms ``(..., 4, 4)``: ``[[R^T, -R^T t], [0, 1]]``."""
    rt = q[..., :3, :3].transpose(-1, -2)
    t = q[..., :3, 3:]
    top = torch.cat([rt, -rt @ t], -1)
    bottom = torch.zeros_like(q[..., 3:, :])
    bottom[..., 3] = 1.0
    return torch.cat([top, bottom], -2)


def transform_points(q: Tensor, p: Tensor) -> Tensor:
    """Apply 4x4 transforms ``(..., 4, 4)`` to points ``(..., 3)`` (Eq. (1), broadcast)."""
    return (q[..., :3, :3] @ p.unsqueeze(-1)).squeeze(-1) + q[..., :3, 3]


def _bcast(v: Tensor, like: Tensor, trailing: int) -> Tensor:
    """Reshape a ``(B,)`` camera field to broadcast against ``like`` with ``trailing`` inner dims."""
    extra = like.dim() - trailing - v.dim()
    return v.reshape(v.shape + (1,) * max(extra, 0))


def project(cam: Camera, p_c: Tensor) -> Tensor:
    """Pixel coordinates ``(..., 2)`` of camera-frame points ``p_c`` of shape ``(B, ..., 3)``."""
    f, cx, cy = (_bcast(v, p_c, 1) for v in (cam.f, cam.cx, cam.cy))
    z = p_c[..., 2]
    return torch.stack([f * p_c[..., 0] / z + cx, f * p_c[..., 1] / z + cy], -1)


def back_project(cam: Camera, uv: Tensor, depth: Tensor) -> Tensor:
    """Camera-frame points ``(B, ..., 3)`` from pixels ``uv (B, ..., 2)`` and depth ``Z (B, ...)`` (A.2)."""
    f, cx, cy = (_bcast(v, depth, 0) for v in (cam.f, cam.cx, cam.cy))
    x = (uv[..., 0] - cx) * depth / f
    y = (uv[..., 1] - cy) * depth / f
    return torch.stack([x, y, depth], -1)


def depth_to_disparity(cam: Camera, depth: Tensor) -> Tensor:
    """``d = f b / Z`` (A.3) for depth ``(B, ...)``."""
    return _bcast(cam.f * cam.baseline, depth, 0) / depth


def disparity_to_depth(cam: Camera, disparity: Tensor) -> Tensor:
    """``Z = f b / d`` for disparity ``(B, ...)`` (``inf`` where ``d = 0``)."""
    return _bcast(cam.f * cam.baseline, disparity, 0) / disparity


def pixel_grid(height: int, width: int, *, dtype=torch.float32, device=None) -> Tensor:
    """``(H, W, 2)`` pixel centres ``(u, v)``."""
    v, u = torch.meshgrid(torch.arange(height, dtype=dtype, device=device),
                          torch.arange(width, dtype=dtype, device=device), indexing="ij")
    return torch.stack([u, v], -1)


def pixel_rays(cam: Camera, height: int, width: int) -> Tensor:
    """Camera-frame ray directions ``(B, H, W, 3)`` through each pixel centre (z = 1)."""
    uv = pixel_grid(height, width, dtype=cam.f.dtype, device=cam.f.device)
    ones = torch.ones(cam.f.shape + (height, width), dtype=cam.f.dtype, device=cam.f.device)
    return back_project(cam, uv.expand(cam.f.shape + uv.shape), ones)

