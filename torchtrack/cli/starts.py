"""How each sequence's targets start (``batch_track``): ``init.yaml``'s rectangles, motion, or the persons found.

- ``init.yaml`` with ``targets``: one target per rectangle (``init`` "box" in ``summary.json``).
- ``init.yaml`` with ``init: detect``: the standing persons found in the first ``detect.frames``
  frames (:func:`torchtrack.detection.detect`), target ids 1, 2, ... from left to right, each
  started from its box (``init`` "detect").
- No ``init.yaml``: one target from motion (id 0, ``init`` "motion") where the first frame pair
  starts one: it shows motion by the tracker's own rule
  (:func:`torchtrack.initialisation.shows_motion`) and the initialisation measures a person in it
  (``Initialisation.ok``; the same matching and initialisation as the tracker's first frame, done
  once more here). Where it does not (no motion; or a few pixels of sensor noise that pass for
  motion, from which the target would fail to start), the persons found, as with ``init: detect``.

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
from torchtrack.initialisation import initialise, shows_motion
from torchtrack.io import BatchReader, DatasetError, Sequence, batches_by_size
from torchtrack.matching import match

__all__ = ["MOTION_TARGET", "Start", "NoStandingPerson", "given_start", "settle_starts"]

MOTION_TARGET = 0  # target id of a sequence started from motion (no init.yaml)
BECAUSE_ASKED = "init.yaml: init: detect"
BECAUSE_STILL = "no init.yaml and no motion in the first frame pair"
BECAUSE_UNSTARTED = "no init.yaml, and the motion of the first frame pair starts no target"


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


def _motion(seqs: list[Sequence], cfg: Config, device: torch.device, batch_size: int) -> list[str | Exception]:
    """Per sequence, in batches: ``""`` where its first frame pair starts a target from motion, else why
    not (:data:`BECAUSE_STILL`, :data:`BECAUSE_UNSTARTED`), or the error reading it. The same matching
    and initialisation as the tracker's first frame (:func:`torchtrack.tracker.start`)."""
    out: dict[int, str | Exception] = {}
    for batch in batches_by_size(seqs, batch_size):
        reader = BatchReader(batch, device=device, on_error="stop")
        first, second = reader.frame(0), reader.frame(1)
        m = match(first.left, second.left, second.right, cfg)
        moving = shows_motion(m.flow, m.flow_valid, cfg)
        started = torch.zeros_like(moving)
        if bool(moving.any()):
            k = moving.nonzero()[:, 0]
            started[k] = initialise(reader.cameras.index(k), m.flow[k], m.flow_valid[k], m.disp[k],
                                    m.disp_valid[k], cfg).ok
        for b, seq in enumerate(batch):
            why = "" if bool(started[b]) else BECAUSE_UNSTARTED if bool(moving[b]) else BECAUSE_STILL
            out[id(seq)] = reader.failures.get(b, why)
    return [out[id(s)] for s in seqs]


def _found(seq: Sequence, frames: int, cfg: Config, device: torch.device, because: str) -> Start:
    """The persons found in the first ``min(detect.frames, frames)`` frames, or :class:`NoStandingPerson`."""
    reader = BatchReader([seq], device=device)
    n = min(cfg.detect.frames, frames)
    pairs = [reader.frame(t) for t in range(n)]
    left, right = torch.cat([p.left for p in pairs]), torch.cat([p.right for p in pairs])
    det = detect(left, right, reader.cameras, cfg)
    if not det.persons:
        hint = "" if because == BECAUSE_ASKED else "; give the targets' rectangles in init.yaml"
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
    open_ = [i for i, s in enumerate(seqs) if starts[i] is None and not s.detect]
    because = {i: BECAUSE_ASKED for i, s in enumerate(seqs) if s.detect}
    for i, why in zip(open_, _motion([seqs[i] for i in open_], cfg, device, batch_size)):
        if isinstance(why, Exception):
            starts[i] = why
        elif not why:
            starts[i] = Start("motion", [MOTION_TARGET], [None])
        else:
            because[i] = why
    for i, seq in enumerate(seqs):
        if starts[i] is None:
            try:
                starts[i] = _found(seq, frames[i], cfg, device, because[i])
            except (NoStandingPerson, DatasetError) as e:
                starts[i] = e
            except Exception as e:  # whatever else detection raises: that sequence fails, not the run
                starts[i] = RuntimeError(f"{seq.path}: finding the persons failed: {type(e).__name__}: {e}")
    return starts
