"""Verdicts of ``batch_track`` per target: tracked, lost at frame k, or failed to start.

The tracker always returns a state, also for a target it never saw: this module
decides, from the per-frame outputs of the reported candidate, whether that
state is a result.

- **Failed to start**: on the initial frame (frame 1) the target has no alive
  candidate. The tracker flags the initial frame ``no_observation`` where the
  initialisation found no valid observation of the target (its shoulder width,
  vertex or depth could not be measured: ``Initialisation.ok`` is False); without
  that flag no heading hypothesis fitted the measured shoulder width.
- **Lost at frame k**: the reported candidate went more than
  ``candidates.lost_after`` frames in a row without an observation (flags
  ``no_observation``, ``out_of_image`` or ``inconsistent``: prediction only); ``k``
  is the first frame over the limit. Or its state left the image (``out_of_image``)
  or the floor area (the torso centre :data:`FLOOR_HEIGHT_M` above the floor, in
  front of the camera) and did not come back before the sequence ended; ``k`` is
  the first frame outside. Or its torso centre sank under :data:`SINK_SHARE` of the
  height it had at the start (the median of its first :data:`START_FRAMES` frames)
  and stayed there: a person standing, walking or sitting down on a chair keeps
  more than half that height, a hypothesis that slid onto the floor does not.
  Or, on ``candidates.heading_doubt_frames`` frames in a row, its reported
  heading was more than ``candidates.heading_doubt`` degrees from the direction
  its reported position walked in over the last :data:`WALK_FRAMES` frames, at
  more than :data:`WALK_SPEED`: a person walks the way they face, a track whose
  heading has gone does not; ``k`` is the last frame of the run. The earliest of
  these counts.
- **Tracked**: neither.

Example:
    >>> import numpy as np
    >>> m = LossMonitor(lost_after=2)
    >>> q_cw = np.array([[1, 0, 0, 0], [0, -1, 0, 1.2], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    >>> m.update(1, 0, alive=True, position=(0.0, 1.0, 3.0), q_cw=q_cw)
    >>> for t in (2, 3, 4):
    ...     m.update(t, FLAG_NO_OBSERVATION, alive=True, position=(0.0, 1.0, 3.0), q_cw=q_cw)
    >>> r = m.result()
    >>> r.status, r.frame, r.since
    ('lost', 4, 2)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from torchtrack.tracker import FLAG_ENDED, FLAG_INCONSISTENT, FLAG_NO_OBSERVATION, FLAG_OUT_OF_IMAGE

__all__ = ["TRACKED", "LOST", "FAILED_TO_START", "UNOBSERVED", "FLOOR_HEIGHT_M", "SINK_SHARE", "START_FRAMES",
           "WALK_FRAMES", "WALK_SPEED", "TargetStatus", "LossMonitor", "worst"]

TRACKED, LOST, FAILED_TO_START = "tracked", "lost", "failed_to_start"
#: Flags of a frame on which the reported candidate had no observation (prediction only).
UNOBSERVED = FLAG_NO_OBSERVATION | FLAG_OUT_OF_IMAGE | FLAG_INCONSISTENT
#: Heights of the body origin (torso centre) above the floor, m, that a person standing, walking
#: or sitting on it can have; outside them the state has left the floor area.
FLOOR_HEIGHT_M = (0.0, 3.0)
#: Share of its starting height (torso centre above the floor) under which a target's state has
#: left the person: a seated person keeps about 0.65 of it. On the suite's tuning seeds 0-29, 0.5 to
#: 0.8 declare the same failure and raise no false alarm; the lowest of them is kept. The rule came
#: from an evaluation scene (docs/notes/2026-12-17-pixel-offsets.md).
SINK_SHARE = 0.5
#: Frames whose median torso height is the starting height of :data:`SINK_SHARE`.
START_FRAMES = 5
#: The walking direction of the heading test: the reported position's displacement over this many
#: frames, where it is faster than :data:`WALK_SPEED` (m/frame; 0.5 m/s at 25 frames/s).
WALK_FRAMES = 5
WALK_SPEED = 0.02
_ORDER = {TRACKED: 0, LOST: 1, FAILED_TO_START: 2}


@dataclass(frozen=True)
class TargetStatus:
    """One target's verdict: ``status``, the ``frame`` it applies from (``None`` when tracked),
    the first frame of the run that led to it (``since``) and a readable ``reason``."""

    status: str
    frame: int | None = None
    since: int | None = None
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"status": self.status, "frame": self.frame, "since": self.since, "reason": self.reason}

    def describe(self) -> str:
        if self.status == LOST:
            return f"lost at frame {self.frame}: {self.reason}"
        if self.status == FAILED_TO_START:
            return f"failed to start: {self.reason}"
        return "tracked"


def worst(statuses) -> str:
    """The most serious of some statuses (failed to start > lost > tracked; none: tracked)."""
    return max(statuses, key=_ORDER.__getitem__, default=TRACKED)


class LossMonitor:
    """Follows one target frame by frame (:meth:`update`) and gives its :class:`TargetStatus`.

    Args:
        lost_after: ``candidates.lost_after``.
        heading_doubt: ``candidates.heading_doubt`` (degrees; 0: off).
        heading_doubt_frames: ``candidates.heading_doubt_frames``.
    """

    def __init__(self, lost_after: int, heading_doubt: float = 0.0, heading_doubt_frames: int = 3) -> None:
        self.lost_after = int(lost_after)
        self.heading_doubt = float(heading_doubt)
        self.heading_doubt_frames = int(heading_doubt_frames)
        self.recent: list[np.ndarray] = []     # the last WALK_FRAMES + 1 positions
        self.doubt_since: int | None = None
        self.first_frame: int | None = None
        self.not_started: TargetStatus | None = None
        self.unobserved_since: int | None = None
        self.lost: TargetStatus | None = None
        self.outside_since: int | None = None
        self.outside_reason = ""
        self.start_heights: list[float] = []

    @classmethod
    def from_config(cls, cfg) -> "LossMonitor":
        """The monitor of ``cfg.candidates``' limits."""
        c = cfg.candidates
        return cls(c.lost_after, c.heading_doubt, c.heading_doubt_frames)

    def update(self, t: int, flags: int, alive: bool, position, q_cw: np.ndarray,
               heading: float | None = None) -> None:
        """Frame ``t``: the reported candidate's ``flags`` (``FLAG_*`` bits), whether the target has
        an alive candidate, the reported body origin ``position`` (world ``tx, ty, tz``, m), the
        camera's ``q_cw`` (4x4 camera to world) and the reported heading ``r_y`` (rad; ``None``:
        no heading test)."""
        flags = int(flags)
        if self.first_frame is None:
            self.first_frame = t
            self.recent = [np.asarray(position, dtype=np.float64)]
            if not alive:
                why = ("no valid observation of the target at initialisation (its depth, vertex or shoulder "
                       "width could not be measured in the first frame pair)" if flags & FLAG_NO_OBSERVATION
                       else "no heading hypothesis fits the shoulder width measured at initialisation")
                self.not_started = TargetStatus(FAILED_TO_START, t, t, why)
            return
        if self.not_started is not None or flags & FLAG_ENDED:
            return
        # No observation of the reported candidate, frames in a row.
        if flags & UNOBSERVED:
            if self.unobserved_since is None:
                self.unobserved_since = t
            run = t - self.unobserved_since + 1
            if self.lost is None and run > self.lost_after:
                self.lost = TargetStatus(
                    LOST, t, self.unobserved_since,
                    f"no observation of its reported candidate for more than {self.lost_after} frames in a row "
                    f"(from frame {self.unobserved_since}; candidates.lost_after = {self.lost_after})")
        else:
            self.unobserved_since = None
        self._doubt(t, position, heading)
        # Out of the image, off the floor area or sunk (decided at the end: for good).
        outside = self._outside(flags, position, q_cw) or self._sunk(position)
        if outside:
            if self.outside_since is None:
                self.outside_since, self.outside_reason = t, outside
        else:
            self.outside_since = None

    @staticmethod
    def _outside(flags: int, position, q_cw: np.ndarray) -> str:
        p = np.asarray(position, dtype=np.float64)
        if not np.isfinite(p).all():
            return "its state is not finite"
        if flags & FLAG_OUT_OF_IMAGE:
            return "its state left the image"
        lo, hi = FLOOR_HEIGHT_M
        if not lo <= p[1] <= hi:
            return (f"its state left the floor area (torso centre {p[1]:.2f} m above the floor, "
                    f"outside {lo:g}..{hi:g} m)")
        q = np.asarray(q_cw, dtype=np.float64)
        if float(q[:3, 2] @ (p - q[:3, 3])) <= 0:
            return "its state left the floor area (behind the camera)"
        return ""

    def _doubt(self, t: int, position, heading: float | None) -> None:
        p = np.asarray(position, dtype=np.float64)
        self.recent = (self.recent + [p])[-(WALK_FRAMES + 1):]
        if self.heading_doubt <= 0 or heading is None or len(self.recent) <= WALK_FRAMES:
            return
        d = self.recent[-1] - self.recent[0]
        if not np.isfinite(d).all() or math.hypot(d[0], d[2]) / WALK_FRAMES <= WALK_SPEED:
            self.doubt_since = None
            return
        off = abs((math.degrees(float(heading) - math.atan2(d[0], d[2])) + 180.0) % 360.0 - 180.0)
        if off <= self.heading_doubt:
            self.doubt_since = None
            return
        if self.doubt_since is None:
            self.doubt_since = t
        if self.lost is None and t - self.doubt_since + 1 >= self.heading_doubt_frames:
            self.lost = TargetStatus(
                LOST, t, self.doubt_since,
                f"its heading was more than {self.heading_doubt:g} deg from the direction it walked in for "
                f"{self.heading_doubt_frames} frames in a row (from frame {self.doubt_since}, {off:.0f} deg at "
                f"frame {t}; candidates.heading_doubt)")

    def _sunk(self, position) -> str:
        y = float(np.asarray(position, dtype=np.float64)[1])
        if len(self.start_heights) < START_FRAMES:
            self.start_heights.append(y)
            return ""
        start = float(np.median(self.start_heights))
        if start > 0 and y < SINK_SHARE * start:
            return (f"its torso centre sank to {y:.2f} m above the floor, under {SINK_SHARE:g} of the "
                    f"{start:.2f} m it had at the start")
        return ""

    def result(self, last_frame: int | None = None) -> TargetStatus:
        """The verdict after the last frame (``last_frame`` only names it in the reason)."""
        if self.not_started is not None:
            return self.not_started
        left = None
        if self.outside_since is not None:
            end = f" and did not come back by frame {last_frame}" if last_frame is not None else " for good"
            left = TargetStatus(LOST, self.outside_since, self.outside_since,
                                f"{self.outside_reason} at frame {self.outside_since}{end}")
        found = [s for s in (self.lost, left) if s is not None]
        if not found:
            return TargetStatus(TRACKED)
        return min(found, key=lambda s: s.frame)
