"""Scenario files: a YAML description of a synthetic stereo sequence, validated and instantiated.

A scenario names its camera, room, props, people and photometry, its frame
count and frame rate, and a seed that fixes every texture, default clothing
choice and the sensor noise. The built-in ones live in
``torchtrack/synth/scenarios/*.yaml`` (also reachable as ``configs/scenarios``);
:func:`load_scenario` takes a built-in name or a path, then overrides
(``frames``, ``size``, ``seed`` and dotted ``key=value`` strings such as
``render.noise=0`` or ``people.1.speed=1.2``). The schema is documented in
``docs/synthetic.md``; a key outside it, a wrong type or a bad value raises
:class:`ScenarioError` naming the dotted key (and the closest valid one).

Example:
    >>> sc = load_scenario("demo", frames=3, overrides=["render.noise=0"])
    >>> sc.frames, sc.width, sc.height, sc.target
    (3, 320, 240, 1)
"""
from __future__ import annotations

import copy
import difflib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from torchtrack.camera import Camera
from torchtrack.config import ModelConfig
from torchtrack.synth.bodies import BodyShape, Trajectory
from torchtrack.synth.render import RenderSettings
from torchtrack.synth.scene import Person, Prop, Scene
from torchtrack.synth.textures import Texture
from torchtrack.yamlio import load_yaml

__all__ = ["ScenarioError", "Scenario", "load_scenario", "scenario_names", "scenario_dir", "SCHEMA"]

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


class ScenarioError(ValueError):
    """A scenario file or override is not valid."""


def scenario_dir() -> Path:
    """Folder of the built-in scenario YAML files."""
    return SCENARIO_DIR


