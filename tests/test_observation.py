"""Predicted observations of docs/method.md section 7 ((A.1)-(A.5)): batched torch against the NumPy golden."""
import doctest
import math

import numpy as np
import pytest
import torch

import torchtrack.observation as observation
from torchtrack.camera import Camera
from torchtrack.config import Config
from torchtrack.observation import observe_facing, predict_pixels, predict_shape, ry_width_curve
from torchtrack.person import body_origin_image, render_person, shoulder_width_curve
from torchtrack.rigid import pose_matrix
from torchtrack.state import to_full
from torchtrack.window import Window

try:
    from tests.golden import observation as golden
    from tests.golden import person as golden_person
    from tests.rounding import assert_rounding_close, batch_invariance
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import observation as golden
    from golden import person as golden_person
    from rounding import assert_rounding_close, batch_invariance

# torch's forward-mode decompositions script themselves on first use.
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")

F64 = torch.float64
CFG = Config()
CFG6 = CFG.replace(**{"state.free": ("rx", "ry", "rz", "tx", "ty", "tz")})
F, CX, CY, BASE = 60.0, 19.7, 14.6, 0.12
HC, WC = 14, 18

# (camera height, tilt, free state [ry, tx, ty, tz, rates]): rotating with an r_y rate,
# translating in x, approaching in z, a tilted camera with everything moving.
CASES = [
    (1.2, 0.0, [0.4, 0.0, 1.1, 3.0, 0.08, 0.0, 0.0, 0.0]),
    (1.2, 0.0, [0.0, 0.2, 1.1, 3.0, 0.0, 0.05, 0.0, 0.0]),
    (1.2, 0.0, [2.5, -0.1, 1.1, 2.8, 0.0, 0.0, 0.0, -0.06]),
    (1.5, 0.2, [1.2, -0.3, 1.05, 3.2, -0.05, 0.02, 0.01, 0.03]),
]
# All six pose components free (n = 12), with r_x and r_z.
CASE6 = (1.5, 0.2, [0.1, -0.4, -0.15, 0.2, 1.15, 2.9, 0.02, 0.06, -0.03, 0.01, -0.02, 0.04])


def make_camera(heights, tilts, dtype=torch.float32, f=F, cx=CX, cy=CY):
    return Camera.create(f=f, cx=cx, cy=cy, baseline=BASE, height=heights, tilt=tilts, dtype=dtype)


def make_window(x0, y0, hc=HC, wc=WC, dtype=torch.float32):
    """Windows ``(B, K)`` at top-left pixels ``x0, y0`` (long tensors)."""
    u = x0[..., None, None] + torch.arange(wc).view(1, 1, 1, wc)
    v = y0[..., None, None] + torch.arange(hc).view(1, 1, hc, 1)
    uv = torch.stack(torch.broadcast_tensors(u, v), -1).to(dtype)
    return Window(x0, y0, uv, torch.ones(uv.shape[:-1], dtype=torch.bool))


def centred_window(cam, mean, cfg, dy=-4, hc=HC, wc=WC):
    """A window around each hypothesis' projected ``O_b`` (a little above it: torso top, head, sides)."""
    q = to_full(mean, cfg.state.free)[..., :6]
    p_B, _ = body_origin_image(cam, q)
    x0 = (p_B[..., 0] - wc / 2).round().long()
    y0 = (p_B[..., 1] + dy - hc / 2).round().long()
    return make_window(x0, y0, hc, wc, mean.dtype)


def batch_of(cases, dtype, k_offsets=(0.0,), f=F, cx=CX, cy=CY):
    """Cameras ``(B,)`` and means ``(B, K, n)``; hypothesis ``k`` shifts ``r_y`` and ``t_x``."""
    cam = make_camera([c[0] for c in cases], [c[1] for c in cases], dtype, f, cx, cy)
    mean = torch.tensor([[c[2] for _ in k_offsets] for c in cases], dtype=dtype)
    off = torch.tensor(k_offsets, dtype=dtype)
    mean[..., 0] += off * 3.0
    mean[..., 1] += off
    return cam, mean


