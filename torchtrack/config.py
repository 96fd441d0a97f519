"""One typed, frozen configuration object for the whole pipeline.

Every constant of the method (docs/method.md sections 4-12) is a field here
with its default; ``configs/default.yaml`` lists the same keys and values with
their docs/method.md sections. A configuration is built from the defaults,
then YAML files, then ``key=value`` overrides, and is validated as a whole: an
unknown key, a wrong type or an out-of-range value raises :class:`ConfigError`
naming the dotted key (and the closest valid key for a typo).

Example:
    >>> cfg = load_config(overrides=["ekf.acc_rot=0.02"])
    >>> cfg.ekf.acc_rot
    0.02
    >>> cfg.matching.sad_window
    7
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import yaml

from torchtrack.yamlio import as_number, load_yaml

__all__ = [
    "ConfigError",
    "Config",
    "ModelConfig",
    "StateConfig",
    "EKFConfig",
    "MatchingConfig",
    "RegionConfig",
    "ShapeConfig",
    "CandidateConfig",
    "InitConfig",
    "DetectConfig",
    "load_config",
    "config_to_dict",
    "resolve_device",
]


class ConfigError(ValueError):
    """A configuration key, type or value is not valid."""


def _f(default: Any, *, lo: float | None = None, hi: float | None = None,
       lo_open: bool = False, choices: Iterable[Any] | None = None, doc: str = "") -> Any:
    """A field with a validated range (``lo``/``hi`` inclusive unless ``lo_open``)."""
    meta = {"lo": lo, "hi": hi, "lo_open": lo_open,
            "choices": tuple(choices) if choices is not None else None, "doc": doc}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class ModelConfig:
    """Person model of docs/method.md section 4.2 (Fig. 2), metres."""

    head_w: float = _f(0.16, lo=0, lo_open=True, doc="head box width")
    head_h: float = _f(0.24, lo=0, lo_open=True, doc="head box height")
    head_d: float = _f(0.20, lo=0, lo_open=True, doc="head box depth")
    neck: float = _f(0.04, lo=0, doc="gap between torso top and head bottom")
    torso_w: float = _f(0.22, lo=0, doc="distance between the two cylinder axes")
    torso_h: float = _f(0.56, lo=0, lo_open=True, doc="torso height")
    r: float = _f(0.11, lo=0, lo_open=True, doc="radius of the torso side cylinders")
    shoulder_dy: float = _f(0.04, lo=0, doc="shoulder line below the torso top")
    stature: float = _f(1.70, lo=0, lo_open=True,
                        doc="head-top height above the floor of the person these dimensions describe "
                            "(init.body_size scales the model by the measured height over this)")


@dataclass(frozen=True)
class StateConfig:
    """State of docs/method.md section 4.3: which of the 6 pose components the filter estimates."""

    free: tuple[str, ...] = _f(("ry", "tx", "ty", "tz"),
                               choices=("rx", "ry", "rz", "tx", "ty", "tz"),
                               doc="free pose components (their rates are free too)")


@dataclass(frozen=True)
class EKFConfig:
    """Motion model (9)-(10) and update (11)-(13)."""

    acc_rot: float = _f(0.01, lo=0, doc="acceleration std, rad/frame^2")
    acc_trans: float = _f(0.01, lo=0, doc="acceleration std, m/frame^2")
    acc_trans_unobserved: float = _f(0.003, lo=0,
                                     doc="acceleration std of the translation, m/frame^2, for a hypothesis "
                                         "with no observation on the previous frame (first = acc_trans, plain (9))")
    acc_rot_unobserved: float = _f(0.005, lo=0,
                                   doc="acceleration std of the rotation, rad/frame^2, for a hypothesis "
                                       "with no observation on the previous frame (first = acc_rot, plain (9))")
    vertical_rate_decay: float = _f(1.0, lo=0, hi=1,
                                    doc="the t_y rate is multiplied by this at each prediction (9) "
                                        "(1: constant velocity, as first written)")
    vertical_rate_decay_unobserved: float = _f(0.65, lo=0, hi=1,
                                               doc="the same for a hypothesis with no observation on the "
                                                   "previous frame (1: vertical_rate_decay, as first written, (9))")
    height_return_unobserved: float = _f(0.5, lo=0, hi=1, lo_open=True,
                                         doc="a hypothesis with no observation on the last "
                                             "height_return_after frames keeps this share of its predicted "
                                             "t_y's offset from its mean height (1: off, as first written, (9))")
    height_return_after: int = _f(2, lo=1, hi=10_000, doc="frames in a row without observation before the height returns")
    height_mean_weight: float = _f(0.1, lo=0, hi=1, lo_open=True,
                                   doc="weight of the filtered t_y of an observed frame in the mean height "
                                       "(exponential average)")
    obs_stride: int = _f(2, lo=1, hi=64, doc="use every n-th pixel in x and y")
    use_shape: bool = _f(True, doc="use W_s and p_B in (11) (False: the paper's Fig. 10 ablation)")
    gate_sigma: float = _f(3.0, lo=0, doc="validation gate in innovation stds (0: off)")
    gate_passes: int = _f(2, lo=1, hi=3, doc="validation gates: 1 the prediction's; 2 also a second gate of the "
                                              "residuals at the first posterior, and the update redone (10)")
    facing_std: float = _f(6.0, lo=0, hi=180, doc="deg; the direction of a walking hypothesis' velocity observes its "
                                                  "heading r_y with this std (0: off, the paper's (11))")
    pixel_heading_std: float = _f(15.0, lo=0, hi=180,
                                  doc="deg; the pixel observations of (11) share an offset of r_y with this "
                                      "prior std, one per frame (the body's twist and swing seen as heading), "
                                      "so that they say at most about this much about r_y (0: off, the paper's (11))")
    pixel_turn_std: float = _f(1.0, lo=0, hi=180,
                               doc="deg/frame; the same for r_y's rate: a one-frame offset of the turn rate "
                                   "that the pixels share (0: off, the paper's (11))")
    pixel_velocity_std: float = _f(0.0, lo=0,
                                   doc="m/frame; the same for the horizontal translation rates t'_x and t'_z: "
                                       "one-frame offsets of the velocity that the pixels share (limbs that "
                                       "swing, a torso that turns on the spot, seen as translation; 0: off)")
    pixel_offset_speed: float = _f(0.0, lo=0,
                                   doc="m/frame; the stds of all the pixels' offsets scale with the hypothesis' "
                                       "predicted horizontal speed over this, up to 1, for a body that twists "
                                       "only as it walks (0, the default: the full offsets at any speed)")
    facing_speed: float = _f(0.012, lo=0, doc="m/frame; slower hypotheses are not observed by their walking direction")
    facing_inflate: float = _f(0.0, lo=0,
                               doc="innovation stds; a walking direction further than this from r_y widens r_y's "
                                   "and its rate's variance until it is this many stds off, before its update "
                                   "(a heading that lags a turn is then pulled back within a few frames; 0: off)")
    facing_inflate_speed: float = _f(0.0, lo=0, doc="m/frame; facing_inflate only for hypotheses walking faster than this "
                                                     "(a slow walker's direction of travel swings with the gait)")
    facing_inflate_reported: bool = _f(False, doc="facing_inflate widens the reported candidate's variance only "
                                                  "(the others keep their headings apart); false: every candidate's")
    turn_velocity: bool = _f(False, doc="the predicted horizontal velocity turns with the predicted turn rate of r_y "
                                         "(a walker's path bends as they turn; false: (9)'s constant velocity)")
    consistency_max: float = _f(0.8, lo=0, doc="an occluded hypothesis whose pixel observations have a mean "
                                               "r^2 / (H X H^T + W) above this is not updated (0: off)")
    consistency_behind: bool = _f(True, doc="the consistency test only for a hypothesis behind an occluder (more "
                                            "than shape.occl_front_ratio of its silhouette in front); false: any "
                                            "occluded one, also where the prediction is off the person")


@dataclass(frozen=True)
class MatchingConfig:
    """SAD flow and disparity of docs/method.md section 5, (16)-(18)."""

    sad_window: int = _f(7, lo=1, hi=127, doc="SAD window W (odd; matching.compile takes at most 45)")
    d_max: int = _f(128, lo=0, hi=2048, doc="largest disparity at reference_width")
    flow_radius: int = _f(10, lo=0, hi=64, doc="flow search radius R at reference_width")
    reference_width: int = _f(320, lo=1, hi=16_384, doc="image width that d_max and flow_radius refer to")
    scale_with_width: bool = _f(True, doc="scale d_max and flow_radius with the image width")
    subpixel: bool = _f(True, doc="sub-pixel refinement (flow: parabola; disparity: disparity_subpixel)")
    disparity_subpixel: str = _f("equiangular", choices=("parabola", "equiangular"),
                                 doc="sub-pixel fit of the disparity through the two neighbouring costs: a "
                                     "parabola (first choice) or equiangular lines (less pixel-locking on SAD's "
                                     "V-shaped costs; docs/notes/2026-12-13-rotate-depth-bias.md)")
    c_v: float = _f(2.0, lo=0, doc="(16) flow contrast threshold")
    c_d: float = _f(0.5, lo=0, doc="(17) disparity contrast threshold")
    k_v: float = _f(50.0, lo=0, lo_open=True, doc="(18) flow variance numerator")
    k_d: float = _f(50.0, lo=0, lo_open=True, doc="(18) disparity variance numerator")
    var_min: float = _f(1.0 / 12.0, lo=0, doc="variance floor, px^2 (quantisation)")
    c_sad: float = _f(20.0, lo=0, lo_open=True, doc="largest best SAD per window pixel")
    c_corner: float = _f(5.0, lo=0, doc="Shi-Tomasi response threshold for flow")
    uniqueness: float = _f(0.3, doc="ambiguity ratio (negative: off)")
    chunk: int = _f(16, lo=1, hi=1024, doc="displacements per chunk of the cost volume")
    tile_rows: int = _f(39, lo=1, hi=4096, doc="rows of pixel centres per search tile")
    tile_cols: int = _f(64, lo=1, hi=4096, doc="columns of pixel centres per search tile")
    flow_tile_rows: int = _f(24, lo=1, hi=4096, doc="rows of pixel centres per flow search tile")
    flow_tile_cols: int = _f(36, lo=1, hi=4096, doc="columns of pixel centres per flow search tile")
    tile_batch: int = _f(32, lo=1, hi=4096, doc="tiles searched together (bounds memory, keeps the planes in cache)")
    prefilter_cap: float = _f(31.0, lo=0, doc="disparity SAD on the x-derivative clipped to this (0: raw images)")
    compile: bool = _f(False, doc="run the per-chunk search through torch.compile (slow first call)")


@dataclass(frozen=True)
class RegionConfig:
    """Target region of docs/method.md section 8, (3)-(8)."""

    prior: str = _f("cubature", choices=("cubature", "mc"), doc="prior (6) evaluation")
    cubature_w0: float = _f(0.2, lo=0, hi=1, doc="weight of the mean point")
    mc_samples: int = _f(64, lo=1, hi=4096, doc="samples for prior='mc'")
    uniform_flow: float = _f(10.0, lo=0, lo_open=True, doc="U over flow [-a, a]^2 at reference_width")
    uniform_disp: float = _f(130.0, lo=0, lo_open=True, doc="U over disparity [0, a] at reference_width")
    t_T: float = _f(0.5, lo=0, hi=1, doc="posterior threshold for S_t")
    cues: str = _f("both", choices=("both", "flow", "disparity"),
                   doc="which observations make the likelihood (ablations)")
    partial: str = _f("prior", choices=("prior", "marginal"),
                      doc="a pixel with some components invalid: keeps its prior, or uses the valid ones")
    prior_max: float = _f(0.9, lo=0, hi=1, lo_open=True,
                          doc="cap on the prior (6), (1: none, as first written); below 1 observations can take "
                              "a pixel out of S_t")
    obs_var_scale: float = _f(0.05, lo=0, hi=1, lo_open=True,
                              doc="W_i of the likelihood (5) is max(scale x (18), var_min); the EKF keeps (18)")
    model_depth_std: float = _f(0.0, lo=0,
                                doc="m; how far a real body's surface may lie from the model's: added to the "
                                    "likelihood's disparity variance as (d^2 std / f b)^2 (0: off)")
    window_fill: float = _f(0.6, lo=0, hi=1,
                            doc="hypotheses share a window size while their boxes fill this share of it (0: one size)")


@dataclass(frozen=True)
class ShapeConfig:
    """Shape observations of docs/method.md section 9."""

    n_shoulder_rows: int = _f(5, lo=2, hi=64, doc="N_S rows around the shoulder line")
    gap: int = _f(2, lo=0, hi=64, doc="largest gap bridged in a run, px")
    var_floor: float = _f(4.0, lo=0, lo_open=True, doc="variance floor, px^2 (about the SAD outline fattening)")
    n_top: int = _f(3, lo=1, hi=64, doc="N_t: pixels needed on the vertex row")
    occl_ratio: float = _f(0.8, lo=0, hi=1, doc="occluded if fewer of the observed silhouette agree with the target (first: "
                                                  "fewer in S_t, 0.5)")
    occl_front_ratio: float = _f(0.3, lo=0, hi=1, doc="occluded if more see a nearer disparity (first 0.3); "
                                                         "behind an occluder (occlusion.update_region)")
    occl_sigma: float = _f(3.0, lo=0, doc="sigmas for 'nearer than predicted'")
    occl_predict_ratio: float = _f(0.2, lo=0, hi=1,
                                   doc="occluded, not behind an occluder, and more of the silhouette in front: "
                                       "prediction only (1: never)")
    occl_min_seen: float = _f(0.2, lo=0, hi=1,
                              doc="occluded (behind an occluder) and less of the "
                                  "observed silhouette seen as the target: prediction only (0: never)")
    merge_ratio: float = _f(1.3, lo=1, doc="merged if W_s exceeds this x predicted")


@dataclass(frozen=True)
class CandidateConfig:
    """Candidates of docs/method.md section 11, (14)-(15)."""

    vicinity_deg: float = _f(10.0, lo=0, hi=90, doc="vicinity of an extremum of W_s(r_y)")
    elim_frames: int = _f(5, lo=1, hi=1000, doc="frames over the ratio before elimination")
    elim_ratio: float = _f(1.5, lo=1, doc="criterion ratio to the best")
    max_candidates: int = _f(8, lo=4, hi=64, doc="K slots per target (at least the 4 r_y solutions of the initialisation; each slot costs a full set of per-pixel maps)")
    facing_speed: float = _f(0.01, lo=0, doc="walking faster (m/frame), a candidate facing backwards is dropped")
    walk_smoothing: float = _f(0.2, lo=0, hi=1,
                               doc="weight of this frame's velocity in the smoothed walking direction; "
                                   "0: the reported candidate is the lowest mean criterion only")
    facing_position: float = _f(0.1, lo=0,
                                doc="m; candidates this close to the best in translation (and within "
                                    "facing_ratio of its criterion, when > 0): the one facing the "
                                    "walking direction is reported")
    facing_ratio: float = _f(0.0, lo=0,
                             doc="mean criterion ratio to the best under which candidates take part in the facing "
                                 "tie-break (0: every alive one within facing_position)")
    realign_deg: float = _f(0.0, lo=0, hi=180,
                            doc="deg; a candidate whose heading is further than this from its smoothed walking "
                                "direction (faster than realign_speed) is set onto it (0: off)")
    realign_speed: float = _f(0.02, lo=0, doc="m/frame; slower candidates are not realigned")
    observed_share: float = _f(0.25, lo=0, hi=1,
                               doc="a candidate with fewer observations this frame than this share of its target's "
                                   "best-observed candidate counts as not observed (elimination, report, frames "
                                   "without observation); 0: any observation counts")
    unexplained_cost: float = _f(4.0, lo=0,
                                 doc="criterion (15) over the observations of the best-observed rival (a "
                                     "candidate within unexplained_heading): each one a candidate lacks counts "
                                     "this many times the rival's criterion (0: the paper's mean over its own only)")
    unexplained_heading: float = _f(15.0, lo=0, hi=180,
                                    doc="deg; candidates this close in heading are rivals for unexplained_cost")
    max_spread: float = _f(1.0, lo=0,
                           doc="m; an alive candidate further than this from the previously reported one (its "
                               "translation) is removed: it has left the person (0: off)")
    keep_reported: bool = _f(True, doc="no candidate observed this frame (or none with a criterion over "
                                       "elim_frames): keep the reported one")
    heading_doubt: float = _f(45.0, lo=0, hi=180,
                              doc="deg; a target whose reported heading is this far from the direction its reported "
                                  "position walks in (over 5 frames, faster than 0.02 m/frame) for heading_doubt_frames "
                                  "frames in a row is declared lost (batch_track; 0: off)")
    heading_doubt_frames: int = _f(3, lo=1, hi=100_000, doc="frames in a row of heading_doubt")
    lost_after: int = _f(50, lo=1, hi=100_000,
                         doc="a target whose reported candidate goes more than this many frames in a row "
                             "without an observation (no_observation, out_of_image or inconsistent) is "
                             "declared lost (batch_track)")


@dataclass(frozen=True)
class InitConfig:
    """Initialisation of docs/method.md section 12."""

    init_flow: float = _f(1.0, lo=0, doc="moving if |flow| exceeds this, px/frame")
    init_disp: float = _f(3.0, lo=0, doc="|d - Z_m| below this joins S_0, px")
    std_rot: float = _f(0.2, lo=0, lo_open=True, doc="initial std of r_y, rad")
    std_trans: float = _f(0.1, lo=0, lo_open=True, doc="initial std of the translation, m")
    std_rate_rot: float = _f(0.05, lo=0, lo_open=True, doc="initial std of the rotation rate")
    std_rate_trans: float = _f(0.05, lo=0, lo_open=True, doc="initial std of the velocity")
    min_pixels: int = _f(20, lo=1, hi=10_000_000, doc="fewer moving pixels than this: no motion (a static target)")
    depth_estimate: str = _f("mode", choices=("mode", "mean", "median"),
                             doc="Z_m: the mean (mode) or the median (median) of the pixels of S_v within init_disp "
                                 "of the disparity gathering most of them, or the plain mean (mean)")
    ry_samples: int = _f(360, lo=8, hi=36_000, doc="grid of r_y over one turn for solving W_s(r_y) = W_s")
    extrema: bool = _f(True, doc="also start a candidate at each extremum of W_s(r_y) (front, back, sides) that "
                                 "is not within extrema_gap of a solution, in the free slots")
    extrema_gap: float = _f(20.0, lo=0, hi=180, doc="deg; an extremum this close to a solution adds no candidate")
    body_size: bool = _f(True, doc="scale the model to the person: the head-top height measured in the first frame "
                                   "over model.stature (docs/method.md, section 12)")
    head_exponent: float = _f(1.0, lo=0, hi=1,
                              doc="with body_size, the head's height scales as the person's size to this power "
                                  "(the rest of the model as the size): a person s times the model's size has its "
                                  "head top model.head_h (s^e - s) higher than the uniformly scaled model's "
                                  "(1: uniform; 0.5: heads vary less than bodies)")
    stature_min: float = _f(0.9, lo=0, lo_open=True, doc="m; a measured head-top height is clamped to "
                                                         "[stature_min, stature_max]")
    stature_max: float = _f(2.3, lo=0, lo_open=True, doc="m; see stature_min")


@dataclass(frozen=True)
class DetectConfig:
    """Persons found in the first frames (``init: detect``, :mod:`torchtrack.detection`; not in the paper)."""

    frames: int = _f(3, lo=1, hi=1000, doc="the first frames HOG searches for upright persons")
    min_height: float = _f(0.2, lo=0, hi=1, lo_open=True,
                           doc="the smallest person HOG finds, as a share of the image height (sets the "
                               "upscaling: 2x for 240 rows)")
    hit_threshold: float = _f(-0.75, doc="HOG's SVM margin over which a window proposes a person (lower: more "
                                        "proposals for the stereo check)")
    floor_clearance: float = _f(0.1, lo=0, doc="m; points lower above the floor are floor, not person")
    depth_tol: float = _f(0.4, lo=0, lo_open=True, doc="m; the person is the pixels within this depth of the "
                                                       "proposal's dominant depth, connected to its torso")
    lowest_max: float = _f(0.5, lo=0, hi=1, doc="a standing person's lowest point seen is at most this share of "
                                                "the head-top height above the floor (seen down to the hips: legs "
                                                "without texture have no disparity)")
    width_min: float = _f(0.2, lo=0, doc="m; narrowest person")
    width_max: float = _f(1.2, lo=0, lo_open=True, doc="m; widest person (arms and legs spread)")
    width_share_max: float = _f(0.7, lo=0, lo_open=True,
                                doc="widest person as a share of its head-top height (a crate or a bench of a "
                                    "person's height is wider; 0.56 at most on the tuning scenes' persons)")


@dataclass(frozen=True)
class Config:
    """The whole configuration; sections as in docs/method.md."""

    device: str = _f("cpu", choices=("cpu", "cuda", "auto"), doc="where tensors are made")
    model: ModelConfig = field(default_factory=ModelConfig)
    state: StateConfig = field(default_factory=StateConfig)
    ekf: EKFConfig = field(default_factory=EKFConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    region: RegionConfig = field(default_factory=RegionConfig)
    shape: ShapeConfig = field(default_factory=ShapeConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    init: InitConfig = field(default_factory=InitConfig)
    detect: DetectConfig = field(default_factory=DetectConfig)

    def replace(self, **dotted: Any) -> "Config":
        """A copy with dotted keys replaced, validated: ``cfg.replace(**{"ekf.acc_rot": 0.02})``."""
        data = config_to_dict(self)
        for key, value in dotted.items():
            _set_dotted(data, key, value, source="replace()")
        return _build(Config, data, "")


# ---------------------------------------------------------------- building


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_section(tp: Any) -> bool:
    return dataclasses.is_dataclass(tp)


def _all_keys(cls: type = None, prefix: str = "") -> list[str]:
    cls = cls or Config
    keys = []
    hints = _field_types(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if _is_section(tp):
            keys += _all_keys(tp, f"{prefix}{f.name}.")
        else:
            keys.append(prefix + f.name)
    return keys


def _unknown(key: str, valid: Iterable[str]) -> ConfigError:
    valid = list(valid)
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    if not close:
        leaf = key.rsplit(".", 1)[-1]
        close = [k for k in valid if k.rsplit(".", 1)[-1] == leaf][:1] or difflib.get_close_matches(
            leaf, [k.rsplit(".", 1)[-1] for k in valid], n=1)
        close = [k for k in valid if close and k.endswith(close[0])][:1]
    hint = f"; did you mean '{close[0]}'?" if close else ""
    return ConfigError(f"unknown config key '{key}'{hint}")


def _coerce(key: str, tp: Any, value: Any, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if origin is tuple:
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"config key '{key}' must be a list, got {value!r}")
        value = tuple(value)
        for v in value:
            if not isinstance(v, str):
                raise ConfigError(f"config key '{key}' must be a list of strings, got {v!r}")
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"config key '{key}' must be true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        number = as_number(value)  # 1e3, "64", 8.0: what YAML 1.2 or float() reads
        if number is not None and math.isfinite(number) and number.is_integer():
            return int(number)
        raise ConfigError(f"config key '{key}' must be an integer, got {value!r}")
    if tp is float:
        number = as_number(value)
        if number is None:
            raise ConfigError(f"config key '{key}' must be a number, got {value!r}")
        if not math.isfinite(number):
            raise ConfigError(f"config key '{key}' must be finite, got {value!r}")
        return number
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"config key '{key}' must be a string, got {value!r}")
        return value
    raise ConfigError(f"config key '{key}' has an unsupported type {tp!r}")  # pragma: no cover


def _check_range(key: str, value: Any, meta: Mapping[str, Any]) -> None:
    choices = meta.get("choices")
    if choices is not None:
        items = value if isinstance(value, tuple) else (value,)
        for v in items:
            if v not in choices:
                raise ConfigError(f"config key '{key}' must be one of {list(choices)}, got {v!r}")
        if isinstance(value, tuple) and len(set(value)) != len(value):
            raise ConfigError(f"config key '{key}' has repeated entries: {list(value)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and isinstance(value, (int, float)) and not isinstance(value, bool):
        if value < lo or (meta.get("lo_open") and value == lo):
            op = ">" if meta.get("lo_open") else ">="
            raise ConfigError(f"config key '{key}' must be {op} {lo}, got {value!r}")
    if hi is not None and isinstance(value, (int, float)) and value > hi:
        raise ConfigError(f"config key '{key}' must be <= {hi}, got {value!r}")


def _build(cls: type, data: Mapping[str, Any], prefix: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"config section '{prefix.rstrip('.') or '<root>'}' must be a mapping, got {data!r}")
    hints = _field_types(cls)
    names = {f.name: f for f in dataclasses.fields(cls)}
    for k in data:
        if k not in names:
            raise _unknown(prefix + str(k), _all_keys())
    kwargs = {}
    for name, f in names.items():
        if name not in data:
            continue
        tp, key = hints[name], prefix + name
        if _is_section(tp):
            kwargs[name] = _build(tp, data[name] if data[name] is not None else {}, key + ".")
        else:
            value = _coerce(key, tp, data[name], f.metadata)
            _check_range(key, value, f.metadata)
            kwargs[name] = value
    obj = cls(**kwargs)
    _check_section(obj, prefix)
    return obj


def _check_section(obj: Any, prefix: str) -> None:
    """Cross-field rules."""
    if isinstance(obj, MatchingConfig) and obj.sad_window % 2 == 0:
        raise ConfigError(f"config key '{prefix}sad_window' must be odd, got {obj.sad_window}")
    if isinstance(obj, InitConfig) and obj.stature_min > obj.stature_max:
        raise ConfigError(f"config key '{prefix}stature_min' ({obj.stature_min}) must not exceed "
                          f"'{prefix}stature_max' ({obj.stature_max})")
    if isinstance(obj, DetectConfig) and obj.width_min > obj.width_max:
        raise ConfigError(f"config key '{prefix}width_min' ({obj.width_min}) must not exceed "
                          f"'{prefix}width_max' ({obj.width_max})")
    if isinstance(obj, StateConfig) and not obj.free:
        raise ConfigError(f"config key '{prefix}free' must name at least one component")


def config_to_dict(cfg: Any) -> dict[str, Any]:
    """Plain nested dict (lists for tuples), as written to YAML or JSON."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = config_to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def _merge(base: dict[str, Any], new: Mapping[str, Any], prefix: str = "") -> None:
    for k, v in new.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            _merge(base[k], v, prefix + f"{k}.")
        else:
            base[k] = v


