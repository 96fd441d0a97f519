"""The floor plane from stereo disparity: the camera's height above the floor, its tilt and roll.

A plane ``g . X = h`` of the left camera's frame (``g`` the unit "down" vector, the
floor ``h`` metres below the camera centre) has the disparity

    ``d(u, v) = (b / h) (g_x (u - c_x) + g_y (v - c_y) + g_z f)``,

affine in the pixel, so the floor is a plane ``d = alpha x + beta y + gamma`` of
``(x, y, d) = (u - c_x, v - c_y, d)`` space, where the disparity's noise is about
the same everywhere (docs/method.md section 17). From a fit,
``g ~ (alpha, beta, gamma / f)``, ``h = b / |(alpha, beta, gamma / f)|``, the tilt
(positive looking down) is ``asin(g_z)`` and the roll about the optical axis
``atan2(g_x, g_y)`` (positive: image right turned down, :func:`torchtrack.camera.roll_about_optical_axis`).

:func:`fit_floor` fits one disparity map (typically the per-pixel median of the
first frames, :func:`median_disparity`): RANSAC over the valid pixels of the
lower image part, a pixel an inlier when its disparity is within ``inlier_px``
of the plane *and* the column above it follows the plane (a wall, a person or
the side of a box has ``d`` nearly constant up a column where the floor's falls
by ``beta`` per row: :func:`_not_vertical`), the plane near-horizontal and below
the camera; then Tukey-weighted least squares on the inliers. The spread of
the fit is measured by a jackknife over blocks of the image.
:func:`estimate_floor` runs the matcher (:func:`torchtrack.matching.disparity`)
on frames, takes their median, fits, and refines the plane on the images
(:func:`_refine`). Where no floor is seen it raises :class:`FloorNotFound` with
the reason; it never invents one.

Example:
    >>> import torch
    >>> H, W, f, cx, cy, b = 120, 160, 150.0, 80.0, 60.0, 0.12
    >>> v, u = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    >>> g = torch.tensor([0.0, 0.99619, 0.08716], dtype=torch.float64)   # tilt 5 deg, no roll
    >>> d = (b / 1.3) * (g[0] * (u - cx) + g[1] * (v - cy) + g[2] * f)
    >>> est = fit_floor(d, d > 0.5, f, cx, cy, b)
    >>> round(est.height, 3), round(math.degrees(est.tilt), 2), abs(round(math.degrees(est.roll), 2))
    (1.3, 5.0, 0.0)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor

from torchtrack.config import Config
from torchtrack.matching import disparity

__all__ = ["FloorSettings", "FloorEstimate", "FloorNotFound", "fit_floor", "median_disparity", "estimate_floor"]


@dataclass(frozen=True)
class FloorSettings:
    """Constants of the floor estimate (docs/method.md section 17).

    Attributes:
        frames: how many first frames are matched; their per-pixel median is fitted.
        lower_part: the fit uses the rows below this share of the image height.
        column_drop_px: the column test's scale: how much the floor's disparity changes over
            the window above a pixel (:func:`_not_vertical`).
        column_rows: the window is at most this share of the image height (a floor seen over
            few rows, far away, would have none of its pixels pass otherwise).
        inlier_px: largest disparity residual of an inlier, px.
        iterations: RANSAC draws (a fixed seed: the estimate is deterministic).
        candidates: how many of the draws that fit most pixels are scored with the column test.
        min_inliers: fewest inlier pixels, as a share of the image's pixels.
        max_tilt_deg, max_roll_deg: a plane whose normal is tilted more than this from
            the image's down direction is not a floor.
        max_height: metres; a plane further below the camera is not taken for the floor.
        blocks: the jackknife's blocks, ``blocks x blocks`` over the image.
        max_height_sd, max_angle_sd_deg: a fit whose standard errors exceed these (m, deg) is
            refused (too uncertain to be the floor).
        refinements: passes of the refinement on the images (:func:`estimate_floor`).
        refine_offset_px: the disparity the refinement leaves the floor with.
    """

    frames: int = 10
    lower_part: float = 0.5
    column_drop_px: float = 3.0
    column_rows: float = 0.125
    inlier_px: float = 0.5
    iterations: int = 400
    candidates: int = 30
    min_inliers: float = 0.02
    max_tilt_deg: float = 60.0
    max_roll_deg: float = 30.0
    max_height: float = 10.0
    blocks: int = 4
    max_height_sd: float = 0.02
    max_angle_sd_deg: float = 0.5
    refinements: int = 2
    refine_offset_px: float = 2.0


class FloorEstimate(NamedTuple):
    """The floor seen by the left camera.

    Attributes:
        height: metres from the camera centre down to the floor.
        tilt, roll: radians (tilt positive looking down; roll about the optical axis).
        height_sd, tilt_sd, roll_sd: their standard errors (block jackknife), m and rad.
        down: ``(3,)`` float64 unit vector, the floor's downward normal in the camera frame.
        plane: ``(3,)`` float64 ``(alpha, beta, gamma)`` of ``d = alpha (u - cx) + beta (v - cy) + gamma``.
        inliers: pixels of the fit; share: their share of the valid pixels of the lower part.
        residual_px: robust standard deviation of the inliers' disparity residuals.
        frames: how many frames were matched.
    """

    height: float
    tilt: float
    roll: float
    height_sd: float
    tilt_sd: float
    roll_sd: float
    down: Tensor
    plane: Tensor
    inliers: int
    share: float
    residual_px: float
    frames: int

    def describe(self) -> str:
        """``camera height 1.203 +- 0.004 m, tilt 4.02 +- 0.05 deg, roll 0.01 +- 0.03 deg``."""
        return (f"camera height {self.height:.3f} +- {self.height_sd:.3f} m, "
                f"tilt {math.degrees(self.tilt):.2f} +- {math.degrees(self.tilt_sd):.2f} deg, "
                f"roll {math.degrees(self.roll):.2f} +- {math.degrees(self.roll_sd):.2f} deg")


class FloorNotFound(ValueError):
    """No floor plane in view; the message says why."""


def median_disparity(disp: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
    """Per-pixel median of ``(N, H, W)`` disparities over the frames where they are valid.

    A pixel is valid when it is valid in at least half of the frames and those
    disparities agree (their median absolute deviation is under 0.5 px): what moves
    across the frames (people) drops out. Returns ``(median (H, W) float64, valid (H, W))``.
    """
    n = disp.shape[0]
    d = torch.where(valid, disp.double(), torch.full_like(disp, float("nan"), dtype=torch.float64))
    med = torch.nanmedian(d, 0).values
    spread = torch.nanmedian((d - med).abs(), 0).values
    ok = (valid.sum(0) * 2 >= n) & (spread < 0.5)
    return torch.where(ok, med, torch.zeros_like(med)), ok


class _Columns:
    """Running sums down the columns of a disparity map, over 3 columns: the sums of ``w``, ``w d``
    and ``w v`` (``w`` the validity) over any run of rows above a pixel, for any plane, cheaply."""

    def __init__(self, d: Tensor, valid: Tensor):
        w = valid.to(d.dtype)
        v = torch.arange(d.shape[0], dtype=d.dtype, device=d.device)[:, None].expand_as(d)
        maps = torch.stack([w, w * torch.where(valid, d, torch.zeros_like(d)), w * v])        # (3, H, W)
        maps = F.pad(maps, (1, 1))
        maps = maps[..., :-2] + maps[..., 1:-1] + maps[..., 2:]                               # 3 columns
        self.sums = F.pad(maps.cumsum(1), (0, 0, 1, 0))                                       # (3, H + 1, W)

    def above(self, v: Tensor, u: Tensor, rows: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """``(n, sum d, sum v)`` over the valid pixels of rows ``v - rows .. v - 1`` (clipped to the
        image) in columns ``u - 1 .. u + 1``; ``v, u`` long, ``rows`` long, broadcast."""
        lo = (v - rows).clamp_min(0)
        v, u = torch.broadcast_tensors(v, u, lo)[:2]
        s = self.sums[:, v, u] - self.sums[:, lo, u]
        return s[0], s[1], s[2]


def _not_vertical(cols: _Columns, v: Tensor, u: Tensor, planes: Tensor, cx: float, cy: float,
                  height: int, s: "FloorSettings", both_sides: bool = False) -> Tensor:
    """Whether the column above each pixel ``(v, u)`` follows the plane (no vertical surface on it).

    On the floor the disparity grows down a column by ``beta`` per row; on a wall, a person or
    the side of a box it stays nearly the same, so where such a surface meets the floor its
    lowest pixels fit the plane too. Above such a pixel the surface is nearer than the floor
    would be: over the ``rows`` rows in which the plane's disparity falls by
    ``s.column_drop_px`` (at most ``s.column_rows`` of the image height), the mean disparity
    of the ``rows x 3`` window just above a pixel on a vertical surface exceeds the plane's
    there by half of that fall, on the floor it matches it. A pixel fails when the excess is
    more than a quarter of the fall (a window with fewer than ``max(3, rows / 2)`` valid pixels
    passes). The pixel's own disparity takes no part, and only the side of the vertical
    surfaces is tested, so the floor's own errors are not truncated on both sides; with
    ``both_sides`` (RANSAC's scoring) a window further than the plane fails too, so that a
    plane as steep as a wall, through its foot, does not pass on the wall.

    ``v, u (N,)`` long pixels, ``planes (..., 3)``: returns ``(..., N)`` bool.
    """
    beta = planes[..., 1:2]
    cap = max(int(s.column_rows * height), 3)
    rows = torch.ceil(s.column_drop_px / beta.clamp_min(1e-6)).clamp(3, cap).long()          # (..., 1)
    n, sum_d, sum_v = cols.above(v, u, rows)
    plane_sum = (planes[..., 0:1] * (u - cx) + planes[..., 2:3] - planes[..., 1:2] * cy) * n + beta * sum_v
    excess = (sum_d - plane_sum) / n.clamp_min(1)
    asked = n >= torch.clamp(rows / 2, min=3)
    margin = 0.25 * beta * rows
    return ~asked | ((excess.abs() if both_sides else excess) <= margin)


def _pose(plane: Tensor, f: float, baseline: float) -> tuple[float, float, float, Tensor]:
    """``(height, tilt, roll, down)`` of a disparity plane ``(alpha, beta, gamma)``."""
    g = torch.stack([plane[0], plane[1], plane[2] / f])
    norm = torch.linalg.norm(g)
    down = g / norm
    return (baseline / float(norm), math.asin(max(-1.0, min(1.0, float(down[2])))),
            math.atan2(float(down[0]), float(down[1])) + 0.0, down)   # + 0.0: no "-0.0"


def _plausible(plane: Tensor, f: float, baseline: float, s: FloorSettings) -> str | None:
    """Why ``plane`` is no floor below the camera, or ``None``."""
    if not bool(torch.isfinite(plane).all()) or float(plane[1]) <= 0:
        return "the plane is not below the camera (its disparity does not grow down the image)"
    height, tilt, roll, _ = _pose(plane, f, baseline)
    if abs(math.degrees(tilt)) > s.max_tilt_deg or abs(math.degrees(roll)) > s.max_roll_deg:
        return (f"the dominant plane is not near-horizontal (a tilt of {math.degrees(tilt):.0f} deg and a roll "
                f"of {math.degrees(roll):.0f} deg would put it there; limits {s.max_tilt_deg:g} and "
                f"{s.max_roll_deg:g} deg)")
    if height > s.max_height:
        return f"the plane lies {height:.1f} m below the camera (more than {s.max_height:g} m)"
    return None


def _residuals(plane: Tensor, pts: Tensor) -> Tensor:
    """``alpha x + beta y + gamma - d`` of points ``pts (..., 3)`` (last dim ``x, y, d``); ``plane (3, ...)``."""
    return pts[..., 0] * plane[0] + pts[..., 1] * plane[1] + plane[2] - pts[..., 2]


def _inliers(planes: Tensor, pts: Tensor, pix: tuple[Tensor, Tensor], cols: _Columns, cx: float, cy: float,
             height: int, s: FloorSettings, both_sides: bool = False) -> Tensor:
    """``(..., N)``: which points ``pts`` (at pixels ``pix = (v, u)``) are within ``inlier_px`` of
    ``planes (..., 3)`` and have a column that follows it (:func:`_not_vertical`)."""
    res = _residuals(planes.unsqueeze(-2).movedim(-1, 0), pts)
    return (res.abs() < s.inlier_px) & _not_vertical(cols, pix[0], pix[1], planes, cx, cy, height, s, both_sides)


def _ransac(pts: Tensor, pix: tuple[Tensor, Tensor], cols: _Columns, f: float, cx: float, cy: float,
            baseline: float, height: int, s: FloorSettings) -> Tensor | None:
    """The plausible plane with the most inliers (:func:`_inliers`, counted on a fixed sample of at
    most 5000 of the pixels) among ``s.iterations`` planes through three pixels."""
    gen = torch.Generator().manual_seed(0)
    n = pts.shape[0]
    idx = torch.randint(0, n, (s.iterations, 3), generator=gen).to(pts.device)
    pick = torch.randint(0, n, (min(n, 5000),), generator=gen).to(pts.device)
    tri = pts[idx]                                                         # (I, 3, 3)
    a = torch.cat([tri[..., :2], torch.ones_like(tri[..., :1])], -1)
    good = torch.linalg.det(a).abs() > 1e-6
    eye = torch.eye(3, dtype=a.dtype, device=a.device)
    planes = torch.linalg.solve(torch.where(good[:, None, None], a, eye.expand_as(a)), tri[..., 2])
    good &= planes[:, 1] > 0
    counts = torch.zeros(len(planes), dtype=torch.long, device=pts.device)
    for i in range(0, len(planes), 50):    # 50 planes x 5000 pixels at a time
        block = planes[i:i + 50]
        counts[i:i + 50] = _inliers(block, pts[pick], (pix[0][pick], pix[1][pick]), cols, cx, cy, height, s,
                                    both_sides=True).sum(-1)
    counts = torch.where(good, counts, torch.zeros_like(counts))
    for k in torch.argsort(counts, descending=True, stable=True).tolist():
        if int(counts[k]) == 0:
            break
        if _plausible(planes[k], f, baseline, s) is None:
            return planes[k]
    return None


def _tukey_fit(pts: Tensor, plane: Tensor, rounds: int = 8) -> tuple[Tensor, float]:
    """Tukey-biweight least squares of ``d = alpha x + beta y + gamma`` from ``plane``; ``(plane, sigma)``."""
    a = torch.cat([pts[:, :2], torch.ones_like(pts[:, :1])], -1)
    z = pts[:, 2]
    sigma = 0.0
    for _ in range(rounds):
        res = a @ plane - z
        sigma = float(1.4826 * res.abs().median()) + 1e-9
        t = res / (4.685 * sigma)
        w = torch.where(t.abs() < 1, (1 - t * t) ** 2, torch.zeros_like(t))
        sw = w.sqrt()
        plane = torch.linalg.lstsq(a * sw[:, None], z * sw).solution
    return plane, sigma


def _jackknife(pts: Tensor, block: Tensor, plane: Tensor, f: float, baseline: float) -> tuple[float, float, float]:
    """Standard errors of height, tilt and roll: the fit again without each block of the image.

    ``pts`` are ``(x, y, residual disparity)`` about ``plane``; each fit is a correction of it.
    """
    est = []
    zero = torch.zeros(3, dtype=pts.dtype, device=pts.device)
    for k in torch.unique(block).tolist():
        keep = block != k
        if int(keep.sum()) < 10:
            continue
        p, _ = _tukey_fit(pts[keep], zero, rounds=3)
        h, t, r, _ = _pose(plane + p, f, baseline)
        est.append((h, t, r))
    if len(est) < 3:
        return math.inf, math.inf, math.inf
    e = torch.tensor(est, dtype=torch.float64)
    m = len(est)
    sd = ((m - 1) / m * ((e - e.mean(0)) ** 2).sum(0)).sqrt()
    return float(sd[0]), float(sd[1]), float(sd[2])


def _measure(plane: Tensor, pts: Tensor, f: float, cx: float, cy: float, baseline: float, size: tuple[int, int],
             counts: tuple[int, int], sigma: float, frames: int, s: FloorSettings) -> FloorEstimate:
    """The estimate of a fitted ``plane`` from its inliers ``pts`` (residual disparities about
    ``plane``), checked: enough inliers, a plausible floor, a small enough spread."""
    count, n_use = counts
    H, W = size
    need = max(int(s.min_inliers * H * W), 50)
    if count < need:
        raise FloorNotFound(f"the best plane has {count} inlier pixels, fewer than the {need} needed "
                            f"({100 * s.min_inliers:g} % of the image)")
    why = _plausible(plane, f, baseline, s)
    if why:
        raise FloorNotFound(why)
    height, tilt, roll, down = _pose(plane, f, baseline)
    bu = (pts[:, 0] + cx).mul(s.blocks / W).floor().clamp(0, s.blocks - 1)
    bv = (pts[:, 1] + cy).mul(s.blocks / H).floor().clamp(0, s.blocks - 1)
    sd = _jackknife(pts, (bv * s.blocks + bu).long(), plane, f, baseline)
    est = FloorEstimate(height, tilt, roll, *sd, down, plane, count, count / max(n_use, 1), sigma, frames)
    if est.height_sd > s.max_height_sd or math.degrees(max(est.tilt_sd, est.roll_sd)) > s.max_angle_sd_deg:
        raise FloorNotFound(f"the plane found is too uncertain to be the floor ({est.describe()}; at most "
                            f"+- {s.max_height_sd:g} m and +- {s.max_angle_sd_deg:g} deg are taken)")
    return est


def _coarse(d: Tensor, valid: Tensor, f: float, cx: float, cy: float, baseline: float,
            s: FloorSettings) -> tuple[Tensor, Tensor, tuple[int, int], float]:
    """RANSAC and Tukey fit on a disparity map: ``(plane, inlier points, (inliers, pixels used), sigma)``."""
    H, W = d.shape
    use = valid.clone()
    use[: int(math.ceil(s.lower_part * H))] = False
    need = max(int(s.min_inliers * H * W), 50)
    n_use = int(use.sum())
    if n_use < need:
        raise FloorNotFound(f"only {n_use} pixels of the lower {100 * (1 - s.lower_part):.0f} % of the image have "
                            f"a disparity (at least {need} are needed)")
    pix = torch.nonzero(use, as_tuple=True)
    pts = torch.stack([pix[1].to(d.dtype) - cx, pix[0].to(d.dtype) - cy, d[pix]], -1)
    cols = _Columns(d, valid)
    plane = _ransac(pts, pix, cols, f, cx, cy, baseline, H, s)
    if plane is None:
        raise FloorNotFound("no plane below the camera fits the disparities of the lower image part")
    sigma = 0.0
    for _ in range(3):
        inl = _inliers(plane, pts, pix, cols, cx, cy, H, s)
        if int(inl.sum()) < need:
            break
        plane, sigma = _tukey_fit(pts[inl], plane)
    inl = _inliers(plane, pts, pix, cols, cx, cy, H, s)
    residual = pts[inl].clone()
    residual[:, 2] = -_residuals(plane, residual)
    return plane, residual, (int(inl.sum()), n_use), sigma


def fit_floor(disp: Tensor, valid: Tensor, f: float, cx: float, cy: float, baseline: float,
              settings: FloorSettings = FloorSettings(), frames: int = 1) -> FloorEstimate:
    """The floor plane of one ``(H, W)`` disparity map (module docstring), without the refinement
    on the images that :func:`estimate_floor` adds.

    Args:
        disp, valid: ``(H, W)`` disparity (px) and where it is known.
        f, cx, cy, baseline: the rectified left camera (px, m).
        settings: :class:`FloorSettings`.
        frames: how many frames ``disp`` was made of (recorded in the result).

    Raises:
        FloorNotFound: too few valid pixels or inliers, a dominant plane that is not a floor
            below the camera, or a fit too uncertain (the message says which).
    """
    d = disp.double()
    plane, pts, counts, sigma = _coarse(d, valid, f, cx, cy, baseline, settings)
    return _measure(plane, pts, f, cx, cy, baseline, tuple(d.shape), counts, sigma, frames, settings)


def _disparities(left: Tensor, right: Tensor, cfg: Config, chunk: int = 4) -> tuple[Tensor, Tensor]:
    """``(disp, valid)`` of ``(N, H, W)`` pairs, matched ``chunk`` frames at a time (bounds memory)."""
    parts = [disparity(left[i:i + chunk], right[i:i + chunk], cfg) for i in range(0, left.shape[0], chunk)]
    return torch.cat([p.disp for p in parts]), torch.cat([p.disp_valid for p in parts])


def _warp_right(right: Tensor, shift: Tensor) -> tuple[Tensor, Tensor]:
    """``right (N, H, W)`` resampled at ``u - shift (H, W)`` along its rows (bilinear); and where
    that lies inside the image."""
    N, H, W = right.shape
    v, u = torch.meshgrid(torch.arange(H, dtype=shift.dtype, device=shift.device),
                          torch.arange(W, dtype=shift.dtype, device=shift.device), indexing="ij")
    x = u - shift
    grid = torch.stack([x / (W - 1) * 2 - 1, v / (H - 1) * 2 - 1], -1).to(right.dtype)
    out = F.grid_sample(right[:, None], grid[None].expand(N, H, W, 2), mode="bilinear",
                        padding_mode="border", align_corners=True)[:, 0]
    return out, (x >= 0) & (x <= W - 1)


def _refine(left: Tensor, right: Tensor, plane: Tensor, cfg: Config, cx: float, cy: float,
            s: FloorSettings) -> tuple[Tensor, Tensor, tuple[int, int], float]:
    """One refinement of ``plane`` on the images (docs/method.md section 17).

    The right images are resampled so that the floor of ``plane`` has the same small
    disparity ``s.refine_offset_px`` everywhere (a fronto-parallel surface for the SAD
    windows, and sub-pixel offsets near an integer, where the fit has no pixel-locking
    bias); the matcher's residual disparities there, with the column test, give a correction
    of the plane by a Tukey fit. Returns ``(plane, inlier residuals, (inliers, pixels used), sigma)``.
    """
    N, H, W = left.shape
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float64, device=left.device),
                          torch.arange(W, dtype=torch.float64, device=left.device), indexing="ij")
    at = plane[0] * (u - cx) + plane[1] * (v - cy) + plane[2]
    warped, inside = _warp_right(right, at - s.refine_offset_px)
    near = cfg.replace(**{"matching.scale_with_width": False,
                          "matching.d_max": int(math.ceil(2 * s.refine_offset_px)) + 2})
    med, ok = median_disparity(*_disparities(left, warped, near))
    resid = med - s.refine_offset_px
    ok &= inside & (at > s.refine_offset_px)
    use = ok & (v >= s.lower_part * H)
    full = torch.where(ok, at + resid, torch.zeros_like(at))
    pix = torch.nonzero(use, as_tuple=True)
    keep = (resid[pix].abs() < s.inlier_px) & _not_vertical(_Columns(full, ok), pix[0], pix[1], plane, cx, cy, H, s)
    pts = torch.stack([u[pix] - cx, v[pix] - cy, resid[pix]], -1)[keep]
    if pts.shape[0] < 10:
        return plane, pts, (pts.shape[0], int(use.sum())), 0.0
    step, sigma = _tukey_fit(pts, torch.zeros(3, dtype=torch.float64, device=left.device))
    pts[:, 2] -= pts[:, 0] * step[0] + pts[:, 1] * step[1] + step[2]
    return plane + step, pts, (pts.shape[0], int(use.sum())), sigma


def estimate_floor(left: Tensor, right: Tensor, f: float, cx: float, cy: float, baseline: float,
                   cfg: Config, settings: FloorSettings = FloorSettings()) -> FloorEstimate:
    """The floor from ``(N, H, W)`` rectified frames (grey levels 0..255).

    The matcher's disparities (``cfg.matching``) of the frames, their per-pixel median
    (:func:`median_disparity`) and a RANSAC fit (:func:`fit_floor`) give a first plane;
    ``settings.refinements`` passes of :func:`_refine` on the images correct it.

    Raises:
        FloorNotFound: see :func:`fit_floor`.
    """
    s = settings
    left, right = left.float(), right.float()
    med, ok = median_disparity(*_disparities(left, right, cfg))
    plane, pts, counts, sigma = _coarse(med, ok, f, cx, cy, baseline, s)
    for _ in range(s.refinements):
        if _plausible(plane, f, baseline, s) is not None:
            break
        plane, pts, counts, sigma = _refine(left, right, plane, cfg, cx, cy, s)
    return _measure(plane, pts, f, cx, cy, baseline, tuple(left.shape[1:]), counts, sigma, left.shape[0], s)
