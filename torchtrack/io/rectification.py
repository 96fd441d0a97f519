"""Unrectified stereo cameras: the raw calibration of ``calib.yaml`` and the rectification of a pair.

A raw calibration is what ``cv2.stereoCalibrate`` gives: intrinsics ``K1, K2``, distortion
``D1, D2`` (OpenCV's model, 4, 5, 8, 12 or 14 coefficients), and the rotation ``R`` and
translation ``T`` (metres) that take a point of the left camera's frame into the right
camera's, ``X_2 = R X_1 + T``, for images of ``image_size = [W, H]``.
:meth:`StereoCalibration.rectify` makes the :class:`Rectification` of the pair once
(``cv2.stereoRectify`` with ``CALIB_ZERO_DISPARITY`` and ``alpha = 0``, so every rectified
pixel sees the scene; ``cv2.initUndistortRectifyMap``), which then rectifies each frame
with ``cv2.remap`` and gives the rectified :class:`~torchtrack.io.calibration.Calibration`.

OpenCV 5 keeps these functions in the ``cv2`` namespace of the Python package (in C++ they
moved from ``calib3d`` to the ``calib``/``stereo`` and ``3d`` modules); ``opencv-python``
4.8 and later have the same calls.

Example:
    >>> import numpy as np
    >>> K = np.array([[300.0, 0.0, 160.0], [0.0, 300.0, 120.0], [0.0, 0.0, 1.0]])
    >>> raw = StereoCalibration.from_dict({"K1": K, "D1": [0.0] * 5, "K2": K, "D2": [0.0] * 5,
    ...     "R": np.eye(3), "T": [-0.12, 0.0, 0.0], "image_size": [320, 240]})
    >>> rect = raw.rectify()
    >>> round(rect.f, 1), round(rect.baseline, 3)
    (300.0, 0.12)
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from torchtrack.io.errors import DatasetError

__all__ = ["RAW_KEYS", "StereoCalibration", "Rectification"]

#: The keys of a raw stereo calibration in ``calib.yaml`` (``E`` and ``F``, which
#: ``cv2.stereoCalibrate`` also returns, may be there and are not used).
RAW_KEYS = ("K1", "D1", "K2", "D2", "R", "T", "image_size")
IGNORED_KEYS = ("E", "F")
_DISTORTION_SIZES = (0, 4, 5, 8, 12, 14)
#: A baseline longer than this (metres) is taken for a calibration in millimetres.
LONGEST_BASELINE = 5.0


def _matrix(data: dict, key: str, shape: tuple[int, ...]) -> np.ndarray:
    try:
        m = np.array(data[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{key} must be numbers, got {data[key]!r}") from None
    # A 3x3 matrix nested or flat (9 numbers); a vector as a list, a row or a column.
    vector = m.size == int(np.prod(shape)) and sum(n > 1 for n in m.shape) <= 1
    if not (m.shape == shape or vector):
        raise DatasetError(f"{key} must be {'x'.join(map(str, shape))}, got shape {m.shape}")
    if not np.isfinite(m).all():
        raise DatasetError(f"{key} must be finite")
    return m.reshape(shape)


def _camera_matrix(data: dict, key: str) -> np.ndarray:
    k = _matrix(data, key, (3, 3))
    if not np.allclose(k[2], [0.0, 0.0, 1.0], atol=1e-9) or abs(k[1, 0]) > 1e-9:
        raise DatasetError(f"{key} is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]: {k.tolist()}")
    if not (k[0, 0] > 0 and k[1, 1] > 0):
        raise DatasetError(f"{key} is not invertible: fx and fy must be > 0, got fx = {k[0, 0]:g}, fy = {k[1, 1]:g}")
    return k


def _distortion(data: dict, key: str) -> np.ndarray:
    try:
        d = np.array(data[key], dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise DatasetError(f"{key} must be numbers, got {data[key]!r}") from None
    if d.size not in _DISTORTION_SIZES:
        raise DatasetError(f"{key} must hold 4, 5, 8, 12 or 14 distortion coefficients (OpenCV's model), "
                           f"got {d.size}")
    if not np.isfinite(d).all():
        raise DatasetError(f"{key} must be finite")
    return d


def _rotation(data: dict) -> np.ndarray:
    r = _matrix(data, "R", (3, 3))
    err = float(np.abs(r @ r.T - np.eye(3)).max())
    if err > 1e-4:
        raise DatasetError(f"R is not a rotation: R R^T differs from the identity by {err:.3g} (tolerance 1e-4)")
    if np.linalg.det(r) < 0:
        raise DatasetError("R is not a rotation: its determinant is -1 (a reflection)")
    return r


def _translation(data: dict) -> np.ndarray:
    t = _matrix(data, "T", (3,))
    length = float(np.linalg.norm(t))
    if length == 0:
        raise DatasetError("T has zero length: the two cameras would be at the same place")
    if length > LONGEST_BASELINE:
        raise DatasetError(f"T = {t.tolist()} is {length:g} long: the tracker needs metres (a calibration "
                           f"whose target was measured in millimetres gives T in millimetres: divide T by 1000)")
    return t


def _image_size(data: dict) -> tuple[int, int]:
    try:
        size = [float(v) for v in np.array(data["image_size"], dtype=np.float64).ravel()]
    except (TypeError, ValueError):
        size = []
    if len(size) != 2 or not all(v.is_integer() and v >= 1 for v in size):
        raise DatasetError(f"image_size must be [width, height], two positive integers, got {data['image_size']!r}")
    return int(size[0]), int(size[1])


@dataclass(frozen=True)
class StereoCalibration:
    """The raw calibration of an unrectified stereo pair (module docstring).

    Attributes:
        K1, K2: ``(3, 3)`` camera matrices; D1, D2: distortion coefficients.
        R: ``(3, 3)`` rotation and T: ``(3,)`` translation, left camera frame to right.
        image_size: ``(W, H)`` of the images the calibration is for.
    """

    K1: np.ndarray = field(compare=False)
    D1: np.ndarray = field(compare=False)
    K2: np.ndarray = field(compare=False)
    D2: np.ndarray = field(compare=False)
    R: np.ndarray = field(compare=False)
    T: np.ndarray = field(compare=False)
    image_size: tuple[int, int]

    @classmethod
    def from_dict(cls, data: dict) -> "StereoCalibration":
        """The raw calibration of a ``calib.yaml`` mapping (matrices as nested lists, flat lists or
        NumPy arrays, as OpenCV's ``FileStorage`` writes them); :class:`DatasetError` names the key."""
        missing = [k for k in RAW_KEYS if k not in data]
        if missing:
            raise DatasetError(f"missing key(s) {missing} of the raw stereo calibration ({', '.join(RAW_KEYS)})")
        return cls(_camera_matrix(data, "K1"), _distortion(data, "D1"), _camera_matrix(data, "K2"),
                   _distortion(data, "D2"), _rotation(data), _translation(data), _image_size(data))

    def to_dict(self) -> dict[str, Any]:
        """The values as plain lists (exact floats), for ``summary.json`` and the fingerprint."""
        return {"K1": self.K1.tolist(), "D1": self.D1.tolist(), "K2": self.K2.tolist(), "D2": self.D2.tolist(),
                "R": self.R.tolist(), "T": self.T.tolist(), "image_size": list(self.image_size)}

    def rectify(self) -> "Rectification":
        """The pair's :class:`Rectification`; :class:`DatasetError` when the cameras are not side by
        side with the right camera to the right."""
        t = self.T
        if abs(t[0]) < abs(t[1]):
            raise DatasetError(f"T = {t.tolist()}: the right camera is above or below the left one; the "
                               f"tracker needs a pair side by side (matching runs along rows)")
        if t[0] > 0:
            raise DatasetError(f"T = {t.tolist()}: the right camera is to the left of the left one (T[0] > 0; "
                               f"X_right = R X_left + T): are the left and right images swapped?")
        r1, r2, p1, p2, _, _, _ = cv2.stereoRectify(self.K1, self.D1, self.K2, self.D2, self.image_size,
                                                    self.R, t.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY,
                                                    alpha=0.0)
        return Rectification(self, r1, r2, p1, p2)


@dataclass(eq=False)
class Rectification:
    """The rectification of one stereo pair: rectifying rotations ``R1, R2`` and projections
    ``P1, P2`` (``cv2.stereoRectify``), the remap tables made on first use.

    Rectified frames have the raw ``image_size``; the rectified left camera has focal length
    :attr:`f`, principal point :attr:`cx`, :attr:`cy` and the right one sits :attr:`baseline`
    metres to its right. A point ``X`` of the raw left camera's frame is ``R1 X`` in the
    rectified one.
    """

    raw: StereoCalibration
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    _maps: tuple | None = None

    @property
    def f(self) -> float:
        return float(self.P1[0, 0])

    @property
    def cx(self) -> float:
        return float(self.P1[0, 2])

    @property
    def cy(self) -> float:
        return float(self.P1[1, 2])

    @property
    def baseline(self) -> float:
        return float(-self.P2[0, 3] / self.P2[0, 0])

    @property
    def size(self) -> tuple[int, int]:
        return self.raw.image_size

    def pose(self, q_raw: np.ndarray) -> np.ndarray:
        """``Q_cw`` of the rectified left camera from ``q_raw``, that of the raw left camera."""
        rot = np.eye(4)
        rot[:3, :3] = self.R1.T
        return np.asarray(q_raw, dtype=np.float64) @ rot

    def maps(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(left_x, left_y, right_x, right_y)`` float32 remap tables (made once)."""
        if self._maps is None:
            r = self.raw
            lx, ly = cv2.initUndistortRectifyMap(r.K1, r.D1, self.R1, self.P1, r.image_size, cv2.CV_32FC1)
            rx, ry = cv2.initUndistortRectifyMap(r.K2, r.D2, self.R2, self.P2, r.image_size, cv2.CV_32FC1)
            self._maps = (lx, ly, rx, ry)
        return self._maps

    def apply(self, left: np.ndarray, right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rectified ``(H, W)`` uint8 pair of a raw one (bilinear ``cv2.remap``)."""
        lx, ly, rx, ry = self.maps()
        return (cv2.remap(left, lx, ly, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE),
                cv2.remap(right, rx, ry, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE))

    def rectify_box(self, box: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """The rectified left image's rectangle around a raw left image's ``(x0, y0, x1, y1)``: the
        bounding box of its outline mapped by the undistortion and rectification, clipped to the image."""
        x0, y0, x1, y1 = box
        s = np.linspace(0.0, 1.0, 21)
        outline = np.concatenate([np.stack([x0 + (x1 - x0) * s, np.full_like(s, y0)], -1),
                                  np.stack([x0 + (x1 - x0) * s, np.full_like(s, y1)], -1),
                                  np.stack([np.full_like(s, x0), y0 + (y1 - y0) * s], -1),
                                  np.stack([np.full_like(s, x1), y0 + (y1 - y0) * s], -1)])
        r = self.raw
        pts = cv2.undistortPoints(outline.reshape(-1, 1, 2), r.K1, r.D1, R=self.R1, P=self.P1).reshape(-1, 2)
        w, h = self.size
        return (float(np.clip(pts[:, 0].min(), 0, w)), float(np.clip(pts[:, 1].min(), 0, h)),
                float(np.clip(pts[:, 0].max(), 0, w)), float(np.clip(pts[:, 1].max(), 0, h)))

    def to_dict(self) -> dict[str, Any]:
        """What ``summary.json`` records: the rectified camera and the rectifying transforms."""
        return {"alpha": 0.0, "image_size": list(self.size), "R1": self.R1.tolist(), "R2": self.R2.tolist(),
                "P1": self.P1.tolist(), "P2": self.P2.tolist(),
                "rotation_deg": math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(self.R1) - 1) / 2))))}

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_maps"] = None  # made again where the object is unpickled
        return state
