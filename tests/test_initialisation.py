"""Initialisation of docs/method.md section 12 on flow and disparity rendered from the person model."""
import math

import numpy as np
import pytest
import torch

from torchtrack.camera import Camera
from torchtrack.state import wrap_angle
from torchtrack.config import Config
from torchtrack.initialisation import (FirstFrame, body_scale, connected_to, first_frame, heading_solutions,
                                       initial_covariance, initialise, size_of_stature)
from torchtrack.person import render_person, scaled_model as _scaled, shoulder_width_curve

try:
    from tests.golden import initialisation as golden
    from tests.rounding import assert_rounding_close, batch_invariance, rounding_tol
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import initialisation as golden
    from rounding import assert_rounding_close, batch_invariance, rounding_tol

F64 = torch.float64
H, W = 120, 160
F, CX, CY, BASE, CAM_H = 150.0, 80.0, 60.0, 0.24, 1.2   # disparities as at 320x240 with b = 0.12 m
BACKGROUND_DISP = F * BASE / 6.0      # a wall 6 m away
# The scenes render the model alone (no legs) at heights of its own choosing: the model's size, unscaled
# (init.body_size, tested in TestBodySize on scenes of standing persons).
BASE_CFG = Config().replace(**{"init.body_size": False})


def scene(poses, dtype=torch.float32, moving=True, holes=0.0, seed=0, model=None, tilt=0.0):
    """Camera batch and first-frame maps of persons at ``poses`` [(r_y, t_x, t_y, t_z)], one per target."""
    B = len(poses)
    cam = Camera.create(f=[F] * B, cx=CX, cy=CY, baseline=BASE, height=CAM_H, tilt=tilt, dtype=dtype)
    q = torch.tensor([[[0.0, ry, 0.0, tx, ty, tz]] for ry, tx, ty, tz in poses], dtype=dtype)
    hit = render_person(cam, q, Config().model if model is None else model, H, W)
    on = hit.hit[:, 0]
    disp = torch.where(on, F * BASE / hit.depth[:, 0], torch.full_like(hit.depth[:, 0], BACKGROUND_DISP))
    speed = 2.0 if moving else 0.0
    flow = torch.stack([on * speed, torch.zeros_like(disp)], -1).to(dtype)
    gen = torch.Generator().manual_seed(seed)
    flow_valid = torch.rand(B, H, W, generator=gen) >= holes
    disp_valid = torch.rand(B, H, W, generator=gen) >= holes
    return cam, flow, flow_valid, disp, disp_valid, q


def model_dict(cfg):
    m = cfg.model
    return dict(head_w=m.head_w, head_h=m.head_h, head_d=m.head_d, neck=m.neck, torso_w=m.torso_w,
                torso_h=m.torso_h, r=m.r, shoulder_dy=m.shoulder_dy)


