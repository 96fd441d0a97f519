"""The per-frame step of docs/method.md section 2: it composes the stages and nothing else.

For ``B`` targets x ``K`` candidate slots at once, frame ``t``:

matching (flow ``t-1 -> t``, disparity ``t``, once per sequence) -> predict (10)
-> window and prior (6), predicted observations (A.1)-(A.5) -> posterior (3),
region ``S_t`` -> shape observations (docs/method.md section 9) -> EKF update (11)-(13) ->
criterion (15), new candidates (14), elimination -> outputs.

Targets belong to sequences through ``seq (B,)``: the matching of a frame is
computed once per sequence and gathered by every target of it.

Example:
    >>> import torch
    >>> from torchtrack.config import Config
    >>> flags = describe_flags(torch.tensor([FLAG_NO_OBSERVATION | FLAG_NO_SHAPE]))
    >>> flags
    ['no_observation|no_shape']
"""
from __future__ import annotations

import contextlib
import math
from typing import Callable, ContextManager, NamedTuple

import torch
from torch import Tensor

from torchtrack import candidates as cand
from torchtrack import ekf, observation, occlusion, region, shape
from torchtrack.camera import Camera, check_camera, scale_world
from torchtrack.config import Config
from torchtrack.initialisation import head_rise, initialise
from torchtrack.matching import MatchResult, match
from torchtrack.rigid import scale_translation
from torchtrack.state import pose_slot, rate_slot, to_full, wrap_angle
from torchtrack.window import Window, gather_windows, hypothesis_window, size_groups

__all__ = [
    "FLAG_NO_OBSERVATION",
    "FLAG_OUT_OF_IMAGE",
    "FLAG_NO_SHAPE",
    "FLAG_ENDED",
    "FLAG_INCONSISTENT",
    "describe_flags",
    "TrackerState",
    "FrameOutput",
    "Motion",
    "start",
    "step",
    "sequence_roi",
    "Tracker",
    "StageTimer",
    "check_images",
]

FLAG_NO_OBSERVATION = 1  # no valid observation in the region: prediction only
FLAG_OUT_OF_IMAGE = 2    # the predicted target is outside the image: prediction only
FLAG_NO_SHAPE = 4        # shape not observed (failed region, occlusion, merged persons)
FLAG_ENDED = 8           # the target's sequence has ended: state frozen
FLAG_INCONSISTENT = 16   # occluded, and the region's observations contradict the prediction: prediction only
FLAG_NAMES = {FLAG_NO_OBSERVATION: "no_observation", FLAG_OUT_OF_IMAGE: "out_of_image",
              FLAG_NO_SHAPE: "no_shape", FLAG_ENDED: "ended", FLAG_INCONSISTENT: "inconsistent"}


def describe_flags(flags: Tensor) -> list[str]:
    """Readable names of per-target flag bits, ``'|'``-joined (``''`` when none)."""
    out = []
    for value in flags.reshape(-1).tolist():
        out.append("|".join(name for bit, name in FLAG_NAMES.items() if value & bit))
    return out


class TrackerState(NamedTuple):
    """What one frame hands to the next.

    Attributes:
        est: filtered free states ``(B, K, n)`` and covariances.
        track: candidate bookkeeping (:class:`torchtrack.candidates.CandidateTrack`).
        reported: ``(B,)`` slot of the reported candidate.
        unobserved: ``(B, K)`` int, frames in a row up to this one on which the slot's
            hypothesis had no observation (0: observed on this frame; a candidate added by (14)
            takes its source's). The next prediction of a slot with a count uses
            ``ekf.acc_rot_unobserved``, ``ekf.acc_trans_unobserved`` and
            ``ekf.vertical_rate_decay_unobserved``, and from ``ekf.height_return_after`` frames on
            it returns ``t_y`` towards the mean height (``ekf.height_return_unobserved``).
            ``None``: every slot counts as observed.
        height: ``(B, K)`` the slot's mean height, an exponential average of its filtered
            ``t_y`` over the frames it was observed (``ekf.height_mean_weight``; a candidate
            added by (14) starts from its source's). ``None``: no mean height.
    """

    est: ekf.GaussianState
    track: cand.CandidateTrack
    reported: Tensor
    unobserved: Tensor | None = None
    height: Tensor | None = None


