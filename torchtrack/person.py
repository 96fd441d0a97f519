"""The person model of docs/method.md section 4.2 (Fig. 2), rendered by exact ray casting.

The body frame b has its origin ``O_b`` at the torso centre, ``Y_b`` up, ``X_b``
along the shoulder axis and ``Z_b`` out of the chest (docs/method.md section 4.1). In it:

- torso box: ``|x| <= torso_w/2, |y| <= torso_h/2, |z| <= r``;
- left / right cylinders: radius ``r``, vertical axes at ``x = -torso_w/2`` /
  ``x = +torso_w/2``, ``|y| <= torso_h/2``; with the box they make a prism of
  stadium cross-section (convex);
- head box: ``head_w x head_h x head_d`` centred on the vertical axis, its
  bottom ``neck`` above the torso top;
- shoulder line at ``y_s = torso_h/2 - shoulder_dy``; ``P_lb, P_rb`` are the
  cylinder axis points there; the vertex is the top of the head.

A pose ``q = (r_x, r_y, r_z, t_x, t_y, t_z)`` gives ``Q_bw`` (:mod:`torchtrack.rigid`)
and a camera gives ``Q_cw``; camera-frame points are ``Q_wc Q_bw P_b`` (Eq. (1)).

Everything is batched: cameras ``(B,)``, poses ``(B, K, 6)``, rays
``(B, ..., 3)``, results ``(B, K, ...)``, with no Python loop over batch,
hypotheses or pixels, on the inputs' device. The functions are built from
``torch.where``/``min`` and elementwise maths only, so they are differentiable in
``q`` under ``torch.func.jacfwd`` and ``vmap`` (needed for the Jacobians of the
predicted observations, docs/method.md section 7).

Example:
    >>> import torch
    >>> from torchtrack.camera import Camera
    >>> from torchtrack.config import ModelConfig
    >>> cam = Camera.create(f=60.0, cx=20.0, cy=15.0, baseline=0.1, height=1.2, tilt=0.0)
    >>> q = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.2, 3.0]]])
    >>> out = render_person(cam, q, ModelConfig(), height=30, width=40)
    >>> out.hit.shape, int(out.hit.sum())
    (torch.Size([1, 1, 30, 40]), 114)
    >>> round(float(out.depth[0, 0, 15, 20]), 3)  # the back of the torso, Z_c = 3 - r
    2.89
    >>> PART_NAMES[int(out.part[0, 0, 15, 20])]
    'torso'
"""
from __future__ import annotations

import dataclasses

from typing import NamedTuple

import torch
from torch import Tensor

from torchtrack.camera import Camera, check_camera, pixel_rays, rigid_inverse
from torchtrack.config import ModelConfig
from torchtrack.raycast import nearest_hit, ray_box, ray_capped_cylinder
from torchtrack.rigid import pose_matrix

__all__ = [
    "PART_NONE",
    "PART_HEAD",
    "PART_TORSO",
    "PART_LEFT",
    "PART_RIGHT",
    "PART_NAMES",
    "PersonHit",
    "Shoulder",
    "Vertex",
    "body_to_camera",
    "camera_to_body",
    "model_points",
    "cast_person",
    "silhouette",
    "render_person",
    "shoulder",
    "shoulder_width",
    "shoulder_width_curve",
    "body_origin_image",
    "vertex_image",
    "head_corners",
    "scaled_model",
]

PART_NONE, PART_HEAD, PART_TORSO, PART_LEFT, PART_RIGHT = -1, 0, 1, 2, 3
PART_NAMES = {PART_NONE: "none", PART_HEAD: "head", PART_TORSO: "torso",
              PART_LEFT: "left cylinder", PART_RIGHT: "right cylinder"}

_EPS = 1e-9


class PersonHit(NamedTuple):
    """Per-ray result of :func:`cast_person`; every field has leading dims ``(B, K, ...)``.

    Attributes:
        hit: bool, the ray hits the model (the pixel is in ``R(x)``).
        depth: ``Z_c`` of the point, metres.
        point_c: ``(..., 3)`` camera-frame point ``P_ic`` (A.2).
        point_b: ``(..., 3)`` body-frame point ``P_ib = Q_bw^{-1} Q_cw P_ic`` (A.2).
        part: int64 part index (``PART_HEAD``, ``PART_TORSO``, ``PART_LEFT``,
            ``PART_RIGHT``; ``PART_NONE`` where missed).

    Where ``hit`` is False, ``depth``, ``point_c`` and ``point_b`` are those of the
    ray's crossing with the vertical plane through ``O_b`` facing the camera
    (docs/method.md section 7 **[choice]**), so that (A.1)-(A.3) are defined everywhere; a
    ray that does not cross that plane in front of the camera takes the point at
    the distance of ``O_b``. All values are finite.
    """

    hit: Tensor
    depth: Tensor
    point_c: Tensor
    point_b: Tensor
    part: Tensor


