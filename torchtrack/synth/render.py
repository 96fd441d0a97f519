"""Batched ray-casting renderer of the synthetic stereo scenes, with exact ground truth.

For a batch of ``B`` scenes (packed into a :class:`~torchtrack.synth.scene.PartTable`)
and a rectified stereo camera batch, every pixel's ray is cast against every
part at once (a loop over parts, never over pixels):

- image: ``I = 255 * exposure * albedo(p_local) * (ambient + (1 - ambient) max(0, n . l))``
  (Lambertian, fixed directional light ``l``), optionally blurred (optics),
  then Gaussian sensor noise; the right image has a gain and offset of its own.
  The right camera is the left one shifted by the baseline along the camera x
  axis, so rows are epipolar lines.
- depth ``Z`` (camera z of the first hit; ``inf`` where no surface),
  disparity ``f b / Z`` (0 where no surface), person-id mask and part index.
- optical flow from ``t-1`` to ``t`` on frame ``t``'s grid: the surface point
  seen at pixel ``p`` at ``t`` is moved back by its part's rigid motion
  (``Q_pw(t-1) Q_pw(t)^{-1}``), projected to ``p'``; ``flow = p - p'``, so
  ``I_{t-1}(p - flow) = I_t(p)``. ``flow_valid`` is false where that point
  is hidden at ``t-1`` (a ray cast through ``p'`` in the ``t-1`` scene hits
  something else first) or ``p'`` is outside the image.

Everything is float32, and a scene rendered in a batch gives the same bits as
rendered alone, on any CPU, by construction: the renderer uses no batched BLAS
(matrix products and dot products are written out as elementwise products and
sums in a fixed order, :func:`_mat_vec`, :func:`_dot`), the sums over a scene's
parts run in part order with the padding parts adding exact zeros, and the
textures, whose transcendental functions (``sin``, ``tanh``, ``erfinv``,
``exp``) ATen computes with another implementation in the last elements of a
vectorised loop, are shaded one scene at a time, on tensors of the size the
scene has alone. What remains is correctly rounded elementwise arithmetic
(``+ - * /``, ``sqrt``, comparisons), exact whatever the tensor's shape.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from torchtrack.camera import Camera, pixel_rays
from torchtrack.raycast import ray_box, ray_capped_cylinder
from torchtrack.synth.scene import PartTable
from torchtrack.synth.textures import shade_albedo

__all__ = ["RenderSettings", "RenderOutput", "Hit", "cast_rays", "render"]

_INF = float("inf")


@dataclass(frozen=True)
class RenderSettings:
    """Photometric settings of one scene.

    Attributes:
        noise: sensor noise std, grey levels (0..255).
        gain_right, offset_right: the right camera's ``I_r = gain * I + offset``.
        light: direction towards the light, world frame (normalised here).
        ambient: share of light that does not depend on the normal.
        exposure: ``255 * exposure`` is the brightness of a fully lit white surface.
        blur: std (px) of the Gaussian optics blur, 0 for none.
        shading: Lambertian shading on (False: the image is the albedo).
        quantize: round to integer grey levels (as a camera's 8-bit output).
        background: grey level where a ray hits nothing.
    """

    noise: float = 2.0
    gain_right: float = 1.03
    offset_right: float = -1.0
    light: tuple[float, float, float] = (-0.35, 0.8, -0.5)
    ambient: float = 0.35
    exposure: float = 0.95
    blur: float = 0.5
    shading: bool = True
    quantize: bool = True
    background: float = 0.0


class Hit(NamedTuple):
    """First hits of a batch of rays: ``t (B, N)`` (``inf`` on a miss), ``part (B, N)`` (-1),
    the hit point and outward normal in the part's local frame ``(B, N, 3)``."""

    t: Tensor
    part: Tensor
    local: Tensor
    normal: Tensor


class RenderOutput(NamedTuple):
    """One frame of ``B`` scenes.

    Attributes:
        left, right: ``(B, H, W)`` float32 grey images in ``[0, 255]``.
        depth: ``(B, H, W)`` camera-frame Z of the surface seen (``inf``: none).
        disparity: ``(B, H, W)`` ``f b / depth`` (0 where no surface).
        mask: ``(B, H, W)`` long, person id (0 static background).
        part: ``(B, H, W)`` long, index of the part seen in its scene's part list (-1: none).
        flow: ``(B, H, W, 2)`` flow ``(u, v)`` from ``t-1`` to ``t`` in px, or None.
        flow_valid: ``(B, H, W)`` bool, or None.
    """

    left: Tensor
    right: Tensor
    depth: Tensor
    disparity: Tensor
    mask: Tensor
    part: Tensor
    flow: Tensor | None
    flow_valid: Tensor | None


def _mat_vec(rot: Tensor, v: Tensor) -> Tensor:
    """``rot (..., 3, 3) @ v (..., 3)`` as explicit products (bitwise batch-invariant)."""
    return rot[..., 0] * v[..., 0:1] + rot[..., 1] * v[..., 1:2] + rot[..., 2] * v[..., 2:3]


def _dot(a: Tensor, b: Tensor) -> Tensor:
    """``(a * b).sum(-1)`` of 3-vectors, written out (no reduction kernel: bitwise batch-invariant)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _norm(a: Tensor) -> Tensor:
    """Length of 3-vectors, ``sqrt(_dot(a, a))``."""
    return torch.sqrt(_dot(a, a))


def _mat_t_vec(rot: Tensor, v: Tensor) -> Tensor:
    """``rot^T @ v`` (broadcast over leading dims)."""
    return rot[..., 0, :] * v[..., 0:1] + rot[..., 1, :] * v[..., 1:2] + rot[..., 2, :] * v[..., 2:3]


def _bounding_radius(table: PartTable) -> Tensor:
    """``(B, P)`` radius of a sphere about each part's origin that holds the part."""
    size = table.size
    box = _norm(size)
    cyl = torch.sqrt(size[..., 0] * size[..., 0] + size[..., 1] * size[..., 1])
    is_box = torch.arange(size.shape[1], device=size.device) < table.n_box
    return torch.where(is_box, box, cyl) * 1.001 + 1e-4


def _near_sphere(rel: Tensor, direction: Tensor, radius: Tensor) -> Tensor:
    """Rays ``direction (M, 3)`` from the origin that pass within ``radius (M,)`` of ``rel (M, 3)``, ahead."""
    along = _dot(direction, rel)
    len2 = _dot(direction, direction)
    dist2 = _dot(rel, rel) - along * along / len2
    return (dist2 <= radius * radius) & (along > -radius * torch.sqrt(len2))


def _test_part(table: PartTable, k: int, idx: Tensor | None, rel: Tensor, direction: Tensor, flat_dir: Tensor,
               batch_of: Tensor, best: tuple[Tensor, Tensor, Tensor, Tensor]) -> None:
    """Intersect part ``k`` with the rays ``idx`` (None: all) and keep the nearer hits in ``best`` (in place)."""
    B, N, _ = direction.shape
    best_t, best_part, best_local, best_normal = best
    if idx is None:
        rot = table.pose[:, k, None, :3, :3]
        o_l = _mat_t_vec(rot[:, 0], -rel[:, k]).unsqueeze(1).expand(B, N, 3).reshape(B * N, 3)
        d_l = _mat_t_vec(rot, direction).reshape(B * N, 3)
        size = table.size[:, k, None, :].expand(B, N, 3).reshape(B * N, 3)
        cur_t = best_t
    else:
        b = batch_of[idx]
        rot = table.pose[b, k, :3, :3]
        o_l = _mat_t_vec(rot, -rel[b, k])
        d_l = _mat_t_vec(rot, flat_dir[idx])
        size = table.size[b, k]
        cur_t = best_t[idx]
    if k < table.n_box:
        t, n = ray_box(o_l, d_l, size)
    else:
        t, n = ray_capped_cylinder(o_l, d_l, size[:, 0], size[:, 1])
    closer = t < cur_t
    sel = torch.nonzero(closer, as_tuple=True)[0] if idx is None else idx[closer]
    t_c = t[closer]
    best_t[sel] = t_c
    best_part[sel] = k
    best_local[sel] = o_l[closer] + t_c[:, None] * d_l[closer]
    best_normal[sel] = n[closer]


def _near_person(table: PartTable, owner: int, rel: Tensor, radius: Tensor, direction: Tensor) -> Tensor:
    """``(B * N,)`` rays through one sphere around all of person ``owner``'s parts (per scene)."""
    dt = direction.dtype
    # One sphere around all of a person's parts (per scene; radius -1 where absent).
    mine = (table.owner == owner) & table.active
    w = mine.to(dt)
    # The sum over the parts in part order: the slots a scene lacks in a batch (padding,
    # or other persons' parts) add exact zeros, so the centre is the one of the scene alone.
    total = torch.zeros_like(rel[:, 0])
    for j in range(rel.shape[1]):
        total = total + rel[:, j] * w[:, j, None]
    centre = total / w.sum(1).clamp_min(1)[:, None]
    reach = torch.where(mine, _norm(rel - centre[:, None]) + radius,
                        torch.full_like(radius, -1.0)).amax(1)
    near = _near_sphere(centre[:, None, :], direction, reach[:, None]).reshape(-1)
    return near


def cast_rays(table: PartTable, origin: Tensor, direction: Tensor) -> Hit:
    """Nearest hit of rays ``origin (B, 3)`` + t ``direction (B, N, 3)`` (world) with every active part.

    ``t`` is in units of ``direction``: with camera rays of unit z it is the depth ``Z``.
    Each part is tested only against the rays that pass through its bounding
    sphere, found among the rays through its person's bounding sphere (an
    exact cull: the result is that of testing every ray).
    """
    B, N, _ = direction.shape
    dev, dt = direction.device, direction.dtype
    best_t = torch.full((B * N,), _INF, dtype=dt, device=dev)
    best_part = torch.full((B * N,), -1, dtype=torch.long, device=dev)
    best_local = torch.zeros(B * N, 3, dtype=dt, device=dev)
    best_normal = torch.zeros(B * N, 3, dtype=dt, device=dev)
    best = (best_t, best_part, best_local, best_normal)
    flat_dir = direction.reshape(B * N, 3)
    batch_of = torch.arange(B, device=dev).repeat_interleave(N)
    radius = torch.where(table.active, _bounding_radius(table), torch.full_like(table.size[..., 0], -1.0))
    rel = table.pose[:, :, :3, 3] - origin[:, None, :]                       # (B, P, 3) part centres

    def test(k: int, idx: Tensor | None) -> None:
        """Intersect part ``k`` with the rays ``idx`` (None: all) and keep the nearer hits."""
        _test_part(table, k, idx, rel, direction, flat_dir, batch_of, best)

    for k in torch.nonzero((table.owner == 0).all(0) & table.active.any(0), as_tuple=True)[0].tolist():
        # Static parts: cull by their own sphere (the floor and wall cover nearly everything).
        near = _near_sphere(rel[:, k, None, :], direction, radius[:, k, None]).reshape(-1)
        test(k, None if bool(near.float().mean() > 0.5) else torch.nonzero(near, as_tuple=True)[0])
    owners = torch.unique(table.owner[table.active]).tolist()
    mixed = [k for k in range(table.size.shape[1])
             if not bool((table.owner[:, k] == 0).all()) or not bool(table.active[:, k].any())]
    for owner in owners:
        if owner > 0:
            near = _near_person(table, owner, rel, radius, direction)
        else:
            near = torch.ones(B * N, dtype=torch.bool, device=dev)
        candidates = torch.nonzero(near, as_tuple=True)[0]
        for k in [k for k in mixed if bool(((table.owner[:, k] == owner) & table.active[:, k]).any())]:
            if candidates.numel() == 0:
                break
            b = batch_of[candidates]
            ok = (table.owner[b, k] == owner) & table.active[b, k]
            ok &= _near_sphere(rel[b, k], flat_dir[candidates], radius[b, k])
            idx = candidates[ok]
            if idx.numel():
                test(k, idx)
    return Hit(best_t.view(B, N), best_part.view(B, N), best_local.view(B, N, 3), best_normal.view(B, N, 3))


def _gather_parts(x: Tensor, part: Tensor) -> Tensor:
    """``x (B, P, *s)`` gathered at ``part (B, N)`` (clamped at 0) -> ``(B, N, *s)``."""
    idx = part.clamp_min(0)
    tail = x.shape[2:]
    flat = idx.reshape(idx.shape + (1,) * len(tail)).expand(idx.shape + tail)
    return torch.gather(x, 1, flat)


def _shade(table: PartTable, hit: Hit, rays_w: Tensor, settings: Sequence[RenderSettings],
           focal: Tensor) -> Tensor:
    """Linear intensities ``(B, N)`` of the hits (before blur and noise)."""
    B, N = hit.t.shape
    dev, dt = hit.t.device, hit.t.dtype
    tex_p = hit.local + _gather_parts(table.tex_offset, hit.part)
    rot = _gather_parts(table.pose[:, :, :3, :3], hit.part)
    normal_w = _mat_vec(rot, hit.normal)
    # Size of a pixel on the surface. On moving parts it ignores the slant on purpose: a
    # point's texture must not change when its part turns, or the images would break the flow.
    depth = torch.where(torch.isfinite(hit.t), hit.t, torch.full_like(hit.t, 1e3))
    cos = (_dot(normal_w, rays_w).abs() / _norm(rays_w)).clamp_min(0.25)
    static = _gather_parts(table.owner, hit.part) == 0
    footprint = depth / (focal[:, None].to(dt) * torch.where(static, cos, torch.ones_like(cos)))
    # One scene at a time: the textures' sin, tanh, erfinv and exp must see the tensors the
    # scene has alone (module docstring).
    albedo = torch.cat([shade_albedo(tex_p[b:b + 1], hit.part[b:b + 1], table.textures.scene(b),
                                     hit.normal[b:b + 1], footprint[b:b + 1]) for b in range(B)])
    light = torch.tensor([s.light for s in settings], dtype=dt, device=dev)
    light = light / _norm(light)[:, None]
    ambient = torch.tensor([s.ambient for s in settings], dtype=dt, device=dev)[:, None]
    exposure = torch.tensor([s.exposure for s in settings], dtype=dt, device=dev)[:, None]
    shading = torch.tensor([s.shading for s in settings], device=dev)[:, None]
    lambert = _dot(normal_w, light[:, None, :]).clamp_min(0.0)
    light_in = torch.where(shading, ambient + (1 - ambient) * lambert, torch.ones_like(lambert))
    img = 255.0 * exposure * albedo * light_in
    bg = torch.tensor([s.background for s in settings], dtype=dt, device=dev)[:, None]
    return torch.where(hit.part >= 0, img, bg.expand_as(img))


def _gaussian_blur(img: Tensor, sigma: float) -> Tensor:
    """Separable Gaussian blur of ``(H, W)`` with reflected borders."""
    if sigma <= 0:
        return img
    r = max(1, int(round(3 * sigma)))
    x = torch.arange(-r, r + 1, dtype=img.dtype, device=img.device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    k = k / k.sum()
    out = F.pad(img[None, None], (r, r, r, r), mode="reflect")
    out = F.conv2d(out, k.view(1, 1, 1, -1))
    return F.conv2d(out, k.view(1, 1, -1, 1))[0, 0]


def _camera_film(img: Tensor, settings: RenderSettings, gain: float, offset: float,
                 generator: torch.Generator) -> Tensor:
    """Optics blur, gain, sensor noise, clipping and quantisation of one ``(H, W)`` image."""
    img = _gaussian_blur(img, settings.blur) * gain + offset
    if settings.noise > 0:
        noise = torch.randn(img.shape, generator=generator, dtype=torch.float32)
        img = img + settings.noise * noise.to(img.device)
    img = img.clamp(0.0, 255.0)
    return torch.round(img) if settings.quantize else img


def render(table: PartTable, camera: Camera, height: int, width: int,
           settings: Sequence[RenderSettings], noise_seeds: Sequence[int],
           prev_table: PartTable | None = None) -> RenderOutput:
    """Render one frame of ``B`` scenes (see the module docstring).

    Args:
        table: the parts at frame ``t``, ``B`` scenes.
        camera: ``B`` left cameras (rectified pair, ``camera.baseline`` to the right).
        height, width: image size.
        settings: one :class:`RenderSettings` per scene.
        noise_seeds: one integer per scene (the sensor noise of each image is drawn from it).
        prev_table: the same parts at ``t-1`` (same layout), for the ground-truth flow; None: no flow.

    Returns:
        :class:`RenderOutput`.
    """
    B = camera.f.shape[0]
    if len(settings) != B or len(noise_seeds) != B or table.size.shape[0] != B:
        raise ValueError(f"render: {B} cameras but {table.size.shape[0]} scenes, "
                         f"{len(settings)} settings and {len(noise_seeds)} seeds")
    H, W = height, width
    rot_cw = camera.Q_cw[:, :3, :3]
    centre = camera.Q_cw[:, :3, 3]
    rays_c = pixel_rays(camera, H, W).reshape(B, H * W, 3)
    rays_w = _mat_vec(rot_cw[:, None], rays_c)

    hit = cast_rays(table, centre, rays_w)
    right_centre = centre + camera.baseline[:, None] * rot_cw[:, :, 0]
    hit_r = cast_rays(table, right_centre, rays_w)
    left_lin = _shade(table, hit, rays_w, settings, camera.f)
    right_lin = _shade(table, hit_r, rays_w, settings, camera.f)

    left, right = [], []
    for b, s in enumerate(settings):
        gen = torch.Generator().manual_seed(int(noise_seeds[b]) & 0x7FFFFFFFFFFFFFFF)
        left.append(_camera_film(left_lin[b].view(H, W), s, 1.0, 0.0, gen))
        right.append(_camera_film(right_lin[b].view(H, W), s, s.gain_right, s.offset_right, gen))
    depth = hit.t
    fb = (camera.f * camera.baseline)[:, None]
    disparity = torch.where(torch.isfinite(depth), fb / depth, torch.zeros_like(depth))
    owner = _gather_parts(table.owner, hit.part)
    mask = torch.where(hit.part >= 0, owner, torch.zeros_like(owner))

    flow = flow_valid = None
    if prev_table is not None:
        flow, flow_valid = _flow(table, prev_table, hit, camera, rays_c, H, W)
        flow, flow_valid = flow.view(B, H, W, 2), flow_valid.view(B, H, W)
    own = torch.where(hit.part >= 0, _gather_parts(table.index, hit.part), torch.full_like(hit.part, -1))
    return RenderOutput(torch.stack(left), torch.stack(right), depth.view(B, H, W),
                        disparity.view(B, H, W), mask.view(B, H, W), own.view(B, H, W),
                        flow, flow_valid)


def _flow(table: PartTable, prev: PartTable, hit: Hit, camera: Camera, rays_c: Tensor,
          H: int, W: int) -> tuple[Tensor, Tensor]:
    """Geometric flow ``t-1 -> t`` and its validity for the hits of the left camera at ``t``."""
    B, N = hit.t.shape
    rot_prev = _gather_parts(prev.pose[:, :, :3, :3], hit.part)
    trans_prev = _gather_parts(prev.pose[:, :, :3, 3], hit.part)
    x_prev = _mat_vec(rot_prev, hit.local) + trans_prev            # world, at t-1
    rot_cw = camera.Q_cw[:, :3, :3]
    centre = camera.Q_cw[:, :3, 3]
    p_c = _mat_t_vec(rot_cw[:, None], x_prev - centre[:, None])    # camera frame, at t-1
    z = p_c[..., 2]
    ahead = torch.isfinite(hit.t) & (z > 1e-6)
    z_safe = torch.where(ahead, z, torch.ones_like(z))
    f, cx, cy = camera.f[:, None], camera.cx[:, None], camera.cy[:, None]
    u_prev = f * p_c[..., 0] / z_safe + cx
    v_prev = f * p_c[..., 1] / z_safe + cy
    u = f * rays_c[..., 0] + cx
    v = f * rays_c[..., 1] + cy
    flow = torch.stack([u - u_prev, v - v_prev], -1)
    # Visibility at t-1: the ray through the moved-back point must hit that same point first.
    dirs_c = p_c / z_safe.unsqueeze(-1)
    back = cast_rays(prev, centre, _mat_vec(rot_cw[:, None], dirs_c))
    same = (back.part == hit.part) & (back.t >= z_safe * (1 - 1e-4) - 1e-5)
    tol = 1e-3  # px: static points on the border column must stay inside despite rounding
    inside = (u_prev >= -tol) & (u_prev <= W - 1 + tol) & (v_prev >= -tol) & (v_prev <= H - 1 + tol)
    valid = ahead & same & inside
    flow = torch.where(ahead.unsqueeze(-1), flow, torch.zeros_like(flow))
    return flow, valid
