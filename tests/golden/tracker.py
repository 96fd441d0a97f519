"""NumPy golden of one tracker frame (docs/method.md section 2), composed from the per-stage goldens.

Plain on purpose: one target at a time, one hypothesis at a time, one pixel at a
time, float64, the stages called in the order of docs/method.md section 2:

matching (``golden.matching``) -> prediction (10) (``golden.ekf``; with ``ekf.turn_velocity`` the
velocity turned by the rate) -> window (the
union of the model's image boxes at the cubature points) -> prior (6)
(``golden.region``) -> predicted observations (A.1)-(A.5) with finite-difference
Jacobians (``golden.observation``) -> posterior (3) and ``S_t`` (``golden.region``)
-> shape observations (``golden.shape``) -> validation gate and the literal gain
update (12)-(13) (``golden.ekf``), then the walking direction's observation of ``r_y`` (with
``ekf.facing_inflate`` the rotation's variance widened first) -> extrema of ``W_s(r_y)``, mirrored candidates
(14), elimination, the strays' removal (``candidates.max_spread``) and the reported candidate
(``golden.ekf``).

A hypothesis' pixels are those of its own box (the torch tracker's window is
that box rounded up; the extra pixels take no part). The walking-direction rule
of ``torchtrack.candidates.walking_backwards`` is written out here, the golden
candidate rules having no such rule, and so are the smoothed walking velocity
and the facing tie-break of the reported candidate
(``torchtrack.candidates.smooth_walk``, ``reported_candidate``) and
``region.partial = "prior"`` (a pixel with some of the cues' components invalid
keeps its prior).

State of one target (a dict): ``mean (K, n)``, ``cov (K, n, n)``, ``alive``,
``was_inside``, ``over_count`` (lists of ``K``), ``history`` (``K`` lists of
the last criteria, ``None`` where a frame had none, oldest first) and ``walk``
(``K`` smoothed horizontal velocities ``(v_x, v_z)``).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

try:
    from tests.golden import ekf as gekf
    from tests.golden import matching as gmatch
    from tests.golden import observation as gobs
    from tests.golden import person as gp
    from tests.golden import region as gregion
    from tests.golden import shape as gshape
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import ekf as gekf
    from golden import matching as gmatch
    from golden import observation as gobs
    from golden import person as gp
    from golden import region as gregion
    from golden import shape as gshape

WINDOW_PAD = 2
RY_GRID = 72


class Camera:
    """One camera: intrinsics, baseline and ``Q_cw`` (4x4)."""

    def __init__(self, f, cx, cy, baseline, Q_cw):
        self.f, self.cx, self.cy, self.b = float(f), float(cx), float(cy), float(baseline)
        self.Q_cw = np.asarray(Q_cw, dtype=np.float64)


def model_corners(model):
    """Eight body-frame corners of a box holding the whole model."""
    hx = model.torso_w / 2 + model.r
    hz = max(model.r, model.head_d / 2)
    ys = (-model.torso_h / 2, model.torso_h / 2 + model.neck + model.head_h)
    return [np.array([x, y, z]) for x in (-hx, hx) for y in ys for z in (-hz, hz)]


def hypothesis_box(cam, points, free, model, H, W):
    """``(x0, y0, x1, y1)`` inclusive pixel box of the model at the cubature points, or None."""
    us, vs = [], []
    for p in points:
        q = gobs.full_state(p, free)[:6]
        for c in model_corners(model):
            pc = gp.to_camera(cam.Q_cw, q, c)
            z = max(pc[2], 1e-3)
            us.append(cam.f * pc[0] / z + cam.cx)
            vs.append(cam.f * pc[1] / z + cam.cy)
    x0 = math.floor(min(us)) - WINDOW_PAD
    y0 = math.floor(min(vs)) - WINDOW_PAD
    x1 = math.ceil(max(us)) + WINDOW_PAD
    y1 = math.ceil(max(vs)) + WINDOW_PAD
    if x1 < 0 or x0 > W - 1 or y1 < 0 or y0 > H - 1:
        return None
    return (int(min(max(x0, 0), W - 1)), int(min(max(y0, 0), H - 1)),
            int(min(max(x1, 0), W - 1)), int(min(max(y1, 0), H - 1)))


def match(prev, left, right, cfg, roi):
    """Golden flow and disparity inside ``roi`` (half-open ``x0, y0, x1, y1``)."""
    p = dataclasses.asdict(cfg.matching)
    flow, flow_valid, var_flow = gmatch.optical_flow(prev, left, p, roi)
    disp, disp_valid, var_disp = gmatch.disparity(left, right, p, roi)
    return {"flow": flow, "flow_valid": flow_valid, "var_flow": var_flow,
            "disp": disp, "disp_valid": disp_valid, "var_disp": var_disp}


def uniform_ranges(cfg, width):
    s = width / cfg.matching.reference_width if cfg.matching.scale_with_width else 1.0
    return cfg.region.uniform_flow * s, cfg.region.uniform_disp * s


def observe_hypothesis(cam, mean, cov, box, m, cfg, W, widen=True, head=0.0):
    """Prior, posterior, shape and the update of one predicted hypothesis inside its box (``widen``:
    ``ekf.facing_inflate`` may widen its rotation's variance).

    Returns a dict: ``mean``, ``cov``, ``criterion``, ``n_obs``, ``reason``, ``region``
    (a set of image pixels ``(u, v)``), ``shape_used``.
    """
    free, model = cfg.state.free, cfg.model
    n = len(mean)
    mdim = n // 2
    x0, y0, x1, y1 = box
    pixels = [(u, v) for v in range(y0, y1 + 1) for u in range(x0, x1 + 1)]
    # Prior (6) by the cubature rule.
    points, weights = gregion.cubature(mean, cov, mdim, cfg.region.cubature_w0)
    prior = gregion.prior(cam.f, cam.cx, cam.cy, cam.Q_cw, points, weights,
                          lambda p: gobs.full_state(p, free)[:6], model, pixels)
    # Predicted observations (A.1)-(A.3) and their Jacobians.
    h, jac, hit, _ = gobs.predict_pixels(cam.f, cam.cx, cam.cy, cam.b, cam.Q_cw, mean, free, pixels, model)
    # Posterior (3) and S_t.
    a, b = uniform_ranges(cfg, W)
    hc, wc = y1 - y0 + 1, x1 - x0 + 1
    region = np.zeros((hc, wc), dtype=bool)
    sil = np.zeros((hc, wc), dtype=bool)
    d_obs, d_valid, d_pred, d_var = (np.zeros((hc, wc)) for _ in range(4))
    d_valid = d_valid.astype(bool)
    observed = np.zeros((hc, wc), dtype=bool)
    likely = np.zeros((hc, wc), dtype=bool)
    obs_at = []
    for i, (u, v) in enumerate(pixels):
        o = np.array([m["flow"][v, u, 0], m["flow"][v, u, 1], m["disp"][v, u]])
        valid = np.array([m["flow_valid"][v, u], m["flow_valid"][v, u], m["disp_valid"][v, u]])
        var = np.array([m["var_flow"][v, u, 0], m["var_flow"][v, u, 1], m["var_disp"][v, u]])
        var_like = var if cfg.region.obs_var_scale == 1.0 else np.maximum(cfg.region.obs_var_scale * var,
                                                                          cfg.matching.var_min)
        used = gregion.CUES[cfg.region.cues]
        seen = valid
        if cfg.region.partial == "prior" and not all(valid[c] for c in range(3) if used[c]):
            seen = np.zeros(3, dtype=bool)  # some of the cues' components invalid: the prior stays
        post = gregion.pixel_posterior(min(max(prior[i], 0.0), 1.0, cfg.region.prior_max), o, seen, var_like, h[i],
                                       jac[i], cov, a, b, cfg.region.cues)
        region[v - y0, u - x0] = post > cfg.region.t_T
        sil[v - y0, u - x0] = hit[i]
        d_obs[v - y0, u - x0], d_valid[v - y0, u - x0] = o[2], valid[2]
        d_pred[v - y0, u - x0] = h[i][2]
        # "in front": against the observed disparity's variance (0 where invalid)
        d_var[v - y0, u - x0] = var[2] if valid[2] else 0.0
        observed[v - y0, u - x0] = all(valid[c] for c in range(3) if used[c])
        # The pixel agrees with the target: every cue observed, each component within occl_sigma
        # of the innovation std of the likelihood (5).
        likely[v - y0, u - x0] = observed[v - y0, u - x0] and all(
            (o[c] - h[i][c]) ** 2 <= cfg.shape.occl_sigma ** 2 * (jac[i][c] @ cov @ jac[i][c] + var_like[c])
            for c in range(3) if valid[c])
        obs_at.append((o, valid, var))
    # docs/method.md section 9: shape observations.
    sh, sJ, s_row, s_centre, band, d_tc = gobs.predict_shape(cam.f, cam.cx, cam.cy, cam.Q_cw, mean, free, model,
                                                             head=head)
    sc = cfg.shape
    y_s, var_s, reason, front, front_share = gshape.observe_shape(
        region, x0, y0, s_row, s_centre, sh[0], band, d_tc, sil, d_obs, d_valid, d_pred, d_var,
        n_rows=sc.n_shoulder_rows, gap=sc.gap, var_floor=sc.var_floor, n_top=sc.n_top,
        occl_ratio=sc.occl_ratio, occl_front_ratio=sc.occl_front_ratio, occl_sigma=sc.occl_sigma,
        merge_ratio=sc.merge_ratio, observed=observed, occl_basis="likely", with_front=True,
        likely=likely)
    # An occluded hypothesis: only observed pixels not in front. Behind an occluder (more than
    # occl_front_ratio in front) only those agreeing with the target, none when too little of the
    # silhouette is seen; otherwise none when more than occl_predict_ratio is in front.
    behind = blind = False
    if reason == 2:
        region = region & observed & ~front
        behind = front_share > sc.occl_front_ratio
        if behind:
            region = region & likely
        base = sil & observed
        seen = (base & likely).sum() / max(base.sum(), 1)
        blind = seen < sc.occl_min_seen if behind else front_share > sc.occl_predict_ratio
        if blind:
            region = np.zeros_like(region)
    shape_used = reason == 0 and cfg.ekf.use_shape
    # (11): pixel observations of S_t on the stride grid, then [W_s, p_B]; the gate; (12)-(13).
    rows, w_diag, resid = [], [], []
    stride = cfg.ekf.obs_stride
    for i, (u, v) in enumerate(pixels):
        if not region[v - y0, u - x0] or u % stride or v % stride:
            continue
        o, valid, var = obs_at[i]
        for c in range(3):  # every valid component: the cues restrict only the region
            if valid[c]:
                rows.append(jac[i][c])
                w_diag.append(var[c])
                resid.append(o[c] - h[i][c])
    if shape_used:
        for c in range(3):
            rows.append(sJ[c])
            w_diag.append(var_s[c])
            resid.append(y_s[c] - sh[c])
    keep = []
    sigma = cfg.ekf.gate_sigma
    for r_i, H_i, W_i in zip(resid, rows, w_diag):
        keep.append(sigma <= 0 or r_i * r_i <= sigma * sigma * (H_i @ cov @ H_i + W_i))
    Hm = np.array(rows).reshape(-1, n)
    # ekf.pixel_heading_std / pixel_turn_std: the pixel rows (not the shape's) share a one-frame
    # offset of r_y / of its rate
    pix = np.arange(len(rows)) < len(rows) - (3 if shape_used else 0)
    # ... their stds times the walking share min(1, horizontal speed / ekf.pixel_offset_speed)
    share = 1.0
    ix, iz = _rate_slot(cfg, "tx"), _rate_slot(cfg, "tz")
    if cfg.ekf.pixel_offset_speed > 0 and ix is not None and iz is not None:
        share = min(1.0, math.hypot(mean[ix], mean[iz]) / cfg.ekf.pixel_offset_speed)
    stds = [(_slot(cfg, "ry"), math.radians(cfg.ekf.pixel_heading_std)),
            (_rate_slot(cfg, "ry"), math.radians(cfg.ekf.pixel_turn_std)),
            (ix, cfg.ekf.pixel_velocity_std), (iz, cfg.ekf.pixel_velocity_std)]   # ... and of the velocity
    shared = [(np.where(pix, Hm[:, i], 0.0), share * std) for i, std in stds if i is not None and std > 0]

    def update(keep):
        return gekf.update_gain(mean, cov, Hm, np.array(w_diag), np.array(resid), keep, shared)
    x_new, X_new, C, n_obs = update(keep)
    for _ in range(cfg.ekf.gate_passes - 1):
        # the gate again at the posterior (residuals there, its covariance); redone where half pass
        again = [k and (sigma <= 0 or (r_i - H_i @ (x_new - mean)) ** 2 <= sigma * sigma * (H_i @ X_new @ H_i + W_i))
                 for k, r_i, H_i, W_i in zip(keep, resid, rows, w_diag)]
        if sum(again) >= 0.5 * sum(keep):
            keep = again
            x_new, X_new, C, n_obs = update(keep)
    widened = False
    if n_obs:
        x_new, X_new, widened = facing_update(x_new, X_new, cfg, widen)
        i_ry = _slot(cfg, "ry")
        if i_ry is not None:
            x_new = x_new.copy()
            x_new[i_ry] = gekf.wrap(x_new[i_ry])
    reg_pixels = {(u, v) for (u, v) in pixels if region[v - y0, u - x0]}
    return {"mean": x_new, "cov": X_new, "criterion": C, "n_obs": n_obs, "reason": reason,
            "region": reg_pixels, "shape_used": bool(shape_used), "behind": bool(behind), "blind": bool(blind),
            "widened": widened}


def _slot(cfg, component):
    """Index of a pose component in the free state, or None when it is not free."""
    names = gekf.free_names(cfg.state.free)
    return names.index(component) if component in names else None


def _rate_slot(cfg, component):
    """Index of a pose component's rate in the free state, or None when it is not free."""
    i = _slot(cfg, component)
    return None if i is None else i + len(gekf.free_names(cfg.state.free))


def facing_update(x, X, cfg, widen=True):
    """The walking direction ``atan2(v_x, v_z)`` observes ``r_y``: one more scalar update after (11),
    its gain restricted to ``r_y`` and its rate. Returns ``(x, X, widened)``."""
    names = gekf.free_names(cfg.state.free)
    if cfg.ekf.facing_std <= 0 or not {"ry", "tx", "tz"} <= set(names):
        return x, X, False
    m = len(names)
    iry, ix, iz = names.index("ry"), m + names.index("tx"), m + names.index("tz")
    vx, vz = x[ix], x[iz]
    s2 = vx * vx + vz * vz
    if s2 <= cfg.ekf.facing_speed ** 2:
        return x, X, False
    # Variance of the direction: its gradient (v_z, -v_x) / |v|^2 through the velocity's covariance.
    g = np.zeros(len(x))
    g[ix], g[iz] = vz / s2, -vx / s2
    var = math.radians(cfg.ekf.facing_std) ** 2 + float(g @ X @ g)
    # The gain moves r_y and its rate only; the covariance by the Joseph form (right for any gain).
    h = np.zeros(len(x))
    h[iry] = 1.0
    resid = gekf.wrap(math.atan2(vx, vz) - x[iry])
    # ekf.facing_inflate: a prediction more than that many stds off gets r_y's and its rate's rows and
    # columns scaled by one factor, so that it is exactly that many stds off (with
    # ekf.facing_inflate_reported only the previously reported candidate: widen).
    widened = False
    sigma = cfg.ekf.facing_inflate
    fast = math.sqrt(s2) > cfg.ekf.facing_inflate_speed      # ekf.facing_inflate_speed: only walking faster
    if widen and fast and sigma > 0 and resid * resid > sigma * sigma * (X[iry, iry] + var) and X[iry, iry] > 0:
        s = math.sqrt((resid * resid / (sigma * sigma) - var) / X[iry, iry])
        d = np.ones(len(x))
        d[iry] = d[m + iry] = s
        X = X * np.outer(d, d)
        widened = True
    S = float(h @ X @ h) + var
    k = np.zeros(len(x))
    for j in (iry, m + iry):
        k[j] = float(X[j] @ h) / S
    A = np.eye(len(x)) - np.outer(k, h)
    return x + k * resid, A @ X @ A.T + var * np.outer(k, k), widened


def realign(means, covs, walk, alive, cfg):
    """``candidates.realign_deg``: an alive candidate whose ``r_y`` is further than ``realign_deg`` from the
    direction of its smoothed walk (faster than ``realign_speed``) gets that direction, a rate of 0, the
    variance ``facing_std^2`` of ``r_y`` alone (its covariances and those of its rate with the rest zeroed);
    one that then stands within ``vicinity_deg`` and ``facing_position`` of an alive candidate not moved, or
    of a moved one in a lower slot, is merged (removed). Returns the means, covariances, moved and merged
    flags."""
    c = cfg.candidates
    names = gekf.free_names(cfg.state.free)
    K = len(means)
    if c.realign_deg <= 0 or not {"ry", "tx", "tz"} <= set(names):
        return means, covs, [False] * K, [False] * K
    iry, irate = names.index("ry"), len(names) + names.index("ry")
    means, covs = [m.copy() for m in means], [x.copy() for x in covs]
    moved = [False] * K
    for k in range(K):
        heading = math.atan2(walk[k][0], walk[k][1])
        if (alive[k] and math.hypot(*walk[k]) > c.realign_speed
                and abs(gekf.wrap(means[k][iry] - heading)) > math.radians(c.realign_deg)):
            moved[k] = True
            means[k][iry], means[k][irate] = heading, 0.0
            rate_var = covs[k][irate, irate]
            for i in range(len(means[k])):
                if i not in (iry, irate):
                    covs[k][irate, i] = covs[k][i, irate] = 0.0
                covs[k][iry, i] = covs[k][i, iry] = 0.0
            covs[k][iry, iry], covs[k][irate, irate] = math.radians(cfg.ekf.facing_std) ** 2, rate_var
    pos = [[m[names.index(x)] for x in ("tx", "ty", "tz") if x in names] for m in means]
    merged = [False] * K
    for k in range(K):
        for j in range(K):
            if not moved[k] or j == k or not alive[j] or (moved[j] and j > k):
                continue
            if (abs(gekf.wrap(means[k][iry] - means[j][iry])) <= math.radians(c.vicinity_deg)
                    and math.dist(pos[k], pos[j]) <= c.facing_position):
                merged[k] = True
    return means, covs, moved, merged


def walking_backwards(mean, cfg):
    """The chest faces away from the horizontal velocity at a speed above ``facing_speed``."""
    names = gekf.free_names(cfg.state.free)
    if cfg.candidates.facing_speed <= 0 or not {"ry", "tx", "tz"} <= set(names):
        return False
    m = len(names)
    ry, vx, vz = mean[names.index("ry")], mean[m + names.index("tx")], mean[m + names.index("tz")]
    return math.hypot(vx, vz) > cfg.candidates.facing_speed and math.sin(ry) * vx + math.cos(ry) * vz < 0


def horizontal_velocity(mean, cfg):
    """``(v_x, v_z)`` of a free state, ``None`` without ``tx``/``tz`` free."""
    names = gekf.free_names(cfg.state.free)
    if not {"tx", "tz"} <= set(names):
        return None
    m = len(names)
    return np.array([mean[m + names.index("tx")], mean[m + names.index("tz")]])


def facing_report(reported, alive, hist, means, walk, cfg, observed):
    """The facing tie-break: among the candidates whose translation is within ``facing_position``
    of the reported one's (and, with ``facing_ratio > 0``, whose mean criterion is within that
    ratio of its), the one
    whose ``r_y`` is nearest the direction of its smoothed velocity, while the reported one's
    smoothed speed is above ``facing_speed``; only candidates observed this frame take part."""
    names = gekf.free_names(cfg.state.free)
    c = cfg.candidates
    if c.walk_smoothing <= 0 or "ry" not in names or not {"tx", "tz"} <= set(names):
        return reported
    vals = [[h for h in hist[k] if h is not None] for k in range(len(alive))]
    if not vals[reported] or math.hypot(*walk[reported]) <= c.facing_speed:
        return reported
    best = sum(vals[reported]) / len(vals[reported])
    t_idx = [names.index(x) for x in ("tx", "ty", "tz") if x in names]
    near = [k for k in range(len(alive)) if alive[k] and vals[k] and observed[k]
            and (c.facing_ratio <= 0 or sum(vals[k]) / len(vals[k]) <= c.facing_ratio * best)
            and np.linalg.norm(means[k][t_idx] - means[reported][t_idx]) <= c.facing_position]
    if len(near) < 2:
        return reported
    i_ry = names.index("ry")
    err = [abs(gekf.wrap(means[k][i_ry] - math.atan2(walk[k][0], walk[k][1]))) for k in near]
    return near[int(np.argmin(err))]


def width_extrema(cam, mean, cfg):
    """Extrema of ``W_s(r_y)`` (A.4) over a 72-point grid at the state's other components."""
    grid = [-math.pi + 2 * math.pi * g / RY_GRID for g in range(RY_GRID)]
    q = gobs.full_state(mean, cfg.state.free)[:6]
    width = []
    for ry in grid:
        qq = q.copy()
        qq[1] = ry
        width.append(gp.shoulder(cam.f, cam.cx, cam.cy, cam.Q_cw, qq, cfg.model)[0])
    return gekf.extrema(width, grid)


def step(state, cam, m, H, W, cfg, head=0.0):
    """One frame for one target: ``(new state, output)``; ``head`` is the rise of the target's head
    top over the model's (``init.head_exponent``).

    ``m`` is the frame's matching (:func:`match`) covering every alive hypothesis'
    box. The output holds per slot ``criterion``, ``n_obs``, ``reason``, ``region``
    (set of pixels), ``box``, ``behind`` (occluded behind an occluder) and ``blind`` (an occluded
    hypothesis left to prediction only), and the ``reported`` slot.
    """
    free = cfg.state.free
    K = len(state["alive"])
    means, covs = [], []
    i_ty = _slot(cfg, "ty")
    height = state.get("height")
    turn = [_rate_slot(cfg, c) for c in ("ry", "tx", "tz")]
    for k in range(K):
        F, U = motion_of(state, k, cfg)
        x, X = gekf.predict(state["mean"][k], state["cov"][k], F, U)
        if cfg.ekf.turn_velocity and None not in turn:
            x, X = gekf.turn_velocity(x, X, *turn)
        # Unobserved on the last height_return_after frames: t_y returns towards the slot's mean
        # height (covariance as predicted).
        if (height is not None and i_ty is not None
                and state["unobserved"][k] >= cfg.ekf.height_return_after):
            x = x.copy()
            x[i_ty] = height[k] + cfg.ekf.height_return_unobserved * (x[i_ty] - height[k])
        means.append(x)
        covs.append(X)
    n = F.shape[0]
    crit, n_obs, reason, regions, boxes = [0.0] * K, [0] * K, [0] * K, [set()] * K, [None] * K
    behind, blind, widened = [False] * K, [False] * K, [False] * K
    for k in range(K):
        if not state["alive"][k]:
            continue
        points, _ = gregion.cubature(means[k], covs[k], n // 2, cfg.region.cubature_w0)
        box = hypothesis_box(cam, points, free, cfg.model, H, W)
        boxes[k] = box
        if box is None:
            reason[k] = 1
            continue
        widen = not cfg.ekf.facing_inflate_reported or k == state.get("reported")
        got = observe_hypothesis(cam, means[k], covs[k], box, m, cfg, W, widen, head)
        means[k], covs[k] = got["mean"], got["cov"]
        crit[k], n_obs[k], reason[k], regions[k] = got["criterion"], got["n_obs"], got["reason"], got["region"]
        behind[k], blind[k], widened[k] = got["behind"], got["blind"], got["widened"]
    # (14), (15): candidates.
    most = max(n_obs)   # candidates.observed_share of the target's best-observed candidate
    observed = [n_obs[k] > 0 and n_obs[k] >= cfg.candidates.observed_share * most for k in range(K)]
    i_ry = _slot(cfg, "ry")
    alive, over, hist = list(state["alive"]), list(state["over_count"]), [list(h) for h in state["history"]]
    inside = list(state["was_inside"])
    before = [m.copy() for m in means]
    if i_ry is not None:
        ext = [width_extrema(cam, means[k], cfg) for k in range(K)]
        means, covs, alive, inside, added, _ = gekf.mirror(means, covs, state["alive"], ext, state["was_inside"],
                                                          cfg.candidates.vicinity_deg, i_ry, i_ry + n // 2)
        for k in range(K):
            if added[k]:
                over[k], hist[k] = 0, []
    else:
        added = [False] * K
    # The smoothed walking velocity; an added candidate starts from its source's (the
    # alive slot of last frame with the same translation and velocity, (14) copies them).
    # An added candidate's "observed" flag is its source's too.
    walk = [np.asarray(w, dtype=np.float64).copy() for w in state["walk"]]
    source = [None] * K
    for k in range(K):
        if added[k]:
            keep = [i for i in range(n) if i not in (i_ry, i_ry + n // 2)]
            src = [j for j in range(K) if state["alive"][j] and not added[j]
                   and np.allclose(before[j][keep], means[k][keep], rtol=0, atol=1e-12)]
            source[k] = src[0] if src else None
    seen = [observed[k] if source[k] is None else observed[source[k]] for k in range(K)]
    # Frames in a row without observation (an added candidate continues its source's count).
    count = [state["unobserved"][k if source[k] is None else source[k]] for k in range(K)]
    unobserved = [0 if seen[k] and alive[k] else count[k] + 1 for k in range(K)]
    # The mean height: an added candidate starts from its source's; an exponential average of the
    # filtered t_y over observed frames.
    if height is not None and i_ty is not None:
        w = cfg.ekf.height_mean_weight
        height = [height[k] if source[k] is None else height[source[k]] for k in range(K)]
        height = [(1 - w) * height[k] + w * means[k][i_ty] if seen[k] and alive[k] else height[k]
                  for k in range(K)]
    a = cfg.candidates.walk_smoothing
    last_walk = [w.copy() for w in walk]
    for k in range(K):
        v = horizontal_velocity(means[k], cfg)
        if not alive[k] or v is None:
            walk[k] = np.zeros(2)
            continue
        if added[k]:   # the source's walk of the last frame (not this frame's, updated above for a lower slot)
            walk[k] = last_walk[source[k]].copy() if source[k] is not None else np.zeros(2)
        walk[k] = (1 - a) * walk[k] + a * v
    means, covs, moved, merged = realign(means, covs, walk, alive, cfg)
    for k in range(K):
        if merged[k]:   # removed: not seen this frame (the torch tracker counts after the candidate rules)
            alive[k], inside[k], unobserved[k] = False, False, count[k] + 1
    back = [walking_backwards(means[k], cfg) for k in range(K)]
    plausible_exists = any(alive[k] and not back[k] for k in range(K))
    # Elimination with the walking-direction rule: an implausible candidate counts as over the ratio.
    obs = [alive[k] and observed[k] and state["alive"][k] for k in range(K)]
    vals = [crit[k] for k in range(K) if obs[k]]
    best = min(vals) if vals else None
    removed = [False] * K
    for k in range(K):
        if not alive[k]:
            hist[k] = []
            continue
        if obs[k]:
            is_over = crit[k] > cfg.candidates.elim_ratio * best or (back[k] and plausible_exists)
            over[k] = over[k] + 1 if is_over else 0
            hist[k].append(crit[k])
        else:
            hist[k].append(None)
        hist[k] = hist[k][-cfg.candidates.elim_frames:]
        if over[k] >= cfg.candidates.elim_frames:
            removed[k], alive[k], over[k], hist[k] = True, False, 0, []
    # A candidate further than max_spread from the previous report (when that is still alive) has left
    # the person: removed (not seen this frame, as the torch tracker counts after the candidate rules).
    anchor = state.get("reported")
    stray = [False] * K
    if cfg.candidates.max_spread > 0 and anchor is not None and alive[anchor]:
        t_idx = [i for i in (_slot(cfg, c) for c in ("tx", "ty", "tz")) if i is not None]
        for k in range(K):
            if alive[k] and np.linalg.norm(means[k][t_idx] - means[anchor][t_idx]) > cfg.candidates.max_spread:
                removed[k], alive[k], unobserved[k], stray[k] = True, False, count[k] + 1, True
    inside = [inside[k] and alive[k] for k in range(K)]
    plausible_exists = any(alive[k] and not back[k] for k in range(K))
    eligible = [alive[k] and not (back[k] and plausible_exists) for k in range(K)]
    previous = state.get("reported") if cfg.candidates.keep_reported else None
    reported = gekf.reported(eligible, hist, previous)
    walk = [walk[k] if alive[k] else np.zeros(2) for k in range(K)]
    if any(eligible[k] and any(h is not None for h in hist[k]) for k in range(K)):
        reported = facing_report(reported, eligible, hist, means, walk, cfg, obs)
    # No eligible candidate observed this frame: the previous report stands (keep_reported).
    if previous is not None and eligible[previous] and not any(obs[k] and eligible[k] for k in range(K)):
        reported = previous
    new = {"mean": means, "cov": covs, "alive": alive, "was_inside": inside, "over_count": over, "history": hist,
           "reported": reported, "walk": walk, "unobserved": unobserved, "height": height}
    out = {"criterion": crit, "n_obs": n_obs, "reason": reason, "region": regions, "box": boxes,
           "reported": reported, "removed": [r or m for r, m in zip(removed, merged)], "behind": behind,
           "blind": blind, "realigned": moved, "strays": stray, "widened": widened}
    return new, out


def motion_of(state, k, cfg):
    """``(F, U)`` of slot ``k``: the acceleration stds are ``ekf.acc_rot`` and ``ekf.acc_trans`` and the
    ``t_y`` rate's factor ``ekf.vertical_rate_decay``, or ``ekf.acc_rot_unobserved``,
    ``ekf.acc_trans_unobserved`` and ``ekf.vertical_rate_decay_unobserved`` when the slot had no
    observation on the previous frame."""
    if state["unobserved"][k] == 0:
        return gekf.motion_model(cfg.state.free, cfg.ekf.acc_rot, cfg.ekf.acc_trans, cfg.ekf.vertical_rate_decay)
    return gekf.motion_model(cfg.state.free, cfg.ekf.acc_rot_unobserved, cfg.ekf.acc_trans_unobserved,
                             cfg.ekf.vertical_rate_decay_unobserved)


def roi_of(state, cam, cfg, H, W):
    """Half-open box holding every alive hypothesis' box at the prediction (where matching is needed)."""
    boxes = []
    for k in range(len(state["alive"])):
        if state["alive"][k]:
            F, U = motion_of(state, k, cfg)
            n = F.shape[0]
            x, X = gekf.predict(state["mean"][k], state["cov"][k], F, U)
            points, _ = gregion.cubature(x, X, n // 2, cfg.region.cubature_w0)
            b = hypothesis_box(cam, points, cfg.state.free, cfg.model, H, W)
            if b is not None:
                boxes.append(b)
    if not boxes:
        return (0, 0, 1, 1)
    return (min(b[0] for b in boxes), min(b[1] for b in boxes), max(b[2] for b in boxes) + 1,
            max(b[3] for b in boxes) + 1)


def track_frame(state, cam, prev, left, right, cfg):
    """Golden matching inside the hypotheses' boxes, then :func:`step`."""
    H, W = left.shape
    m = match(prev, left, right, cfg, roi_of(state, cam, cfg, H, W))
    return step(state, cam, m, H, W, cfg)


def state_of(mean, cov, alive, was_inside, over_count, history, history_valid, walk=None, reported=None,
             unobserved=None, height=None):
    """A target's state dict from per-slot arrays (e.g. one target of the torch tracker's state).

    ``unobserved``: per slot, frames in a row up to the last without observation (default: 0,
    all observed). ``height``: per slot, the mean height (default: none, no height return).
    """
    K = len(alive)
    walk = np.zeros((K, 2)) if walk is None else np.asarray(walk, dtype=np.float64)
    unobserved = [0] * K if unobserved is None else [int(c) for c in unobserved]
    return {"walk": [walk[k].copy() for k in range(K)], "unobserved": unobserved,
            "height": None if height is None else [float(h) for h in height],
            "reported": None if reported is None else int(reported),"mean": [np.asarray(mean[k], dtype=np.float64) for k in range(K)],
            "cov": [np.asarray(cov[k], dtype=np.float64) for k in range(K)],
            "alive": [bool(a) for a in alive], "was_inside": [bool(a) for a in was_inside],
            "over_count": [int(c) for c in over_count],
            "history": [[float(h) if ok else None for h, ok in zip(history[k], history_valid[k])]
                        if alive[k] else [] for k in range(K)]}
