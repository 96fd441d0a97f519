"""Image and array files of a dataset folder: grey and 16-bit PNG, JPEG, ``.npy`` and Middlebury ``.flo``.

Readers raise :class:`~torchtrack.io.errors.DatasetError` naming the file; ``_image_size`` reads
a PNG's or a JPEG's size from its header without decoding the image.
"""
from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np

from torchtrack.io.errors import DatasetError

__all__ = ["read_flo", "write_flo", "FLO_MAGIC", "FLO_UNKNOWN", "FLO_UNKNOWN_THRESHOLD", "KITTI_DISPARITY_SCALE"]

FLO_MAGIC = 202021.25
FLO_UNKNOWN = 1e10
# A .flo component with magnitude above this is "unknown" (the Middlebury convention).
FLO_UNKNOWN_THRESHOLD = 1e9
KITTI_DISPARITY_SCALE = 256.0
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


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


_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}   # start-of-frame markers (not DHT, JPG, DAC)
_JPEG_BARE = frozenset([0x01, *range(0xD0, 0xD9)])              # markers without a length


def _image_format(path: Path) -> str:
    """``"JPEG"`` for a ``.jpg``/``.jpeg`` file, else ``"PNG"``."""
    return "JPEG" if path.suffix.lower() in (".jpg", ".jpeg") else "PNG"


def _image_size(path: Path) -> tuple[int, int]:
    """``(W, H)`` of a PNG or JPEG file from its header, without decoding the image."""
    return _jpeg_size(path) if _image_format(path) == "JPEG" else _png_size(path)


def _jpeg_size(path: Path) -> tuple[int, int]:
    """``(W, H)`` from a JPEG's start-of-frame segment (the segments before it are skipped)."""
    bad = DatasetError(f"{path}: not a readable JPEG image (bad or truncated header)")
    try:
        with open(path, "rb") as fh:
            if fh.read(2) != b"\xff\xd8":
                raise bad
            while True:
                byte = fh.read(1)
                while byte and byte != b"\xff":   # bytes between segments (not allowed, but seen)
                    byte = fh.read(1)
                while byte == b"\xff":              # fill bytes
                    byte = fh.read(1)
                if not byte:
                    raise bad
                marker = byte[0]
                if marker in _JPEG_BARE:
                    continue
                head = fh.read(2)
                if len(head) < 2:
                    raise bad
                length = struct.unpack(">H", head)[0]
                if marker in _JPEG_SOF:
                    body = fh.read(5)
                    if len(body) < 5:
                        raise bad
                    h, w = struct.unpack(">HH", body[1:5])
                    if w == 0 or h == 0:
                        raise DatasetError(f"{path}: JPEG image has zero size")
                    return w, h
                if marker == 0xD9 or length < 2:
                    raise bad
                fh.seek(length - 2, os.SEEK_CUR)
    except OSError as err:
        raise DatasetError(f"{path}: cannot read image ({err.strerror})") from None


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


def _check_size(path: Path, array: np.ndarray, size: tuple[int, int], like: object) -> np.ndarray:
    """``array`` when its ``(H, W)`` is ``size = (W, H)``, else :class:`DatasetError` naming ``path``
    and what it should be ``like``."""
    w, h = size
    if array.shape[:2] != (h, w):
        raise DatasetError(f"{path}: size {array.shape[1]}x{array.shape[0]}, expected {w}x{h} like {like}")
    return array


def _decode_image(path: Path, flags: int) -> np.ndarray:
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise DatasetError(f"{path}: cannot read image ({err.strerror})") from None
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise DatasetError(f"{path}: unreadable or corrupt {_image_format(path)} image")
    return image


def _read_grey(path: Path) -> np.ndarray:
    """An 8-bit grey ``(H, W)`` image (PNG or JPEG); colour images are converted to grey."""
    image = _decode_image(path, cv2.IMREAD_UNCHANGED)
    if image.dtype != np.uint8:
        raise DatasetError(f"{path}: image must be 8-bit, got {image.dtype}")
    return _grey(image, path)


def _grey(image: np.ndarray, where) -> np.ndarray:
    """An 8-bit ``(H, W)``, ``(H, W, 1)``, BGR or BGRA image as ``(H, W)`` grey (OpenCV's weights)."""
    if image.ndim == 3:
        code = {3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}.get(image.shape[2])
        if code is None:
            image = image[..., 0] if image.shape[2] == 1 else None
            if image is None:
                raise DatasetError(f"{where}: unsupported channel count")
        else:
            image = cv2.cvtColor(image, code)
    return np.ascontiguousarray(image)


def _read_uint16(path: Path, allow_8bit: bool = False) -> np.ndarray:
    """A single-channel 16-bit PNG (or, with ``allow_8bit``, 8-bit, widened) as ``(H, W)`` uint16."""
    image = _decode_image(path, cv2.IMREAD_UNCHANGED)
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
    _write_image(path, image)


def _write_image(path: Path, image: np.ndarray) -> None:
    """A PNG, or a JPEG for a ``.jpg`` path (OpenCV's default quality, 95)."""
    ok, buf = cv2.imencode(path.suffix, image)
    if not ok:
        raise DatasetError(f"{path}: {_image_format(path)} encoding failed")
    path.write_bytes(buf.tobytes())


def _write_npy(path: Path, array: np.ndarray) -> None:
    with open(path, "wb") as fh:
        np.save(fh, np.ascontiguousarray(array, dtype=np.float32), allow_pickle=False)