def golden_window(case, window_uv, free, jacobian=True):
    height, tilt, x = case
    pixels = [tuple(p) for p in window_uv.reshape(-1, 2).tolist()]
    return golden.predict_pixels(F, CX, CY, BASE, golden_person.camera_to_world(height, tilt), np.array(x),
                                 free, pixels, CFG.model, jacobian=jacobian)


def interior(mask_id, shape):
    """Pixels whose 3 x 3 neighbourhood carries the same label (well inside a face or off the model)."""
    lab = mask_id.reshape(shape)
    keep = np.zeros(shape, dtype=bool)
    keep[1:-1, 1:-1] = True
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            keep[1:-1, 1:-1] &= lab[1 + dv:shape[0] - 1 + dv, 1 + du:shape[1] - 1 + du] == lab[1:-1, 1:-1]
    return keep.reshape(-1)


def face_labels(cam, mean, win, cfg):
    """Per pixel: the part hit and, for the box faces, which face (so edges between faces are excluded)."""
    pred = predict_pixels(cam, mean, win, cfg)
    B, K = mean.shape[:2]
    cam_n = observation._repeat_camera(cam, K)
    rays = observation._pixel_rays(cam_n, win.uv.reshape(B * K, -1, 2))
    q = to_full(mean.reshape(B * K, -1), cfg.state.free)[:, None, :6]
    from torchtrack.person import cast_person
    cast = cast_person(cam_n, q, rays, cfg.model)
    normal = observation._surface_normal_b(cast.point_b[:, 0], cast.part[:, 0], cfg.model)
    code = (cast.part[:, 0] + 1) * 100 + ((normal.round() + 1) * torch.tensor([1, 3, 9])).sum(-1).long()
    return pred, code.reshape(B, K, -1).numpy()


@pytest.fixture(scope="module")
def golden_cases():
    """The golden's h (no Jacobian) for CASES, hypothesis 0, centred windows."""
    cam, mean = batch_of(CASES, F64)
    win = centred_window(cam, mean, CFG)
    return win, [golden_window(c, win.uv[i, 0], CFG.state.free, jacobian=False) for i, c in enumerate(CASES)]


