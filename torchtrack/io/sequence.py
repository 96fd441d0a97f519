"""A read dataset folder: :class:`Sequence`, and the :class:`Frame` (with :class:`FrameTruth`) it gives."""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from torchtrack.io.calibration import Calibration
from torchtrack.io.errors import DatasetError
from torchtrack.io.images import KITTI_DISPARITY_SCALE, _read_grey, _read_npy, _read_uint16, read_flo

__all__ = ["FrameTruth", "Frame", "Sequence"]


@dataclass
class FrameTruth:
    """Ground truth of one frame (``gt/``).

    Attributes:
        states: person id -> ``(12,)`` float64 state (docs/method.md section 4.3), persons in view.
        mask: ``(H, W)`` uint16 person id per pixel, 0 = background.
        depth: ``(H, W)`` float32 metres (left camera Z), ``inf`` where no surface.
        disparity: ``(H, W)`` float32 pixels, 0 where unknown.
        flow: ``(H, W, 2)`` float32 ``(u, v)`` from frame t-1 to t on frame t's grid
            (``None`` on frame 0); 0 where not valid.
        flow_valid: ``(H, W)`` bool, where ``flow`` is known.
    """

    states: dict[int, np.ndarray]
    mask: np.ndarray
    depth: np.ndarray | None = None
    disparity: np.ndarray | None = None
    flow: np.ndarray | None = None
    flow_valid: np.ndarray | None = None


@dataclass
class Frame:
    """One stereo frame: ``(H, W)`` uint8 grey left and right images, optional truth."""

    left: np.ndarray
    right: np.ndarray
    truth: FrameTruth | None = None


class Sequence:
    """A validated dataset folder; frames are read lazily with :meth:`frame`.

    Attributes:
        path: the folder.
        calib: its :class:`Calibration`.
        num_frames: number of stereo frames ``T``.
        size: ``(W, H)`` in pixels.
        init: target id -> ``(x0, y0, x1, y1)`` first-frame box (empty without init.yaml).
        detect: ``init.yaml`` says ``init: detect``: the targets are the persons found in the
            first frames (:mod:`torchtrack.detection`; ``init`` is empty).
        meta: the ``meta.yaml`` mapping (empty without it).
        has_truth: whether ``gt/`` is present.
        left_paths, right_paths: the frame files, index ``t``.
    """

    def __init__(self, path: Path, calib: Calibration, left_paths: list[Path],
                 right_paths: list[Path], size: tuple[int, int], init: dict[int, tuple],
                 meta: dict, truth_files: dict[str, dict[int, Path]] | None,
                 states: dict[int, dict[int, np.ndarray]] | None, *, detect: bool = False):
        self.path = path
        self.calib = calib
        self.left_paths = left_paths
        self.right_paths = right_paths
        self.size = size
        self.init = init
        self.detect = detect
        self.meta = meta
        self._truth_files = truth_files
        self._states = states

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def num_frames(self) -> int:
        return len(self.left_paths)

    @property
    def has_truth(self) -> bool:
        return self._truth_files is not None

    def __len__(self) -> int:
        return self.num_frames

    def __repr__(self) -> str:
        w, h = self.size
        return (f"Sequence({str(self.path)!r}, frames={self.num_frames}, size={w}x{h}, "
                f"targets={sorted(self.init)}, truth={self.has_truth})")

    def _check_shape(self, path: Path, array: np.ndarray) -> np.ndarray:
        w, h = self.size
        if array.shape[:2] != (h, w):
            raise DatasetError(f"{path}: size {array.shape[1]}x{array.shape[0]}, "
                               f"expected {w}x{h} like {self.left_paths[0]}")
        return array

    def images(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Left and right ``(H, W)`` uint8 images of frame ``t``."""
        t = self._index(t)
        return (self._check_shape(self.left_paths[t], _read_grey(self.left_paths[t])),
                self._check_shape(self.right_paths[t], _read_grey(self.right_paths[t])))

    def frame(self, t: int, truth: bool = True) -> Frame:
        """Frame ``t``, with its :class:`FrameTruth` when ``gt/`` exists and ``truth`` is set."""
        left, right = self.images(t)
        return Frame(left, right, self.frame_truth(t) if truth and self.has_truth else None)

    def frame_truth(self, t: int) -> FrameTruth:
        """Ground truth of frame ``t`` (requires ``gt/``)."""
        t = self._index(t)
        if self._truth_files is None:
            raise DatasetError(f"{self.path}: no gt/ folder")
        files = self._truth_files
        w, h = self.size
        mask = self._check_shape(files["mask"][t], _read_uint16(files["mask"][t], allow_8bit=True))
        depth = disparity = flow = flow_valid = None
        if "depth" in files:
            depth = _read_npy(files["depth"][t], (h, w))
        if "disparity" in files:
            p = files["disparity"][t]
            if p.suffix == ".png":
                disparity = self._check_shape(p, _read_uint16(p)).astype(np.float32) / np.float32(
                    KITTI_DISPARITY_SCALE)
            else:
                disparity = _read_npy(p, (h, w))
        if "flow" in files and t in files["flow"]:
            flow, flow_valid = read_flo(files["flow"][t])
            self._check_shape(files["flow"][t], flow)
        states = {pid: s.copy() for pid, s in self._states.get(t, {}).items()}
        return FrameTruth(states, mask, depth, disparity, flow, flow_valid)

    def truth_states(self) -> dict[int, np.ndarray]:
        """Person id -> ``(T, 12)`` float64 states; rows are NaN where the person is absent."""
        if self._states is None:
            raise DatasetError(f"{self.path}: no gt/ folder")
        persons = sorted({pid for per in self._states.values() for pid in per})
        out = {pid: np.full((self.num_frames, 12), np.nan) for pid in persons}
        for t, per in self._states.items():
            for pid, s in per.items():
                out[pid][t] = s
        return out

    def fingerprint(self) -> dict[str, str]:
        """What identifies the sequence's source, as SHA-256 digests (16 hex digits).

        ``calib``: the calibration's values (``Calibration.to_dict``, exact floats), so a
        reformatted ``calib.yaml`` keeps it; ``init``: the targets' boxes (or ``init: detect``); ``frames``: the image
        size and the names and byte sizes of every ``left/`` and ``right/`` frame (a frame
        rewritten with other content but the same size is not noticed); ``all``: the three.
        """
        def digest(value: Any) -> str:
            text = json.dumps(value, sort_keys=True, separators=(",", ":"))
            return hashlib.sha256(text.encode()).hexdigest()[:16]

        try:
            frames = [[p.parent.name + "/" + p.name, p.stat().st_size]
                      for p in (*self.left_paths, *self.right_paths)]
        except OSError as err:
            raise DatasetError(f"{self.path}: cannot read a frame's size ({err})") from None
        parts = {"calib": digest(self.calib.to_dict()),
                 "init": digest({"init": "detect"} if self.detect else
                                {str(k): list(v) for k, v in sorted(self.init.items())}),
                 "frames": digest({"size": list(self.size), "files": frames})}
        parts["all"] = digest(parts)
        return parts

    def _index(self, t: int) -> int:
        t = int(t)
        if not 0 <= t < self.num_frames:
            raise IndexError(f"{self.path}: frame {t} out of range 0..{self.num_frames - 1}")
        return t
