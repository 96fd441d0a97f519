"""NumPy golden of docs/method.md section 5: SAD disparity and flow with (16)-(18), one image at a time.

Deliberately plain: loops over pixels and displacements, each window sum and
filter written out, float64. It defines what ``torchtrack.matching`` computes:

- derivatives: normalised Sobel (kernel / 8), border replicated;
- ``s_x, s_y``: mean of ``f_x^2``, ``f_y^2`` over the W x W window;
- Shi-Tomasi: structure tensor blurred by a 7x7 Gaussian (sigma 1, weights
  summing to 1, border reflected without repeating the edge), smaller
  eigenvalue; the corner strength is its maximum over the W x W window;
- disparity SAD on the images, or with ``prefilter_cap > 0`` on the raw
  Sobel x derivative (kernel not divided by 8) clipped to [-cap, cap] plus cap;
- a pixel whose window leaves the image is invalid; a displacement whose
  window leaves the image is not a candidate;
- the first smallest SAD wins, visiting d = 0..d_max, or (v, u) row-major from -R;
- uniqueness: invalid if a candidate more than one step away (|d' - d| > 1, or
  max(|u' - u|, |v' - v|) > 1) costs <= best * (1 + uniqueness);
- sub-pixel: parabola through the costs at -1, 0, +1 (offset 0 when a
  neighbour is not a candidate); for the disparity with
  ``disparity_subpixel = "equiangular"``, the two lines of opposite slopes
  through them, the steeper side's slope: (lo - hi) / (2 (max(lo, hi) - mid));
- invalid pixels: value 0, variance inf.
"""
from __future__ import annotations

import math

import numpy as np

SOBEL_X = np.array([[-1, 0, 1], [-2, 0, 2], [-1, 0, 1]], dtype=np.float64) / 8.0
SOBEL_Y = SOBEL_X.T


def search_range(p, width):
    if not p["scale_with_width"]:
        return p["d_max"], p["flow_radius"]
    s = width / p["reference_width"]
    return int(math.floor(p["d_max"] * s + 0.5)), int(math.floor(p["flow_radius"] * s + 0.5))


def derivatives(img):
    h, w = img.shape
    fx = np.zeros((h, w))
    fy = np.zeros((h, w))
    for y in range(h):
        for x in range(w):
            for i in range(3):
                for j in range(3):
                    yy = min(max(y + i - 1, 0), h - 1)
                    xx = min(max(x + j - 1, 0), w - 1)
                    fx[y, x] += SOBEL_X[i, j] * img[yy, xx]
                    fy[y, x] += SOBEL_Y[i, j] * img[yy, xx]
    return fx, fy


def prefilter(img, cap):
    """Raw Sobel x (replicated border) clipped to [-cap, cap], plus cap."""
    fx, _ = derivatives(img)
    return np.clip(fx * 8.0, -cap, cap) + cap


def window_mean(a, y, x, r):
    return a[y - r:y + r + 1, x - r:x + r + 1].sum() / (2 * r + 1) ** 2


def reflect(i, n):
    if n == 1:
        return 0
    while i < 0 or i >= n:
        i = -i if i < 0 else 2 * (n - 1) - i
    return i


def shi_tomasi(img):
    fx, fy = derivatives(img)
    h, w = img.shape
    t = np.arange(7) - 3
    g = np.exp(-t * t / 2.0)
    g /= g.sum()
    out = np.zeros((h, w))
    for y in range(h):
        for x in range(w):
            a = b = c = 0.0
            for i in range(7):
                for j in range(7):
                    yy, xx = reflect(y + i - 3, h), reflect(x + j - 3, w)
                    wgt = g[i] * g[j]
                    a += wgt * fx[yy, xx] ** 2
                    b += wgt * fx[yy, xx] * fy[yy, xx]
                    c += wgt * fy[yy, xx] ** 2
            out[y, x] = 0.5 * (a + c - math.sqrt((a - c) ** 2 + 4 * b * b))
    return out


def parabola(lo, mid, hi):
    if lo is None or hi is None:
        return 0.0
    den = lo - 2 * mid + hi
    return (lo - hi) / (2 * den) if den > 0 else 0.0


def equiangular(lo, mid, hi):
    if lo is None or hi is None:
        return 0.0
    den = max(lo, hi) - mid
    return (lo - hi) / (2 * den) if den > 0 else 0.0


def inside_box(roi, y, x):
    if roi is None:
        return True
    x0, y0, x1, y1 = roi
    return x0 <= x < x1 and y0 <= y < y1