class Shoulder(NamedTuple):
    """The shoulder line in the image (A.4); every field has leading dims ``(B, K)``.

    Attributes:
        width: ``W_s``, exact tangent form, pixels.
        width_small_angle: the paper's form
            ``f |X_rc/Z_rc - X_lc/Z_lc| + f r (1/Z_lc + 1/Z_rc)``, pixels.
        left, right: image columns ``u`` of the outermost left / right tangents.
        centre: image column of the shoulder centre, ``(left + right) / 2``.
        row: image row ``v`` of the projected shoulder-line centre ``(0, y_s, 0)_b``.
    """

    width: Tensor
    width_small_angle: Tensor
    left: Tensor
    right: Tensor
    centre: Tensor
    row: Tensor


class Vertex(NamedTuple):
    """The vertex (top of the head) in the image; every field has leading dims ``(B, K)``.

    Attributes:
        uv: ``(B, K, 2)`` the column of the projected vertex point and the row of the
            head's silhouette top (the highest of the head box's projected corners:
            what the image shows as the top of the head, seen from above or below;
            docs/method.md, section 9).
        depth: ``Z_c`` of the vertex point.
        d_tc: image vertical distance ``v_B - v`` from that row down to the
            projected ``O_b`` (positive for an upright person), so that
            ``p_B.y = L_t + d_tc`` (docs/method.md section 9).
    """

    uv: Tensor
    depth: Tensor
    d_tc: Tensor


# ---------------------------------------------------------------- checks


def _is_transformed(x: Tensor) -> bool:
    """True inside ``torch.func`` transforms, where tensor values cannot be read."""
    return torch._C._functorch.is_functorch_wrapped_tensor(x)


def _check_pose(q: Tensor, cam: Camera, name: str = "q", exact_dims: int | None = 3) -> None:
    if not isinstance(q, Tensor):
        raise TypeError(f"{name} must be a tensor, got {type(q).__name__}")
    if q.shape[-1:] != (6,) or q.dim() < 2 or (exact_dims is not None and q.dim() != exact_dims):
        want = "(B, K, 6)" if exact_dims == 3 else "(B, ..., 6)"
        raise ValueError(f"{name} must have shape {want}, got {tuple(q.shape)}")
    B = cam.f.shape[0]
    if q.shape[0] != B:
        raise ValueError(f"{name} has batch size {q.shape[0]} but the camera has {B}")
    if not q.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {q.dtype}")
    if not _is_transformed(q) and not torch.isfinite(q).all():
        raise ValueError(f"{name} must be finite (got NaN or inf)")
    if not any(_is_transformed(t) for t in cam):
        check_camera(cam)


def _check_model(model: ModelConfig) -> None:
    if not isinstance(model, ModelConfig):
        raise TypeError(f"model must be a ModelConfig (Config().model), got {type(model).__name__}")


# ---------------------------------------------------------------- frames


def _cam_view(v: Tensor, ndim: int) -> Tensor:
    """A ``(B,)`` camera field reshaped to broadcast against ``(B, ...)`` of ``ndim`` dims."""
    return v.reshape(v.shape + (1,) * (ndim - 1))


def body_to_camera(cam: Camera, q: Tensor) -> Tensor:
    """``Q_bc = Q_cw^{-1} Q_bw (B, ..., 4, 4)``: body-frame points to the camera frame (Eq. (1)).

    Args:
        cam: ``(B,)`` cameras.
        q: ``(B, ..., 6)`` poses.

    Example:
        >>> from torchtrack.camera import Camera
        >>> cam = Camera.create(f=100.0, cx=0.0, cy=0.0, baseline=0.1, height=1.0, tilt=0.0)
        >>> Q = body_to_camera(cam, torch.tensor([[[0.0, 0.0, 0.0, 0.5, 1.0, 3.0]]]))
        >>> Q[0, 0, :3, 3].tolist()
        [0.5, 0.0, 3.0]
    """
    q_wc = rigid_inverse(cam.Q_cw)
    q_wc = q_wc.reshape(q_wc.shape[:1] + (1,) * (q.dim() - 2) + (4, 4))
    return q_wc @ pose_matrix(q)


def camera_to_body(cam: Camera, q: Tensor) -> Tensor:
    """``Q_cb = Q_bw^{-1} Q_cw (B, ..., 4, 4)``: camera-frame points to the body frame (A.2)."""
    return rigid_inverse(body_to_camera(cam, q))


