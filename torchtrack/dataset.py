"""Dataset folders: stereo sequences on disk, their calibration, targets and ground truth.

The layout (documented in ``docs/dataset.md``)::

    SEQ/
      left/000000.png ...        grey 8-bit PNG frames (RGB is converted to grey)
      right/000000.png ...       same numbers, same size
      calib.yaml                 f, cx, cy (px), baseline (m), and
                                 camera_height (m) + camera_tilt_deg, or Q_cw (4x4)
      init.yaml                  optional: targets: [{id: 1, box: [x0, y0, x1, y1]}]
      meta.yaml                  optional: free mapping (scenario, seed, target, renderer)
      gt/                        optional ground truth
        states.csv               frame, person, the 12-D state of docs/method.md section 4.3
        mask/000000.png          16-bit (or 8-bit) person id, 0 = background
        depth/000000.npy         float32 metres, inf where no surface
        disparity/000000.npy     float32 px, 0 = unknown (or KITTI 16-bit .png)
        flow/000001.flo          Middlebury .flo, from t-1 to t on frame t's grid

:func:`write_dataset` writes a folder atomically, :func:`read_dataset` validates
one and returns a lazy :class:`Sequence`, :func:`find_datasets` expands folder
trees, and :class:`BatchReader` yields ``(B, H, W)`` float32 image batches over
sequences of different lengths with a validity mask (docs/method.md section 3).

Every problem with a folder raises :class:`DatasetError` whose message names the
file and what is wrong with it.

Example:
    >>> import tempfile, numpy as np
    >>> rng = np.random.default_rng(0)
    >>> frames = [Frame(rng.integers(0, 256, (24, 32), dtype=np.uint8),
    ...                 rng.integers(0, 256, (24, 32), dtype=np.uint8)) for _ in range(3)]
    >>> calib = Calibration.from_height_tilt(40.0, 15.5, 11.5, 0.1, height=1.2, tilt_rad=0.0)
    >>> root = tempfile.mkdtemp()
    >>> seq = read_dataset(write_dataset(root + "/seq", frames, calib, init={1: (4, 4, 20, 20)}))
    >>> seq.num_frames, seq.size, seq.init
    (3, (32, 24), {1: (4.0, 4.0, 20.0, 20.0)})
    >>> bool((seq.frame(2).left == frames[2].left).all())
    True
"""
from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import shutil
import struct
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
import torch
import yaml

from torchtrack.camera import Camera
from torchtrack.yamlio import as_number, load_yaml

__all__ = [
    "DatasetError",
    "Calibration",
    "FrameTruth",
    "Frame",
    "Sequence",
    "BatchFrame",
    "BatchReader",
    "STATE_COLUMNS",
    "write_dataset",
    "read_dataset",
    "find_datasets",
    "group_by_size",
    "is_dataset_folder",
    "read_flo",
    "write_flo",
    "read_text",
    "TILT_RANGE_DEG",
    "PRINCIPAL_POINT_MARGIN",
]

STATE_COLUMNS = ("rx", "ry", "rz", "tx", "ty", "tz",
                 "rx_dot", "ry_dot", "rz_dot", "tx_dot", "ty_dot", "tz_dot")
FLO_MAGIC = 202021.25
FLO_UNKNOWN = 1e10
# A .flo component with magnitude above this is "unknown" (the Middlebury convention).
FLO_UNKNOWN_THRESHOLD = 1e9
KITTI_DISPARITY_SCALE = 256.0
_FRAME_NAME = re.compile(r"^(\d+)\.(png|npy|flo)$")
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_CALIB_KEYS = {"f", "cx", "cy", "baseline", "camera_height", "camera_tilt_deg", "Q_cw"}
#: The camera's downward tilt a calibration may have, degrees: a camera that looks at people
#: on a floor (steeper ones see the floor only, or the ceiling).
TILT_RANGE_DEG = (-60.0, 60.0)
#: How far beyond the image's edges the principal point may lie, as a share of the image's size.
PRINCIPAL_POINT_MARGIN = 0.5


class DatasetError(ValueError):
    """A dataset folder, or a file in it, is missing or malformed; the message names the file."""


# --------------------------------------------------------------------------- calibration


