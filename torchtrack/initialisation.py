"""Initialisation of docs/method.md section 12: the first states of every target from the first frame pair.

The camera is static in the first frame pair, so the moving pixels belong to
persons. Per target ``b``:

1. ``S_v`` = pixels with valid flow of magnitude ``> init_flow`` (without a
   rectangle: fewer than ``min_pixels`` of them is an error). **[choice]** With
   a rectangle, moving or not, ``S_v`` is the rectangle's pixels with valid
   disparity, and ``Z_m`` is taken from its moving pixels and its central half
   (half its width and height): a rectangle drawn around a person holds as much
   wall as person, but its centre is the person, and the moving pixels of a
   person walking towards the camera are only the swinging limbs (a share of
   moving pixels decided the rectangle case before, and the limbs alone gave a
   shoulder width of 0). ``S_0`` is then the part of the depth layer that is
   connected to the central half: the dominant connected depth layer. Pixels
   up to half a SAD window apart count as connected (:func:`layer_reach`), so
   that the head stays in the layer above a neck whose disparity the SAD
   windows mixed with the background's.
2. ``Z_m`` = the disparity of ``S_v``; ``S_0 = {i in S_v : |d_i - Z_m| < init_disp}``.
   **[choice]** (``depth_estimate``) ``mode``: the ``Z_m`` gathering the most
   pixels of ``S_v`` within ``init_disp`` (the mean of those pixels; ``median``: their median), robust to
   the background that a rectangle or the SAD windows bring in; ``mean``: the
   plain mean over ``S_v`` (first choice).
3. ``l_0`` = the uppermost row of ``S_0`` with more than ``N_t`` pixels. With the
   visible-surface depth ``Z_s = f b / Z_m``, the shoulder line lies
   ``f (head_h + neck + shoulder_dy) / Z_s`` rows lower; ``W_s`` and ``p_s`` are
   measured there as in docs/method.md section 9 (:func:`torchtrack.shape.measure_shoulder`, run
   centred on the head's mean column), the vertex ``L_t`` in the head band
   ``p_s.x +- f head_w / (2 Z_s)`` and ``p_B = (p_s.x, L_t + d_tc)`` with
   ``d_tc = f (head_h + neck + torso_h / 2) / Z_s``. A second pass takes these
   image offsets from the model (:func:`torchtrack.person.vertex_image`,
   :func:`torchtrack.person.shoulder`) at the first pass's pose, which makes them
   right for a tilted camera too (the three points lie on the body axis, so the
   offsets do not depend on ``r_y``).
4. Translation: ``p_B`` back-projected (A.2) at the depth of ``O_b``. ``Z_m`` is
   the mean over the *visible surface*, which lies in front of ``O_b`` by an
   amount that depends on ``r_y`` (about ``r`` seen from the front, more from the
   side). **[choice]** First at ``Z_s + r``; then, per candidate, the offset is
   the model's own: render it at the candidate pose, ``delta = Z_Ob - f b / mean(d~)``
   over its silhouette, and ``Z_Ob = Z_s + delta`` (two fixed-point steps).
5. Heading: every ``r_y`` in ``(-pi, pi]`` with ``W_s(r_y) = W_s`` (A.4) at that
   translation is a candidate: ``W_s(r_y)`` sampled on ``ry_samples`` grid points,
   sign changes of ``W_s(r_y) - W_s`` refined by bisection; up to 4 (the stadium
   gives 4 for widths between the side and the frontal width). With no
   crossing, the extrema of ``W_s(r_y)`` nearest in width (both of a symmetric
   pair). After the per-candidate depth, each candidate's ``r_y`` is solved
   again on its own curve (the crossing nearest to the first one).
   **[choice]** (``extrema``) The extrema of ``W_s(r_y)`` (front, back and the
   two sides) further than ``extrema_gap`` from every solution are candidates
   too, in the free slots: a shoulder width measured a few pixels off (the SAD
   window's fattening, an untextured or striped shirt) moves every solution
   far when the width is near an extremum, and a candidate at an extremum has
   no gradient to leave it; criterion (15) and the elimination choose.
6. Rates 0; covariance ``diag(std_rot^2 | std_trans^2 | std_rate_rot^2 | std_rate_trans^2)``
   on the free components.
7. **[choice]** A candidate whose body origin does not project into the
   target's rectangle is dropped; a target left without candidates is not
   initialised (``ok`` False).

Example:
    >>> import math, torch
    >>> from torchtrack.camera import Camera
    >>> from torchtrack.config import Config
    >>> from torchtrack.person import render_person
    >>> cfg = Config()
    >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.12, height=1.2, tilt=0.0)
    >>> q = torch.tensor([[[0.0, 2.2, 0.0, 0.1, 1.0, 3.0]]])
    >>> hit = render_person(cam, q, cfg.model, 240, 320)
    >>> disp = torch.where(hit.hit, 36.0 / hit.depth, torch.full_like(hit.depth, 6.0))[:, 0]
    >>> flow = torch.stack([hit.hit[:, 0] * 2.0, torch.zeros_like(disp)], -1)
    >>> valid = torch.ones(1, 240, 320, dtype=torch.bool)
    >>> init = initialise(cam, flow, valid, disp, valid, cfg)
    >>> init.ok.tolist(), int(init.alive[0, :4].sum()), int(init.alive[0, 4:].sum())  # 4 solutions, 4 extrema
    ([True], 4, 4)
    >>> ry = init.state.mean[0, :4, 0]
    >>> bool((ry - 2.2).abs().min() < math.radians(10))
    True
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchtrack.camera import Camera, back_project, check_camera, project, scale_world, transform_points
from torchtrack.candidates import extrema_of_width
from torchtrack.config import Config, InitConfig, ModelConfig
from torchtrack.ekf import GaussianState
from torchtrack.person import cast_person, shoulder, shoulder_width_curve, vertex_image
from torchtrack.state import free_pose_names, to_free, wrap_angle
from torchtrack.shape import measure_shoulder, measure_vertex
from torchtrack.window import image_boxes

__all__ = ["Initialisation", "FirstFrame", "MAX_SOLUTIONS", "initialise", "first_frame", "body_scale",
           "size_of_stature", "stature_of_size", "head_rise",
           "heading_solutions", "initial_covariance", "shows_motion", "depth_mode", "connected_to", "layer_reach",
           "median_column", "first_row"]

MAX_SOLUTIONS = 4
_BISECTION_STEPS = 30
_HIST_BIN = 0.25  # px, disparity histogram bin for depth_estimate="mode"
_OFFSET_GRID = 48  # rays per side of the grid for the surface offset
_SAME_RY = math.radians(0.5)  # solutions closer than this are one


class Initialisation(NamedTuple):
    """Result of :func:`initialise`.

    Attributes:
        state: ``(B, K, n)`` free states and ``(B, K, n, n)`` covariances,
            ``K = cfg.candidates.max_candidates`` slots; dead slots repeat slot 0.
        alive: ``(B, K)`` bool, the ``r_y`` solutions (up to 4) that are candidates.
        region: ``(B, H, W)`` bool ``S_0``.
        ok: ``(B,)`` bool, the target was initialised (``alive`` is all False otherwise).
        scale: ``(B,)`` the person's size over the model's (1 without ``init.body_size``); ``state``
            is in the world of :func:`torchtrack.camera.scale_world` ``(cam, scale)``.
    """

    state: GaussianState
    alive: Tensor
    region: Tensor
    ok: Tensor
    scale: Tensor


class FirstFrame(NamedTuple):
    """What the first frame pair gives per target, all ``(B, ...)``: see :func:`first_frame`."""

    static: Tensor   # (B,) bool, no motion (in the rectangle)
    s_v: Tensor      # (B, H, W) bool
    z_m: Tensor      # (B,) px
    s_0: Tensor      # (B, H, W) bool
    width: Tensor    # (B,) observed W_s, px
    p_b: Tensor      # (B, 2) observed p_B, px
    z_s: Tensor      # (B,) depth of the visible surface f b / Z_m, m
    q0: Tensor       # (B, 1, 6) pose at depth z_s + r, r_y = 0
    ok: Tensor       # (B,) bool, everything was measured
    vertex: Tensor   # (B, 2) px, the measured vertex (head top) ``(u, v)``


# ---------------------------------------------------------------- checks


def _check_inputs(cam: Camera, flow: Tensor, flow_valid: Tensor, disp: Tensor, disp_valid: Tensor,
                  boxes: Tensor | None, has_box: Tensor | None) -> tuple[int, int, int]:
    check_camera(cam, "initialise: camera")
    B = cam.f.shape[0]
    if not isinstance(flow, Tensor) or flow.dim() != 4 or flow.shape[-1] != 2:
        raise ValueError(f"initialise: flow must have shape (B, H, W, 2), got {tuple(getattr(flow, 'shape', ()))}")
    _, H, W, _ = flow.shape
    want = {"flow": (flow, (B, H, W, 2), True), "flow_valid": (flow_valid, (B, H, W), False),
            "disp": (disp, (B, H, W), True), "disp_valid": (disp_valid, (B, H, W), False)}
    for name, (t, shape, is_float) in want.items():
        if not isinstance(t, Tensor) or tuple(t.shape) != shape:
            raise ValueError(f"initialise: {name} must have shape {shape} (B from the camera), "
                             f"got {tuple(getattr(t, 'shape', ()))}")
        if is_float and not t.is_floating_point():
            raise ValueError(f"initialise: {name} must be floating point, got {t.dtype}")
        if not is_float and t.dtype != torch.bool:
            raise ValueError(f"initialise: {name} must be bool, got {t.dtype}")
    if not torch.isfinite(flow[flow_valid]).all() or not torch.isfinite(disp[disp_valid]).all():
        raise ValueError("initialise: flow and disparity must be finite where valid")
    if boxes is not None:
        if not isinstance(boxes, Tensor) or tuple(boxes.shape) != (B, 4):
            raise ValueError(f"initialise: boxes must have shape ({B}, 4) as x0, y0, x1, y1, "
                             f"got {tuple(getattr(boxes, 'shape', ()))}")
        if has_box is not None and (not isinstance(has_box, Tensor) or tuple(has_box.shape) != (B,)
                                    or has_box.dtype != torch.bool):
            raise ValueError(f"initialise: has_box must be a ({B},) bool tensor")
        given = has_box if has_box is not None else torch.ones(B, dtype=torch.bool, device=boxes.device)
        b = boxes[given]
        if not torch.isfinite(b).all():
            raise ValueError("initialise: boxes must be finite")
        if ((b[:, 2] < b[:, 0]) | (b[:, 3] < b[:, 1])).any():
            raise ValueError("initialise: boxes must have x1 >= x0 and y1 >= y0")
    elif has_box is not None and bool(torch.as_tensor(has_box).any()):
        raise ValueError("initialise: has_box is set but no boxes were given")
    return B, H, W


# ---------------------------------------------------------------- pieces


def initial_covariance(cfg: Config, dtype=torch.float32, device=None) -> Tensor:
    """``(n, n)`` diagonal initial covariance on the free components from ``cfg.init`` ``std_*``."""
    names = free_pose_names(cfg.state.free)
    ic = cfg.init
    pose = [ic.std_rot if c.startswith("r") else ic.std_trans for c in names]
    rate = [ic.std_rate_rot if c.startswith("r") else ic.std_rate_trans for c in names]
    return torch.diag(torch.tensor(pose + rate, dtype=dtype, device=device) ** 2)


def depth_mode(disp: Tensor, mask: Tensor, width: float, depth_estimate: str) -> Tensor:
    """``Z_m (B,)`` of the disparities ``disp (B, P)`` selected by ``mask (B, P)``.

    ``mean``: their mean. ``mode``: the mean of those within ``width`` of the
    disparity that gathers most of them within ``width``. ``median``: the (lower)
    median of those same pixels; the pixels whose SAD windows took in the
    background behind the person form a tail towards smaller disparities, which
    pulls ``mode``'s mean about 0.3 px (at 5 m, about 20 cm) too far
    (docs/notes/2026-12-23-first-frame-layer.md: better starts and suite
    figures, but two of the five named scenarios lost, so not the default).

    Example:
        >>> d = torch.tensor([[10.0, 10.2, 9.8, 10.1, 8.0, 8.4, 20.0]])
        >>> on = torch.ones_like(d, dtype=torch.bool)
        >>> [round(depth_mode(d, on, 3.0, e).item(), 2) for e in ("mode", "median")]
        [9.26, 9.8]
    """
    w = mask.to(disp.dtype)
    mean = (disp * w).sum(-1) / w.sum(-1).clamp_min(1)
    if depth_estimate == "mean":
        return mean
    B = disp.shape[0]
    d = torch.where(mask, disp, torch.zeros_like(disp)).clamp_min(0)
    n_bins = int(d.amax().item() / _HIST_BIN) + 2 if d.numel() else 2
    idx = (d / _HIST_BIN).long().clamp(0, n_bins - 1) + n_bins * torch.arange(B, device=d.device)[:, None]
    hist = torch.zeros(B * n_bins, dtype=disp.dtype, device=disp.device)
    hist.index_add_(0, idx.reshape(-1), w.reshape(-1))
    hist = hist.reshape(B, n_bins)
    half = max(int(width / _HIST_BIN), 0)
    csum = torch.cat([torch.zeros_like(hist[:, :1]), hist.cumsum(-1)], -1)
    lo = (torch.arange(n_bins, device=d.device) - half).clamp(0, n_bins)
    hi = (torch.arange(n_bins, device=d.device) + half + 1).clamp(0, n_bins)
    peak = ((csum[:, hi] - csum[:, lo]).argmax(-1).to(disp.dtype) + 0.5) * _HIST_BIN
    near = mask & ((disp - peak[:, None]).abs() < width)
    if depth_estimate == "median":
        med = torch.where(near, disp, torch.full_like(disp, math.nan)).nanmedian(-1).values
        return torch.where(near.any(-1), med, torch.zeros_like(med))
    wn = near.to(disp.dtype)
    return (disp * wn).sum(-1) / wn.sum(-1).clamp_min(1)


def connected_to(seed: Tensor, allowed: Tensor, check_every: int = 8, reach: int = 1) -> Tensor:
    """Pixels of ``allowed (B, H, W)`` connected within ``allowed`` to a pixel of ``seed``.

    Two pixels are neighbours when they are at most ``reach`` apart along each
    axis (``reach`` 1: 8-connected; ``reach`` r bridges gaps of up to ``r - 1``
    pixels). Grown by ``(2 reach + 1)``-square dilations until nothing changes
    (checked every ``check_every`` steps).

    Example:
        >>> m = torch.tensor([[[1, 1, 0, 1], [0, 1, 0, 1]]], dtype=torch.bool)
        >>> s = torch.zeros_like(m); s[0, 0, 0] = True
        >>> connected_to(s, m).int().tolist()
        [[[1, 1, 0, 0], [0, 1, 0, 0]]]
        >>> connected_to(s, m, reach=2).int().tolist()   # the one-pixel gap bridged
        [[[1, 1, 0, 1], [0, 1, 0, 1]]]
    """
    if reach < 1:
        raise ValueError(f"reach must be at least 1, got {reach}")
    cur = seed & allowed
    H, W = allowed.shape[-2:]
    for step in range(H * W):
        grown = torch.nn.functional.max_pool2d(cur[:, None].to(torch.float32), 2 * reach + 1, 1, reach)[:, 0] > 0
        grown = grown & allowed
        if step % check_every == check_every - 1 and bool((grown == cur).all()):
            break
        cur = grown
    return cur


def layer_reach(cfg: Config) -> int:
    """How far apart two pixels of the first frame's depth layer may be and still be connected.

    ``matching.sad_window // 2 + 1``: gaps of up to half a SAD window are bridged.
    A window that straddles a thin part in front of the background (the neck)
    mixes the two depths, so the disparity there belongs to neither, and an
    8-connected layer would lose the head above it (docs/method.md section 12).
    """
    return cfg.matching.sad_window // 2 + 1


def median_column(mask: Tensor) -> Tensor:
    """``(B,)`` the lower median of the columns of the pixels of ``mask (B, H, W)`` (0 for an empty mask).

    Example:
        >>> m = torch.zeros(1, 2, 5, dtype=torch.bool); m[0, 0, [0, 3, 4]] = True; m[0, 1, 3] = True
        >>> median_column(m).tolist(), median_column(torch.zeros_like(m)).tolist()
        ([3], [0])
    """
    counts = mask.sum(-2).cumsum(-1)                                     # (B, W)
    half = (counts[:, -1:] + 1) // 2                                     # ceil(n / 2)
    return (counts < half).sum(-1).clamp_max(mask.shape[-1] - 1)


def first_row(mask: Tensor, n_top: int) -> tuple[Tensor, Tensor]:
    """Uppermost row ``(B,)`` of ``mask (B, H, W)`` with more than ``n_top`` pixels, and whether one exists."""
    enough = mask.sum(-1) > n_top
    return enough.to(torch.uint8).argmax(-1), enough.any(-1)


def heading_solutions(cam: Camera, q: Tensor, width: Tensor, model: ModelConfig,
                      samples: int = 360) -> tuple[Tensor, Tensor]:
    """Every ``r_y`` in ``(-pi, pi]`` with ``W_s(r_y) = width`` at the poses ``q`` (docs/method.md section 12, (A.4)).

    Args:
        cam: ``(B,)`` cameras.
        q: ``(B, K, 6)`` poses (their ``r_y`` is ignored).
        width: ``(B, K)`` observed ``W_s``, px.
        model: the person model.
        samples: grid points over one turn.

    Returns:
        ``ry (B, K, 4)`` and ``valid (B, K, 4)``: the sign changes of ``W_s(r_y) - width``
        in grid order, refined by bisection; where there is none, the extrema
        of ``W_s`` nearest in width (within 0.5 px of the nearest).

    Example:
        >>> import torch
        >>> from torchtrack.camera import Camera
        >>> from torchtrack.config import ModelConfig
        >>> cam = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.1, height=1.2, tilt=0.0,
        ...                     dtype=torch.float64)
        >>> q = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.2, 3.0]]], dtype=torch.float64)
        >>> ry, ok = heading_solutions(cam, q, torch.tensor([[38.0]], dtype=torch.float64), ModelConfig())
        >>> [round(v, 3) for v in ry[0, 0].tolist()], ok[0, 0].tolist()
        ([-2.381, -0.761, 0.761, 2.381], [True, True, True, True])
    """
    dtype = q.dtype
    step = 2 * math.pi / samples
    grid = -math.pi + step * torch.arange(1, samples + 1, dtype=dtype, device=q.device)  # (-pi, pi]
    curve = shoulder_width_curve(cam, q, model, grid)                                      # (B, K, G)
    g = curve - width.unsqueeze(-1)
    g_next = g.roll(-1, -1)
    cross = ((g <= 0) & (g_next > 0)) | ((g >= 0) & (g_next < 0))
    cross = cross & ~((g == 0) & (g.roll(1, -1) == 0))
    order = torch.argsort((~cross).to(torch.uint8), dim=-1, stable=True)[..., :MAX_SOLUTIONS]
    valid = cross.gather(-1, order)
    lo = grid.expand_as(g).gather(-1, order)
    g_lo = g.gather(-1, order)
    # Bisection on [lo, lo + step]; the sign at lo is known.
    sign_lo = torch.sign(g_lo)
    a, b = lo, lo + step
    for _ in range(_BISECTION_STEPS):
        mid = 0.5 * (a + b)
        qm = _with_ry(q.unsqueeze(-2).expand(mid.shape + (6,)), mid)
        gm = shoulder(cam, qm.reshape(q.shape[0], -1, 6), model).width.reshape(mid.shape) - width.unsqueeze(-1)
        same = torch.sign(gm) == sign_lo
        a = torch.where(same, mid, a)
        b = torch.where(same, b, mid)
    ry = torch.where(sign_lo == 0, lo, 0.5 * (a + b))
    # No crossing: the extrema nearest in width.
    ext = extrema_of_width(curve, grid, max_extrema=8)
    ext_w = torch.where(ext.valid, _curve_at(cam, q, ext.ry, model), torch.full_like(ext.ry, math.inf))
    dist = (ext_w - width.unsqueeze(-1)).abs()
    near = ext.valid & (dist <= dist.amin(-1, keepdim=True) + 0.5)
    order_e = torch.argsort((~near).to(torch.uint8), dim=-1, stable=True)[..., :MAX_SOLUTIONS]
    ry_e, valid_e = ext.ry.gather(-1, order_e), near.gather(-1, order_e)
    none = ~valid.any(-1, keepdim=True)
    ry = torch.where(none, ry_e, ry)
    valid = torch.where(none, valid_e, valid)
    return wrap_angle(ry), valid


def _extrema_headings(cam: Camera, q: Tensor, model: ModelConfig, samples: int, n: int) -> tuple[Tensor, Tensor]:
    """The first ``n`` extrema of ``W_s(r_y)`` at the poses ``q (B, 1, 6)``: ``ry (B, n)`` and ``valid (B, n)``."""
    step = 2 * math.pi / samples
    grid = -math.pi + step * torch.arange(1, samples + 1, dtype=q.dtype, device=q.device)
    ext = extrema_of_width(shoulder_width_curve(cam, q, model, grid), grid, max_extrema=n)
    return ext.ry[:, 0], ext.valid[:, 0]


def _with_ry(q: Tensor, ry: Tensor) -> Tensor:
    onehot = torch.zeros(6, dtype=q.dtype, device=q.device)
    onehot[1] = 1.0
    return q * (1.0 - onehot) + ry.unsqueeze(-1) * onehot


def _curve_at(cam: Camera, q: Tensor, ry: Tensor, model: ModelConfig) -> Tensor:
    """``W_s`` at poses ``q (B, K, 6)`` with ``r_y = ry (B, K, E)`` -> ``(B, K, E)``."""
    qe = _with_ry(q.unsqueeze(-2).expand(ry.shape + (6,)), ry)
    return shoulder(cam, qe.reshape(q.shape[0], -1, 6), model).width.reshape(ry.shape)


def _in_box(cam: Camera, t_w: Tensor, boxes: Tensor) -> Tensor:
    """``(B, C)`` bool: world points ``t_w (B, C, 3)`` in front of the camera project into ``boxes (B, 4)``."""
    p_c = transform_points(cam.Q_wc.reshape(-1, 1, 4, 4), t_w)
    uv = project(cam, p_c)
    b = boxes[:, None]
    return ((p_c[..., 2] > 0) & (uv[..., 0] >= b[..., 0]) & (uv[..., 0] <= b[..., 2])
            & (uv[..., 1] >= b[..., 1]) & (uv[..., 1] <= b[..., 3]))


def _camera_to_world(cam: Camera, p_c: Tensor) -> Tensor:
    q_cw = cam.Q_cw.reshape(cam.Q_cw.shape[:1] + (1,) * (p_c.dim() - 2) + (4, 4))
    return transform_points(q_cw, p_c)


def _surface_offset(cam: Camera, q: Tensor, rays: Tensor, model: ModelConfig) -> Tensor:
    """``delta (B, C)``: depth of ``O_b`` minus ``f b / mean(d~)`` over the model's silhouette at ``q``."""
    hit = cast_person(cam, q, rays, model)
    fb = (cam.f * cam.baseline).reshape(-1, 1, 1)
    d = torch.where(hit.hit, fb / hit.depth.clamp_min(1e-6), torch.zeros_like(hit.depth))
    n = hit.hit.sum(-1).clamp_min(1).to(d.dtype)
    mean_d = d.sum(-1) / n
    z_surface = fb[..., 0] / mean_d.clamp_min(1e-9)
    z_origin = transform_points(cam.Q_wc.reshape(-1, 1, 4, 4), q[..., 3:6])[..., 2]
    delta = z_origin - z_surface
    return torch.where(hit.hit.any(-1), delta, torch.full_like(delta, model.r))


