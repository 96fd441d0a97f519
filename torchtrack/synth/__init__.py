"""Synthetic stereo sequences of walking people with exact ground truth.

A scenario (YAML, see ``docs/synthetic.md``) describes a room, props and
people; the renderer casts rays against all their parts for every pixel at
once and returns left/right grey images with per-frame truth: every person's
12-D state, a person-id mask, depth, disparity and the optical flow from the
previous frame with its validity.

Example:
    >>> from torchtrack.synth import load_scenario, iter_frames
    >>> sc = load_scenario("demo", frames=2, size=(80, 60))
    >>> frames = list(iter_frames(sc))
    >>> frames[1].left.shape, frames[0].flow is None, frames[1].flow.shape
    (torch.Size([60, 80]), True, torch.Size([60, 80, 2]))

This package is a test and demonstration tool: the tracker itself never imports it.
"""
from torchtrack.synth.render import RenderOutput, RenderSettings, render
from torchtrack.synth.scenarios import Scenario, ScenarioError, load_scenario, scenario_dir, scenario_names
from torchtrack.synth.sequence import (SynthFrame, calibration, init_box, iter_frames, part_names,
                                       render_frames, to_dataset_frame)

__all__ = [
    "Scenario", "ScenarioError", "load_scenario", "scenario_names", "scenario_dir",
    "RenderSettings", "RenderOutput", "render",
    "SynthFrame", "render_frames", "iter_frames", "part_names", "init_box", "calibration", "to_dataset_frame",
]
