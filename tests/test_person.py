"""Person model of docs/method.md section 4.2 and (A.2)-(A.5): batched torch against the NumPy golden."""
import dataclasses
import doctest
import math

import numpy as np
import pytest
import torch
from torch.func import jacfwd, vmap

import torchtrack.person as person
from torchtrack.camera import Camera, pixel_rays, scale_world
from torchtrack.config import Config, ModelConfig
from torchtrack.person import (PART_HEAD, PART_LEFT, PART_NONE, PART_RIGHT, PART_TORSO, body_origin_image,
                               body_to_camera, cast_person, render_person, scaled_model, shoulder, shoulder_width,
                               shoulder_width_curve, vertex_image)

try:
    from tests.golden import person as golden
    from tests.rounding import assert_rounding_close, batch_invariance
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import person as golden
    from rounding import assert_rounding_close, batch_invariance

# torch's forward-mode decompositions script themselves on first use.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")

F64 = torch.float64
MODEL = Config().model
H, W = 30, 40
F, CX, CY = 50.0, 19.7, 14.6

# (camera height, tilt, q): frontal/back, rotated, side, off-centre, tilted, all three rotations.
CASES = [
    (1.2, 0.0, [0.0, 0.0, 0.0, 0.0, 1.1, 3.0]),
    (1.2, 0.0, [0.0, 0.7, 0.0, 0.0, 1.1, 3.0]),
    (1.2, 0.0, [0.0, math.pi / 2, 0.0, 0.0, 1.1, 3.0]),
    (1.2, 0.0, [0.0, 2.5, 0.0, 0.0, 1.1, 3.0]),
    (1.2, 0.0, [0.0, 0.3, 0.0, 0.6, 0.95, 2.6]),
    (1.5, 0.2, [0.0, 1.2, 0.0, -0.3, 1.05, 3.2]),
    (1.5, 0.2, [0.1, -0.4, -0.15, 0.2, 1.15, 2.9]),
]


def make_camera(heights, tilts, dtype=torch.float32, f=F, cx=CX, cy=CY):
    return Camera.create(f=f, cx=cx, cy=cy, baseline=0.12, height=heights, tilt=tilts, dtype=dtype)


def batch_of_cases(cases, dtype):
    cam = make_camera([c[0] for c in cases], [c[1] for c in cases], dtype)
    q = torch.tensor([[c[2]] for c in cases], dtype=dtype)      # (B, 1, 6)
    return cam, q


def golden_render(case):
    height, tilt, q = case
    return golden.render(F, CX, CY, golden.camera_to_world(height, tilt), np.array(q), MODEL, H, W)


@pytest.fixture(scope="module")
def golden_images():
    return [golden_render(c) for c in CASES]


def _near_a_tie(heights, tilts, q, eps_px=1e-3):
    """``(B, K, H, W)`` pixels where :func:`render_person`'s hit or part could flip under float32 rounding.

    float32 rounding moves a ray, relative to the model's edges and the torso/side seam,
    by about 1e-6 m at 3 m, 2e-5 px at f = 50: a pixel whose float64 hit or part changes when
    the rays move by ``eps_px`` (50 times that) in u or v is near a tie; elsewhere both are
    exact whatever the batch.
    """
    q64 = q.double()
    ref = None
    tie = torch.zeros(q.shape[:2] + (H, W), dtype=torch.bool)
    for du, dv in ((0.0, 0.0), (eps_px, 0.0), (-eps_px, 0.0), (0.0, eps_px), (0.0, -eps_px)):
        cam = make_camera(heights, tilts, F64, cx=CX + du, cy=CY + dv)
        out = render_person(cam, q64, MODEL, H, W)
        if ref is None:
            ref = out
        else:
            tie |= (out.hit != ref.hit) | (out.part != ref.part)
    return tie


