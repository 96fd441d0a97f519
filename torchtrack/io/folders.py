"""The dataset folder layout (``docs/dataset.md``): finding, checking and opening folders.

:func:`read_dataset` checks the frames (``left/`` and ``right/`` PNG or JPEG files, a
``stereo.*`` video or ``left.*`` + ``right.*`` videos), ``calib.yaml``, ``init.yaml``,
``meta.yaml`` and ``gt/`` and returns a lazy :class:`~torchtrack.io.sequence.Sequence`;
:func:`find_datasets` expands folder trees; :func:`group_by_size` groups sequences into
batches of one image size.
"""
from __future__ import annotations

import csv
import io
import math
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from torchtrack.io.calibration import parse_calibration
from torchtrack.io.errors import DatasetError
from torchtrack.io.images import _image_size, _png_size
from torchtrack.io.sequence import Sequence
from torchtrack.io.sources import ImagePairs, VideoPairs
from torchtrack.io.text import _load_yaml, read_text
from torchtrack.yamlio import as_number

__all__ = ["STATE_COLUMNS", "is_dataset_folder", "read_dataset", "find_datasets", "group_by_size"]

STATE_COLUMNS = ("rx", "ry", "rz", "tx", "ty", "tz",
                 "rx_dot", "ry_dot", "rz_dot", "tx_dot", "ty_dot", "tz_dot")
_FRAME_NAME = re.compile(r"^(\d+)\.(png|jpe?g|npy|flo)$", re.IGNORECASE)
_IMAGE_EXTS = ("png", "jpg", "jpeg")
_VIDEO_STEMS = ("stereo", "left", "right")


def _numbered_files(folder: Path, exts: tuple[str, ...], root: Path) -> dict[int, Path]:
    """Map frame number -> file in ``folder``, all of one extension out of ``exts``.

    Errors name unexpected, duplicate or mixed-format files; hidden files are ignored.
    """
    found: dict[int, Path] = {}
    expected = " or ".join(f".{e}" for e in exts)
    try:
        entries = sorted(folder.iterdir())
    except OSError as err:
        raise DatasetError(f"{folder}: cannot list the folder ({err.strerror or err})") from None
    for entry in entries:
        if entry.name.startswith("."):
            continue
        if entry.is_symlink() and not entry.exists():
            raise DatasetError(f"{entry}: broken symbolic link (to {os.readlink(entry)}, which does not exist)")
        m = _FRAME_NAME.match(entry.name)
        if not m or m.group(2).lower() not in exts or not entry.is_file():
            raise DatasetError(f"{entry}: unexpected entry in {entry.parent.relative_to(root)}/ "
                               f"(expected numbered {expected} files such as 000000.{exts[0]})")
        t = int(m.group(1))
        if t in found:
            raise DatasetError(f"{entry}: frame {t} is also given by {found[t]}")
        if found and entry.suffix.lower() != next(iter(found.values())).suffix.lower():
            raise DatasetError(f"{entry}: mixed file formats in {entry.parent.relative_to(root)}/ "
                               f"({next(iter(found.values())).name} is {next(iter(found.values())).suffix})")
        found[t] = entry
    return found


def _check_contiguous(found: dict[int, Path], folder: Path, ext: str, start: int = 0) -> int:
    """Number of frames in ``found``, which must be ``start .. start+n-1``."""
    if not found:
        raise DatasetError(f"{folder}: no .{ext} frames")
    n = max(found) + 1 - start
    if min(found) < start:
        raise DatasetError(f"{found[min(found)]}: frame numbers must start at {start:06d}")
    missing = [t for t in range(start, start + n) if t not in found]
    if missing:
        listed = ", ".join(f"{t:06d}.{ext}" for t in missing[:5])
        raise DatasetError(f"{folder}: numbering gap, missing {listed}"
                           f"{' ...' if len(missing) > 5 else ''} (frames must be numbered "
                           f"contiguously from {start:06d})")
    return n


