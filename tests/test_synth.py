"""Synthetic scenes: the renderer's ground truth against its own images, scenario paths, schema errors."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from torchtrack.camera import project, transform_points
from torchtrack.synth import (ScenarioError, iter_frames, load_scenario, part_names, render_frames,
                              scenario_names)
from torchtrack.synth.bodies import BodyShape, Trajectory
from torchtrack.synth.render import render
from torchtrack.synth.scene import pack_parts

try:
    from tests.rounding import batch_invariance
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from rounding import batch_invariance

PAPER = ("rotate", "cross", "overlap", "approach", "occlude")
CLEAN = ["render.noise=0", "render.quantize=false", "render.shading=false"]


def _warp(prev: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """``prev(p - flow)`` by bilinear sampling, ``(H, W)``."""
    H, W = prev.shape
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32),
                          indexing="ij")
    grid = torch.stack([2 * (u - flow[..., 0]) / (W - 1) - 1, 2 * (v - flow[..., 1]) / (H - 1) - 1], -1)
    return F.grid_sample(prev[None, None], grid[None], mode="bilinear", align_corners=True)[0, 0]


def _interior(frame, radius: int = 2) -> torch.Tensor:
    """Pixels whose whole (2r+1)^2 neighbourhood sees the same part with valid flow."""
    k = 2 * radius + 1
    pad = F.pad(frame.part[None, None].float(), (radius,) * 4, value=-5.0)
    same = (F.unfold(pad, k)[0].view(k * k, *frame.part.shape) == frame.part.float()).all(0)
    invalid = F.max_pool2d((~frame.flow_valid)[None, None].float(), k, 1, radius)[0, 0] > 0
    return same & ~invalid & frame.flow_valid


def _textured(img: torch.Tensor, thresh: float = 4.0) -> torch.Tensor:
    gx = torch.zeros_like(img)
    gy = torch.zeros_like(img)
    gx[:, 1:-1] = 0.5 * (img[:, 2:] - img[:, :-2])
    gy[1:-1] = 0.5 * (img[2:] - img[:-2])
    return (gx.abs() + gy.abs()) > thresh


@pytest.fixture(scope="module")
def cross_pair():
    sc = load_scenario("cross", size=(160, 120), overrides=CLEAN)
    return sc, list(iter_frames(sc, start=30, stop=32))


class TestGroundTruth:
    def test_disparity_is_fb_over_depth(self, cross_pair):
        sc, (_, b) = cross_pair
        fb = torch.tensor(sc.scene.f * sc.scene.baseline, dtype=torch.float32)
        finite = torch.isfinite(b.depth)
        assert finite.float().mean() > 0.99
        assert torch.equal(b.disparity[finite], fb / b.depth[finite])
        assert (b.disparity[~finite] == 0).all()

    def test_shapes_and_ranges(self, cross_pair):
        sc, (a, b) = cross_pair
        H, W = sc.height, sc.width
        assert b.left.shape == b.right.shape == b.depth.shape == b.mask.shape == (H, W)
        assert b.flow.shape == (H, W, 2) and b.flow_valid.dtype == torch.bool
        assert b.left.dtype == torch.float32 and 0 <= b.left.min() and b.left.max() <= 255
        assert set(torch.unique(b.mask).tolist()) <= {0, 1, 2}
        assert set(b.states) == {1, 2} and b.states[1].shape == (12,)

    @pytest.mark.parametrize("name, size, start, mean, q90", [
        ("approach", (160, 120), 80, 2.0, 4.5),
        pytest.param("cross", (320, 240), 20, 1.5, 4.0, marks=pytest.mark.slow),
        # rotate: the turning torso's fine checks interpolate worst (mean 2.5 there, 0.4 on the
        # arms); since the upper arms are flush with the torso less of them is seen: 1.51 overall.
        pytest.param("rotate", (320, 240), 20, 1.6, 4.0, marks=pytest.mark.slow),
    ])
    def test_flow_warps_previous_frame_onto_current(self, name, size, start, mean, q90):
        # Noise-free, unshaded: the texture moves rigidly, so I_{t-1}(p - flow) = I_t(p)
        # up to bilinear interpolation on textured, unoccluded, non-boundary pixels.
        sc = load_scenario(name, size=size, overrides=CLEAN)
        a, b = list(iter_frames(sc, start=start, stop=start + 2))
        ok = _interior(b) & _textured(b.left)
        person = ok & (b.mask == 1)
        assert person.sum() > 300 * (size[0] / 320) ** 2
        err = (_warp(a.left, b.flow) - b.left).abs()
        assert err[person].mean() < mean
        assert err[person].quantile(0.9) < q90
        assert err[ok].mean() < 0.3
        # Flow is wrong somewhere else: the identity (zero flow) does much worse on the person.
        assert (a.left - b.left).abs()[person].mean() > 3 * err[person].mean()

    def test_flow_residual_is_at_the_noise_level(self):
        sc = load_scenario("cross", size=(160, 120))
        a, b = list(iter_frames(sc, start=30, stop=32))
        ok = _interior(b)
        res = (_warp(a.left, b.flow) - b.left)[ok]
        sigma = sc.settings.noise
        # Two independent noisy frames (one interpolated) plus 8-bit rounding and slight shading change.
        assert res.std() < 2.0 * sigma * math.sqrt(2)
        assert res.abs().mean() < 2.0 * sigma

    def test_flow_invalid_where_hidden_at_previous_frame(self, cross_pair):
        sc, (a, b) = cross_pair
        # Background pixels uncovered by a person who moved: their point was hidden at t-1.
        uncovered = (b.mask == 0) & (a.mask > 0)
        assert uncovered.sum() > 0
        assert not b.flow_valid[uncovered].any()
        # Static background seen in both frames: zero flow, valid.
        static = (b.mask == 0) & (a.mask == 0)
        assert b.flow_valid[static].float().mean() > 0.99
        assert b.flow[static & b.flow_valid].abs().max() < 1e-3

    def test_mask_agrees_with_depth(self, cross_pair):
        sc, (_, b) = cross_pair
        empty = dataclasses.replace(sc.scene, people=())
        table = pack_parts([empty.parts(31)])
        bg = render(table, sc.camera(), sc.height, sc.width, [sc.settings], [0])
        person = b.mask > 0
        assert person.sum() > 100
        assert (b.depth[person] < bg.depth[0][person]).all()
        assert torch.equal(b.depth[~person], bg.depth[0][~person])

    def test_right_image_is_shifted_by_disparity(self, cross_pair):
        sc, (_, b) = cross_pair
        # Where the left pixel's point is seen by the right camera at u - d, the images agree
        # (up to the right camera's gain and offset).
        s = sc.settings
        right = (b.right - s.offset_right) / s.gain_right
        flow = torch.stack([b.disparity, torch.zeros_like(b.disparity)], -1)
        ok = _interior(b) & (b.disparity > 0)
        err = (_warp(right, flow) - b.left).abs()[ok]
        assert err.median() < 0.5 and err.quantile(0.8) < 1.5  # the rest: seen by the left camera only

    def test_states_rates_match_finite_differences(self):
        sc = load_scenario("rotate")
        q = np.array([sc.scene.people[0].state(k, sc.scene.fps) for k in range(40)])
        fd = (q[2:, :6] - q[:-2, :6]) / 2
        np.testing.assert_allclose(q[1:-1, 6:], fd, atol=2e-3)
        assert np.all(q[:, [0, 2, 6, 8]] == 0)


class TestScenarios:
    @staticmethod
    def states(name, pid=1):
        sc = load_scenario(name)
        return sc, np.array([sc.scene.people[[p.id for p in sc.scene.people].index(pid)].state(k, sc.scene.fps)
                             for k in range(sc.frames)])

    def test_builtin_names(self):
        assert set(PAPER) | {"demo"} <= set(scenario_names())

    @pytest.mark.parametrize("name", PAPER)
    def test_paper_scenarios_defaults(self, name):
        sc, q = self.states(name)
        assert sc.frames >= 90 and (sc.width, sc.height) == (320, 240) and sc.target == 1
        speed = np.hypot(q[:, 9], q[:, 11]) * sc.scene.fps
        assert np.all((speed > 0.85) & (speed < 1.45))
        disp = sc.scene.f * sc.scene.baseline / q[:, 5]
        assert disp.max() < 128 and disp.min() > 5

    def test_rotate_turns_more_than_half_a_turn(self):
        _, q = self.states("rotate")
        assert abs(q[-1, 1] - q[0, 1]) > math.pi

    def test_approach_comes_near(self):
        _, q = self.states("approach")
        assert np.all(np.diff(q[:, 5]) < 0)
        assert q[0, 5] > 5 and q[-1, 5] < 2.6
        assert abs(math.cos(q[0, 1]) + 1) < 0.01  # facing the camera

    def test_cross_people_pass_each_other(self):
        _, q1 = self.states("cross", 1)
        _, q2 = self.states("cross", 2)
        assert np.sign(q1[0, 3] - q2[0, 3]) != np.sign(q1[-1, 3] - q2[-1, 3])
        assert q1[0, 9] * q2[0, 9] < 0
        assert abs(q1[0, 5] - q2[0, 5]) < 0.6

    def test_overlap_same_velocity_different_depth(self):
        sc, q1 = self.states("overlap", 1)
        _, q2 = self.states("overlap", 2)
        np.testing.assert_allclose(q1[:, [9, 11]], q2[:, [9, 11]], atol=1e-9)
        assert q2[0, 5] - q1[0, 5] > 1.0
        u1 = sc.scene.f * q1[:, 3] / q1[:, 5]
        u2 = sc.scene.f * q2[:, 3] / q2[:, 5]
        width = sc.scene.f * 0.44 / q1[:, 5]
        assert (np.abs(u1 - u2) < 0.5 * width).sum() >= 20

    def test_occlude_hides_the_target_for_several_frames(self):
        sc = load_scenario("occlude", size=(80, 60))
        counts = []
        for k in range(30, 62, 2):
            out, _ = render_frames([sc], k, flow=False)
            counts.append(int((out.mask[0] == 1).sum()))
        full = int((render_frames([sc], 0, flow=False)[0].mask[0] == 1).sum())
        assert min(counts) < 0.1 * full
        assert sum(c < 0.5 * full for c in counts) >= 4

    @pytest.mark.parametrize("name", PAPER + ("demo",))
    def test_torso_and_head_move_less_than_8_px_per_frame(self, name):
        sc = load_scenario(name)
        cam = sc.camera()
        corners = torch.tensor([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)],
                               dtype=torch.float64)
        worst = 0.0
        prev = None
        for k in range(sc.frames):
            pts = []
            for part in sc.scene.parts(k):
                if part.owner == sc.target and part.name.split(".")[1] in ("torso", "head"):
                    local = corners * torch.tensor(part.size, dtype=torch.float64)
                    pts.append(transform_points(torch.tensor(part.pose)[None], local))
            pts = torch.cat(pts)
            p_c = transform_points(cam.Q_wc.double(), pts)
            uv = project(cam, p_c[None].float())[0]
            if prev is not None:
                worst = max(worst, float((uv - prev).norm(dim=-1).max()))
            prev = uv
        assert worst < 8.0


class TestRendering:
    def test_deterministic_for_a_seed(self):
        a = load_scenario("demo", size=(64, 48))
        o1, _ = render_frames([a], 3)
        o2, _ = render_frames([load_scenario("demo", size=(64, 48))], 3)
        for x, y in zip(o1, o2):
            assert torch.equal(x, y)
        o3, _ = render_frames([load_scenario("demo", size=(64, 48), seed=99)], 3)
        assert not torch.equal(o1.left, o3.left)

    @batch_invariance
    @pytest.mark.parametrize("size", [(80, 60), (81, 61)])
    def test_batch_invariance(self, size):
        """Bit for bit, by construction (torchtrack.synth.render): also at a size whose pixel count
        leaves a scalar tail in ATen's vector loops, with the textures that use sin and tanh."""
        a = load_scenario("cross", size=size)
        b = load_scenario("demo", size=size, overrides=["render.noise=3", "camera.tilt_deg=0"])
        c = load_scenario("demo", size=size, overrides=["room.wall.kind=stripes", "room.floor.kind=checks"])
        both, states = render_frames([a, b, c], 5)
        for i, sc in enumerate((a, b, c)):
            alone, st = render_frames([sc], 5)
            for name, x, y in zip(both._fields, both, alone):
                assert torch.equal(x[i], y[0]), name
            assert states[i].keys() == st[0].keys()

    def test_part_names_index_part_map(self):
        sc = load_scenario("demo", size=(80, 60))
        fr = next(iter_frames(sc, stop=1))
        names = part_names(sc)
        seen = {names[i] for i in torch.unique(fr.part).tolist() if i >= 0}
        assert {"floor", "wall", "person1.torso", "person1.head"} <= seen

    def test_trajectory_closed_form(self):
        # A full circle at constant speed and turn rate returns to its start.
        w = 2 * math.pi / 4.0
        traj = Trajectory((0.0, 3.0), 0.0, ((1.0, 1.0, w),))
        q = traj.state(4.0, 25.0, 1.14, BodyShape())
        assert abs(q[3]) < 1e-9 and abs(q[5] - 3.0) < 1e-9 and abs(q[1] - 2 * math.pi) < 1e-9

    @pytest.mark.parametrize("kind", ["plain", "noise", "stripes", "checks", "bricks"])
    def test_texture_kinds(self, kind):
        sc = load_scenario("demo", frames=1, size=(64, 48),
                           overrides=[f"room.wall.kind={kind}", "room.wall.plain_fraction=0", "room.wall.grain=0",
                                      "render.noise=0", "render.shading=false", "render.blur=0"])
        fr = next(iter_frames(sc))
        wall = fr.left[(fr.part == part_names(sc).index("wall"))]
        assert (wall.std() < 0.5) if kind == "plain" else (wall.std() > 5)

    def test_image_texture(self, tmp_path):
        import cv2

        img = (np.indices((32, 32)).sum(0) % 8 * 30).astype(np.uint8)
        cv2.imwrite(str(tmp_path / "tex.png"), img)
        spec = load_scenario("demo").spec
        spec["room"]["wall"] = dict(spec["room"]["wall"], kind="image", path=str(tmp_path / "tex.png"),
                                    image_size=[0.5, 0.5])
        sc = load_scenario(spec, frames=1, size=(64, 48))
        fr = next(iter_frames(sc))
        assert fr.left.std() > 5


