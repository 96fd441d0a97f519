"""The rectified stereo calibration of a sequence: :class:`Calibration` and its ``calib.yaml`` mapping.

``calib.yaml`` holds either the rectified form (``f, cx, cy, baseline``) or the raw stereo
calibration of unrectified cameras (``K1, D1, K2, D2, R, T, image_size``,
:mod:`torchtrack.io.rectification`), and the camera's pose over the floor or nothing (the
floor is then estimated, :mod:`torchtrack.floor`); :func:`parse_calibration` reads either.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch

from torchtrack.camera import Camera
from torchtrack.io.errors import DatasetError
from torchtrack.io.rectification import IGNORED_KEYS, RAW_KEYS, Rectification, StereoCalibration
from torchtrack.io.sources import STEREO_LAYOUTS
from torchtrack.yamlio import as_number

__all__ = ["Calibration", "CalibrationFile", "parse_calibration", "q_from_height_tilt", "pose_from_dict",
           "TILT_RANGE_DEG", "ROLL_RANGE_DEG", "PRINCIPAL_POINT_MARGIN"]

_POSE_KEYS = {"camera_height", "camera_tilt_deg", "camera_roll_deg", "Q_cw"}
_CALIB_KEYS = {"f", "cx", "cy", "baseline"} | _POSE_KEYS
#: The camera's downward tilt a calibration may have, degrees: a camera that looks at people
#: on a floor (steeper ones see the floor only, or the ceiling).
TILT_RANGE_DEG = (-60.0, 60.0)
#: The roll about the optical axis ``camera_roll_deg`` may give, degrees.
ROLL_RANGE_DEG = (-30.0, 30.0)
#: How far beyond the image's edges the principal point may lie, as a share of the image's size.
PRINCIPAL_POINT_MARGIN = 0.5


def _q_from_height_tilt(height: float, tilt_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    # Same convention as torchtrack.camera.camera_to_world_from_height_tilt and
    # roll_about_optical_axis, in float64.
    c, s = math.cos(tilt_rad), math.sin(tilt_rad)
    q = np.array([[1.0, 0.0, 0.0, 0.0],
                  [0.0, -c, -s, height],
                  [0.0, -s, c, 0.0],
                  [0.0, 0.0, 0.0, 1.0]], dtype=np.float64)
    if roll_rad != 0.0:
        cr, sr = math.cos(roll_rad), math.sin(roll_rad)
        q[:3, :3] = q[:3, :3] @ np.array([[cr, -sr, 0.0], [sr, cr, 0.0], [0.0, 0.0, 1.0]])
    return q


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
            (world Y up, floor the XZ plane; docs/method.md section 4.1), or ``None`` when
            the pose is not known yet (the floor is to be estimated, :meth:`with_pose`).

    Raises:
        DatasetError: for a non-positive or non-finite ``f`` or ``baseline``, a
            non-finite principal point, or a ``Q_cw`` that is not rigid.
    """

    f: float
    cx: float
    cy: float
    baseline: float
    Q_cw: np.ndarray | None = field(default=None, compare=False)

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
        if self.Q_cw is None:
            return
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
    def has_pose(self) -> bool:
        """Whether the camera's pose over the floor is known (``Q_cw`` given)."""
        return self.Q_cw is not None

    def _pose(self) -> np.ndarray:
        if self.Q_cw is None:
            raise DatasetError("the camera's pose over the floor is not known (calib.yaml gives no camera_height "
                               "or Q_cw, and the floor has not been estimated: torchtrack.floor)")
        return self.Q_cw

    @property
    def height(self) -> float:
        """Height of the camera centre above the floor, m (``Q_cw[1][3]``)."""
        return float(self._pose()[1, 3])

    @property
    def tilt_deg(self) -> float:
        """Downward tilt of the optical axis, degrees (``asin(-Q_cw[1][2])``)."""
        return math.degrees(math.asin(max(-1.0, min(1.0, -float(self._pose()[1, 2])))))

    @property
    def roll_deg(self) -> float:
        """Roll about the optical axis, degrees (``atan2(-Q_cw[1][0], -Q_cw[1][1])``; positive: image
        right turned down, :func:`torchtrack.camera.roll_about_optical_axis`)."""
        q = self._pose()
        return math.degrees(math.atan2(-float(q[1, 0]), -float(q[1, 1]))) + 0.0  # no "-0.0"

    def with_pose(self, q_cw: np.ndarray) -> "Calibration":
        """The same intrinsics and baseline with the pose ``q_cw`` (checked like ``Q_cw``)."""
        return Calibration(self.f, self.cx, self.cy, self.baseline, q_cw)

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
                and (self.Q_cw is None) == (other.Q_cw is None)
                and (self.Q_cw is None or np.array_equal(self.Q_cw, other.Q_cw)))

    __hash__ = None

    @classmethod
    def from_height_tilt(cls, f: float, cx: float, cy: float, baseline: float,
                         height: float, tilt_rad: float, roll_rad: float = 0.0) -> "Calibration":
        """Calibration of a camera ``height`` metres above the floor, pitched down by ``tilt_rad``
        and turned by ``roll_rad`` about its optical axis."""
        return cls(f, cx, cy, baseline, q_from_height_tilt(height, tilt_rad, roll_rad))

    def to_camera(self, device=None, dtype=torch.float32) -> Camera:
        """The calibration as a :class:`~torchtrack.camera.Camera` batch of one (needs the pose)."""
        return Camera.create(self.f, self.cx, self.cy, self.baseline,
                             Q_cw=torch.tensor(self._pose().copy(), dtype=dtype, device=device),
                             dtype=dtype, device=device)

    def to_dict(self) -> dict:
        """The ``calib.yaml`` mapping (``Q_cw`` form, exact floats; no pose keys without a pose)."""
        out = {"f": self.f, "cx": self.cx, "cy": self.cy, "baseline": self.baseline}
        if self.Q_cw is not None:
            out["Q_cw"] = [[float(v) for v in row] for row in self.Q_cw]
        return out

    @classmethod
    def from_dict(cls, data: Any, where: str = "calib.yaml") -> "Calibration":
        """Parse a rectified ``calib.yaml`` mapping (a pose or none); errors name ``where``."""
        if not isinstance(data, dict):
            raise DatasetError(f"{where}: expected a mapping of calibration keys, got {type(data).__name__}")
        unknown = sorted(set(map(str, data)) - _CALIB_KEYS)
        if unknown:
            raise DatasetError(f"{where}: unknown key(s) {unknown}; valid keys are {sorted(_CALIB_KEYS)}")
        for key in ("f", "cx", "cy", "baseline"):
            if key not in data:
                raise DatasetError(f"{where}: missing key '{key}'")
        values = {key: _number(data, key, where) for key in ("f", "cx", "cy", "baseline")}
        pose = pose_from_dict(data, where)
        try:
            return cls(values["f"], values["cx"], values["cy"], values["baseline"], pose)
        except DatasetError as err:
            raise DatasetError(f"{where}: {err}") from None


