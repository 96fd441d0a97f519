"""A read dataset folder: :class:`Sequence`, and the :class:`Frame` (with :class:`FrameTruth`) it gives."""
from __future__ import annotations

import copy
import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchtrack.config import Config
from torchtrack.floor import FloorNotFound, FloorSettings, estimate_floor
from torchtrack.io.calibration import Calibration, q_from_height_tilt
from torchtrack.io.errors import DatasetError
from torchtrack.io.images import KITTI_DISPARITY_SCALE, _check_size, _read_npy, _read_uint16, read_flo

__all__ = ["FrameTruth", "Frame", "Sequence", "floor_record"]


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
        calib: its rectified :class:`Calibration` (``calib.has_pose`` False until the floor
            is estimated, when ``calib.yaml`` gives no pose: :meth:`with_floor`).
        num_frames: number of stereo frames ``T`` (of the :meth:`select`-ed range).
        size: ``(W, H)`` in pixels.
        init: target id -> ``(x0, y0, x1, y1)`` first-frame box (empty without init.yaml).
        detect: ``init.yaml`` says ``init: detect``: the targets are the persons found in the
            first frames (:mod:`torchtrack.detection`; ``init`` is empty).
        meta: the ``meta.yaml`` mapping (empty without it).
        has_truth: whether ``gt/`` is present.
        source: where the frames come from (:mod:`torchtrack.io.sources`).
        rectification: the :class:`~torchtrack.io.rectification.Rectification` applied to every
            frame (a raw calibration), or ``None``.
        frame_range: ``(start, stop, step)`` of the source's frames this sequence holds.
        floor: the :class:`torchtrack.floor.FloorEstimate` its pose comes from, or ``None``.
        left_paths, right_paths: the frame files, index ``t`` (empty for a video).
    """

    def __init__(self, path: Path, calib: Calibration, source, init: dict[int, tuple], meta: dict,
                 truth_files: dict[str, dict[int, Path]] | None, states: dict[int, dict[int, np.ndarray]] | None,
                 *, rectification=None, calib_record: dict | None = None, detect: bool = False):
        self.path = path
        self.calib = calib
        self.source = source
        self.size = source.size
        self.init = init
        self.detect = detect
        self.meta = meta
        self.rectification = rectification
        self.frame_range = (0, source.num_frames, 1)
        self.floor = None
        self._calib_record = calib.to_dict() if calib_record is None else calib_record
        self._truth_files = truth_files
        self._states = states

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def num_frames(self) -> int:
        return len(range(*self.frame_range))

    @property
    def has_truth(self) -> bool:
        return self._truth_files is not None

    @property
    def left_paths(self) -> list[Path]:
        return [self.source.left_paths[i] for i in range(*self.frame_range)] if self.source.kind == "images" else []

    @property
    def right_paths(self) -> list[Path]:
        return [self.source.right_paths[i] for i in range(*self.frame_range)] if self.source.kind == "images" else []

    def __len__(self) -> int:
        return self.num_frames

    def __repr__(self) -> str:
        w, h = self.size
        return (f"Sequence({str(self.path)!r}, frames={self.num_frames}, size={w}x{h}, "
                f"targets={sorted(self.init)}, truth={self.has_truth})")

    def _check_shape(self, path: Path, array: np.ndarray) -> np.ndarray:
        return _check_size(path, array, self.size, "the frames")

    def _source_index(self, t: int) -> int:
        start, _, step = self.frame_range
        return start + self._index(t) * step

    def images(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Left and right ``(H, W)`` uint8 images of frame ``t`` (rectified with a raw calibration)."""
        left, right = self.source.read(self._source_index(t))
        if self.rectification is not None:
            left, right = self.rectification.apply(left, right)
        return left, right

    def frame(self, t: int, truth: bool = True) -> Frame:
        """Frame ``t``, with its :class:`FrameTruth` when ``gt/`` exists and ``truth`` is set."""
        left, right = self.images(t)
        return Frame(left, right, self.frame_truth(t) if truth and self.has_truth else None)

    def frame_truth(self, t: int) -> FrameTruth:
        """Ground truth of frame ``t`` (requires ``gt/``; no flow in a range with a step other than 1)."""
        i = self._source_index(t)
        if self._truth_files is None:
            raise DatasetError(f"{self.path}: no gt/ folder")
        files = self._truth_files
        w, h = self.size
        mask = self._check_shape(files["mask"][i], _read_uint16(files["mask"][i], allow_8bit=True))
        depth = disparity = flow = flow_valid = None
        if "depth" in files:
            depth = _read_npy(files["depth"][i], (h, w))
        if "disparity" in files:
            p = files["disparity"][i]
            if p.suffix == ".png":
                disparity = self._check_shape(p, _read_uint16(p)).astype(np.float32) / np.float32(
                    KITTI_DISPARITY_SCALE)
            else:
                disparity = _read_npy(p, (h, w))
        if "flow" in files and i in files["flow"] and self.frame_range[2] == 1 and int(t) > 0:
            flow, flow_valid = read_flo(files["flow"][i])
            self._check_shape(files["flow"][i], flow)
        states = {pid: s.copy() for pid, s in self._states.get(i, {}).items()}
        step = self.frame_range[2]
        for s in states.values():
            s[6:] *= step
        return FrameTruth(states, mask, depth, disparity, flow, flow_valid)

    def truth_states(self) -> dict[int, np.ndarray]:
        """Person id -> ``(T, 12)`` float64 states; rows are NaN where the person is absent (rates
        per frame of this sequence: times the range's step)."""
        if self._states is None:
            raise DatasetError(f"{self.path}: no gt/ folder")
        index = {i: t for t, i in enumerate(range(*self.frame_range))}
        persons = sorted({pid for i, per in self._states.items() if i in index for pid in per})
        out = {pid: np.full((self.num_frames, 12), np.nan) for pid in persons}
        for i, per in self._states.items():
            if i in index:
                for pid, s in per.items():
                    out[pid][index[i]] = s
        if self.frame_range[2] != 1:
            for s in out.values():
                s[:, 6:] *= self.frame_range[2]
        return out

    def fingerprint(self) -> dict[str, str]:
        """What identifies the sequence's source, as SHA-256 digests (16 hex digits).

        ``calib``: the values of ``calib.yaml`` (``Calibration.to_dict``, or the raw calibration,
        exact floats; never an estimated floor), so a reformatted ``calib.yaml`` keeps it;
        ``init``: the targets' boxes (or ``init: detect``); ``frames``: the image size and the names
        and byte sizes of every ``left/`` and ``right/`` frame or of the video file(s), with the frame range
        when it is not the whole source (a frame rewritten with other content but the same size
        is not noticed); ``all``: the three.
        """
        def digest(value: Any) -> str:
            text = json.dumps(value, sort_keys=True, separators=(",", ":"))
            return hashlib.sha256(text.encode()).hexdigest()[:16]

        frames: dict[str, Any] = {"size": list(self.size), "files": self.source.files(range(*self.frame_range))}
        if self.frame_range != (0, self.source.num_frames, 1):
            frames["range"] = list(self.frame_range)
        parts = {"calib": digest(self._calib_record),
                 "init": digest({"init": "detect"} if self.detect else
                                {str(k): list(v) for k, v in sorted(self.init.items())}),
                 "frames": digest(frames)}
        parts["all"] = digest(parts)
        return parts

    def select(self, start: int = 0, stop: int | None = None, step: int = 1) -> "Sequence":
        """The frames ``start, start + step, ...`` before ``stop`` (default: the end) of this one.

        ``init.yaml``'s boxes are taken to be in the first frame of the range; the truth follows
        the frames. Raises :class:`DatasetError` for a range that holds no frame.
        """
        n = self.num_frames
        stop = n if stop is None else min(int(stop), n)
        if int(step) < 1 or int(start) < 0:
            raise DatasetError(f"{self.path}: frame range start {start}, step {step}: start must be >= 0, step >= 1")
        if not int(start) < stop:
            raise DatasetError(f"{self.path}: frame range {start}..{stop} holds no frame (the sequence has {n})")
        base, _, base_step = self.frame_range
        out = copy.copy(self)
        out.frame_range = (base + int(start) * base_step, base + stop * base_step, base_step * int(step))
        return out

    def with_floor(self, estimate) -> "Sequence":
        """This sequence with the pose of a :class:`torchtrack.floor.FloorEstimate` (left camera,
        rectified frame); :attr:`floor` records it."""
        out = copy.copy(self)
        out.calib = self.calib.with_pose(q_from_height_tilt(estimate.height, estimate.tilt, estimate.roll))
        out.floor = estimate
        return out

    def estimate_floor(self, cfg: Config, settings: FloorSettings | None = None, device=None) -> "Sequence":
        """This sequence with the pose of the floor seen in its first frames (:func:`torchtrack.floor.estimate_floor`,
        the matcher of ``cfg``): see :meth:`with_floor`.

        Raises:
            DatasetError: naming ``calib.yaml`` when no floor is found, with the reason and the
                keys that give the pose instead.
        """
        s = settings or FloorSettings()
        n = min(s.frames, self.num_frames)
        pairs = [self.images(t) for t in range(n)]
        left, right = (torch.from_numpy(np.stack([p[k] for p in pairs])).to(device=device, dtype=torch.float32)
                       for k in (0, 1))
        c = self.calib
        try:
            est = estimate_floor(left, right, c.f, c.cx, c.cy, c.baseline, cfg, s)
        except FloorNotFound as err:
            raise DatasetError(f"{self.path / 'calib.yaml'}: no floor found in frames 0-{n - 1}: {err}. Give the "
                               f"camera's pose instead: camera_height (metres above the floor) and camera_tilt_deg "
                               f"(degrees, positive looking down; and camera_roll_deg), or Q_cw") from None
        return self.with_floor(est)

    def describe(self) -> dict[str, Any]:
        """``summary.json``'s ``input`` (where the frames come from, the range) and ``camera`` (the
        rectified camera, its pose and where the pose comes from) entries."""
        start, stop, step = self.frame_range
        inputs = {**self.source.describe(), "source_frames": self.source.num_frames, "start": start,
                  "stop": stop, "step": step}
        c = self.calib
        camera: dict[str, Any] = {"f": c.f, "cx": c.cx, "cy": c.cy, "baseline": c.baseline,
                                  "calibration": "rectified" if self.rectification is None else "raw",
                                  "rectification": None if self.rectification is None else self.rectification.to_dict()}
        if c.has_pose:
            camera.update({"Q_cw": c.to_dict()["Q_cw"], "height_m": c.height, "tilt_deg": c.tilt_deg,
                           "roll_deg": c.roll_deg})
        camera["floor"] = "estimated" if self.floor is not None else "given" if c.has_pose else None
        camera["floor_estimate"] = None if self.floor is None else floor_record(self.floor)
        return {"input": inputs, "camera": camera}

    def close(self) -> None:
        """Let go of what the source holds open (a video's decoder)."""
        self.source.close()

    def _index(self, t: int) -> int:
        t = int(t)
        if not 0 <= t < self.num_frames:
            raise IndexError(f"{self.path}: frame {t} out of range 0..{self.num_frames - 1}")
        return t


def floor_record(est) -> dict[str, Any]:
    """A :class:`torchtrack.floor.FloorEstimate` as ``summary.json`` records it (metres, degrees)."""
    return {"frames": est.frames, "height_m": est.height, "height_sd_m": est.height_sd,
            "tilt_deg": math.degrees(est.tilt), "tilt_sd_deg": math.degrees(est.tilt_sd),
            "roll_deg": math.degrees(est.roll), "roll_sd_deg": math.degrees(est.roll_sd),
            "inliers": est.inliers, "inlier_share": est.share, "residual_px": est.residual_px}
