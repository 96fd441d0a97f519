"""The one tracking loop of every tool: a batch of sequences in, per-frame outputs out.

``batch_track``, ``evaluate``, ``eval_scenarios``/``eval_suite`` and ``bench`` differ in where
their frames come from (dataset folders, rendered scenes in memory, benchmark clips) and in what
they do with each frame's :class:`~torchtrack.tracker.FrameOutput` (write CSV rows, record arrays,
time the stages). The loop itself -- which frames a sequence still has, feeding the tracker,
progress, timing, and telling the tracker's own errors from the caller's -- is :func:`run`.

Example:
    >>> import torch
    >>> from torchtrack.config import Config
    >>> from torchtrack.synth import load_scenario
    >>> from torchtrack.synth.sequence import init_box, iter_frames
    >>> from torchtrack.tracker import Tracker
    >>> sc = load_scenario("demo", frames=4, size=(96, 72))
    >>> frames = list(iter_frames(sc))
    >>> box = tracker_boxes([init_box(frames[0].mask, 1)])
    >>> trk = Tracker(Config(), sc.camera(), boxes=box)
    >>> read = lambda t: Frame(frames[t].left[None], frames[t].right[None], torch.ones(1, dtype=torch.bool))
    >>> [(step.t, step.out is None) for step in run(trk, read, [4])]   # frame 0: no flow yet, no output
    [(0, True), (1, False), (2, False), (3, False)]
"""
from __future__ import annotations

import math
import time
from typing import Callable, Iterator, NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from torchtrack.tracker import FrameOutput, Tracker

__all__ = ["Frame", "Step", "TrackingError", "Targets", "tracker_boxes", "run", "outputs_to_numpy"]


class Frame(NamedTuple):
    """One frame of the ``S`` sequences of a batch: ``left``, ``right`` ``(S, H, W)`` float images
    and ``valid`` ``(S,)`` bool (False: that sequence has no usable frame here)."""

    left: Tensor
    right: Tensor
    valid: Tensor


class Step(NamedTuple):
    """What :func:`run` yields per frame: frame index ``t``, the tracker's ``out`` (``None`` on frame
    0, which only starts the flow), ``active`` ``(S,)`` (the sequences that had this frame), the
    ``frame`` read and the seconds of the tracker's update (``seconds``)."""

    t: int
    out: FrameOutput | None
    active: Tensor
    frame: Frame
    seconds: float


class TrackingError(RuntimeError):
    """The tracker itself raised on frame ``frame`` (not the caller, not one sequence's data)."""

    def __init__(self, frame: int, cause: BaseException) -> None:
        super().__init__(f"the tracker failed on frame {frame}: {type(cause).__name__}: {cause}")
        self.frame = frame
        self.cause = cause


class Targets(NamedTuple):
    """The targets of a batch: ``seq`` (the sequence of each target), ``first`` (each sequence's
    first target) and the tracker's ``boxes`` ``(B, 4)`` (``None``: all start from motion)."""

    seq: list[int]
    first: list[int]
    boxes: Tensor | None

    @classmethod
    def of(cls, counts: Sequence[int], boxes: Sequence[tuple | None] | None = None) -> "Targets":
        """Targets of sequences with ``counts[s]`` targets each; ``boxes`` as :func:`tracker_boxes`.

        Example:
            >>> t = Targets.of([2, 1])
            >>> t.seq, t.first, t.boxes
            ([0, 0, 1], [0, 2], None)
        """
        seq = [s for s, n in enumerate(counts) for _ in range(n)]
        first = [sum(counts[:s]) for s in range(len(counts))]
        return cls(seq, first, None if boxes is None else tracker_boxes(list(boxes)))


def tracker_boxes(boxes: list[tuple | None]) -> Tensor | None:
    """``init.yaml`` boxes (``x0 <= u < x1``) as the inclusive pixel boxes of the initialisation;
    NaN rows for targets initialised from motion; ``None`` when every target is."""
    if all(b is None for b in boxes):
        return None
    rows = [[math.nan] * 4 if b is None else [b[0], b[1], math.ceil(b[2]) - 1, math.ceil(b[3]) - 1]
            for b in boxes]
    return torch.tensor(rows, dtype=torch.float32)


def run(tracker: Tracker, read: Callable[[int], Frame], lengths: Sequence[int], *,
        stop: Callable[[], bool] | None = None, progress: Callable[[int], None] | None = None,
        clock: dict[str, float] | None = None) -> Iterator[Step]:
    """Track a batch of sequences frame by frame; yields a :class:`Step` for every frame.

    Args:
        tracker: a :class:`~torchtrack.tracker.Tracker` of the batch's targets.
        read: ``t -> Frame`` of the ``S`` sequences (called once per frame, in order; anything with
            ``left``, ``right`` and ``valid`` will do).
        lengths: frames of each sequence; a sequence past its end is frozen (``active`` False).
        stop: checked before each frame; True ends the loop.
        progress: called after each frame with the number of sequences that had it.
        clock: where to add the seconds spent reading (``read_s``) and tracking (``track_s``).

    Raises:
        TrackingError: the tracker raised (anything ``read`` or the caller raises passes as is).
    """
    n = torch.as_tensor(list(lengths))
    for t in range(int(n.max()) if len(n) else 0):
        if stop is not None and stop():
            return
        t0 = time.perf_counter()
        frame = read(t)
        t1 = time.perf_counter()
        active = frame.valid & (t < n.to(frame.valid.device))
        try:
            out = tracker.update(frame.left, frame.right, active)
        except Exception as e:
            raise TrackingError(t, e) from e
        t2 = time.perf_counter()
        if clock is not None:
            clock["read_s"] = clock.get("read_s", 0.0) + t1 - t0
            clock["track_s"] = clock.get("track_s", 0.0) + t2 - t1
        if progress is not None:
            progress(int(active.sum()))
        yield Step(t, out, active, frame, t2 - t1)


def outputs_to_numpy(out: FrameOutput) -> dict[str, np.ndarray]:
    """The per-target arrays of a frame on the host: ``state`` ``(B, K, 12)``, ``cov`` (the diagonals),
    ``criterion``, ``alive``, ``reported``, ``n_obs``, ``reason``, ``flags``."""
    return {"state": out.state.detach().cpu().numpy(),
            "cov": torch.diagonal(out.cov, dim1=-2, dim2=-1).detach().cpu().numpy(),
            "criterion": out.criterion.detach().cpu().numpy(), "alive": out.alive.cpu().numpy(),
            "reported": out.reported.cpu().numpy(), "n_obs": out.n_obs.cpu().numpy(),
            "reason": out.shape_reason.cpu().numpy(), "flags": out.flags.cpu().numpy()}
