"""Random ordinary scenes for the benchmark: one scenario mapping per seed.

:func:`random_scenario` draws from a seed a scene of the kind the five named
scenarios do not show: a path (straight, curved, towards or away from the
camera, a U-turn, stop-and-go, or a long wander that turns both ways), a
speed, a gait phase, the person's height and build, the camera's height,
tilt, focal length, baseline and image size, 0-3 passers-by who cross the line
of sight in front of or behind the target, props by the back wall, the
photometry of the right camera, noise, blur and textures. The result is a
plain dict in the schema of :mod:`torchtrack.synth.scenarios` (load it with
``load_scenario(d)`` or write it with :func:`write_yaml`), so any scene can be
replayed as a scenario file.

Every scene is checked by geometry, without rendering (:func:`scene_problems`):
for every frame the target's torso centre lies 1.5-7 m deep and inside the room,
its head, torso and shoulders project inside the image, no two people come
closer than :data:`MIN_GAP` and nobody walks into the camera or a prop. A draw
that fails is redrawn from a derived seed, so the scene depends on the seed
alone (and on this module's code: the benchmark's cache keys on the mapping).

The target's head and torso (the scenario's ``model`` keys, which only the
renderer reads) are scaled with the drawn height and build, as the limbs are;
the tracker keeps its own configured adult model, so the benchmark measures
the mismatch of body size as it would meet it. ``scale_model=False`` keeps the
``model`` keys at the defaults (only the legs and arms then change with height).

Seeds 0-99 are the tuning set, 1000-1099 the evaluation set (docs/evaluation.md).

Example:
    >>> d = random_scenario(3)
    >>> d == random_scenario(3), d["name"].startswith("suite0003-")
    (True, True)
    >>> from torchtrack.synth.scenarios import load_scenario
    >>> sc = load_scenario(d)
    >>> scene_problems(sc)
    []
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from torchtrack.config import ModelConfig
from torchtrack.synth.bodies import BodyShape

__all__ = ["random_scenario", "scene_problems", "scenario_hash", "write_yaml", "PATH_KINDS", "LIMITS",
           "MIN_GAP", "TUNING_SEEDS", "EVALUATION_SEEDS"]

TUNING_SEEDS = range(0, 100)
EVALUATION_SEEDS = range(1000, 1100)

# Path kinds and how often each is drawn.
PATH_KINDS = {"straight": 0.17, "curved": 0.16, "towards": 0.12, "away": 0.12, "uturn": 0.15,
              "stop_and_go": 0.16, "wander": 0.12}
SIZES = ((320, 240), (400, 300), (480, 360), (640, 480))
SIZE_WEIGHTS = (0.55, 0.2, 0.15, 0.1)
MIN_GAP = 0.7          # m between two people's torso centres
CAMERA_GAP = 1.0       # m between a person and the camera
ROOM_HALF_WIDTH = 5.0  # m either side of the camera's axis

LIMITS: dict[str, Any] = {
    "speed": (0.3, 1.8),            # m/s
    "height": (1.1, 2.0),           # m, top of the head
    "build": (0.85, 1.2),           # width factor
    "camera_height": (0.8, 2.5),    # m
    "tilt_deg": (0.0, 25.0),
    "f": (240.0, 420.0),            # px at a width of 320
    "baseline": (0.08, 0.25),       # m
    "depth": (1.5, 7.0),            # m, the target's torso centre
    "passers": (0, 3),
    "frames": (40, 64),             # short scenes
    "wander_frames": (150, 180),
    "fps": 25.0,
    "margin_px": 3.0,               # the target's head and torso this far inside the image
}

_DEFAULT_MODEL = ModelConfig()
_DEFAULT_SHAPE = BodyShape()
_DEFAULT_HEIGHT = _DEFAULT_SHAPE.leg_len + _DEFAULT_MODEL.torso_h + _DEFAULT_MODEL.neck + _DEFAULT_MODEL.head_h


# ---------------------------------------------------------------- geometry


def _project(cam: dict, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(u, v, Z)`` of world points ``(..., 3)`` in the left camera of ``cam`` (keys of the schema's camera)."""
    th = math.radians(cam["tilt_deg"])
    c, s = math.cos(th), math.sin(th)
    dx, dy, dz = p[..., 0], p[..., 1] - cam["height"], p[..., 2]
    X, Y, Z = dx, -c * dy - s * dz, -s * dy + c * dz
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cam["fx"] * X / Z + cam["cx"]
        v = cam["fx"] * Y / Z + cam["cy"]
    return u, v, Z


