"""Camera (docs/method.md section 4.4, (A.2)-(A.3)) and rigid transforms (Eqs. (1)-(2))."""
import doctest
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch.func import jacfwd

import torchtrack.camera as camera_mod
import torchtrack.raycast as raycast_mod
import torchtrack.rigid as rigid_mod
from torchtrack.camera import (Camera, back_project, camera_to_world_from_height_tilt, depth_to_disparity,
                               disparity_to_depth, pixel_grid, pixel_rays, project, rigid_inverse,
                               transform_points)
from torchtrack.rigid import pose_matrix, pose_matrix_rate, rotation_matrix, scale_translation
from torchtrack.state import POSE_NAMES, free_indices, to_free, to_full

try:
    from tests.golden import person as golden
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import person as golden

pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.script` is deprecated:DeprecationWarning")

F64 = torch.float64
FREE_SETS = [("ry", "tx", "ty", "tz"), ("ry",), ("tx", "tz"), POSE_NAMES, ("tz", "rx")]


def cameras(dtype=F64):
    return Camera.create(f=[300.0, 150.0, 520.0], cx=[160.0, 80.0, 320.5], cy=[120.0, 60.0, 240.2],
                         baseline=[0.12, 0.1, 0.3], height=[1.2, 0.8, 2.0], tilt=[0.0, 0.1, -0.2],
                         dtype=dtype)


class TestCamera:
    def test_project_back_project_round_trip(self):
        cam = cameras()
        gen = torch.Generator().manual_seed(1)
        p = torch.randn(3, 5, 7, 3, generator=gen, dtype=F64)
        p[..., 2] = p[..., 2].abs() * 3 + 0.5
        uv = project(cam, p)
        assert uv.shape == (3, 5, 7, 2)
        torch.testing.assert_close(back_project(cam, uv, p[..., 2]), p, rtol=1e-12, atol=1e-12)
        uv2 = torch.rand(3, 11, 2, generator=gen, dtype=F64) * 300
        z = torch.rand(3, 11, generator=gen, dtype=F64) * 5 + 0.1
        torch.testing.assert_close(project(cam, back_project(cam, uv2, z)), uv2)

    def test_projection_is_pinhole(self):
        cam = cameras()
        p = torch.tensor([[0.3, -0.2, 2.0]] * 3, dtype=F64)
        uv = project(cam, p)
        for b in range(3):
            f, cx, cy = float(cam.f[b]), float(cam.cx[b]), float(cam.cy[b])
            assert uv[b].tolist() == pytest.approx([f * 0.15 + cx, -f * 0.1 + cy])

    def test_pixel_rays(self):
        cam = cameras()
        rays = pixel_rays(cam, 6, 9)
        assert rays.shape == (3, 6, 9, 3)
        assert (rays[..., 2] == 1).all()
        torch.testing.assert_close(project(cam, rays * 4.0), pixel_grid(6, 9, dtype=F64).expand(3, 6, 9, 2))

    def test_disparity_depth(self):
        cam = cameras()
        z = torch.tensor([[1.0, 2.5, 10.0]] * 3, dtype=F64)
        d = depth_to_disparity(cam, z)
        torch.testing.assert_close(d, (cam.f * cam.baseline)[:, None] / z)   # (A.3)
        torch.testing.assert_close(disparity_to_depth(cam, d), z)
        assert torch.isinf(disparity_to_depth(cam, torch.zeros(3, 1, dtype=F64))).all()
        cam32 = Camera.create(f=300.0, cx=160.0, cy=120.0, baseline=0.12, height=1.2, tilt=0.0)
        assert float(depth_to_disparity(cam32, torch.tensor([3.0]))[0]) == pytest.approx(12.0)

    @pytest.mark.parametrize("height,tilt", [(1.2, 0.0), (0.8, 0.1), (2.0, -0.2), (1.5, 0.5)])
    def test_q_cw_from_height_tilt(self, height, tilt):
        Q = camera_to_world_from_height_tilt(height, tilt, dtype=F64)
        np.testing.assert_allclose(Q.numpy(), golden.camera_to_world(height, tilt), atol=1e-15)
        R = Q[:3, :3]
        torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=F64))
        assert Q[:3, 3].tolist() == pytest.approx([0.0, height, 0.0])    # centre on the world Y axis
        assert Q[3].tolist() == [0.0, 0.0, 0.0, 1.0]
        # Optical axis pitched down by tilt; image x along world X; image y points down.
        assert R[:, 2].tolist() == pytest.approx([0.0, -math.sin(tilt), math.cos(tilt)])
        assert R[:, 0].tolist() == pytest.approx([1.0, 0.0, 0.0])
        assert float(R[1, 1]) < 0
        if tilt > 0:   # the principal ray meets the floor at height / tan(tilt) ahead
            s = height / math.sin(tilt)
            hit = transform_points(Q, torch.tensor([0.0, 0.0, s], dtype=F64))
            assert hit.tolist() == pytest.approx([0.0, 0.0, height / math.tan(tilt)])

    def test_world_point_projects_where_expected(self):
        # A point 1 m right of, 0.5 m above and 4 m ahead of an untilted camera.
        cam = Camera.create(f=100.0, cx=50.0, cy=40.0, baseline=0.1, height=1.0, tilt=0.0, dtype=F64)
        p_w = torch.tensor([[1.0, 1.5, 4.0]], dtype=F64)
        p_c = transform_points(cam.Q_wc, p_w)
        assert project(cam, p_c)[0].tolist() == pytest.approx([75.0, 27.5])

    def test_rigid_inverse_and_transform_points(self):
        Q = pose_matrix(torch.tensor([[0.3, -1.0, 0.2, 0.5, 1.0, -2.0], [0.0, 2.0, 0.0, 0.0, 0.0, 1.0]], dtype=F64))
        torch.testing.assert_close(Q @ rigid_inverse(Q), torch.eye(4, dtype=F64).expand(2, 4, 4))
        p = torch.tensor([[0.1, 0.2, 0.3], [1.0, -1.0, 2.0]], dtype=F64)
        ph = torch.cat([p, torch.ones(2, 1, dtype=F64)], -1)
        torch.testing.assert_close(transform_points(Q, p), (Q @ ph.unsqueeze(-1)).squeeze(-1)[:, :3])

    def test_create_and_batch_helpers(self):
        cam = cameras()
        Q = camera_to_world_from_height_tilt(1.1, 0.05, dtype=F64)
        full = Camera.create(f=200.0, cx=1.0, cy=2.0, baseline=0.2, Q_cw=Q, dtype=F64)
        assert full.Q_cw.shape == (1, 4, 4) and torch.equal(full.Q_cw[0], Q)
        two = Camera.cat([cam.index(slice(0, 1)), cam.index(slice(2, 3))])
        assert two.f.tolist() == [300.0, 520.0]
        assert cam.to(torch.float32).f.dtype == torch.float32

    @pytest.mark.parametrize("kwargs,match", [
        (dict(f=0.0), "f must be positive"),
        (dict(f=float("nan")), "f must be finite"),
        (dict(baseline=-0.1), "baseline must be positive"),
        (dict(height=None), "height"),
        (dict(height=None, Q_cw=torch.eye(3)), "4x4"),
        (dict(height=None, Q_cw=torch.diag(torch.tensor([2.0, 1.0, 1.0, 1.0]))), "orthonormal"),
    ])
    def test_create_errors(self, kwargs, match):
        args = dict(f=300.0, cx=160.0, cy=120.0, baseline=0.12, height=1.2, tilt=0.0)
        args.update(kwargs)
        with pytest.raises(ValueError, match=match):
            Camera.create(**args)


class TestRigid:
    @given(st.lists(st.floats(-3.2, 3.2), min_size=6, max_size=6))
    @settings(max_examples=40, deadline=None)
    def test_pose_matrix_equals_golden(self, qv):
        Q = pose_matrix(torch.tensor(qv, dtype=F64))
        np.testing.assert_allclose(Q.numpy(), golden.pose_matrix(np.array(qv)), atol=1e-12)
        R = Q[:3, :3]
        torch.testing.assert_close(R @ R.T, torch.eye(3, dtype=F64))
        assert float(torch.linalg.det(R)) == pytest.approx(1.0)

    def test_heading_convention(self):
        # r_y turns the chest (Z_b) from world +Z towards world +X; r_y = pi faces the camera.
        R = rotation_matrix(torch.tensor([[0.0, 0.3, 0.0], [0.0, math.pi, 0.0]], dtype=F64))
        assert R[0, :, 2].tolist() == pytest.approx([math.sin(0.3), 0.0, math.cos(0.3)])
        assert R[1, :, 2].tolist() == pytest.approx([0.0, 0.0, -1.0], abs=1e-12)

    @given(st.lists(st.floats(-3.0, 3.0), min_size=6, max_size=6),
           st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6))
    @settings(max_examples=40, deadline=None)
    def test_pose_matrix_rate_is_the_time_derivative(self, qv, qdv):
        q, q_dot = torch.tensor(qv, dtype=F64), torch.tensor(qdv, dtype=F64)
        eps = 1e-6
        fd = (pose_matrix(q + eps * q_dot) - pose_matrix(q - eps * q_dot)) / (2 * eps)
        torch.testing.assert_close(pose_matrix_rate(q, q_dot), fd, rtol=1e-6, atol=1e-8)

    def test_pose_matrix_rate_batched(self):
        gen = torch.Generator().manual_seed(3)
        q = torch.randn(4, 3, 6, generator=gen, dtype=F64)
        q_dot = torch.randn(4, 3, 6, generator=gen, dtype=F64)
        J = jacfwd(pose_matrix)(q[1, 2])                                    # (4, 4, 6)
        torch.testing.assert_close(pose_matrix_rate(q, q_dot)[1, 2], J @ q_dot[1, 2])
        assert pose_matrix_rate(q, q_dot)[..., 3, :].abs().max() == 0

    @pytest.mark.parametrize("free", FREE_SETS)
    def test_to_full_to_free_round_trip(self, free):
        gen = torch.Generator().manual_seed(0)
        n = 2 * len(free)
        x = torch.randn(5, 2, n, generator=gen, dtype=F64)
        full = to_full(x, free)
        assert full.shape == (5, 2, 12)
        torch.testing.assert_close(to_free(full, free), x)
        others = [i for i in range(12) if i not in free_indices(free)]
        assert full[..., others].abs().max() == 0 if others else True
        fill = torch.arange(12, dtype=F64)
        filled = to_full(x, free, fill=fill)
        torch.testing.assert_close(filled[..., others], fill[others].expand(5, 2, len(others)))
        x12 = torch.randn(3, 12, generator=gen, dtype=F64)
        torch.testing.assert_close(to_full(to_free(x12, free), free, fill=x12), x12)

    def test_free_indices_order_and_errors(self):
        assert free_indices(("tz", "ry")) == [1, 5, 7, 11]
        assert free_indices(("ry", "tx", "ty", "tz")) == [1, 3, 4, 5, 7, 9, 10, 11]
        with pytest.raises(ValueError, match="unknown state components"):
            free_indices(("yaw",))
        with pytest.raises(ValueError, match="expected 8"):
            to_full(torch.zeros(3), ("ry", "tx", "ty", "tz"))

    def test_scale_translation(self):
        free = ("ry", "tx", "ty", "tz")
        x12 = torch.arange(24, dtype=F64).reshape(2, 1, 12) + 1
        cov = torch.ones(2, 1, 8, 8, dtype=F64)
        full, c = scale_translation(x12, cov, free, torch.tensor([2.0, 0.5], dtype=F64))
        is_t = torch.tensor([0, 0, 0, 1, 1, 1] * 2, dtype=torch.bool)
        torch.testing.assert_close(full[0, 0, is_t], 2 * x12[0, 0, is_t])
        torch.testing.assert_close(full[1, 0, is_t], 0.5 * x12[1, 0, is_t])
        torch.testing.assert_close(full[:, :, ~is_t], x12[:, :, ~is_t])
        d = torch.tensor([1, 2, 2, 2, 1, 2, 2, 2], dtype=F64)   # r_y, t, r_y rate, t rate
        torch.testing.assert_close(c[0, 0], torch.outer(d, d))

    def test_to_full_under_jacfwd(self):
        free = ("ry", "tx", "ty", "tz")
        J = jacfwd(lambda x: pose_matrix(to_full(x, free)[..., :6]))(torch.zeros(8, dtype=F64))
        assert J.shape == (4, 4, 8)
        assert J[..., 4:].abs().max() == 0          # rates do not move the pose
        assert J[0, 3, 1] == 1 and J[0, 2, 0] == 1   # d t_x / d tx, d R_02 / d r_y at 0


def test_ray_primitives_under_vmap():
    o = torch.tensor([[0.0, 0.0, -5.0], [0.1, 0.2, -4.0]])
    d = torch.tensor([0.05, 0.0, 1.0])
    half = torch.tensor([0.5, 0.5, 0.5])
    J = torch.func.vmap(jacfwd(lambda oo: raycast_mod.ray_box(oo, d, half)[0]))(o)
    torch.testing.assert_close(J, torch.tensor([[0.0, 0.0, -1.0]]).expand(2, 3))
    J = torch.func.vmap(jacfwd(lambda oo: raycast_mod.ray_capped_cylinder(oo, d, 0.5, 1.0)[0]))(o)
    assert torch.isfinite(J).all()


@pytest.mark.parametrize("module", [camera_mod, rigid_mod, raycast_mod])
def test_doctests(module):
    assert doctest.testmod(module).failed == 0