# ---------------------------------------------------------------- the stage


def _stage_model(cfg: Config, model: ModelConfig | None) -> ModelConfig:
    """The person model of the stage (``cfg.model`` by default), checked."""
    model = cfg.model if model is None else model
    if not isinstance(model, ModelConfig):
        raise TypeError(f"initialise: model must be a ModelConfig, got {type(model).__name__}")
    return model


def _slot_count(cfg: Config) -> int:
    """``K = cfg.candidates.max_candidates``, checked to hold the ``r_y`` solutions (``r_y`` free)."""
    if "ry" not in cfg.state.free:
        raise ValueError(f"initialise: r_y must be a free component, got state.free={list(cfg.state.free)}")
    K = cfg.candidates.max_candidates
    if K < MAX_SOLUTIONS:
        raise ValueError(f"initialise: candidates.max_candidates={K} must hold the {MAX_SOLUTIONS} r_y solutions")
    return K


def _measure_first_frame(cam: Camera, flow: Tensor, flow_valid: Tensor, disp: Tensor, disp_valid: Tensor,
                         cfg: Config, model: ModelConfig, boxes: Tensor | None,
                         given: Tensor) -> tuple[FirstFrame, Camera, Tensor]:
    """:func:`first_frame` (again in the scaled world with ``init.body_size``): measurement, camera, scale."""
    m = first_frame(cam, flow, flow_valid, disp, disp_valid, cfg, model, boxes, given)
    scale = torch.ones_like(cam.f)
    if cfg.init.body_size:   # the model scaled to the person: the same measurement in the shrunk world
        scale = body_scale(cam, m, model, cfg)
        cam = scale_world(cam, scale)
        m = first_frame(cam, flow, flow_valid, disp, disp_valid, cfg, model, boxes, given,
                        head=head_rise(scale, model, cfg))
    bad = m.static & ~given
    if bool(bad.any()):
        n = int(bad.nonzero()[0, 0])
        raise ValueError(f"target {n} shows no motion in the first frame pair; give a rectangle in init.yaml")
    return m, cam, scale


