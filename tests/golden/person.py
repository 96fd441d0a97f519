"""NumPy golden of the person model (docs/method.md section 4.2) and of (A.2)-(A.5).

Plain on purpose: float64, one pixel at a time, each formula written out.
The ray/box and ray/cylinder intersections here are independent of
``torchtrack.raycast``: the box by slabs with explicit parallel cases, the
cylinder by collecting every root (side quadratic, both caps) and keeping the
nearest one in front.
"""
from __future__ import annotations

import math

import numpy as np

PART_NONE, PART_HEAD, PART_TORSO, PART_LEFT, PART_RIGHT = -1, 0, 1, 2, 3


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=np.float64)


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=np.float64)


def rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=np.float64)


def pose_matrix(q):
    """``Q_bw`` of ``q = (rx, ry, rz, tx, ty, tz)``: ``R = R_y R_x R_z`` (rigid.py's convention)."""
    m = np.eye(4)
    m[:3, :3] = rot_y(q[1]) @ rot_x(q[0]) @ rot_z(q[2])
    m[:3, 3] = q[3:6]
    return m


def camera_to_world(height, tilt):
    """``Q_cw`` of a camera at ``height`` on the world Y axis, pitched down by ``tilt``."""
    c, s = math.cos(tilt), math.sin(tilt)
    m = np.eye(4)
    m[:3, 0] = [1, 0, 0]      # image x -> world X
    m[:3, 1] = [0, -c, -s]    # image y (down)
    m[:3, 2] = [0, -s, c]     # optical axis
    m[1, 3] = height
    return m


def ray_aabb(o, d, lo, hi):
    """Nearest ``t > 0`` of ``o + t d`` in the box ``lo <= p <= hi``, or ``inf``."""
    t_enter, t_exit = -math.inf, math.inf
    for k in range(3):
        if d[k] == 0.0:
            if o[k] < lo[k] or o[k] > hi[k]:
                return math.inf
            continue
        ta = (lo[k] - o[k]) / d[k]
        tb = (hi[k] - o[k]) / d[k]
        t_enter = max(t_enter, min(ta, tb))
        t_exit = min(t_exit, max(ta, tb))
    if t_enter <= t_exit and t_enter > 0:
        return t_enter
    return math.inf


def ray_vertical_cylinder(o, d, x0, z0, r, y_lo, y_hi):
    """Nearest ``t > 0`` of ``o + t d`` on the solid cylinder ``(x-x0)^2+(z-z0)^2 <= r^2``, ``y_lo <= y <= y_hi``."""
    candidates = []
    px, pz = o[0] - x0, o[2] - z0
    a = d[0] ** 2 + d[2] ** 2
    b = 2 * (px * d[0] + pz * d[2])
    c = px ** 2 + pz ** 2 - r ** 2
    if a > 0:
        disc = b * b - 4 * a * c
        if disc >= 0:
            for t in ((-b - math.sqrt(disc)) / (2 * a), (-b + math.sqrt(disc)) / (2 * a)):
                y = o[1] + t * d[1]
                if y_lo <= y <= y_hi:
                    candidates.append(t)
    if d[1] != 0:
        for y_cap in (y_lo, y_hi):
            t = (y_cap - o[1]) / d[1]
            x, z = o[0] + t * d[0] - x0, o[2] + t * d[2] - z0
            if x * x + z * z <= r * r:
                candidates.append(t)
    ahead = [t for t in candidates if t > 0]
    return min(ahead) if ahead else math.inf


def model_points(model):
    ys = model.torso_h / 2 - model.shoulder_dy
    a = model.torso_w / 2
    return {
        "origin": np.array([0.0, 0.0, 0.0]),
        "shoulder_left": np.array([-a, ys, 0.0]),
        "shoulder_right": np.array([a, ys, 0.0]),
        "shoulder_centre": np.array([0.0, ys, 0.0]),
        "vertex": np.array([0.0, model.torso_h / 2 + model.neck + model.head_h, 0.0]),
    }