def golden_params(cfg):
    ic, sc = cfg.init, cfg.shape
    return dict(init_flow=ic.init_flow, init_disp=ic.init_disp, min_pixels=ic.min_pixels,
                depth_estimate=ic.depth_estimate, n_top=sc.n_top,
                gap=sc.gap, n_rows=sc.n_shoulder_rows, reach=cfg.matching.sad_window // 2 + 1)


def person_box(q, pad=8):
    """A rectangle around the rendered person (image pixels)."""
    cam, *_ = scene([(0.0, 0.0, 1.0, 3.0)])
    hit = render_person(cam, q[:1].float(), Config().model, H, W).hit[0, 0]
    v, u = hit.nonzero(as_tuple=True)
    return torch.tensor([[u.min() - pad, v.min() - pad, u.max() + pad, v.max() + pad]], dtype=torch.float32)


def static_first_frame(disp, box, cfg):
    """:func:`first_frame` and the golden's on a still frame of disparities ``disp (1, H, W)``, all valid,
    with the rectangle ``box``."""
    dv = torch.ones(1, H, W, dtype=torch.bool)
    flow = torch.zeros(1, H, W, 2, dtype=F64)
    fv = torch.ones(1, H, W, dtype=torch.bool)
    box = torch.tensor([box], dtype=F64)
    got = first_frame(Camera.create(f=F, cx=CX, cy=CY, baseline=BASE, height=CAM_H, dtype=F64),
                      flow, fv, disp, dv, cfg, cfg.model, box, torch.ones(1, dtype=torch.bool))
    want = golden.first_frame(flow[0].numpy(), fv[0].numpy(), disp[0].numpy(), dv[0].numpy(),
                              F, CX, CY, BASE, CAM_H, box[0].tolist(), model_dict(cfg), golden_params(cfg))
    return got, want


POSES = [(1.0, 0.0, 1.0, 3.0), (2.2, 0.4, 0.95, 2.6), (-0.9, -0.3, 1.05, 3.5)]


class TestFirstFrameGolden:
    @pytest.mark.parametrize("mode", ["mode", "median", "mean"])
    def test_matches_golden(self, mode):
        cfg = BASE_CFG.replace(**{"init.depth_estimate": mode})
        cam, flow, fv, disp, dv, q = scene(POSES[:2], dtype=F64, holes=0.03)
        given = torch.zeros(2, dtype=torch.bool)
        got = first_frame(cam, flow, fv, disp, dv, cfg, cfg.model, None, given)
        for b in range(2):
            want = golden.first_frame(flow[b].numpy(), fv[b].numpy(), disp[b].numpy(), dv[b].numpy(),
                                      F, CX, CY, BASE, CAM_H, None, model_dict(cfg), golden_params(cfg))
            assert bool(got.static[b]) == want["static"]
            assert np.array_equal(got.s_v[b].numpy(), want["s_v"])
            assert float(got.z_m[b]) == pytest.approx(want["z_m"], abs=1e-9)
            assert np.array_equal(got.s_0[b].numpy(), want["s_0"])
            assert bool(got.ok[b]) and want["ok"]
            assert float(got.width[b]) == pytest.approx(want["width"], abs=1e-9)
            np.testing.assert_allclose(got.p_b[b].numpy(), want["p_b"], atol=1e-9)
            np.testing.assert_allclose(got.q0[b, 0, 3:].numpy(), want["t"], atol=1e-9)

    def test_taller_head_matches_golden(self):
        # init.head_exponent's second pass: a per-target rise of the head's top is the golden's first frame
        # of a model whose head_h is that much taller (the vertex offsets, d_tc and the head band's height).
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:2], dtype=F64, holes=0.03)
        given = torch.zeros(2, dtype=torch.bool)
        rise = torch.tensor([0.05, -0.02], dtype=F64)
        got = first_frame(cam, flow, fv, disp, dv, cfg, cfg.model, None, given, head=rise)
        plain = first_frame(cam, flow, fv, disp, dv, cfg, cfg.model, None, given)
        for b in range(2):
            tall = {**model_dict(cfg), "head_h": cfg.model.head_h + float(rise[b])}
            want = golden.first_frame(flow[b].numpy(), fv[b].numpy(), disp[b].numpy(), dv[b].numpy(),
                                      F, CX, CY, BASE, CAM_H, None, tall, golden_params(cfg))
            assert bool(got.ok[b]) and want["ok"]
            assert float(got.width[b]) == pytest.approx(want["width"], abs=1e-9)
            np.testing.assert_allclose(got.p_b[b].numpy(), want["p_b"], atol=1e-9)
            np.testing.assert_allclose(got.q0[b, 0, 3:].numpy(), want["t"], atol=1e-9)
        # A taller head puts the body origin further below the same vertex, a shorter one less far.
        assert float(got.p_b[0, 1]) > float(plain.p_b[0, 1]) and float(got.p_b[1, 1]) < float(plain.p_b[1, 1])

    def test_static_rectangle_matches_golden(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:1], dtype=F64, moving=False)
        box = person_box(q).to(F64)
        got = first_frame(cam, flow, fv, disp, dv, cfg, cfg.model, box, torch.ones(1, dtype=torch.bool))
        want = golden.first_frame(flow[0].numpy(), fv[0].numpy(), disp[0].numpy(), dv[0].numpy(),
                                  F, CX, CY, BASE, CAM_H, box[0].tolist(), model_dict(cfg), golden_params(cfg))
        assert bool(got.static[0]) and want["static"]
        assert np.array_equal(got.s_0[0].numpy(), want["s_0"])
        assert float(got.width[0]) == pytest.approx(want["width"], abs=1e-9)
        np.testing.assert_allclose(got.q0[0, 0, 3:].numpy(), want["t"], atol=1e-9)


