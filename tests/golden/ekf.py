"""NumPy golden of docs/method.md sections 6, 10 and 11: the EKF in the literal gain form
(12)-(13) and the candidate rules (14)-(15), one filter and one target at a time.

Deliberately plain: loops, the equations as written, no batching.
"""
from __future__ import annotations

import math

import numpy as np

POSE_ORDER = ("rx", "ry", "rz", "tx", "ty", "tz")


def free_names(free):
    return [c for c in POSE_ORDER if c in free]


def motion_model(free, acc_rot, acc_trans, vertical_rate_decay=1.0):
    """Eq. (9): F = [[I, I], [0, I]], U = a^2 [[1/4, 1/2], [1/2, 1]] per component.

    The rate of ``ty`` is multiplied by ``vertical_rate_decay`` (``F[v, v]``; 1: constant velocity).
    """
    names = free_names(free)
    nf = len(names)
    n = 2 * nf
    F = np.zeros((n, n))
    U = np.zeros((n, n))
    for i, c in enumerate(names):
        a = acc_rot if c.startswith("r") else acc_trans
        p, v = i, nf + i
        F[p, p] = 1.0
        F[p, v] = 1.0
        F[v, v] = vertical_rate_decay if c == "ty" else 1.0
        U[p, p] = a * a / 4.0
        U[p, v] = U[v, p] = a * a / 2.0
        U[v, v] = a * a
    return F, U


def predict(x, X, F, U):
    """Eq. (10)."""
    return F @ x, F @ X @ F.T + U


def update_gain(x, X, H, W_diag, residual, valid, shared=()):
    """Eqs. (12)-(13) literally, over the valid rows; criterion (15); n_t.

    H (M, n), W_diag (M,), residual (M,) = y - h(x~), valid (M,) bool. ``shared``: pairs
    ``(s (M,), std)``, the rows' sensitivity to an offset they all share and its std; their
    covariance is then ``diag(W) + sum std^2 s s^T`` (``ekf.pixel_heading_std``,
    ``ekf.pixel_turn_std``); (15) keeps ``diag(W)``.
    """
    idx = [i for i in range(len(valid)) if valid[i]]
    if not idx:
        return x.copy(), X.copy(), 0.0, 0
    Hv = np.array([H[i] for i in idx])
    w = [W_diag[i] for i in idx]
    Wv = np.diag(w)
    rv = np.array([residual[i] for i in idx])
    S = Hv @ X @ Hv.T + Wv
    for sens, std in shared:
        sv = np.array([sens[i] for i in idx])
        S = S + std ** 2 * np.outer(sv, sv)
    K = X @ Hv.T @ np.linalg.inv(S)
    x_new = x + K @ rv
    X_new = (np.eye(len(x)) - K @ Hv) @ X
    C = float(rv @ np.linalg.inv(Wv) @ rv) / len(idx)
    return x_new, X_new, C, len(idx)


def wrap(a):
    """Angle to (-pi, pi]."""
    while a > math.pi:
        a -= 2 * math.pi
    while a <= -math.pi:
        a += 2 * math.pi
    return a


def extrema(width, grid, periodic=True):
    """Local extrema of sampled W_s(r_y): list of (r_y, is_max), grid order,
    parabola-refined."""
    G = len(width)
    out = []
    for g in range(G):
        if not periodic and (g == 0 or g == G - 1):
            continue
        wl, w, wr = width[(g - 1) % G], width[g], width[(g + 1) % G]
        is_max = w > wl and w >= wr
        is_min = w < wl and w <= wr
        if not (is_max or is_min):
            continue
        h = wrap(grid[(g + 1) % G] - grid[(g - 1) % G]) / 2.0
        curv = wl - 2 * w + wr
        delta = 0.5 * (wl - wr) / curv if curv != 0 else 0.0
        delta = min(max(delta, -0.5), 0.5)
        out.append((wrap(grid[g] + delta * h), is_max))
    return out


