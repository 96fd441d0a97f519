"""The rectified stereo calibration of a sequence: :class:`Calibration` and its ``calib.yaml`` mapping."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from torchtrack.camera import Camera
from torchtrack.io.errors import DatasetError
from torchtrack.yamlio import as_number

__all__ = ["Calibration", "TILT_RANGE_DEG", "PRINCIPAL_POINT_MARGIN"]

_CALIB_KEYS = {"f", "cx", "cy", "baseline", "camera_height", "camera_tilt_deg", "Q_cw"}
#: The camera's downward tilt a calibration may have, degrees: a camera that looks at people
#: on a floor (steeper ones see the floor only, or the ceiling).
TILT_RANGE_DEG = (-60.0, 60.0)
#: How far beyond the image's edges the principal point may lie, as a share of the image's size.
PRINCIPAL_POINT_MARGIN = 0.5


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