def _q_from_height_tilt(height: float, tilt_rad: float) -> np.ndarray:
    # Same convention as torchtrack.camera.camera_to_world_from_height_tilt, in float64.
    c, s = math.cos(tilt_rad), math.sin(tilt_rad)
    return np.array([[1.0, 0.0, 0.0, 0.0],
                     [0.0, -c, -s, height],
                     [0.0, -s, c, 0.0],
                     [0.0, 0.0, 0.0, 1.0]], dtype=np.float64)


def _check_height_tilt(height: float, tilt_deg: float, height_key: str, tilt_key: str) -> str | None:
    if not height > 0:
        return f"{height_key} {height} must be > 0 (the camera's height above the floor, metres)"
    lo, hi = TILT_RANGE_DEG
    if not lo <= tilt_deg <= hi:
        return f"{tilt_key} {tilt_deg:g} is outside {lo:g}..{hi:g} degrees (positive looking down)"
    return None


def _implausible_pose(q: np.ndarray) -> str | None:
    """Why a rigid ``Q_cw`` is no camera looking at people on the floor, or ``None``."""
    tilt = math.degrees(math.asin(max(-1.0, min(1.0, -float(q[1, 2])))))
    return _check_height_tilt(float(q[1, 3]), tilt, "Q_cw[1][3] (camera height)",
                              "the tilt of Q_cw's optical axis, asin(-Q_cw[1][2]),")


