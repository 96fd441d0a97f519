"""Track quality against ground truth: position RMSE, heading error, survival, reported share.

Used by ``scripts/eval_scenarios.py`` (synthetic scenarios rendered on the fly)
and ``scripts/evaluate.py`` (results of ``batch_track`` against a dataset's
``gt/``). Pure NumPy on per-frame arrays; the core pipeline never imports it.

Definitions (frames where both the estimate and the truth exist):

- position error: ``|t^ - t|`` of the body origin (torso centre), metres;
- heading error: ``|wrap(r^_y - r_y)|``, degrees;
- survival: share of frames whose position error is at most ``lost_m`` (0.30 m);
  the track *survives* when that share is 1;
- reported share: share of the frames after the elimination window where the
  reported candidate is a correct one: the alive candidate nearest the truth
  in heading (ties by position), or any candidate whose heading is within
  ``same_deg`` (10 degrees, the heading target) of the truth. Mirror
  candidates (14) near an extremum of ``W_s(r_y)`` are a few degrees apart,
  and either of them is a right answer; with ``same_deg=0`` only the nearest
  counts.

Example:
    >>> import numpy as np
    >>> gt = np.zeros((4, 12)); est = gt.copy(); est[:, 3] = 0.03
    >>> m = track_metrics(est, gt)
    >>> round(m["rmse_m"], 3), m["survival"]
    (0.03, 1.0)
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["wrap_angle", "heading_error_deg", "position_error_m", "correct_candidate", "reported_is_correct",
           "track_metrics", "LOST_M", "SAME_DEG"]

LOST_M = 0.30
SAME_DEG = 10.0


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=np.float64), 2 * np.pi)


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
    return np.argmin(key, axis=-1)


def reported_is_correct(candidates: np.ndarray, alive: np.ndarray, reported: np.ndarray, gt: np.ndarray,
                        same_deg: float = SAME_DEG) -> np.ndarray:
    """``(T,)`` bool: the reported candidate is the nearest alive one, or within ``same_deg`` of the truth.

    Example:
        >>> gt = np.zeros((2, 12)); cand = np.zeros((2, 2, 12))
        >>> cand[:, 0, 1], cand[:, 1, 1] = np.radians(4.0), np.radians(-3.0)   # mirrors 7 degrees apart
        >>> alive = np.ones((2, 2), bool)
        >>> reported_is_correct(cand, alive, np.array([0, 1]), gt).tolist()
        [True, True]
        >>> reported_is_correct(cand, alive, np.array([0, 1]), gt, same_deg=0).tolist()
        [False, True]
    """
    candidates, reported = np.asarray(candidates), np.asarray(reported)
    nearest = correct_candidate(candidates, alive, gt)
    rows = np.arange(len(reported))
    head = heading_error_deg(candidates[rows, reported, 1], gt[:, 1])
    return (nearest == reported) | (np.asarray(alive)[rows, reported] & (head <= same_deg))


def track_metrics(est: np.ndarray, gt: np.ndarray, *, candidates: np.ndarray | None = None,
                  alive: np.ndarray | None = None, reported: np.ndarray | None = None,
                  skip: int = 0, lost_m: float = LOST_M, same_deg: float = SAME_DEG) -> dict[str, Any]:
    """Figures of one track.

    Args:
        est: ``(T, 12)`` reported states.
        gt: ``(T, 12)`` true states of the tracked person (rows of NaN: absent, skipped).
        candidates, alive, reported: ``(T, K, 12)``, ``(T, K)``, ``(T,)`` for the reported share.
        skip: frames at the start left out of the reported share (the elimination window).
        lost_m: position error beyond which the track is lost.
        same_deg: a reported candidate this close to the true heading is correct (see the module).

    Returns:
        ``rmse_m``, ``heading_median_deg``, ``heading_mean_deg``, ``max_error_m``,
        ``survival``, ``frames`` and, with candidates, ``reported_share``.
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
        sel = ok.copy()
        sel[:skip] = False
        if sel.any():
            right = reported_is_correct(np.asarray(candidates)[sel], np.asarray(alive)[sel],
                                        np.asarray(reported)[sel], gt[sel], same_deg)
            out["reported_share"] = float(np.mean(right))
        else:
            out["reported_share"] = float("nan")
    return out