class TestHeadingSolutions:
    @pytest.mark.parametrize("width", [14.0, 18.5, 21.0, 30.0, 5.0])
    def test_matches_golden(self, width):
        cfg = BASE_CFG
        cam = Camera.create(f=F, cx=CX, cy=CY, baseline=BASE, height=CAM_H, tilt=0.0, dtype=F64)
        t = (0.3, 1.0, 3.0)
        q = torch.tensor([[[0.0, 0.0, 0.0, *t]]], dtype=F64)
        ry, valid = heading_solutions(cam, q, torch.tensor([[width]], dtype=F64), cfg.model)
        want = golden.heading_solutions(width, t, F, CAM_H, model_dict(cfg))
        got = ry[0, 0][valid[0, 0]].tolist()
        if want:
            assert got == pytest.approx(want, abs=1e-7)
        else:  # no crossing: the extrema nearest in width, a pair (front/back or the two sides)
            assert len(got) == 2
            assert abs(abs(wrap_angle(torch.tensor(got[0] - got[1], dtype=F64))) - math.pi) < 0.05

    def test_four_solutions_between_side_and_front_width(self):
        cfg = BASE_CFG
        cam = Camera.create(f=F, cx=CX, cy=CY, baseline=BASE, height=CAM_H, tilt=0.0)
        q = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.0, 3.0]]])
        ry, valid = heading_solutions(cam, q, torch.tensor([[18.0]]), cfg.model)
        assert int(valid.sum()) == 4