def _apply(m: Tensor, p: Tensor) -> Tensor:
    """``m (..., 4, 4)`` applied to points ``p (..., 3)`` (broadcast)."""
    return (m[..., :3, :3] @ p.unsqueeze(-1)).squeeze(-1) + m[..., :3, 3]


def model_points(model: ModelConfig, *, dtype=torch.float32, device=None) -> dict[str, Tensor]:
    """Named body-frame points of the model, each ``(3,)``.

    ``origin`` (``O_b``), ``shoulder_left``/``shoulder_right`` (``P_lb``, ``P_rb``),
    ``shoulder_centre`` and ``vertex``.

    Example:
        >>> from torchtrack.config import ModelConfig
        >>> pts = model_points(ModelConfig(), dtype=torch.float64)
        >>> [round(v, 2) for v in pts["vertex"].tolist()], [round(v, 2) for v in pts["shoulder_right"].tolist()]
        ([0.0, 0.56, 0.0], [0.11, 0.24, 0.0])
    """
    ys = model.torso_h / 2 - model.shoulder_dy
    top = model.torso_h / 2 + model.neck + model.head_h
    a = model.torso_w / 2
    pts = {"origin": (0.0, 0.0, 0.0), "shoulder_left": (-a, ys, 0.0), "shoulder_right": (a, ys, 0.0),
           "shoulder_centre": (0.0, ys, 0.0), "vertex": (0.0, top, 0.0)}
    return {k: torch.tensor(v, dtype=dtype, device=device) for k, v in pts.items()}


# ---------------------------------------------------------------- ray casting


def _cast_body(origin: Tensor, direction: Tensor, model: ModelConfig) -> tuple[Tensor, Tensor]:
    """Nearest hit ``t`` (``inf`` on a miss) of body-frame rays ``origin + t direction`` and its primitive.

    Primitive order: head box, torso box, left cylinder, right cylinder.
    """
    dtype, dev = origin.dtype, origin.device
    a = model.torso_w / 2
    head_c = torch.tensor([0.0, model.torso_h / 2 + model.neck + model.head_h / 2, 0.0], dtype=dtype, device=dev)
    head_half = torch.tensor([model.head_w / 2, model.head_h / 2, model.head_d / 2], dtype=dtype, device=dev)
    torso_half = torch.tensor([a, model.torso_h / 2, model.r], dtype=dtype, device=dev)
    shift = torch.tensor([a, 0.0, 0.0], dtype=dtype, device=dev)
    t_head, _ = ray_box(origin - head_c, direction, head_half)
    t_torso, _ = ray_box(origin, direction, torso_half)
    t_left, _ = ray_capped_cylinder(origin + shift, direction, model.r, model.torso_h / 2)
    t_right, _ = ray_capped_cylinder(origin - shift, direction, model.r, model.torso_h / 2)
    return nearest_hit([t_head, t_torso, t_left, t_right])


def _fallback_distance(cam: Camera, q: Tensor, rays: Tensor, q_bc: Tensor) -> Tensor:
    """Ray parameter of the crossing with the vertical plane through ``O_b`` facing the camera.

    The plane's normal is the horizontal (world) direction from ``O_b`` to the camera
    centre. Rays not crossing it in front of the camera get ``|O_bc| / |d|``.
    ``q (B,K,6)``, ``rays (B,1,P,3)``, ``q_bc (B,K,4,4)`` -> ``(B,K,P)``.
    """
    normal_c, o_c = _fallback_plane(cam, q, q_bc)
    return _plane_crossing(normal_c, o_c, rays)


def _fallback_plane(cam: Camera, q: Tensor, q_bc: Tensor) -> tuple[Tensor, Tensor]:
    """The fallback plane of :func:`_fallback_distance`: camera-frame normal and ``O_b``, ``(B,K,3)`` each."""
    centre_w = cam.Q_cw[:, None, :3, 3]                        # (B,1,3)
    to_cam = centre_w - q[..., 3:6]                            # (B,K,3) world
    up = torch.tensor([0.0, 1.0, 0.0], dtype=q.dtype, device=q.device)
    horiz = to_cam - (to_cam * up).sum(-1, keepdim=True) * up
    horiz_norm = horiz.norm(dim=-1, keepdim=True)
    # Camera straight above O_b: face the camera's optical axis instead.
    axis_w = -cam.Q_cw[:, None, :3, 2].expand_as(horiz)
    normal_w = torch.where(horiz_norm > 1e-6, horiz / horiz_norm.clamp_min(1e-6), axis_w)
    normal_c = (cam.Q_cw[:, None, :3, :3].transpose(-1, -2) @ normal_w.unsqueeze(-1)).squeeze(-1)
    return normal_c, q_bc[..., :3, 3]                          # O_b in the camera frame, (B,K,3)