def _check_same_frames(found: dict[int, Path], ref: dict[int, Path], folder: Path, ext: str,
                       ref_folder: str, skip: frozenset = frozenset()) -> None:
    """``found`` has a file for every frame of ``ref`` but ``skip`` and no other; ``ref_folder`` names
    ``ref`` in messages (a folder, or a video: then ``ref``'s names are frame numbers)."""
    video = "/" not in ref_folder and "." in ref_folder
    for t, p in ref.items():
        if t not in found and t not in skip:
            has = f"{ref_folder} has frame {t}" if video else f"{ref_folder}/{p.name} exists"
            raise DatasetError(f"{folder / f'{p.stem}.{ext}'}: missing ({has})")
    for t, p in sorted(found.items()):
        if t not in ref:
            raise DatasetError(f"{p}: extra frame, {ref_folder}{'' if video else '/'} has no frame {t:06d}")


def _video_files(root: Path) -> dict[str, list[Path]]:
    """The files of ``root`` named ``stereo.*``, ``left.*`` or ``right.*`` (not hidden), by stem."""
    out: dict[str, list[Path]] = {stem: [] for stem in _VIDEO_STEMS}
    try:
        entries = sorted(root.iterdir())
    except OSError:
        return out
    for entry in entries:
        if entry.stem in out and entry.suffix and not entry.name.startswith(".") and entry.is_file():
            out[entry.stem].append(entry)
    return out


def is_dataset_folder(path: str | os.PathLike) -> bool:
    """Whether ``path`` looks like a dataset folder (has ``left/`` or ``right/``, or a file named
    ``stereo.*``, ``left.*`` or ``right.*``)."""
    path = Path(path)
    return ((path / "left").is_dir() or (path / "right").is_dir()
            or any(_video_files(path).values()))


def _read_init(path: Path, size: tuple[int, int]) -> tuple[dict[int, tuple], bool]:
    """``init.yaml``: the targets' boxes, and whether it asks for the persons to be found (``init: detect``)."""
    data = _load_yaml(path)
    if isinstance(data, dict) and "init" in data:
        if data != {"init": "detect"}:
            raise DatasetError(f"{path}: 'init' takes the value 'detect' alone (the persons found in the first "
                               f"frames) instead of a 'targets' list, got {data!r}")
        return {}, True
    if not isinstance(data, dict) or "targets" not in data:
        raise DatasetError(f"{path}: expected a mapping with a 'targets' list, or 'init: detect'")
    unknown = sorted(set(map(str, data)) - {"targets"})
    if unknown:
        raise DatasetError(f"{path}: unknown key(s) {unknown}; the only key is 'targets'")
    targets = data["targets"]
    if not isinstance(targets, list) or not targets:
        raise DatasetError(f"{path}: 'targets' must be a non-empty list of {{id, box}}")
    return _check_init({_target_id(path, i, t): _target_box(path, i, t)
                        for i, t in enumerate(targets)}, size, path, len(targets)), False


def _target_id(path: Path, i: int, target: Any) -> int:
    if not isinstance(target, dict) or set(target) != {"id", "box"}:
        raise DatasetError(f"{path}: targets[{i}] must be a mapping with exactly the keys id and box")
    tid = target["id"]
    if isinstance(tid, bool) or not isinstance(tid, int) or tid < 0:
        raise DatasetError(f"{path}: targets[{i}].id must be a non-negative integer, got {tid!r}")
    return tid


def _target_box(path: Path, i: int, target: dict) -> tuple:
    box = target["box"]
    if (not isinstance(box, (list, tuple)) or len(box) != 4
            or any(as_number(v) is None for v in box)):
        raise DatasetError(f"{path}: targets[{i}].box must be [x0, y0, x1, y1] numbers, got {box!r}")
    return tuple(as_number(v) for v in box)


def _check_init(init: dict[int, tuple], size: tuple[int, int], where: Path | str,
                count: int | None = None) -> dict[int, tuple]:
    if count is not None and len(init) != count:
        raise DatasetError(f"{where}: duplicate target ids")
    w, h = size
    out = {}
    for tid, box in init.items():
        if len(box) != 4 or not all(math.isfinite(float(v)) for v in box):
            raise DatasetError(f"{where}: target {tid}: box must be 4 finite numbers, got {box!r}")
        x0, y0, x1, y1 = (float(v) for v in box)
        if not (x1 > x0 and y1 > y0):
            raise DatasetError(f"{where}: target {tid}: box {list(box)} is empty (need x1 > x0 and y1 > y0)")
        if x0 < 0 or y0 < 0 or x1 > w or y1 > h:
            raise DatasetError(f"{where}: target {tid}: box {list(box)} is outside the {w}x{h} image")
        out[int(tid)] = (x0, y0, x1, y1)
    return out


