"""Track quality against ground truth: position, heading, survival, correct share, losses, failures.

Used by ``scripts/eval_scenarios.py`` (synthetic scenarios rendered on the fly),
``scripts/eval_suite.py`` (the randomised benchmark) and ``scripts/evaluate.py``
(results of ``batch_track`` against a dataset's ``gt/``). Pure NumPy on
per-frame arrays; the core pipeline never imports it.

Definitions (frames where both the estimate and the truth exist). A candidate
is *correct* at a frame when it is alive, its heading is within ``same_deg``
(10 degrees) of the truth and its body origin within ``lost_m`` (0.30 m):

- position error: ``|t^ - t|`` of the body origin (torso centre), metres;
- heading error: ``|wrap(r^_y - r_y)|``, degrees;
- survival: share of frames whose position error is at most ``lost_m``;
- correct share: share of the frames after the elimination window where the
  *reported* candidate is correct (:func:`correct_frames`);
- lost share: share of the same frames where *no* candidate is correct
  (:func:`lost_frames`): the tracker holds no right answer at all;
- track failure: the first lost frame after which the reported candidate is
  never again correct for ``recover_frames`` (10) frames in a row, or up to
  the end of the sequence when fewer frames remain (:func:`failure_frame`);
  every frame counts here, the elimination window too;
- candidate choice: share of the frames after the elimination window where the
  reported candidate is the one an oracle would pick among the alive ones (the
  nearest the truth in heading, ties by position), or any alive one within
  ``same_deg`` of the truth (:func:`candidate_choice`). It judges the choice
  among the candidates, not whether any is right: a track with every
  candidate far off can score 1 here and 0 in the correct share. (Called
  "reported share" before; ``reported_share`` is no longer written.)

``correct share + lost share <= 1``; the rest is frames where a correct
candidate was alive but another was reported.

Example:
    >>> import numpy as np
    >>> gt = np.zeros((4, 12)); est = gt.copy(); est[:, 3] = 0.03
    >>> m = track_metrics(est, gt)
    >>> round(m["rmse_m"], 3), m["survival"]
    (0.03, 1.0)

    A track whose every candidate is 40 cm off: the old share called it
    perfect, the correct share does not.

    >>> cand = np.repeat(est[:, None], 2, axis=1); cand[:, :, 3] = 0.4
    >>> m = track_metrics(cand[:, 0], gt, candidates=cand, alive=np.ones((4, 2), bool),
    ...                   reported=np.zeros(4, int))
    >>> m["survival"], m["candidate_choice"], m["correct_share"], m["lost_share"], m["failure_frame"]
    (0.0, 1.0, 0.0, 1.0, 0)
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from torchtrack.state import wrap_angle

__all__ = ["heading_error_deg", "position_error_m", "correct_candidate", "candidate_choice",
           "candidate_is_correct", "correct_frames", "lost_frames", "failure_frame", "track_metrics",
           "pool_metrics", "LOST_M", "SAME_DEG", "RECOVER_FRAMES"]

LOST_M = 0.30
SAME_DEG = 10.0
RECOVER_FRAMES = 10


def heading_error_deg(ry_est: np.ndarray, ry_gt: np.ndarray) -> np.ndarray:
    """``|wrap(r^_y - r_y)|`` in degrees."""
    return np.degrees(np.abs(wrap_angle(np.asarray(ry_est) - np.asarray(ry_gt))))


def position_error_m(est: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Body-origin position errors ``(T,)`` of 12-D states ``(T, 12)``."""
    return np.linalg.norm(np.asarray(est)[..., 3:6] - np.asarray(gt)[..., 3:6], axis=-1)


