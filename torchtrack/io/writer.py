"""Writing a dataset folder: :func:`write_dataset`, into a hidden temporary folder renamed into place.

The frames go into ``left/`` and ``right/`` PNG (or JPEG) files, or into video: one side-by-side
or top/bottom ``stereo.mp4`` or ``left.mp4`` + ``right.mp4``, MPEG-4 part 2 (``mp4v``, which
opencv-python-headless writes; lossy).
"""
from __future__ import annotations

import csv
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from torchtrack.io.atomic import move_into_place, umask
from torchtrack.io.calibration import Calibration
from torchtrack.io.errors import DatasetError
from torchtrack.io.folders import STATE_COLUMNS, _check_init, read_dataset
from torchtrack.io.images import _write_image, _write_npy, _write_png, write_flo
from torchtrack.io.sequence import Frame, FrameTruth
from torchtrack.io.text import _dump_yaml

__all__ = ["write_dataset", "FRAME_FORMATS"]

#: How :func:`write_dataset` stores the frames: image files, or mp4v video.
FRAME_FORMATS = ("png", "jpg", "side_by_side", "top_bottom", "pair")


class _VideoOut:
    """The mp4v video file(s) of the frames: one stereo video (two images a frame) or two."""

    def __init__(self, tmp: Path, layout: str, fps: float):
        self.tmp, self.layout, self.fps = tmp, layout, fps
        self.writers: list = []

    def _open(self, name: str, size: tuple[int, int]):
        import cv2

        path = self.tmp / name
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(self.fps), size, True)
        if not writer.isOpened():
            raise DatasetError(f"{path}: OpenCV cannot write an mp4v video here")
        return writer

    def write(self, left: np.ndarray, right: np.ndarray) -> None:
        import cv2

        h, w = left.shape
        if not self.writers:
            if self.layout == "pair":
                self.writers = [self._open("left.mp4", (w, h)), self._open("right.mp4", (w, h))]
            else:
                size = (2 * w, h) if self.layout == "side_by_side" else (w, 2 * h)
                self.writers = [self._open("stereo.mp4", size)]
        if self.layout == "pair":
            images = [left, right]
        else:
            images = [np.hstack([left, right]) if self.layout == "side_by_side" else np.vstack([left, right])]
        for writer, image in zip(self.writers, images):
            writer.write(cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))

    def close(self) -> None:
        for writer in self.writers:
            writer.release()


def _check_image(image: Any, what: str) -> np.ndarray:
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 2:
        raise DatasetError(f"{what}: expected an (H, W) uint8 image, got {image.dtype} {image.shape}")
    return image


def _write_truth(gt: Path, t: int, truth: FrameTruth, shape: tuple[int, int],
                 present: dict[str, bool], rows: list) -> None:
    name = f"{t:06d}"
    kinds = {"depth": truth.depth is not None, "disparity": truth.disparity is not None,
             "flow": truth.flow is not None}
    for kind, has in kinds.items():
        if kind == "flow" and t == 0:
            continue
        expected = present.setdefault(kind, has)
        if has != expected:
            raise DatasetError(f"frame {t}: truth {kind} is {'given' if has else 'missing'}, "
                               f"unlike the earlier frames")
    mask = np.asarray(truth.mask)
    if mask.shape != shape or not np.issubdtype(mask.dtype, np.integer):
        raise DatasetError(f"frame {t}: truth mask must be an integer {shape} array, "
                           f"got {mask.dtype} {mask.shape}")
    if mask.size and (mask.min() < 0 or mask.max() > 65535):
        raise DatasetError(f"frame {t}: truth mask ids must be in 0..65535")
    _write_png(gt / "mask" / f"{name}.png", mask.astype(np.uint16))
    for kind in ("depth", "disparity"):
        array = getattr(truth, kind)
        if array is not None:
            array = np.asarray(array)
            if array.shape != shape:
                raise DatasetError(f"frame {t}: truth {kind} shape {array.shape}, expected {shape}")
            (gt / kind).mkdir(exist_ok=True)
            _write_npy(gt / kind / f"{name}.npy", array)
    if truth.flow is not None:
        flow = np.asarray(truth.flow)
        if flow.shape != shape + (2,):
            raise DatasetError(f"frame {t}: truth flow shape {flow.shape}, expected {shape + (2,)}")
        (gt / "flow").mkdir(exist_ok=True)
        write_flo(gt / "flow" / f"{name}.flo", flow, truth.flow_valid)
    for pid, state in sorted(truth.states.items()):
        state = np.asarray(state, dtype=np.float64).reshape(-1)
        if state.shape != (12,) or not np.isfinite(state).all():
            raise DatasetError(f"frame {t}: person {pid}: state must be 12 finite numbers")
        rows.append([t, int(pid), *(repr(float(v)) for v in state)])