def _camera(spec: dict) -> dict:
    W, H = spec["image"]["width"], spec["image"]["height"]
    cam = dict(spec["camera"])
    cam["fx"] = cam["f"] * W / cam.get("reference_width", 320)
    cam["cx"] = cam["cx"] if cam.get("cx", -1) >= 0 else W / 2
    cam["cy"] = cam["cy"] if cam.get("cy", -1) >= 0 else H / 2
    cam["W"], cam["H"] = W, H
    return cam


def _body_points(x: np.ndarray, z: np.ndarray, base: float, model: ModelConfig) -> np.ndarray:
    """``(..., 5, 3)``: torso centre, head top, torso bottom, left and right shoulder extents."""
    half_t = 0.5 * model.torso_h
    top = base + half_t + model.neck + model.head_h
    side = 0.5 * model.torso_w + model.r
    y = np.broadcast_to(np.float64(base), x.shape)
    pts = [(x, y, z), (x, y - base + top, z), (x, y - 0.06 - half_t, z), (x - side, y, z), (x + side, y, z)]
    return np.stack([np.stack(p, -1) for p in pts], -2)


def _target_ok(cam: dict, x: np.ndarray, z: np.ndarray, base: float, model: ModelConfig, wall_z: float,
               limits: dict) -> np.ndarray:
    """``(...)`` bool over the last axis (frames) folded: the target is valid at every frame."""
    pts = _body_points(x, z, base, model)
    u, v, Z = _project(cam, pts)
    m = limits["margin_px"]
    lo, hi = limits["depth"]
    inside = (u >= m) & (u <= cam["W"] - 1 - m) & (v >= m) & (v <= cam["H"] - 1 - m) & (Z > 0.3)
    ok = inside.all(-1) & (Z[..., 0] > lo) & (Z[..., 0] < hi)
    ok &= (z < wall_z - 0.6) & (np.abs(x) < ROOM_HALF_WIDTH)
    return ok.all(-1)


def _positions(person: dict, frames: int, fps: float) -> np.ndarray:
    """``(frames, 2)`` torso centre ``(x, z)`` of a schema person at every frame."""
    from torchtrack.synth.bodies import Trajectory

    return np.array([Trajectory(tuple(person["start"]), math.radians(person["heading_deg"]),
                                _segments(person), 0.0)._at(k / fps)[:2] for k in range(frames)])


def _segments(person: dict) -> tuple:
    if person.get("segments"):
        return tuple((s["duration"], s.get("speed", 1.0), math.radians(s.get("turn_deg_s", 0.0)))
                     for s in person["segments"])
    return ((1.0, person.get("speed", 1.2), math.radians(person.get("turn_deg_s", 0.0))),)


