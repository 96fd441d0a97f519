"""Predicted observations of docs/method.md section 7 (the paper's Appendix, (A.1)-(A.5)) and their Jacobians.

Per pixel ``i`` of a hypothesis' window, at the free state ``x`` (pose ``q`` and
rates ``q_dot``, mapped to 12-D by :func:`torchtrack.state.to_full`):

- (A.2) the ray through the pixel is cast at the model posed by ``q``
  (:func:`torchtrack.person.cast_person`): ``P_ic = (x_i Z_ic / f, y_i Z_ic / f, Z_ic)``
  and ``P_ib = Q_bw^{-1} Q_cw P_ic``. A ray that misses the model takes its
  crossing with the vertical plane through ``O_b`` facing the camera
  (docs/method.md section 7 **[choice]**), so that everything below is defined on the
  whole window.
- (A.1) the point's velocity ``P'_ic = Q_cw^{-1} Q'_bw P_ib`` (``Q'_bw`` from
  ``q_dot``, :func:`torchtrack.rigid.pose_matrix_rate`) gives the flow from
  ``t-1`` to ``t`` in px/frame,
  ``u_i = f (X'_ic Z_ic - X_ic Z'_ic) / Z_ic^2``, ``v_i = f (Y'_ic Z_ic - Y_ic Z'_ic) / Z_ic^2``;
  a pixel ``p`` at ``t`` came from about ``p - (u_i, v_i)`` at ``t-1``.
- (A.3) disparity ``d_i = f b / Z_ic``.

Shape (:func:`predict_shape`): ``[W_s, x_B, y_B]`` with ``W_s`` the exact
tangent form of (A.4) (:func:`torchtrack.person.shoulder`) and ``p_B`` the
projection of ``O_b`` (A.5).

Jacobians ``H = dh/dx`` are taken with respect to the free components. The
point hit moves with ``x`` (the ray is fixed, the model moves), and that is
part of the derivative. Two ways give the same numbers (tested to float64
precision):

- ``jacobian="analytic"`` (default, **[choice]**, several times faster): the
  chain rule written out. A pose perturbation ``e_j`` moves the surface point
  under the ray with the camera-frame velocity ``W_j = R_wc (dR/dq_j P_ib + dt/dq_j)``;
  the hit slides along the ray by ``ds_j = (n . W_j) / (n . ray)`` (``n`` the
  surface normal there), the body point by ``R_cb (ds_j ray - W_j)``, and
  ``P'_ic`` by ``R_wc (d(dR/dt)/dq_j P_ib + dR/dt dP_ib/dq_j)``. Rays on the
  fallback plane: the plane turns with the translation; its normal and ``O_b``
  are differentiated per hypothesis by forward-mode autodiff, the crossing
  distance per pixel by the quotient rule.
- ``jacobian="autodiff"``: forward-mode autodiff (``torch.func.jvp`` over the
  ``n`` basis tangents, vmapped) through the whole composition, ray casting
  included, as docs/method.md section 7 describes.

Everything is batched over ``(B, K)`` and the window's pixels: the ``B * K``
hypotheses are flattened into the camera batch (each hypothesis has its own
window), with no Python loop over batch, hypotheses or pixels.

Example:
    >>> import torch
    >>> from torchtrack.camera import Camera
    >>> from torchtrack.config import Config
    >>> from torchtrack.window import Window
    >>> cfg = Config()
    >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.12, height=1.2, tilt=0.0)
    >>> mean = torch.tensor([[[0.0, 0.0, 1.2, 4.0, 0.0, 0.05, 0.0, 0.0]]])  # moving +0.05 m/frame in x
    >>> uv = torch.tensor([[[[[160.0, 120.0], [100.0, 120.0]]]]])            # one row of two pixels
    >>> win = Window(torch.zeros(1, 1).long(), torch.zeros(1, 1).long(), uv, torch.ones(1, 1, 1, 2, dtype=torch.bool))
    >>> out = predict_pixels(cam, mean, win, cfg)
    >>> out.on_model.tolist(), [round(v, 2) for v in out.h[0, 0, 0, 0].tolist()]  # f dX / Z at the torso's back
    ([[[[True, False]]]], [3.86, 0.0, 9.25])
    >>> round(float(out.h[0, 0, 0, 1, 0]), 2)                                   # off the model: the plane at 4 m
    3.75
    >>> out.jac.shape
    torch.Size([1, 1, 1, 2, 3, 8])
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor
from torch.func import jvp, vmap

from torchtrack.camera import Camera, rigid_inverse
from torchtrack.config import Config, ModelConfig
from torchtrack.person import (_EPS as _PLANE_EPS, PART_HEAD, PART_LEFT, PART_RIGHT, PART_TORSO, _fallback_plane,
                               body_origin_image, body_to_camera, cast_person, head_corners, shoulder,
                               shoulder_width_curve, vertex_image)
from torchtrack.rigid import rotation_matrix, rotation_matrix_rate
from torchtrack.state import free_indices, free_pose_names, to_full, wrap_angle
from torchtrack.window import Window

__all__ = ["PixelPrediction", "ShapePrediction", "predict_pixels", "predict_shape", "ry_width_curve",
           "head_corners"]

_TINY = 1e-12


class PixelPrediction(NamedTuple):
    """Predicted per-pixel observations of every hypothesis (docs/method.md section 7).

    Attributes:
        h: ``(B, K, Hc, Wc, 3)`` predicted ``(u, v, d)``: flow from ``t-1`` to ``t``
            (A.1), px/frame, and disparity (A.3), px.
        jac: ``(B, K, Hc, Wc, 3, n)`` ``dh/dx`` w.r.t. the ``n`` free components
            (the free pose components, then their rates).
        on_model: ``(B, K, Hc, Wc)`` bool, the ray hits the model at the state
            (the silhouette ``R(x)``); elsewhere ``h`` is that of the fallback plane.
        depth: ``(B, K, Hc, Wc)`` ``Z_ic``, metres.

    Pixels outside ``window.inside`` hold finite values of no meaning.
    """

    h: Tensor
    jac: Tensor
    on_model: Tensor
    depth: Tensor


class ShapePrediction(NamedTuple):
    """Predicted shape observations of every hypothesis; leading dims ``(B, K)``.

    Attributes:
        h: ``(B, K, 3)`` ``[W_s, x_B, y_B]``: shoulder width, exact form (A.4), and
            ``p_B``, the projection of ``O_b`` (A.5), pixels.
        jac: ``(B, K, 3, n)`` ``dh/dx`` w.r.t. the free components (zero for the rates).
        shoulder_row: ``(B, K)`` image row of the shoulder line at the shoulder centre.
        shoulder_centre: ``(B, K)`` image column of the shoulder centre.
        head_band: ``(B, K, 2)`` image columns ``[left, right]`` of the projected head box.
        d_tc: ``(B, K)`` image distance from the projected vertex down to ``p_B``, px.
    """

    h: Tensor
    jac: Tensor
    shoulder_row: Tensor
    shoulder_centre: Tensor
    head_band: Tensor
    d_tc: Tensor


# ---------------------------------------------------------------- helpers


def _repeat_camera(cam: Camera, k: int) -> Camera:
    """The ``(B,)`` cameras repeated for the ``B * K`` flattened hypotheses."""
    return Camera(*(t.repeat_interleave(k, dim=0) for t in cam))


def _basis(n: int, like: Tensor) -> Tensor:
    """``(n, N, n)`` basis tangents, one per free component, shared by all ``N`` states."""
    eye = torch.eye(n, dtype=like.dtype, device=like.device)
    return eye[:, None, :].expand(n, like.shape[0], n)


def _forward_jacobian(fn, x: Tensor) -> Tensor:
    """``(N, ..., n)`` Jacobian of ``fn: (N, n) -> (N, ...)`` whose rows depend on their own state only.

    One forward-mode pass per basis tangent (vmapped): the tangent ``e_j`` on all
    ``N`` states at once gives column ``j`` for every state.
    """
    tangents = _basis(x.shape[-1], x)
    cols = vmap(lambda t: jvp(fn, (x,), (t,))[1])(tangents)      # (n, N, ...)
    return cols.movedim(0, -1)


def _pixel_rays(cam: Camera, uv: Tensor) -> Tensor:
    """Camera-frame rays ``(N, P, 3)`` (``z = 1``) through pixels ``uv (N, P, 2)``."""
    f, cx, cy = cam.f[:, None], cam.cx[:, None], cam.cy[:, None]
    x = (uv[..., 0] - cx) / f
    y = (uv[..., 1] - cy) / f
    return torch.stack([x, y, torch.ones_like(x)], -1)


def _flow_disparity(cam: Camera, p_c: Tensor, vel_c: Tensor) -> Tensor:
    """(A.1) and (A.3): ``(u, v, d)`` ``(N, P, 3)`` from camera points and their velocities ``(N, P, 3)``."""
    f, fb = cam.f[:, None], (cam.f * cam.baseline)[:, None]
    x, y, z = p_c.unbind(-1)
    vx, vy, vz = vel_c.unbind(-1)
    z2 = z * z
    return torch.stack([f * (vx * z - x * vz) / z2, f * (vy * z - y * vz) / z2, fb / z], -1)


def _pixel_h(cam: Camera, x12: Tensor, rays: Tensor, model: ModelConfig):
    """``h (N, P, 3)`` of 12-D states ``x12 (N, 12)`` at rays ``(N, P, 3)``, with the cast."""
    q, q_dot = x12[:, :6], x12[:, 6:]
    cast = cast_person(cam, q[:, None], rays, model)
    p_c, p_b = cast.point_c[:, 0], cast.point_b[:, 0]
    r_wc = rigid_inverse(cam.Q_cw)[:, :3, :3]
    r_dot = rotation_matrix_rate(q[:, :3], q_dot[:, :3])
    # (A.1): P'_ic = Q_cw^{-1} Q'_bw P_ib; Q'_bw has a zero bottom row, so only R_wc acts.
    vel_b = torch.einsum("nij,npj->npi", r_dot, p_b) + q_dot[:, None, 3:6]
    vel_c = torch.einsum("nij,npj->npi", r_wc, vel_b)
    return _flow_disparity(cam, p_c, vel_c), cast


def _surface_normal_b(p_b: Tensor, part: Tensor, model: ModelConfig) -> Tensor:
    """Outward body-frame normal ``(..., 3)`` of the model's surface at hit points ``p_b (..., 3)``.

    The face is told by where the point lies (exact inside a face; the choice at
    an edge, where the Jacobian is undefined anyway, is arbitrary).
    """
    a, h2, r = model.torso_w / 2, model.torso_h / 2, model.r
    x, y, z = p_b.unbind(-1)
    zero, one = torch.zeros_like(x), torch.ones_like(x)
    # Head box: the axis where the point is proportionally farthest from the centre.
    hy = y - (h2 + model.neck + model.head_h / 2)
    rel = torch.stack([x / (model.head_w / 2), hy / (model.head_h / 2), z / (model.head_d / 2)], -1)
    axis = rel.abs().argmax(-1, keepdim=True)
    onehot = (axis == torch.arange(3, device=p_b.device)).to(p_b.dtype)
    n_head = onehot * torch.sign(rel)
    # Torso box: front/back (z = +-r) or top/bottom (y = +-h2); its x faces lie inside the cylinders.
    top = (y.abs() / h2) > (z.abs() / r)
    n_torso = torch.where(top.unsqueeze(-1), torch.stack([zero, torch.sign(y), zero], -1),
                          torch.stack([zero, zero, torch.sign(z)], -1))
    # Cylinders: side (radial) or cap.
    dx = torch.where(x < 0, x + a, x - a)
    rho = torch.sqrt(dx * dx + z * z).clamp_min(_TINY)
    cap = (y.abs() / h2) > (rho / r)
    n_cyl = torch.where(cap.unsqueeze(-1), torch.stack([zero, torch.sign(y), zero], -1),
                        torch.stack([dx / rho, zero, z / rho], -1))
    is_head = (part == PART_HEAD).unsqueeze(-1)
    is_torso = (part == PART_TORSO).unsqueeze(-1)
    n = torch.where(is_head, n_head, torch.where(is_torso, n_torso, n_cyl))
    return torch.where(((part == PART_LEFT) | (part == PART_RIGHT) | (part == PART_HEAD)
                        | (part == PART_TORSO)).unsqueeze(-1), n, torch.stack([zero, zero, -one], -1))


def _plane_crossing_jacobian(normal: Tensor, o: Tensor, d_normal: Tensor, d_o: Tensor, rays: Tensor) -> Tensor:
    """``(N, P, m)`` derivative of :func:`torchtrack.person._plane_crossing` at rays ``(N, P, 3)``.

    ``normal, o (N, 3)`` the plane, ``d_normal, d_o (N, 3, m)`` their derivatives. The
    crossing ``s = (n . o) / (n . ray)`` gives ``ds = (d(n . o) - s dn . ray) / (n . ray)``;
    rays that miss it take ``|o| / |ray|``, ``ds = (o . do) / (|o| |ray|)``.
    """
    num = (normal * o).sum(-1)                                                # (N,)
    den = torch.bmm(rays, normal.unsqueeze(-1)).squeeze(-1)                   # (N, P)
    den_ok = den.abs() > _PLANE_EPS
    den_safe = torch.where(den_ok, den, torch.full_like(den, _PLANE_EPS))
    s_plane = num[:, None] / den_safe
    d_num = (d_normal * o.unsqueeze(-1)).sum(1) + (normal.unsqueeze(-1) * d_o).sum(1)  # (N, m)
    d_den = torch.where(den_ok.unsqueeze(-1), torch.bmm(rays, d_normal), 0.0)           # (N, P, m)
    ds_plane = (d_num[:, None] - s_plane.unsqueeze(-1) * d_den) / den_safe.unsqueeze(-1)
    d_norm = (o.unsqueeze(-1) * d_o).sum(1) / o.norm(dim=-1, keepdim=True)               # (N, m)
    ds_far = d_norm[:, None] / rays.norm(dim=-1, keepdim=True).clamp_min(_PLANE_EPS)
    use = (den < -_PLANE_EPS) & (s_plane > 0)
    return torch.where(use.unsqueeze(-1), ds_plane, ds_far)


def _pose_motion_maps(r_wc: Tensor, r: Tensor, r_dot: Tensor, pose_idx: list[int]) -> tuple[Tensor, Tensor, Tensor]:
    """Per free pose component ``j``: ``A_j (N, m, 3, 3)``, ``a_j (N, m, 3)`` and ``dA_j (N, m, 3, 3)``."""
    dtype, dev = r.dtype, r.device
    N = r.shape[0]
    eye3 = torch.eye(3, dtype=dtype, device=dev)
    zeros33 = torch.zeros(N, 3, 3, dtype=dtype, device=dev)
    A, a, dA = [], [], []
    for j in pose_idx:  # at most six (N, 3, 3) matrices, not a loop over pixels
        if j < 3:
            e = eye3[j].expand(N, 3)
            A.append(r_wc @ rotation_matrix_rate(r, e))
            a.append(torch.zeros(N, 3, dtype=dtype, device=dev))
            dA.append(r_wc @ jvp(lambda rr: rotation_matrix_rate(rr, r_dot), (r,), (e,))[1])
        else:
            A.append(zeros33)
            a.append(r_wc[..., j - 3])
            dA.append(zeros33)
    A, a, dA = torch.stack(A, 1), torch.stack(a, 1), torch.stack(dA, 1)    # (N, m, 3, 3), (N, m, 3)
    return A, a, dA


def _fallback_plane_slide(cam: Camera, q: Tensor, rays: Tensor, pose_idx: list[int]) -> Tensor:
    """``ds (N, P, m)`` of the crossing with the fallback plane, which turns with the free pose components."""
    dtype, dev = q.dtype, q.device
    m = len(pose_idx)
    select = torch.zeros(m, 6, dtype=dtype, device=dev)
    select[torch.arange(m), torch.tensor(pose_idx)] = 1.0
    q_fixed = q * (1.0 - select.sum(0))

    def plane(qp):
        qq = (q_fixed + qp @ select)[:, None]
        normal_c, o_c = _fallback_plane(cam, qq, body_to_camera(cam, qq))
        return torch.cat([normal_c[:, 0], o_c[:, 0]], -1)                  # (N, 6)

    pl, dpl = plane(q[:, pose_idx]), _forward_jacobian(plane, q[:, pose_idx])  # (N, 6), (N, 6, m)
    ds_miss = _plane_crossing_jacobian(pl[:, :3], pl[:, 3:], dpl[:, :3], dpl[:, 3:], rays)  # (N, P, m)
    return ds_miss


def _pixel_derivatives(cam: Camera, rays: Tensor, s: Tensor, h: Tensor, omega: Tensor, MP: Tensor, W: Tensor,
                       ds: Tensor) -> Tensor:
    """``(N, P, 3, n)`` ``dh/dx`` from the slide ``ds`` and the velocity's changes ``MP``, ``W`` (pose, rates)."""
    f = cam.f[:, None, None]
    fb = (cam.f * cam.baseline)[:, None, None]
    rx, ry = rays[..., 0:1], rays[..., 1:2]
    inv_s = 1.0 / s.unsqueeze(-1)
    u, v, d = h[..., 0:1], h[..., 1:2], h[..., 2:3]
    om_ray = torch.bmm(rays, omega.transpose(-1, -2))                        # (N, P, 3)
    pu = f * (om_ray[..., 0:1] - rx * om_ray[..., 2:3]) - u                  # per unit ds
    pv = f * (om_ray[..., 1:2] - ry * om_ray[..., 2:3]) - v
    du_pose = (f * (MP[..., 0] - rx * MP[..., 2]) + ds * pu) * inv_s
    dv_pose = (f * (MP[..., 1] - ry * MP[..., 2]) + ds * pv) * inv_s
    dd_pose = -d * ds * inv_s
    # The rates move only the velocity, dP'/dq_dot_j = W_j, with the hit fixed.
    du_rate = f * (W[..., 0] - rx * W[..., 2]) * inv_s
    dv_rate = f * (W[..., 1] - ry * W[..., 2]) * inv_s
    return torch.stack([torch.cat([du_pose, du_rate], -1), torch.cat([dv_pose, dv_rate], -1),
                        torch.cat([dd_pose, torch.zeros_like(dd_pose)], -1)], -2)  # (N, P, 3, n)


