"""Candidates of docs/method.md section 11, Eqs. (14)-(15): mirrored hypotheses about r_y.

The shoulder width ``W_s(r_y)`` at the predicted translation has local maxima
near frontal and back views and minima near side views. Near such an extremum
``M_t`` two headings explain the same width and the linearised filter follows
only one of them, so when the estimate leaves the vicinity of ``M_t`` the other
one becomes a new candidate (14); candidates whose criterion (15) stays much
worse than the best are eliminated.

Every target has ``K`` fixed slots (``cfg.candidates.max_candidates``) and a
bool ``alive`` mask ``(B, K)``; states are ``(B, K, n)`` (see :mod:`torchtrack.ekf`
for the free-state layout). What has to be kept between frames is one
:class:`CandidateTrack` of tensors. Angles are wrapped to ``(-pi, pi]``.

Per frame (docs/method.md section 2), after the EKF update, :func:`step_candidates`
composes the three rules:

1. :func:`mirror_candidates` -- new candidates by (14);
2. :func:`update_elimination` -- elimination on this frame's criteria (15);
3. :func:`reported_candidate` -- the candidate the target reports.

Example:
    >>> import math, torch
    >>> from torchtrack.config import Config
    >>> from torchtrack.ekf import GaussianState
    >>> cfg = Config()
    >>> grid = torch.linspace(-math.pi, math.pi, 361)[:-1]
    >>> width = (60 + 10 * torch.cos(2 * grid)).expand(1, 8, 360)   # maxima at 0 and pi
    >>> ext = extrema_of_width(width, grid)
    >>> ext.valid.sum(-1)[0, 0].item()
    4
    >>> mean = torch.zeros(1, 8, 8); mean[0, 0, 0] = math.radians(12)   # r_y of slot 0
    >>> state = GaussianState(mean, torch.eye(8).expand(1, 8, 8, 8))
    >>> track = new_track(torch.tensor([[True] + [False] * 7]))
    >>> track = track._replace(was_inside=track.alive.clone())          # inside last frame
    >>> out = step_candidates(state, track, ext, torch.ones(1, 8), track.alive, cfg)
    >>> out.track.alive[0, :3].tolist(), round(math.degrees(out.state.mean[0, 1, 0].item()), 3)
    ([True, True, False], -12.0)
"""
from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from torchtrack.config import Config
from torchtrack.ekf import GaussianState
from torchtrack.state import free_pose_names, pose_slot, rate_slot, wrap_angle

__all__ = [
    "Extrema",
    "CandidateTrack",
    "MirrorResult",
    "EliminationResult",
    "CandidateStep",
    "HEADING_STEPS",
    "heading_grid",
    "extrema_of_width",
    "nearest_extremum",
    "new_track",
    "mirror_candidates",
    "update_elimination",
    "explained_criterion",
    "reported_candidate",
    "walking_backwards",
    "well_observed",
    "realign",
    "smooth_walk",
    "inherit",
    "select_candidate",
    "step_candidates",
    "strays",
]


class Extrema(NamedTuple):
    """Local extrema of ``W_s(r_y)``, ``E`` fixed slots: ``ry``, ``is_max``, ``valid`` ``(..., E)``."""

    ry: Tensor
    is_max: Tensor
    valid: Tensor


class CandidateTrack(NamedTuple):
    """What the candidate rules keep between frames, per target and slot.

    Attributes:
        alive: ``(..., K)`` bool.
        was_inside: ``(..., K)`` bool, ``r^_y`` was in the vicinity of an extremum last frame.
        over_count: ``(..., K)`` int64, consecutive frames with ``C_k > elim_ratio x min_j C_j``.
        history: ``(..., K, L)`` criterion (15) of the last ``L = elim_frames`` frames, oldest first.
        history_valid: ``(..., K, L)`` bool, the entry holds a criterion.
        walk: ``(..., K, 2)`` the candidate's smoothed horizontal velocity (world X, Z; m/frame),
            an exponential average of its velocity with weight ``candidates.walk_smoothing``
            (:func:`smooth_walk`); ``None``: no walking direction (the facing tie-break of
            :func:`reported_candidate` is off).
    """

    alive: Tensor
    was_inside: Tensor
    over_count: Tensor
    history: Tensor
    history_valid: Tensor
    walk: Tensor | None = None


class MirrorResult(NamedTuple):
    """Result of :func:`mirror_candidates`, all ``(..., K)`` but ``state``.

    Attributes:
        state: states with the new candidates written into their slots.
        alive: alive mask including the new candidates.
        inside: ``was_inside`` for the next frame (False for new and dead slots).
        added: the slot received a new candidate this frame.
        source: for added slots the slot it was mirrored from, else -1.
        dropped: the candidate left the vicinity but no slot was free (no candidate added).
    """

    state: GaussianState
    alive: Tensor
    inside: Tensor
    added: Tensor
    source: Tensor
    dropped: Tensor