def scenario_names() -> list[str]:
    """Names of the built-in scenarios."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.yaml"))


# ------------------------------------------------------------------ schema

class _ListOf:
    """Schema of a list whose items all follow ``item``."""

    def __init__(self, item: dict):
        self.item = item


_REQUIRED = object()


def _texture_schema() -> dict:
    t = Texture()
    return {"kind": t.kind, "albedo": t.albedo, "contrast": t.contrast, "scale": t.scale,
            "octaves": t.octaves, "period": t.period, "axis": t.axis, "grain": t.grain,
            "grain_scale": t.grain_scale, "plain_fraction": t.plain_fraction,
            "plain_scale": t.plain_scale, "path": "", "image_size": [1.0, 1.0]}


_TEX = _texture_schema()
_SEGMENT = {"duration": _REQUIRED, "speed": 1.0, "turn_deg_s": 0.0}
_PERSON = {
    "id": _REQUIRED,
    "start": _REQUIRED,            # [x, z] metres, torso centre at frame 0
    "heading_deg": 0.0,            # walking direction; 0 = away from the camera (+Z), 90 = to the right (+X)
    "speed": 1.2,                  # m/s (when no segments are given)
    "turn_deg_s": 0.0,             # deg/s, positive turns from +Z towards +X
    "segments": _ListOf(_SEGMENT),  # optional; replaces speed/turn_deg_s
    "face_deg": 0.0,               # body heading minus walking direction
    "phase_deg": 0.0,              # gait phase at frame 0
    "clothes": {"shirt": dict(_TEX), "sleeve": dict(_TEX), "trousers": dict(_TEX),
                "head": dict(_TEX), "skin": dict(_TEX)},
    "body": {k: getattr(BodyShape(), k) for k in BodyShape.__dataclass_fields__},
    "model": {k: getattr(ModelConfig(), k) for k in ModelConfig.__dataclass_fields__},
}
_PROP = {"kind": _REQUIRED, "position": _REQUIRED, "size": _REQUIRED, "yaw_deg": 0.0, "texture": dict(_TEX)}
_R = RenderSettings()

SCHEMA: dict = {
    "name": "",
    "description": "",
    "seed": 0,
    "frames": 90,
    "fps": 25.0,
    "target": 1,
    "speed_scale": 1.0,            # multiplies every speed and turn rate (same paths, walked faster)
    "texture_scale": 1.0,          # multiplies every texture's feature sizes
    "texture_contrast": 1.0,       # multiplies every texture's contrast
    "image": {"width": 320, "height": 240},
    "camera": {"f": 300.0, "reference_width": 320, "cx": -1.0, "cy": -1.0, "baseline": 0.12,
               "height": 1.2, "tilt_deg": 4.0, "roll_deg": 0.0},
    "render": {"noise": _R.noise, "gain_right": _R.gain_right, "offset_right": _R.offset_right,
               "light": list(_R.light), "ambient": _R.ambient, "exposure": _R.exposure, "blur": _R.blur,
               "shading": _R.shading, "quantize": _R.quantize},
    "room": {"wall_z": 8.0,
             "wall": dict(_TEX, kind="noise", albedo=0.6, contrast=0.3, scale=0.4, octaves=5,
                          plain_fraction=0.25, plain_scale=1.2, grain=0.1, grain_scale=0.04),
             "floor": dict(_TEX, kind="checks", albedo=0.45, contrast=0.2, period=0.5, grain=0.3,
                           grain_scale=0.06)},
    "props": _ListOf(_PROP),
    "people": _ListOf(_PERSON),
}

# Keys whose value is a fixed-length list of numbers.
_VECTORS = {"start": 2, "position": 2, "size": 3, "light": 3, "image_size": 2}


def _keys(schema: dict, prefix: str = "") -> list[str]:
    out = []
    for k, v in schema.items():
        if isinstance(v, dict):
            out += _keys(v, f"{prefix}{k}.")
        elif isinstance(v, _ListOf):
            out += _keys(v.item, f"{prefix}{k}.N.")
        else:
            out.append(prefix + k)
    return out


def _unknown(path: str, key: str, schema: dict) -> ScenarioError:
    valid = list(schema)
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    hint = f"; did you mean '{path}{close[0]}'?" if close else f"; valid keys here: {', '.join(valid)}"
    return ScenarioError(f"unknown scenario key '{path}{key}'{hint}")


def _check_value(key: str, default: Any, value: Any) -> Any:
    leaf = key.rsplit(".", 1)[-1]
    if leaf in _VECTORS:
        n = _VECTORS[leaf]
        if isinstance(value, str):
            value = [v for v in value.replace("[", "").replace("]", "").split(",") if v.strip()]
            try:
                value = [float(v) for v in value]
            except ValueError:
                raise ScenarioError(f"scenario key '{key}' must be a list of {n} numbers") from None
        if not isinstance(value, (list, tuple)) or len(value) != n or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
            raise ScenarioError(f"scenario key '{key}' must be a list of {n} finite numbers, got {value!r}")
        return [float(v) for v in value]
    if default is _REQUIRED:
        if leaf == "kind":
            return _check_value(key, "", value)
        return _check_value(key, 0 if leaf == "id" else 0.0, value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ScenarioError(f"scenario key '{key}' must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(f"scenario key '{key}' must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ScenarioError(f"scenario key '{key}' must be a finite number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ScenarioError(f"scenario key '{key}' must be a string, got {value!r}")
        return value
    raise AssertionError(key)  # pragma: no cover


def _validate(data: Any, schema: dict, path: str = "") -> dict:
    """Fill defaults and check types; returns a new dict (lists of items validated too)."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ScenarioError(f"scenario section '{path.rstrip('.') or '<root>'}' must be a mapping, got {data!r}")
    for k in data:
        if k not in schema:
            raise _unknown(path, str(k), schema)
    out = {}
    for k, default in schema.items():
        key = path + k
        if isinstance(default, dict):
            out[k] = _validate(data.get(k), default, key + ".")
        elif isinstance(default, _ListOf):
            items = data.get(k) or []
            if isinstance(items, Mapping):  # {index: item} from overrides
                items = [items[i] for i in sorted(items)]
            if not isinstance(items, list):
                raise ScenarioError(f"scenario key '{key}' must be a list, got {items!r}")
            out[k] = [_validate(it, default.item, f"{key}.{i}.") for i, it in enumerate(items)]
        elif k in data:
            out[k] = _check_value(key, default, data[k])
        elif default is _REQUIRED:
            raise ScenarioError(f"scenario key '{key}' is required")
        else:
            out[k] = copy.deepcopy(default)
    return out