def correct_candidate(candidates: np.ndarray, alive: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Index ``(T,)`` of the alive candidate nearest the truth (heading, then position).

    Args:
        candidates: ``(T, K, 12)`` states of every slot.
        alive: ``(T, K)`` bool.
        gt: ``(T, 12)``.
    """
    head = heading_error_deg(candidates[..., 1], gt[:, None, 1])
    pos = position_error_m(candidates, gt[:, None, :])
    key = np.where(alive, head + 1e-3 * pos, np.inf)
    key = np.where(np.isnan(key), np.inf, key)
    return np.argmin(key, axis=-1)


def candidate_choice(candidates: np.ndarray, alive: np.ndarray, reported: np.ndarray, gt: np.ndarray,
                     same_deg: float = SAME_DEG) -> np.ndarray:
    """``(T,)`` bool: the reported candidate is the nearest alive one, or within ``same_deg`` of the truth.

    This judges the choice among the candidates only: it says nothing of whether
    any of them is near the truth (see :func:`correct_frames`).

    Example:
        >>> gt = np.zeros((2, 12)); cand = np.zeros((2, 2, 12))
        >>> cand[:, 0, 1], cand[:, 1, 1] = np.radians(4.0), np.radians(-3.0)   # mirrors 7 degrees apart
        >>> alive = np.ones((2, 2), bool)
        >>> candidate_choice(cand, alive, np.array([0, 1]), gt).tolist()
        [True, True]
        >>> candidate_choice(cand, alive, np.array([0, 1]), gt, same_deg=0).tolist()
        [False, True]
    """
    candidates, reported = np.asarray(candidates), np.asarray(reported)
    nearest = correct_candidate(candidates, alive, gt)
    rows = np.arange(len(reported))
    head = heading_error_deg(candidates[rows, reported, 1], gt[:, 1])
    return (nearest == reported) | (np.asarray(alive)[rows, reported] & (head <= same_deg))


def candidate_is_correct(candidates: np.ndarray, alive: np.ndarray, gt: np.ndarray, *,
                         same_deg: float = SAME_DEG, lost_m: float = LOST_M) -> np.ndarray:
    """``(T, K)`` bool: the slot is alive, within ``same_deg`` of the true heading and ``lost_m`` of the
    true position (NaN states are never correct)."""
    candidates = np.asarray(candidates, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    head = heading_error_deg(candidates[..., 1], gt[:, None, 1])
    pos = position_error_m(candidates, gt[:, None, :])
    with np.errstate(invalid="ignore"):
        return np.asarray(alive, bool) & (head <= same_deg) & (pos <= lost_m)


def correct_frames(candidates: np.ndarray, alive: np.ndarray, reported: np.ndarray, gt: np.ndarray, *,
                   same_deg: float = SAME_DEG, lost_m: float = LOST_M) -> np.ndarray:
    """``(T,)`` bool: the *reported* candidate is correct (alive, heading and position near the truth).

    Example:
        >>> gt = np.zeros((3, 12)); cand = np.zeros((3, 2, 12))
        >>> cand[:, 1, 1] = np.radians(30.0)                 # slot 1 is 30 degrees off
        >>> alive = np.array([[True, True], [True, True], [False, True]])
        >>> correct_frames(cand, alive, np.array([0, 1, 0]), gt).tolist()   # right, wrong slot, dead slot
        [True, False, False]
    """
    ok = candidate_is_correct(candidates, alive, gt, same_deg=same_deg, lost_m=lost_m)
    reported = np.asarray(reported, dtype=np.int64)
    return ok[np.arange(len(reported)), reported]


def lost_frames(candidates: np.ndarray, alive: np.ndarray, gt: np.ndarray, *,
                same_deg: float = SAME_DEG, lost_m: float = LOST_M) -> np.ndarray:
    """``(T,)`` bool: *no* candidate is correct (the tracker holds no right answer).

    Example:
        >>> gt = np.zeros((2, 12)); cand = np.zeros((2, 2, 12)); cand[:, 1, 3] = 1.0   # slot 1 a metre off
        >>> lost_frames(cand, np.array([[True, True], [False, True]]), gt).tolist()
        [False, True]
    """
    return ~candidate_is_correct(candidates, alive, gt, same_deg=same_deg, lost_m=lost_m).any(-1)


def failure_frame(correct: np.ndarray, lost: np.ndarray, frames: np.ndarray | None = None, *,
                  recover: int = RECOVER_FRAMES) -> int | None:
    """The frame of the track failure, or ``None``.

    The failure is the first lost frame after which the reported candidate is
    never again correct for ``recover`` frames in a row; a run of correct frames
    that reaches the end of the sequence counts as a recovery when fewer than
    ``recover`` frames are left (so a glitch near the end is not a failure, but a
    loss on the very last frames is).

    Args:
        correct: ``(T,)`` bool, the reported candidate is correct (:func:`correct_frames`).
        lost: ``(T,)`` bool, no candidate is correct (:func:`lost_frames`).
        frames: ``(T,)`` frame numbers (default ``0..T-1``); the result is one of them.

    Example:
        >>> ok = np.ones(60, bool); ok[20:23] = False                 # a 3-frame glitch
        >>> print(failure_frame(ok, ~ok))
        None
        >>> ok[40:] = False                                            # lost for good at 40
        >>> failure_frame(ok, ~ok)
        40
        >>> ok[45:50] = True                                           # 5 correct frames are no recovery
        >>> failure_frame(ok, ~ok)
        40
    """
    correct, lost = np.asarray(correct, bool), np.asarray(lost, bool)
    T = len(correct)
    frames = np.arange(T) if frames is None else np.asarray(frames)
    if not lost.any():
        return None
    # recovered_after[i]: a run of `recover` correct frames (or one reaching the end) starts after i.
    run = np.zeros(T + 1, dtype=np.int64)
    for i in range(T - 1, -1, -1):
        run[i] = run[i + 1] + 1 if correct[i] else 0
    starts = np.array([run[i] >= min(recover, T - i) and run[i] > 0 for i in range(T)] + [False])
    later = np.zeros(T + 1, bool)  # later[i]: a recovery starts at some j >= i
    for i in range(T - 1, -1, -1):
        later[i] = later[i + 1] or starts[i]
    for i in np.flatnonzero(lost):
        if not later[i + 1]:
            return int(frames[i])
    return None


def track_metrics(est: np.ndarray, gt: np.ndarray, *, candidates: np.ndarray | None = None,
                  alive: np.ndarray | None = None, reported: np.ndarray | None = None,
                  skip: int = 0, lost_m: float = LOST_M, same_deg: float = SAME_DEG,
                  frames: np.ndarray | None = None, recover: int = RECOVER_FRAMES) -> dict[str, Any]:
    """Figures of one track.

    Args:
        est: ``(T, 12)`` reported states.
        gt: ``(T, 12)`` true states of the tracked person (rows of NaN: absent, skipped).
        candidates, alive, reported: ``(T, K, 12)``, ``(T, K)``, ``(T,)`` for the candidate figures.
        skip: frames at the start left out of the shares (the elimination window).
        lost_m: position error beyond which a candidate is wrong (and the track not surviving).
        same_deg: heading error beyond which a candidate is wrong.
        frames: ``(T,)`` frame numbers, for ``failure_frame`` (default ``0..T-1``).
        recover: correct frames in a row that end a loss (see :func:`failure_frame`).

    Returns:
        ``rmse_m``, ``heading_median_deg``, ``heading_mean_deg``, ``max_error_m``,
        ``survival``, ``frames`` and, with candidates, ``correct_share``,
        ``candidate_choice``, ``lost_share``, ``scored_frames`` (the frames the
        shares count), ``track_failure`` (bool) and ``failure_frame`` (int or None).
    """
    est, gt = np.asarray(est, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    ok = np.isfinite(gt).all(-1) & np.isfinite(est).all(-1)
    if not ok.any():
        raise ValueError("no frame has both an estimate and the truth")
    pos = position_error_m(est[ok], gt[ok])
    head = heading_error_deg(est[ok, 1], gt[ok, 1])
    out: dict[str, Any] = {
        "frames": int(ok.sum()),
        "rmse_m": float(math.sqrt(np.mean(pos ** 2))),
        "max_error_m": float(pos.max()),
        "heading_median_deg": float(np.median(head)),
        "heading_mean_deg": float(np.mean(head)),
        "survival": float(np.mean(pos <= lost_m)),
    }
    if candidates is not None and alive is not None and reported is not None:
        has_truth = np.isfinite(gt).all(-1)
        cand = np.asarray(candidates, dtype=np.float64)[has_truth]
        al = np.asarray(alive, bool)[has_truth]
        rep = np.asarray(reported, dtype=np.int64)[has_truth]
        g = gt[has_truth]
        fr = (np.arange(len(gt)) if frames is None else np.asarray(frames))[has_truth]
        right = correct_frames(cand, al, rep, g, same_deg=same_deg, lost_m=lost_m)
        lost = lost_frames(cand, al, g, same_deg=same_deg, lost_m=lost_m)
        choice = candidate_choice(cand, al, rep, g, same_deg)
        late = (np.arange(len(gt)) >= skip)[has_truth]
        n = int(late.sum())
        nan = float("nan")
        out["scored_frames"] = n
        out["correct_share"] = float(np.mean(right[late])) if n else nan
        out["candidate_choice"] = float(np.mean(choice[late])) if n else nan
        out["lost_share"] = float(np.mean(lost[late])) if n else nan
        fail = failure_frame(right, lost, fr, recover=recover)
        out["track_failure"] = fail is not None
        out["failure_frame"] = fail
    return out


def pool_metrics(parts: list[dict[str, Any]], pooled: dict[str, Any]) -> dict[str, Any]:
    """Add the candidate figures of several tracks to ``pooled`` (the figures of their frames together).

    The shares are weighted by each track's ``scored_frames``; ``track_failure``
    is whether any track failed, ``track_failures`` how many did, and
    ``failure_frame`` the earliest failure.

    Example:
        >>> a = {"scored_frames": 10, "correct_share": 1.0, "candidate_choice": 1.0, "lost_share": 0.0,
        ...      "track_failure": False, "failure_frame": None}
        >>> b = dict(a, scored_frames=30, correct_share=0.5, track_failure=True, failure_frame=7)
        >>> m = pool_metrics([a, b], {})
        >>> m["correct_share"], m["track_failures"], m["failure_frame"]
        (0.625, 1, 7)
    """
    out = dict(pooled)
    n = sum(p.get("scored_frames", 0) for p in parts)
    for key in ("correct_share", "candidate_choice", "lost_share"):
        out[key] = (sum(p[key] * p["scored_frames"] for p in parts if p.get("scored_frames")) / n
                    if n else float("nan"))
    out["scored_frames"] = n
    failed = [p["failure_frame"] for p in parts if p.get("track_failure")]
    out["track_failure"] = bool(failed)
    out["track_failures"] = len(failed)
    out["failure_frame"] = min(failed) if failed else None
    return out