class EliminationResult(NamedTuple):
    """Result of :func:`update_elimination`: the updated track and the slots ``removed (..., K)``."""

    track: CandidateTrack
    removed: Tensor


class CandidateStep(NamedTuple):
    """Result of :func:`step_candidates`.

    Attributes:
        state: states after (14), ``(..., K, n)``.
        track: the track for the next frame.
        reported: ``(...)`` int64, slot of the reported candidate.
        added, dropped, removed: ``(..., K)`` bool, what happened this frame.
        source: ``(..., K)`` int64, for added slots the slot they were mirrored from, else -1.
    """

    state: GaussianState
    track: CandidateTrack
    reported: Tensor
    added: Tensor
    dropped: Tensor
    removed: Tensor
    source: Tensor


#: Headings on which ``W_s(r_y)`` is evaluated to find its extrema: 72 of them, 5 degrees apart.
HEADING_STEPS = 72


def heading_grid(dtype: torch.dtype | None = None, device: torch.device | str | None = None) -> Tensor:
    """``(HEADING_STEPS,)`` headings ``-pi, -pi + 5 deg, ..., pi - 5 deg`` (for :func:`extrema_of_width`).

    Example:
        >>> g = heading_grid(torch.float64)
        >>> len(g), round(math.degrees(float(g[1] - g[0])), 6), float(g[0]) == -math.pi
        (72, 5.0, True)
    """
    return torch.linspace(-math.pi, math.pi, HEADING_STEPS + 1, dtype=dtype, device=device)[:-1]


def extrema_of_width(width: Tensor, ry_grid: Tensor, max_extrema: int = 8,
                     periodic: bool = True) -> Extrema:
    """Local maxima and minima of ``W_s(r_y)`` sampled on an increasing ``r_y`` grid.

    A sample is a maximum when it is larger than its left neighbour and not
    smaller than its right one (minimum likewise), so a plateau counts once. The
    position is refined by the parabola through the three samples. The caller
    computes the samples with the person model at the predicted translation.

    Args:
        width: ``W_s`` samples ``(..., G)`` (typically ``(B, K, G)``).
        ry_grid: the ``r_y`` of the samples, ``(G,)`` or broadcastable to ``width``,
            increasing; with ``periodic`` a uniform grid over one full turn
            (the last sample's right neighbour is the first).
        max_extrema: ``E``, slots of the result (the first ``E`` extrema in grid
            order are kept; the stadium cross-section has 4 per turn).
        periodic: the grid covers a full turn; otherwise the end samples are
            never extrema.

    Returns:
        :class:`Extrema` with ``(..., min(E, G))`` tensors; ``ry`` wrapped to ``(-pi, pi]``.

    Example:
        >>> grid = torch.linspace(-math.pi, math.pi, 73)[:-1]
        >>> ext = extrema_of_width(torch.cos(2 * (grid - 0.1)), grid)
        >>> [round(v, 4) for v, ok in zip(ext.ry.tolist(), ext.valid.tolist()) if ok]
        [-3.0416, -1.4708, 0.1, 1.6708]
        >>> ext.is_max[ext.valid].tolist()
        [True, False, True, False]
    """
    if width.ndim < 1 or width.shape[-1] < 3:
        raise ValueError(f"width {tuple(width.shape)} must be (..., G) with G >= 3")
    G = width.shape[-1]
    if ry_grid.shape[-1] != G:
        raise ValueError(f"ry_grid {tuple(ry_grid.shape)} must end in G={G} like width")
    if max_extrema < 1:
        raise ValueError(f"max_extrema must be >= 1, got {max_extrema}")
    grid = ry_grid.to(width.dtype).expand_as(width)
    left, right = width.roll(1, -1), width.roll(-1, -1)
    is_max = (width > left) & (width >= right)
    is_min = (width < left) & (width <= right)
    is_ext = is_max | is_min
    if not periodic:
        ends = torch.zeros(G, dtype=torch.bool, device=width.device)
        ends[0] = ends[-1] = True
        is_ext = is_ext & ~ends

    curv = left - 2 * width + right
    safe = torch.where(curv != 0, curv, torch.ones_like(curv))
    offset = torch.where(curv != 0, 0.5 * (left - right) / safe, torch.zeros_like(curv))
    step = 0.5 * wrap_angle(grid.roll(-1, -1) - grid.roll(1, -1))
    ry = wrap_angle(grid + offset.clamp(-0.5, 0.5) * step)

    E = min(max_extrema, G)
    order = torch.argsort((~is_ext).to(torch.uint8), dim=-1, stable=True)[..., :E]
    return Extrema(ry.gather(-1, order), is_max.gather(-1, order), is_ext.gather(-1, order))