def _plane_crossing(normal_c: Tensor, o_c: Tensor, rays: Tensor) -> Tensor:
    """Ray parameter of the crossing with the plane ``(normal_c, o_c)`` (see :func:`_fallback_distance`)."""
    num = (normal_c * o_c).sum(-1, keepdim=True)               # (B,K,1)
    den = (normal_c.unsqueeze(-2) * rays).sum(-1)              # (B,K,P)
    den_safe = torch.where(den.abs() > _EPS, den, torch.full_like(den, _EPS))
    s_plane = num / den_safe
    s_far = o_c.norm(dim=-1, keepdim=True) / rays.norm(dim=-1).clamp_min(_EPS)
    return torch.where((den < -_EPS) & (s_plane > 0), s_plane, s_far)


def cast_person(cam: Camera, q: Tensor, rays: Tensor, model: ModelConfig) -> PersonHit:
    """Cast camera-frame rays at the person model posed by ``q`` (docs/method.md section 4.2, (A.2)).

    A ray ``s d`` (``s > 0``, from the camera centre) is moved into the body frame
    by ``Q_cb = Q_bw^{-1} Q_cw`` and intersected exactly with the head box, the
    torso box and the two side cylinders (:mod:`torchtrack.raycast`); the nearest
    hit wins. The part is named by where the hit lies: the head, the torso's
    central slab ``|x_b| <= torso_w/2``, or the left (``x_b < 0``) / right side.

    Args:
        cam: ``(B,)`` cameras.
        q: ``(B, K, 6)`` poses ``(r_x, r_y, r_z, t_x, t_y, t_z)``.
        rays: ``(B, ..., 3)`` camera-frame ray directions (any length; e.g.
            :func:`torchtrack.camera.pixel_rays` ``(B, H, W, 3)`` or chosen pixels ``(B, P, 3)``).
        model: the person model, ``Config().model``.

    Returns:
        :class:`PersonHit` with fields ``(B, K, ...)``. ``depth`` is ``Z_c``
        (``= s d_z``); for rays with ``d_z = 1`` it is the ray parameter.

    Differentiable in ``q`` (and ``rays``) with ``torch.func.jacfwd`` / ``vmap``;
    the Jacobian is exact inside a face and undefined on its edges.

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import ModelConfig
        >>> cam = Camera.create(f=100.0, cx=0.0, cy=0.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> q = torch.tensor([[[0.0, 3.1416, 0.0, 0.0, 1.2, 4.0]]])   # chest to the camera
        >>> rays = torch.tensor([[[0.0, 0.0, 1.0], [0.0, -0.1, 1.0], [1.0, 0.0, 1.0]]])
        >>> out = cast_person(cam, q, rays, ModelConfig())
        >>> out.hit.tolist(), out.part.tolist()
        ([[[True, True, False]]], [[[1, 0, -1]]])
        >>> [round(v, 3) for v in out.depth[0, 0, :2].tolist()]
        [3.89, 3.9]
    """
    _check_model(model)
    _check_pose(q, cam)
    if not isinstance(rays, Tensor) or rays.dim() < 2 or rays.shape[-1] != 3:
        raise ValueError(f"rays must have shape (B, ..., 3), got {tuple(getattr(rays, 'shape', ()))}")
    if rays.shape[0] != q.shape[0]:
        raise ValueError(f"rays have batch size {rays.shape[0]} but q has {q.shape[0]}")
    return _cast(cam, q, rays, model)


def _cast(cam: Camera, q: Tensor, rays: Tensor, model: ModelConfig) -> PersonHit:
    B, K = q.shape[:2]
    inner = rays.shape[1:-1]
    flat = rays.reshape(B, 1, -1, 3).to(q.dtype)                # (B,1,P,3)
    q_bc = body_to_camera(cam, q)                               # (B,K,4,4)
    q_cb = rigid_inverse(q_bc)
    origin_b = q_cb[..., None, :3, 3]                           # (B,K,1,3)
    dir_b = torch.einsum("bkij,bpj->bkpi", q_cb[..., :3, :3], flat[:, 0])
    t, prim = _cast_body(origin_b.expand_as(dir_b), dir_b, model)   # (B,K,P)
    hit = torch.isfinite(t)
    s = torch.where(hit, t, _fallback_distance(cam, q, flat, q_bc))
    point_c = s.unsqueeze(-1) * flat
    point_b = origin_b + s.unsqueeze(-1) * dir_b
    side = torch.where(point_b[..., 0] < 0, torch.full_like(prim, PART_LEFT), torch.full_like(prim, PART_RIGHT))
    torso = torch.where(point_b[..., 0].abs() <= model.torso_w / 2, torch.full_like(prim, PART_TORSO), side)
    part = torch.where(prim == 0, torch.full_like(prim, PART_HEAD), torso)
    part = torch.where(hit, part, torch.full_like(prim, PART_NONE))
    shape = (B, K) + inner
    return PersonHit(hit.reshape(shape), point_c[..., 2].reshape(shape), point_c.reshape(shape + (3,)),
                     point_b.reshape(shape + (3,)), part.reshape(shape))