class FrameOutput(NamedTuple):
    """Per-frame results for every target and candidate.

    Attributes:
        state: ``(B, K, 12)`` full states (the layout of docs/method.md section 4.3).
        cov: ``(B, K, n, n)`` covariances of the free states.
        criterion: ``(B, K)`` Eq. (15) (0 where nothing was observed); the elimination and the
            report compare it over the best-observed rival's observations
            (:func:`torchtrack.candidates.explained_criterion`).
        alive: ``(B, K)`` bool.
        reported: ``(B,)`` slot of the reported candidate.
        flags: ``(B,)`` int bit set (``FLAG_*``) of the reported candidate. On the initial frame
            (frame 1), ``FLAG_NO_OBSERVATION`` marks a target whose initialisation failed
            (``Initialisation.ok`` False; its ``alive`` is all False): it has no track.
        shape_reason: ``(B, K)`` int8 (0 used; see :mod:`torchtrack.shape`).
        n_obs: ``(B, K)`` number of scalar observations used.
        region: ``(B, K, Hc, Wc)`` bool ``S_t`` in window coordinates (the largest window of
            the frame; smaller ones are padded with ``False`` at their right and bottom).
        window_x0, window_y0: ``(B, K)`` where each window sits in the image.
        shape_obs: ``(B, K, 3)`` the observed ``[W_s, p_B]`` (valid where ``shape_reason == 0``).
        posterior: ``(B, K, Hc, Wc)`` float posterior (3) in window coordinates like ``region``
            (``region == posterior > t_T``); NaN where it was not evaluated (outside the
            hypothesis' window in the image, dead slots, the initial frame).
    """

    state: Tensor
    cov: Tensor
    criterion: Tensor
    alive: Tensor
    reported: Tensor
    flags: Tensor
    shape_reason: Tensor
    n_obs: Tensor
    region: Tensor
    window_x0: Tensor
    window_y0: Tensor
    shape_obs: Tensor
    posterior: Tensor | None = None

    def region_mask(self, image_size: tuple[int, int], slot: Tensor | None = None) -> Tensor:
        """``(B, H, W)`` bool region of the reported (or given) candidate in image coordinates."""
        H, W = image_size
        B, K, hc, wc = self.region.shape
        idx = self.reported if slot is None else slot
        b = torch.arange(B, device=idx.device)
        reg, x0, y0 = self.region[b, idx], self.window_x0[b, idx], self.window_y0[b, idx]
        out = torch.zeros(B, H, W, dtype=torch.bool, device=reg.device)
        v = (y0[:, None, None] + torch.arange(hc, device=reg.device)[None, :, None]).expand_as(reg)
        u = (x0[:, None, None] + torch.arange(wc, device=reg.device)[None, None, :]).expand_as(reg)
        # Windows smaller than the output's (hypotheses grouped by size) are padded: the
        # padding may fall outside the image and is never written.
        ok = reg & (v < H) & (u < W)
        out[b[:, None, None].expand_as(reg)[ok], v[ok], u[ok]] = True
        return out


def check_images(where: str, *images: Tensor) -> None:
    """Raise ``ValueError`` naming ``where`` for images that are not finite ``(S, H, W)`` float."""
    for img in images:
        if not isinstance(img, Tensor) or img.dim() != 3 or not img.is_floating_point():
            raise ValueError(f"{where}: images must be float tensors (S, H, W), got "
                             f"{getattr(img, 'dtype', type(img))} {tuple(getattr(img, 'shape', ()))}")
        if not torch.isfinite(img).all():
            raise ValueError(f"{where}: an input image holds NaN or infinite values")


StageTimer = Callable[[str], ContextManager]
"""``name -> context manager`` wrapped around each stage of a frame (for profiling).

The names are ``matching``, ``prior`` (window and prior (6)), ``observation``
(predicted ``h_i``, ``H_i``), ``region`` (posterior (3) and ``S_t``), ``features``
(shape observations, section 9) and ``ekf`` (gate, update (11)-(13), candidates (14)-(15)).
"""

_NO_TIMER = contextlib.nullcontext()


def _stage(timer: StageTimer | None, name: str) -> ContextManager:
    return _NO_TIMER if timer is None else timer(name)


_COMPILED_STAGES: dict[str, Callable] = {}  # torch.compile'd stages, made on first use


def _stages(compiled: bool) -> tuple[Callable, Callable]:
    """``(prior, posterior)``: the region stages, eager or through ``torch.compile``.

    Both are elementwise maths over ``(N, P, Hc, Wc)``, which the compiler fuses
    (one pass instead of dozens of full-size temporaries); ``dynamic=True`` keeps
    one graph over batch and window sizes. The compiled ones agree to float32
    rounding (about 1e-7), not bit for bit.
    """
    if not compiled:
        return region.prior, region.posterior
    if not _COMPILED_STAGES:
        _COMPILED_STAGES["prior"] = torch.compile(region.prior, dynamic=True)
        _COMPILED_STAGES["posterior"] = torch.compile(region.posterior, dynamic=True)
    return _COMPILED_STAGES["prior"], _COMPILED_STAGES["posterior"]


def _window_observations(m: MatchResult, seq: Tensor, window: Window):
    """Observed ``(u, v, d)``, validity and variances gathered into the windows.

    Each map is gathered by itself (packing the frame's maps first would copy them all).
    """
    flow, disp, var_flow, var_disp, flow_valid, disp_valid = gather_windows(
        (m.flow, m.disp, m.var_flow, m.var_disp, m.flow_valid, m.disp_valid), seq, window)
    obs = torch.cat([flow, disp.unsqueeze(-1)], -1)
    var = torch.cat([var_flow, var_disp.unsqueeze(-1)], -1)
    return obs, torch.stack([flow_valid, flow_valid, disp_valid], -1), var