def nearest_extremum(ry: Tensor, extrema: Extrema) -> tuple[Tensor, Tensor, Tensor]:
    """The nearest valid extremum of each ``r_y (...)``: ``(M (...), distance (...), found (...))``.

    Distances are wrapped angles; where no extremum is valid ``found`` is False,
    ``M`` is 0 and the distance is ``inf``.
    """
    d = wrap_angle(ry.unsqueeze(-1) - extrema.ry).abs()
    d = torch.where(extrema.valid, d, torch.full_like(d, math.inf))
    dist, idx = d.min(-1)
    M = torch.where(extrema.valid.any(-1), extrema.ry.gather(-1, idx.unsqueeze(-1)).squeeze(-1),
                    torch.zeros_like(dist))
    return M, dist, extrema.valid.any(-1)


def new_track(alive: Tensor, elim_frames: int = 5, dtype: torch.dtype | None = None) -> CandidateTrack:
    """A track for the first frame: no history, nothing inside a vicinity.

    Args:
        alive: ``(..., K)`` bool, the initial candidates (docs/method.md section 12).
        elim_frames: ``L``, length of the criterion history (``cfg.candidates.elim_frames``).
        dtype: of the criterion history (default dtype).
    """
    if alive.dtype != torch.bool:
        raise TypeError(f"alive must be a bool tensor, got {alive.dtype}")
    dtype = dtype or torch.get_default_dtype()
    hist_shape = alive.shape + (elim_frames,)
    return CandidateTrack(
        alive=alive.clone(),
        was_inside=torch.zeros_like(alive),
        over_count=torch.zeros(alive.shape, dtype=torch.int64, device=alive.device),
        history=torch.zeros(hist_shape, dtype=dtype, device=alive.device),
        history_valid=torch.zeros(hist_shape, dtype=torch.bool, device=alive.device),
        walk=torch.zeros(alive.shape + (2,), dtype=dtype, device=alive.device),
    )


def mirror_candidates(state: GaussianState, alive: Tensor, extrema: Extrema, was_inside: Tensor,
                      cfg: Config) -> MirrorResult:
    """New candidates by Eq. (14).

    A candidate ``k`` whose ``r^_y`` was inside the vicinity (``cfg.candidates.vicinity_deg``)
    of its nearest local extremum last frame and is outside now spawns::

        r_y' = 2 M_t - r^_y      (14)
        r_y_dot' = -r^_y_dot     [choice]

    with the other components copied, written into the first free slot of its
    target (several at once fill free slots in slot order; when none is free the
    candidate is not added and ``dropped`` says so). The covariance is the same
    up to the mirror map ``x' = D x + c``, ``D = diag(-1 on r_y and its rate, 1 else)``:
    ``X' = D X D``, i.e. the same variances, and the cross-covariances of ``r_y``
    and its rate with the other components change sign **[choice]**.

    Args:
        state: ``mean (..., K, n)``, ``cov (..., K, n, n)``, the filtered states.
        alive: ``(..., K)`` bool.
        extrema: :class:`Extrema` ``(..., K, E)`` of ``W_s`` at each slot's predicted translation.
        was_inside: ``(..., K)`` bool, from the last frame's result (``inside``).
        cfg: configuration (``state.free``, ``candidates.vicinity_deg``).

    Returns:
        :class:`MirrorResult`.
    """
    i_ry, i_rate = pose_slot(cfg.state.free, "ry"), rate_slot(cfg.state.free, "ry")
    if i_ry is None:
        raise ValueError(f"candidates mirror r_y, which is not in state.free={list(cfg.state.free)}")
    n = 2 * len(free_pose_names(cfg.state.free))
    mean, cov = state.mean, state.cov
    if mean.shape[-1] != n or cov.shape[-2:] != (n, n) or mean.ndim < 2:
        raise ValueError(f"state mean {tuple(mean.shape)} / cov {tuple(cov.shape)} must be "
                         f"(..., K, {n}) / (..., K, {n}, {n}) for state.free={list(cfg.state.free)}")
    if alive.shape != mean.shape[:-1] or was_inside.shape != alive.shape:
        raise ValueError(f"alive {tuple(alive.shape)} and was_inside {tuple(was_inside.shape)} "
                         f"must be {tuple(mean.shape[:-1])}")
    if extrema.ry.shape[:-1] != alive.shape:
        raise ValueError(f"extrema {tuple(extrema.ry.shape)} must be {tuple(alive.shape)} + (E,)")
    cov = cov.expand(mean.shape + (n,))

    M, dist, found = nearest_extremum(mean[..., i_ry], extrema)
    inside = alive & found & (dist <= math.radians(cfg.candidates.vicinity_deg))
    leaving = alive & was_inside & found & ~inside

    free = ~alive
    rank_leave = leaving.cumsum(-1) - 1
    rank_free = free.cumsum(-1) - 1
    spawn = leaving & (rank_leave < free.sum(-1, keepdim=True))
    assign = (spawn.unsqueeze(-1) & free.unsqueeze(-2)
              & (rank_leave.unsqueeze(-1) == rank_free.unsqueeze(-2)))  # (..., src, dst)
    added = assign.any(-2)
    source = torch.where(added, assign.to(torch.uint8).argmax(-2), torch.full_like(rank_free, -1))

    sign = torch.ones(n, dtype=mean.dtype, device=mean.device)
    sign[i_ry] = sign[i_rate] = -1
    mirrored_mean = mean * sign
    mirrored_mean[..., i_ry] = wrap_angle(2 * M - mean[..., i_ry])
    mirrored_cov = cov * sign.unsqueeze(-1) * sign

    src = source.clamp(min=0)
    new_mean = torch.where(added.unsqueeze(-1),
                           mirrored_mean.gather(-2, src.unsqueeze(-1).expand_as(mean)), mean)
    new_cov = torch.where(added.unsqueeze(-1).unsqueeze(-1),
                          mirrored_cov.gather(-3, src[..., None, None].expand_as(cov)), cov)
    return MirrorResult(GaussianState(new_mean, new_cov), alive | added, inside, added, source,
                        leaving & ~spawn)


