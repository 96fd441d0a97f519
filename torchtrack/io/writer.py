"""Writing a dataset folder: :func:`write_dataset`, into a hidden temporary folder renamed into place."""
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
from torchtrack.io.images import _write_npy, _write_png, write_flo
from torchtrack.io.sequence import Frame, FrameTruth
from torchtrack.io.text import _dump_yaml

__all__ = ["write_dataset"]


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


def write_dataset(out_dir: str | os.PathLike, frames: Iterable[Frame], calib: Calibration,
                  init: dict[int, tuple] | None = None, meta: dict | None = None,
                  progress: bool = False, overwrite: bool = False) -> Path:
    """Write a dataset folder (layout in ``docs/dataset.md``) and return its path.

    The folder is written into a hidden temporary sibling and renamed into place
    at the end, so a failed or killed run leaves nothing at ``out_dir``; the
    result is validated with :func:`read_dataset` before the rename.

    Args:
        out_dir: the dataset folder to create.
        frames: :class:`Frame` values in order (a generator is fine); either all
            or none carry truth, and a truth field given on one frame is given on
            all (flow from frame 1).
        calib: the calibration (written in the ``Q_cw`` form, exact).
        init: target id -> first-frame box ``(x0, y0, x1, y1)`` in pixels.
        meta: free mapping for ``meta.yaml`` (scenario, seed, target, renderer).
        progress: show a progress bar.
        overwrite: replace an existing non-empty ``out_dir``.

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
    if not isinstance(calib, Calibration):
        raise DatasetError(f"calib must be a Calibration, got {type(calib).__name__}")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    try:
        _write_contents(tmp, frames, calib, init, meta, progress, out)
        read_dataset(tmp)
        _publish(tmp, out, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _write_contents(tmp: Path, frames: Iterable[Frame], calib: Calibration,
                    init: dict[int, tuple] | None, meta: dict | None, progress: bool,
                    out: Path) -> None:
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
        _write_png(tmp / "left" / f"{t:06d}.png", left)
        _write_png(tmp / "right" / f"{t:06d}.png", right)
        if frame.truth is not None:
            _write_truth(tmp / "gt", t, frame.truth, shape, present, rows)
    if t < 0:
        raise DatasetError(f"{out}: no frames to write")
    _dump_yaml(tmp / "calib.yaml", calib.to_dict())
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