def _analytic_jacobian(cam: Camera, x12: Tensor, rays: Tensor, h: Tensor, cast, pose_idx: list[int],
                       model: ModelConfig) -> Tensor:
    """``(N, P, 3, n)`` ``dh/dx`` by the chain rule (see the module docstring).

    ``rays (N, P, 3)`` have ``z = 1``, so ``P_ic = s ray`` with ``s = Z_ic`` and
    (A.1), (A.3) read ``u = f (X' - r_x Z') / s``, ``v = f (Y' - r_y Z') / s``,
    ``d = f b / s``. A change ``ds`` of the hit and ``dP'`` of the velocity give
    ``du = (f (dX' - r_x dZ') - u ds) / s`` (likewise ``dv``) and ``dd = -d ds / s``.
    """
    N = x12.shape[0]
    m = len(pose_idx)
    q, q_dot = x12[:, :6], x12[:, 6:]
    r, r_dot = q[:, :3], q_dot[:, :3]
    p_b, s = cast.point_b[:, 0], cast.depth[:, 0]
    r_wc = rigid_inverse(cam.Q_cw)[:, :3, :3]
    rot = rotation_matrix(r)
    # Per hypothesis, for each free pose component j: the camera-frame motion of body
    # points P_b -> A_j P_b + a_j (A_j = R_wc dR/dq_j, a_j = R_wc dt/dq_j) and the change
    # of the rotation rate dA_j = R_wc d(dR/dt)/dq_j.
    A, a, dA = _pose_motion_maps(r_wc, r, r_dot, pose_idx)
    # dP'/dq_j = dA_j P_b + Omega dP_b with Omega = R_wc dR/dt R_cb and
    # dP_b = R_cb (ds_j ray - W_j): = M_j P_b + c_j + ds_j Omega ray.
    r_cb = rot.transpose(-1, -2) @ r_wc.transpose(-1, -2)
    omega = r_wc @ rotation_matrix_rate(r, r_dot) @ r_cb                   # (N, 3, 3)
    M = dA - omega[:, None] @ A
    c = -(omega[:, None] @ a.unsqueeze(-1)).squeeze(-1)                      # (N, m, 3)
    # One matmul for all per-pixel linear maps of P_b: W_j = A_j P_b + a_j, M_j P_b + c_j,
    # and the normal's camera frame rotation.
    R_bc = r_wc @ rot
    maps = torch.cat([A.reshape(N, 3 * m, 3), M.reshape(N, 3 * m, 3)], 1)  # (N, 6m, 3)
    offs = torch.cat([a.reshape(N, 3 * m), c.reshape(N, 3 * m)], 1)
    lin = torch.baddbmm(offs.unsqueeze(1), p_b, maps.transpose(-1, -2))     # (N, P, 6m)
    W = lin[..., : 3 * m].unflatten(-1, (m, 3))                             # (N, P, m, 3)
    MP = lin[..., 3 * m:].unflatten(-1, (m, 3))
    # Slide of the hit along the ray: a rigid surface gives ds_j = (n . W_j) / (n . ray) ...
    n_c = torch.bmm(_surface_normal_b(p_b, cast.part[:, 0], model), R_bc.transpose(-1, -2))
    n_ray = (n_c * rays).sum(-1, keepdim=True)
    n_ray = torch.where(n_ray.abs() > _TINY, n_ray, torch.full_like(n_ray, -_TINY))
    ds_hit = (W @ n_c.unsqueeze(-1)).squeeze(-1) / n_ray                    # (N, P, m)
    # ... the fallback plane turns with the translation: its normal and O_b per hypothesis
    # by forward mode (a few numbers each), the crossing's derivative per pixel written out.
    ds_miss = _fallback_plane_slide(cam, q, rays, pose_idx)
    ds = torch.where(cast.hit[:, 0].unsqueeze(-1), ds_hit, ds_miss)
    return _pixel_derivatives(cam, rays, s, h, omega, MP, W, ds)