class TestPredictPixels:
    def test_smoke_and_cardinality(self):
        cam, mean = batch_of(CASES[:2], torch.float32, k_offsets=(0.0, 0.05, -0.05))
        win = centred_window(cam, mean, CFG)
        out = predict_pixels(cam, mean, win, CFG)
        assert out.h.shape == (2, 3, HC, WC, 3)
        assert out.jac.shape == (2, 3, HC, WC, 3, 8)
        assert out.on_model.shape == out.depth.shape == (2, 3, HC, WC)
        assert out.on_model.dtype == torch.bool and out.h.dtype == torch.float32
        assert out.on_model.any() and (~out.on_model).any()
        assert all(torch.isfinite(t).all() for t in (out.h, out.jac, out.depth))

    @pytest.mark.parametrize("i", range(len(CASES)))
    def test_h_equals_golden_float64(self, i, golden_cases):
        win, ref = golden_cases
        cam, mean = batch_of([CASES[i]], F64)
        out = predict_pixels(cam, mean, make_window(win.x0[i:i + 1], win.y0[i:i + 1], dtype=F64), CFG)
        h, _, hit, depth = ref[i]
        assert 10 < hit.sum() < hit.size - 10            # on the model and off it (the plane fallback)
        np.testing.assert_array_equal(out.on_model.reshape(-1).numpy(), hit)
        np.testing.assert_allclose(out.depth.reshape(-1).numpy(), depth, rtol=0, atol=1e-10)
        np.testing.assert_allclose(out.h.reshape(-1, 3).numpy(), h, rtol=1e-10, atol=1e-10)

    def test_h_equals_golden_float32(self, golden_cases):
        win, ref = golden_cases
        cam, mean = batch_of(CASES, torch.float32)
        out = predict_pixels(cam, mean, make_window(win.x0, win.y0), CFG)
        for i in range(len(CASES)):
            h, _, hit, depth = ref[i]
            same = out.on_model[i, 0].reshape(-1).numpy() == hit
            assert same.mean() > 0.98                       # float32 may flip a grazing ray
            np.testing.assert_allclose(out.h[i, 0].reshape(-1, 3).numpy()[same], h[same], rtol=1e-4, atol=2e-4)

    def test_all_six_components_free(self):
        cam, mean = batch_of([CASE6], F64)
        win = centred_window(cam, mean, CFG6)
        out = predict_pixels(cam, mean, win, CFG6)
        h, jac, hit, _ = golden_window(CASE6, win.uv[0, 0], CFG6.state.free)
        np.testing.assert_array_equal(out.on_model.reshape(-1).numpy(), hit)
        np.testing.assert_allclose(out.h.reshape(-1, 3).numpy(), h, rtol=1e-10, atol=1e-10)
        _, code = face_labels(cam, mean, win, CFG6)
        keep = interior(code[0, 0], (HC, WC))
        assert keep.sum() > 40
        np.testing.assert_allclose(out.jac.reshape(-1, 3, 12).numpy()[keep], jac[keep], rtol=1e-5, atol=1e-5)

    @pytest.mark.parametrize("i", range(len(CASES)))
    def test_jacobian_equals_golden_finite_differences(self, i):
        # A larger image of the model (f doubled), so that many pixels lie well inside a face.
        f, cx, cy, hc, wc = 2 * F, 2 * CX, 2 * CY, 24, 28
        cam, mean = batch_of([CASES[i]], F64, f=f, cx=cx, cy=cy)
        win = centred_window(cam, mean, CFG, dy=-8, hc=hc, wc=wc)
        pred, code = face_labels(cam, mean, win, CFG)
        keep = interior(code[0, 0], (hc, wc))
        keep[np.flatnonzero(keep)[1::2]] = False          # every other one: enough, and quicker
        hit = pred.on_model.reshape(-1).numpy()
        assert (keep & hit).sum() >= 25 and (keep & ~hit).sum() >= 25
        uv = win.uv[0, 0].reshape(-1, 2)[torch.from_numpy(keep)]
        _, jac, _, _ = golden.predict_pixels(f, cx, cy, BASE, golden_person.camera_to_world(*CASES[i][:2]),
                                             np.array(CASES[i][2]), CFG.state.free,
                                             [tuple(p) for p in uv.tolist()], CFG.model)
        got = pred.jac.reshape(-1, 3, 8).numpy()[keep]
        scale = np.abs(jac).max()
        np.testing.assert_allclose(got, jac, rtol=1e-5, atol=1e-6 * scale)
        # The rates enter only the flow; the disparity depends on the pose alone.
        assert np.abs(got[:, 2, 4:]).max() == 0.0

    def test_analytic_equals_autodiff(self):
        # Forward-mode autodiff through the ray casting and the chain rule give one derivative, every pixel.
        cam, mean = batch_of(CASES, F64, k_offsets=(0.0, 0.07))
        win = centred_window(cam, mean, CFG, hc=20, wc=24)
        a = predict_pixels(cam, mean, win, CFG)
        b = predict_pixels(cam, mean, win, CFG, jacobian="autodiff")
        torch.testing.assert_close(a.h, b.h, rtol=0, atol=0)
        scale = float(b.jac.abs().max())
        torch.testing.assert_close(a.jac, b.jac, rtol=1e-9, atol=1e-9 * scale)
        cam, mean = batch_of([CASE6], F64)
        win = centred_window(cam, mean, CFG6)
        a = predict_pixels(cam, mean, win, CFG6)
        b = predict_pixels(cam, mean, win, CFG6, jacobian="autodiff")
        torch.testing.assert_close(a.jac, b.jac, rtol=1e-9, atol=1e-9 * float(b.jac.abs().max()))

    def test_float32_jacobian_close_to_float64(self):
        cam, mean = batch_of(CASES, F64)
        win = centred_window(cam, mean, CFG)
        ref, code = face_labels(cam, mean, win, CFG)
        out = predict_pixels(cam.to(torch.float32), mean.float(), make_window(win.x0, win.y0), CFG)
        for i in range(len(CASES)):
            keep = torch.from_numpy(interior(code[i, 0], (HC, WC))).reshape(HC, WC)
            got, want = out.jac[i, 0][keep].double(), ref.jac[i, 0][keep]
            torch.testing.assert_close(got, want, rtol=1e-3, atol=1e-3 * float(want.abs().max()))

    @batch_invariance
    def test_batch_invariance(self):
        offsets = (0.0, 0.05, -0.08)
        cam, mean = batch_of(CASES, torch.float32, k_offsets=offsets)
        win = centred_window(cam, mean, CFG)
        out = predict_pixels(cam, mean, win, CFG)
        # Pixels whose silhouette test could flip under float32 rounding (test_person's
        # _near_a_tie: the float64 silhouette changes when the rays move by 1e-3 px) are left out;
        # they are rare.
        ref = None
        tie = torch.zeros(out.on_model.shape, dtype=torch.bool)
        for du, dv in ((0.0, 0.0), (1e-3, 0.0), (-1e-3, 0.0), (0.0, 1e-3), (0.0, -1e-3)):
            c64, m64 = batch_of(CASES, F64, k_offsets=offsets, cx=CX + du, cy=CY + dv)
            on = predict_pixels(c64, m64, make_window(win.x0, win.y0, dtype=F64), CFG).on_model
            ref = on if ref is None else ref
            tie |= on != ref
        assert int(tie.sum()) <= 0.01 * tie.numel()
        for b in range(len(CASES)):
            one = predict_pixels(cam.index(slice(b, b + 1)), mean[b:b + 1],
                                 Window(*(t[b:b + 1] for t in win)), CFG)
            # h: the ray casting of test_person (24 roundings) and the projection of the point
            # moved back by the rates (about 16 more) of pixel values up to the 40 px image;
            # the Jacobian: the chain rule through the same, about 60 roundings of its largest entry.
            away = ~tie[b:b + 1]
            for name, got, want, depth in zip(one._fields, one, out, (40, 60, 1, 24)):
                scale = 4.0 if name == "depth" else None
                assert_rounding_close(got, want[b:b + 1], depth, scale, where=away, msg=name)
        # A hypothesis alone in its slot: the same as among others.
        k = 2
        one = predict_pixels(cam, mean[:, k:k + 1], Window(*(t[:, k:k + 1] for t in win)), CFG)
        torch.testing.assert_close(one.jac, out.jac[:, k:k + 1])

    def test_outside_window_pixels_finite(self):
        # Windows reaching far beyond the model (and the image): everything stays finite.
        cam, mean = batch_of(CASES, torch.float32)
        win = make_window(torch.full((4, 1), -30).long(), torch.full((4, 1), -20).long(), 60, 80)
        out = predict_pixels(cam, mean, win._replace(inside=win.inside & (win.uv[..., 0] >= 0)), CFG)
        assert all(torch.isfinite(t).all() for t in (out.h, out.jac, out.depth))

    def test_exceptions(self):
        cam, mean = batch_of(CASES[:1], torch.float32)
        win = centred_window(cam, mean, CFG)
        with pytest.raises(ValueError, match="jacobian"):
            predict_pixels(cam, mean, win, CFG, jacobian="numeric")
        with pytest.raises(ValueError, match=r"\(B, K, n\)"):
            predict_pixels(cam, mean[0], win, CFG)
        with pytest.raises(ValueError, match=r"\(B, K, n\)"):
            predict_pixels(cam, mean.expand(1, 2, 8), win, CFG)