def _set_dotted(data: dict[str, Any], key: str, value: Any, source: str) -> None:
    valid = _all_keys()
    if key not in valid:
        raise _unknown(key, valid)
    node = data
    parts = key.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """``'ekf.acc_rot=0.02'`` -> ``('ekf.acc_rot', 0.02)`` (the value is read as YAML)."""
    if "=" not in text:
        raise ConfigError(f"override '{text}' must look like key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = load_yaml(raw) if raw.strip() else ""
    except yaml.YAMLError as e:
        raise ConfigError(f"override '{text}': value is not valid YAML ({e})") from None
    return key, value


def load_config(paths: Iterable[str | Path] = (), overrides: Iterable[str] = (),
                base: Mapping[str, Any] | None = None) -> Config:
    """Defaults, then each YAML file in order, then ``key=value`` overrides.

    Args:
        paths: YAML files of the same nested layout as ``configs/default.yaml``.
        overrides: strings like ``"ekf.acc_rot=0.02"`` (the value parsed as YAML).
        base: an optional nested mapping applied before the files.

    Raises:
        ConfigError: naming the file and the key for anything not valid.
    """
    data = config_to_dict(Config())
    if base:
        _merge(data, base)
    for path in paths:
        path = Path(path)
        try:
            loaded = load_yaml(_read_config_text(path)) or {}
        except yaml.YAMLError as e:
            raise ConfigError(f"{path}: not valid YAML ({e})".replace("\n", " ")) from None
        if not isinstance(loaded, Mapping):
            raise ConfigError(f"{path}: a config file must hold a mapping of sections")
        try:
            _build(Config, _merged_copy(data, loaded), "")
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from None
        _merge(data, loaded)
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(data, key, value, source="--set")
    return _build(Config, data, "")


def _read_config_text(path: Path) -> str:
    """The UTF-8 text of a config file, or :class:`ConfigError` naming it."""
    if path.is_dir():
        raise ConfigError(f"{path}: is a folder, not a config file")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the config file ({e.strerror or e})") from None
    if data.startswith(b"\x89PNG"):
        raise ConfigError(f"{path}: a PNG image, not a YAML config file")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a YAML config file: not UTF-8 text "
                          f"(byte 0x{data[e.start]:02x} at offset {e.start})") from None


def _merged_copy(data: dict[str, Any], new: Mapping[str, Any]) -> dict[str, Any]:
    import copy

    out = copy.deepcopy(data)
    _merge(out, new)
    return out


def resolve_device(cfg: Config):
    """The torch device named by ``cfg.device`` (``auto``: CUDA when available)."""
    import torch

    if cfg.device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if cfg.device == "cuda" and not torch.cuda.is_available():
        raise ConfigError("config key 'device' is 'cuda' but no CUDA device is available")
    return torch.device(cfg.device)