def sequence_roi(window: Window, alive: Tensor, seq: Tensor, num_sequences: int) -> Tensor:
    """``(S, 4)`` half-open boxes ``x0, y0, x1, y1`` holding every alive hypothesis' window.

    The matching of a sequence is only needed there (the prior is zero elsewhere).
    A sequence with nothing to look at gets the one-pixel box ``(0, 0, 1, 1)``.
    """
    use = window.inside & alive[..., None, None]
    u, v = window.uv[..., 0], window.uv[..., 1]
    big = torch.full_like(u, 1e9)
    per_target = torch.stack([
        torch.where(use, u, big).flatten(1).amin(1), torch.where(use, v, big).flatten(1).amin(1),
        torch.where(use, u + 1, -big).flatten(1).amax(1), torch.where(use, v + 1, -big).flatten(1).amax(1)], -1)
    init = torch.tensor([1e9, 1e9, -1e9, -1e9], dtype=u.dtype, device=u.device).expand(num_sequences, 4)
    lo = init[:, :2].scatter_reduce(0, seq[:, None].expand(-1, 2), per_target[:, :2], "amin")
    hi = init[:, 2:].scatter_reduce(0, seq[:, None].expand(-1, 2), per_target[:, 2:], "amax")
    roi = torch.cat([lo, hi], -1)
    empty = (roi[:, 2] <= roi[:, 0]) | (roi[:, 3] <= roi[:, 1])
    unit = torch.tensor([0.0, 0.0, 1.0, 1.0], dtype=u.dtype, device=u.device)
    return torch.where(empty[:, None], unit, roi).long()


class Motion(NamedTuple):
    """The motion model (9) of :func:`torchtrack.ekf.motion_model`: ``F``, ``U`` ``(n, n)``, and the
    ``F``, ``U`` of a hypothesis that had no observation on the previous frame (``unobserved=True``;
    ``None``: the same as observed)."""

    F: Tensor
    U: Tensor
    F_unobserved: Tensor | None = None
    U_unobserved: Tensor | None = None


def step(state: TrackerState, cam: Camera, matcher: Callable[[Tensor | None], MatchResult],
         image_size: tuple[int, int], seq: Tensor, cfg: Config, motion: Motion,
         active: Tensor | None = None, num_sequences: int | None = None,
         timer: StageTimer | None = None, compiled: bool = False,
         head: Tensor | None = None) -> tuple[TrackerState, FrameOutput]:
    """One frame of docs/method.md section 2 for all targets and candidates.

    Args:
        state: the previous frame's :class:`TrackerState`.
        cam: ``(B,)`` cameras, one per target.
        matcher: ``roi (S, 4) or None -> MatchResult`` of the frame for the ``S`` sequences
            (:func:`torchtrack.matching.match` on the frame's images); it is called once, with
            the boxes where the targets' priors can be non-zero.
        image_size: ``(H, W)``.
        seq: ``(B,)`` long, the sequence of each target.
        cfg: configuration.
        motion: :class:`Motion`; slots not observed on the previous frame (``state.unobserved``) are
            predicted with its ``F_unobserved`` and ``U_unobserved``.
        active: ``(B,)`` bool, targets whose sequence has this frame (others are frozen).
        num_sequences: ``S`` (default ``seq.max() + 1``).
        timer: optional :data:`StageTimer` around each stage (``None``: no cost).
        compiled: run the prior and the posterior through ``torch.compile`` (see :func:`_stages`).
        head: optional ``(B,)`` rise of each target's head top over the model's
            (:func:`torchtrack.initialisation.head_rise`, ``init.head_exponent``).

    Returns:
        the next :class:`TrackerState` and this frame's :class:`FrameOutput`.
    """
    B, K, n = state.est.mean.shape
    pred = _predict(state, motion, cfg)
    # Only alive candidates of running sequences are observed: gather them into a batch of
    # N hypotheses (one host sync per frame), then scatter the results back into the K slots.
    work = state.track.alive if active is None else state.track.alive & active[:, None]
    idx = work.flatten().nonzero().squeeze(1)
    S = int(seq.max()) + 1 if num_sequences is None else num_sequences
    got = None
    if idx.numel():
        b_of = idx // K
        blind = (torch.zeros(idx.shape, dtype=torch.bool, device=idx.device) if state.unobserved is None
                 else state.unobserved.reshape(B * K)[idx] > 0)
        got = _observe_and_update(
            ekf.GaussianState(pred.mean.reshape(B * K, n)[idx, None], pred.cov.reshape(B * K, n, n)[idx, None]),
            blind[:, None], cam.index(b_of), seq[b_of], matcher, image_size, S, cfg, timer, compiled,
            None if head is None else head[b_of])
    obs = _scatter(got, idx, pred, B, K)
    with _stage(timer, "ekf"):
        widen = None if not cfg.ekf.facing_inflate_reported else (
            torch.arange(K, device=work.device) == state.reported[:, None])
        obs = obs._replace(est=_walking_direction(obs.est, obs.n_obs > 0, work, widen, cfg))
        nxt = _candidates(state, obs, cam, cfg)
    if active is not None:
        nxt = _keep_ended(state, nxt, ~active)
    out = FrameOutput(
        state=to_full(nxt.est.mean, cfg.state.free), cov=nxt.est.cov, criterion=obs.criterion,
        alive=nxt.track.alive, reported=nxt.reported, flags=_flags(obs, nxt.reported, active),
        shape_reason=obs.reason, n_obs=obs.n_obs, region=obs.region, window_x0=obs.x0, window_y0=obs.y0,
        shape_obs=obs.shape_obs, posterior=obs.posterior)
    return nxt, out