# ---------------------------------------------------------------- public


def predict_pixels(cam: Camera, mean: Tensor, window: Window, cfg: Config, *,
                   jacobian: str = "analytic") -> PixelPrediction:
    """Predicted flow (A.1) and disparity (A.3) of every window pixel, with ``H = dh/dx``.

    Args:
        cam: ``(B,)`` cameras (one per target).
        mean: ``(B, K, n)`` free states (``cfg.state.free`` and their rates).
        window: the hypotheses' windows, ``uv (B, K, Hc, Wc, 2)``.
        cfg: configuration (free components, person model).
        jacobian: ``"analytic"`` (chain rule, default) or ``"autodiff"``
            (``torch.func`` forward mode through the ray casting); both agree.

    Returns:
        :class:`PixelPrediction`.
    """
    if mean.dim() != 3 or window.uv.shape[:2] != mean.shape[:2]:
        raise ValueError(f"mean must be (B, K, n) matching the window's (B, K) = {tuple(window.uv.shape[:2])}, "
                         f"got {tuple(mean.shape)}")
    if jacobian not in ("analytic", "autodiff"):
        raise ValueError(f"jacobian must be 'analytic' or 'autodiff', got {jacobian!r}")
    B, K, n = mean.shape
    hc, wc = window.uv.shape[2:4]
    model, free = cfg.model, cfg.state.free
    cam_n = _repeat_camera(cam, K)
    x_free = mean.reshape(B * K, n)
    rays = _pixel_rays(cam_n, window.uv.reshape(B * K, hc * wc, 2).to(mean.dtype))
    h, cast = _pixel_h(cam_n, to_full(x_free, free), rays, model)
    if jacobian == "analytic":
        pose_idx = free_indices(free)[: n // 2]
        jac = _analytic_jacobian(cam_n, to_full(x_free, free), rays, h, cast, pose_idx, model)
    else:
        jac = _forward_jacobian(lambda xf: _pixel_h(cam_n, to_full(xf, free), rays, model)[0], x_free)
    shape = (B, K, hc, wc)
    return PixelPrediction(h.reshape(shape + (3,)), jac.reshape(shape + (3, n)),
                           cast.hit.reshape(shape), cast.depth.reshape(shape))


def _shape_h(cam: Camera, q: Tensor, model: ModelConfig) -> Tensor:
    """``[W_s, x_B, y_B]`` ``(B, K, 3)`` of poses ``q (B, K, 6)``: (A.4) exact form and (A.5)."""
    p_B, _ = body_origin_image(cam, q)
    return torch.cat([shoulder(cam, q, model).width.unsqueeze(-1), p_B], -1)


def predict_shape(cam: Camera, mean: Tensor, cfg: Config, head: Tensor | None = None) -> ShapePrediction:
    """Predicted shoulder width (A.4) and body origin (A.5) with their Jacobians, and the image guides.

    ``W_s`` is the exact tangent form **[choice]** (Eq. (A.4); the paper's
    small-angle form is :attr:`torchtrack.person.Shoulder.width_small_angle`).
    ``shoulder_row``/``shoulder_centre``, ``head_band`` and ``d_tc`` tell the shape
    stage (docs/method.md section 9) where to look.

    Args:
        cam: ``(B,)`` cameras.
        mean: ``(B, K, n)`` free states.
        cfg: configuration.
        head: optional ``(B,)`` rise of each target's head top over the model's
            (:func:`torchtrack.initialisation.head_rise`): the vertex and ``d_tc`` of a taller head.

    Returns:
        :class:`ShapePrediction`.

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import Config
        >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.12, height=1.2, tilt=0.0)
        >>> mean = torch.tensor([[[0.0, 0.3, 1.2, 3.0, 0.0, 0.0, 0.0, 0.0]]], dtype=torch.float64)
        >>> s = predict_shape(cam.to(torch.float64), mean, Config())
        >>> [round(v, 2) for v in s.h[0, 0].tolist()], round(float(s.d_tc), 1)   # p_B = (160 + 300 * 0.3 / 3, 120)
        ([44.17, 190.0, 120.0], 57.9)
        >>> [round(v, 1) for v in s.jac[0, 0, 1].tolist()]                       # dx_B/dt_x = f / Z, dx_B/dt_z = -f X / Z^2
        [0.0, 100.0, 0.0, -10.0, 0.0, 0.0, 0.0, 0.0]
    """
    B, K, n = mean.shape
    model, free = cfg.model, cfg.state.free
    q = to_full(mean, free)[..., :6]
    h = _shape_h(cam, q, model)
    cam_n = _repeat_camera(cam, K)

    def flat_h(xf):
        return _shape_h(cam_n, to_full(xf, free)[:, None, :6], model)[:, 0]

    jac = _forward_jacobian(flat_h, mean.reshape(B * K, n)).reshape(B, K, 3, n)
    sh = shoulder(cam, q, model)
    vx = vertex_image(cam, q, model, head)
    corners = head_corners(model, dtype=mean.dtype, device=mean.device)
    p_c = torch.einsum("bkij,cj->bkci", body_to_camera(cam, q)[..., :3, :3], corners) \
        + body_to_camera(cam, q)[..., None, :3, 3]
    u = cam.f[:, None, None] * p_c[..., 0] / p_c[..., 2] + cam.cx[:, None, None]
    band = torch.stack([u.amin(-1), u.amax(-1)], -1)
    return ShapePrediction(h, jac, sh.row, sh.centre, band, vx.d_tc)


class FacingObservation(NamedTuple):
    """The walking direction as an observation of ``r_y``; leading dims ``(B, K)``.

    Attributes:
        residual: ``(B, K)`` ``wrap(atan2(t'_x, t'_z) - r_y)``, rad.
        jac: ``(B, K, n)`` ``dh/dx`` (1 at ``r_y``).
        var: ``(B, K)`` ``facing_std^2`` plus the variance of the velocity's direction under ``X``, rad^2.
        valid: ``(B, K)`` bool, the hypothesis walks faster than ``ekf.facing_speed``.
    """

    residual: Tensor
    jac: Tensor
    var: Tensor
    valid: Tensor


def observe_facing(mean: Tensor, cov: Tensor, cfg: Config) -> FacingObservation:
    """**[choice]** A walking person faces where they walk: ``r_y`` observed as the direction of travel.

    The chest direction of ``r_y`` is ``(sin r_y, cos r_y)`` in world ``(X, Z)``; the
    hypothesis' own horizontal velocity ``(t'_x, t'_z)`` gives the direction
    ``psi = atan2(t'_x, t'_z)``, observed as ``r_y`` with the variance
    ``facing_std^2 + (t'_z^2 X_xx - 2 t'_x t'_z X_xz + t'_x^2 X_zz) / |t'|^4``
    (the direction's own uncertainty under ``X``), where the speed exceeds
    ``ekf.facing_speed`` (m/frame). The paper's (11) has no such term: without it
    a heading at an extremum of ``W_s(r_y)`` cannot follow a turn (no gradient),
    and near the side view the SAD window's bias of ``W_s`` moves it by 10-15
    degrees (docs/method.md). Someone who walks sideways breaks the assumption:
    ``ekf.facing_std = 0`` turns it off.

    Args:
        mean: ``(B, K, n)`` free states; cov: ``(B, K, n, n)``.
        cfg: configuration (``ekf.facing_std`` in degrees, ``ekf.facing_speed``).

    Example:
        >>> import math, torch
        >>> from torchtrack.config import Config
        >>> mean = torch.tensor([[[0.0, 0.0, 1.2, 3.0, 0.0, 0.03, 0.0, 0.03]]])   # walks along +X and +Z
        >>> fo = observe_facing(mean, torch.eye(8)[None, None] * 1e-6, Config())
        >>> round(math.degrees(float(fo.residual)), 1), fo.valid.tolist(), fo.jac[0, 0].tolist()
        (45.0, [[True]], [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    """
    names = free_pose_names(cfg.state.free)
    B, K, n = mean.shape
    zero = torch.zeros(B, K, dtype=mean.dtype, device=mean.device)
    jac = torch.zeros(B, K, n, dtype=mean.dtype, device=mean.device)
    if cfg.ekf.facing_std <= 0 or not {"ry", "tx", "tz"} <= set(names):
        return FacingObservation(zero, jac, zero + 1.0, torch.zeros(B, K, dtype=torch.bool, device=mean.device))
    m = len(names)
    iry, ix, iz = names.index("ry"), m + names.index("tx"), m + names.index("tz")
    vx, vz = mean[..., ix], mean[..., iz]
    s2 = (vx * vx + vz * vz).clamp_min(1e-12)
    psi = torch.atan2(vx, vz)
    var_dir = (vz * vz * cov[..., ix, ix] - 2 * vx * vz * cov[..., ix, iz] + vx * vx * cov[..., iz, iz]) / (s2 * s2)
    jac[..., iry] = 1.0
    var = math.radians(cfg.ekf.facing_std) ** 2 + var_dir
    valid = s2 > cfg.ekf.facing_speed ** 2
    return FacingObservation(wrap_angle(psi - mean[..., iry]), jac, var, valid)


def ry_width_curve(cam: Camera, mean: Tensor, cfg: Config, grid: Tensor) -> Tensor:
    """``W_s(r_y)`` (A.4, exact form) ``(B, K, G)`` at each hypothesis' predicted translation.

    The other pose components are those of ``mean``; ``grid`` is ``(G,)`` or
    ``(B, K, G)`` values of ``r_y`` in radians. Used by the candidates stage
    (docs/method.md section 11) for the extrema of ``W_s(r_y)``.

    Example:
        >>> import math, torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import Config
        >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.12, height=1.2, tilt=0.0)
        >>> mean = torch.tensor([[[0.4, 0.0, 1.2, 3.0, 0.0, 0.0, 0.0, 0.0]]])
        >>> [round(v) for v in ry_width_curve(cam, mean, Config(), torch.tensor([0.0, math.pi / 2]))[0, 0].tolist()]
        [44, 23]
    """
    q = to_full(mean, cfg.state.free)[..., :6]
    return shoulder_width_curve(cam, q, cfg.model, grid)