def _set_dotted(data: dict, key: str, raw: str) -> None:
    """Apply one ``key=value`` override to the raw (unvalidated) scenario dict."""
    parts = key.split(".")
    node: Any = data
    schema: Any = SCHEMA
    for i, p in enumerate(parts):
        where = ".".join(parts[:i])
        prefix = where + "." if where else ""
        if isinstance(schema, _ListOf):
            if not p.isdigit():
                raise ScenarioError(f"scenario key '{key}': '{prefix}{p}' must be a list index")
            idx = int(p)
            if not isinstance(node, list) or idx >= len(node):
                n = len(node) if isinstance(node, list) else 0
                raise ScenarioError(f"scenario key '{key}': index {idx} out of range ({n} items in '{where}')")
            schema = schema.item
            if i == len(parts) - 1:
                raise ScenarioError(f"scenario key '{key}' names a whole list item; set one of its keys")
            node = node[idx]
            continue
        if p not in schema:
            raise _unknown(prefix, p, schema)
        if i == len(parts) - 1:
            if isinstance(schema[p], _ListOf):
                value = load_yaml(raw) if raw.strip() else []
                if not isinstance(value, list):
                    raise ScenarioError(f"scenario key '{key}' must be a list, got {value!r}")
                node[p] = value
                return
            if isinstance(schema[p], dict):
                raise ScenarioError(f"scenario key '{key}' is a section; set one of its keys")
            node[p] = load_yaml(raw) if raw.strip() else ""
            if isinstance(schema[p], str) and not isinstance(node[p], str):
                node[p] = raw
            return
        if isinstance(schema[p], _ListOf):
            if node.get(p) is None:
                node[p] = []
            node = node[p]
        else:
            if node.get(p) is None:
                node[p] = {}
            node = node[p]
            if not isinstance(node, dict):
                raise ScenarioError(f"scenario section '{prefix}{p}' must be a mapping")
        schema = schema[p]


# ------------------------------------------------------------------ defaults for clothes

_PALETTE = [
    {"kind": "stripes", "period": 0.07, "contrast": 0.45, "axis": "y"},
    {"kind": "checks", "period": 0.06, "contrast": 0.4},
    {"kind": "noise", "scale": 0.08, "contrast": 0.55, "octaves": 4},
    {"kind": "stripes", "period": 0.05, "contrast": 0.4, "axis": "x"},
]


def _default_clothes(seed: int, pid: int) -> dict:
    rng = np.random.default_rng([seed, pid])
    shirt = dict(_PALETTE[int(rng.integers(len(_PALETTE)))])
    shirt["albedo"] = float(rng.uniform(0.4, 0.65))
    return {
        "shirt": shirt,
        "sleeve": {"kind": "noise", "albedo": shirt["albedo"] * 0.9, "contrast": 0.4, "scale": 0.06},
        "trousers": {"kind": "noise", "albedo": float(rng.uniform(0.2, 0.35)), "contrast": 0.35,
                     "scale": 0.1, "plain_fraction": 0.3, "plain_scale": 0.3},
        "head": {"kind": "noise", "albedo": float(rng.uniform(0.45, 0.65)), "contrast": 0.4, "scale": 0.05},
        "skin": {"kind": "noise", "albedo": 0.6, "contrast": 0.2, "scale": 0.04},
    }


