"""Rendering scenarios frame by frame, alone or in batches, and converting frames for dataset folders.

Example:
    >>> from torchtrack.synth import load_scenario, render_frames
    >>> sc = load_scenario("demo", frames=2, size=(64, 48))
    >>> out, states = render_frames([sc], 1)
    >>> out.left.shape, out.flow.shape, sorted(states[0])
    (torch.Size([1, 48, 64]), torch.Size([1, 48, 64, 2]), [1])
"""
from __future__ import annotations

from typing import Iterator, NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from torchtrack.camera import Camera
from torchtrack.io import Calibration, Frame, FrameTruth
from torchtrack.synth.render import RenderOutput, render
from torchtrack.synth.scenarios import Scenario
from torchtrack.synth.scene import pack_parts

__all__ = ["SynthFrame", "render_frames", "iter_frames", "part_names", "init_box", "calibration",
           "to_dataset_frame"]


class SynthFrame(NamedTuple):
    """One rendered frame of one scenario (``(H, W)`` tensors; flow ``None`` on frame 0).

    ``part`` indexes ``part_names`` (-1 where no surface); ``states`` maps a
    person id to its 12-D state (float64 NumPy, rates per frame).
    """

    index: int
    left: Tensor
    right: Tensor
    depth: Tensor
    disparity: Tensor
    mask: Tensor
    part: Tensor
    flow: Tensor | None
    flow_valid: Tensor | None
    states: dict[int, np.ndarray]
    part_names: tuple[str, ...]


def _noise_seed(scenario: Scenario, frame: int) -> int:
    return (scenario.seed * 1_000_003 + frame * 7_919 + 12_345) & 0x7FFFFFFF


def _cameras(scenarios: Sequence[Scenario], device) -> Camera:
    return Camera.cat([sc.camera(device=device) for sc in scenarios])


def render_frames(scenarios: Sequence[Scenario], frame: int, *, device=None,
                  flow: bool = True) -> tuple[RenderOutput, list[dict[int, np.ndarray]]]:
    """Render frame ``frame`` of several scenarios (same image size) as one batch.

    Returns:
        the batched :class:`~torchtrack.synth.render.RenderOutput` (flow ``None``
        when ``frame == 0`` or ``flow`` is False) and each scenario's states.
    """
    sizes = {(sc.width, sc.height) for sc in scenarios}
    if len(sizes) != 1:
        raise ValueError(f"render_frames: scenarios of one batch must share an image size, got {sorted(sizes)}")
    (W, H), = sizes
    table = pack_parts([sc.scene.parts(frame) for sc in scenarios], device=device)
    prev = None
    if flow and frame > 0:
        prev = pack_parts([sc.scene.parts(frame - 1) for sc in scenarios], device=device)
    out = render(table, _cameras(scenarios, device), H, W, [sc.settings for sc in scenarios],
                 [_noise_seed(sc, frame) for sc in scenarios], prev_table=prev)
    return out, [sc.scene.states(frame) for sc in scenarios]


def part_names(scenario: Scenario) -> tuple[str, ...]:
    """Names of the part slots of a scenario rendered alone (index = ``SynthFrame.part``)."""
    parts = scenario.scene.parts(0)
    return tuple(p.name for p in parts if p.kind == "box") + tuple(p.name for p in parts if p.kind != "box")


def iter_frames(scenario: Scenario, *, device=None, start: int = 0,
                stop: int | None = None) -> Iterator[SynthFrame]:
    """Render the frames ``start..stop-1`` (default: all) of one scenario."""
    names = part_names(scenario)
    stop = scenario.frames if stop is None else stop
    for k in range(start, stop):
        out, states = render_frames([scenario], k, device=device)
        yield SynthFrame(k, out.left[0], out.right[0], out.depth[0], out.disparity[0], out.mask[0],
                         out.part[0], None if out.flow is None else out.flow[0],
                         None if out.flow_valid is None else out.flow_valid[0], states[0], names)


def init_box(mask: Tensor, person: int, margin: int = 2) -> tuple[int, int, int, int] | None:
    """Rectangle ``(x0, y0, x1, y1)`` around a person in a mask, ``x0 <= u < x1``, ``y0 <= v < y1``
    (the ``init.yaml`` convention), grown by ``margin`` pixels and clipped to the image."""
    ys, xs = torch.nonzero(mask == person, as_tuple=True)
    if ys.numel() == 0:
        return None
    H, W = mask.shape
    return (max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0),
            min(int(xs.max()) + 1 + margin, W), min(int(ys.max()) + 1 + margin, H))


def calibration(scenario: Scenario) -> Calibration:
    """The scenario's :class:`torchtrack.io.Calibration`."""
    s = scenario.scene
    return Calibration.from_height_tilt(s.f, s.cx, s.cy, s.baseline, s.camera_height, s.tilt, roll_rad=s.roll)


def to_dataset_frame(frame: SynthFrame) -> Frame:
    """Convert to a :class:`torchtrack.io.Frame` (uint8 images, NumPy truth; all persons' states)."""

    def u8(img: Tensor) -> np.ndarray:
        return img.round().clamp(0, 255).to(torch.uint8).cpu().numpy()

    mask = frame.mask.cpu().numpy().astype(np.uint16)
    flow = flow_valid = None
    if frame.flow is not None:
        flow_valid = frame.flow_valid.cpu().numpy()
        flow = np.where(flow_valid[..., None], frame.flow.cpu().numpy(), 0).astype(np.float32)
    truth = FrameTruth(dict(frame.states), mask,
                       frame.depth.cpu().numpy().astype(np.float32),
                       frame.disparity.cpu().numpy().astype(np.float32), flow, flow_valid)
    return Frame(u8(frame.left), u8(frame.right), truth)