def _read_states(path: Path, num_frames: int) -> dict[int, dict[int, np.ndarray]]:
    text = read_text(path)
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as err:
        raise DatasetError(f"{path}: not a readable CSV file ({err})") from None
    expected = ["frame", "person", *STATE_COLUMNS]
    if not rows or [c.strip() for c in rows[0]] != expected:
        raise DatasetError(f"{path}: header must be {','.join(expected)}")
    states: dict[int, dict[int, np.ndarray]] = {}
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(expected):
            raise DatasetError(f"{path}: line {line}: {len(row)} columns, expected {len(expected)}")
        try:
            t, pid = int(row[0]), int(row[1])
            values = np.array([float(v) for v in row[2:]], dtype=np.float64)
        except ValueError:
            raise DatasetError(f"{path}: line {line}: not a number") from None
        if not 0 <= t < num_frames:
            raise DatasetError(f"{path}: line {line}: frame {t} outside 0..{num_frames - 1}")
        if pid <= 0 or pid > 65535:
            raise DatasetError(f"{path}: line {line}: person id {pid} must be in 1..65535")
        if not np.isfinite(values).all():
            raise DatasetError(f"{path}: line {line}: state values must be finite")
        if pid in states.setdefault(t, {}):
            raise DatasetError(f"{path}: line {line}: frame {t}, person {pid} given twice")
        states[t][pid] = values
    return states


def _read_truth(root: Path, num_frames: int, size: tuple[int, int], frames: dict[int, Path], frames_name: str):
    """``gt/``: its files per kind and frame, and the states; ``frames`` (named ``frames_name``) are
    the sequence's frames that every truth folder must match."""
    gt = root / "gt"
    states_path = gt / "states.csv"
    if not states_path.is_file():
        raise DatasetError(f"{states_path}: missing (required when gt/ exists)")
    if not (gt / "mask").is_dir():
        raise DatasetError(f"{gt / 'mask'}: missing (required when gt/ exists)")
    files: dict[str, dict[int, Path]] = {}
    for name, exts in (("mask", ("png",)), ("depth", ("npy",)),
                       ("disparity", ("npy", "png")), ("flow", ("flo",))):
        folder = gt / name
        if not folder.is_dir():
            continue
        found = _numbered_files(folder, exts, root)
        ext = next(iter(found.values())).suffix[1:] if found else exts[0]
        skip = frozenset({0}) if name == "flow" else frozenset()
        _check_same_frames(found, frames, folder, ext, frames_name, skip)
        if ext == "png":
            for p in found.values():
                if _png_size(p) != size:
                    raise DatasetError(f"{p}: size {'x'.join(map(str, _png_size(p)))}, "
                                       f"expected {size[0]}x{size[1]} like the frames")
        files[name] = found
    unknown = sorted(e.name for e in gt.iterdir()
                     if not e.name.startswith(".") and e.name not in
                     {"states.csv", "mask", "depth", "disparity", "flow"})
    if unknown:
        raise DatasetError(f"{gt}: unexpected entries {unknown}")
    return files, _read_states(states_path, num_frames)


def _image_pairs(root: Path) -> ImagePairs:
    """``left/`` and ``right/``: numbered, paired, all of one size (from the headers)."""
    for side in ("left", "right"):
        if not (root / side).is_dir():
            raise DatasetError(f"{root}: not a dataset folder (no {side}/ folder)")
    left = _numbered_files(root / "left", _IMAGE_EXTS, root)
    right = _numbered_files(root / "right", _IMAGE_EXTS, root)
    ext = next(iter(left.values())).suffix[1:] if left else "png"
    num_frames = _check_contiguous(left, root / "left", ext)
    _check_same_frames(right, left, root / "right", next(iter(right.values())).suffix[1:] if right else ext, "left")
    size = _image_size(left[0])
    for t in range(num_frames):
        for p in (left[t], right[t]):
            other = _image_size(p)
            if other != size:
                raise DatasetError(f"{p}: size {other[0]}x{other[1]} differs from "
                                   f"{left[0]} ({size[0]}x{size[1]})")
    return ImagePairs([left[t] for t in range(num_frames)], [right[t] for t in range(num_frames)], size)