def update_elimination(track: CandidateTrack, criterion: Tensor, observed: Tensor,
                       cfg: Config, implausible: Tensor | None = None) -> EliminationResult:
    """Elimination by the criterion (15) **[choice]**.

    Among the alive candidates with a criterion this frame (``observed``), ``k``
    is over the ratio when ``C_k > elim_ratio x min_j C_j``; it is removed when it
    has been over for ``elim_frames`` consecutive frames. A frame where ``k`` has
    no criterion neither counts nor breaks the run. The best candidate is never
    over (``elim_ratio >= 1``), so a target always keeps one. Removed slots are
    cleared (counter, history, ``was_inside``) for reuse.

    Args:
        track: :class:`CandidateTrack` ``(..., K)``.
        criterion: Eq. (15) ``C (..., K)`` of this frame (:func:`torchtrack.ekf.update_information`).
        observed: ``(..., K)`` bool, the criterion is defined (``n_obs > 0``).
        cfg: configuration (``candidates.elim_frames``, ``candidates.elim_ratio``).
        implausible: optional ``(..., K)`` bool (:func:`walking_backwards`): such a
            candidate counts as over the ratio while another alive one is not implausible.

    Returns:
        :class:`EliminationResult` ``(track, removed)``.
    """
    alive = track.alive
    if criterion.shape != alive.shape or observed.shape != alive.shape:
        raise ValueError(f"criterion {tuple(criterion.shape)} and observed {tuple(observed.shape)} "
                         f"must be {tuple(alive.shape)} like alive")
    L = cfg.candidates.elim_frames
    if track.history.shape[-1] != L:
        raise ValueError(f"track history holds {track.history.shape[-1]} frames, "
                         f"candidates.elim_frames is {L}")
    obs = alive & observed
    C = torch.where(obs, criterion, torch.zeros_like(criterion))
    best = torch.where(obs, C, torch.full_like(C, math.inf)).amin(-1, keepdim=True)
    over = obs & (C > cfg.candidates.elim_ratio * best)
    if implausible is not None:
        over = over | (obs & implausible & (alive & ~implausible).any(-1, keepdim=True))
    count = torch.where(over, track.over_count + 1,
                        torch.where(obs, torch.zeros_like(track.over_count), track.over_count))
    removed = alive & (count >= L)
    alive = alive & ~removed

    history = torch.cat([track.history[..., 1:], C.to(track.history.dtype).unsqueeze(-1)], -1)
    history_valid = torch.cat([track.history_valid[..., 1:], obs.unsqueeze(-1)], -1)
    history_valid = history_valid & alive.unsqueeze(-1)
    history = torch.where(history_valid, history, torch.zeros_like(history))
    walk = None if track.walk is None else torch.where(alive.unsqueeze(-1), track.walk, 0)
    new = CandidateTrack(alive, track.was_inside & alive, torch.where(alive, count, 0),
                         history, history_valid, walk)
    return EliminationResult(new, removed)


def well_observed(n_obs: Tensor, share: float) -> Tensor:
    """``(..., K)`` bool: the candidate has observations this frame, at least ``share`` as many as its
    target's best-observed candidate **[choice]** (``candidates.observed_share``).

    Criterion (15) is a mean over a candidate's own observations: one that sees a few pixels of the
    person's edge (a prediction left beside the person, after an occlusion) can have a lower mean
    than one that sees the whole person, and would then be reported and have the other eliminated.
    Below the share a candidate counts as not observed: its criterion neither judges nor is judged
    (:func:`update_elimination`, :func:`reported_candidate`), and the frame counts as one without
    observation for it. ``share = 0``: any observation counts.

    Example:
        >>> well_observed(torch.tensor([[900, 9, 400, 0]]), 0.25).tolist()
        [[True, False, True, False]]
    """
    return (n_obs > 0) & (n_obs >= share * n_obs.amax(-1, keepdim=True))