def _predict(state: TrackerState, motion: Motion, cfg: Config) -> ekf.GaussianState:
    """(10) prediction; a hypothesis unobserved on the previous frame with its own model, and
    after a few such frames with its height returning towards its mean."""
    F, U = motion.F, motion.U
    if motion.F_unobserved is not None and state.unobserved is not None:
        seen = (state.unobserved == 0)[..., None, None]
        F, U = torch.where(seen, F, motion.F_unobserved), torch.where(seen, U, motion.U_unobserved)
    pred = ekf.predict(state.est, F, U)
    slots = [rate_slot(cfg.state.free, c) for c in ("ry", "tx", "tz")]
    if cfg.ekf.turn_velocity and None not in slots:
        pred = ekf.turn_velocity(pred, *slots)
    iy = pose_slot(cfg.state.free, "ty")
    if state.height is not None and state.unobserved is not None and iy is not None:
        pred = ekf.return_to_level(pred, iy, state.height, cfg.ekf.height_return_unobserved,
                                   state.unobserved >= cfg.ekf.height_return_after)
    return pred


# The value of a field of _Observed for a hypothesis that was not observed (dead slot, ended
# sequence): (fill, dtype (None: the state's), trailing shape when nothing at all was observed).
_UNOBSERVED = {"criterion": (0, None, ()), "n_obs": (0, torch.long, ()), "reason": (0, torch.int8, ()),
               "shape_obs": (0, None, (3,)), "shape_used": (False, torch.bool, ()),
               "inconsistent": (False, torch.bool, ()), "in_image": (False, torch.bool, ()),
               "x0": (0, torch.long, ()), "y0": (0, torch.long, ()), "region": (False, torch.bool, (1, 1)),
               "posterior": (math.nan, None, (1, 1))}


def _scatter(got: "_Observed | None", idx: Tensor, pred: ekf.GaussianState, B: int, K: int) -> "_Observed":
    """The ``(B, K, ...)`` results of every slot: the observed hypotheses' (``got``, at the flat slots
    ``idx``), the prediction and the values of :data:`_UNOBSERVED` for the others."""
    n = pred.mean.shape[-1]
    mean, cov = pred.mean.reshape(B * K, n).clone(), pred.cov.reshape(B * K, n, n).clone()
    if got is not None:
        mean[idx], cov[idx] = got.est.mean[:, 0], got.est.cov[:, 0]
    fields = {}
    for name, (fill, dtype, rest) in _UNOBSERVED.items():
        src = None if got is None else getattr(got, name)[:, 0]
        rest = rest if src is None else tuple(src.shape[1:])
        out = torch.full((B * K,) + rest, fill, dtype=dtype or mean.dtype, device=mean.device)
        if src is not None:
            out[idx] = src
        fields[name] = out.reshape((B, K) + rest)
    return _Observed(ekf.GaussianState(mean.reshape(B, K, n), cov.reshape(B, K, n, n)), **fields)


def _walking_direction(est: ekf.GaussianState, observed: Tensor, work: Tensor, widen: Tensor | None,
                       cfg: Config) -> ekf.GaussianState:
    """The walking direction observes ``r_y`` of the ``observed`` ``(B, K)`` slots, after (11) and outside
    criterion (15) (docs/method.md section 10); its gain moves ``r_y`` and its rate only (the translation
    is the pixels' to say). With ``ekf.facing_inflate`` the rotation's variance is widened first, in the
    slots ``widen`` (``None``: all). ``r_y`` of the slots ``work`` is wrapped to ``(-pi, pi]``."""
    fo = observation.observe_facing(est.mean, est.cov, cfg)
    facing = fo.valid & observed
    rotation = _rotation_components(cfg, est.mean)
    widened = facing if widen is None else facing & widen
    if cfg.ekf.facing_inflate > 0 and cfg.ekf.facing_inflate_speed > 0:
        widened = widened & (_horizontal_speed(est.mean, cfg) > cfg.ekf.facing_inflate_speed)
    wide = ekf.inflate_to_innovation(est, fo.jac, fo.var, fo.residual, widened, rotation, cfg.ekf.facing_inflate)
    est = ekf.update_restricted(wide, fo.jac, fo.var, fo.residual, facing, rotation)
    ry = pose_slot(cfg.state.free, "ry")
    if ry is None:
        return est
    mean = est.mean.clone()
    mean[..., ry] = torch.where(work, wrap_angle(mean[..., ry]), mean[..., ry])
    return ekf.GaussianState(mean, est.cov)


def _candidates(state: TrackerState, obs: "_Observed", cam: Camera, cfg: Config) -> TrackerState:
    """(14), (15): new candidates, elimination and the reported one; the slots' counts of frames
    without observation and their mean heights follow."""
    est, observed = obs.est, cand.well_observed(obs.n_obs, cfg.candidates.observed_share)
    ry = pose_slot(cfg.state.free, "ry")
    heading = torch.zeros_like(obs.criterion) if ry is None else est.mean[..., ry]   # fixed r_y: all rivals
    criterion = cand.explained_criterion(obs.criterion, obs.n_obs, heading,
                                         cfg.candidates.unexplained_cost, cfg.candidates.unexplained_heading)
    if ry is not None:
        grid = cand.heading_grid(est.mean.dtype, est.mean.device)
        extrema = cand.extrema_of_width(observation.ry_width_curve(cam, est.mean, cfg, grid), grid)
        cs = cand.step_candidates(est, state.track, extrema, criterion, observed, cfg, state.reported)
        est, track, reported = cs.state, cs.track, cs.reported
        seen = cand.inherit(observed, cs.added, cs.source)
        unobserved, height = [None if t is None else cand.inherit(t, cs.added, cs.source)
                              for t in (state.unobserved, state.height)]
    else:
        track = cand.update_elimination(state.track, criterion, observed & state.track.alive, cfg).track
        reported = cand.reported_candidate(track)[0]
        seen, unobserved, height = observed, state.unobserved, state.height
    seen = seen & track.alive
    if unobserved is not None:
        unobserved = torch.where(seen, 0, unobserved + 1)
    iy = pose_slot(cfg.state.free, "ty")
    if height is not None and iy is not None:
        height = ekf.update_level(height, est.mean[..., iy], cfg.ekf.height_mean_weight, seen)
    return TrackerState(est, track, reported, unobserved, height)