def scene_problems(scenario, *, limits: dict | None = None) -> list[str]:
    """What makes a scenario unrealistic for the benchmark (empty: none), by geometry alone.

    Checks, at every frame: the target's torso centre is 1.5-7 m deep (camera Z),
    inside the room (in front of the back wall, within 5 m of the axis); its head
    top, torso centre, torso bottom and shoulder extents project inside the image;
    no two people are closer than :data:`MIN_GAP` (torso centres); nobody comes
    within :data:`CAMERA_GAP` of the camera; nobody walks into a prop.

    Args:
        scenario: a loaded :class:`~torchtrack.synth.scenarios.Scenario`.
    """
    lim = dict(LIMITS, **(limits or {}))
    s = scenario.scene
    cam = {"height": s.camera_height, "tilt_deg": math.degrees(s.tilt), "fx": s.f, "cx": s.cx, "cy": s.cy,
           "W": s.width, "H": s.height}
    T = scenario.frames
    people = {p.id: p for p in s.people}
    tracks = {pid: np.array([p.state(k, s.fps)[[3, 4, 5]] for k in range(T)]) for pid, p in people.items()}
    out = []
    tgt = people[scenario.target]
    tr = tracks[scenario.target]
    pts = _body_points(tr[:, 0], tr[:, 2], 0.0, tgt.model)
    pts[..., 1] += tr[:, None, 1]
    u, v, Z = _project(cam, pts)
    m = lim["margin_px"] - 0.5
    bad = ~((u >= m) & (u <= s.width - 1 - m) & (v >= m) & (v <= s.height - 1 - m) & (Z > 0.3)).all(-1)
    if bad.any():
        out.append(f"target leaves the image at frame {int(np.flatnonzero(bad)[0])}")
    lo, hi = lim["depth"]
    bad = (Z[:, 0] <= lo) | (Z[:, 0] >= hi)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        out.append(f"target depth {Z[k, 0]:.2f} m outside ({lo}, {hi}) at frame {k}")
    bad = (tr[:, 2] >= s.wall_z - 0.5) | (np.abs(tr[:, 0]) >= ROOM_HALF_WIDTH)
    if bad.any():
        out.append(f"target leaves the room at frame {int(np.flatnonzero(bad)[0])}")
    ids = sorted(tracks)
    for i, a in enumerate(ids):
        d_cam = np.hypot(tracks[a][:, 0], tracks[a][:, 2])
        if (d_cam < CAMERA_GAP).any():
            out.append(f"person {a} walks into the camera at frame {int(np.argmin(d_cam))}")
        for b in ids[i + 1:]:
            d = np.hypot(*(tracks[a][:, [0, 2]] - tracks[b][:, [0, 2]]).T)
            if (d < MIN_GAP - 1e-6).any():
                out.append(f"persons {a} and {b} come {d.min():.2f} m close at frame {int(np.argmin(d))}")
        for j, prop in enumerate(s.props):
            radius = 0.5 * (math.hypot(prop.size[0], prop.size[2]) if prop.kind == "box" else prop.size[0])
            d = np.hypot(tracks[a][:, 0] - prop.position[0], tracks[a][:, 2] - prop.position[1])
            if (d < radius + 0.45).any():
                out.append(f"person {a} walks into prop {j} at frame {int(np.argmin(d))}")
    return out


# ---------------------------------------------------------------- drawing


def _r(v: float, digits: int = 3) -> float:
    return float(round(float(v), digits))


def _texture(rng: np.random.Generator, kinds: Sequence[str], albedo, contrast, **extra) -> dict:
    kind = str(rng.choice(kinds))
    t = {"kind": kind, "albedo": _r(rng.uniform(*albedo)), "contrast": _r(rng.uniform(*contrast))}
    if kind == "noise":
        t["scale"] = _r(rng.uniform(0.05, 0.2))
        t["octaves"] = int(rng.integers(3, 6))
    elif kind in ("stripes", "checks", "bricks"):
        t["period"] = _r(rng.uniform(0.05, 0.18))
        if kind == "stripes":
            t["axis"] = str(rng.choice(["x", "y"]))
    t["grain"] = _r(rng.uniform(0.05, 0.25))
    t.update(extra)
    return t


def _clothes(rng: np.random.Generator) -> dict:
    shirt = _texture(rng, ["noise", "stripes", "checks"], (0.3, 0.7), (0.3, 0.55))
    return {
        "shirt": shirt,
        "sleeve": {"kind": "noise", "albedo": _r(shirt["albedo"] * rng.uniform(0.8, 1.0)), "contrast": 0.4,
                   "scale": 0.06},
        "trousers": {"kind": "noise", "albedo": _r(rng.uniform(0.15, 0.4)), "contrast": _r(rng.uniform(0.25, 0.45)),
                     "scale": 0.1, "plain_fraction": _r(rng.uniform(0.0, 0.4)), "plain_scale": 0.3},
        "head": {"kind": "noise", "albedo": _r(rng.uniform(0.4, 0.65)), "contrast": _r(rng.uniform(0.3, 0.5)),
                 "scale": 0.05},
        "skin": {"kind": "noise", "albedo": _r(rng.uniform(0.45, 0.7)), "contrast": 0.2, "scale": 0.04},
    }