def explained_criterion(criterion: Tensor, n_obs: Tensor, ry: Tensor, cost: float,
                        heading_deg: float) -> Tensor:
    """Criterion (15) over the observations of the best-observed rival **[choice]**
    (``candidates.unexplained_cost``, ``candidates.unexplained_heading``): ``(..., K)``.

    (15) is a mean over a candidate's own observations, so a hypothesis beside the person,
    whose model covers only part of the region, is judged on the pixels it does explain and
    can look as good as, or better than, the one that explains them all. A candidate's
    rivals are the candidates with observations whose heading ``r_y`` is within
    ``heading_deg`` of its own (itself included): among those, fewer observations mean a
    model that misses the person, while between headings further apart the model's own
    width makes the counts differ. With ``j`` the rival with the most observations
    ``n_j``, each of the ``n_j - n_k`` observations ``k`` lacks counts ``cost`` times
    ``C_j``::

        C'_k = (n_k C_k + cost C_j (n_j - n_k)) / n_j

    The rival's own mean sets the scale, because criteria differ tenfold between scenes
    (0.02 to 0.9 on the suite). The best-observed rival keeps its ``C``; where ``n_k = 0``
    the criterion stays 0 (no observation: it takes no part). ``cost = 0`` is (15) itself.

    Example:
        >>> C = torch.tensor([[0.5, 0.3, 0.1]], dtype=torch.float64)
        >>> ry = torch.tensor([[0.0, 0.1, 1.5]], dtype=torch.float64)    # slot 2: another heading
        >>> explained_criterion(C, torch.tensor([[100, 50, 10]]), ry, 2.0, 15.0).tolist()
        [[0.5, 0.65, 0.1]]
    """
    if cost <= 0:
        return criterion
    seen = n_obs > 0
    n = n_obs.to(criterion.dtype)
    d = wrap_angle(ry.unsqueeze(-1) - ry.unsqueeze(-2)).abs()                    # (..., K, K)
    rival = (d <= math.radians(heading_deg)) & seen.unsqueeze(-1) & seen.unsqueeze(-2)
    n_rival = torch.where(rival, n.unsqueeze(-2), torch.full_like(d, -1.0))
    j = n_rival.argmax(-1, keepdim=True)                                         # ties: the lower slot
    n_j = n.unsqueeze(-2).expand_as(d).gather(-1, j).squeeze(-1)
    c_j = criterion.unsqueeze(-2).expand_as(d).gather(-1, j).squeeze(-1)
    out = (n * criterion + cost * c_j * (n_j - n)) / n_j.clamp(min=1)
    return torch.where(seen, out, criterion)


def walking_backwards(state: GaussianState, cfg: Config) -> Tensor:
    """``(..., K)`` bool: the candidate's chest faces away from where it walks.

    **[choice]** (docs/method.md section 11) the model is symmetric front to back, so ``r_y`` and
    ``r_y + pi`` render alike and no observation of (11) tells them apart; both
    solve ``W_s(r_y) = W_s`` at initialisation. A walking person faces where they
    go: a candidate whose chest direction ``(sin r_y, cos r_y)`` (world X, Z) has a
    negative dot product with its horizontal velocity, at a speed above
    ``candidates.facing_speed`` (m/frame; 0 turns the rule off), is implausible.
    """
    names = free_pose_names(cfg.state.free)
    speed_min = cfg.candidates.facing_speed
    if speed_min <= 0 or not {"ry", "tx", "tz"} <= set(names):
        return torch.zeros(state.mean.shape[:-1], dtype=torch.bool, device=state.mean.device)
    m = len(names)
    ry = state.mean[..., names.index("ry")]
    vx = state.mean[..., m + names.index("tx")]
    vz = state.mean[..., m + names.index("tz")]
    speed = torch.sqrt(vx * vx + vz * vz)
    facing = torch.sin(ry) * vx + torch.cos(ry) * vz
    return (speed > speed_min) & (facing < 0)


def _translation(mean: Tensor, names: tuple[str, ...]) -> Tensor:
    """``(..., K, 3)`` or fewer: the free translation components of ``mean (..., K, n)``."""
    return mean[..., [names.index(x) for x in ("tx", "ty", "tz") if x in names]]


def _of_slot(x: Tensor, index: Tensor) -> Tensor:
    """``(..., 1, d)``: row ``index (...)`` of ``x (..., K, d)``."""
    return x.gather(-2, index[..., None, None].expand(index.shape + (1, x.shape[-1])))