def _keep_ended(old: TrackerState, new: TrackerState, keep: Tensor) -> TrackerState:
    """Targets whose sequence has ended (``keep (B,)``) keep their last state."""
    def pick(a: Tensor | None, b: Tensor | None) -> Tensor | None:
        return None if b is None else torch.where(keep.view((-1,) + (1,) * (b.dim() - 1)), a, b)

    est = ekf.GaussianState(pick(old.est.mean, new.est.mean), pick(old.est.cov, new.est.cov))
    track = cand.CandidateTrack(*(pick(a, b) for a, b in zip(old.track, new.track)))
    return TrackerState(est, track, pick(old.reported, new.reported), pick(old.unobserved, new.unobserved),
                        pick(old.height, new.height))


def _flags(obs: "_Observed", reported: Tensor, active: Tensor | None) -> Tensor:
    """``(B,)`` the ``FLAG_*`` bits of each target's reported candidate."""
    b = torch.arange(reported.shape[0], device=reported.device)
    flags = torch.where(obs.n_obs[b, reported] == 0, FLAG_NO_OBSERVATION, 0)
    flags = flags | torch.where(~obs.in_image[b, reported], FLAG_OUT_OF_IMAGE, 0)
    flags = flags | torch.where(~obs.shape_used[b, reported], FLAG_NO_SHAPE, 0)
    flags = flags | torch.where(obs.inconsistent[b, reported], FLAG_INCONSISTENT, 0)
    if active is not None:
        flags = flags | torch.where(~active, FLAG_ENDED, 0)
    return flags


class _Observed(NamedTuple):
    """Per-hypothesis results of one frame's observation and update, leading dims ``(N, 1)``."""

    est: ekf.GaussianState
    criterion: Tensor
    n_obs: Tensor
    region: Tensor
    x0: Tensor
    y0: Tensor
    reason: Tensor
    shape_obs: Tensor
    shape_used: Tensor
    in_image: Tensor
    posterior: Tensor | None = None
    inconsistent: Tensor | None = None


def _observe_and_update(pred: ekf.GaussianState, blind: Tensor, cam: Camera, seq: Tensor,
                        matcher: Callable[[Tensor | None], MatchResult], image_size: tuple[int, int],
                        num_sequences: int, cfg: Config, timer: StageTimer | None = None,
                        compiled: bool = False, head: Tensor | None = None) -> _Observed:
    """Window, matching, prior, predicted observations, region, shape and EKF update of hypotheses.

    The matching runs once for all; the per-pixel stages run per group of hypotheses of
    similar window size (:func:`torchtrack.window.size_groups`), each group in a window of
    its own size, and the results are put back in the hypotheses' order. ``blind`` ``(N, K)``
    bool marks the hypotheses that had no observation on the previous frame
    (:func:`torchtrack.occlusion.inconsistent`).
    """
    H, W = image_size
    # Windows; the matching (once per sequence) only where some prior can be > 0.
    with _stage(timer, "prior"):
        win = hypothesis_window(cam, pred.mean, pred.cov, cfg, (H, W))
    everyone = torch.ones(pred.mean.shape[:2], dtype=torch.bool, device=pred.mean.device)
    with _stage(timer, "matching"):
        m = matcher(sequence_roi(win, everyone, seq, num_sequences))
    groups = size_groups(win, cfg.region.window_fill)
    if len(groups) == 1:
        return _observe_window(pred, blind, cam, seq, m, win, W, cfg, timer, compiled, head)
    parts = []
    for g in groups:
        pg = ekf.GaussianState(pred.mean[g], pred.cov[g])
        cg = cam.index(g)
        with _stage(timer, "prior"):
            wg = hypothesis_window(cg, pg.mean, pg.cov, cfg, (H, W))
        parts.append(_observe_window(pg, blind[g], cg, seq[g], m, wg, W, cfg, timer, compiled,
                                     None if head is None else head[g]))
    return _merge_groups(parts, groups)


def _merge_groups(parts: list[_Observed], groups: list[Tensor]) -> _Observed:
    """One :class:`_Observed` in the hypotheses' order from the groups' (windows padded to the largest)."""
    inverse = torch.argsort(torch.cat(groups))
    hc = max(p.region.shape[-2] for p in parts)
    wc = max(p.region.shape[-1] for p in parts)

    def padded(t: Tensor, value) -> Tensor:
        return torch.nn.functional.pad(t, (0, wc - t.shape[-1], 0, hc - t.shape[-2]), value=value)

    def joined(get) -> Tensor:
        return torch.cat([get(p) for p in parts])[inverse]

    est = ekf.GaussianState(joined(lambda p: p.est.mean), joined(lambda p: p.est.cov))
    fields = {name: joined(lambda p, name=name: getattr(p, name))
              for name in ("criterion", "n_obs", "x0", "y0", "reason", "shape_obs", "shape_used", "in_image",
                           "inconsistent")}
    region_ = joined(lambda p: padded(p.region, False))
    posterior = joined(lambda p: padded(p.posterior, math.nan))
    return _Observed(est=est, region=region_, posterior=posterior, **fields)


