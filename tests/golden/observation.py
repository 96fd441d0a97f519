"""NumPy golden of the predicted observations, docs/method.md section 7 ((A.1)-(A.5)).

Plain on purpose: float64, one pixel at a time, the Appendix written out
literally, Jacobians by central finite differences of these same functions.
The ray casting is the person golden's (``tests/golden/person.py``).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

try:
    from tests.golden import person as gp
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import person as gp

POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")


def d_rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[0, 0, 0], [0, -s, -c], [0, c, -s]], dtype=np.float64)


def d_rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[-s, 0, c], [0, 0, 0], [-c, 0, -s]], dtype=np.float64)


def d_rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[-s, -c, 0], [c, -s, 0], [0, 0, 0]], dtype=np.float64)


def pose_matrix_rate(q, q_dot):
    """``Q'_bw = [[dR/dt, t_dot], [0, 0]]`` with ``R = R_y(r_y) R_x(r_x) R_z(r_z)`` (product rule)."""
    rx, ry, rz = q[0], q[1], q[2]
    R_dot = (d_rot_y(ry) @ gp.rot_x(rx) @ gp.rot_z(rz) * q_dot[1]
             + gp.rot_y(ry) @ d_rot_x(rx) @ gp.rot_z(rz) * q_dot[0]
             + gp.rot_y(ry) @ gp.rot_x(rx) @ d_rot_z(rz) * q_dot[2])
    m = np.zeros((4, 4))
    m[:3, :3] = R_dot
    m[:3, 3] = q_dot[3:6]
    return m


def full_state(x_free, free):
    """12-D ``[q, q_dot]`` from the free components (pose then rates); the others are zero."""
    idx = sorted(POSE_NAMES.index(c) for c in free)
    x = np.zeros(12)
    m = len(idx)
    for k, i in enumerate(idx):
        x[i] = x_free[k]
        x[6 + i] = x_free[m + k]
    return x


def pixel_h(f, cx, cy, b, Q_cw, x12, u, v, model):
    """``(h = (u_i, v_i, d_i), hit, Z_ic)`` of pixel ``(u, v)`` at the 12-D state ``x12``."""
    q, q_dot = x12[:6], x12[6:]
    x_i, y_i = u - cx, v - cy                      # image coordinates relative to the principal point
    hit, Z, p_c, p_b, _ = gp.cast_ray(Q_cw, q, np.array([x_i / f, y_i / f, 1.0]), model)
    # (A.2) P_ic = (x_i Z_ic / f, y_i Z_ic / f, Z_ic), P_ib = Q_bw^{-1} Q_cw P_ic
    P_ic = np.array([x_i * Z / f, y_i * Z / f, Z, 1.0])
    P_ib = np.linalg.inv(gp.pose_matrix(q)) @ Q_cw @ P_ic
    # (A.1) P'_ic = Q_cw^{-1} Q'_bw P_ib
    V = np.linalg.inv(Q_cw) @ pose_matrix_rate(q, q_dot) @ P_ib
    X, Y, Z = P_ic[:3]
    Xd, Yd, Zd = V[:3]
    u_i = f * (Xd * Z - X * Zd) / Z ** 2
    v_i = f * (Yd * Z - Y * Zd) / Z ** 2
    d_i = f * b / Z                                 # (A.3)
    return np.array([u_i, v_i, d_i]), hit, Z


def pixel_jacobian(f, cx, cy, b, Q_cw, x_free, free, u, v, model, eps=1e-6):
    """``(3, n)`` ``dh/dx`` w.r.t. the free components by central differences."""
    n = len(x_free)
    J = np.zeros((3, n))
    for j in range(n):
        dx = np.zeros(n)
        dx[j] = eps
        hp = pixel_h(f, cx, cy, b, Q_cw, full_state(x_free + dx, free), u, v, model)[0]
        hm = pixel_h(f, cx, cy, b, Q_cw, full_state(x_free - dx, free), u, v, model)[0]
        J[:, j] = (hp - hm) / (2 * eps)
    return J


def predict_pixels(f, cx, cy, b, Q_cw, x_free, free, pixels, model, jacobian=True):
    """Loop over ``pixels`` (a list of ``(u, v)``): ``h (P, 3)``, ``jac (P, 3, n)``, ``hit (P,)``, ``depth (P,)``."""
    x12 = full_state(x_free, free)
    h, jac, hit, depth = [], [], [], []
    for u, v in pixels:
        hi, ok, Z = pixel_h(f, cx, cy, b, Q_cw, x12, u, v, model)
        h.append(hi)
        hit.append(ok)
        depth.append(Z)
        if jacobian:
            jac.append(pixel_jacobian(f, cx, cy, b, Q_cw, x_free, free, u, v, model))
    return np.array(h), (np.array(jac) if jacobian else None), np.array(hit), np.array(depth)


def shape_h(f, cx, cy, Q_cw, x12, model):
    """``[W_s, x_B, y_B]``: exact (A.4) and (A.5)."""
    w_exact = gp.shoulder(f, cx, cy, Q_cw, x12[:6], model)[0]
    x_B, y_B, _ = gp.body_origin_image(f, cx, cy, Q_cw, x12[:6])
    return np.array([w_exact, x_B, y_B])


def head_band(f, cx, cy, Q_cw, q, model):
    """Image columns ``[left, right]`` of the projected head box's eight corners."""
    lo = model.torso_h / 2 + model.neck
    us = []
    for x in (-model.head_w / 2, model.head_w / 2):
        for y in (lo, lo + model.head_h):
            for z in (-model.head_d / 2, model.head_d / 2):
                p = gp.to_camera(Q_cw, q, np.array([x, y, z]))
                us.append(f * p[0] / p[2] + cx)
    return min(us), max(us)


def predict_shape(f, cx, cy, Q_cw, x_free, free, model, eps=1e-6, head=0.0):
    """``(h (3,), jac (3, n), shoulder_row, shoulder_centre, head_band (2,), d_tc)``; ``head``: the rise of
    the head's top over the model's (the vertex and ``d_tc`` of a head ``model.head_h + head`` tall)."""
    x12 = full_state(x_free, free)
    h = shape_h(f, cx, cy, Q_cw, x12, model)
    n = len(x_free)
    J = np.zeros((3, n))
    for j in range(n):
        dx = np.zeros(n)
        dx[j] = eps
        J[:, j] = (shape_h(f, cx, cy, Q_cw, full_state(x_free + dx, free), model)
                   - shape_h(f, cx, cy, Q_cw, full_state(x_free - dx, free), model)) / (2 * eps)
    sh = gp.shoulder(f, cx, cy, Q_cw, x12[:6], model)
    tall = dataclasses.replace(model, head_h=model.head_h + head) if head else model
    d_tc = gp.vertex_image(f, cx, cy, Q_cw, x12[:6], tall)[3]
    return h, J, sh[5], sh[4], np.array(head_band(f, cx, cy, Q_cw, x12[:6], model)), d_tc