def _body(rng: np.random.Generator, height: float, build: float, speed: float,
          scale_model: bool) -> tuple[dict, dict]:
    """``(model, body)`` keys of a person ``height`` m tall (head top) of the given build."""
    s = height / _DEFAULT_HEIGHT
    m, b = _DEFAULT_MODEL, _DEFAULT_SHAPE
    if scale_model:
        sh = math.sqrt(s)  # heads vary less than bodies
        model = {"head_w": m.head_w * sh, "head_h": m.head_h * sh, "head_d": m.head_d * sh, "neck": m.neck * s,
                 "torso_w": m.torso_w * s * build, "torso_h": m.torso_h * s, "r": m.r * s * math.sqrt(build),
                 "shoulder_dy": m.shoulder_dy * s}
    else:
        model = {k: getattr(m, k) for k in ("head_w", "head_h", "head_d", "neck", "torso_w", "torso_h", "r",
                                            "shoulder_dy")}
    leg = height - model["torso_h"] - model["neck"] - model["head_h"]
    body = {"arm_r": b.arm_r * s * build, "arm_len": b.arm_len * s, "leg_r": b.leg_r * s * build,
            "leg_len": leg, "hip_dx": b.hip_dx * s * build, "neck_r": b.neck_r * s,
            "leg_swing_deg": rng.uniform(14.0, 24.0), "arm_swing_deg": rng.uniform(10.0, 22.0),
            "stride": b.stride * leg / b.leg_len * float(np.clip(0.8 + 0.15 * speed, 0.8, 1.1))}
    return {k: _r(v, 4) for k, v in model.items()}, {k: _r(v, 4) for k, v in body.items()}


def _path(rng: np.random.Generator, kind: str, frames: int, fps: float, speed: float) -> tuple[float, list]:
    """Initial heading (deg) and segments of a path of ``kind``."""
    dur = frames / fps
    heading = rng.uniform(-180.0, 180.0)
    turn = lambda lo, hi: float(rng.choice([-1, 1]) * rng.uniform(lo, hi))  # noqa: E731
    if kind == "straight":
        segs = [{"duration": dur, "speed": speed, "turn_deg_s": 0.0}]
    elif kind == "curved":
        segs = [{"duration": dur, "speed": speed, "turn_deg_s": turn(12.0, 50.0)}]
    elif kind == "towards":
        heading = 180.0 + rng.uniform(-30.0, 30.0)
        segs = [{"duration": dur, "speed": speed, "turn_deg_s": turn(0.0, 8.0)}]
    elif kind == "away":
        heading = rng.uniform(-30.0, 30.0)
        segs = [{"duration": dur, "speed": speed, "turn_deg_s": turn(0.0, 8.0)}]
    elif kind == "uturn":
        rate = max(rng.uniform(90.0, 180.0), 180.0 / (0.5 * dur))
        t_turn = 180.0 / rate
        t1 = max(0.1, rng.uniform(0.2, 0.45) * (dur - t_turn))
        segs = [{"duration": t1, "speed": speed, "turn_deg_s": 0.0},
                {"duration": t_turn, "speed": rng.uniform(0.0, 0.5), "turn_deg_s": float(rng.choice([-1, 1])) * rate},
                {"duration": dur, "speed": speed * rng.uniform(0.8, 1.1), "turn_deg_s": 0.0}]
    elif kind == "stop_and_go":
        t1, t2 = rng.uniform(0.2, 0.4) * dur, rng.uniform(0.2, 0.4) * dur
        segs = [{"duration": t1, "speed": speed, "turn_deg_s": turn(0.0, 15.0)},
                {"duration": t2, "speed": 0.0, "turn_deg_s": turn(0.0, 30.0) if rng.random() < 0.4 else 0.0},
                {"duration": dur, "speed": speed * rng.uniform(0.8, 1.2), "turn_deg_s": turn(0.0, 15.0)}]
    elif kind == "wander":
        segs, t, sign = [], 0.0, float(rng.choice([-1, 1]))
        while t < dur:
            d = rng.uniform(0.8, 2.2)
            if rng.random() < 0.3:
                w = 0.0
            else:
                w = sign * rng.uniform(25.0, 90.0)
                sign = -sign  # the next turn goes the other way
            segs.append({"duration": d, "speed": speed * rng.uniform(0.8, 1.15), "turn_deg_s": w})
            t += d
    else:  # pragma: no cover
        raise ValueError(kind)
    for s in segs:
        s["duration"] = max(s["duration"], 0.04)
    return heading, [{k: _r(v) for k, v in s.items()} for s in segs]


