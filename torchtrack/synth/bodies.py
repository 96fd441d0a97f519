"""Walking people for the synthetic scenes: trajectories, gait and articulated parts.

A person is the tracked model of docs/method.md section 4.2 (head box, torso box closed by
two half-cylinders, dims from :class:`~torchtrack.config.ModelConfig`) plus a
neck, two arms and two legs (capped cylinders) that swing about the shoulder
and hip axes with the gait phase ``phi = 2 pi s / stride`` (``s`` the distance
walked). The torso centre (the body origin ``O_b``) drops as the legs swing so
that the stance foot stays on the floor: ``t_y = h_0 - bob * L (1 - cos theta)``.

A trajectory is a chain of segments of constant speed ``v`` (m/s) and turn rate
``w`` (rad/s), integrated in closed form; the walking direction is
``(sin psi, 0, cos psi)`` in the world and the body heading is
``r_y = psi + face`` (``face = 0`` faces the walking direction, since ``Z_b``
points out of the chest). ``r_y`` is not wrapped. States are returned in the
12-D layout of :mod:`torchtrack.rigid` with rates **per frame** (exact time
derivatives divided by the frame rate).

Example:
    >>> traj = Trajectory(start=(0.0, 3.0), heading=0.5 * math.pi, segments=((10.0, 1.0, 0.0),))
    >>> q = traj.state(1.0, fps=20.0, base_height=1.14, shape=BodyShape())
    >>> [round(float(v), 3) for v in (q[3], q[5], q[9])]
    [1.0, 3.0, 0.05]
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchtrack.config import ModelConfig

__all__ = ["BodyShape", "Trajectory", "Segment", "body_parts", "PART_NAMES", "standing_height"]

# Part names of one person, boxes first then cylinders (the renderer's layout).
BOX_PARTS = ("torso", "head")
CYLINDER_PARTS = ("torso_left", "torso_right", "neck", "arm_left", "arm_right", "leg_left", "leg_right")
PART_NAMES = BOX_PARTS + CYLINDER_PARTS
# Which clothing texture each part wears.
PART_CLOTHES = {"torso": "shirt", "head": "head", "torso_left": "shirt", "torso_right": "shirt",
                "neck": "skin", "arm_left": "sleeve", "arm_right": "sleeve",
                "leg_left": "trousers", "leg_right": "trousers"}


@dataclass(frozen=True)
class BodyShape:
    """Limbs and gait of a synthetic walker (metres, degrees); the head and torso come from ModelConfig."""

    arm_r: float = 0.045
    arm_len: float = 0.62
    leg_r: float = 0.07
    leg_len: float = 0.86
    hip_dx: float = 0.10
    neck_r: float = 0.05
    leg_swing_deg: float = 20.0
    arm_swing_deg: float = 16.0
    stride: float = 1.4
    bob: float = 1.0


Segment = tuple  # (duration_s, speed_m_s, turn_rate_rad_s)


def standing_height(model: ModelConfig, shape: BodyShape) -> float:
    """Height of the torso centre above the floor with the legs vertical."""
    return shape.leg_len + 0.5 * model.torso_h


@dataclass(frozen=True)
class Trajectory:
    """Piecewise constant speed / turn-rate walk on the floor; the last segment extends forever.

    Attributes:
        start: ``(x, z)`` of the torso centre at time 0, metres.
        heading: walking direction ``psi`` at time 0, radians (0 = away from a camera looking along +Z).
        segments: ``(duration_s, speed, turn_rate)`` tuples.
        face: body heading minus walking direction, radians.
        phase0: gait phase at time 0, radians.
    """

    start: tuple[float, float]
    heading: float
    segments: tuple[Segment, ...]
    face: float = 0.0
    phase0: float = 0.0

    def _at(self, time: float):
        """``(x, z, psi, s, v, w)`` at ``time`` seconds."""
        x, z = self.start
        psi, s = self.heading, 0.0
        rest = time
        for k, (dur, v, w) in enumerate(self.segments):
            last = k == len(self.segments) - 1
            tau = rest if last else min(rest, dur)
            x, z, psi = _advance(x, z, psi, v, w, tau)
            s += v * tau
            if last or rest <= dur:
                return x, z, psi, s, v, w
            rest -= dur
        raise AssertionError("unreachable")  # pragma: no cover

    def gait(self, time: float, shape: BodyShape) -> tuple[float, float]:
        """Gait phase ``phi`` and its rate (rad/s)."""
        _, _, _, s, v, _ = self._at(time)
        k = 2 * math.pi / shape.stride
        return self.phase0 + k * s, k * v

    def state(self, time: float, fps: float, base_height: float, shape: BodyShape) -> np.ndarray:
        """12-D state ``(rx, ry, rz, tx, ty, tz, rates per frame)`` at ``time`` seconds (float64)."""
        x, z, psi, _, v, w = self._at(time)
        phi, dphi = self.gait(time, shape)
        a = math.radians(shape.leg_swing_deg)
        theta = a * math.sin(phi)
        drop = shape.bob * shape.leg_len * (1 - math.cos(theta))
        ddrop = shape.bob * shape.leg_len * math.sin(theta) * a * math.cos(phi) * dphi
        q = np.zeros(12)
        q[1], q[3], q[4], q[5] = psi + self.face, x, base_height - drop, z
        q[7] = w / fps
        q[9], q[10], q[11] = v * math.sin(psi) / fps, -ddrop / fps, v * math.cos(psi) / fps
        return q


def _advance(x, z, psi, v, w, tau):
    """Closed-form integration of ``dx = v sin psi, dz = v cos psi, dpsi = w`` over ``tau``."""
    if abs(w) < 1e-12:
        return x + v * tau * math.sin(psi), z + v * tau * math.cos(psi), psi
    psi1 = psi + w * tau
    r = v / w
    return x + r * (math.cos(psi) - math.cos(psi1)), z + r * (math.sin(psi1) - math.sin(psi)), psi1


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _pose(rot: np.ndarray, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, t
    return m


def body_parts(model: ModelConfig, shape: BodyShape, phase: float):
    """Parts of one person in the body frame at gait phase ``phase``.

    Returns a list of ``(name, kind, size, Q_pb, texture_offset)``: ``kind`` is
    ``"box"`` (``size`` = half extents) or ``"cylinder"`` (``size`` =
    ``(radius, half_height, 0)``, axis = local y); ``Q_pb`` (4x4, float64) maps
    the part frame to the body frame; texture coordinates are
    ``local point + texture_offset`` (the torso's three pieces share body-frame
    coordinates so the shirt pattern is continuous).
    """
    m = model
    half_t = 0.5 * m.torso_h
    ax = 0.5 * m.torso_w
    leg = math.radians(shape.leg_swing_deg) * math.sin(phase)
    arm = math.radians(shape.arm_swing_deg) * math.sin(phase)
    eye = np.eye(3)
    parts = [
        ("torso", "box", (ax, half_t, m.r), _pose(eye, (0, 0, 0)), (0, 0, 0)),
        ("head", "box", (0.5 * m.head_w, 0.5 * m.head_h, 0.5 * m.head_d),
         _pose(eye, (0, half_t + m.neck + 0.5 * m.head_h, 0)), (0, 0, 0)),
        ("torso_left", "cylinder", (m.r, half_t, 0), _pose(eye, (-ax, 0, 0)), (-ax, 0, 0)),
        ("torso_right", "cylinder", (m.r, half_t, 0), _pose(eye, (ax, 0, 0)), (ax, 0, 0)),
        ("neck", "cylinder", (shape.neck_r, 0.5 * m.neck + 0.02, 0),
         _pose(eye, (0, half_t + 0.5 * m.neck, 0)), (0, 0, 0)),
    ]
    # Arms hang from the shoulder line, the upper arm flush with the torso's outer side: the
    # model's stadium (torso_w + 2 r wide) stands for the shoulders with the upper arms, as a
    # real person's shoulder width does; swinging, the lower arm leaves it to the front and back.
    shoulder_y = half_t - m.shoulder_dy
    arm_x = ax + m.r - shape.arm_r
    hl = 0.5 * shape.arm_len
    for name, sx, swing in (("arm_left", -1, -arm), ("arm_right", 1, arm)):
        rot = _rot_x(swing)
        centre = np.array([sx * arm_x, shoulder_y, 0.0]) + rot @ np.array([0.0, -hl + shape.arm_r, 0.0])
        parts.append((name, "cylinder", (shape.arm_r, hl, 0), _pose(rot, centre), (0, 0, 0)))
    hl = 0.5 * shape.leg_len
    for name, sx, swing in (("leg_left", -1, leg), ("leg_right", 1, -leg)):
        rot = _rot_x(swing)
        centre = np.array([sx * shape.hip_dx, -half_t, 0.0]) + rot @ np.array([0.0, -hl, 0.0])
        parts.append((name, "cylinder", (shape.leg_r, hl, 0), _pose(rot, centre), (0, 0, 0)))
    return parts
