"""Camera roll about the optical axis: the renderer's ``camera.roll_deg`` and its ground truth.

Oracles: the depth of the floor written down for a rolled, tilted camera (``Z = h / (g . ray)``
with ``g`` the floor's downward normal in the camera frame), the world-frame states (roll does
not move anyone), and the renders without roll (bit for bit the same with ``roll_deg: 0``).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchtrack.camera import Camera
from torchtrack.io import Calibration
from torchtrack.synth.scenarios import load_scenario
from torchtrack.synth.sequence import calibration, iter_frames, part_names


def test_no_roll_is_bit_identical():
    plain = next(iter_frames(load_scenario("demo", frames=1, size=(96, 72))))
    zero = next(iter_frames(load_scenario("demo", frames=1, size=(96, 72), overrides=["camera.roll_deg=0"])))
    for a, b in zip(plain[1:7], zero[1:7]):          # images, depth, disparity, mask, part
        assert torch.equal(a, b)
    assert torch.equal(load_scenario("demo").camera().Q_cw,
                       Camera.create(300.0, 160.0, 120.0, 0.12, height=1.2, tilt=math.radians(4.0)).Q_cw)


def test_rolled_floor_depth_and_truth():
    tilt, roll, height = math.radians(10.0), math.radians(5.0), 1.4
    sc = load_scenario("demo", frames=1, size=(160, 120),
                       overrides=["camera.roll_deg=5", "camera.tilt_deg=10", "camera.height=1.4"])
    fr = next(iter_frames(sc))
    s = sc.scene
    v, u = np.mgrid[0:120, 0:160].astype(np.float64)
    g = np.array([math.cos(tilt) * math.sin(roll), math.cos(tilt) * math.cos(roll), math.sin(tilt)])
    along = g[0] * (u - s.cx) / s.f + g[1] * (v - s.cy) / s.f + g[2]
    floor = (fr.part == part_names(sc).index("floor")).numpy()
    assert floor.mean() > 0.2
    np.testing.assert_allclose(fr.depth.numpy()[floor], (height / along)[floor], rtol=2e-5)
    unrolled = load_scenario("demo", frames=1, size=(160, 120), overrides=["camera.tilt_deg=10", "camera.height=1.4"])
    assert all(np.array_equal(a, b) for a, b in zip(fr.states.values(), next(iter_frames(unrolled)).states.values()))
    calib = calibration(sc)
    assert calib.roll_deg == pytest.approx(5.0, abs=1e-9) and calib.tilt_deg == pytest.approx(10.0, abs=1e-9)
    np.testing.assert_allclose(calib.Q_cw, sc.camera(device="cpu").Q_cw[0].double().numpy(), atol=1e-6)
    assert Calibration.from_dict(calib.to_dict()) == calib