def _video_pair_files(root: Path, videos: dict[str, list[Path]]) -> tuple[tuple[Path, ...], bool]:
    """The video file(s) of a folder without image folders: ``((stereo,), True)`` or ``((left, right), False)``."""
    stereo, left, right = videos["stereo"], videos["left"], videos["right"]
    for name, found in videos.items():
        if len(found) > 1:
            raise DatasetError(f"{root}: several {name}.* files ({', '.join(p.name for p in found)}); keep one")
    if stereo and (left or right):
        raise DatasetError(f"{root}: holds {stereo[0].name} and {(left or right)[0].name}: give either one "
                           f"stereo video or a left and a right one")
    if stereo:
        return (stereo[0],), True
    if left and right:
        return (left[0], right[0]), False
    if left or right:
        have = (left or right)[0]
        raise DatasetError(f"{have}: no {'right' if left else 'left'}.* video beside it (two videos are "
                           f"left.* and right.*)")
    raise DatasetError(f"{root}: not a dataset folder (no left/ and right/ folders, no stereo.* video, "
                       f"no left.* and right.* videos)")


def _frames_source(root: Path, layout: str | None, default_layout: str | None):
    """The folder's frames: image folders or video(s), and the name messages give them."""
    videos = _video_files(root)
    has_images = (root / "left").is_dir() or (root / "right").is_dir()
    if has_images and any(videos.values()):
        names = ", ".join(p.name for found in videos.values() for p in found)
        raise DatasetError(f"{root}: holds image folders (left/, right/) and video files ({names}); give the "
                           f"frames once")
    if has_images:
        if layout is not None:
            raise DatasetError(f"{root / 'calib.yaml'}: stereo_layout applies to a single stereo.* video, "
                               f"and this folder has left/ and right/ image folders")
        return _image_pairs(root)
    paths, single = _video_pair_files(root, videos)
    if layout is not None and not single:
        raise DatasetError(f"{root / 'calib.yaml'}: stereo_layout applies to a single stereo.* video, and this "
                           f"folder has {paths[0].name} and {paths[1].name}")
    return VideoPairs.open(paths, (layout or default_layout or "side_by_side") if single else "pair")


def _read_meta(path: Path) -> dict:
    if not path.exists():
        return {}
    meta = _load_yaml(path)
    if meta is None:
        return {}
    if not isinstance(meta, dict):
        raise DatasetError(f"{path}: expected a mapping, got {type(meta).__name__}")
    return meta