def _place(rng: np.random.Generator, person: dict, frames: int, fps: float, cam: dict, base: float,
           model: ModelConfig, wall_z: float, limits: dict, tries: int = 400) -> list[float] | None:
    """A start ``[x, z]`` for which the target's whole path is valid (None if none found)."""
    rel = _positions(dict(person, start=[0.0, 0.0]), frames, fps)
    hfov = (cam["W"] / 2) / cam["fx"]
    z0 = rng.uniform(limits["depth"][0], limits["depth"][1], size=tries)
    x0 = rng.uniform(-1, 1, size=tries) * hfov * z0
    x = np.round(x0, 3)[:, None] + rel[None, :, 0]
    z = np.round(z0, 3)[:, None] + rel[None, :, 1]
    ok = _target_ok(cam, x, z, base, model, wall_z, limits)
    if not ok.any():
        return None
    # Prefer the start whose path keeps the most margin: the median of the valid ones by depth.
    idx = np.flatnonzero(ok)
    k = idx[int(rng.integers(len(idx)))]
    return [_r(x0[k]), _r(z0[k])]


def _passer(rng: np.random.Generator, pid: int, target_xz: np.ndarray, others: list[np.ndarray],
            frames: int, fps: float, wall_z: float, cam: dict, scale_model: bool) -> tuple[dict, np.ndarray] | None:
    """A passer-by who crosses the target's line of sight (in front or behind) at a random frame."""
    for _ in range(30):
        k = int(rng.integers(int(0.25 * frames), int(0.9 * frames)))
        p = target_xz[k]
        dist = float(np.hypot(*p))
        front = rng.random() < 0.5
        delta = -rng.uniform(0.8, 1.8) if front else rng.uniform(0.8, 2.4)
        d = dist + delta
        if d < CAMERA_GAP + 0.3 or d * p[1] / dist > wall_z - 0.8:
            continue
        q = p / dist * d + rng.normal(0.0, 0.1, size=2)
        sight = math.degrees(math.atan2(p[0], p[1]))
        if rng.random() < 0.2:   # alongside, as in `overlap`
            heading = sight + float(rng.choice([-90, 90])) + rng.uniform(-20, 20)
            speed = rng.uniform(0.5, 1.5)
        else:
            heading = sight + float(rng.choice([-1, 1])) * rng.uniform(55, 125)
            speed = rng.uniform(0.5, 1.7)
        seg = {"duration": frames / fps, "speed": _r(speed), "turn_deg_s": _r(rng.uniform(-10, 10))}
        person = {"id": pid, "start": [0.0, 0.0], "heading_deg": _r(heading), "segments": [seg]}
        rel = _positions(person, frames, fps)
        start = q - rel[k]
        person["start"] = [_r(start[0]), _r(start[1])]
        xz = rel + np.array(person["start"])
        if np.hypot(xz[:, 0], xz[:, 1]).min() < CAMERA_GAP + 0.05 or xz[:, 1].max() > wall_z - 0.5:
            continue
        if np.abs(xz[:, 0]).max() > ROOM_HALF_WIDTH + 3:
            continue
        if any(np.hypot(*(xz - o).T).min() < MIN_GAP + 0.05 for o in others):
            continue
        # Not in front of the target's first frames (the initial box must show the target alone).
        if _overlaps_in_image(cam, xz[:3], target_xz[:3]):
            continue
        height = rng.uniform(1.5, 1.95)
        model, body = _body(rng, height, rng.uniform(0.9, 1.15), speed, scale_model)
        person.update(phase_deg=_r(rng.uniform(0, 360)), model=model, body=body, clothes=_clothes(rng))
        return person, xz
    return None


def _overlaps_in_image(cam: dict, a: np.ndarray, b: np.ndarray, half_w: float = 0.45) -> bool:
    """Whether two people at ``(n, 2)`` floor positions overlap in the image columns at any of the n frames."""
    for pa, pb in zip(a, b):
        ua, _, za = _project(cam, np.array([pa[0], 1.0, pa[1]]))
        ub, _, zb = _project(cam, np.array([pb[0], 1.0, pb[1]]))
        if za <= 0.1 or zb <= 0.1:
            continue
        if abs(ua - ub) < cam["fx"] * half_w * (1 / za + 1 / zb):
            return True
    return False


