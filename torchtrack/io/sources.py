"""Where the frames of a sequence come from: numbered image files, or video files decoded as read.

A source gives the raw (not yet rectified) ``(H, W)`` uint8 grey pair of a frame index with
:meth:`read`; :class:`ImagePairs` reads ``left/`` and ``right/`` PNG or JPEG files,
:class:`VideoPairs` one side-by-side or top/bottom video (``stereo.*``) or two videos
(``left.*`` + ``right.*``) in any container and codec that OpenCV's ``VideoCapture`` reads.
A video is decoded frame after frame as it is read, one frame in memory at a time; reading
an earlier frame opens the file again and decodes up to it. Both pickle (a video's open
decoder is left behind and opened again where it is needed).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from torchtrack.io.errors import DatasetError
from torchtrack.io.images import _check_size, _grey, _read_grey

__all__ = ["STEREO_LAYOUTS", "ImagePairs", "VideoPairs", "probe_video"]

#: How a single video holds the pair: left half | right half, or left above right.
STEREO_LAYOUTS = ("side_by_side", "top_bottom")


class ImagePairs:
    """Numbered image files, ``left_paths[t]`` and ``right_paths[t]``, all ``size = (W, H)``."""

    kind = "images"

    def __init__(self, left_paths: list[Path], right_paths: list[Path], size: tuple[int, int]):
        self.left_paths, self.right_paths, self.size = left_paths, right_paths, size

    @property
    def num_frames(self) -> int:
        return len(self.left_paths)

    def read(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        return tuple(_check_size(p, _read_grey(p), self.size, self.left_paths[0])
                     for p in (self.left_paths[index], self.right_paths[index]))

    def files(self, indices) -> list[list]:
        """``[folder/name, bytes]`` of the frames ``indices`` (the fingerprint's file list)."""
        try:
            return [[p.parent.name + "/" + p.name, p.stat().st_size]
                    for p in [*(self.left_paths[i] for i in indices), *(self.right_paths[i] for i in indices)]]
        except OSError as err:
            raise DatasetError(f"{self.left_paths[0].parent.parent}: cannot read a frame's size ({err})") from None

    def describe(self) -> dict[str, Any]:
        return {"kind": "images", "format": self.left_paths[0].suffix.lower().lstrip("."),
                "layout": "folders", "files": ["left/", "right/"]}

    def close(self) -> None:
        pass


def _open(path: Path) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DatasetError(f"{path}: not a video OpenCV can read (cv2.VideoCapture cannot open it)")
    return cap


def probe_video(path: Path) -> tuple[int, tuple[int, int], float]:
    """``(frames, (W, H), fps)`` of a video file; the frame count of its header is checked by
    reading its last frame (and counted by decoding the whole file when that fails)."""
    cap = _open(path)
    try:
        ok, first = cap.read()
        if not ok or first is None:
            raise DatasetError(f"{path}: the video has no frame that can be decoded")
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        confirmed = False
        if n > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, n - 1)
            confirmed = cap.grab() and not cap.grab()
    finally:
        cap.release()
    if not confirmed:  # a header without a count, or a wrong one: count by decoding
        cap = _open(path)
        n = 0
        while cap.grab():
            n += 1
        cap.release()
    return n, (first.shape[1], first.shape[0]), fps


class _Decoder:
    """One video file read forwards; an earlier frame opens it again."""

    def __init__(self, path: Path):
        self.path, self.cap, self.next = path, None, 0

    def read(self, index: int) -> np.ndarray:
        if self.cap is None or index < self.next:
            self.close()
            self.cap, self.next = _open(self.path), 0
        while self.next < index:
            if not self.cap.grab():
                raise DatasetError(f"{self.path}: frame {self.next} could not be decoded")
            self.next += 1
        ok, image = self.cap.read()
        if not ok or image is None:
            raise DatasetError(f"{self.path}: frame {index} could not be decoded")
        self.next += 1
        return image

    def close(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None

    def __getstate__(self) -> dict:
        return {"path": self.path, "cap": None, "next": 0}


class VideoPairs:
    """Stereo frames from video: ``paths`` one file with ``layout`` in :data:`STEREO_LAYOUTS`, or
    two (left, right) with ``layout = "pair"``. ``size`` is one image's ``(W, H)``."""

    kind = "video"

    def __init__(self, paths: tuple[Path, ...], layout: str, num_frames: int, size: tuple[int, int], fps: float):
        self.paths, self.layout, self.num_frames, self.size, self.fps = paths, layout, num_frames, size, fps
        self._decoders = [_Decoder(p) for p in paths]

    @classmethod
    def open(cls, paths: tuple[Path, ...], layout: str) -> "VideoPairs":
        """Probe the file(s) (:func:`probe_video`); :class:`DatasetError` for one that cannot be
        read, two of different lengths or sizes, or a frame that cannot be split into a pair."""
        probes = [probe_video(p) for p in paths]
        (n, (w, h), fps) = probes[0]
        if layout == "pair":
            (n2, size2, _) = probes[1]
            if size2 != (w, h):
                raise DatasetError(f"{paths[1]}: frames of {size2[0]}x{size2[1]}, but {paths[0]} has {w}x{h}")
            if n2 != n:
                raise DatasetError(f"{paths[1]}: {n2} frames, but {paths[0]} has {n}: the two videos must "
                                   f"hold the same frames")
            return cls(paths, layout, n, (w, h), fps)
        if layout not in STEREO_LAYOUTS:
            raise DatasetError(f"stereo_layout must be one of {list(STEREO_LAYOUTS)}, got {layout!r}")
        if layout == "side_by_side" and w % 2:
            raise DatasetError(f"{paths[0]}: frames are {w} px wide, an odd number: no two halves of one width "
                               f"(stereo_layout side_by_side)")
        if layout == "top_bottom" and h % 2:
            raise DatasetError(f"{paths[0]}: frames are {h} px high, an odd number: no two halves of one height "
                               f"(stereo_layout top_bottom)")
        size = (w // 2, h) if layout == "side_by_side" else (w, h // 2)
        return cls(paths, layout, n, size, fps)

    def _grey(self, k: int, index: int) -> np.ndarray:
        image = self._decoders[k].read(index)
        w, h = self.size
        full = (2 * w, h) if self.layout == "side_by_side" else (w, 2 * h) if self.layout == "top_bottom" else (w, h)
        if image.shape[:2] != (full[1], full[0]):
            raise DatasetError(f"{self.paths[k]}: frame {index} is {image.shape[1]}x{image.shape[0]}, the first "
                               f"one {full[0]}x{full[1]}")
        return _grey(image, self.paths[k])

    def read(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        if self.layout == "pair":
            return self._grey(0, index), self._grey(1, index)
        frame = self._grey(0, index)
        w, h = self.size
        if self.layout == "side_by_side":
            return np.ascontiguousarray(frame[:, :w]), np.ascontiguousarray(frame[:, w:])
        return np.ascontiguousarray(frame[:h]), np.ascontiguousarray(frame[h:])

    def files(self, indices) -> list[list]:
        del indices  # a video is one file: its bytes identify all of its frames
        try:
            return [[p.name, p.stat().st_size] for p in self.paths] + [["layout", self.layout]]
        except OSError as err:
            raise DatasetError(f"{self.paths[0]}: cannot read the file's size ({err})") from None

    def describe(self) -> dict[str, Any]:
        return {"kind": "video", "format": self.paths[0].suffix.lower().lstrip("."), "layout": self.layout,
                "files": [p.name for p in self.paths], "fps": self.fps}

    def close(self) -> None:
        for d in self._decoders:
            d.close()