# ------------------------------------------------------------------ scenario


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: the scene, its photometry and its length.

    Attributes:
        name: scenario name; description: one line.
        frames: number of frames; target: id of the tracked person.
        scene: the :class:`~torchtrack.synth.scene.Scene`; settings: :class:`RenderSettings`.
        spec: the full validated scenario as a plain dict (every default filled in).
    """

    name: str
    description: str
    frames: int
    target: int
    scene: Scene
    settings: RenderSettings
    spec: dict

    @property
    def width(self) -> int:
        return self.scene.width

    @property
    def height(self) -> int:
        return self.scene.height

    @property
    def seed(self) -> int:
        return self.scene.seed

    def camera(self, device=None) -> Camera:
        """The left camera as a :class:`~torchtrack.camera.Camera` batch of one."""
        s = self.scene
        roll = s.roll if s.roll != 0 else None  # roll 0: the very same float32 pose as before roll existed
        return Camera.create(s.f, s.cx, s.cy, s.baseline, height=s.camera_height, tilt=s.tilt, roll=roll,
                             device=device)


def _find(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ScenarioError(f"scenario file {str(p)!r} does not exist")
        return p
    cand = SCENARIO_DIR / f"{name_or_path}.yaml"
    if not cand.is_file():
        names = scenario_names()
        close = difflib.get_close_matches(str(name_or_path), names, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ScenarioError(f"unknown scenario {str(name_or_path)!r}{hint}; valid names: {', '.join(names)}, "
                            f"or the path of a scenario YAML file")
    return cand


def load_scenario(name_or_path: str | Path | Mapping, *, frames: int | None = None,
                  size: tuple[int, int] | None = None, seed: int | None = None,
                  overrides: Sequence[str] = ()) -> Scenario:
    """Load a built-in scenario by name, a YAML file by path, or a dict; apply overrides.

    Args:
        name_or_path: e.g. ``"rotate"``, ``"my_scene.yaml"`` or an already parsed dict.
        frames, size (``(width, height)``), seed: shortcuts for the same keys.
        overrides: ``"dotted.key=value"`` strings (values parsed as YAML).

    Raises:
        ScenarioError: unknown name or key, wrong type or value.
    """
    base = Path.cwd()
    if isinstance(name_or_path, Mapping):
        raw = copy.deepcopy(dict(name_or_path))
        default_name = str(raw.get("name", "custom"))
    else:
        path = _find(name_or_path)
        base = path.parent
        try:
            raw = load_yaml(path.read_text()) or {}
        except yaml.YAMLError as e:
            raise ScenarioError(f"scenario file {str(path)!r} is not valid YAML: {e}") from None
        if not isinstance(raw, dict):
            raise ScenarioError(f"scenario file {str(path)!r} must hold a mapping")
        default_name = path.stem
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(f"override {item!r} must look like key=value")
        key, value = item.split("=", 1)
        _set_dotted(raw, key.strip(), value)
    if frames is not None:
        raw["frames"] = frames
    if seed is not None:
        raw["seed"] = seed
    if size is not None:
        raw.setdefault("image", {})
        raw["image"] = dict(raw["image"] or {}, width=size[0], height=size[1])
    spec = _validate(raw, SCHEMA)
    spec["name"] = spec["name"] or default_name
    # Clothes not written in the file come from the seed.
    for person, raw_person in zip(spec["people"], raw.get("people") or []):
        given = (raw_person or {}).get("clothes") or {}
        defaults = _default_clothes(spec["seed"], person["id"])
        for piece in person["clothes"]:
            if piece not in given:
                person["clothes"][piece] = _validate(defaults[piece], _TEX, f"people.clothes.{piece}.")
    return _build(spec, base)


def _positive(spec: dict, key: str, *, allow_zero: bool = False) -> None:
    node: Any = spec
    for p in key.split("."):
        node = node[p]
    if node < 0 or (node == 0 and not allow_zero):
        raise ScenarioError(f"scenario key '{key}' must be {'>=' if allow_zero else '>'} 0, got {node!r}")


def _texture(d: dict, key: str, spec: dict, base: Path) -> Texture:
    kw = dict(d)
    kw["image_size"] = tuple(kw["image_size"])
    kw["scale"] *= spec["texture_scale"]
    kw["period"] *= spec["texture_scale"]
    kw["grain_scale"] *= spec["texture_scale"]
    kw["contrast"] *= spec["texture_contrast"]
    if kw["kind"] == "image" and kw["path"]:
        p = Path(kw["path"])
        kw["path"] = str(p if p.is_absolute() else base / p)
        if not Path(kw["path"]).is_file():
            raise ScenarioError(f"scenario key '{key}.path': image file {kw['path']!r} does not exist")
    kw["path"] = kw["path"] or None
    try:
        return Texture(**kw)
    except ValueError as e:
        raise ScenarioError(f"scenario key '{key}': {e}") from None


def _check_numbers(spec: dict) -> None:
    """The scenario's positive and non-negative numbers, and ``render.ambient <= 1``."""
    for key in ("frames", "fps", "speed_scale", "texture_scale", "image.width", "image.height",
                "camera.f", "camera.reference_width", "camera.baseline", "room.wall_z"):
        _positive(spec, key)
    for key in ("render.noise", "render.ambient", "render.exposure", "render.blur", "render.gain_right",
                "texture_contrast"):
        _positive(spec, key, allow_zero=True)
    if spec["render"]["ambient"] > 1:
        raise ScenarioError(f"scenario key 'render.ambient' must be <= 1, got {spec['render']['ambient']!r}")