def _draw_camera(rng: np.random.Generator, limits: dict) -> tuple[int, int, float, float, dict]:
    """Image size, camera height, tilt and the ``camera`` mapping: ``W, H, cam_h, tilt, camera``."""
    W, H = SIZES[int(rng.choice(len(SIZES), p=SIZE_WEIGHTS))]
    cam_h = rng.uniform(*limits["camera_height"])
    aim = rng.uniform(2.5, 5.0)
    tilt = float(np.clip(math.degrees(math.atan2(cam_h - 1.0, aim)) + rng.uniform(-4, 4), *limits["tilt_deg"]))
    camera = {"f": _r(rng.uniform(*limits["f"]), 1), "reference_width": 320,
              "baseline": _r(rng.uniform(*limits["baseline"])), "height": _r(cam_h), "tilt_deg": _r(tilt, 2)}
    return W, H, cam_h, tilt, camera


def _draw_props(rng: np.random.Generator, wall_z: float, tracks: list[np.ndarray]) -> list[dict]:
    """0-2 props by the back wall, clear of every person's track (10 tries each)."""
    props = []
    for j in range(int(rng.integers(0, 3))):
        for _ in range(10):
            box = rng.random() < 0.6
            size = ([_r(rng.uniform(0.5, 1.2)), _r(rng.uniform(0.5, 1.3)), _r(rng.uniform(0.4, 0.8))] if box
                    else [_r(rng.uniform(0.3, 0.6)), _r(rng.uniform(2.0, 2.8)), 0.0])
            pos = np.array([rng.uniform(-3.0, 3.0), wall_z - rng.uniform(0.6, 2.0)])
            radius = 0.5 * (math.hypot(size[0], size[2]) if box else size[0])
            if all(np.hypot(*(t - pos).T).min() > radius + 0.6 for t in tracks):
                props.append({"kind": "box" if box else "pillar", "position": [_r(pos[0]), _r(pos[1])],
                              "size": size, "yaw_deg": _r(rng.uniform(-30, 30)) if box else 0.0,
                              "texture": _texture(rng, ["noise", "stripes", "checks"], (0.35, 0.65), (0.3, 0.5))})
                break
    return props


def _draw_render_room(rng: np.random.Generator, wall_z: float) -> tuple[dict, dict]:
    """The ``render`` (photometry) and ``room`` (wall and floor textures) mappings."""
    render = {"noise": _r(rng.uniform(0.5, 3.5), 2), "gain_right": _r(rng.uniform(0.92, 1.10)),
              "offset_right": _r(rng.uniform(-6.0, 6.0), 2), "blur": _r(rng.uniform(0.3, 1.1), 2),
              "ambient": _r(rng.uniform(0.25, 0.5)), "exposure": _r(rng.uniform(0.8, 1.05)),
              "light": [_r(rng.uniform(-0.6, 0.6)), _r(rng.uniform(0.6, 1.0)), _r(rng.uniform(-0.8, -0.2))]}
    room = {"wall_z": wall_z,
            "wall": _texture(rng, ["noise", "bricks", "stripes"], (0.45, 0.7), (0.2, 0.45),
                             plain_fraction=_r(rng.uniform(0.0, 0.4)), plain_scale=1.0),
            "floor": _texture(rng, ["checks", "noise", "bricks"], (0.3, 0.6), (0.15, 0.4))}
    return render, room