class TestPhysics:
    """Predicted flow against the motion of rendered silhouettes one frame apart."""

    f, cx, cy, H, W = 300.0, 160.0, 120.0, 240, 320

    def camera(self, dtype=F64):
        return Camera.create(f=self.f, cx=self.cx, cy=self.cy, baseline=BASE, height=1.2, tilt=0.0, dtype=dtype)

    def full_window(self, dtype=F64):
        return make_window(torch.zeros(1, 1).long(), torch.zeros(1, 1).long(), self.H, self.W, dtype)

    def render(self, cam, x_free):
        return render_person(cam, to_full(x_free, CFG.state.free)[..., :6], CFG.model, self.H, self.W).hit[0, 0]

    def test_translation_in_x(self):
        # +0.05 m/frame at 4 m with f = 300: 300 * 0.05 / 4 = 3.75 px/frame on the plane of O_b.
        cam = self.camera()
        x_t = torch.tensor([[[0.0, 0.0, 1.2, 4.0, 0.0, 0.05, 0.0, 0.0]]], dtype=F64)
        out = predict_pixels(cam, x_t, self.full_window(), CFG)
        on = out.on_model[0, 0]
        u, v = out.h[0, 0, ..., 0], out.h[0, 0, ..., 1]
        torch.testing.assert_close(u[~on], torch.full_like(u[~on], 3.75))
        torch.testing.assert_close(u[on], self.f * 0.05 / out.depth[0, 0][on])   # f X' / Z
        assert v.abs().max() < 1e-9
        # The silhouette's edges, sampled every 0.01 px on a torso row and a head row, move by the
        # predicted flow there (the flow sign: the pixel p at t came from p - (u, v) at t-1).
        x_prev = x_t.clone()
        x_prev[..., 1] -= 0.05
        us = torch.arange(100.0, 220.0, 0.01, dtype=F64)
        rows = torch.tensor([120.0, 90.0], dtype=F64)
        uv = torch.stack(torch.broadcast_tensors(us[None, :], rows[:, None]), -1)[None, None]
        fine = make_window(torch.zeros(1, 1).long(), torch.zeros(1, 1).long(), 2, us.numel(), F64)._replace(uv=uv)
        now, before = predict_pixels(cam, x_t, fine, CFG), predict_pixels(cam, x_prev, fine, CFG)
        for r in range(2):
            idx_now = now.on_model[0, 0, r].nonzero()[:, 0]
            idx_before = before.on_model[0, 0, r].nonzero()[:, 0]
            for e in (0, -1):
                shift = float(us[idx_now[e]] - us[idx_before[e]])
                assert abs(shift - float(now.h[0, 0, r, idx_now[e], 0])) < 0.03
        assert 3.75 <= float(u[on].mean()) <= 3.9

    @pytest.mark.parametrize("x", [
        [0.5, 0.1, 1.1, 3.0, 0.06, -0.03, 0.0, -0.08],      # turning, walking left and towards the camera
        [2.0, -0.2, 1.2, 2.5, -0.05, 0.04, 0.01, 0.06],     # turning the other way, walking away
    ])
    def test_general_motion(self, x):
        cam = self.camera()
        x_t = torch.tensor([[x]], dtype=F64)
        out = predict_pixels(cam, x_t, self.full_window(), CFG)
        on = out.on_model[0, 0]
        flow = out.h[0, 0, ..., :2]
        # Each point seen at t, moved back one frame with the body: p(t-1) ~ p - (u, v).
        full = to_full(x_t, CFG.state.free)[0, 0]
        q_t, q_prev = full[:6], full[:6] - full[6:]
        uv = torch.stack(torch.meshgrid(torch.arange(self.W, dtype=F64), torch.arange(self.H, dtype=F64),
                                        indexing="xy"), -1)
        p_c = torch.stack([(uv[..., 0] - self.cx) / self.f, (uv[..., 1] - self.cy) / self.f,
                           torch.ones_like(uv[..., 0])], -1) * out.depth[0, 0, ..., None]
        q_wc = cam.Q_wc[0]
        to_body = torch.linalg.inv(q_wc @ pose_matrix(q_t))
        prev = q_wc @ pose_matrix(q_prev) @ to_body
        p_prev = p_c @ prev[:3, :3].T + prev[:3, 3]
        uv_prev = torch.stack([self.f * p_prev[..., 0] / p_prev[..., 2] + self.cx,
                               self.f * p_prev[..., 1] / p_prev[..., 2] + self.cy], -1)
        moved = (uv - uv_prev)[on]
        err = (moved - flow[on]).norm(dim=-1)
        assert float(moved.norm(dim=-1).mean()) > 2.0
        assert float(err.max()) < 0.05 * float(moved.norm(dim=-1).max()) + 0.02   # second order in the rates
        # The silhouette at t, warped back by the predicted flow, lands on the silhouette at t-1 about as
        # well as the exact motion does, and much better than no motion or the opposite sign.
        x_prev = torch.cat([q_prev[[1, 3, 4, 5]], full[[7, 9, 10, 11]]])[None, None]
        before = self.render(cam, x_prev)

        def landed(src):
            src = src.round().long()
            return float(before[src[..., 1].clamp(0, self.H - 1), src[..., 0].clamp(0, self.W - 1)][on].double().mean())

        predicted, exact = landed(uv - flow), landed(uv_prev)
        assert predicted > exact - 0.01 and predicted > 0.96
        assert predicted > landed(uv) + 0.05 and predicted > landed(uv + flow) + 0.1