def _number(data: dict, key: str, where: str) -> float:
    v = as_number(data[key])
    if v is None:
        raise DatasetError(f"{where}: '{key}' must be a number, got {data[key]!r}")
    return v


def q_from_height_tilt(height: float, tilt_rad: float, roll_rad: float = 0.0) -> np.ndarray:
    """``Q_cw`` (float64) of a camera ``height`` m above the floor, tilted down by ``tilt_rad`` and
    rolled by ``roll_rad``; :class:`DatasetError` naming the calib.yaml key of a value out of range."""
    for name, value in (("height", height), ("tilt", tilt_rad), ("roll", roll_rad)):
        if not math.isfinite(float(value)):
            raise DatasetError(f"camera {name} must be finite, got {value}")
    problem = _check_height_tilt(float(height), math.degrees(float(tilt_rad)), "camera_height", "camera_tilt_deg")
    lo, hi = ROLL_RANGE_DEG
    if not problem and not lo <= math.degrees(float(roll_rad)) <= hi:
        problem = f"camera_roll_deg {math.degrees(float(roll_rad)):g} is outside {lo:g}..{hi:g} degrees"
    if problem:
        raise DatasetError(problem)
    return _q_from_height_tilt(float(height), float(tilt_rad), float(roll_rad))


def pose_from_dict(data: dict, where: str) -> np.ndarray | None:
    """The pose keys of a ``calib.yaml`` mapping as ``Q_cw`` (float64, not yet checked for
    rigidity), or ``None`` when it gives none (the floor is then estimated)."""
    has_q = "Q_cw" in data
    given = sorted(k for k in ("camera_height", "camera_tilt_deg", "camera_roll_deg") if k in data)
    if has_q and given:
        raise DatasetError(f"{where}: give either Q_cw or camera_height/camera_tilt_deg/camera_roll_deg, not both")
    if has_q:
        try:
            return np.array(data["Q_cw"], dtype=np.float64)
        except (TypeError, ValueError):
            raise DatasetError(f"{where}: Q_cw must be a 4x4 list of numbers, got {data['Q_cw']!r}") from None
    if not given:
        return None
    if "camera_height" not in given:
        raise DatasetError(f"{where}: {' and '.join(given)} given without camera_height (give camera_height "
                           f"too, or Q_cw, or none of them to estimate the floor)")
    v = {k: _number(data, k, where) for k in given}
    try:
        return q_from_height_tilt(v["camera_height"], math.radians(v.get("camera_tilt_deg", 0.0)),
                                  math.radians(v.get("camera_roll_deg", 0.0)))
    except DatasetError as err:
        raise DatasetError(f"{where}: {err}") from None