def _observe_window(pred: ekf.GaussianState, blind: Tensor, cam: Camera, seq: Tensor, m: MatchResult, win: Window,
                    W: int, cfg: Config, timer: StageTimer | None, compiled: bool,
                    head: Tensor | None = None) -> _Observed:
    """Prior, predicted observations, region, shape and EKF update of hypotheses in their windows.

    ``m`` is the frame's matching; ``W`` the image width (the uniform background's ranges
    scale with it).
    """
    # Prior (6), predicted observations (A.1)-(A.5).
    prior_fn, posterior_fn = _stages(compiled)
    with _stage(timer, "prior"):
        pri = prior_fn(cam, pred.mean, pred.cov, win, cfg)
    with _stage(timer, "observation"):
        pix = observation.predict_pixels(cam, pred.mean, win, cfg)
    # (3)-(8) posterior and the region S_t.
    with _stage(timer, "region"):
        obs, obs_valid, obs_var = _window_observations(m, seq, win)
        a, b = region.uniform_ranges(cfg, W)
        lik_var = region.likelihood_variance(obs_var, cfg, pix.h[..., 2], cam.f * cam.baseline)
        post = posterior_fn(pri, obs, obs_valid, lik_var, pix.h, pix.jac, pred.cov,
                                flow_range=a, disp_range=b, cues=cfg.region.cues, partial=cfg.region.partial,
                                prior_max=cfg.region.prior_max)
        reg = (post > cfg.region.t_T) & win.inside
        observed = region.fully_observed(obs_valid, cfg.region.cues)
    # Shape observations (docs/method.md section 9).
    with _stage(timer, "features"):
        sp = observation.predict_shape(cam, pred.mean, cfg, head)
        # H_i X~ H_i^T per pixel and cue (the diagonal of the O_i of (5)): "agrees with the target".
        spread = torch.einsum("bkhwcn,bknm,bkhwcm->bkhwc", pix.jac, pred.cov, pix.jac)
        front_var = occlusion.front_variance(obs_var[..., 2], obs_valid[..., 2])
        likely = occlusion.agrees_with_target(obs, obs_valid, pix.h, spread + lik_var, observed, cfg)
        so = shape.observe_shape(reg, win, sp.shoulder_row, sp.shoulder_centre, sp.h[..., 0], sp.head_band,
                                 sp.d_tc, pix.on_model & win.inside, obs[..., 2], obs_valid[..., 2],
                                 pix.h[..., 2], front_var, cfg, observed, likely)
        reg = occlusion.update_region(reg, observed, so.front, so.reason == shape.REASON_OCCLUDED, so.front_share,
                                      cfg, likely, so.seen)
    # (11): pixel observations on the stride grid inside S_t, then [W_s, p_B].
    with _stage(timer, "ekf"):
        got = _update(pred, blind, pix, sp, so, obs, obs_valid, obs_var, reg, win, cfg)
    return got._replace(posterior=torch.where(win.inside, post, torch.full_like(post, math.nan)))


def _update(pred, blind, pix, sp, so, obs, obs_valid, obs_var, reg, win, cfg) -> _Observed:
    """Gate and information update (11)-(13) of the hypotheses from their pixel and shape observations."""
    N, K, n = pred.mean.shape
    use_pix = reg & ekf.stride_mask(win.uv[..., 0].long(), win.uv[..., 1].long(), cfg.ekf.obs_stride)
    pix_valid = (obs_valid & use_pix.unsqueeze(-1)).reshape(N, K, -1)
    # A region nothing was observed in is the prior's own silhouette: its shape says nothing.
    seen = (obs_valid.any(-1) & reg).flatten(2).any(-1)
    shape_used = so.used & seen & cfg.ekf.use_shape
    H_all = torch.cat([pix.jac.reshape(N, K, -1, n), sp.jac], -2)
    r_all = torch.cat([(obs - pix.h).reshape(N, K, -1), so.y - sp.h], -1)
    W_all = torch.cat([obs_var.reshape(N, K, -1), so.var], -1)
    v_all = torch.cat([pix_valid, shape_used.unsqueeze(-1).expand(N, K, 3)], -1)
    # the validation gate, its innovations shared with the consistency test
    r2, innov = ekf.innovation(pred, H_all, W_all, r_all, v_all)
    v_all = ekf.within_gate(r2, innov, v_all, cfg.ekf.gate_sigma)
    inconsistent = occlusion.inconsistent(r2, innov, v_all, so.reason == shape.REASON_OCCLUDED, blind,
                                          pix_valid.shape[-1], cfg, so.front_share)
    v_all = v_all & ~inconsistent.unsqueeze(-1)
    solve = _solver(pred, H_all, W_all, r_all, pix_valid.shape[-1], cfg)
    upd = solve(v_all)
    for _ in range(cfg.ekf.gate_passes - 1):
        v_all = ekf.regate(pred, upd.state, H_all, W_all, r_all, v_all, cfg.ekf.gate_sigma)
        upd = solve(v_all)
    return _Observed(upd.state, upd.criterion, upd.n_obs, reg, win.x0, win.y0, so.reason, so.y, shape_used,
                     win.inside.flatten(2).any(-1), inconsistent=inconsistent)