def realign(state: GaussianState, walk: Tensor, alive: Tensor, cfg: Config) -> tuple[GaussianState, Tensor, Tensor]:
    """Candidates far from their walking direction set onto it: ``(state, realigned (..., K), merged (..., K))``
    **[choice]**.

    A person who turns on the spot (a U-turn) turns faster than the filter's rate follows, and once
    they walk again the walking direction observation (``ekf.facing_std``) pulls the heading back by
    a fifth of the difference a frame at most. A walking person faces where they go: a candidate
    whose heading ``r_y`` is more than ``candidates.realign_deg`` from the direction of its smoothed
    velocity ``walk``, at a smoothed speed above ``candidates.realign_speed``, gets that direction as
    ``r_y``, a rate of 0, the variance ``ekf.facing_std^2`` for ``r_y``, no covariance of ``r_y`` with
    anything and none of its rate with the rest (the rate's variance, the rest of the state and the
    criterion history are kept).
    Where another alive candidate already stands there (within ``candidates.vicinity_deg`` in ``r_y``
    and ``candidates.facing_position`` in translation; one not realigned, or a realigned one in a
    lower slot) the realigned one is a duplicate: ``merged`` marks it for removal.
    ``candidates.realign_deg = 0`` turns the rule off.
    """
    names = free_pose_names(cfg.state.free)
    none = torch.zeros(alive.shape, dtype=torch.bool, device=alive.device)
    c = cfg.candidates
    if c.realign_deg <= 0 or not {"ry", "tx", "tz"} <= set(names):
        return state, none, none
    m = len(names)
    iry, irate = names.index("ry"), m + names.index("ry")
    ry = state.mean[..., iry]
    w = walk.to(ry.dtype)
    heading = torch.atan2(w[..., 0], w[..., 1])
    moved = alive & (w.norm(dim=-1) > c.realign_speed) & (wrap_angle(ry - heading).abs() > math.radians(c.realign_deg))
    mean = state.mean.clone()
    mean[..., iry] = torch.where(moved, heading, ry)
    mean[..., irate] = torch.where(moved, 0, mean[..., irate])
    n = mean.shape[-1]
    cov = state.cov.expand(mean.shape + (n,))
    rot = torch.zeros(n, dtype=torch.bool, device=mean.device)
    rot[iry] = rot[irate] = True
    cross = (rot.unsqueeze(-1) ^ rot.unsqueeze(-2))
    cross[iry, :] = cross[:, iry] = True
    fresh = cov.masked_fill(cross, 0)
    fresh[..., iry, iry] = math.radians(cfg.ekf.facing_std) ** 2
    cov = torch.where(moved[..., None, None], fresh, cov)
    pos = _translation(mean, names)
    K = alive.shape[-1]
    close = ((wrap_angle(mean[..., iry].unsqueeze(-1) - mean[..., iry].unsqueeze(-2)).abs()
              <= math.radians(c.vicinity_deg))
             & ((pos.unsqueeze(-2) - pos.unsqueeze(-3)).norm(dim=-1) <= c.facing_position))      # (..., K, K)
    slot = torch.arange(K, device=alive.device)
    covers = (alive.unsqueeze(-2) & (~moved.unsqueeze(-2) | (slot.unsqueeze(-1) > slot))
              & (slot.unsqueeze(-1) != slot))
    merged = moved & (close & covers).any(-1)
    return GaussianState(mean, cov), moved & ~merged, merged


def _horizontal_velocity(state: GaussianState, cfg: Config) -> Tensor | None:
    """``(..., K, 2)`` velocity (world X, Z) of each candidate, ``None`` without ``tx``/``tz`` free."""
    names = free_pose_names(cfg.state.free)
    if not {"tx", "tz"} <= set(names):
        return None
    m = len(names)
    return torch.stack([state.mean[..., m + names.index("tx")], state.mean[..., m + names.index("tz")]], -1)


def inherit(values: Tensor, added: Tensor, source: Tensor) -> Tensor:
    """Per-slot ``values (..., K, *rest)`` with each slot added by (14) taking its source's.

    ``added``, ``source``: ``(..., K)`` (:class:`CandidateStep`); ``source`` is ignored where
    nothing was added.

    Example:
        >>> inherit(torch.tensor([[1, 2, 3]]), torch.tensor([[False, False, True]]),
        ...         torch.tensor([[-1, -1, 0]])).tolist()
        [[1, 2, 1]]
    """
    rest = (1,) * (values.dim() - source.dim())
    idx = source.clamp(min=0).view(source.shape + rest).expand_as(values)
    return torch.where(added.view(added.shape + rest), values.gather(source.dim() - 1, idx), values)


def smooth_walk(walk: Tensor, state: GaussianState, alive: Tensor, added: Tensor, source: Tensor,
                cfg: Config) -> Tensor:
    """The smoothed horizontal velocities ``(..., K, 2)`` after this frame **[choice]**.

    ``walk <- (1 - a) walk + a v`` with ``a = candidates.walk_smoothing`` and ``v`` the
    candidate's filtered velocity (world X, Z); a candidate added by (14) starts from
    the smoothed velocity of the one it was mirrored from (the same person; (14) copies
    the translation and its velocity), dead slots are zero. The filter's velocity of
    one frame is noisy in depth (its direction wanders by 20-30 degrees on the
    synthetic scenes); the average over about ``1 / a`` frames is not.

    Args:
        walk: ``(..., K, 2)`` from the last frame.
        state: ``(..., K, n)`` states after (14).
        alive, added: ``(..., K)`` bool; source: ``(..., K)`` slot an added one was mirrored from.
        cfg: configuration (``state.free``, ``candidates.walk_smoothing``).
    """
    v = _horizontal_velocity(state, cfg)
    if v is None:
        return torch.zeros_like(walk)
    walk = inherit(walk, added, source)
    a = cfg.candidates.walk_smoothing
    return torch.where(alive.unsqueeze(-1), (1 - a) * walk + a * v.to(walk.dtype), 0)