class TestCastPerson:
    @pytest.mark.parametrize("s", [0.7, 1.2])
    def test_a_scaled_person_is_the_model_in_a_shrunk_world(self, s):
        # The premise of init.body_size: the model s times its size seen by a camera, and the model
        # itself seen by scale_world(cam, s) at t / s, make the same image; depths scale by s.
        cam, q = batch_of_cases(CASES[:6], F64)
        big = scaled_model(MODEL, s)
        assert big.torso_h == pytest.approx(s * MODEL.torso_h) and big.head_d == pytest.approx(s * MODEL.head_d)
        q_scaled = q.clone()
        q_scaled[..., 3:6] = q[..., 3:6] * s
        seen = render_person(cam, q_scaled, big, H, W)
        shrunk = render_person(scale_world(cam, torch.full((6,), s, dtype=F64)), q, MODEL, H, W)
        assert bool(seen.hit.any())
        assert torch.equal(seen.hit, shrunk.hit) and torch.equal(seen.part, shrunk.part)
        torch.testing.assert_close(seen.depth[seen.hit], s * shrunk.depth[seen.hit], rtol=1e-12, atol=0)

    def test_smoke_and_cardinality(self):
        cam = make_camera([1.2, 1.3], [0.0, 0.1])
        q = torch.zeros(2, 3, 6)
        q[..., 4], q[..., 5] = 1.1, 3.0
        out = render_person(cam, q, MODEL, H, W)
        assert out.hit.shape == out.depth.shape == out.part.shape == (2, 3, H, W)
        assert out.point_b.shape == out.point_c.shape == (2, 3, H, W, 3)
        assert out.hit.dtype == torch.bool and out.part.dtype == torch.int64
        rays = torch.randn(2, 5, 7, 3).abs() * 0.1 + torch.tensor([0.0, 0.0, 1.0])
        assert cast_person(cam, q, rays, MODEL).point_b.shape == (2, 3, 5, 7, 3)
        assert cast_person(cam, q, rays.reshape(2, 35, 3), MODEL).depth.shape == (2, 3, 35)

    @pytest.mark.parametrize("i", range(len(CASES)))
    def test_equals_golden_float64(self, i, golden_images):
        cam, q = batch_of_cases([CASES[i]], F64)
        out = render_person(cam, q, MODEL, H, W)
        hit, depth, point_c, point_b, part = golden_images[i]
        assert hit.sum() > 20
        np.testing.assert_array_equal(out.hit[0, 0].numpy(), hit)
        np.testing.assert_array_equal(out.part[0, 0].numpy(), part)
        np.testing.assert_allclose(out.depth[0, 0].numpy(), depth, rtol=0, atol=1e-9)
        np.testing.assert_allclose(out.point_c[0, 0].numpy(), point_c, rtol=0, atol=1e-9)
        np.testing.assert_allclose(out.point_b[0, 0].numpy(), point_b, rtol=0, atol=1e-9)

    def test_equals_golden_float32_batched(self, golden_images):
        cam, q = batch_of_cases(CASES, torch.float32)
        out = render_person(cam, q, MODEL, H, W)
        for i, (hit, depth, _, point_b, part) in enumerate(golden_images):
            got_hit = out.hit[i, 0].numpy()
            assert (got_hit != hit).sum() <= 2, f"case {i}: {(got_hit != hit).sum()} mask differences"
            both = got_hit & hit
            assert (out.part[i, 0].numpy()[both] != part[both]).sum() <= 2
            np.testing.assert_allclose(out.depth[i, 0].numpy()[both], depth[both], rtol=0, atol=5e-6)
            np.testing.assert_allclose(out.point_b[i, 0].numpy()[both], point_b[both], rtol=0, atol=5e-6)

    def test_parts_sides(self):
        # r_y = 0 shows the back (X_b = world X = image right): the left cylinder is on the image left;
        # r_y = pi shows the chest and mirrors it.
        cam = make_camera([1.2, 1.2], [0.0, 0.0], F64)
        q = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.1, 3.0]], [[0.0, math.pi, 0.0, 0.0, 1.1, 3.0]]], dtype=F64)
        out = render_person(cam, q, MODEL, H, W)
        u = torch.arange(W, dtype=F64).expand(H, W)
        for b, sign in ((0, 1.0), (1, -1.0)):
            part = out.part[b, 0]
            assert {PART_HEAD, PART_TORSO, PART_LEFT, PART_RIGHT} <= set(part.unique().tolist())
            assert sign * (u[part == PART_RIGHT].mean() - u[part == PART_LEFT].mean()) > 0
            assert (out.depth[b, 0][part == PART_TORSO] - 3.0 + MODEL.r).abs().max() < 1e-9  # flat face
        # The vertex row is where the head starts.
        rows = out.hit[0, 0].any(-1).nonzero()[:, 0]
        v_top = vertex_image(cam, q, MODEL).uv[0, 0, 1]
        assert abs(float(rows.min()) - float(v_top)) <= 1.0

    def test_missed_rays_lie_on_the_fallback_plane(self):
        cam, q = batch_of_cases(CASES, F64)
        out = render_person(cam, q, MODEL, H, W)
        assert torch.isfinite(out.depth).all() and torch.isfinite(out.point_b).all()
        assert (out.part[~out.hit] == PART_NONE).all() and (out.part[out.hit] >= 0).all()
        # In the world, a missed point minus O_b is orthogonal to the horizontal direction to the camera.
        p_w = (cam.Q_cw[:, None, None, None, :3, :3] @ out.point_c.unsqueeze(-1)).squeeze(-1) \
            + cam.Q_cw[:, None, None, None, :3, 3]
        o_w = q[:, :, None, None, 3:6]
        n = (cam.Q_cw[:, None, None, None, :3, 3] - o_w) * torch.tensor([1.0, 0.0, 1.0], dtype=F64)
        resid = ((p_w - o_w) * n).sum(-1)
        assert resid[~out.hit].abs().max() < 1e-9

    @batch_invariance
    def test_batch_invariance(self):
        heights, tilts = [1.2, 1.5, 1.3], [0.0, 0.2, 0.05]
        cam = make_camera(heights, tilts)
        gen = torch.Generator().manual_seed(0)
        q = torch.zeros(3, 4, 6)
        q[..., 1] = torch.rand(3, 4, generator=gen) * 6.0 - 3.0
        q[..., 3] = torch.rand(3, 4, generator=gen) * 0.6 - 0.3
        q[..., 4] = 1.0 + 0.2 * torch.rand(3, 4, generator=gen)
        q[..., 5] = 2.5 + torch.rand(3, 4, generator=gen)
        out = render_person(cam, q, MODEL, H, W)
        tie = _near_a_tie(heights, tilts, q)
        # The ties are rare (a ray within 1e-3 px of an edge or of the torso/side seam): the
        # comparison below covers nearly every pixel.
        assert int(tie.sum()) <= 0.002 * tie.numel(), int(tie.sum())
        for b in range(3):
            for k in range(4):
                one = render_person(cam.index(slice(b, b + 1)), q[b:b + 1, k:k + 1], MODEL, H, W)
                away = ~tie[b, k]
                # hit and part are exact away from a tie. Depths and points: the pose matrix
                # (sin/cos, 3-term products), Q_wc Q_bw (4-term sums), its inverse, the ray in
                # the body frame (the batched einsum, 3 terms), the slabs / cylinder (about 6
                # operations), the nearest hit and s * ray: about 24 dependent roundings of
                # values up to the 4 m of the scene (the einsum gave 1 ulp, 4.8e-7, on an
                # AVX2-only CPU).
                for name, got, ref in zip(out._fields, out, one):
                    assert_rounding_close(got[b, k], ref[0, 0], depth=24, scale=4.0, where=away,
                                          msg=f"{name} of ({b}, {k})")

    def test_jacobian_of_depth_matches_finite_differences(self):
        # A pixel well inside a face, in float64: jacfwd through the ray casting vs the golden's
        # central differences.
        height, tilt, qv = CASES[5]
        f, cx, cy, h, w = 150.0, 60.2, 44.7, 90, 120
        cam = make_camera([height], [tilt], F64, f=f, cx=cx, cy=cy)
        q = torch.tensor([[qv]], dtype=F64)
        part = render_person(cam, q, MODEL, h, w).part[0, 0]
        inner = [(v, u) for v in range(3, h - 3, 3) for u in range(3, w - 3, 3)
                 if part[v, u] >= 0 and (part[v - 3:v + 4, u - 3:u + 4] == part[v, u]).all()]
        assert len(inner) > 10
        checked = set()
        for v, u in inner[:: max(1, len(inner) // 8)]:
            ray = pixel_rays(cam, h, w)[:, v:v + 1, u]                     # (1, 1, 3)
            J = jacfwd(lambda qq: cast_person(cam, qq, ray, MODEL).depth)(q)[0, 0, 0, 0, 0]
            Q_cw = golden.camera_to_world(height, tilt)
            d_c = np.array([(u - cx) / f, (v - cy) / f, 1.0])
            eps, fd = 1e-6, np.zeros(6)
            for j in range(6):
                dq = np.eye(6)[j] * eps
                fd[j] = (golden.cast_ray(Q_cw, np.array(qv) + dq, d_c, MODEL)[1]
                         - golden.cast_ray(Q_cw, np.array(qv) - dq, d_c, MODEL)[1]) / (2 * eps)
            np.testing.assert_allclose(J.numpy(), fd, rtol=1e-5, atol=1e-7)
            checked.add(int(part[v, u]))
        assert len(checked) >= 2

    def test_vmap_jacfwd_over_hypotheses(self):
        # The pattern of the predicted observations: vmap over (B, K) of the Jacobian of one state.
        cam = make_camera([1.2, 1.5], [0.0, 0.2], F64)
        q = torch.tensor([CASES[1][2], CASES[5][2], CASES[4][2]], dtype=F64).expand(2, 3, 6)
        rays = pixel_rays(cam, H, W).reshape(2, -1, 3)

        def depth_one(q1, f, cx, cy, b, Q, r):
            return cast_person(Camera(f[None], cx[None], cy[None], b[None], Q[None]), q1[None, None],
                               r[None], MODEL).depth[0, 0]

        per_k = vmap(jacfwd(depth_one), in_dims=(0,) + (None,) * 6)
        J = vmap(per_k)(q, *cam, rays)                                        # (B, K, P, 6)
        assert J.shape == (2, 3, H * W, 6)
        b, k = 1, 2
        Jref = jacfwd(lambda qq: cast_person(cam.index(slice(b, b + 1)), qq, rays[b:b + 1], MODEL).depth)(
            q[b:b + 1, k:k + 1])[0, 0, :, 0, 0]
        torch.testing.assert_close(J[b, k], Jref)

    def test_exceptions(self):
        cam = make_camera([1.2], [0.0])
        rays = pixel_rays(cam, 4, 5)
        q = torch.tensor([[[0.0, 0.0, 0.0, 0.0, 1.1, 3.0]]])
        with pytest.raises(ValueError, match=r"\(B, K, 6\)"):
            cast_person(cam, q[0], rays, MODEL)
        with pytest.raises(ValueError, match="finite"):
            cast_person(cam, q * float("nan"), rays, MODEL)
        with pytest.raises(ValueError, match="batch size"):
            cast_person(cam, q.expand(2, 1, 6), rays, MODEL)
        with pytest.raises(ValueError, match="rays"):
            cast_person(cam, q, rays[..., :2], MODEL)
        with pytest.raises(TypeError, match="ModelConfig"):
            cast_person(cam, q, rays, Config())
        with pytest.raises(ValueError, match="positive"):
            render_person(cam, q, MODEL, 0, 5)
        with pytest.raises(ValueError, match="ry_grid"):
            shoulder_width_curve(cam, q, MODEL, torch.zeros(2, 3, 4))
        with pytest.raises(ValueError, match="finite"):
            shoulder(cam, q * float("inf"), MODEL)

    def test_device_follows_inputs(self):
        dev = "cuda" if torch.cuda.is_available() else "cpu"
        cam = make_camera([1.2], [0.0]).to(dev)
        q = torch.tensor([[[0.0, 0.5, 0.0, 0.0, 1.1, 3.0]]], device=dev)
        out = render_person(cam, q, MODEL, H, W)
        assert all(t.device.type == dev for t in out)
        assert shoulder(cam, q, MODEL).width.device.type == dev


class TestShoulder:
    @pytest.mark.parametrize("dtype,tol", [(F64, 1e-9), (torch.float32, 2e-3)])
    def test_equals_golden(self, dtype, tol):
        cam, q = batch_of_cases(CASES, dtype)
        s = shoulder(cam, q, MODEL)
        p_B, z_B = body_origin_image(cam, q)
        vx = vertex_image(cam, q, MODEL)
        for i, (height, tilt, qv) in enumerate(CASES):
            Q_cw = golden.camera_to_world(height, tilt)
            ref = golden.shoulder(F, CX, CY, Q_cw, np.array(qv), MODEL)
            got = [float(t[i, 0]) for t in s]
            np.testing.assert_allclose(got, ref, rtol=0, atol=tol)
            xb, yb, zb = golden.body_origin_image(F, CX, CY, Q_cw, np.array(qv))
            np.testing.assert_allclose([*p_B[i, 0].tolist(), float(z_B[i, 0])], [xb, yb, zb], rtol=0, atol=tol)
            ut, vt, zt, dtc = golden.vertex_image(F, CX, CY, Q_cw, np.array(qv), MODEL)
            np.testing.assert_allclose([*vx.uv[i, 0].tolist(), float(vx.depth[i, 0]), float(vx.d_tc[i, 0])],
                                       [ut, vt, zt, dtc], rtol=0, atol=tol)

    def test_vertex_of_a_taller_head_equals_golden(self):
        # init.head_exponent: a per-target rise of the head's top is the golden vertex of a model whose
        # head_h is that much taller (its bottom on the same neck); two targets, two rises, one negative.
        cases = [CASES[1], CASES[5]]   # the second camera tilted
        cam, q = batch_of_cases(cases, F64)
        rise = torch.tensor([0.06, -0.03], dtype=F64)
        vx = vertex_image(cam, q, MODEL, rise)
        plain = vertex_image(cam, q, MODEL)
        for i, (height, tilt, qv) in enumerate(cases):
            tall = dataclasses.replace(MODEL, head_h=MODEL.head_h + float(rise[i]))
            ut, vt, zt, dtc = golden.vertex_image(F, CX, CY, golden.camera_to_world(height, tilt), np.array(qv), tall)
            np.testing.assert_allclose([*vx.uv[i, 0].tolist(), float(vx.depth[i, 0]), float(vx.d_tc[i, 0])],
                                       [ut, vt, zt, dtc], rtol=0, atol=1e-9)
        # A higher head top is a higher image row (smaller v) and a longer d_tc; a lower one the reverse.
        assert float(vx.d_tc[0, 0]) > float(plain.d_tc[0, 0]) and float(vx.d_tc[1, 0]) < float(plain.d_tc[1, 0])

    @batch_invariance
    def test_vertex_of_a_taller_head_does_not_depend_on_the_batch(self):
        # The rise is added elementwise, so a target's vertex is the same bits alone and among others
        # (the tracker's rows must not depend on batch-mates, docs/batch_track.md).
        cam, q = batch_of_cases(CASES[:5], torch.float32)
        rise = torch.tensor([0.06, -0.03, 0.0, 0.02, 0.05])
        together = vertex_image(cam, q, MODEL, rise)
        for i in range(5):
            alone = vertex_image(cam.index(slice(i, i + 1)), q[i:i + 1], MODEL, rise[i:i + 1])
            for a, b in zip(alone, together):
                assert torch.equal(a[0], b[i]), i

    @pytest.mark.parametrize("ry", [0.0, math.pi])
    @pytest.mark.parametrize("z", [3.0, 5.0, 8.0])
    def test_small_angle_agrees_frontal(self, ry, z):
        # Centred frontal view with torso_w/2 = r: the exact right edge is
        # f tan(2 atan(r/Z)) = f (2r/Z) / (1 - r^2/Z^2) > f 2r/Z, the small-angle edge.
        cam = make_camera([1.2], [0.0], F64, f=300.0, cx=160.0, cy=120.0)
        q = torch.tensor([[[0.0, ry, 0.0, 0.0, 1.1, z]]], dtype=F64)
        s = shoulder(cam, q, MODEL)
        exact, small = float(s.width), float(s.width_small_angle)
        assert small <= exact <= small * 1.01
        a, r, f = MODEL.torso_w / 2, MODEL.r, 300.0
        assert abs(small - 2 * f * (a + r) / z) < 1e-9
        if a == r:
            assert abs(exact - 2 * f * math.tan(2 * math.atan(r / z))) < 1e-9

    @pytest.mark.parametrize("z", [2.0, 3.0, 6.0])
    def test_small_angle_underestimates_side_view(self, z):
        # Side view: both circles on the optical axis at Z -+ a. The silhouette is the near
        # circle's, 2 f r / sqrt((Z - a)^2 - r^2); the small-angle form adds the far circle's
        # radius instead: f r (1/(Z-a) + 1/(Z+a)). Relative shortfall ~ a / (Z + a).
        cam = make_camera([1.2], [0.0], F64, f=300.0, cx=160.0, cy=120.0)
        q = torch.tensor([[[0.0, math.pi / 2, 0.0, 0.0, 1.1, z]]], dtype=F64)
        s = shoulder(cam, q, MODEL)
        a, r, f = MODEL.torso_w / 2, MODEL.r, 300.0
        exact_ref = 2 * f * r / math.sqrt((z - a) ** 2 - r ** 2)
        small_ref = f * r * (1 / (z - a) + 1 / (z + a))
        assert abs(float(s.width) - exact_ref) < 1e-9
        assert abs(float(s.width_small_angle) - small_ref) < 1e-9
        shortfall = 1 - small_ref / exact_ref
        assert shortfall > 0
        assert abs(shortfall - a / (z + a)) < 0.1 * a / (z + a)
        assert abs(float(s.centre) - 160.0) < 1e-9

    @pytest.mark.parametrize("tx,z", [(0.0, 3.0), (0.4, 2.5), (-0.3, 5.0)])
    def test_curve_extrema(self, tx, z):
        # Maxima near the frontal and back views, minima near the side views (docs/method.md section 11).
        cam = make_camera([1.2], [0.0], F64, f=300.0, cx=160.0, cy=120.0)
        q = torch.tensor([[[0.0, 0.0, 0.0, tx, 1.1, z]]], dtype=F64)
        grid = torch.linspace(-math.pi, math.pi, 721, dtype=F64)[:-1]
        for small_angle in (False, True):
            w = shoulder_width_curve(cam, q, MODEL, grid, small_angle=small_angle)[0, 0]
            ry = grid.numpy()

            def ang(x, c):
                return abs((x - c + math.pi) % (2 * math.pi) - math.pi)

            front_back = [ry[np.argmax(np.where([ang(x, c) < 1.0 for x in ry], w.numpy(), -np.inf))]
                          for c in (0.0, math.pi)]
            sides = [ry[np.argmin(np.where([ang(x, c) < 1.0 for x in ry], w.numpy(), np.inf))]
                     for c in (-math.pi / 2, math.pi / 2)]
            atan_off = math.atan2(abs(tx), z)   # off-centre: the extrema turn by the viewing angle
            assert all(ang(x, c) <= atan_off + math.radians(1.5) for x, c in zip(front_back, (0.0, math.pi)))
            assert all(ang(x, c) <= atan_off + math.radians(4.0)
                       for x, c in zip(sides, (-math.pi / 2, math.pi / 2)))
            assert float(w.max()) > 1.5 * float(w.min())
        # Shapes: (G,) grid broadcast, or one grid per (B, K).
        assert shoulder_width_curve(cam, q.expand(1, 3, 6), MODEL, grid).shape == (1, 3, 720)
        assert shoulder_width_curve(cam, q, MODEL, grid[None, None, :5]).shape == (1, 1, 5)

    def test_curve_equals_shoulder(self):
        cam, q = batch_of_cases(CASES, F64)
        grid = torch.tensor([0.0, 0.7, 2.5], dtype=F64)
        w = shoulder_width_curve(cam, q, MODEL, grid)
        for g, ry in enumerate(grid.tolist()):
            qq = q.clone()
            qq[..., 1] = ry
            torch.testing.assert_close(w[..., g], shoulder_width(cam, qq, MODEL), rtol=0, atol=1e-9)

    def test_jacobians_match_finite_differences(self):
        height, tilt, qv = CASES[4]
        cam = make_camera([height], [tilt], F64)
        q = torch.tensor([[qv]], dtype=F64)

        def features(qq):
            s = shoulder(cam, qq, MODEL)
            p_B, _ = body_origin_image(cam, qq)
            return torch.stack([s.width, s.width_small_angle, p_B[..., 0], p_B[..., 1],
                                vertex_image(cam, qq, MODEL).d_tc], -1)

        J = jacfwd(features)(q)[0, 0, :, 0, 0]                                # (5, 6)
        eps = 1e-6
        fd = torch.stack([(features(q + eps * e) - features(q - eps * e))[0, 0] / (2 * eps)
                          for e in torch.eye(6, dtype=F64)], -1)
        torch.testing.assert_close(J, fd, rtol=1e-6, atol=1e-6)

    @batch_invariance
    def test_batch_invariance(self):
        cam, q = batch_of_cases(CASES, torch.float32)
        q = q.expand(len(CASES), 3, 6).clone()
        q[:, 1, 1] += 0.5
        q[:, 2, 5] += 1.0
        s = shoulder(cam, q, MODEL)
        for b in range(len(CASES)):
            for k in range(3):
                one = shoulder(cam.index(slice(b, b + 1)), q[b:b + 1, k:k + 1], MODEL)
                # Pixels: the axis points in the camera frame (pose matrix and Eq. (1), about 12
                # roundings), the tangents f tan(atan2(X, Z) +- asin(r / sqrt(X^2 + Z^2))) (about 8
                # more, each function within an ulp) and + c: 24 roundings of values up to the
                # image's 40 px.
                for name, got, ref in zip(s._fields, s, one):
                    assert_rounding_close(got[b, k], ref[0, 0], depth=24, scale=float(W), msg=name)


def test_body_to_camera_is_eq_1():
    cam, q = batch_of_cases(CASES, F64)
    Q = body_to_camera(cam, q)
    for i, (height, tilt, qv) in enumerate(CASES):
        ref = np.linalg.inv(golden.camera_to_world(height, tilt)) @ golden.pose_matrix(np.array(qv))
        np.testing.assert_allclose(Q[i, 0].numpy(), ref, atol=1e-12)


def test_doctests():
    result = doctest.testmod(person, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 10 and result.failed == 0