def _solver(pred: ekf.GaussianState, H: Tensor, W: Tensor, r: Tensor, n_pixels: int,
            cfg: Config) -> Callable[[Tensor], ekf.UpdateResult]:
    """The update (11)-(13) of ``pred`` from the observations ``valid``, as a function of ``valid``.

    With ``ekf.pixel_heading_std`` (``ekf.pixel_turn_std``) the first ``n_pixels`` rows (the pixels,
    not the shape) share a one-frame offset of ``r_y`` (of its rate)
    (:func:`torchtrack.ekf.with_nuisance`), marginalised out; with ``ekf.pixel_velocity_std`` also
    one of each horizontal translation rate; their stds scale with the hypothesis' walking speed
    (:func:`_walking_share`) where ``ekf.pixel_offset_speed`` > 0."""
    free = cfg.state.free
    offsets = [(i, math.radians(std)) for i, std in ((pose_slot(free, "ry"), cfg.ekf.pixel_heading_std),
                                                      (rate_slot(free, "ry"), cfg.ekf.pixel_turn_std))
               if i is not None and std > 0]
    offsets += [(i, cfg.ekf.pixel_velocity_std) for i in (rate_slot(free, "tx"), rate_slot(free, "tz"))
                if i is not None and cfg.ekf.pixel_velocity_std > 0]
    if not offsets:
        return lambda valid: ekf.update_information(pred, H, W, r, valid)
    n = pred.dim
    rows = torch.arange(H.shape[-2], device=H.device) < n_pixels
    weight = _walking_share(pred.mean, cfg)
    aug, H_aug = pred, H
    for i, std in offsets:
        aug, H_aug = ekf.with_nuisance(aug, H_aug, rows, i, std, weight)

    def solve(valid: Tensor) -> ekf.UpdateResult:
        u = ekf.update_information(aug, H_aug, W, r, valid)
        return ekf.UpdateResult(ekf.marginal(u.state, n), u.criterion, u.n_obs)
    return solve


def _horizontal_speed(mean: Tensor, cfg: Config) -> Tensor:
    """``(...)`` ``|(t'_x, t'_z)|`` of the free states ``mean (..., n)`` (0 where the translation is not free)."""
    ix, iz = rate_slot(cfg.state.free, "tx"), rate_slot(cfg.state.free, "tz")
    if ix is None or iz is None:
        return torch.zeros(mean.shape[:-1], dtype=mean.dtype, device=mean.device)
    return torch.hypot(mean[..., ix], mean[..., iz])


def _walking_share(mean: Tensor, cfg: Config) -> Tensor | None:
    """``(B, K)`` ``min(1, |(t'_x, t'_z)| / ekf.pixel_offset_speed)`` of the free states ``mean (B, K, n)``
    (docs/method.md section 10): how much of the pixels' shared offsets a hypothesis walking this fast
    has. ``None`` (the full offsets) where the key is 0 or the translation is not free."""
    ix, iz = rate_slot(cfg.state.free, "tx"), rate_slot(cfg.state.free, "tz")
    if cfg.ekf.pixel_offset_speed <= 0 or ix is None or iz is None:
        return None
    return (_horizontal_speed(mean, cfg) / cfg.ekf.pixel_offset_speed).clamp(max=1.0)


def _rotation_components(cfg: Config, like: Tensor) -> Tensor:
    """``(n,)`` bool: ``r_y`` and its rate in the free state ``like (..., n)``."""
    n = like.shape[-1]
    out = torch.zeros(n, dtype=torch.bool, device=like.device)
    iry, irate = pose_slot(cfg.state.free, "ry"), rate_slot(cfg.state.free, "ry")
    if iry is not None:
        out[iry] = out[irate] = True
    return out


def start(cam: Camera, m: MatchResult, seq: Tensor, cfg: Config,
          boxes: Tensor | None = None) -> tuple[TrackerState, FrameOutput, Tensor]:
    """Initial state from the first frame pair (docs/method.md section 12), one per target.

    Returns the state, the output and ``scale (B,)``, each person's size over the
    model's: the state and the output are in the world of
    :func:`torchtrack.camera.scale_world` ``(cam, scale)``.

    Args:
        cam: ``(B,)`` cameras.
        m: matching of frame 1 (flow 0 -> 1, disparity of frame 1) for the ``S`` sequences.
        seq: ``(B,)`` sequence of each target.
        cfg: configuration.
        boxes: optional ``(B, 4)`` first-frame rectangles ``(x0, y0, x1, y1)``, inclusive pixels; rows of NaN
            mean "no rectangle" for that target.
    """
    has_box = None
    if boxes is not None:
        has_box = torch.isfinite(boxes).all(-1)
        boxes = torch.where(has_box[:, None], boxes, torch.zeros_like(boxes))
    init = initialise(cam, m.flow[seq], m.flow_valid[seq], m.disp[seq], m.disp_valid[seq], cfg,
                      boxes=boxes, has_box=has_box)
    track = cand.new_track(init.alive, cfg.candidates.elim_frames, dtype=init.state.mean.dtype)
    reported = cand.reported_candidate(track)[0]
    est = init.state
    B, K, n = est.mean.shape
    zeros = torch.zeros(B, K, dtype=est.mean.dtype, device=est.mean.device)
    izeros = torch.zeros(B, K, dtype=torch.long, device=est.mean.device)
    region0 = init.region[:, None].expand(B, K, *init.region.shape[1:]) & init.alive[..., None, None]
    flags = torch.where(init.ok, 0, FLAG_NO_OBSERVATION)
    out = FrameOutput(
        state=to_full(est.mean, cfg.state.free), cov=est.cov, criterion=zeros, alive=init.alive,
        reported=reported, flags=flags | FLAG_NO_SHAPE, shape_reason=torch.zeros(B, K, dtype=torch.int8,
                                                                                 device=zeros.device),
        n_obs=izeros, region=region0, window_x0=izeros, window_y0=izeros,
        shape_obs=torch.zeros(B, K, 3, dtype=est.mean.dtype, device=est.mean.device),
        posterior=torch.full(region0.shape, math.nan, dtype=est.mean.dtype, device=est.mean.device))
    iy = pose_slot(cfg.state.free, "ty")
    height = None if iy is None else est.mean[..., iy].clone()
    unobserved = torch.zeros(B, K, dtype=torch.long, device=est.mean.device)
    return TrackerState(est, track, reported, unobserved, height), out, init.scale