class TestInitialise:
    def test_recovers_translation_and_heading(self):
        cfg = BASE_CFG.replace(**{"init.extrema": False})
        cam, flow, fv, disp, dv, q = scene(POSES, holes=0.02)
        out = initialise(cam, flow, fv, disp, dv, cfg)
        K = cfg.candidates.max_candidates
        assert out.state.mean.shape == (3, K, 8) and out.state.cov.shape == (3, K, 8, 8)
        assert out.alive.shape == (3, K) and out.region.shape == (3, H, W) and out.ok.all()
        for b, (ry, tx, ty, tz) in enumerate(POSES):
            alive = out.alive[b]
            assert 1 <= int(alive.sum()) <= 4
            cand = out.state.mean[b][alive]
            err_ry = wrap_angle(cand[:, 0] - ry).abs()
            k = err_ry.argmin()
            assert math.degrees(float(err_ry[k])) < 8.0, (b, cand[:, 0])
            err_t = (cand[k, 1:4] - torch.tensor([tx, ty, tz])).norm()
            assert float(err_t) < 0.06, (b, cand[k, 1:4])
            assert cand[:, 4:].abs().max() == 0     # rates 0
        assert torch.equal(out.state.cov[0, 0], initial_covariance(cfg))

    def test_extrema_of_the_width_curve_are_extra_candidates(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES, holes=0.02)
        plain = initialise(cam, flow, fv, disp, dv, cfg.replace(**{"init.extrema": False}))
        out = initialise(cam, flow, fv, disp, dv, cfg)
        assert torch.equal(out.alive[:, :4], plain.alive[:, :4])
        torch.testing.assert_close(out.state.mean[:, :4][plain.alive[:, :4]],
                                   plain.state.mean[:, :4][plain.alive[:, :4]])
        gap = math.radians(cfg.init.extrema_gap)
        grid = torch.linspace(-math.pi, math.pi, 721)[:-1]
        for b in range(3):
            extra = out.alive[b, 4:]
            assert 1 <= int(extra.sum()) <= 4
            solutions = out.state.mean[b, :4][out.alive[b, :4], 0]
            for cand in out.state.mean[b, 4:][extra]:
                # Apart from every solution, and at a local extremum of W_s(r_y) at its own translation.
                ry, t = cand[0], cand[1:4]
                assert float(wrap_angle(solutions - ry).abs().min()) >= gap
                qq = torch.cat([torch.zeros(1), ry[None], torch.zeros(1), t]).reshape(1, 1, 6)
                w = shoulder_width_curve(cam.index(slice(b, b + 1)), qq, cfg.model,
                                         ry + torch.tensor([-0.05, 0.0, 0.05])).reshape(3)
                tol = 1e-3   # px: the side-view minimum of the stadium is flat to float32 rounding
                assert bool((w[1] >= w[[0, 2]] - tol).all() | (w[1] <= w[[0, 2]] + tol).all()), (b, w)

    def test_few_moving_pixels_in_a_rectangle_start_from_the_depth_layer(self):
        # Walking towards the camera: only the swinging legs move (more than 5 % of the rectangle).
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene([(math.pi, 0.0, 1.0, 3.0)], holes=0.02)
        box = person_box(q)
        rows = torch.arange(H)[:, None].expand(H, W)
        legs = rows > 0.5 * (box[0, 1] + box[0, 3]) + 10
        flow = flow * legs[None, ..., None]
        moving = (flow.norm(dim=-1) > cfg.init.init_flow) & fv
        box_area = (box[0, 2] - box[0, 0] + 1) * (box[0, 3] - box[0, 1] + 1)
        assert 0.05 < float(moving.sum()) / float(box_area) < 0.3
        out = initialise(cam, flow, fv, disp, dv, cfg, boxes=box)
        assert out.ok.all()
        m = first_frame(cam, flow, fv, disp, dv, cfg, cfg.model, box, torch.ones(1, dtype=torch.bool))
        on = render_person(cam, q, cfg.model, H, W).hit[0, 0]
        assert float((m.s_0[0] & on).sum()) > 0.9 * float((on & dv[0]).sum())   # the whole person
        cand = out.state.mean[0][out.alive[0]]
        k = wrap_angle(cand[:, 0] - math.pi).abs().argmin()
        assert math.degrees(float(wrap_angle(cand[k, 0] - math.pi).abs())) < 8.0
        assert float((cand[k, 1:4] - q[0, 0, 3:]).norm()) < 0.06

    def test_rectangle_layer_matches_golden(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:1], dtype=F64, holes=0.05)
        box = person_box(q, pad=12).to(F64)
        disp[0, :, int(box[0, 2]) - 4:] = disp[0, 40, 80]          # a wall strip at the person's depth, apart
        disp[0, :, int(box[0, 2]) - 8:int(box[0, 2]) - 4] = BACKGROUND_DISP
        got = first_frame(cam, flow, fv, disp, dv, cfg, cfg.model, box, torch.ones(1, dtype=torch.bool))
        want = golden.first_frame(flow[0].numpy(), fv[0].numpy(), disp[0].numpy(), dv[0].numpy(),
                                  F, CX, CY, BASE, CAM_H, box[0].tolist(), model_dict(cfg), golden_params(cfg))
        assert np.array_equal(got.s_v[0].numpy(), want["s_v"])
        assert float(got.z_m[0]) == pytest.approx(want["z_m"], abs=1e-9)
        assert np.array_equal(got.s_0[0].numpy(), want["s_0"])
        strip = torch.zeros(H, W, dtype=torch.bool)
        strip[:, int(box[0, 2]) - 4:int(box[0, 2]) + 1] = True
        assert not (got.s_0[0] & strip).any()                    # same depth, not connected: left out
        assert float(got.width[0]) == pytest.approx(want["width"], abs=1e-9)

    @pytest.mark.parametrize("gap, joined", [(3, True), (4, False)])
    def test_head_above_a_mixed_neck_stays_in_the_layer(self, gap, joined):
        # A torso block and a head block at the person's disparity, ``gap`` rows of background disparity
        # between them, as where the SAD windows mixed a thin neck with the wall behind it. With the
        # 7-pixel SAD window, gaps of up to 3 rows are bridged, wider ones part the layer.
        cfg = BASE_CFG
        assert cfg.matching.sad_window == 7
        person = F * BASE / 3.0
        disp = torch.full((1, H, W), BACKGROUND_DISP, dtype=F64)
        head_rows = slice(20, 32)
        torso_top = 32 + gap
        disp[0, head_rows, 74:86] = person
        disp[0, torso_top:110, 66:94] = person
        got, want = static_first_frame(disp, [60.0, 16.0, 100.0, 112.0], cfg)
        assert np.array_equal(got.s_0[0].numpy(), want["s_0"])
        assert bool(got.s_0[0, head_rows].any()) == joined
        assert bool(got.s_0[0, torso_top:110, 66:94].all())
        top = int(got.s_0[0].any(-1).to(torch.uint8).argmax())
        assert top == (20 if joined else torso_top)

    def test_stray_patch_of_the_layer_is_not_the_head(self):
        # Background at the person's depth touches the torso's shoulder and rises to the rectangle's top
        # corner, above the head: the vertex is measured near the layer's median column, on the head.
        cfg = BASE_CFG
        person = F * BASE / 3.0
        disp = torch.full((1, H, W), BACKGROUND_DISP, dtype=F64)
        disp[0, 24:36, 74:86] = person                   # head, a head width (8 px at 3 m) wide
        disp[0, 38:110, 66:94] = person                  # torso and legs
        disp[0, 12:40, 94:98] = person                   # the stray patch, joined at the shoulder
        got, want = static_first_frame(disp, [60.0, 12.0, 100.0, 112.0], cfg)
        assert bool(got.s_0[0, 12:24, 94:98].all())      # in the layer ...
        assert float(got.vertex[0, 1]) == pytest.approx(24.0, abs=1.0)   # ... but the vertex is the head's
        assert 74.0 <= float(got.vertex[0, 0]) <= 86.0
        assert float(got.width[0]) == pytest.approx(want["width"], abs=1e-9)
        assert float(got.p_b[0, 1]) == pytest.approx(want["p_b"][1], abs=1e-9)

    def test_connected_to_reach(self):
        m = torch.zeros(1, 1, 9, dtype=torch.bool)
        m[0, 0, [0, 3, 8]] = True                     # gaps of 2 and 4 pixels
        seed = torch.zeros_like(m)
        seed[0, 0, 0] = True
        assert connected_to(seed, m).nonzero()[:, -1].tolist() == [0]
        assert connected_to(seed, m, reach=3).nonzero()[:, -1].tolist() == [0, 3]
        assert connected_to(seed, m, reach=5).nonzero()[:, -1].tolist() == [0, 3, 8]
        with pytest.raises(ValueError, match="reach"):
            connected_to(seed, m, reach=0)

    def test_start_outside_the_rectangle_is_not_a_start(self):
        # A rectangle around a small flat patch: the model's body origin falls below the rectangle.
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:1])
        disp[:] = BACKGROUND_DISP
        disp[0, 40:60, 70:90] = F * BASE / 3.0
        flow[:] = 0.0
        box = torch.tensor([[70.0, 40.0, 89.0, 59.0]])
        out = initialise(cam, flow, fv, disp, dv, cfg, boxes=box)
        assert not out.ok.any() and not out.alive.any()

    def test_static_target_without_rectangle_is_an_error(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:2])
        flow[1] = 0.0
        with pytest.raises(ValueError, match="target 1 shows no motion in the first frame pair; "
                                             "give a rectangle in init.yaml"):
            initialise(cam, flow, fv, disp, dv, cfg)

    def test_static_target_with_rectangle(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:1], moving=False)
        box = person_box(q)
        out = initialise(cam, flow, fv, disp, dv, cfg, boxes=box)
        assert out.ok.all()
        cand = out.state.mean[0][out.alive[0]]
        err_ry = wrap_angle(cand[:, 0] - POSES[0][0]).abs()
        k = err_ry.argmin()
        assert math.degrees(float(err_ry[k])) < 8.0
        assert float((cand[k, 1:4] - q[0, 0, 3:]).norm()) < 0.06
        # A loose rectangle, mostly wall: Z_m comes from its central half, the person.
        loose = initialise(cam, flow, fv, disp, dv, cfg, boxes=person_box(q, pad=25))
        assert loose.ok.all() and torch.equal(loose.region, out.region)

    def test_some_targets_with_rectangles(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:2])
        flow[1] = 0.0                                        # target 1 static, with a rectangle
        box = torch.zeros(2, 4)
        box[1] = person_box(q[1:])[0]
        out = initialise(cam, flow, fv, disp, dv, cfg, boxes=box, has_box=torch.tensor([False, True]))
        assert out.ok.all()
        for b in range(2):
            cand = out.state.mean[b][out.alive[b]]
            k = wrap_angle(cand[:, 0] - POSES[b][0]).abs().argmin()
            assert float((cand[k, 1:4] - q[b, 0, 3:]).norm()) < 0.06

    @batch_invariance
    def test_batch_invariance(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES, holes=0.02, seed=2)
        together = initialise(cam, flow, fv, disp, dv, cfg)
        # The region and the candidates are exact when no decision sits on a tie. S_0 keeps
        # |d - Z_m| < init_disp, Z_m a mean of up to H W disparities (H W roundings of values up
        # to 16 px); a candidate exists where W_s(r_y) - W_s changes sign on the r_y grid, W_s(r_y)
        # 24 roundings deep (test_person) of up to W px: both sides stay clear of these bounds.
        ff = first_frame(cam, flow, fv, disp, dv, cfg, cfg.model, None, torch.zeros(3, dtype=torch.bool))
        gap = ((disp - ff.z_m[:, None, None]).abs() - cfg.init.init_disp).abs()[ff.s_v & dv]
        assert float(gap.min()) > 10 * rounding_tol(torch.float32, H * W, 16.0)
        step = 2 * math.pi / cfg.init.ry_samples
        grid = -math.pi + step * torch.arange(1, cfg.init.ry_samples + 1, dtype=torch.float32)
        g = shoulder_width_curve(cam, ff.q0, cfg.model, grid) - ff.width[:, None, None]
        width_tol = rounding_tol(torch.float32, 24, float(W))
        assert float(g.abs().min()) > 5 * width_tol
        # r_y comes from a bisection whose last steps decide signs of values within width_tol
        # of 0: it may move by width_tol / |dW_s/dr_y| at the crossings; positions: the surface
        # offset is a mean over 48 x 48 rays (2304 roundings of up to r = 0.11 m) and about 100
        # more roundings of the scene's 4 m. With r_y, the positions move by (r + torso_w / 2) per rad.
        cross = (g.sign() != g.roll(-1, -1).sign())
        slope = ((g.roll(-1, -1) - g).abs() / step)[cross].min()
        ry_tol = float(width_tol / slope)
        pos_tol = rounding_tol(torch.float32, 2304, cfg.model.r) + rounding_tol(torch.float32, 100, 4.0) \
            + 0.22 * ry_tol
        for b in range(3):
            alone = initialise(cam.index(slice(b, b + 1)), flow[b:b + 1], fv[b:b + 1], disp[b:b + 1],
                               dv[b:b + 1], cfg)
            assert torch.equal(alone.alive[0], together.alive[b])
            assert torch.equal(alone.region[0], together.region[b])
            got, want = alone.state.mean[0], together.state.mean[b]
            torch.testing.assert_close(got[..., 0], want[..., 0], rtol=0, atol=ry_tol + 2 * step / 2 ** 30)
            torch.testing.assert_close(got[..., 1:], want[..., 1:], rtol=0, atol=pos_tol)

    def test_no_region_is_not_ok(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:1])
        dv[:] = False                                        # no disparity anywhere
        out = initialise(cam, flow, fv, disp, dv, cfg)
        assert not out.ok.any() and not out.alive.any()
        assert torch.isfinite(out.state.mean).all()

    def test_bad_inputs(self):
        cfg = BASE_CFG
        cam, flow, fv, disp, dv, q = scene(POSES[:1])
        with pytest.raises(ValueError, match=r"flow must have shape \(B, H, W, 2\)"):
            initialise(cam, flow[..., 0], fv, disp, dv, cfg)
        with pytest.raises(ValueError, match="disp must have shape"):
            initialise(cam, flow, fv, disp[:, :-1], dv, cfg)
        with pytest.raises(ValueError, match="flow_valid must be bool"):
            initialise(cam, flow, fv.float(), disp, dv, cfg)
        with pytest.raises(ValueError, match=r"boxes must have shape \(1, 4\)"):
            initialise(cam, flow, fv, disp, dv, cfg, boxes=torch.zeros(4))
        with pytest.raises(ValueError, match="x1 >= x0"):
            initialise(cam, flow, fv, disp, dv, cfg, boxes=torch.tensor([[10.0, 0.0, 5.0, 9.0]]))
        bad = disp.clone()
        bad[0, 0, 0] = float("nan")
        with pytest.raises(ValueError, match="must be finite"):
            initialise(cam, flow, fv, bad, dv, cfg)
        with pytest.raises(ValueError, match="batch|shape"):
            initialise(Camera.cat([cam, cam]), flow, fv, disp, dv, cfg)