def write_dataset(out_dir: str | os.PathLike, frames: Iterable[Frame], calib: Calibration | dict,
                  init: dict[int, tuple] | None = None, meta: dict | None = None,
                  progress: bool = False, overwrite: bool = False, frames_format: str = "png",
                  fps: float | None = None) -> Path:
    """Write a dataset folder (layout in ``docs/dataset.md``) and return its path.

    The folder is written into a hidden temporary sibling and renamed into place
    at the end, so a failed or killed run leaves nothing at ``out_dir``; the
    result is validated with :func:`read_dataset` before the rename.

    Args:
        out_dir: the dataset folder to create.
        frames: :class:`Frame` values in order (a generator is fine); either all
            or none carry truth, and a truth field given on one frame is given on
            all (flow from frame 1).
        calib: the calibration (written in the ``Q_cw`` form, exact; without a pose, none is
            written and readers estimate the floor), or a ``calib.yaml`` mapping written as
            it is (a raw stereo calibration, say; checked by the final :func:`read_dataset`).
        init: target id -> first-frame box ``(x0, y0, x1, y1)`` in pixels.
        meta: free mapping for ``meta.yaml`` (scenario, seed, target, renderer).
        progress: show a progress bar.
        overwrite: replace an existing non-empty ``out_dir``.
        frames_format: one of :data:`FRAME_FORMATS`: ``png`` or ``jpg`` files in ``left/`` and
            ``right/``, or mp4v video: ``side_by_side`` or ``top_bottom`` in ``stereo.mp4``
            (``calib.yaml`` then says ``stereo_layout: top_bottom``), ``pair`` in ``left.mp4``
            and ``right.mp4``. Frames of video are not read back exactly (the codec is lossy).
        fps: frame rate of a video (default ``meta["fps"]``, else 25).

    Raises:
        DatasetError: ``out_dir`` exists and is not empty (without ``overwrite``), or
            a frame is malformed.
    """
    out = Path(out_dir)
    if out.exists():
        if not out.is_dir():
            raise DatasetError(f"{out}: exists and is not a folder")
        if any(out.iterdir()) and not overwrite:
            raise DatasetError(f"{out}: exists and is not empty (pass overwrite=True to replace it)")
    if not isinstance(calib, (Calibration, dict)):
        raise DatasetError(f"calib must be a Calibration or a calib.yaml mapping, got {type(calib).__name__}")
    if frames_format not in FRAME_FORMATS:
        raise DatasetError(f"frames_format must be one of {list(FRAME_FORMATS)}, got {frames_format!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        if fps is None:
            fps = float((meta or {}).get("fps", 25.0))
        _write_contents(tmp, frames, calib, init, meta, progress, out, frames_format, fps)
        read_dataset(tmp)
        _publish(tmp, out, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _write_contents(tmp: Path, frames: Iterable[Frame], calib: Calibration | dict,
                    init: dict[int, tuple] | None, meta: dict | None, progress: bool,
                    out: Path, frames_format: str, fps: float) -> None:
    video = None if frames_format in ("png", "jpg") else _VideoOut(tmp, frames_format, fps)
    try:
        shape, with_truth, rows = _write_frames(tmp, frames, progress, out, frames_format, video)
    finally:
        if video is not None:
            video.close()
    calib_yaml = calib.to_dict() if isinstance(calib, Calibration) else dict(calib)
    if frames_format == "top_bottom":
        calib_yaml["stereo_layout"] = "top_bottom"
    _dump_yaml(tmp / "calib.yaml", calib_yaml)
    if init:
        boxes = _check_init(dict(init), (shape[1], shape[0]), f"{out}: init")
        _dump_yaml(tmp / "init.yaml", {"targets": [
            {"id": tid, "box": [int(v) if float(v).is_integer() else v for v in box]}
            for tid, box in boxes.items()]})
    if meta:
        _dump_yaml(tmp / "meta.yaml", dict(meta))
    if with_truth:
        with open(tmp / "gt" / "states.csv", "w", newline="") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(["frame", "person", *STATE_COLUMNS])
            writer.writerows(rows)


def _write_frames(tmp: Path, frames: Iterable[Frame], progress: bool, out: Path, frames_format: str,
                  video: _VideoOut | None) -> tuple[tuple[int, int], bool, list]:
    """Every frame's images (files or ``video``) and truth: ``(shape, with truth, states.csv rows)``."""
    if video is None:
        for side in ("left", "right"):
            (tmp / side).mkdir()
    iterator: Iterable[Frame] = frames
    if progress:
        from tqdm.auto import tqdm
        total = len(frames) if hasattr(frames, "__len__") else None
        iterator = tqdm(frames, total=total, desc=out.name, unit="frame")
    shape = None
    with_truth = None
    present: dict[str, bool] = {}
    rows: list = []
    t = -1
    for t, frame in enumerate(iterator):
        left = _check_image(frame.left, f"frame {t} left")
        right = _check_image(frame.right, f"frame {t} right")
        if shape is None:
            shape = left.shape
        if left.shape != shape or right.shape != shape:
            raise DatasetError(f"frame {t}: images {left.shape} and {right.shape}, "
                               f"expected {shape} like frame 0")
        if with_truth is None:
            with_truth = frame.truth is not None
            if with_truth:
                (tmp / "gt" / "mask").mkdir(parents=True)
        if (frame.truth is not None) != with_truth:
            raise DatasetError(f"frame {t}: truth is {'given' if frame.truth else 'missing'}, "
                               f"unlike frame 0 (give it on all frames or none)")
        if video is None:
            _write_image(tmp / "left" / f"{t:06d}.{frames_format}", left)
            _write_image(tmp / "right" / f"{t:06d}.{frames_format}", right)
        else:
            video.write(left, right)
        if frame.truth is not None:
            _write_truth(tmp / "gt", t, frame.truth, shape, present, rows)
    if t < 0:
        raise DatasetError(f"{out}: no frames to write")
    return shape, bool(with_truth), rows


def _publish(tmp: Path, out: Path, overwrite: bool) -> None:
    os.chmod(tmp, 0o777 & ~umask())
    if not out.exists():
        os.rename(tmp, out)
        return
    if not any(out.iterdir()):
        out.rmdir()
        os.rename(tmp, out)
        return
    if not overwrite:  # something appeared there while we were writing
        raise DatasetError(f"{out}: exists and is not empty (pass overwrite=True to replace it)")
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
    old.rmdir()
    move_into_place(tmp, out, old)
