"""NumPy golden of the target region (docs/method.md section 8, Eqs. (3)-(8)) and the cubature prior (6).

Plain on purpose: float64, one pixel at a time, the formulas written out.
"""
from __future__ import annotations

import math

import numpy as np

from . import person as golden_person

CUES = {"both": (True, True, True), "flow": (True, True, False), "disparity": (False, False, True)}


def pixel_posterior(prior, o, valid, var, h, H, X, flow_range, disp_range, cues="both"):
    """Eq. (3) for one pixel: ``P(p in T | o)`` using only the valid components."""
    keep = [i for i in range(3) if valid[i] and CUES[cues][i]]
    if prior <= 0.0:
        return 0.0
    if prior >= 1.0:
        return 1.0
    if not keep:
        return prior
    O = H @ X @ H.T + np.diag(var)                     # (5)
    O = O[np.ix_(keep, keep)]
    r = (o - h)[keep]
    k = len(keep)
    like = math.exp(-0.5 * r @ np.linalg.solve(O, r)) / math.sqrt((2 * math.pi) ** k * np.linalg.det(O))  # (4)
    ranges = [2 * flow_range, 2 * flow_range, disp_range]
    uniform = 1.0
    for i in keep:
        uniform /= ranges[i]                           # (8)
    evidence = like * prior + uniform * (1.0 - prior)  # (7)
    return like * prior / evidence                     # (3)


def posterior(prior, obs, valid, var, h, H, X, flow_range, disp_range, cues="both"):
    """Eq. (3) over a window ``(Hc, Wc)`` of one hypothesis."""
    out = np.zeros(prior.shape)
    for y in range(prior.shape[0]):
        for x in range(prior.shape[1]):
            out[y, x] = pixel_posterior(prior[y, x], obs[y, x], valid[y, x], var[y, x], h[y, x], H[y, x], X,
                                        flow_range, disp_range, cues)
    return out


def cubature(mean, cov, m, w0):
    """The spherical cubature points over the first ``m`` components and their weights."""
    L = np.linalg.cholesky(cov[:m, :m])
    scale = math.sqrt(m / (1.0 - w0))
    points, weights = [mean.copy()], [w0]
    for sign in (1.0, -1.0):
        for j in range(m):
            p = mean.copy()
            p[:m] += sign * scale * L[:, j]
            points.append(p)
            weights.append((1.0 - w0) / (2 * m))
    return points, weights


def prior(f, cx, cy, Q_cw, points, weights, pose_of, model, pixels):
    """Eq. (6) by the cubature rule at the given pixels ``[(u, v), ...]``: weighted mean of silhouettes."""
    out = np.zeros(len(pixels))
    for p, w in zip(points, weights):
        q = pose_of(p)
        for i, (u, v) in enumerate(pixels):
            d_c = np.array([(u - cx) / f, (v - cy) / f, 1.0])
            hit = golden_person.cast_ray(Q_cw, q, d_c, model)[0]
            out[i] += w * hit
    return out