class TestBodySize:
    """init.body_size: a standing person ``s`` times the model's size (a child, a tall adult)."""

    @pytest.mark.parametrize("s,tilt", [(0.72, 0.0), (0.85, 0.25), (1.15, 0.0), (1.15, 0.08)])
    def test_scale_and_start_of_a_scaled_person(self, s, tilt):
        cfg = Config()
        m = cfg.model
        ry, tx, tz = 0.5, 0.1, 3.2
        ty = s * (m.stature - (m.torso_h / 2 + m.neck + m.head_h))    # head top at s * stature
        cam, flow, fv, disp, dv, _ = scene([(ry, tx, ty, tz)], model=_scaled(Config().model, s), tilt=tilt)
        out = initialise(cam, flow, fv, disp, dv, cfg)
        assert bool(out.ok[0])
        # The vertex is measured to a pixel (1 px at 3.2 m and f = 150: 2 cm of 1.7 m) at the depth of O_b.
        assert abs(float(out.scale[0]) - s) < 0.03 * s, float(out.scale[0])
        cand = out.state.mean[0][out.alive[0]]
        k = wrap_angle(cand[:, 0] - ry).abs().argmin()
        # W_s is measured to a pixel (about 3 % of it here): the model's own size starts 7-13 deg off
        # at these headings too.
        assert math.degrees(float(wrap_angle(cand[k, 0] - torch.tensor(ry)).abs())) < 15.0
        # The state is in the world shrunk by the scale; in metres it is the person's torso centre.
        t = cand[k, 1:4] * out.scale[0]
        assert float((t - torch.tensor([tx, ty, tz])).norm()) < 0.06, t

    def test_off_keeps_the_model_and_errs_for_a_child(self):
        # The metric fails where it should: with the adult model the child's start is far off.
        s, m = 0.72, Config().model
        ty = s * (m.stature - (m.torso_h / 2 + m.neck + m.head_h))
        cam, flow, fv, disp, dv, _ = scene([(0.5, 0.1, ty, 3.2)], model=_scaled(Config().model, s))
        out = initialise(cam, flow, fv, disp, dv, BASE_CFG)
        assert float(out.scale[0]) == 1.0
        cand = out.state.mean[0][out.alive[0]]
        assert float((cand[:, 1:4] - torch.tensor([0.1, ty, 3.2])).norm(dim=-1).min()) > 0.06

    def test_clamped_to_the_stature_range(self):
        cfg = Config().replace(**{"init.stature_max": 1.8})
        s, m = 1.3, cfg.model
        ty = s * (m.stature - (m.torso_h / 2 + m.neck + m.head_h))
        cam, flow, fv, disp, dv, _ = scene([(0.5, 0.0, ty, 3.6)], model=_scaled(Config().model, s))
        out = initialise(cam, flow, fv, disp, dv, cfg)
        assert float(out.scale[0]) == pytest.approx(1.8 / m.stature, rel=1e-5)

    def test_head_cut_by_the_image_top_keeps_the_model_size(self):
        s, m = 1.15, Config().model
        ty = s * (m.stature - (m.torso_h / 2 + m.neck + m.head_h))
        cam, flow, fv, disp, dv, _ = scene([(0.5, 0.1, ty, 3.2)], model=_scaled(Config().model, s), tilt=0.25)
        cut = render_person(cam, torch.tensor([[[0.0, 0.5, 0.0, 0.1, ty, 3.2]]]), _scaled(Config().model, s), H, W).hit
        assert bool(cut[0, 0, 0].any())   # the head reaches the top row
        out = initialise(cam, flow, fv, disp, dv, Config())
        assert float(out.scale[0]) == 1.0

    @pytest.mark.parametrize("exponent", [1.0, 0.5, 0.8])
    def test_body_scale_matches_golden(self, exponent):
        # Tilted and rolled-free cameras, vertices left and right of the body's line, one clamped; the
        # head scaling as the size (1) or less (init.head_exponent; the golden bisects for the size).
        cfg = Config().replace(**{"init.stature_max": 2.0, "init.head_exponent": exponent})
        heights, tilts = [1.2, 2.3, 0.9, 1.6], [0.0, 0.35, -0.1, 0.2]
        cam = Camera.create(f=[150.0, 300.0, 220.0, 500.0], cx=[80.0, 160.0, 110.0, 320.0],
                            cy=[60.0, 120.0, 90.0, 240.0], baseline=0.12, height=heights, tilt=tilts, dtype=F64)
        t0 = torch.tensor([[0.1, 1.0, 3.0], [-0.8, 0.9, 4.5], [0.5, 1.1, 2.2], [0.0, 1.3, 2.0]], dtype=F64)
        vertex = torch.tensor([[82.0, 30.0], [120.0, 70.0], [150.0, 30.0], [320.0, 5.0]], dtype=F64)
        q0 = torch.cat([torch.zeros(4, 3, dtype=F64), t0], -1)[:, None]
        m = FirstFrame(*(None,) * 7, q0, torch.ones(4, dtype=torch.bool), vertex)
        got = body_scale(cam, m, cfg.model, cfg)
        for b in range(4):
            want = golden.body_scale(float(cam.f[b]), float(cam.cx[b]), float(cam.cy[b]), cam.Q_cw[b].numpy(),
                                     vertex[b].tolist(), t0[b].tolist(), cfg.model.stature,
                                     cfg.init.stature_min, cfg.init.stature_max, cfg.model.head_h, exponent)
            assert float(got[b]) == pytest.approx(want, rel=1e-10), b
        # Only the last is above stature_max (its ray passes the body's line 2.09 m up): clamped.
        statures = size_of_stature(torch.tensor([2.0 - 1e-3, 2.0], dtype=F64), cfg.model, exponent)
        assert (got < statures[0]).tolist() == [True, True, True, False]
        assert float(got[3]) == pytest.approx(float(statures[1]), rel=1e-10)
        # A head that scales less than the body: a child is smaller, a tall person larger, than uniform.
        uniform = torch.tensor([1.2, 2.0], dtype=F64) / cfg.model.stature
        s = size_of_stature(torch.tensor([1.2, 2.0], dtype=F64), cfg.model, exponent)
        assert (s[0] <= uniform[0]) and (s[1] >= uniform[1])
        assert (exponent == 1.0) == bool(torch.allclose(s, uniform, rtol=1e-12))