def mirror(means, covs, alive, extrema_per_slot, was_inside, vicinity_deg, i_ry, i_rate):
    """Eq. (14) for one target. means/covs: lists of K arrays (modified copies returned).

    Returns (means, covs, alive, inside, added, dropped) as lists.
    """
    K = len(alive)
    means = [m.copy() for m in means]
    covs = [c.copy() for c in covs]
    alive = list(alive)
    vic = math.radians(vicinity_deg)
    inside = [False] * K
    leaving = []
    for k in range(K):
        if not alive[k] or not extrema_per_slot[k]:
            continue
        ry = means[k][i_ry]
        best, M = None, None
        for e_ry, _ in extrema_per_slot[k]:
            d = abs(wrap(ry - e_ry))
            if best is None or d < best:
                best, M = d, e_ry
        inside[k] = best <= vic
        if was_inside[k] and not inside[k]:
            leaving.append((k, M))
    added = [False] * K
    dropped = [False] * K
    free = [k for k in range(K) if not alive[k]]
    for k, M in leaving:
        if not free:
            dropped[k] = True
            continue
        j = free.pop(0)
        m = means[k].copy()
        m[i_ry] = wrap(2 * M - means[k][i_ry])
        m[i_rate] = -means[k][i_rate]
        D = np.eye(len(m))
        D[i_ry, i_ry] = D[i_rate, i_rate] = -1.0
        means[j] = m
        covs[j] = D @ covs[k] @ D
        alive[j] = True
        added[j] = True
    return means, covs, alive, inside, added, dropped


def eliminate(alive, over_count, history, criterion, observed, elim_frames, elim_ratio):
    """Elimination for one target. history: list of K lists holding, for each of the
    last frames (oldest first, at most elim_frames), the criterion or None where the
    candidate had none. Returns (alive, over_count, history, removed)."""
    K = len(alive)
    alive = list(alive)
    over_count = list(over_count)
    history = [list(h) for h in history]
    obs = [alive[k] and observed[k] for k in range(K)]
    vals = [criterion[k] for k in range(K) if obs[k]]
    best = min(vals) if vals else None
    removed = [False] * K
    for k in range(K):
        if not alive[k]:
            history[k] = []
            continue
        if obs[k]:
            if criterion[k] > elim_ratio * best:
                over_count[k] += 1
            else:
                over_count[k] = 0
            history[k].append(criterion[k])
        else:
            history[k].append(None)
        history[k] = history[k][-elim_frames:]
        if over_count[k] >= elim_frames:
            removed[k] = True
            alive[k] = False
            over_count[k] = 0
            history[k] = []
    return alive, over_count, history, removed


def reported(alive, history, previous=None):
    """Alive candidate with the lowest mean criterion over its history; ties to the
    lower slot; one without history only when none has one: ``previous`` when it is
    alive (``candidates.keep_reported``), else the first alive."""
    best, best_k = None, None
    for k in range(len(alive)):
        vals = [c for c in history[k] if c is not None]
        if alive[k] and vals:
            m = sum(vals) / len(vals)
            if best is None or m < best:
                best, best_k = m, k
    if best_k is None:
        if previous is not None and alive[previous]:
            return previous
        for k in range(len(alive)):
            if alive[k]:
                return k
        return 0
    return best_k


def turn_velocity(x, X, i_rate, i_vx, i_vz):
    """``ekf.turn_velocity``: the direction of the horizontal velocity ``(x[i_vx], x[i_vz])`` turned by
    the turn rate ``x[i_rate]``, the speed kept; written with the angle, the covariance through a
    central-difference Jacobian."""
    def f(v):
        out = np.array(v, dtype=np.float64)
        speed, psi = math.hypot(v[i_vx], v[i_vz]), math.atan2(v[i_vx], v[i_vz]) + v[i_rate]
        out[i_vx], out[i_vz] = speed * math.sin(psi), speed * math.cos(psi)
        return out

    n = len(x)
    J = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1e-6
        J[:, j] = (f(x + e) - f(x - e)) / 2e-6
    return f(x), J @ X @ J.T
