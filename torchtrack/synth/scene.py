"""Scenes: static geometry and people, instantiated per frame and packed into tensors.

A :class:`Scene` is everything that does not change over time (camera,
floor, back wall, props, people with their trajectories and clothes). Its
:meth:`Scene.parts` at a frame lists every rigid part with its part-to-world
pose; :func:`pack_parts` stacks the parts of several scenes (padding with
inactive parts) into the :class:`PartTable` the renderer casts rays against.
Static parts (owner 0) have the same pose in every frame; a person's parts
carry the person's id.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from torchtrack.config import ModelConfig
from torchtrack.rigid import pose_matrix
from torchtrack.synth.bodies import PART_CLOTHES, BodyShape, Trajectory, body_parts, standing_height
from torchtrack.synth.textures import Texture, TextureTable, pack

__all__ = ["Prop", "Person", "Scene", "Part", "PartTable", "pack_parts"]


@dataclass(frozen=True)
class Prop:
    """A static box (``size`` = full extents w, h, d) or pillar (``size`` = (diameter, height, -))."""

    kind: str                       # "box" | "pillar"
    position: tuple[float, float]   # (x, z) of its centre on the floor, metres
    size: tuple[float, float, float]
    texture: Texture
    yaw: float = 0.0                # rotation about the vertical, radians


@dataclass(frozen=True)
class Person:
    """A walker: id (>= 1, the mask value), trajectory, body and clothes."""

    id: int
    trajectory: Trajectory
    clothes: dict
    model: ModelConfig = field(default_factory=ModelConfig)
    shape: BodyShape = field(default_factory=BodyShape)

    @property
    def base_height(self) -> float:
        return standing_height(self.model, self.shape)

    def state(self, frame: float, fps: float) -> np.ndarray:
        """12-D ground-truth state at ``frame`` (rates per frame)."""
        return self.trajectory.state(frame / fps, fps, self.base_height, self.shape)


@dataclass(frozen=True)
class Scene:
    """A static set (floor, wall, props) with people, seen by a rectified stereo pair."""

    width: int
    height: int
    f: float
    cx: float
    cy: float
    baseline: float
    camera_height: float
    tilt: float
    fps: float
    seed: int
    wall_z: float
    floor_texture: Texture
    wall_texture: Texture
    props: tuple[Prop, ...] = ()
    people: tuple[Person, ...] = ()
    roll: float = 0.0               # camera roll about its optical axis, radians (torchtrack.camera)

    def states(self, frame: int) -> dict[int, np.ndarray]:
        return {p.id: p.state(frame, self.fps) for p in self.people}

    def parts(self, frame: int) -> list["Part"]:
        """Every part at ``frame``: boxes first, then cylinders, in a fixed order."""
        boxes: list[Part] = []
        cyls: list[Part] = []
        salt = self.seed * 1000
        wall_half = 0.25
        boxes.append(Part("floor", 0, "box", (40.0, 0.5, 40.0), _translate(0, -0.5, 0), (0, -0.5, 0),
                          self.floor_texture, salt + 1))
        boxes.append(Part("wall", 0, "box", (40.0, 6.0, wall_half), _translate(0, 6.0, self.wall_z + wall_half),
                          (0, 6.0, self.wall_z + wall_half), self.wall_texture, salt + 2))
        for k, prop in enumerate(self.props):
            x, z = prop.position
            if prop.kind == "box":
                w, h, d = prop.size
                pose = _pose(_rot_y(prop.yaw), (x, 0.5 * h, z))
                boxes.append(Part(f"prop{k}", 0, "box", (0.5 * w, 0.5 * h, 0.5 * d), pose, (x, 0.5 * h, z),
                                  prop.texture, salt + 10 + k))
            else:
                dia, h, _ = prop.size
                pose = _pose(_rot_y(prop.yaw), (x, 0.5 * h, z))
                cyls.append(Part(f"prop{k}", 0, "cylinder", (0.5 * dia, 0.5 * h, 0.0), pose, (x, 0.5 * h, z),
                                 prop.texture, salt + 10 + k))
        for person in self.people:
            q = person.state(frame, self.fps)
            Q_bw = pose_matrix(torch.tensor(q[:6], dtype=torch.float64)).numpy()
            phase, _ = person.trajectory.gait(frame / self.fps, person.shape)
            for j, (name, kind, size, Q_pb, offset) in enumerate(body_parts(person.model, person.shape, phase)):
                part = Part(f"person{person.id}.{name}", person.id, kind, size, Q_bw @ Q_pb, offset,
                            person.clothes[PART_CLOTHES[name]], salt + 100 * person.id + j)
                (boxes if kind == "box" else cyls).append(part)
        return boxes + cyls


class Part(NamedTuple):
    name: str
    owner: int                 # person id, 0 for the static set
    kind: str                  # "box" | "cylinder"
    size: tuple                # box half extents | (radius, half height, 0)
    pose: np.ndarray           # (4, 4) part-to-world
    tex_offset: tuple          # texture coordinates = local point + offset
    texture: Texture
    seed: int


class PartTable(NamedTuple):
    """Parts of ``B`` scenes as tensors; boxes occupy ``[0, Pb)`` and cylinders ``[Pb, Pb + Pc)``.

    Attributes:
        n_box: number of box slots ``Pb`` (the rest are cylinders).
        size: ``(B, P, 3)``; pose: ``(B, P, 4, 4)`` part-to-world; owner: ``(B, P)`` long;
        active: ``(B, P)`` bool (False for padding); tex_offset: ``(B, P, 3)``;
        textures: the packed :class:`TextureTable` (same ``P`` axis);
        index: ``(B, P)`` long, the part's position in its own scene's list (-1 for padding),
        so that part maps do not depend on what else is in the batch.
    """

    n_box: int
    size: Tensor
    pose: Tensor
    owner: Tensor
    active: Tensor
    tex_offset: Tensor
    textures: TextureTable
    index: Tensor

    def with_pose(self, pose: Tensor) -> "PartTable":
        return self._replace(pose=pose)


def pack_parts(scenes_parts: Sequence[Sequence[Part]], *, device=None) -> PartTable:
    """Stack per-scene part lists (same order of kinds) into a :class:`PartTable`, padding with inactive slots."""
    boxes = [[p for p in ps if p.kind == "box"] for ps in scenes_parts]
    cyls = [[p for p in ps if p.kind == "cylinder"] for ps in scenes_parts]
    pb = max(len(b) for b in boxes)
    pc = max(len(c) for c in cyls)
    B, P = len(scenes_parts), pb + pc
    size = np.zeros((B, P, 3))
    pose = np.tile(np.eye(4), (B, P, 1, 1))
    owner = np.zeros((B, P), dtype=np.int64)
    active = np.zeros((B, P), dtype=bool)
    offset = np.zeros((B, P, 3))
    index = np.full((B, P), -1, dtype=np.int64)
    textures: list[list[Texture | None]] = [[None] * P for _ in range(B)]
    seeds = [[0] * P for _ in range(B)]
    for b in range(B):
        slots = list(enumerate(boxes[b])) + [(pb + k, c) for k, c in enumerate(cyls[b])]
        for own, (k, part) in enumerate(slots):
            index[b, k] = own
            size[b, k], pose[b, k], owner[b, k], active[b, k] = part.size, part.pose, part.owner, True
            offset[b, k] = part.tex_offset
            textures[b][k], seeds[b][k] = part.texture, part.seed
    as_f = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
    return PartTable(pb, as_f(size), as_f(pose), torch.as_tensor(owner, device=device),
                     torch.as_tensor(active, device=device), as_f(offset),
                     pack(textures, seeds).to(device), torch.as_tensor(index, device=device))


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _pose(rot: np.ndarray, t) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rot, t
    return m


def _translate(x, y, z) -> np.ndarray:
    return _pose(np.eye(3), (x, y, z))