def _first_headings(cam: Camera, q0: Tensor, w_obs: Tensor, model: ModelConfig, ic: InitConfig,
                    K: int) -> tuple[Tensor, Tensor, int]:
    """Crossings of ``W_s(r_y) = W_s`` at ``q0``, then (``init.extrema``) the extrema: ``ry, valid (B, C)``, ``C``."""
    ry, valid = heading_solutions(cam, q0, w_obs[:, None], model, ic.ry_samples)       # (B, 1, 4)
    ry, valid = ry[:, 0], valid[:, 0]
    C = MAX_SOLUTIONS
    if ic.extrema and K > MAX_SOLUTIONS:
        ext_ry, ext_valid = _extrema_headings(cam, q0, model, ic.ry_samples, min(K, 2 * MAX_SOLUTIONS) - C)
        ry, valid = torch.cat([ry, ext_ry], -1), torch.cat([valid, ext_valid], -1)
        C = ry.shape[-1]
    return ry, valid, C


def _candidate_translations(cam: Camera, q0: Tensor, ry: Tensor, p_b: Tensor, z_s: Tensor,
                            model: ModelConfig, B: int, C: int) -> Tensor:
    """Poses ``q_c (B, C, 6)`` with ``O_b`` at the per-candidate depth of the model's surface (two steps)."""
    ray_b = back_project(cam, p_b, torch.ones_like(z_s))                                 # (B, 3), z = 1
    q_c = _with_ry(q0.expand(B, C, 6), ry)
    for _ in range(2):   # the solutions and the extrema apart: the solutions do not depend on init.extrema
        delta = torch.cat([_surface_offset(cam, g, _rays_over_model(cam, g, model), model)
                           for g in q_c.split(MAX_SOLUTIONS, 1)], 1)                   # (B, C)
        t_c = _camera_to_world(cam, ray_b[:, None] * (z_s[:, None] + delta)[..., None])   # (B, C, 3)
        q_c = torch.cat([q_c[..., :3], t_c], -1)
    return q_c