class CalibrationFile(NamedTuple):
    """What a ``calib.yaml`` holds (:func:`parse_calibration`).

    Attributes:
        calib: the rectified :class:`Calibration`, with the pose of the rectified left camera
            or none (``calib.has_pose`` False: the floor is to be estimated).
        rectification: the :class:`~torchtrack.io.rectification.Rectification` of a raw
            calibration, else ``None``.
        stereo_layout: the ``stereo_layout`` key, else ``None``.
        record: the file's calibration values (exact floats) that identify it (the fingerprint).
    """

    calib: Calibration
    rectification: Rectification | None
    stereo_layout: str | None
    record: dict


def parse_calibration(data: Any, where: str = "calib.yaml") -> CalibrationFile:
    """Parse a ``calib.yaml`` mapping: the rectified form (``f, cx, cy, baseline``) or the raw one
    (``K1, D1, K2, D2, R, T, image_size``, rectified here), a pose or none, and ``stereo_layout``.

    With a raw calibration the pose keys are those of the raw (physical) left camera; the
    rectified camera's pose follows from the rectifying rotation. Errors name ``where`` and the key.
    """
    if not isinstance(data, dict):
        raise DatasetError(f"{where}: expected a mapping of calibration keys, got {type(data).__name__}")
    data = dict(data)
    layout = data.pop("stereo_layout", None)
    if layout is not None and layout not in STEREO_LAYOUTS:
        raise DatasetError(f"{where}: stereo_layout must be one of {list(STEREO_LAYOUTS)}, got {layout!r}")
    raw_keys = [k for k in RAW_KEYS if k in data]
    if not raw_keys:
        calib = Calibration.from_dict(data, where)
        return CalibrationFile(calib, None, layout, calib.to_dict())
    rectified = sorted(k for k in ("f", "cx", "cy", "baseline") if k in data)
    if rectified:
        raise DatasetError(f"{where}: give either the rectified {', '.join(('f', 'cx', 'cy', 'baseline'))} or the "
                           f"raw {', '.join(RAW_KEYS)}, not both (found {rectified + raw_keys})")
    valid = set(RAW_KEYS) | set(IGNORED_KEYS) | _POSE_KEYS
    unknown = sorted(set(map(str, data)) - valid)
    if unknown:
        raise DatasetError(f"{where}: unknown key(s) {unknown}; valid keys are {sorted(valid | {'stereo_layout'})}")
    try:
        raw = StereoCalibration.from_dict(data)
        rect = raw.rectify()
    except DatasetError as err:
        raise DatasetError(f"{where}: {err}") from None
    pose = pose_from_dict(data, where)
    try:
        q = None
        if pose is not None:
            problem = _check_q_cw(pose)
            if problem:
                raise DatasetError(problem)
            q = rect.pose(pose)
        calib = Calibration(rect.f, rect.cx, rect.cy, rect.baseline, q)
    except DatasetError as err:
        raise DatasetError(f"{where}: {err} (the rectified left camera's pose, from the raw one's)") from None
    record = {**raw.to_dict(), **({} if pose is None else {"Q_cw": pose.tolist()})}
    return CalibrationFile(calib, rect, layout, record)