def read_dataset(path: str | os.PathLike, stereo_layout: str | None = None) -> Sequence:
    """Open and validate a dataset folder; images and truth are read lazily per frame.

    Checked here: the frames (``left/`` and ``right/`` exist, are numbered contiguously
    from 000000 and pair up one to one, every frame of the first one's size from the PNG or
    JPEG headers; or the video file(s) open, with their frame count and size); ``calib.yaml``
    (a raw calibration is rectified here, its ``image_size`` the frames'), ``init.yaml``,
    ``meta.yaml`` and ``gt/states.csv`` parse and are valid, ``gt/`` has a file per frame. A
    frame whose data is corrupt is reported by :meth:`Sequence.frame` when it is read.

    Args:
        path: the dataset folder.
        stereo_layout: how a single ``stereo.*`` video holds the pair when ``calib.yaml`` has no
            ``stereo_layout`` key (``side_by_side``, the default, or ``top_bottom``).

    Raises:
        DatasetError: naming the file and the problem.
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder")
    if not is_dataset_folder(root):
        raise DatasetError(f"{root}: not a dataset folder (no left/ folder)")
    calib_path = root / "calib.yaml"
    parsed = None
    if calib_path.exists():
        parsed = parse_calibration(_load_yaml(calib_path, opencv=True), where=str(calib_path))
    source = _frames_source(root, parsed.stereo_layout if parsed else None, stereo_layout)
    size = tuple(source.size)
    if parsed is None:
        raise DatasetError(f"{calib_path}: missing calibration file")
    calib, rect = parsed.calib, parsed.rectification
    try:
        if rect is not None and tuple(rect.size) != size:
            raise DatasetError(f"image_size {rect.size[0]}x{rect.size[1]} does not match the frames "
                               f"({size[0]}x{size[1]})")
        calib.check_image(size)
    except DatasetError as err:
        raise DatasetError(f"{calib_path}: {err}") from None

    init_path = root / "init.yaml"
    init, detect = _read_init(init_path, size) if init_path.exists() else ({}, False)
    if rect is not None and init:  # boxes drawn on the recorded frames: into the rectified image
        init = _check_init({tid: rect.rectify_box(box) for tid, box in init.items()}, size,
                           f"{init_path} (rectified)")
    meta = _read_meta(root / "meta.yaml")

    truth_files = states = None
    if (root / "gt").is_dir():
        if source.kind == "images":
            frames, name = dict(enumerate(source.left_paths)), "left"
        else:
            frames, name = {t: Path(f"{t:06d}") for t in range(source.num_frames)}, source.paths[0].name
        truth_files, states = _read_truth(root, source.num_frames, size, frames, name)
    return Sequence(root, calib, source, init, meta, truth_files, states, rectification=rect,
                    calib_record=parsed.record, detect=detect)


def find_datasets(paths: str | os.PathLike | Iterable[str | os.PathLike]) -> list[Path]:
    """Dataset folders given by ``paths``: each a dataset folder or a tree of them.

    A folder counts as a dataset when it has ``left/`` or ``right/``; the search
    does not descend into datasets and skips hidden folders (names starting with
    ``.``, such as an unfinished write). Results keep the order of ``paths`` and
    are sorted within each tree; a folder reached twice (the same path spelled
    differently, or through a symbolic link) is listed once.

    Raises:
        DatasetError: naming a path that does not exist or holds no dataset.
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    out: list[Path] = []
    seen: set[Path] = set()
    for p in map(Path, paths):
        if not p.exists():
            raise DatasetError(f"{p}: does not exist")
        if not p.is_dir():
            raise DatasetError(f"{p}: not a folder")
        found = [p] if is_dataset_folder(p) else []
        if not found:
            for dirpath, dirnames, _ in os.walk(p, followlinks=True):
                dirnames[:] = sorted(d for d in dirnames if not d.startswith("."))
                here = Path(dirpath)
                if here != p and is_dataset_folder(here):
                    found.append(here)
                    dirnames[:] = []
        if not found:
            raise DatasetError(f"{p}: no dataset folder found (a dataset has left/ and right/)")
        for d in found:
            key = d.resolve()
            if key not in seen:  # the same folder given twice (base, ./base/, /abs/base, a link)
                seen.add(key)
                out.append(d)
    return out


def group_by_size(sequences: Iterable[Sequence]) -> list[list[Sequence]]:
    """Sequences grouped by image size, groups in order of first appearance."""
    groups: dict[tuple[int, int], list[Sequence]] = {}
    for seq in sequences:
        groups.setdefault(tuple(seq.size), []).append(seq)
    return list(groups.values())


def batches_by_size(sequences: Iterable[Sequence], batch_size: int) -> list[list[Sequence]]:
    """Batches of at most ``batch_size`` sequences of one image size: :func:`group_by_size`'s groups
    in turn, each cut in order.

    Example:
        >>> class S:
        ...     def __init__(self, size): self.size = size
        >>> seqs = [S((320, 240)), S((640, 480)), S((320, 240)), S((320, 240))]
        >>> [[seqs.index(s) for s in b] for b in batches_by_size(seqs, 2)]
        [[0, 2], [3], [1]]
    """
    return [group[i:i + batch_size] for group in group_by_size(sequences) for i in range(0, len(group), batch_size)]
