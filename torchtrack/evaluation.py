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
  reported candidate is the correct one, i.e. the alive candidate nearest the
  truth in heading (ties by position).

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

__all__ = ["wrap_angle", "heading_error_deg", "position_error_m", "correct_candidate", "track_metrics",
           "LOST_M"]

LOST_M = 0.30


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


def track_metrics(est: np.ndarray, gt: np.ndarray, *, candidates: np.ndarray | None = None,
                  alive: np.ndarray | None = None, reported: np.ndarray | None = None,
                  skip: int = 0, lost_m: float = LOST_M) -> dict[str, Any]:
    """Figures of one track.

    Args:
        est: ``(T, 12)`` reported states.
        gt: ``(T, 12)`` true states of the tracked person (rows of NaN: absent, skipped).
        candidates, alive, reported: ``(T, K, 12)``, ``(T, K)``, ``(T,)`` for the reported share.
        skip: frames at the start left out of the reported share (the elimination window).
        lost_m: position error beyond which the track is lost.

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
            right = correct_candidate(np.asarray(candidates)[sel], np.asarray(alive)[sel], gt[sel])
            out["reported_share"] = float(np.mean(right == np.asarray(reported)[sel]))
        else:
            out["reported_share"] = float("nan")
    return out