def _resolve_headings(cam: Camera, q_c: Tensor, ry: Tensor, w_obs: Tensor, model: ModelConfig, ic: InitConfig,
                      B: int) -> tuple[Tensor, Tensor]:
    """Each solution's ``r_y`` solved again on its own curve (the crossing nearest): ``ry``, ``q_c``."""
    q_x = q_c[:, :MAX_SOLUTIONS]
    again, valid_again = heading_solutions(cam, q_x, w_obs[:, None].expand(B, MAX_SOLUTIONS), model,
                                           ic.ry_samples)                                # (B, 4, 4)
    gap = wrap_angle(again - ry[:, :MAX_SOLUTIONS, None]).abs()
    gap = torch.where(valid_again, gap, torch.full_like(gap, math.inf))
    pick = gap.argmin(-1, keepdim=True)
    ry_x = torch.where(valid_again.any(-1), again.gather(-1, pick)[..., 0], ry[:, :MAX_SOLUTIONS])
    ry = torch.cat([ry_x, ry[:, MAX_SOLUTIONS:]], -1)
    q_c = _with_ry(q_c, ry)
    return ry, q_c


def _drop_same_heading(ry: Tensor, valid: Tensor, C: int, ic: InitConfig, dev: torch.device) -> Tensor:
    """``valid`` without the hypotheses that settled on an earlier one's heading (crossings before extrema)."""
    near = torch.where(torch.arange(C, device=dev) < MAX_SOLUTIONS, _SAME_RY, ic.extrema_gap * math.pi / 180)
    close = wrap_angle(ry[..., :, None] - ry[..., None, :]).abs() < near[:, None]
    earlier = torch.ones(C, C, dtype=torch.bool, device=dev).tril(-1)
    valid = valid & ~(close & earlier & valid[..., None, :]).any(-1)
    return valid