def in_metres(out: FrameOutput, scale: Tensor, cfg: Config) -> FrameOutput:
    """``out`` of the world of :func:`torchtrack.camera.scale_world` ``(cam, scale)`` back in metres."""
    state, cov = scale_translation(out.state, out.cov, cfg.state.free, scale)
    return out._replace(state=state, cov=cov)


class Tracker:
    """Track ``B`` targets in ``S`` stereo sequences, frame by frame.

    Args:
        cfg: configuration.
        cameras: ``(S,)`` cameras, one per sequence.
        seq: ``(B,)`` long, the sequence of each target (default: one target per sequence).
        boxes: optional ``(B, 4)`` first-frame rectangles ``(x0, y0, x1, y1)`` in inclusive
            pixels (a dataset's ``init.yaml`` box ends before ``x1, y1``); NaN rows: none.
        compiled: run the region stages through ``torch.compile`` (the matching has its
            own switch, ``matching.compile``); the first frames compile (tens of seconds).

    Feed frames with :meth:`update` ``(left, right)`` of shape ``(S, H, W)``; the
    first two calls initialise (the camera is static in the first pair): frame 0
    returns ``None``, frame 1 the initial state, every later call a :class:`FrameOutput`.

    After the first pair, ``scale (B,)`` holds each person's size over the model's
    (``init.body_size``) and ``cam`` the targets' cameras of the world in which the
    model has the person's size (:func:`torchtrack.camera.scale_world`); ``state``
    is in that world, every :class:`FrameOutput` in metres.
    """

    def __init__(self, cfg: Config, cameras: Camera, seq: Tensor | None = None,
                 boxes: Tensor | None = None, compiled: bool = False) -> None:
        check_camera(cameras, "tracker cameras")
        S = cameras.f.shape[0]
        self.cfg = cfg
        self.seq = torch.arange(S, device=cameras.f.device) if seq is None else seq.to(cameras.f.device).long()
        if self.seq.numel() and (self.seq.min() < 0 or self.seq.max() >= S):
            raise ValueError(f"seq must index the {S} sequences, got {self.seq.tolist()}")
        self.cameras = cameras
        self.cam = cameras.index(self.seq)
        self.scale = torch.ones_like(self.cam.f)
        self.boxes = boxes
        dtype = cameras.f.dtype
        self.motion = Motion(*ekf.motion_model(cfg, dtype=dtype, device=cameras.f.device),
                             *ekf.motion_model(cfg, dtype=dtype, device=cameras.f.device, unobserved=True))
        self.state: TrackerState | None = None
        self._prev: Tensor | None = None
        self.frame_index = -1
        self.timer: StageTimer | None = None  # optional per-stage timing hook (see StageTimer)
        self.compiled = compiled

    @property
    def head(self) -> Tensor | None:
        """``(B,)`` the rise of each target's head top over the model's in the scaled world
        (:func:`torchtrack.initialisation.head_rise` of ``scale``; ``None``: the model scaled uniformly)."""
        return head_rise(self.scale, self.cfg.model, self.cfg)

    def match(self, left: Tensor, right: Tensor, roi: Tensor | None = None) -> MatchResult:
        """The frame's flow (from the previous left image) and disparity, per sequence."""
        return match(self._prev, left, right, self.cfg, roi)

    def update(self, left: Tensor, right: Tensor, active: Tensor | None = None) -> FrameOutput | None:
        """Feed frame ``t``; returns its output (``None`` for frame 0; frame 1 gives the initial state)."""
        check_images(f"frame {self.frame_index + 1}", left, right)
        self.frame_index += 1
        if self._prev is None:
            self._prev = left
            return None
        if self.state is None:
            m = self.match(left, right)
            self._prev = left
            self.state, out, self.scale = start(self.cam, m, self.seq, self.cfg, self.boxes)
            self.cam = scale_world(self.cam, self.scale)
            return in_metres(out, self.scale, self.cfg)
        act = None if active is None else active.to(self.seq.device)[self.seq]
        self.state, out = step(self.state, self.cam, lambda roi: self.match(left, right, roi),
                               tuple(left.shape[-2:]), self.seq, self.cfg, self.motion, act,
                               num_sequences=self.cameras.f.shape[0], timer=self.timer,
                               compiled=self.compiled, head=self.head)
        self._prev = left
        return in_metres(out, self.scale, self.cfg)