def _slab(o: Tensor, d: Tensor, half: float) -> tuple[Tensor, Tensor]:
    """Interval ``[t0, t1]`` of ``|o + t d| <= half`` (empty as ``t0 > t1``)."""
    inv = 1.0 / torch.where(d.abs() < _EPS, torch.full_like(d, _EPS), d)
    ta, tb = (-half - o) * inv, (half - o) * inv
    inside = o.abs() <= half
    flat = d.abs() < _EPS
    big = torch.full_like(o, 1e30)
    t0 = torch.where(flat, torch.where(inside, -big, big), torch.minimum(ta, tb))
    t1 = torch.where(flat, torch.where(inside, big, -big), torch.maximum(ta, tb))
    return t0, t1


def _circle(ox: Tensor, oz: Tensor, dx: Tensor, dz: Tensor, cx: float, r: float) -> tuple[Tensor, Tensor]:
    """Interval of a 2-D line inside the circle of radius ``r`` about ``(cx, 0)`` (empty: ``t0 > t1``)."""
    a = (dx * dx + dz * dz).clamp_min(_EPS)
    t_mid = -((ox - cx) * dx + oz * dz) / a
    mx, mz = ox - cx + t_mid * dx, oz + t_mid * dz
    half2 = (r * r - (mx * mx + mz * mz)) / a
    half = torch.sqrt(half2.clamp_min(0.0))
    miss = half2 < 0
    return torch.where(miss, torch.full_like(t_mid, 1e30), t_mid - half), \
        torch.where(miss, torch.full_like(t_mid, -1e30), t_mid + half)


def silhouette(cam: Camera, q: Tensor, rays: Tensor, model: ModelConfig) -> Tensor:
    """Which rays hit the model at ``q``: the mask ``R(x)`` of :func:`cast_person`, computed faster.

    Only the hit test: the head box by slabs, the torso as one convex prism of
    stadium cross-section (the 2-D interval of the ray's ground-plane line in the
    stadium, which is the union of its box and two discs, meets the height slab).
    Used by the prior (6), where only silhouettes matter.

    Args:
        cam: ``(B,)`` cameras.
        q: ``(B, K, 6)`` poses.
        rays: ``(B, ..., 3)`` camera-frame ray directions.
        model: the person model.

    Returns:
        ``(B, K, ...)`` bool.

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import ModelConfig
        >>> cam = Camera.create(f=100.0, cx=0.0, cy=0.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> q = torch.tensor([[[0.0, 3.1416, 0.0, 0.0, 1.2, 4.0]]])
        >>> rays = torch.tensor([[[0.0, 0.0, 1.0], [0.0, -0.1, 1.0], [1.0, 0.0, 1.0]]])
        >>> silhouette(cam, q, rays, ModelConfig()).tolist()
        [[[True, True, False]]]
    """
    _check_model(model)
    _check_pose(q, cam)
    B, K = q.shape[:2]
    inner = rays.shape[1:-1]
    flat = rays.reshape(B, -1, 3).to(q.dtype)
    q_cb = rigid_inverse(body_to_camera(cam, q))                # (B,K,4,4)
    o = q_cb[..., None, :3, 3]                                  # (B,K,1,3)
    d = torch.einsum("bkij,bpj->bkpi", q_cb[..., :3, :3], flat)  # (B,K,P,3)
    ox, oy, oz = o.unbind(-1)
    dx, dy, dz = d.unbind(-1)
    # Torso: stadium |x| <= a with |z| <= r, or within r of (+-a, 0); height |y| <= h.
    a, r, h = model.torso_w / 2, model.r, model.torso_h / 2
    bx0, bx1 = _slab(ox.expand_as(dx), dx, a)
    bz0, bz1 = _slab(oz.expand_as(dz), dz, r)
    box0, box1 = torch.maximum(bx0, bz0), torch.minimum(bx1, bz1)
    l0, l1 = _circle(ox, oz, dx, dz, -a, r)
    r0, r1 = _circle(ox, oz, dx, dz, a, r)
    big = torch.full_like(box0, 1e30)
    box_hit, l_hit, r_hit = box0 <= box1, l0 <= l1, r0 <= r1
    t_in = torch.minimum(torch.where(box_hit, box0, big), torch.minimum(torch.where(l_hit, l0, big),
                                                                       torch.where(r_hit, r0, big)))
    t_out = torch.maximum(torch.where(box_hit, box1, -big), torch.maximum(torch.where(l_hit, l1, -big),
                                                                          torch.where(r_hit, r1, -big)))
    y0, y1 = _slab(oy.expand_as(dy), dy, h)
    enter, leave = torch.maximum(t_in, y0), torch.minimum(t_out, y1)
    torso = (enter <= leave) & (enter > 0)
    # Head: a box by slabs.
    hy = h + model.neck + model.head_h / 2
    sx0, sx1 = _slab(ox.expand_as(dx), dx, model.head_w / 2)
    sy0, sy1 = _slab((oy - hy).expand_as(dy), dy, model.head_h / 2)
    sz0, sz1 = _slab(oz.expand_as(dz), dz, model.head_d / 2)
    enter = torch.maximum(sx0, torch.maximum(sy0, sz0))
    leave = torch.minimum(sx1, torch.minimum(sy1, sz1))
    head = (enter <= leave) & (enter > 0)
    return (torso | head).reshape((B, K) + inner)