def _to_slots(q_c: Tensor, alive_c: Tensor, cfg: Config, K: int, B: int, C: int, dtype: torch.dtype,
              dev: torch.device) -> tuple[GaussianState, Tensor]:
    """The ``C`` candidates' free states and covariances in ``K`` slots (dead slots repeat the first alive)."""
    full = torch.cat([q_c, torch.zeros_like(q_c)], -1)
    free = to_free(full, cfg.state.free)                                                  # (B, C, n)
    first = alive_c.to(torch.uint8).argmax(-1)
    fill = free.gather(1, first[:, None, None].expand(B, 1, free.shape[-1]))
    free = torch.where(alive_c[..., None], free, fill)
    mean = torch.cat([free, fill.expand(B, K - C, free.shape[-1])], 1)
    alive = torch.cat([alive_c, torch.zeros(B, K - C, dtype=torch.bool, device=dev)], 1)
    cov = initial_covariance(cfg, dtype, dev).expand(B, K, -1, -1).clone()
    return GaussianState(mean, cov), alive


def initialise(cam: Camera, flow: Tensor, flow_valid: Tensor, disp: Tensor, disp_valid: Tensor,
               cfg: Config, boxes: Tensor | None = None, model: ModelConfig | None = None, *,
               has_box: Tensor | None = None) -> Initialisation:
    """Initial candidate states of ``B`` targets from their first frame pair (docs/method.md section 12).

    Args:
        cam: ``(B,)`` cameras, one per target.
        flow, flow_valid: ``(B, H, W, 2)`` flow and ``(B, H, W)`` bool validity of the
            target's sequence (first frame pair).
        disp, disp_valid: ``(B, H, W)`` disparity and validity.
        cfg: configuration (``init``, ``shape``, ``state.free``, ``candidates.max_candidates``).
        boxes: optional ``(B, 4)`` rectangles ``x0, y0, x1, y1`` (image pixels, inclusive).
        model: the person model (``cfg.model`` by default).
        has_box: ``(B,)`` bool, which targets have a rectangle (all, when ``boxes`` is given).

    Returns:
        :class:`Initialisation`.

    Raises:
        ValueError: bad shapes or values; a target without a rectangle that shows
            no motion ("target N shows no motion in the first frame pair; give a
            rectangle in init.yaml").
    """
    model = _stage_model(cfg, model)
    B, H, W = _check_inputs(cam, flow, flow_valid, disp, disp_valid, boxes, has_box)
    K = _slot_count(cfg)
    dtype, dev = flow.dtype, flow.device
    cam = cam.to(dtype=dtype)
    given = torch.zeros(B, dtype=torch.bool, device=dev) if boxes is None else (
        has_box.to(dev) if has_box is not None else torch.ones(B, dtype=torch.bool, device=dev))
    m, cam, scale = _measure_first_frame(cam, flow, flow_valid, disp, disp_valid, cfg, model, boxes, given)
    s_0, ok, w_obs, p_b, z_s, q0 = m.s_0, m.ok, m.width, m.p_b, m.z_s, m.q0
    ic = cfg.init

    # Headings at the first translation: the crossings of W_s(r_y) = W_s, then (init.extrema)
    # the extrema of W_s(r_y) as further hypotheses; per-candidate depth of O_b, crossings again.
    ry, valid, C = _first_headings(cam, q0, w_obs, model, ic, K)
    q_c = _candidate_translations(cam, q0, ry, p_b, z_s, model, B, C)
    ry, q_c = _resolve_headings(cam, q_c, ry, w_obs, model, ic, B)

    # Two hypotheses may settle on the same heading: keep the first (crossings before extrema).
    valid = _drop_same_heading(ry, valid, C, ic, dev)

    # A start whose body origin does not project into the target's rectangle is not a start.
    if boxes is not None:
        valid = valid & (_in_box(cam, q_c[..., 3:6], boxes.to(dev, dtype)) | ~given[:, None])
    ok = ok & valid.any(-1)

    # States in K slots.
    alive_c = valid & ok[:, None]
    state, alive = _to_slots(q_c, alive_c, cfg, K, B, C, dtype, dev)
    return Initialisation(state, alive, s_0, ok, scale)


