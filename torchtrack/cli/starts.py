"""How each sequence's targets start (``batch_track``): ``init.yaml``'s rectangles, motion, or the persons found.

- ``init.yaml`` with ``targets``: one target per rectangle (``init`` "box" in ``summary.json``).
- ``init.yaml`` with ``init: detect``: the standing persons found in the first ``detect.frames``
  frames (:func:`torchtrack.detection.detect`), target ids 1, 2, ... from left to right, each
  started from its box (``init`` "detect").
- No ``init.yaml``: one target from motion (id 0, ``init`` "motion") where the first frame pair
  shows motion, by the tracker's own rule (:func:`torchtrack.initialisation.shows_motion`); where
  it does not, the persons found, as with ``init: detect``.

Where no standing person is found, the sequence fails with :class:`NoStandingPerson`, whose
message says what detection saw. The persons found become rectangles exactly as if given in
``init.yaml``: the tracker sees boxes and nothing new.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence as Seq

import torch

from torchtrack.config import Config
from torchtrack.detection import Person, detect
from torchtrack.initialisation import shows_motion
from torchtrack.io import BatchReader, DatasetError, Sequence, group_by_size
from torchtrack.matching import optical_flow

__all__ = ["MOTION_TARGET", "Start", "NoStandingPerson", "given_start", "settle_starts"]

MOTION_TARGET = 0  # target id of a sequence started from motion (no init.yaml)
BECAUSE_ASKED = "init.yaml: init: detect"
BECAUSE_STILL = "no init.yaml and no motion in the first frame pair"


class NoStandingPerson(Exception):
    """Detection found no standing person to start a sequence from (the message says what it saw)."""


@dataclass(frozen=True)
class Start:
    """How a sequence's targets start: ``how`` ("box", "motion" or "detect"), their ids and
    ``init.yaml``-style boxes (``None``: from motion); with "detect", the ``persons`` found (one per
    target) and ``detection``, the record of the search for ``summary.json``."""

    how: str
    targets: list[int]
    boxes: list[tuple | None]
    persons: list[Person] = field(default_factory=list)
    detection: dict | None = None


def given_start(seq: Sequence) -> Start | None:
    """The start ``init.yaml`` gives by itself (its rectangles), or ``None``: motion or detection decide."""
    if seq.init:
        targets = sorted(seq.init)
        return Start("box", targets, [seq.init[i] for i in targets])
    return None


def _motion(seqs: list[Sequence], cfg: Config, device: torch.device, batch_size: int) -> list[bool | Exception]:
    """Per sequence, whether its first frame pair shows motion (or the error reading it), in batches."""
    out: dict[int, bool | Exception] = {}
    for group in group_by_size(seqs):
        for i in range(0, len(group), batch_size):
            batch = group[i:i + batch_size]
            reader = BatchReader(batch, device=device, on_error="stop")
            first, second = reader.frame(0), reader.frame(1)
            flow = optical_flow(first.left, second.left, cfg)
            moving = shows_motion(flow.flow, flow.flow_valid, cfg).tolist()
            for b, seq in enumerate(batch):
                out[id(seq)] = reader.failures.get(b, moving[b])
    return [out[id(s)] for s in seqs]


def _found(seq: Sequence, frames: int, cfg: Config, device: torch.device, because: str) -> Start:
    """The persons found in the first ``min(detect.frames, frames)`` frames, or :class:`NoStandingPerson`."""
    reader = BatchReader([seq], device=device)
    n = min(cfg.detect.frames, frames)
    pairs = [reader.frame(t) for t in range(n)]
    left, right = torch.cat([p.left for p in pairs]), torch.cat([p.right for p in pairs])
    det = detect(left, right, reader.cameras, cfg)
    if not det.persons:
        hint = "; give the targets' rectangles in init.yaml" if because == BECAUSE_STILL else ""
        raise NoStandingPerson(f"{seq.path}: {because}, and {det.describe()}{hint}")
    record = {"because": because, "frames": det.frames, "proposals": det.proposals, "rejected": det.rejected,
              "found": len(det.persons)}
    return Start("detect", list(range(1, len(det.persons) + 1)), [p.box for p in det.persons], det.persons, record)


def settle_starts(seqs: Seq[Sequence], frames: Seq[int], cfg: Config, device: torch.device,
                  batch_size: int = 8) -> list[Start | Exception]:
    """The :class:`Start` of each sequence (module docstring), or the exception that stops it
    (:class:`NoStandingPerson`, or a :class:`~torchtrack.io.DatasetError` of a frame that cannot be read).

    Args:
        seqs: the sequences to track.
        frames: the frames each will use (``--frames``): detection looks at no more.
        cfg: configuration (``detect``, ``init``, ``matching``).
        device: where the matching runs.
        batch_size: sequences whose first frame pair is matched together (the motion test).
    """
    seqs = list(seqs)
    starts: list[Start | Exception | None] = [given_start(s) for s in seqs]
    still = [i for i, s in enumerate(seqs) if starts[i] is None and not s.detect]
    for i, moving in zip(still, _motion([seqs[i] for i in still], cfg, device, batch_size)):
        if isinstance(moving, Exception):
            starts[i] = moving
        elif moving:
            starts[i] = Start("motion", [MOTION_TARGET], [None])
    for i, seq in enumerate(seqs):
        if starts[i] is None:
            try:
                starts[i] = _found(seq, frames[i], cfg, device, BECAUSE_ASKED if seq.detect else BECAUSE_STILL)
            except (NoStandingPerson, DatasetError) as e:
                starts[i] = e
            except Exception as e:  # whatever else detection raises: that sequence fails, not the run
                starts[i] = RuntimeError(f"{seq.path}: finding the persons failed: {type(e).__name__}: {e}")
    return starts