def render_person(cam: Camera, q: Tensor, model: ModelConfig, height: int, width: int) -> PersonHit:
    """:func:`cast_person` through every pixel centre of an ``height x width`` image.

    Args:
        cam: ``(B,)`` cameras.
        q: ``(B, K, 6)`` poses.
        model: ``Config().model``.
        height, width: image size in pixels.

    Returns:
        :class:`PersonHit` with fields ``(B, K, H, W[, 3])``; ``hit`` is the
        silhouette ``R(x)`` (docs/method.md section 4.2).

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import ModelConfig
        >>> cam = Camera.create(f=[60.0, 80.0], cx=20.0, cy=15.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> q = torch.zeros(2, 3, 6); q[..., 4] = 1.2; q[..., 5] = 3.0
        >>> render_person(cam, q, ModelConfig(), 30, 40).depth.shape
        torch.Size([2, 3, 30, 40])
    """
    if int(height) <= 0 or int(width) <= 0:
        raise ValueError(f"image size must be positive, got {height}x{width}")
    _check_model(model)
    _check_pose(q, cam)
    return _cast(cam, q, pixel_rays(cam, int(height), int(width)), model)


# ---------------------------------------------------------------- shape features


def _project_uv(cam: Camera, p_c: Tensor) -> Tensor:
    f, cx, cy = (_cam_view(v, p_c.dim() - 1) for v in (cam.f, cam.cx, cam.cy))
    return torch.stack([f * p_c[..., 0] / p_c[..., 2] + cx, f * p_c[..., 1] / p_c[..., 2] + cy], -1)


def _points_c(cam: Camera, q: Tensor, model: ModelConfig, names: tuple[str, ...]) -> list[Tensor]:
    pts = model_points(model, dtype=q.dtype, device=q.device)
    q_bc = body_to_camera(cam, q)
    return [_apply(q_bc, pts[n]) for n in names]


def shoulder(cam: Camera, q: Tensor, model: ModelConfig) -> Shoulder:
    """Shoulder width ``W_s`` (A.4), both forms, with the shoulder's image centre and row.

    With ``P_lc, P_rc = Q_wc Q_bw P_lb, P_rb`` the cylinder axis points at the
    shoulder line in the camera frame, each circle of radius ``r`` centred at
    ``(X, Z)`` has tangent rays at image columns (relative to ``c_x``)

        ``x_+- = f tan(atan2(X, Z) +- asin(r / sqrt(X^2 + Z^2)))``

    and ``W_s = max(x_l+, x_r+) - min(x_l-, x_r-)`` **[choice: exact form]**, the
    width of the stadium's silhouette (exact for a vertical body seen by an
    untilted camera, where the silhouette edges of a vertical cylinder are image
    columns). The paper's small-angle form is
    ``f |X_rc/Z_rc - X_lc/Z_lc| + f r (1/Z_lc + 1/Z_rc)``: it agrees to
    ``O((r/Z)^2)`` when the two circles' images do not contain one another, and
    underestimates when they do (near side views it adds the far circle's
    radius instead of the near one's: relative error ``~ (torso_w/2) / (Z + torso_w/2)``).

    Args:
        cam: ``(B,)`` cameras.
        q: ``(B, ..., 6)`` poses, typically ``(B, K, 6)``.
        model: ``Config().model``.

    Returns:
        :class:`Shoulder` with fields ``(B, ...)``, pixels.

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import ModelConfig
        >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> q = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.2, 3.0]]], dtype=torch.float64)
        >>> s = shoulder(cam.to(torch.float64), q, ModelConfig())
        >>> round(float(s.width), 3), round(float(s.width_small_angle), 3)   # 300 * 0.44 / 3 = 44
        (44.059, 44.0)
        >>> float(s.centre), round(float(s.row), 1)   # 0.24 m above the camera at 3 m
        (160.0, 96.0)
    """
    _check_model(model)
    _check_pose(q, cam, exact_dims=None)
    return _shoulder(cam, q, model)