def _check_q_cw(q: np.ndarray) -> str | None:
    """Why ``q`` is not a rigid camera-to-world transform, or ``None`` when it is."""
    if q.shape != (4, 4):
        return f"Q_cw must be 4x4, got shape {q.shape}"
    if not np.isfinite(q).all():
        return "Q_cw must be finite"
    if not np.allclose(q[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        return f"the last row of Q_cw must be [0, 0, 0, 1], got {q[3].tolist()}"
    rot = q[:3, :3]
    if np.abs(rot @ rot.T - np.eye(3)).max() > 1e-4:
        return "the rotation part of Q_cw is not orthonormal (tolerance 1e-4)"
    return None


@dataclass(frozen=True)
class Calibration:
    """Rectified stereo calibration of one sequence.

    Attributes:
        f: focal length in pixels (both cameras, rectified).
        cx, cy: principal point of the left (reference) camera in pixels.
        baseline: stereo baseline in metres (the right camera at ``+baseline`` along x).
        Q_cw: ``(4, 4)`` float64 camera-to-world transform of the left camera
            (world Y up, floor the XZ plane; docs/method.md section 4.1).

    Raises:
        DatasetError: for a non-positive or non-finite ``f`` or ``baseline``, a
            non-finite principal point, or a ``Q_cw`` that is not rigid.
    """

    f: float
    cx: float
    cy: float
    baseline: float
    Q_cw: np.ndarray = field(compare=False)

    def __post_init__(self):
        for name in ("f", "cx", "cy", "baseline"):
            try:
                value = float(getattr(self, name))
            except (TypeError, ValueError):
                raise DatasetError(f"{name} must be a number, got {getattr(self, name)!r}") from None
            if not math.isfinite(value):
                raise DatasetError(f"{name} must be finite, got {value}")
            if name in ("f", "baseline") and value <= 0:
                raise DatasetError(f"{name} must be positive, got {value}")
            object.__setattr__(self, name, value)
        try:
            q = np.array(self.Q_cw, dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(f"Q_cw must be a 4x4 list of numbers, got {self.Q_cw!r}") from None
        problem = _check_q_cw(q) or _implausible_pose(q)
        if problem:
            raise DatasetError(problem)
        q.setflags(write=False)
        object.__setattr__(self, "Q_cw", q)

    @property
    def height(self) -> float:
        """Height of the camera centre above the floor, m (``Q_cw[1][3]``)."""
        return float(self.Q_cw[1, 3])

    @property
    def tilt_deg(self) -> float:
        """Downward tilt of the optical axis, degrees (``asin(-Q_cw[1][2])``)."""
        return math.degrees(math.asin(max(-1.0, min(1.0, -float(self.Q_cw[1, 2])))))

    def check_image(self, size: tuple[int, int]) -> None:
        """Raise :class:`DatasetError` when the principal point is neither inside a ``size = (W, H)``
        image nor near it (within :data:`PRINCIPAL_POINT_MARGIN` of its size beyond an edge)."""
        for name, value, extent in (("cx", self.cx, size[0]), ("cy", self.cy, size[1])):
            lo, hi = -PRINCIPAL_POINT_MARGIN * extent, (1 + PRINCIPAL_POINT_MARGIN) * extent
            if not lo <= value <= hi:
                raise DatasetError(f"{name} {value} is not inside or near the {size[0]}x{size[1]} image "
                                   f"(a principal point lies within {lo:g}..{hi:g})")

    def __eq__(self, other) -> bool:
        if not isinstance(other, Calibration):
            return NotImplemented
        return ((self.f, self.cx, self.cy, self.baseline)
                == (other.f, other.cx, other.cy, other.baseline)
                and np.array_equal(self.Q_cw, other.Q_cw))

    __hash__ = None

    @classmethod
    def from_height_tilt(cls, f: float, cx: float, cy: float, baseline: float,
                         height: float, tilt_rad: float) -> "Calibration":
        """Calibration of a camera ``height`` metres above the floor, pitched down by ``tilt_rad``."""
        for name, value in (("height", height), ("tilt", tilt_rad)):
            if not math.isfinite(float(value)):
                raise DatasetError(f"camera {name} must be finite, got {value}")
        problem = _check_height_tilt(float(height), math.degrees(float(tilt_rad)), "camera_height",
                                     "camera_tilt_deg")
        if problem:
            raise DatasetError(problem)
        return cls(f, cx, cy, baseline, _q_from_height_tilt(float(height), float(tilt_rad)))

    def to_camera(self, device=None, dtype=torch.float32) -> Camera:
        """The calibration as a :class:`~torchtrack.camera.Camera` batch of one."""
        return Camera.create(self.f, self.cx, self.cy, self.baseline,
                             Q_cw=torch.tensor(self.Q_cw.copy(), dtype=dtype, device=device),
                             dtype=dtype, device=device)

    def to_dict(self) -> dict:
        """The ``calib.yaml`` mapping (``Q_cw`` form, exact floats)."""
        return {"f": self.f, "cx": self.cx, "cy": self.cy, "baseline": self.baseline,
                "Q_cw": [[float(v) for v in row] for row in self.Q_cw]}

    @classmethod
    def from_dict(cls, data: Any, where: str = "calib.yaml") -> "Calibration":
        """Parse a ``calib.yaml`` mapping; errors name ``where``."""
        if not isinstance(data, dict):
            raise DatasetError(f"{where}: expected a mapping of calibration keys, got {type(data).__name__}")
        unknown = sorted(set(map(str, data)) - _CALIB_KEYS)
        if unknown:
            raise DatasetError(f"{where}: unknown key(s) {unknown}; valid keys are {sorted(_CALIB_KEYS)}")
        for key in ("f", "cx", "cy", "baseline"):
            if key not in data:
                raise DatasetError(f"{where}: missing key '{key}'")
        has_q = "Q_cw" in data
        has_pose = "camera_height" in data or "camera_tilt_deg" in data
        if has_q and has_pose:
            raise DatasetError(f"{where}: give either Q_cw or camera_height/camera_tilt_deg, not both")
        values = {}
        for key in ("f", "cx", "cy", "baseline", "camera_height", "camera_tilt_deg"):
            if key in data:
                v = as_number(data[key])
                if v is None:
                    raise DatasetError(f"{where}: '{key}' must be a number, got {data[key]!r}")
                values[key] = v
        try:
            if has_q:
                return cls(values["f"], values["cx"], values["cy"], values["baseline"], data["Q_cw"])
            if "camera_height" not in values:
                raise DatasetError("missing key 'camera_height' (or give Q_cw)")
            return cls.from_height_tilt(values["f"], values["cx"], values["cy"], values["baseline"],
                                        values["camera_height"],
                                        math.radians(values.get("camera_tilt_deg", 0.0)))
        except DatasetError as err:
            raise DatasetError(f"{where}: {err}") from None


# --------------------------------------------------------------------------- frames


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


# --------------------------------------------------------------------------- file formats


def write_flo(path: str | os.PathLike, flow: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write ``(H, W, 2)`` flow as Middlebury ``.flo``; pixels not ``valid`` get 1e10 (unknown)."""
    flow = np.asarray(flow, dtype=np.float32)
    if flow.ndim != 3 or flow.shape[2] != 2:
        raise DatasetError(f"{path}: flow must be (H, W, 2), got shape {flow.shape}")
    if valid is None:
        valid = np.isfinite(flow).all(-1)
    out = np.where(np.asarray(valid, dtype=bool)[..., None], flow, np.float32(FLO_UNKNOWN))
    h, w = flow.shape[:2]
    with open(path, "wb") as fh:
        fh.write(struct.pack("<fii", FLO_MAGIC, w, h))
        fh.write(out.astype("<f4").tobytes())


def read_flo(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a Middlebury ``.flo`` file: ``(flow (H, W, 2) float32, valid (H, W) bool)``.

    Unknown components (magnitude above 1e9, or not finite) make the pixel invalid;
    invalid pixels read as 0.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as err:
        raise DatasetError(f"{path}: cannot read flow file ({err.strerror})") from None
    if len(data) < 12:
        raise DatasetError(f"{path}: corrupt .flo file (only {len(data)} bytes)")
    magic, w, h = struct.unpack("<fii", data[:12])
    if magic != FLO_MAGIC:
        raise DatasetError(f"{path}: not a .flo file (magic {magic}, expected {FLO_MAGIC})")
    if w <= 0 or h <= 0 or len(data) != 12 + 8 * w * h:
        raise DatasetError(f"{path}: corrupt .flo file ({len(data)} bytes for a {w}x{h} flow)")
    flow = np.frombuffer(data, dtype="<f4", offset=12).reshape(h, w, 2).astype(np.float32)
    valid = (np.isfinite(flow) & (np.abs(flow) < FLO_UNKNOWN_THRESHOLD)).all(-1)
    flow = np.where(valid[..., None], flow, np.float32(0.0))
    return flow, valid


def _png_size(path: Path) -> tuple[int, int]:
    """``(W, H)`` from a PNG header, without decoding the image."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(24)
    except OSError as err:
        raise DatasetError(f"{path}: cannot read image ({err.strerror})") from None
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise DatasetError(f"{path}: not a readable PNG image (bad or truncated header)")
    w, h = struct.unpack(">II", head[16:24])
    if w == 0 or h == 0:
        raise DatasetError(f"{path}: PNG image has zero size")
    return w, h


def _decode_png(path: Path, flags: int) -> np.ndarray:
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise DatasetError(f"{path}: cannot read image ({err.strerror})") from None
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise DatasetError(f"{path}: unreadable or corrupt PNG image")
    return image


def _read_grey(path: Path) -> np.ndarray:
    """An 8-bit grey ``(H, W)`` image; colour images are converted to grey."""
    image = _decode_png(path, cv2.IMREAD_UNCHANGED)
    if image.dtype != np.uint8:
        raise DatasetError(f"{path}: image must be 8-bit, got {image.dtype}")
    if image.ndim == 3:
        code = {3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}.get(image.shape[2])
        if code is None:
            image = image[..., 0] if image.shape[2] == 1 else None
            if image is None:
                raise DatasetError(f"{path}: unsupported channel count")
        else:
            image = cv2.cvtColor(image, code)
    return np.ascontiguousarray(image)


def _read_uint16(path: Path, allow_8bit: bool = False) -> np.ndarray:
    """A single-channel 16-bit PNG (or, with ``allow_8bit``, 8-bit, widened) as ``(H, W)`` uint16."""
    image = _decode_png(path, cv2.IMREAD_UNCHANGED)
    if allow_8bit and image.dtype == np.uint8 and image.ndim == 2:
        return image.astype(np.uint16)
    if image.dtype != np.uint16 or image.ndim != 2:
        bits = "8- or 16-bit" if allow_8bit else "16-bit"
        raise DatasetError(f"{path}: must be a single-channel {bits} PNG, got {image.dtype} "
                           f"with shape {image.shape}")
    return image


def _read_npy(path: Path, shape: tuple[int, int]) -> np.ndarray:
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as err:
        raise DatasetError(f"{path}: unreadable or corrupt .npy file ({err})") from None
    if array.shape != shape:
        raise DatasetError(f"{path}: shape {array.shape}, expected {shape} (H, W)")
    if array.dtype != np.float32:
        raise DatasetError(f"{path}: dtype {array.dtype}, expected float32")
    return array


def _write_png(path: Path, image: np.ndarray) -> None:
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise DatasetError(f"{path}: PNG encoding failed")
    path.write_bytes(buf.tobytes())


def _write_npy(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as fh:
        np.save(fh, np.ascontiguousarray(array, dtype=np.float32), allow_pickle=False)


def read_text(path: Path) -> str:
    """The UTF-8 text of ``path``; :class:`DatasetError` naming the file for an unreadable
    file, a folder, or bytes that are not UTF-8 (with the first bad byte and its offset)."""
    try:
        data = Path(path).read_bytes()
    except IsADirectoryError:
        raise DatasetError(f"{path}: is a folder, expected a file") from None
    except OSError as err:
        raise DatasetError(f"{path}: cannot read ({err.strerror or err})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DatasetError(f"{path}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start})") from None


def _load_yaml(path: Path) -> Any:
    text = read_text(path)
    try:
        return load_yaml(text)
    except yaml.YAMLError as err:
        raise DatasetError(f"{path}: not valid YAML ({err})".replace("\n", " ")) from None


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
        if not m or m.group(2) not in exts or not entry.is_file():
            raise DatasetError(f"{entry}: unexpected entry in {entry.parent.relative_to(root)}/ "
                               f"(expected numbered {expected} files such as 000000.{exts[0]})")
        t = int(m.group(1))
        if t in found:
            raise DatasetError(f"{entry}: frame {t} is also given by {found[t]}")
        if found and entry.suffix != next(iter(found.values())).suffix:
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
    for t, p in ref.items():
        if t not in found and t not in skip:
            raise DatasetError(f"{folder / f'{p.stem}.{ext}'}: missing ({ref_folder}/{p.name} exists)")
    for t, p in sorted(found.items()):
        if t not in ref:
            raise DatasetError(f"{p}: extra frame, {ref_folder}/ has no frame {t:06d}")


# --------------------------------------------------------------------------- reading


def is_dataset_folder(path: str | os.PathLike) -> bool:
    """Whether ``path`` looks like a dataset folder (has ``left/`` or ``right/``)."""
    path = Path(path)
    return (path / "left").is_dir() or (path / "right").is_dir()


class Sequence:
    """A validated dataset folder; frames are read lazily with :meth:`frame`.

    Attributes:
        path: the folder.
        calib: its :class:`Calibration`.
        num_frames: number of stereo frames ``T``.
        size: ``(W, H)`` in pixels.
        init: target id -> ``(x0, y0, x1, y1)`` first-frame box (empty without init.yaml).
        meta: the ``meta.yaml`` mapping (empty without it).
        has_truth: whether ``gt/`` is present.
        left_paths, right_paths: the frame files, index ``t``.
    """

    def __init__(self, path: Path, calib: Calibration, left_paths: list[Path],
                 right_paths: list[Path], size: tuple[int, int], init: dict[int, tuple],
                 meta: dict, truth_files: dict[str, dict[int, Path]] | None,
                 states: dict[int, dict[int, np.ndarray]] | None):
        self.path = path
        self.calib = calib
        self.left_paths = left_paths
        self.right_paths = right_paths
        self.size = size
        self.init = init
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
        reformatted ``calib.yaml`` keeps it; ``init``: the targets' boxes; ``frames``: the image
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
                 "init": digest({str(k): list(v) for k, v in sorted(self.init.items())}),
                 "frames": digest({"size": list(self.size), "files": frames})}
        parts["all"] = digest(parts)
        return parts

    def _index(self, t: int) -> int:
        t = int(t)
        if not 0 <= t < self.num_frames:
            raise IndexError(f"{self.path}: frame {t} out of range 0..{self.num_frames - 1}")
        return t


def _read_init(path: Path, size: tuple[int, int]) -> dict[int, tuple]:
    data = _load_yaml(path)
    if not isinstance(data, dict) or "targets" not in data:
        raise DatasetError(f"{path}: expected a mapping with a 'targets' list")
    unknown = sorted(set(map(str, data)) - {"targets"})
    if unknown:
        raise DatasetError(f"{path}: unknown key(s) {unknown}; the only key is 'targets'")
    targets = data["targets"]
    if not isinstance(targets, list) or not targets:
        raise DatasetError(f"{path}: 'targets' must be a non-empty list of {{id, box}}")
    return _check_init({_target_id(path, i, t): _target_box(path, i, t)
                        for i, t in enumerate(targets)}, size, path, len(targets))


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


def _read_truth(root: Path, num_frames: int, size: tuple[int, int], left: dict[int, Path]):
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
        _check_same_frames(found, left, folder, ext, "left", skip)
        if ext == "png":
            for p in found.values():
                if _png_size(p) != size:
                    raise DatasetError(f"{p}: size {'x'.join(map(str, _png_size(p)))}, "
                                       f"expected {size[0]}x{size[1]} like {left[0]}")
        files[name] = found
    unknown = sorted(e.name for e in gt.iterdir()
                     if not e.name.startswith(".") and e.name not in
                     {"states.csv", "mask", "depth", "disparity", "flow"})
    if unknown:
        raise DatasetError(f"{gt}: unexpected entries {unknown}")
    return files, _read_states(states_path, num_frames)


def read_dataset(path: str | os.PathLike) -> Sequence:
    """Open and validate a dataset folder; images and truth are read lazily per frame.

    Checked here: ``left/`` and ``right/`` exist, are numbered contiguously from
    000000 and pair up one to one; every frame (left, right, masks) has the first
    left frame's size (from the PNG headers); ``calib.yaml``, ``init.yaml``,
    ``meta.yaml`` and ``gt/states.csv`` parse and are valid. A frame whose data is
    corrupt is reported by :meth:`Sequence.frame` when it is read.

    Raises:
        DatasetError: naming the file and the problem.
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"{root}: not a folder")
    for side in ("left", "right"):
        if not (root / side).is_dir():
            raise DatasetError(f"{root}: not a dataset folder (no {side}/ folder)")
    left = _numbered_files(root / "left", ("png",), root)
    right = _numbered_files(root / "right", ("png",), root)
    num_frames = _check_contiguous(left, root / "left", "png")
    _check_same_frames(right, left, root / "right", "png", "left")
    size = _png_size(left[0])
    for t in range(num_frames):
        for p in (left[t], right[t]):
            other = _png_size(p)
            if other != size:
                raise DatasetError(f"{p}: size {other[0]}x{other[1]} differs from "
                                   f"{left[0]} ({size[0]}x{size[1]})")

    calib_path = root / "calib.yaml"
    if not calib_path.exists():
        raise DatasetError(f"{calib_path}: missing calibration file")
    calib = Calibration.from_dict(_load_yaml(calib_path), where=str(calib_path))
    try:
        calib.check_image(size)
    except DatasetError as err:
        raise DatasetError(f"{calib_path}: {err}") from None

    init_path = root / "init.yaml"
    init = _read_init(init_path, size) if init_path.exists() else {}

    meta_path = root / "meta.yaml"
    meta = {}
    if meta_path.exists():
        meta = _load_yaml(meta_path)
        if meta is None:
            meta = {}
        if not isinstance(meta, dict):
            raise DatasetError(f"{meta_path}: expected a mapping, got {type(meta).__name__}")

    truth_files = states = None
    if (root / "gt").is_dir():
        truth_files, states = _read_truth(root, num_frames, size, left)
    return Sequence(root, calib, [left[t] for t in range(num_frames)],
                    [right[t] for t in range(num_frames)], size, init, meta, truth_files, states)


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


# --------------------------------------------------------------------------- writing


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


def _yaml_plain(value: Any) -> Any:
    """Numpy scalars and arrays as plain Python values, so ``yaml.safe_dump`` accepts them."""
    if isinstance(value, dict):
        return {_yaml_plain(k): _yaml_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_yaml_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _yaml_plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def _dump_yaml(path: Path, data: Any) -> None:
    path.write_text(yaml.safe_dump(_yaml_plain(data), sort_keys=False, default_flow_style=None))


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
        _move_into_place(tmp, out, overwrite)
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


def _move_into_place(tmp: Path, out: Path, overwrite: bool) -> None:
    os.chmod(tmp, 0o777 & ~_umask())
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
    os.rename(out, old)
    os.rename(tmp, out)
    shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# --------------------------------------------------------------------------- batches


class BatchFrame(NamedTuple):
    """Frame ``t`` of a batch: ``(B, H, W)`` float32 images in [0, 255], ``valid (B,)``.

    A sequence that has ended (or failed, see :class:`BatchReader`) has
    ``valid = False`` and zero images.
    """

    t: int
    left: torch.Tensor
    right: torch.Tensor
    valid: torch.Tensor


def group_by_size(sequences: Iterable[Sequence]) -> list[list[Sequence]]:
    """Sequences grouped by image size, groups in order of first appearance."""
    groups: dict[tuple[int, int], list[Sequence]] = {}
    for seq in sequences:
        groups.setdefault(tuple(seq.size), []).append(seq)
    return list(groups.values())


class BatchReader:
    """Stereo frames of ``B`` sequences of one image size and possibly different lengths.

    Iterating yields a :class:`BatchFrame` for ``t = 0 .. len(self) - 1`` with
    ``left``/``right`` ``(B, H, W)`` float32 on ``device``; entry ``b`` is zero and
    ``valid[b]`` False once sequence ``b`` has ended. Each entry equals what the
    sequence gives when read alone (batch invariance).

    Args:
        sequences: the batch (see :func:`group_by_size`).
        device: where the tensors are made.
        on_error: ``"raise"`` (default) propagates a :class:`DatasetError` from a
            corrupt frame; ``"stop"`` ends that sequence there instead (``valid``
            False from that frame on) and records the error in ``self.failures``
            (batch index -> error), so the other sequences go on.

    Raises:
        DatasetError: when the sequences do not all share one image size (naming two).
    """

    def __init__(self, sequences: list[Sequence], device=None, on_error: str = "raise"):
        sequences = list(sequences)
        if not sequences:
            raise DatasetError("BatchReader needs at least one sequence")
        if on_error not in ("raise", "stop"):
            raise ValueError(f"on_error must be 'raise' or 'stop', got {on_error!r}")
        first = sequences[0]
        for seq in sequences[1:]:
            if tuple(seq.size) != tuple(first.size):
                raise DatasetError(
                    f"sequences of one batch must share the image size: {seq.path} is "
                    f"{seq.size[0]}x{seq.size[1]} but {first.path} is {first.size[0]}x{first.size[1]} "
                    f"(use group_by_size)")
        self.sequences = sequences
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.on_error = on_error
        self.failures: dict[int, DatasetError] = {}
        self.lengths = torch.tensor([s.num_frames for s in sequences], device=self.device)

    @property
    def size(self) -> tuple[int, int]:
        """``(W, H)`` of every sequence in the batch."""
        return tuple(self.sequences[0].size)

    @property
    def cameras(self) -> Camera:
        """The ``B`` sequences' cameras as one :class:`Camera` batch."""
        return Camera.cat([s.calib.to_camera(device=self.device) for s in self.sequences])

    def __len__(self) -> int:
        return max(s.num_frames for s in self.sequences)

    def frame(self, t: int) -> BatchFrame:
        """The batch at frame ``t``."""
        w, h = self.size
        B = len(self.sequences)
        left = np.zeros((B, h, w), dtype=np.uint8)
        right = np.zeros((B, h, w), dtype=np.uint8)
        valid = np.zeros(B, dtype=bool)
        for b, seq in enumerate(self.sequences):
            if t >= seq.num_frames or b in self.failures:
                continue
            try:
                left[b], right[b] = seq.images(t)
            except DatasetError as err:
                if self.on_error == "raise":
                    raise
                self.failures[b] = err
                continue
            valid[b] = True
        return BatchFrame(
            t,
            torch.from_numpy(left).to(self.device, torch.float32),
            torch.from_numpy(right).to(self.device, torch.float32),
            torch.from_numpy(valid).to(self.device),
        )

    def __iter__(self) -> Iterator[BatchFrame]:
        for t in range(len(self)):
            yield self.frame(t)