class TestSchemaErrors:
    def test_unknown_scenario_lists_names(self):
        with pytest.raises(ScenarioError, match="valid names: .*rotate"):
            load_scenario("rotaet")
        with pytest.raises(ScenarioError, match="did you mean 'rotate'"):
            load_scenario("rotaet")

    def test_missing_file(self):
        with pytest.raises(ScenarioError, match="does not exist"):
            load_scenario("no/such/scene.yaml")

    @pytest.mark.parametrize("override, message", [
        ("render.nosie=1", "unknown scenario key 'render.nosie'; did you mean 'render.noise'"),
        ("render.noise=loud", "'render.noise' must be a finite number"),
        ("render.noise=-1", "'render.noise' must be >= 0"),
        ("people.5.speed=1", "index 5 out of range"),
        ("people.x.speed=1", "must be a list index"),
        ("people.0.clothes.shirt.kind=tartan", "people.0.clothes.shirt': texture kind must be one of"),
        ("people.0.start=[1]", "'people.0.start' must be a list of 2"),
        ("frames=0", "'frames' must be > 0"),
        ("target=7", "'target' must be the id of a person"),
        ("render=3", "is a section"),
        ("noequals", "must look like key=value"),
    ])
    def test_bad_override(self, override, message):
        with pytest.raises(ScenarioError, match=message.replace("(", r"\(").replace("[", r"\[")):
            load_scenario("demo", overrides=[override])

    def test_bad_file_key(self, tmp_path):
        path = tmp_path / "mine.yaml"
        path.write_text("frames: 3\npeople:\n  - {id: 1, start: [0, 3], sped: 1.0}\n")
        with pytest.raises(ScenarioError, match="'people.0.sped'; did you mean 'people.0.speed'"):
            load_scenario(path)
        path.write_text("frames: 3\npeople:\n  - {id: 1}\n")
        with pytest.raises(ScenarioError, match="'people.0.start' is required"):
            load_scenario(path)

    def test_custom_file_and_overrides(self, tmp_path):
        path = tmp_path / "mine.yaml"
        path.write_text("frames: 4\npeople:\n  - {id: 1, start: [0, 3], heading_deg: 90}\n")
        sc = load_scenario(path, size=(640, 480), seed=5, overrides=["people.0.speed=1.3", "render.noise=0"])
        assert sc.name == "mine" and sc.frames == 4 and sc.seed == 5 and sc.settings.noise == 0
        assert sc.scene.f == pytest.approx(600.0)  # the focal length scales with the width
        assert sc.scene.people[0].trajectory.segments[0][1] == pytest.approx(1.3)
        sc = load_scenario(path, overrides=["people.0.segments=[{duration: 1, speed: 1}, {duration: 1, speed: 0}]"])
        assert [seg[1] for seg in sc.scene.people[0].trajectory.segments] == [1.0, 0.0]


class TestCli:
    def test_writes_a_readable_dataset(self, tmp_path):
        from torchtrack.io import read_dataset
        from torchtrack.cli.make_synthetic import main

        out = tmp_path / "demo"
        assert main(["--scenario", "demo", "--out", str(out), "--frames", "3", "--size", "64x48",
                     "--set", "render.noise=1", "--quiet"]) == 0
        seq = read_dataset(out)
        assert seq.num_frames == 3 and seq.size == (64, 48) and 1 in seq.init
        assert seq.meta["scenario"] == "demo" and seq.meta["target"] == 1
        truth = seq.frame_truth(1)
        assert truth.flow is not None and truth.mask.dtype == np.uint16 and 1 in truth.states

    @pytest.mark.parametrize("argv, message", [
        (["--scenario", "nope", "--out", "x"], "valid names"),
        (["--scenario", "demo", "--out", "x", "--set", "render.nosie=0"], "did you mean 'render.noise'"),
        (["--scenario", "demo", "--out", "x", "--size", "64by48"], "WIDTHxHEIGHT"),
        (["--scenario", "demo"], "required"),
    ])
    def test_errors(self, argv, message, capsys, tmp_path):
        from torchtrack.cli.make_synthetic import main

        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        assert message in capsys.readouterr().err