def _shoulder(cam: Camera, q: Tensor, model: ModelConfig) -> Shoulder:
    p_l, p_r, p_s = _points_c(cam, q, model, ("shoulder_left", "shoulder_right", "shoulder_centre"))
    f, cx = (_cam_view(v, q.dim() - 1) for v in (cam.f, cam.cx))
    r = model.r

    def tangents(p):
        x, z = p[..., 0], p[..., 2]
        rho = torch.sqrt(x * x + z * z)
        theta = torch.atan2(x, z)
        alpha = torch.asin((r / rho).clamp(max=1.0))
        return f * torch.tan(theta - alpha), f * torch.tan(theta + alpha)

    l_minus, l_plus = tangents(p_l)
    r_minus, r_plus = tangents(p_r)
    right = torch.maximum(l_plus, r_plus)
    left = torch.minimum(l_minus, r_minus)
    xl, zl, xr, zr = p_l[..., 0], p_l[..., 2], p_r[..., 0], p_r[..., 2]
    small = f * (xr / zr - xl / zl).abs() + f * r * (1.0 / zl + 1.0 / zr)
    row = _project_uv(cam, p_s)[..., 1]
    return Shoulder(right - left, small, left + cx, right + cx, (left + right) / 2 + cx, row)


def shoulder_width(cam: Camera, q: Tensor, model: ModelConfig, *, small_angle: bool = False) -> Tensor:
    """``W_s (B, ...)`` of (A.4) in pixels: the exact tangent form, or the paper's small-angle form.

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import ModelConfig
        >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> q = torch.tensor([[[0.0, 1.5708, 0.0, 0.0, 1.2, 3.0]]])   # side view
        >>> w = shoulder_width(cam, q, ModelConfig()); w_small = shoulder_width(cam, q, ModelConfig(), small_angle=True)
        >>> round(float(w), 2), round(float(w_small), 2)
        (22.85, 22.03)
    """
    s = shoulder(cam, q, model)
    return s.width_small_angle if small_angle else s.width


def shoulder_width_curve(cam: Camera, q: Tensor, model: ModelConfig, ry_grid: Tensor,
                         *, small_angle: bool = False) -> Tensor:
    """``W_s(r_y)`` at each pose's translation and other rotations: ``(B, K, G)`` pixels.

    Used to find the extrema ``M_t`` of docs/method.md section 11 (maxima near frontal and back
    views, minima near side views) and the initial ``r_y`` of section 12. Near a
    side view the exact form is flat over ``~2 r / Z`` rad, where one circle hides
    the other (constant to ~1e-3 px, with a tiny maximum at the exact side view
    of a centred body): a grid finer than that can report three extrema there,
    so merge extrema closer than the plateau (see docs/model.md).

    Args:
        cam: ``(B,)`` cameras.
        q: ``(B, K, 6)`` poses; their ``r_y`` is replaced by the grid.
        model: ``Config().model``.
        ry_grid: ``(G,)`` or ``(B, K, G)`` values of ``r_y``, radians.

    Example:
        >>> import math, torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import ModelConfig
        >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> q = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.2, 3.0]]])
        >>> grid = torch.linspace(-math.pi, math.pi, 9)
        >>> [round(v) for v in shoulder_width_curve(cam, q, ModelConfig(), grid)[0, 0].tolist()]
        [44, 38, 23, 38, 44, 38, 23, 38, 44]
    """
    _check_model(model)
    _check_pose(q, cam)
    ry_grid = torch.as_tensor(ry_grid, dtype=q.dtype, device=q.device)
    if ry_grid.dim() == 1:
        ry_grid = ry_grid.expand(q.shape[:2] + ry_grid.shape)
    elif ry_grid.dim() != 3 or ry_grid.shape[:2] != q.shape[:2]:
        raise ValueError(f"ry_grid must have shape (G,) or (B, K, G) = {tuple(q.shape[:2])} + (G,), "
                         f"got {tuple(ry_grid.shape)}")
    qg = q.unsqueeze(-2).expand(ry_grid.shape + (6,))
    onehot = torch.zeros(6, dtype=q.dtype, device=q.device)
    onehot[1] = 1.0
    qg = qg * (1.0 - onehot) + ry_grid.unsqueeze(-1) * onehot
    s = _shoulder(cam, qg, model)
    return s.width_small_angle if small_angle else s.width