def _facing_tiebreak(index: Tensor, key: Tensor, alive: Tensor, state: GaussianState, walk: Tensor,
                     cfg: Config, observed: Tensor | None = None) -> Tensor:
    """Among the candidates (15) does not separate from ``index``, the one facing the walking direction."""
    names = free_pose_names(cfg.state.free)
    if "ry" not in names or not {"tx", "tz"} <= set(names):
        return index
    c = cfg.candidates
    pos = _translation(state.mean, names)
    best_key = key.gather(-1, index.unsqueeze(-1))
    best_pos = _of_slot(pos, index)
    tied = key <= c.facing_ratio * best_key if c.facing_ratio > 0 else torch.ones_like(alive)
    near = (alive & torch.isfinite(key) & tied
            & ((pos - best_pos).norm(dim=-1) <= c.facing_position))
    if observed is not None:
        near = near & observed
    best_walk = walk.gather(-2, index[..., None, None].expand(index.shape + (1, 2))).squeeze(-2)
    walking = best_walk.norm(dim=-1) > c.facing_speed
    heading = torch.atan2(walk[..., 0], walk[..., 1]).to(state.mean.dtype)
    err = wrap_angle(state.mean[..., names.index("ry")] - heading).abs()
    err = torch.where(near, err, torch.full_like(err, math.inf))
    use = walking & (near.sum(-1) > 1)
    return torch.where(use, err.argmin(-1), index)


def strays(state: GaussianState, alive: Tensor, previous: Tensor | None, cfg: Config) -> Tensor:
    """``(..., K)`` bool: alive candidates whose translation is further than ``candidates.max_spread``
    from that of the previously reported candidate.

    **[choice]** beyond the paper's candidate rules (14)-(15): the candidates of one target are
    hypotheses of one person's pose, which differ mostly in ``r_y``; one that stands metres from the
    reported one has left the person for something else (a wall, a passer-by) and would be
    reported there when its criterion (15) is the lowest, a jump no person makes in a frame. Only
    where the previous report is still alive (it is the anchor); 0 turns the rule off.

    Example:
        >>> import torch
        >>> from torchtrack.config import Config
        >>> cfg = Config().replace(**{"state.free": ["ry", "tx", "tz"]})
        >>> mean = torch.zeros(1, 3, 6)
        >>> mean[0, :, 2] = torch.tensor([3.0, 3.2, 5.5])      # t_z of three candidates, m
        >>> strays(GaussianState(mean, torch.eye(6).expand(1, 3, 6, 6)), torch.ones(1, 3, dtype=torch.bool),
        ...        torch.tensor([0]), cfg).tolist()
        [[False, False, True]]
    """
    none = torch.zeros_like(alive)
    names = free_pose_names(cfg.state.free)
    spread = cfg.candidates.max_spread
    if previous is None or spread <= 0 or not {"tx", "tz"} <= set(names):
        return none
    pos = _translation(state.mean, names)
    anchor = _of_slot(pos, previous)
    anchored = alive.gather(-1, previous.unsqueeze(-1))
    return alive & anchored & ((pos - anchor).norm(dim=-1) > spread)