def _draw(seed: int, attempt: int, limits: dict, scale_model: bool) -> dict | None:
    rng = np.random.default_rng([seed, attempt, 18])
    kinds = list(PATH_KINDS)
    kind = str(rng.choice(kinds, p=np.array(list(PATH_KINDS.values())) / sum(PATH_KINDS.values())))
    fps = float(limits["fps"])
    lo, hi = limits["wander_frames"] if kind == "wander" else limits["frames"]
    frames = int(rng.integers(lo, hi + 1))
    v_lo, v_hi = limits["speed"]
    speed = rng.uniform(v_lo, min(v_hi, 1.2) if kind == "wander" else v_hi)
    W, H, cam_h, tilt, camera = _draw_camera(rng, limits)
    spec: dict[str, Any] = {"image": {"width": W, "height": H}, "camera": camera}
    cam = _camera(spec)
    wall_z = _r(rng.uniform(7.6, 10.0))
    height = rng.uniform(*limits["height"])
    build = rng.uniform(*limits["build"])
    model, body = _body(rng, height, build, speed, scale_model)
    heading, segs = _path(rng, kind, frames, fps, speed)
    target = {"id": 1, "start": [0.0, 0.0], "heading_deg": _r(heading), "segments": segs,
              "phase_deg": _r(rng.uniform(0, 360)), "model": model, "body": body, "clothes": _clothes(rng)}
    mc = ModelConfig(**model)
    base = body["leg_len"] + 0.5 * model["torso_h"]
    start = _place(rng, target, frames, fps, cam, base, mc, wall_z, limits)
    if start is None:
        return None
    target["start"] = start
    txz = _positions(target, frames, fps)
    people, tracks = [target], [txz]
    n_pass = int(rng.integers(limits["passers"][0], limits["passers"][1] + 1))
    for j in range(n_pass):
        got = _passer(rng, 2 + j, txz, tracks, frames, fps, wall_z, cam, scale_model)
        if got is not None:
            people.append(got[0])
            tracks.append(got[1])
    props = _draw_props(rng, wall_z, tracks)
    render, room = _draw_render_room(rng, wall_z)
    desc = (f"{kind} walk at {speed:.2f} m/s, {height:.2f} m tall, camera {cam_h:.2f} m tilted {tilt:.0f} deg, "
            f"{W}x{H}, {len(people) - 1} passer(s)-by, {frames} frames")
    return {"name": f"suite{seed:04d}-{kind}", "description": desc, "seed": int(seed), "frames": frames,
            "fps": fps, "target": 1, "texture_scale": _r(rng.uniform(0.8, 1.3)), "image": spec["image"],
            "camera": camera, "render": render, "room": room, "props": props, "people": people}


def random_scenario(seed: int, *, scale_model: bool = True, max_attempts: int = 200, **limits) -> dict:
    """A valid random scenario mapping, the same for the same seed (and arguments).

    Args:
        seed: any non-negative integer (0-99: tuning set, 1000-1099: evaluation set).
        scale_model: scale the target's head and torso with its height (see the module).
        limits: overrides of :data:`LIMITS` (e.g. ``frames=(10, 12)``, ``passers=(0, 0)``).

    Raises:
        RuntimeError: no valid scene in ``max_attempts`` draws (the limits leave no room).
    """
    from torchtrack.synth.scenarios import load_scenario

    unknown = set(limits) - set(LIMITS)
    if unknown:
        raise TypeError(f"unknown limits {sorted(unknown)}; valid: {sorted(LIMITS)}")
    lim = dict(LIMITS, **limits)
    for attempt in range(max_attempts):
        d = _draw(int(seed), attempt, lim, scale_model)
        if d is None:
            continue
        if not scene_problems(load_scenario(d), limits=lim):
            return d
    raise RuntimeError(f"random_scenario({seed}): no valid scene in {max_attempts} draws with limits {lim}")


def scenario_hash(d: dict) -> str:
    """A short hash of a scenario mapping (the benchmark's cache key, with the seed)."""
    return hashlib.sha1(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]


def write_yaml(d: dict, path: Path) -> Path:
    """Write a scenario mapping as a scenario file that ``load_scenario(path)`` reads back."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    head = f"# Random benchmark scene, seed {d['seed']} (torchtrack.synth.random_scenes).\n"
    path.write_text(head + yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=110))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m torchtrack.synth.random_scenes SEED... [--out DIR]``: print or write the scenario YAMLs."""
    ap = argparse.ArgumentParser(prog="python -m torchtrack.synth.random_scenes",
                                 description="Draw the random benchmark scene of each seed as a scenario YAML.")
    ap.add_argument("seeds", type=int, nargs="+")
    ap.add_argument("--out", type=Path, help="write <name>.yaml files here (default: print them)")
    args = ap.parse_args(argv)
    for seed in args.seeds:
        d = random_scenario(seed)
        if args.out:
            print(write_yaml(d, args.out / f"{d['name']}.yaml"))
        else:
            print(yaml.safe_dump(d, sort_keys=False, default_flow_style=None, width=110))
    return 0


if __name__ == "__main__":
    sys.exit(main())