def disparity(left, right, p, roi=None):
    """One image pair ``(H, W)``; ``p`` a dict of the matching config. Returns disp, valid, var."""
    h, w = left.shape
    r = p["sad_window"] // 2
    d_max, _ = search_range(p, w)
    fx, _ = derivatives(left)
    if p["prefilter_cap"] > 0:
        left, right = prefilter(left, p["prefilter_cap"]), prefilter(right, p["prefilter_cap"])
    disp = np.zeros((h, w))
    valid = np.zeros((h, w), dtype=bool)
    var = np.full((h, w), np.inf)
    for y in range(r, h - r):
        for x in range(r, w - r):
            if not inside_box(roi, y, x):
                continue
            costs = {}
            for d in range(d_max + 1):
                if x - d - r < 0:
                    continue
                win_l = left[y - r:y + r + 1, x - r:x + r + 1]
                win_r = right[y - r:y + r + 1, x - d - r:x - d + r + 1]
                costs[d] = np.abs(win_l - win_r).sum()
            best_d, best = None, np.inf
            for d, c in costs.items():
                if c < best:
                    best_d, best = d, c
            ok = best <= p["c_sad"] * (2 * r + 1) ** 2
            if p["uniqueness"] >= 0:
                for d, c in costs.items():
                    if abs(d - best_d) > 1 and c <= best * (1 + p["uniqueness"]):
                        ok = False
            s_x = window_mean(fx ** 2, y, x, r)
            ok = ok and s_x >= p["c_d"]  # (17)
            if not ok:
                continue
            d = float(best_d)
            if p["subpixel"]:
                fit = equiangular if p.get("disparity_subpixel", "parabola") == "equiangular" else parabola
                d += fit(costs.get(best_d - 1), best, costs.get(best_d + 1))
            disp[y, x] = d
            valid[y, x] = True
            var[y, x] = max(p["k_d"] / s_x, p["var_min"])  # (18)
    return disp, valid, var


def optical_flow(prev, cur, p, roi=None):
    """Flow from ``prev`` to ``cur`` on ``cur``'s grid. Returns flow (H, W, 2), valid, var (H, W, 2)."""
    h, w = cur.shape
    r = p["sad_window"] // 2
    _, radius = search_range(p, w)
    fx, fy = derivatives(cur)
    corner = shi_tomasi(cur)
    flow = np.zeros((h, w, 2))
    valid = np.zeros((h, w), dtype=bool)
    var = np.full((h, w, 2), np.inf)
    for y in range(r, h - r):
        for x in range(r, w - r):
            if not inside_box(roi, y, x):
                continue
            costs = {}
            for v in range(-radius, radius + 1):
                for u in range(-radius, radius + 1):
                    yy, xx = y - v, x - u
                    if yy - r < 0 or yy + r > h - 1 or xx - r < 0 or xx + r > w - 1:
                        continue
                    win_c = cur[y - r:y + r + 1, x - r:x + r + 1]
                    win_p = prev[yy - r:yy + r + 1, xx - r:xx + r + 1]
                    costs[(u, v)] = np.abs(win_c - win_p).sum()
            best_uv, best = None, np.inf
            for uv, c in costs.items():  # inserted in row-major (v, u) order
                if c < best:
                    best_uv, best = uv, c
            ok = best <= p["c_sad"] * (2 * r + 1) ** 2
            if p["uniqueness"] >= 0:
                for (u, v), c in costs.items():
                    far = max(abs(u - best_uv[0]), abs(v - best_uv[1])) > 1
                    if far and c <= best * (1 + p["uniqueness"]):
                        ok = False
            s_x = window_mean(fx ** 2, y, x, r)
            s_y = window_mean(fy ** 2, y, x, r)
            ok = ok and min(s_x, s_y) >= p["c_v"]  # (16)
            ok = ok and corner[y - r:y + r + 1, x - r:x + r + 1].max() >= p["c_corner"]
            if not ok:
                continue
            u, v = best_uv
            fu, fv = float(u), float(v)
            if p["subpixel"]:
                fu += parabola(costs.get((u - 1, v)), best, costs.get((u + 1, v)))
                fv += parabola(costs.get((u, v - 1)), best, costs.get((u, v + 1)))
            flow[y, x] = (fu, fv)
            valid[y, x] = True
            var[y, x] = (max(p["k_v"] / s_x, p["var_min"]), max(p["k_v"] / s_y, p["var_min"]))  # (18)
    return flow, valid, var