def reported_candidate(track: CandidateTrack, implausible: Tensor | None = None,
                       previous: Tensor | None = None, state: GaussianState | None = None,
                       cfg: Config | None = None, observed: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """The reported candidate of each target: ``(index (...), found (...))``.

    The alive candidate with the lowest mean criterion over the last
    ``elim_frames`` frames (over the frames it has one); an alive candidate
    without any history comes after those with one; ties go to the lower slot.
    Candidates marked ``implausible`` (``(..., K)`` bool) are passed over while
    another alive one is not. ``found`` is False for a target with no alive
    candidate (index 0).

    **[choice]** With ``state`` and ``cfg`` given, a track with ``walk`` and
    ``candidates.walk_smoothing > 0``: the candidates standing on that one -- alive,
    a translation within ``facing_position`` of its (mirror candidates (14) of one
    person, which differ in ``r_y`` only) and, with ``candidates.facing_ratio > 0``,
    a mean criterion within that ratio of its (default 0: no criterion test, since
    near-equal small criteria have noisy ratios) -- are told apart by the walking direction: while the
    smoothed horizontal velocity of the best one is above ``facing_speed``, the one
    whose heading ``r_y`` is nearest the direction of its smoothed velocity is
    reported. With ``observed`` (``(..., K)`` bool) only the candidates observed this
    frame take part; with ``observed`` and ``previous``, a frame on which no eligible
    candidate was observed keeps ``previous`` when it is eligible (**[choice]**:
    without it the criterion's ranking would stand alone there, and the window's mean
    still moves as old entries drop out). A walking person faces where they go (the rule of
    :func:`walking_backwards`, here among mirror candidates a few tens of degrees
    apart, which (11) cannot tell apart near a side view: see
    docs/notes/2026-12-13-reported-candidate.md).
    """
    alive = track.alive
    if implausible is not None:
        alive = alive & ~(implausible & (alive & ~implausible).any(-1, keepdim=True))
    n = track.history_valid.sum(-1)
    mean = (track.history * track.history_valid).sum(-1) / n.clamp(min=1)
    key = torch.where(alive & (n > 0), mean, torch.full_like(mean, math.inf))
    fallback = alive.to(torch.uint8).argmax(-1)  # the first alive slot
    if previous is not None:
        prev_ok = alive.gather(-1, previous.unsqueeze(-1)).squeeze(-1)
        fallback = torch.where(prev_ok, previous, fallback)
    ranked = torch.isfinite(key).any(-1)
    index = torch.where(ranked, key.argmin(-1), fallback)
    if (state is not None and cfg is not None and track.walk is not None
            and cfg.candidates.walk_smoothing > 0):
        index = torch.where(ranked, _facing_tiebreak(index, key, alive, state, track.walk, cfg, observed),
                            index)
    if previous is not None and observed is not None:
        # A frame on which no candidate was observed says nothing new about which one is right
        # (the window's mean only moves by old entries dropping out): the report stands.
        unseen = ~(observed & alive).any(-1)
        index = torch.where(prev_ok & unseen, previous, index)
    return index, alive.any(-1)


def select_candidate(state: GaussianState, index: Tensor) -> GaussianState:
    """The states of slot ``index (...)`` from ``mean (..., K, n)``, ``cov (..., K, n, n)``."""
    n = state.mean.shape[-1]
    mean = state.mean.gather(-2, index[..., None, None].expand(index.shape + (1, n))).squeeze(-2)
    cov = state.cov.expand(state.mean.shape + (n,))
    cov = cov.gather(-3, index[..., None, None, None].expand(index.shape + (1, n, n))).squeeze(-3)
    return GaussianState(mean, cov)


def step_candidates(state: GaussianState, track: CandidateTrack, extrema: Extrema,
                    criterion: Tensor, observed: Tensor, cfg: Config,
                    previous: Tensor | None = None) -> CandidateStep:
    """The candidate rules of one frame, in the order of docs/method.md section 2.

    New candidates (14) first, then elimination on this frame's criteria (15) of
    the candidates that existed before (a new one has no criterion yet; its
    history starts empty), then the reported candidate (with the facing
    tie-break of :func:`reported_candidate`; the smoothed walking velocities are
    updated first, :func:`smooth_walk`).

    Args:
        state: filtered states ``(..., K, n)``.
        track: :class:`CandidateTrack` from the last frame (:func:`new_track` at first).
        extrema: :class:`Extrema` ``(..., K, E)``.
        criterion: ``(..., K)``, Eq. (15) of this frame's update.
        observed: ``(..., K)`` bool, the update had observations (``n_obs > 0``).
        cfg: configuration.
    """
    mir = mirror_candidates(state, track.alive, extrema, track.was_inside, cfg)
    fresh = mir.added
    cleared = CandidateTrack(
        alive=mir.alive,
        was_inside=mir.inside,
        over_count=torch.where(fresh, 0, track.over_count),
        history=torch.where(fresh.unsqueeze(-1), torch.zeros_like(track.history), track.history),
        history_valid=track.history_valid & ~fresh.unsqueeze(-1),
        walk=None if track.walk is None else smooth_walk(track.walk, mir.state, mir.alive, fresh,
                                                          mir.source, cfg),
    )
    est = mir.state
    merged = torch.zeros_like(mir.alive)
    if cleared.walk is not None:
        est, _, merged = realign(est, cleared.walk, cleared.alive, cfg)
        cleared = cleared._replace(alive=cleared.alive & ~merged, was_inside=cleared.was_inside & ~merged)
    backwards = walking_backwards(est, cfg)
    elim = update_elimination(cleared, criterion, observed & track.alive, cfg, backwards)
    stray = strays(est, elim.track.alive, previous, cfg)
    kept = elim.track._replace(alive=elim.track.alive & ~stray, was_inside=elim.track.was_inside & ~stray)
    keep = previous if cfg.candidates.keep_reported else None
    reported, _ = reported_candidate(kept, backwards, keep, est, cfg, observed & track.alive)
    return CandidateStep(est, kept, reported, mir.added, mir.dropped, elim.removed | merged | stray, mir.source)