def _moving(flow: Tensor, flow_valid: Tensor, ic: InitConfig) -> Tensor:
    """``(B, H, W)`` bool: the pixels whose valid flow exceeds ``init_flow``."""
    return flow_valid & (flow.norm(dim=-1) > ic.init_flow)


def _enough_motion(moving: Tensor, ic: InitConfig) -> Tensor:
    """``(B,)`` bool: at least ``min_pixels`` of ``moving (B, H, W)``."""
    return moving.sum((-2, -1)) >= ic.min_pixels


def shows_motion(flow: Tensor, flow_valid: Tensor, cfg: Config) -> Tensor:
    """``(B,)`` bool: the first frame pair has motion to start a target from (step 1, no rectangle).

    The rule by which :func:`initialise` raises "shows no motion" for a target without a
    rectangle, for the tools to decide before tracking how a sequence starts.

    Example:
        >>> flow = torch.zeros(2, 8, 8, 2); flow[0, :4, :6, 0] = 2.0      # 24 moving pixels, none
        >>> shows_motion(flow, torch.ones(2, 8, 8, dtype=torch.bool), Config()).tolist()
        [True, False]
    """
    return _enough_motion(_moving(flow, flow_valid, cfg.init), cfg.init)


def _moving_region(flow: Tensor, flow_valid: Tensor, disp_valid: Tensor, boxes: Tensor | None, given: Tensor,
                   ic: InitConfig) -> tuple[Tensor, Tensor, Tensor | None, Tensor, Tensor, Tensor, Tensor]:
    """Step 1, ``S_v``: pixel grids ``v_img, u_img``, the box centres, moving pixels, ``static``, ``rect``, ``s_v``."""
    B, H, W = disp_valid.shape
    dev, dtype = flow.device, flow.dtype
    centre = None
    v_img, u_img = torch.meshgrid(torch.arange(H, dtype=dtype, device=dev),
                                  torch.arange(W, dtype=dtype, device=dev), indexing="ij")
    if boxes is None:
        in_box = torch.ones(B, H, W, dtype=torch.bool, device=dev)
    else:
        bx = boxes.to(device=dev, dtype=dtype)[:, :, None, None]
        in_box = (u_img >= bx[:, 0]) & (u_img <= bx[:, 2]) & (v_img >= bx[:, 1]) & (v_img <= bx[:, 3])
        centre = ((u_img - 0.5 * (bx[:, 0] + bx[:, 2])).abs() <= 0.25 * (bx[:, 2] - bx[:, 0])) & \
                 ((v_img - 0.5 * (bx[:, 1] + bx[:, 3])).abs() <= 0.25 * (bx[:, 3] - bx[:, 1]))
        in_box = in_box | ~given[:, None, None]
    moving = _moving(flow, flow_valid, ic) & in_box
    static = ~_enough_motion(moving, ic)
    rect = given[:, None, None]
    s_v = torch.where(rect, in_box & disp_valid, moving)
    return v_img, u_img, centre, moving, static, rect, s_v