def body_origin_image(cam: Camera, q: Tensor) -> tuple[Tensor, Tensor]:
    """``p_B (B, ..., 2)``, the projection of ``O_b`` (A.5), and its depth ``Z_bc (B, ...)``.

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> p_B, z = body_origin_image(cam, torch.tensor([[[0.0, 0.0, 0.0, 0.3, 0.9, 3.0]]]))
        >>> p_B.tolist(), float(z)
        ([[[190.0, 150.0]]], 3.0)
    """
    _check_pose(q, cam, exact_dims=None)
    p = body_to_camera(cam, q)[..., :3, 3]
    return _project_uv(cam, p), p[..., 2]


def vertex_image(cam: Camera, q: Tensor, model: ModelConfig, head: Tensor | None = None) -> Vertex:
    """The projected vertex (top of the head) and ``d_tc`` (docs/method.md section 4.2).

    Args:
        cam: ``(B,)`` cameras.
        q: ``(B, ..., 6)`` poses.
        model: ``Config().model``.
        head: optional ``(B,)`` rise of the head's top above the model's (m, body ``Y_b``), per target:
            a head ``model.head_h + head`` tall on the same neck (``init.head_exponent``).

    Returns:
        :class:`Vertex` with fields ``(B, ...)``.

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import ModelConfig
        >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.1, height=1.2, tilt=0.0)
        >>> v = vertex_image(cam, torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.2, 3.0]]]), ModelConfig())
        >>> round(float(v.uv[0, 0, 1]), 2), round(float(v.d_tc), 2)   # the head's near top edge: 300 * 0.56 / 2.9
        (62.07, 57.93)
    """
    _check_model(model)
    _check_pose(q, cam, exact_dims=None)
    p_o, p_v = _points_c(cam, q, model, ("origin", "vertex"))
    q_bc = body_to_camera(cam, q)
    local = head_corners(model, dtype=q.dtype, device=q.device)                                   # (8, 3)
    corners = _apply(q_bc[..., None, :, :], local)                                               # (B, ..., 8, 3)
    if head is not None:   # the top corners and the vertex raised along Y_b (elementwise: batch-invariant)
        up = head.to(q.dtype).reshape(-1, *([1] * (q.dim() - 2)))[..., None] * q_bc[..., :3, 1]  # (B, ..., 3)
        p_v = p_v + up
        top_row = (local[:, 1] == local[:, 1].amax()).to(q.dtype)                                 # (8,)
        corners = corners + top_row[:, None] * up[..., None, :]
    uv_o, uv_v = _project_uv(cam, p_o), _project_uv(cam, p_v)
    top = _project_uv(cam, corners)[..., 1].amin(-1)
    uv = torch.stack([uv_v[..., 0], top], -1)
    return Vertex(uv, p_v[..., 2], uv_o[..., 1] - top)


def scaled_model(model: ModelConfig, scale: float) -> ModelConfig:
    """``model`` with every dimension times ``scale`` (``stature`` kept: the model's reference).

    Example:
        >>> round(scaled_model(ModelConfig(), 0.5).torso_h, 3)
        0.28
    """
    dims = ("head_w", "head_h", "head_d", "neck", "torso_w", "torso_h", "r", "shoulder_dy")
    return dataclasses.replace(model, **{k: getattr(model, k) * float(scale) for k in dims})


def head_corners(model: ModelConfig, *, dtype=torch.float32, device=None) -> Tensor:
    """``(8, 3)`` body-frame corners of the head box."""
    lo = model.torso_h / 2 + model.neck
    xs = torch.tensor([-model.head_w / 2, model.head_w / 2], dtype=dtype, device=device)
    ys = torch.tensor([lo, lo + model.head_h], dtype=dtype, device=device)
    zs = torch.tensor([-model.head_d / 2, model.head_d / 2], dtype=dtype, device=device)
    return torch.cartesian_prod(xs, ys, zs)
