"""NumPy golden of docs/method.md section 9 (shape observations), one hypothesis at a time.

Deliberately plain: loops over rows and columns, the method's text written out.
Coordinates: ``region[v, u]`` in window coords, the window's top-left pixel at
``(x0, y0)`` of the image.
"""
from __future__ import annotations

import math

import numpy as np


def bridge_gaps(row, gap):
    """A False pixel is filled when True pixels lie left and right of it at most ``gap + 1`` apart."""
    W = len(row)
    out = list(bool(v) for v in row)
    for c in range(W):
        if row[c]:
            continue
        left = None
        for a in range(c - 1, -1, -1):
            if row[a]:
                left = a
                break
        right = None
        for b in range(c + 1, W):
            if row[b]:
                right = b
                break
        if left is not None and right is not None and right - left - 1 <= gap:
            out[c] = True
    return out


def nearest_run(row, centre, gap):
    """(x_left, x_right) of the bridged run holding the region pixel nearest to ``centre``, or None."""
    filled = bridge_gaps(row, gap)
    best, best_d = None, math.inf
    for c in range(len(row)):
        if row[c] and abs(c - centre) < best_d:
            best, best_d = c, abs(c - centre)
    if best is None:
        return None
    xl = best
    while xl - 1 >= 0 and filled[xl - 1]:
        xl -= 1
    xr = best
    while xr + 1 < len(row) and filled[xr + 1]:
        xr += 1
    return xl, xr


def mean_var(values, floor):
    """Mean and variance of the mean: sum (v - mean)^2 / (N (N - 1)), floored."""
    N = len(values)
    mean = sum(values) / N
    var = sum((v - mean) ** 2 for v in values) / (N * (N - 1))
    return mean, max(var, floor)


def observe_shape(region, x0, y0, shoulder_row, shoulder_centre, shoulder_width_pred, head_band, d_tc,
                  silhouette, disp_obs, disp_valid, disp_pred, disp_var_pred,
                  n_rows=5, gap=2, var_floor=0.25, n_top=3, occl_ratio=0.5, occl_front_ratio=0.3,
                  occl_sigma=3.0, merge_ratio=1.3, observed=None, occl_basis="all", with_front=False,
                  likely=None):
    """Returns ``(y (3,), var (3,), reason)``; ``y`` zeros and ``var`` the floor when the region failed.

    ``occl_basis = "observed"`` (with ``observed``, pixels with every cue valid): the share in
    the region is over the observed silhouette pixels, the share in front over those with a
    valid disparity. ``occl_basis = "likely"`` (with ``likely``, pixels whose observation agrees
    with the target): as ``observed``, the seen share counting ``likely`` instead of the region.
    ``with_front``: also return the front mask and the front share.
    """
    Hc, Wc = region.shape
    # Occlusion.
    n_sil = n_seen = n_front = n_base = n_dvalid = 0
    front = np.zeros((Hc, Wc), dtype=bool)
    by_observed = occl_basis in ("observed", "likely") and observed is not None
    hit = likely if occl_basis == "likely" and likely is not None and by_observed else region
    for v in range(Hc):
        for u in range(Wc):
            front[v, u] = disp_valid[v, u] and disp_obs[v, u] > disp_pred[v, u] + occl_sigma * math.sqrt(
                max(disp_var_pred[v, u], 0.0))
            if silhouette[v, u]:
                n_sil += 1
                n_front += front[v, u]
                n_dvalid += bool(disp_valid[v, u])
                if not by_observed or observed[v, u]:
                    n_base += 1
                    if hit[v, u]:
                        n_seen += 1
    if by_observed:
        seen_share, front_share = n_seen / max(n_base, 1), n_front / max(n_dvalid, 1)
    else:
        seen_share, front_share = n_seen / max(n_sil, 1), n_front / max(n_sil, 1)
    occluded = n_sil == 0 or seen_share < occl_ratio or front_share > occl_front_ratio

    # Shoulder rows.
    Ls = int(np.round(shoulder_row))
    widths, mids = [], []
    for j in range(n_rows):
        row_img = Ls + j - (n_rows - 1) // 2
        v = row_img - y0
        if v < 0 or v >= Hc:
            continue
        run = nearest_run(region[v], shoulder_centre - x0, gap)
        if run is None:
            continue
        xl, xr = run
        widths.append(xr - xl + 1)
        mids.append((xl + xr) / 2 + x0)
    shoulder_ok = len(widths) >= 2

    # Vertex.
    band = [u for u in range(Wc) if head_band[0] <= u + x0 <= head_band[1]]
    l_t = None
    for v in range(Hc):
        count = sum(1 for u in band if region[v, u])
        if count > n_top:
            l_t = v
            break
    rows = []
    if l_t is not None:
        for u in band:
            top = None
            for v in range(Hc):
                if region[v, u]:
                    top = v
                    break
            if top is not None and top <= l_t:
                rows.append(top)
    vertex_ok = l_t is not None

    if occluded:
        reason = 2
    elif not (shoulder_ok and vertex_ok):
        reason = 1
    else:
        reason = 0
    if not (shoulder_ok and vertex_ok):
        out = np.zeros(3), np.full(3, var_floor), reason
        return out + (front, front_share) if with_front else out
    W_s, V_w = mean_var(widths, var_floor)
    p_x, V_x = mean_var(mids, var_floor)
    L_t, V_y = mean_var(rows, var_floor)
    L_t += y0
    if reason == 0 and W_s > merge_ratio * shoulder_width_pred:
        reason = 3
    out = np.array([W_s, p_x, L_t + d_tc]), np.array([V_w, V_x, V_y]), reason
    return out + (front, front_share) if with_front else out
