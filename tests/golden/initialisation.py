"""NumPy golden of docs/method.md section 12 (initialisation), one target at a time.

Deliberately plain: loops over pixels and rows, the method's text written out. The
camera is untilted (``Q_cw``: camera centre at height ``h`` on the world Y axis,
``y_c`` down = world ``-Y``), so image offsets along the body axis are
``f dY / Z`` and (A.4) can be written with the rotation about the vertical only.
"""
from __future__ import annotations

import math

import numpy as np

try:
    from tests.golden import shape as shape_golden
except ImportError:  # tests/ is not a package
    from golden import shape as shape_golden

HIST_BIN = 0.25


def depth_of(disp, s_v, disp_valid, init_disp, mode):
    """Z_m: the plain mean over S_v, or the mean ("mode") or the (lower) median ("median") of the pixels
    within init_disp of the disparity that gathers most of S_v within init_disp."""
    H, W = disp.shape
    vals = [disp[v, u] for v in range(H) for u in range(W) if s_v[v, u] and disp_valid[v, u]]
    if not vals:
        return 0.0
    if mode == "mean":
        return sum(vals) / len(vals)
    n_bins = int(max(max(vals), 0.0) / HIST_BIN) + 2
    hist = [0] * n_bins
    for d in vals:
        hist[min(int(max(d, 0.0) / HIST_BIN), n_bins - 1)] += 1
    half = int(init_disp / HIST_BIN)
    best, best_count = 0, -1
    for j in range(n_bins):
        count = sum(hist[i] for i in range(max(0, j - half), min(n_bins, j + half + 1)))
        if count > best_count:
            best, best_count = j, count
    peak = (best + 0.5) * HIST_BIN
    near = sorted(d for d in vals if abs(d - peak) < init_disp)
    if mode == "median":
        return near[(len(near) - 1) // 2]
    return sum(near) / len(near)


def connected(mask, seed, reach=1):
    """Pixels of ``mask`` connected within it to a pixel of ``seed`` (breadth-first search); neighbours are
    at most ``reach`` apart along each axis (1: 8-connected)."""
    H, W = mask.shape
    out = np.zeros_like(mask)
    queue = [(v, u) for v in range(H) for u in range(W) if seed[v, u] and mask[v, u]]
    for v, u in queue:
        out[v, u] = True
    while queue:
        v, u = queue.pop()
        for dv in range(-reach, reach + 1):
            for du in range(-reach, reach + 1):
                a, b = v + dv, u + du
                if 0 <= a < H and 0 <= b < W and mask[a, b] and not out[a, b]:
                    out[a, b] = True
                    queue.append((a, b))
    return out


def first_frame(flow, flow_valid, disp, disp_valid, f, cx, cy, baseline, cam_height, box, m, c):
    """Returns dict: static, s_v, z_m, s_0, width, p_b, t (world translation at depth Z_s + r), ok.

    ``m``: dict of the model sizes; ``c``: dict of init_flow, init_disp, min_pixels,
    depth_estimate, n_top, gap, n_rows.
    """
    H, W = disp.shape
    in_box = np.ones((H, W), dtype=bool)
    if box is not None:
        for v in range(H):
            for u in range(W):
                in_box[v, u] = box[0] <= u <= box[2] and box[1] <= v <= box[3]
    moving = np.zeros((H, W), dtype=bool)
    for v in range(H):
        for u in range(W):
            mag = math.hypot(flow[v, u, 0], flow[v, u, 1])
            moving[v, u] = flow_valid[v, u] and mag > c["init_flow"] and in_box[v, u]
    n_moving = int(moving.sum())
    static = n_moving < c["min_pixels"]
    s_v = (in_box & disp_valid) if box is not None else moving
    source = s_v
    if box is not None:  # the rectangle's moving pixels and its central half
        source = np.zeros((H, W), dtype=bool)
        cu, cv = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        centre = np.zeros((H, W), dtype=bool)
        for v in range(H):
            for u in range(W):
                centre[v, u] = abs(u - cu) <= 0.25 * (box[2] - box[0]) and abs(v - cv) <= 0.25 * (box[3] - box[1])
                source[v, u] = s_v[v, u] and (centre[v, u] or moving[v, u])
    z_m = depth_of(disp, source, disp_valid, c["init_disp"], c["depth_estimate"])
    s_0 = np.zeros((H, W), dtype=bool)
    for v in range(H):
        for u in range(W):
            s_0[v, u] = s_v[v, u] and disp_valid[v, u] and abs(disp[v, u] - z_m) < c["init_disp"]
    if box is not None:  # the part of the layer connected to the central half (breadth-first), gaps of up
        s_0 = connected(s_0, s_0 & centre, c["reach"])   # to half a SAD window bridged
    out = {"static": static, "s_v": s_v, "z_m": z_m, "s_0": s_0, "ok": False}
    if z_m <= 0:
        return out
    z_s = f * baseline / z_m
    layer_cols = sorted(u for v in range(H) for u in range(W) if s_0[v, u])
    axis = layer_cols[(len(layer_cols) + 1) // 2 - 1] if layer_cols else 0   # the lower median column
    near = np.zeros_like(s_0)
    for u in range(W):
        near[:, u] = abs(u - axis) <= f * m["head_w"] / z_s    # a head width either side of it
    top = None
    for v in range(H):
        if (s_0[v] & near[v]).sum() > c["n_top"]:
            top = v
            break
    if top is None:
        return out
    head_px = f * m["head_h"] / z_s
    cols = [u for v in range(H) for u in range(W) if s_0[v, u] and near[v, u] and top <= v <= top + head_px]
    centre = sum(cols) / len(cols)

    vertex_row = top
    z = z_s
    delta = 0.0   # pass 1: how far the head's silhouette top lies above the projected vertex point
    for _ in range(2):
        shoulder_row = vertex_row + f * (m["head_h"] + m["neck"] + m["shoulder_dy"]) / z + delta
        d_tc = f * (m["head_h"] + m["neck"] + m["torso_h"] / 2) / z + delta
        widths, mids = [], []
        Ls = int(np.round(shoulder_row))
        for j in range(c["n_rows"]):
            r = Ls + j - (c["n_rows"] - 1) // 2
            if 0 <= r < H:
                run = shape_golden.nearest_run(s_0[r], centre, c["gap"])
                if run is not None:
                    widths.append(run[1] - run[0] + 1)
                    mids.append((run[0] + run[1]) / 2)
        if len(widths) < 2:
            return out
        width = sum(widths) / len(widths)
        p_x = sum(mids) / len(mids)
        half = 0.5 * f * m["head_w"] / z_s
        band = [u for u in range(W) if p_x - half <= u <= p_x + half]
        l_t = None
        for v in range(H):
            if sum(1 for u in band if s_0[v, u]) > c["n_top"]:
                l_t = v
                break
        if l_t is None:
            return out
        tops = []
        for u in band:
            for v in range(H):
                if s_0[v, u]:
                    if v <= l_t:
                        tops.append(v)
                    break
        L_t = sum(tops) / len(tops)
        p_b = (p_x, L_t + d_tc)
        depth = z_s + m["r"]
        x_c = (p_b[0] - cx) * depth / f
        y_c = (p_b[1] - cy) * depth / f
        t = (x_c, cam_height - y_c, depth)
        # Pass 1 takes the offsets at the pose just found (on the body axis, at depth `depth`, r_y = 0;
        # a level camera: an image row depends on the height and the depth only).
        vertex_row, centre, z = L_t, p_x, depth
        lo = t[1] + m["torso_h"] / 2 + m["neck"]
        rows = [cy + f * (cam_height - y) / (depth + dz) for y in (lo, lo + m["head_h"])
                for dz in (-m["head_d"] / 2, m["head_d"] / 2)]
        delta = cy + f * (cam_height - (lo + m["head_h"])) / depth - min(rows)
    out.update(width=width, p_b=np.array(p_b), t=np.array(t), ok=True)
    return out


def shoulder_width(ry, t, f, cam_height, m):
    """(A.4) exact tangent form at pose (r_y, t) for the untilted camera."""
    a = m["torso_w"] / 2
    xs = []
    for side in (-a, a):
        # Body -> world: R_y(ry) (side, y_s, 0) + t; world -> camera: x = X, z = Z (y unused).
        X = math.cos(ry) * side + t[0]
        Z = -math.sin(ry) * side + t[2]
        rho = math.sqrt(X * X + Z * Z)
        theta = math.atan2(X, Z)
        alpha = math.asin(min(m["r"] / rho, 1.0))
        xs.append((f * math.tan(theta - alpha), f * math.tan(theta + alpha)))
    return max(xs[0][1], xs[1][1]) - min(xs[0][0], xs[1][0])


def heading_solutions(width, t, f, cam_height, m, samples=360, steps=60):
    """All r_y in (-pi, pi] with W_s(r_y) = width: grid sign changes refined by bisection (up to 4)."""
    step = 2 * math.pi / samples
    grid = [-math.pi + step * (i + 1) for i in range(samples)]
    g = [shoulder_width(r, t, f, cam_height, m) - width for r in grid]
    sols = []
    for i in range(samples):
        a, b = g[i], g[(i + 1) % samples]
        if (a <= 0 < b) or (a >= 0 > b):
            if a == 0 and g[i - 1] == 0:
                continue
            lo, hi = grid[i], grid[i] + step
            if a == 0:
                sols.append(lo)
                continue
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                gm = shoulder_width(mid, t, f, cam_height, m) - width
                if (gm > 0) == (a > 0) and gm != 0:
                    lo = mid
                else:
                    hi = mid
            sols.append(0.5 * (lo + hi))
    wrap = lambda x: math.pi - ((math.pi - x) % (2 * math.pi))
    return [wrap(s) for s in sols[:4]]


def body_scale(f, cx, cy, Q_cw, vertex, t0, stature, lo, hi, head_h=0.0, exponent=1.0):
    """The person's size over the model's: the height of the vertex ray where it passes nearest (in the
    floor plane) to the vertical line through ``t0``, clamped to ``[lo, hi]``, over ``stature``; with a
    head that scales as ``s^exponent`` the ``s`` of ``height = s (stature - head_h) + s^exponent head_h``
    (found by bisection)."""
    Q_cw = np.asarray(Q_cw, dtype=float)
    centre = Q_cw[:3, 3]
    ray = Q_cw[:3, :3] @ np.array([(vertex[0] - cx) / f, (vertex[1] - cy) / f, 1.0])
    # Minimise |(centre + lam ray - t0)_xz|^2 over lam.
    dx, dz = t0[0] - centre[0], t0[2] - centre[2]
    lam = (dx * ray[0] + dz * ray[2]) / (ray[0] ** 2 + ray[2] ** 2)
    height = min(max(centre[1] + lam * ray[1], lo), hi)
    if exponent == 1.0:
        return height / stature
    a, b = 1e-3, 10.0
    for _ in range(200):
        mid = 0.5 * (a + b)
        if (stature - head_h) * mid + head_h * mid ** exponent < height:
            a = mid
        else:
            b = mid
    return 0.5 * (a + b)