def _props(spec: dict, base: Path) -> list[Prop]:
    """The scenario's props, checked."""
    props = []
    for i, p in enumerate(spec["props"]):
        key = f"props.{i}"
        if p["kind"] not in ("box", "pillar"):
            raise ScenarioError(f"scenario key '{key}.kind' must be 'box' or 'pillar', got {p['kind']!r}")
        if min(p["size"][:2] if p["kind"] == "pillar" else p["size"]) <= 0:
            raise ScenarioError(f"scenario key '{key}.size' must be positive, got {p['size']!r}")
        props.append(Prop(p["kind"], tuple(p["position"]), tuple(p["size"]),
                          _texture(p["texture"], key + ".texture", spec, base), math.radians(p["yaw_deg"])))
    return props


def _person_segments(p: dict, key: str, k: float) -> list[tuple[float, float, float]]:
    """A person's path segments ``(duration, speed, turn rate)`` with the speed scale ``k``, checked."""
    if p["segments"]:
        segs = []
        for j, s in enumerate(p["segments"]):
            if s["duration"] <= 0:
                raise ScenarioError(f"scenario key '{key}.segments.{j}.duration' must be > 0")
            segs.append((s["duration"] / k, s["speed"] * k, math.radians(s["turn_deg_s"]) * k))
    else:
        segs = [(1.0, p["speed"] * k, math.radians(p["turn_deg_s"]) * k)]
    for j, (_, v, _) in enumerate(segs):
        if v < 0:
            raise ScenarioError(f"scenario key '{key}' has a negative speed in segment {j}")
    return segs


def _person(p: dict, key: str, spec: dict, base: Path, k: float) -> Person:
    """One person of the scenario (its id already checked)."""
    segs = _person_segments(p, key, k)
    traj = Trajectory(tuple(p["start"]), math.radians(p["heading_deg"]), tuple(segs),
                      math.radians(p["face_deg"]), math.radians(p["phase_deg"]))
    try:
        model = ModelConfig(**p["model"])
        shape = BodyShape(**p["body"])
    except TypeError as e:  # pragma: no cover - keys are validated above
        raise ScenarioError(f"scenario key '{key}': {e}") from None
    for name in ("torso_h", "head_w", "head_h", "head_d", "r"):
        if getattr(model, name) <= 0:
            raise ScenarioError(f"scenario key '{key}.model.{name}' must be > 0")
    for name in ("arm_r", "arm_len", "leg_r", "leg_len", "neck_r", "stride"):
        if getattr(shape, name) <= 0:
            raise ScenarioError(f"scenario key '{key}.body.{name}' must be > 0")
    clothes = {piece: _texture(t, f"{key}.clothes.{piece}", spec, base) for piece, t in p["clothes"].items()}
    return Person(p["id"], traj, clothes, model, shape)


def _people(spec: dict, base: Path) -> tuple[list[Person], set]:
    """The scenario's people, checked (unique ids), and their ids."""
    people, ids = [], set()
    k = spec["speed_scale"]
    for i, p in enumerate(spec["people"]):
        key = f"people.{i}"
        if p["id"] < 1 or p["id"] > 65535 or p["id"] in ids:
            raise ScenarioError(f"scenario key '{key}.id' must be a unique integer in 1..65535, got {p['id']!r}")
        ids.add(p["id"])
        people.append(_person(p, key, spec, base, k))
    return people, ids


def _build(spec: dict, base: Path) -> Scenario:
    _check_numbers(spec)
    W, H = spec["image"]["width"], spec["image"]["height"]
    cam = spec["camera"]
    f = cam["f"] * W / cam["reference_width"]
    cx = cam["cx"] if cam["cx"] >= 0 else W / 2
    cy = cam["cy"] if cam["cy"] >= 0 else H / 2
    props = _props(spec, base)
    people, ids = _people(spec, base)
    if spec["target"] not in ids:
        raise ScenarioError(f"scenario key 'target' must be the id of a person ({sorted(ids)}), got {spec['target']!r}")
    room = spec["room"]
    scene = Scene(W, H, f, cx, cy, cam["baseline"], cam["height"], math.radians(cam["tilt_deg"]),
                  spec["fps"], spec["seed"], room["wall_z"],
                  _texture(room["floor"], "room.floor", spec, base),
                  _texture(room["wall"], "room.wall", spec, base), tuple(props), tuple(people),
                  math.radians(cam["roll_deg"]))
    r = spec["render"]
    settings = RenderSettings(r["noise"], r["gain_right"], r["offset_right"], tuple(r["light"]), r["ambient"],
                              r["exposure"], r["blur"], r["shading"], r["quantize"])
    return Scenario(spec["name"], spec["description"], spec["frames"], spec["target"], scene, settings, spec)