class TestPredictShape:
    @pytest.mark.parametrize("cfg,cases", [(CFG, CASES), (CFG6, [CASE6])])
    def test_equals_golden_float64(self, cfg, cases):
        cam, mean = batch_of(cases, F64)
        out = predict_shape(cam, mean, cfg)
        n = mean.shape[-1]
        assert out.h.shape == (len(cases), 1, 3) and out.jac.shape == (len(cases), 1, 3, n)
        for i, (height, tilt, x) in enumerate(cases):
            h, J, row, centre, band, d_tc = golden.predict_shape(
                F, CX, CY, golden_person.camera_to_world(height, tilt), np.array(x), cfg.state.free, cfg.model)
            np.testing.assert_allclose(out.h[i, 0].numpy(), h, rtol=0, atol=1e-9)
            np.testing.assert_allclose(out.jac[i, 0].numpy(), J, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose([float(out.shoulder_row[i, 0]), float(out.shoulder_centre[i, 0]),
                                        float(out.d_tc[i, 0])], [row, centre, d_tc], rtol=0, atol=1e-9)
            np.testing.assert_allclose(out.head_band[i, 0].numpy(), band, rtol=0, atol=1e-9)
            assert np.abs(J[:, n // 2:]).max() < 1e-6             # rates do not move the shape

    @batch_invariance
    def test_float32_and_batch_invariance(self):
        cam, mean = batch_of(CASES, torch.float32, k_offsets=(0.0, 0.1))
        out = predict_shape(cam, mean, CFG)
        ref = predict_shape(cam.to(F64), mean.double(), CFG)
        torch.testing.assert_close(out.h.double(), ref.h, rtol=1e-5, atol=1e-3)
        torch.testing.assert_close(out.jac.double(), ref.jac, rtol=1e-3, atol=1e-2)
        for b in range(len(CASES)):
            one = predict_shape(cam.index(slice(b, b + 1)), mean[b:b + 1], CFG)
            # Pixels: the shoulder tangents and p_B (test_person's 24 roundings of up to the 40 px
            # image); the Jacobians by jacfwd through them, about 60 roundings of their largest entry.
            for name, got, want in zip(one._fields, one, out):
                assert_rounding_close(got, want[b:b + 1], 60 if name == "jac" else 24,
                                      None if name == "jac" else 40.0, msg=name)

    def test_head_band_holds_the_head(self):
        # The rendered head pixels' columns lie inside the band.
        cam, mean = batch_of(CASES, F64)
        out = predict_shape(cam, mean, CFG)
        q = to_full(mean, CFG.state.free)[..., :6]
        img = render_person(cam, q, CFG.model, 30, 40)
        cols = torch.arange(40, dtype=F64).expand(30, 40)
        for i in range(len(CASES)):
            head = img.part[i, 0] == 0
            assert head.sum() > 3
            assert cols[head].min() >= out.head_band[i, 0, 0] - 0.5
            assert cols[head].max() <= out.head_band[i, 0, 1] + 0.5

    def test_ry_width_curve(self):
        cam, mean = batch_of(CASES, F64, k_offsets=(0.0, 0.1))
        grid = torch.linspace(-math.pi, math.pi, 13, dtype=F64)
        got = ry_width_curve(cam, mean, CFG, grid)
        assert got.shape == (len(CASES), 2, 13)
        q = to_full(mean, CFG.state.free)[..., :6]
        torch.testing.assert_close(got, shoulder_width_curve(cam, q, CFG.model, grid))
        height, tilt, x = CASES[3]
        for g, ry in enumerate(grid.tolist()):
            qv = golden.full_state(np.array(x), CFG.state.free)[:6]
            qv[1] = ry
            w = golden_person.shoulder(F, CX, CY, golden_person.camera_to_world(height, tilt), qv, CFG.model)[0]
            assert abs(float(got[3, 0, g]) - w) < 1e-9


def test_doctests():
    result = doctest.testmod(observation, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 0 and result.failed == 0


class TestObserveFacing:
    """The walking direction as an observation of r_y (observation.observe_facing)."""

    def test_residual_variance_and_speed_limit(self):
        cfg = Config()
        # free state [ry, tx, ty, tz | rates]; headings and velocities of four hypotheses
        mean = torch.zeros(1, 4, 8, dtype=torch.float64)
        mean[0, :, 0] = torch.tensor([0.0, 3.0, -0.5, 0.0], dtype=torch.float64)
        mean[0, :, 5] = torch.tensor([0.03, -0.02, 0.0, 0.001], dtype=torch.float64)      # v_x
        mean[0, :, 7] = torch.tensor([0.03, -0.02, 0.04, 0.001], dtype=torch.float64)     # v_z
        g = torch.Generator().manual_seed(0)
        A = torch.randn(1, 4, 8, 8, generator=g, dtype=torch.float64) * 1e-2
        cov = A @ A.transpose(-1, -2)
        fo = observe_facing(mean, cov, cfg)
        assert fo.valid[0].tolist() == [True, True, True, False]     # 0.0014 m/frame is standing
        psi = torch.atan2(mean[0, :, 5], mean[0, :, 7])
        want = torch.remainder(psi - mean[0, :, 0] + math.pi, 2 * math.pi) - math.pi
        torch.testing.assert_close(fo.residual[0, :3], want[:3])
        # The direction's variance: its gradient through the velocity block, numerically.
        for k in range(3):
            def direction(v):
                return torch.atan2(v[0], v[1])
            v = mean[0, k, [5, 7]]
            grad = torch.autograd.functional.jacobian(direction, v)
            var = grad @ cov[0, k][[5, 7]][:, [5, 7]] @ grad + math.radians(cfg.ekf.facing_std) ** 2
            assert float(fo.var[0, k]) == pytest.approx(float(var), rel=1e-9)
        assert fo.jac[0, :, 0].eq(1).all() and fo.jac[0, :, 1:].eq(0).all()

    def test_off(self):
        cfg = Config().replace(**{"ekf.facing_std": 0.0})
        mean = torch.zeros(1, 1, 8)
        mean[0, 0, 5] = 0.05
        assert not observe_facing(mean, torch.eye(8)[None, None], cfg).valid.any()