def _shoulder_passes(cam: Camera, s_0: Tensor, topf: Tensor, head_col: Tensor, z_s: Tensor, cfg: Config,
                     model: ModelConfig, head: Tensor | None = None
                     ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Step 3-4's two passes: ``w_s``, ``p_x``, ``L_t``, ``p_b``, ``q0`` and the shoulder and vertex ``ok``
    (``head``: the rise of each target's head top, :func:`head_rise`)."""
    B = s_0.shape[0]
    dev, dtype = z_s.device, z_s.dtype
    f = cam.f
    region = s_0.unsqueeze(1)                                            # a full-image window, K = 1
    zero = torch.zeros(B, 1, dtype=torch.long, device=dev)
    head_h = model.head_h + (0.0 if head is None else head)
    # Pass 0: offsets from the model's proportions; pass 1: from the model at pass 0's pose.
    shoulder_off = f * (head_h + model.neck + model.shoulder_dy) / z_s
    d_tc = f * (head_h + model.neck + model.torso_h / 2) / z_s
    vertex_row, centre = topf, head_col
    for _ in range(2):
        w_s, _, p_x, _, ok_s = measure_shoulder(region, zero, zero, (vertex_row + shoulder_off)[:, None],
                                                centre[:, None], cfg)
        half = 0.5 * f * model.head_w / z_s
        band = torch.stack([p_x[:, 0] - half, p_x[:, 0] + half], -1)[:, None]
        L_t, _, ok_v = measure_vertex(region, zero, zero, band, cfg)
        p_b = torch.stack([p_x[:, 0], L_t[:, 0] + d_tc], -1)
        t0 = _camera_to_world(cam, back_project(cam, p_b, z_s + model.r))   # (B, 3)
        q0 = torch.cat([torch.zeros(B, 3, dtype=dtype, device=dev), t0], -1)[:, None]  # (B, 1, 6)
        vtx = vertex_image(cam, q0, model, head)
        sh = shoulder(cam, q0, model)
        shoulder_off = (sh.row - vtx.uv[..., 1])[:, 0]
        d_tc = vtx.d_tc[:, 0]
        vertex_row, centre = L_t[:, 0], p_x[:, 0]
    return w_s, p_x, L_t, p_b, q0, ok_s, ok_v


def first_frame(cam: Camera, flow: Tensor, flow_valid: Tensor, disp: Tensor, disp_valid: Tensor,
                cfg: Config, model: ModelConfig, boxes: Tensor | None, given: Tensor,
                head: Tensor | None = None) -> FirstFrame:
    """Steps 1-4 of the module docstring (regions, ``Z_m``, ``W_s``, ``p_B``, first translation); inputs trusted.

    ``head`` ``(B,)``: the rise of each target's head top over the model's (:func:`head_rise`), or ``None``."""
    B, H, W = disp.shape
    ic, dev, dtype = cfg.init, flow.device, flow.dtype
    f = cam.f
    fb = cam.f * cam.baseline

    # S_v: moving pixels, or a static target's rectangle.
    v_img, u_img, centre, moving, static, rect, s_v = _moving_region(flow, flow_valid, disp_valid, boxes, given, ic)

    # Z_m: with a rectangle, the disparity of its moving pixels and of its central half; S_0.
    with_disp = (s_v & disp_valid).reshape(B, -1)
    source = with_disp if boxes is None else torch.where(rect, s_v & (centre | moving), s_v).reshape(B, -1)
    source = source & with_disp
    z_m = depth_mode(disp.reshape(B, -1), source, ic.init_disp, ic.depth_estimate)
    s_0 = s_v & disp_valid & ((disp - z_m[:, None, None]).abs() < ic.init_disp)
    if boxes is not None:   # the depth layer's part connected to the rectangle's centre
        s_0 = torch.where(rect, connected_to(s_0 & centre, s_0, reach=layer_reach(cfg)), s_0)
    depth_ok = with_disp.any(-1) & (z_m > 0)
    z_s = fb / torch.where(depth_ok, z_m, torch.ones_like(z_m))          # visible-surface depth

    # Vertex row and head column of S_0, within a head width either side of the layer's median column
    # (a stray patch of the layer at the rectangle's edge is not the head).
    axis = median_column(s_0).to(dtype)
    near_axis = (u_img - axis[:, None, None]).abs() <= (f * model.head_w / z_s)[:, None, None]
    top, top_ok = first_row(s_0 & near_axis, cfg.shape.n_top)
    topf = top.to(dtype)
    head_px = f * (model.head_h + (0.0 if head is None else head)) / z_s
    rows = v_img.expand(B, H, W)
    in_head = s_0 & near_axis & (rows >= topf[:, None, None]) & (rows <= (topf + head_px)[:, None, None])
    wh = in_head.to(dtype)
    head_col = (u_img * wh).sum((-2, -1)) / wh.sum((-2, -1)).clamp_min(1)

    w_s, p_x, L_t, p_b, q0, ok_s, ok_v = _shoulder_passes(cam, s_0, topf, head_col, z_s, cfg, model, head)
    ok = depth_ok & top_ok & ok_s[:, 0] & ok_v[:, 0]
    return FirstFrame(static, s_v, z_m, s_0, w_s[:, 0], p_b, z_s, q0, ok, torch.stack([p_x[:, 0], L_t[:, 0]], -1))


def body_scale(cam: Camera, m: FirstFrame, model: ModelConfig, cfg: Config) -> Tensor:
    """``(B,)`` the person's size over the model's: the head-top height of the first frame over ``model.stature``.

    The head top lies on the body's vertical axis: its height is that of the
    vertex ray where it passes nearest (horizontally) to the first translation
    ``q0``'s vertical line. It is clamped to ``[init.stature_min, init.stature_max]``;
    a target whose first frame measured nothing, or whose head top is cut by the
    image's top edge, keeps the model's size (1). With ``init.head_exponent`` ``e`` < 1
    the scale ``s`` solves ``H_t = s (stature - head_h) + s^e head_h`` (the head scales as
    ``s^e``, :func:`head_rise`) by Newton's method; ``e = 1`` gives ``H_t / stature``.

    Example:
        >>> cam = Camera.create(f=100.0, cx=50.0, cy=50.0, baseline=0.1, height=1.0, tilt=0.0)
        >>> q0 = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.0, 4.0]]])
        >>> m = FirstFrame(*(None,) * 7, q0, torch.tensor([True]), torch.tensor([[50.0, 30.0]]))
        >>> round(body_scale(cam, m, Config().model, Config()).item(), 3)   # 1.8 m over 1.7 m
        1.059
    """
    centre = cam.Q_cw[:, :3, 3]                                                     # (B, 3) world
    ray = (cam.Q_cw[:, :3, :3] @ back_project(cam, m.vertex, torch.ones_like(m.vertex[:, 0]))[..., None])[..., 0]
    to_axis = m.q0[:, 0, 3:6] - centre
    flat = torch.tensor([1.0, 0.0, 1.0], dtype=ray.dtype, device=ray.device)
    lam = (to_axis * ray * flat).sum(-1) / (ray * ray * flat).sum(-1).clamp_min(1e-12)
    height = (centre[:, 1] + lam * ray[:, 1]).clamp(cfg.init.stature_min, cfg.init.stature_max)
    seen = m.ok & (m.vertex[:, 1] >= 1) & (lam > 0)
    return torch.where(seen, size_of_stature(height, model, cfg.init.head_exponent), torch.ones_like(height))


def size_of_stature(height: Tensor, model: ModelConfig, exponent: float) -> Tensor:
    """``s`` with ``height = s (model.stature - model.head_h) + s^exponent model.head_h`` (``(B,)``).

    Example:
        >>> from torchtrack.config import ModelConfig
        >>> s = size_of_stature(torch.tensor([1.16, 1.7, 2.0]), ModelConfig(), 0.5)
        >>> [round(v, 4) for v in s.tolist()]
        [0.6609, 1.0, 1.1905]
    """
    body, head = model.stature - model.head_h, model.head_h
    s = height / model.stature
    if exponent == 1.0:
        return s
    # g(s) = body s + head s^e - height is increasing and concave, so from the first step on Newton's
    # iterates approach the root from below, monotonically; 8 steps reach float64 precision.
    for _ in range(8):
        g = body * s + head * s.pow(exponent) - height
        s = s - g / (body + exponent * head * s.pow(exponent - 1.0))
    return s


def stature_of_size(scale: float, model: ModelConfig, exponent: float) -> float:
    """The head-top height (m) of a person ``scale`` times the model's size whose head scales as
    ``scale^exponent``: ``scale (model.stature - model.head_h) + scale^exponent model.head_h``
    (the inverse of :func:`size_of_stature`).

    Example:
        >>> from torchtrack.config import ModelConfig
        >>> round(stature_of_size(0.6609, ModelConfig(), 0.5), 3), round(stature_of_size(0.6609, ModelConfig(), 1.0), 3)
        (1.16, 1.124)
    """
    return scale * (model.stature - model.head_h) + scale ** exponent * model.head_h


def head_rise(scale: Tensor, model: ModelConfig, cfg: Config) -> Tensor | None:
    """``(B,)`` how much higher a person ``scale`` times the model's size has the head's top, in the
    world of :func:`torchtrack.camera.scale_world` (m), when the head scales as ``scale^e``
    (``init.head_exponent``): ``model.head_h (scale^(e - 1) - 1)``. ``None`` where ``e = 1`` or
    without ``init.body_size`` (the model scaled uniformly).

    Example:
        >>> from torchtrack.config import Config
        >>> cfg = Config().replace(**{"init.head_exponent": 0.5})
        >>> [round(v, 4) for v in head_rise(torch.tensor([0.64, 1.0]), cfg.model, cfg).tolist()]   # 0.24 (1 / 0.8 - 1)
        [0.06, 0.0]
    """
    e = cfg.init.head_exponent
    if not cfg.init.body_size or e == 1.0:
        return None
    return model.head_h * (scale.pow(e - 1.0) - 1.0)


def _rays_over_model(cam: Camera, q: Tensor, model: ModelConfig, n: int = _OFFSET_GRID) -> Tensor:
    """Camera rays ``(B, n*n, 3)`` on a regular grid over the union of the model's image boxes at ``q (B, C, 6)``.

    The surface offset needs the mean over the silhouette only, so a fixed grid
    over the box that holds the model is enough (and much cheaper than every pixel).
    """
    full = torch.cat([q, torch.zeros_like(q)], -1)
    box = image_boxes(cam, full, model)                                           # (B, C, 4)
    x0, y0 = box[..., 0].amin(-1), box[..., 1].amin(-1)
    x1, y1 = box[..., 2].amax(-1), box[..., 3].amax(-1)
    s = (torch.arange(n, dtype=q.dtype, device=q.device) + 0.5) / n
    u = x0[:, None] + (x1 - x0)[:, None] * s                                      # (B, n)
    v = y0[:, None] + (y1 - y0)[:, None] * s
    uv = torch.stack(torch.broadcast_tensors(u[:, None, :], v[:, :, None]), -1).reshape(q.shape[0], -1, 2)
    return back_project(cam, uv, torch.ones(uv.shape[:-1], dtype=q.dtype, device=q.device))