def cast_ray(Q_cw, q, d_c, model):
    """One camera-frame ray ``s d_c``: ``(hit, depth, point_c, point_b, part)`` as in ``PersonHit``."""
    Q_bw = pose_matrix(q)
    Q_cb = np.linalg.inv(Q_bw) @ Q_cw
    o = Q_cb[:3, 3]
    d = Q_cb[:3, :3] @ d_c
    a, h2 = model.torso_w / 2, model.torso_h / 2
    head_lo = np.array([-model.head_w / 2, h2 + model.neck, -model.head_d / 2])
    head_hi = np.array([model.head_w / 2, h2 + model.neck + model.head_h, model.head_d / 2])
    t_head = ray_aabb(o, d, head_lo, head_hi)
    t_torso = min(ray_aabb(o, d, np.array([-a, -h2, -model.r]), np.array([a, h2, model.r])),
                  ray_vertical_cylinder(o, d, -a, 0.0, model.r, -h2, h2),
                  ray_vertical_cylinder(o, d, a, 0.0, model.r, -h2, h2))
    t = min(t_head, t_torso)
    if math.isfinite(t):
        p_b = o + t * d
        if t_head <= t_torso:
            part = PART_HEAD
        elif abs(p_b[0]) <= a:
            part = PART_TORSO
        else:
            part = PART_LEFT if p_b[0] < 0 else PART_RIGHT
        p_c = t * d_c
        return True, p_c[2], p_c, p_b, part
    # Missed: the vertical plane through O_b, normal horizontal towards the camera.
    centre_w = Q_cw[:3, 3]
    n_w = centre_w - Q_bw[:3, 3]
    n_w[1] = 0.0
    n_w = n_w / np.linalg.norm(n_w)
    n_c = Q_cw[:3, :3].T @ n_w
    o_bc = np.linalg.inv(Q_cw) @ np.append(Q_bw[:3, 3], 1.0)
    den = n_c @ d_c
    s = (n_c @ o_bc[:3]) / den if den != 0 else -1.0
    if not (den < 0 and s > 0):
        s = np.linalg.norm(o_bc[:3]) / np.linalg.norm(d_c)
    p_c = s * d_c
    p_b = (np.linalg.inv(Q_bw) @ Q_cw @ np.append(p_c, 1.0))[:3]
    return False, p_c[2], p_c, p_b, PART_NONE


def render(f, cx, cy, Q_cw, q, model, height, width):
    """Per-pixel loop over the image: arrays ``hit (H,W)``, ``depth``, ``point_c (H,W,3)``, ``point_b``, ``part``."""
    hit = np.zeros((height, width), dtype=bool)
    depth = np.zeros((height, width))
    point_c = np.zeros((height, width, 3))
    point_b = np.zeros((height, width, 3))
    part = np.full((height, width), PART_NONE, dtype=np.int64)
    for v in range(height):
        for u in range(width):
            d_c = np.array([(u - cx) / f, (v - cy) / f, 1.0])
            hit[v, u], depth[v, u], point_c[v, u], point_b[v, u], part[v, u] = cast_ray(Q_cw, q, d_c, model)
    return hit, depth, point_c, point_b, part


def to_camera(Q_cw, q, p_b):
    """``P_c = Q_cw^{-1} Q_bw P_b`` (Eq. (1))."""
    return (np.linalg.inv(Q_cw) @ pose_matrix(q) @ np.append(p_b, 1.0))[:3]


def shoulder(f, cx, cy, Q_cw, q, model):
    """(A.4): ``(W_s exact, W_s small-angle, left u, right u, centre u, row v)``."""
    pts = model_points(model)
    p_l = to_camera(Q_cw, q, pts["shoulder_left"])
    p_r = to_camera(Q_cw, q, pts["shoulder_right"])
    r = model.r
    lefts, rights = [], []
    for X, _, Z in (p_l, p_r):
        theta = math.atan2(X, Z)
        alpha = math.asin(r / math.sqrt(X * X + Z * Z))
        lefts.append(f * math.tan(theta - alpha))
        rights.append(f * math.tan(theta + alpha))
    w_exact = max(rights) - min(lefts)
    w_small = f * abs(p_r[0] / p_r[2] - p_l[0] / p_l[2]) + f * r * (1 / p_l[2] + 1 / p_r[2])
    p_s = to_camera(Q_cw, q, pts["shoulder_centre"])
    row = f * p_s[1] / p_s[2] + cy
    return w_exact, w_small, min(lefts) + cx, max(rights) + cx, (min(lefts) + max(rights)) / 2 + cx, row


def body_origin_image(f, cx, cy, Q_cw, q):
    """(A.5): ``(x_B, y_B, Z_bc)``."""
    p = to_camera(Q_cw, q, np.zeros(3))
    return f * p[0] / p[2] + cx, f * p[1] / p[2] + cy, p[2]


def vertex_image(f, cx, cy, Q_cw, q, model):
    """``(u_t, v_t, Z_t, d_tc)``: the vertex point's column and depth, ``v_t`` the highest image row of the
    head box's corners (the top of its silhouette), ``d_tc = y_B - v_t``."""
    p = to_camera(Q_cw, q, model_points(model)["vertex"])
    u = f * p[0] / p[2] + cx
    lo = model.torso_h / 2 + model.neck
    rows = []
    for x in (-model.head_w / 2, model.head_w / 2):
        for y in (lo, lo + model.head_h):
            for z in (-model.head_d / 2, model.head_d / 2):
                c = to_camera(Q_cw, q, np.array([x, y, z]))
                rows.append(f * c[1] / c[2] + cy)
    v = min(rows)
    _, y_b, _ = body_origin_image(f, cx, cy, Q_cw, q)
    return u, v, p[2], y_b - v
