"""How the command-line tools open their inputs: the frame range, a stereo video's layout, the floor.

:func:`add_input_options` adds ``--start``, ``--stop``, ``--step`` and ``--stereo-layout`` to
a parser; :func:`open_dataset` opens a dataset folder with them (``torchtrack.io.read_dataset``
and ``Sequence.select``); :func:`estimate_floor` gives a sequence whose ``calib.yaml`` has no
camera pose the pose of the floor seen in its first frames (``torchtrack.floor``),
:func:`floor_lines` says what was found and :func:`floor_warnings` what it warns of;
:func:`as_recorded` opens a dataset as the run of a ``summary.json`` did (``evaluate``).
"""
from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path

from torchtrack.config import Config
from torchtrack.io import Sequence, read_dataset
from torchtrack.io.sources import STEREO_LAYOUTS

__all__ = ["InputOptions", "add_input_options", "open_dataset", "as_recorded", "estimate_floor", "floor_warnings",
           "floor_lines", "ROLL_WARNING_DEG"]

#: Above this estimated roll (degrees) the summary and the console warn that the shape observations,
#: measured along image rows, may lose accuracy: a roll of 5 degrees was measured harmless on cross
#: and approach, more was not measured (docs/method.md section 17).
ROLL_WARNING_DEG = 5.0


@dataclass(frozen=True)
class InputOptions:
    """``--start``, ``--stop``, ``--step`` (frames of each sequence) and ``--stereo-layout``."""

    start: int = 0
    stop: int | None = None
    step: int = 1
    stereo_layout: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "InputOptions":
        return cls(args.start, args.stop, args.step, args.stereo_layout)


def add_input_options(ap: argparse.ArgumentParser) -> None:
    """The frame range and stereo layout options (see :class:`InputOptions`)."""
    from torchtrack.cli.batch_track import _at_least  # the tool's own integer type (it imports this module)

    ap.add_argument("--start", type=_at_least(0), default=0, metavar="N",
                    help="first frame of each sequence to track (default 0); init.yaml's boxes are then in frame N")
    ap.add_argument("--stop", type=_at_least(1), metavar="N",
                    help="track the frames before frame N only (default: to the end)")
    ap.add_argument("--step", type=_at_least(1), default=1, metavar="K",
                    help="track every K-th frame (default 1)")
    ap.add_argument("--stereo-layout", choices=STEREO_LAYOUTS,
                    help="how a stereo.* video holds the pair when its calib.yaml has no stereo_layout key "
                         "(default side_by_side: left half | right half)")


def open_dataset(path: Path, options: InputOptions) -> Sequence:
    """The dataset folder ``path`` with the options' layout and frame range (``DatasetError`` as
    :func:`torchtrack.io.read_dataset`, and for a range that holds no frame)."""
    seq = read_dataset(path, stereo_layout=options.stereo_layout)
    if (options.start, options.stop, options.step) == (0, None, 1):
        return seq
    return seq.select(options.start, options.stop, options.step)


def as_recorded(seq: Sequence, summary: dict) -> Sequence:
    """``seq`` opened as the run that wrote ``summary`` (``summary.json``) opened it: the same
    stereo layout and frame range (``input``), so that its frames and truth are the ones tracked."""
    recorded = summary.get("input") if isinstance(summary, dict) else None
    if not isinstance(recorded, dict):
        return seq
    layout = recorded.get("layout")
    if layout in STEREO_LAYOUTS and seq.describe()["input"]["layout"] != layout:
        seq = read_dataset(seq.path, stereo_layout=layout)
    start, stop, step = (recorded.get(k) for k in ("start", "stop", "step"))
    if isinstance(start, int) and isinstance(step, int) and (start, stop, step) != (0, seq.num_frames, 1):
        seq = seq.select(start, stop, step)
    return seq


def estimate_floor(seq: Sequence, cfg: Config, device=None) -> Sequence:
    """``seq`` with the pose of its floor when ``calib.yaml`` gives none (``seq`` itself otherwise)."""
    return seq if seq.calib.has_pose else seq.estimate_floor(cfg, device=device)


def floor_warnings(seq: Sequence) -> list[str]:
    """What the estimated floor of ``seq`` warns of: a roll that the shape observations do not follow."""
    if seq.floor is None or abs(math.degrees(seq.floor.roll)) <= ROLL_WARNING_DEG:
        return []
    return [f"the estimated camera roll is {math.degrees(seq.floor.roll):.1f} deg: the tracker uses it in the "
            f"camera's pose, but it measures the shoulder width along image rows and the head top as a row "
            f"(exact without roll), so the shape observations may lose accuracy (measured harmless up to 5 deg; docs/method.md section 17)"]


def floor_lines(seq: Sequence, name: str) -> str:
    """The console line of an estimated floor: ``floor of NAME estimated from frames 0-9: ...``."""
    est = seq.floor
    return (f"floor of {name} estimated from frames 0-{est.frames - 1}: {est.describe()} "
            f"({est.inliers} floor pixels)")
