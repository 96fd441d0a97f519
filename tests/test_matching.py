"""SAD disparity and optical flow (docs/method.md section 5, (16)-(18)) against the NumPy golden and real images."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch

try:
    from tests.golden import matching as golden
    from tests.rounding import batch_invariance, rounding_tol
except ImportError:  # tests/ is not a package: pytest puts it on sys.path
    from golden import matching as golden
    from rounding import batch_invariance, rounding_tol
from torchtrack.config import Config
from torchtrack.matching import (
    DisparityResult,
    FlowResult,
    MatchingInputError,
    corner_strength,
    disparity,
    match,
    optical_flow,
    search_range,
)

BASE = {"matching.scale_with_width": False, "matching.d_max": 6, "matching.flow_radius": 2,
        "matching.chunk": 3}


def _assert_corner_test_away_from_a_tie(*images, cfg=None) -> None:
    """The flow's corner test (docs/method.md section 5) compares a Gaussian-weighted sum (7 x 7: 49
    roundings of values up to its maximum) with c_corner; on these images no pixel is within 10 times
    that bound of it, so the validity of flow is exact whatever the shape of the computation."""
    m = (cfg or make_cfg()).matching
    for img in images:
        cs = corner_strength(img, m.sad_window)
        margin = float((cs - m.c_corner).abs().min())
        assert margin > 10 * rounding_tol(torch.float32, 49, float(cs.max())), margin


def make_cfg(**kw) -> Config:
    return Config().replace(**{**BASE, **{f"matching.{k}": v for k, v in kw.items()}})


def params(cfg: Config) -> dict:
    return dataclasses.asdict(cfg.matching)


def texture(rng, h, w):
    """Integer grey levels: 2x2 random blocks, a flat patch (low contrast), a little noise."""
    t = rng.integers(0, 256, (h // 2 + 1, w // 2 + 1)).repeat(2, 0).repeat(2, 1)[:h, :w].astype(float)
    t[: h // 3, : w // 3] = 100.0
    return t + rng.integers(0, 3, (h, w))


def stereo_pair(rng, h, w, d_far, d_near):
    """Left/right with two depth layers: left(x) = right(x - d(x)) plus noise; some repeated texture."""
    right = texture(rng, h, w + d_near)
    right[h // 2:, : w // 4] = np.tile(right[h // 2:, :3], (1, w // 4 // 3 + 1))[:, : w // 4]  # ambiguous
    d = np.where(np.arange(w) > w // 2, d_near, d_far)
    cols = np.arange(w) + d_near - d
    left = right[:, cols] + rng.integers(0, 4, (h, w))
    return left.astype(np.float32), right[:, d_near:].astype(np.float32)


def flow_pair(rng, h, w, shift):
    prev = texture(rng, h, w)
    cur = np.roll(prev, shift, (0, 1)) + rng.integers(0, 3, (h, w))
    cur[h // 2:, w // 2:] = prev[h // 2:, w // 2:]  # a static quadrant
    return prev.astype(np.float32), cur.astype(np.float32)


def stereo_batch(seed, b, h, w, d_max=6):
    rng = np.random.default_rng(seed)
    pairs = [stereo_pair(rng, h, w, 1 + i % 2, d_max - 1 - i % 2) for i in range(b)]
    return tuple(torch.from_numpy(np.stack(x)) for x in zip(*pairs))


def flow_batch(seed, b, h, w):
    rng = np.random.default_rng(seed)
    shifts = [(1, -1), (0, 2), (-2, 1), (1, 1)]
    pairs = [flow_pair(rng, h, w, shifts[i % 4]) for i in range(b)]
    return tuple(torch.from_numpy(np.stack(x)) for x in zip(*pairs))


def assert_disp_equal(res: DisparityResult, ref) -> None:
    disp, valid, var = ref
    np.testing.assert_array_equal(res.disp_valid.numpy(), valid)
    np.testing.assert_array_equal(res.disp.round().numpy() * valid, np.round(disp) * valid)
    np.testing.assert_allclose(res.disp.numpy(), disp, rtol=0, atol=1e-5)
    np.testing.assert_allclose(res.var_disp.numpy(), var, rtol=1e-5)


def assert_flow_equal(res: FlowResult, ref) -> None:
    flow, valid, var = ref
    np.testing.assert_array_equal(res.flow_valid.numpy(), valid)
    np.testing.assert_allclose(res.flow.numpy(), flow, rtol=0, atol=1e-5)
    np.testing.assert_allclose(res.var_flow.numpy(), var, rtol=1e-5)


# ------------------------------------------------------------------ disparity


class TestDisparity:
    def test_smoke_and_cardinality(self):
        left, right = stereo_batch(0, 2, 17, 23)
        res = disparity(left, right, make_cfg())
        assert isinstance(res, DisparityResult)
        for t in res:
            assert t.shape == (2, 17, 23)
        assert res.disp.dtype == torch.float32 and res.disp_valid.dtype == torch.bool
        assert bool(res.disp_valid.any()) and not bool(res.disp_valid.all())
        r = 3  # border of a 7x7 window
        assert not res.disp_valid[:, :r].any() and not res.disp_valid[:, :, -r:].any()
        assert torch.isinf(res.var_disp[~res.disp_valid]).all()
        assert (res.var_disp[res.disp_valid] >= 1 / 12).all()

    @pytest.mark.parametrize("kw", [
        {},
        {"subpixel": False, "uniqueness": -1.0},
        {"disparity_subpixel": "parabola"},
        {"chunk": 1, "uniqueness": 0.2, "c_sad": 8.0},
        {"chunk": 16, "sad_window": 5, "c_d": 200.0, "k_d": 500.0},
        {"sad_window": 3, "d_max": 9, "chunk": 4},
        {"prefilter_cap": 0.0, "c_sad": 6.0},
        {"prefilter_cap": 8.0, "uniqueness": 0.0},
        {"tile_rows": 4, "tile_cols": 5, "tile_batch": 3},  # many overlapping tiles, a short last group
        {"tile_rows": 1, "tile_cols": 1, "tile_batch": 1000},
    ])
    def test_golden(self, kw):
        cfg = make_cfg(**kw)
        left, right = stereo_batch(1, 3, 17, 27, d_max=cfg.matching.d_max)
        res = disparity(left, right, cfg)
        for b in range(3):
            assert_disp_equal(DisparityResult(*(t[b] for t in res)),
                              golden.disparity(left[b].double().numpy(), right[b].double().numpy(), params(cfg)))

    def test_golden_scaled_search_range(self):
        cfg = Config().replace(**{"matching.chunk": 5})  # d_max 128 at 320 px -> 10 at 25 px
        assert search_range(cfg, 25) == (10, 1)
        left, right = stereo_batch(2, 1, 15, 25, d_max=10)
        res = disparity(left, right, cfg)
        assert_disp_equal(DisparityResult(*(t[0] for t in res)),
                          golden.disparity(left[0].double().numpy(), right[0].double().numpy(), params(cfg)))

    @batch_invariance
    def test_batch_and_chunk_invariance(self):
        # Exact by construction (module docstring of torchtrack.matching): on integer images every
        # SAD cost is an exact integer in float32, the contrast of (16)-(17) is made of multiples of
        # 1/64 (the normalised Sobel is the raw one / 8) summed exactly, and everything else is one
        # elementwise operation per value: the same bits in any batch, chunking or tiling.
        left, right = stereo_batch(3, 4, 19, 31)
        full = disparity(left, right, make_cfg(chunk=2))
        for kw in ({"chunk": 1}, {"chunk": 7}, {"chunk": 64}, {"tile_rows": 5, "tile_cols": 6, "tile_batch": 4}):
            for a, b in zip(disparity(left, right, make_cfg(**kw)), full):
                assert torch.equal(a, b)
        for i in range(4):
            alone = disparity(left[i:i + 1], right[i:i + 1], make_cfg(chunk=2))
            for a, b in zip(alone, full):
                assert torch.equal(a[0], b[i])

    def test_roi_equals_full_frame_inside(self):
        left, right = stereo_batch(4, 4, 21, 33)
        cfg = make_cfg()
        full = disparity(left, right, cfg)
        roi = torch.tensor([[5, 4, 20, 15], [-3, -2, 40, 30], [10, 12, 11, 13], [8, 8, 8, 15]])  # last is empty
        res = disparity(left, right, cfg, roi=roi)
        for b, (x0, y0, x1, y1) in enumerate(roi.tolist()):
            inside = torch.zeros(21, 33, dtype=torch.bool)
            inside[max(y0, 0):y1, max(x0, 0):x1] = True
            assert torch.equal(res.disp_valid[b], full.disp_valid[b] & inside)
            assert torch.equal(res.disp[b][inside], full.disp[b][inside])
            assert torch.equal(res.var_disp[b][res.disp_valid[b]], full.var_disp[b][res.disp_valid[b]])
        assert not res.disp_valid[3].any()

    @pytest.mark.parametrize("tiles", [{}, {"tile_rows": 4, "tile_cols": 3, "tile_batch": 2}])
    def test_roi_against_golden(self, tiles):
        left, right = stereo_batch(5, 2, 17, 25)
        cfg = make_cfg(**tiles)
        roi = torch.tensor([[2, 3, 14, 12], [9, 5, 25, 17]])
        res = disparity(left, right, cfg, roi=roi)
        for b in range(2):
            assert_disp_equal(DisparityResult(*(t[b] for t in res)),
                              golden.disparity(left[b].double().numpy(), right[b].double().numpy(), params(cfg),
                                               roi=roi[b].tolist()))

    def test_displacements_leaving_the_image_are_not_wrapped(self):
        # Left column x sees right columns x - d >= r only; a perfect match wrapped from the far edge is ignored.
        rng = np.random.default_rng(6)
        right = torch.from_numpy(texture(rng, 15, 20)).float()[None]
        left = torch.roll(right, 4, dims=-1)  # columns 0..3 come from the right edge: no true match
        res = disparity(left, right, make_cfg(uniqueness=-1.0, c_sad=255.0))
        assert (res.disp[0, 3:-3, 3:7].round() != 4).any() or not res.disp_valid[0, 3:-3, 3:7].any()
        assert (res.disp[0, 3:-3, 8:-3].round() == 4)[res.disp_valid[0, 3:-3, 8:-3]].all()

    @pytest.mark.parametrize("bad, message", [
        (lambda l, r: (l, r[:, :, :-1]), "same shape"),
        (lambda l, r: (l.double(), r.double()), "float32"),
        (lambda l, r: (l[0], r[0]), r"\(B, H, W\)"),
        (lambda l, r: (l[:, None], r[:, None]), r"\(B, H, W\)"),
        (lambda l, r: (l, r.index_put((torch.tensor([0]), torch.tensor([1]), torch.tensor([1])),
                                      torch.tensor(float("nan")))), "NaN"),
        (lambda l, r: (l.numpy(), r), "torch.Tensor"),
    ])
    def test_exceptions_inputs(self, bad, message):
        left, right = stereo_batch(7, 1, 15, 20)
        with pytest.raises(MatchingInputError, match=message):
            disparity(*bad(left, right), make_cfg())

    def test_exceptions_search(self):
        left, right = stereo_batch(7, 1, 15, 20)
        with pytest.raises(MatchingInputError, match="larger than"):
            disparity(left[:, :5], right[:, :5], make_cfg())
        with pytest.raises(MatchingInputError, match="nothing to search"):
            disparity(left, right, make_cfg(d_max=0))
        with pytest.raises(MatchingInputError, match="nothing to search"):
            disparity(left, right, Config().replace(**{"matching.d_max": 1}))  # scales to 0 at 20 px
        with pytest.raises(MatchingInputError, match="no pixel"):
            disparity(left, right, make_cfg(d_max=14))
        with pytest.raises(MatchingInputError, match="roi"):
            disparity(left, right, make_cfg(), roi=torch.tensor([0, 0, 5, 5]))
        big = torch.zeros(1, 50, 60)
        with pytest.raises(MatchingInputError, match="compiled search"):
            disparity(big, big, make_cfg(sad_window=47, d_max=4, compile=True))


# ------------------------------------------------------------------ flow


class TestFlow:
    def test_smoke_and_cardinality(self):
        prev, cur = flow_batch(0, 2, 18, 22)
        res = optical_flow(prev, cur, make_cfg())
        assert isinstance(res, FlowResult)
        assert res.flow.shape == (2, 18, 22, 2) and res.var_flow.shape == (2, 18, 22, 2)
        assert res.flow_valid.shape == (2, 18, 22) and res.flow_valid.dtype == torch.bool
        assert bool(res.flow_valid.any()) and not bool(res.flow_valid.all())
        # the moving part of sequence 0 moved by (u, v) = (-1, 1)
        moving = res.flow_valid[0, 3:8, 3:15]
        assert (res.flow[0, 3:8, 3:15].round()[moving] == torch.tensor([-1.0, 1.0])).all()

    @pytest.mark.parametrize("kw", [
        {},
        {"subpixel": False, "uniqueness": -1.0, "c_corner": 0.0},
        {"chunk": 1, "uniqueness": 0.3, "c_v": 100.0},
        {"chunk": 40, "sad_window": 5, "c_corner": 2000.0, "c_sad": 10.0, "k_v": 7.0},
        {"flow_tile_rows": 3, "flow_tile_cols": 4, "tile_batch": 5},
    ])
    def test_golden(self, kw):
        cfg = make_cfg(**kw)
        prev, cur = flow_batch(1, 3, 17, 21)
        res = optical_flow(prev, cur, cfg)
        for b in range(3):
            assert_flow_equal(FlowResult(*(t[b] for t in res)),
                              golden.optical_flow(prev[b].double().numpy(), cur[b].double().numpy(), params(cfg)))

    def test_golden_with_a_wide_search(self):
        """R = 10: the zero padding beyond the image is 10 rows deep; the running sums must stay exact."""
        cfg = make_cfg(flow_radius=10, chunk=50, c_v=0.0, c_corner=0.0, uniqueness=-1.0, c_sad=255.0)
        rng = np.random.default_rng(5)
        cur = torch.from_numpy(rng.integers(0, 4, (1, 40, 48)).astype(np.float32))  # faint: every cost counts
        prev = torch.roll(cur, (1, 2), dims=(1, 2))
        res = optical_flow(prev, cur, cfg)
        assert_flow_equal(FlowResult(*(t[0] for t in res)),
                          golden.optical_flow(prev[0].double().numpy(), cur[0].double().numpy(), params(cfg)))

    @batch_invariance
    def test_batch_and_chunk_invariance(self):
        # As for the disparity, exact by construction but for the corner test of flow: the
        # Shi-Tomasi response is a Gaussian-weighted sum (a 7 x 7 filter, 49 roundings of values up
        # to its maximum), so its threshold could see a tie; these images keep it far from c_corner.
        prev, cur = flow_batch(2, 3, 19, 23)
        full = optical_flow(prev, cur, make_cfg(chunk=1))
        _assert_corner_test_away_from_a_tie(prev, cur)
        for chunk in (5, 10, 25):  # one row, two rows, all rows of 5 displacements
            for a, b in zip(optical_flow(prev, cur, make_cfg(chunk=chunk)), full):
                assert torch.equal(a, b)
        for i in range(3):
            for a, b in zip(optical_flow(prev[i:i + 1], cur[i:i + 1], make_cfg(chunk=1)), full):
                assert torch.equal(a[0], b[i])

    @batch_invariance
    def test_roi_equals_full_frame_inside(self):
        prev, cur = flow_batch(3, 3, 21, 27)
        cfg = make_cfg()
        _assert_corner_test_away_from_a_tie(prev, cur)
        full = optical_flow(prev, cur, cfg)
        roi = torch.tensor([[4.2, 3.0, 19.0, 16.5], [0, 0, 27, 21], [20, 1, 30, 9]])
        res = optical_flow(prev, cur, cfg, roi=roi)
        small = optical_flow(prev, cur, make_cfg(flow_tile_rows=4, flow_tile_cols=5, tile_batch=3), roi=roi)
        for a, b in zip(small, res):
            assert torch.equal(a, b)
        for b, (x0, y0, x1, y1) in enumerate(roi.tolist()):
            inside = torch.zeros(21, 27, dtype=torch.bool)
            inside[int(np.floor(y0)):int(np.ceil(y1)), int(np.floor(x0)):int(np.ceil(x1))] = True
            assert torch.equal(res.flow_valid[b], full.flow_valid[b] & inside)
            assert torch.equal(res.flow[b][inside], full.flow[b][inside])


    def test_exceptions(self):
        prev, cur = flow_batch(4, 1, 15, 20)
        with pytest.raises(MatchingInputError, match="same shape"):
            optical_flow(prev, cur[:, 1:], make_cfg())
        with pytest.raises(MatchingInputError, match="float32"):
            optical_flow(prev.half(), cur.half(), make_cfg())
        with pytest.raises(MatchingInputError, match="inf"):
            optical_flow(prev, cur / 0.0, make_cfg())
        with pytest.raises(MatchingInputError, match="larger than"):
            optical_flow(prev, cur, make_cfg(sad_window=17))
        with pytest.raises(MatchingInputError, match="nothing to search"):
            optical_flow(prev, cur, make_cfg(flow_radius=0))
        with pytest.raises(MatchingInputError, match="no pixel"):
            optical_flow(prev, cur, make_cfg(flow_radius=9))


@batch_invariance
def test_small_rois_on_a_larger_image_equal_the_full_frame():
    """Boxes much smaller than the image: the per-pixel maps run on crops, with the same numbers."""
    from torchtrack.matching import _crops

    h, w = 70, 96
    prev, cur = flow_batch(11, 4, h, w)
    _assert_corner_test_away_from_a_tie(prev, cur)
    left, right = stereo_batch(12, 4, h, w)
    roi = torch.tensor([[10, 8, 30, 30], [60, 40, 96, 70], [0, 0, 14, 20], [40, 20, 41, 21]])
    r = Config().matching.sad_window // 2
    assert _crops(roi, 4, h, w, 5 + r, cur.device) is not None  # the crops are really used
    for cfg in (make_cfg(), make_cfg(uniqueness=-1.0, c_corner=0.0, c_v=0.0, c_d=0.0)):
        fl_full, fl = optical_flow(prev, cur, cfg), optical_flow(prev, cur, cfg, roi=roi)
        dp_full, dp = disparity(left, right, cfg), disparity(left, right, cfg, roi=roi)
        for b, (x0, y0, x1, y1) in enumerate(roi.tolist()):
            inside = torch.zeros(h, w, dtype=torch.bool)
            inside[y0:y1, x0:x1] = True
            assert torch.equal(fl.flow_valid[b], fl_full.flow_valid[b] & inside)
            assert torch.equal(fl.flow[b][inside], fl_full.flow[b][inside])
            assert torch.equal(fl.var_flow[b][fl.flow_valid[b]], fl_full.var_flow[b][fl.flow_valid[b]])
            assert torch.equal(dp.disp_valid[b], dp_full.disp_valid[b] & inside)
            assert torch.equal(dp.disp[b][inside], dp_full.disp[b][inside])
            assert torch.equal(dp.var_disp[b][dp.disp_valid[b]], dp_full.var_disp[b][dp.disp_valid[b]])
        assert fl.flow_valid.any() and dp.disp_valid.any()


class TestMatch:
    def test_both_observations_of_a_frame(self):
        left, right = stereo_batch(8, 2, 17, 23)
        prev_left = torch.roll(left, 1, dims=-1)
        cfg = make_cfg()
        roi = torch.tensor([[3, 3, 15, 14], [0, 5, 23, 17]])
        out = match(prev_left, left, right, cfg, roi=roi)
        fl, dp = optical_flow(prev_left, left, cfg, roi), disparity(left, right, cfg, roi)
        for a, b in zip(out, (*fl, *dp)):
            assert torch.equal(a, b)
        with pytest.raises(MatchingInputError, match="prev_left"):
            match(prev_left[:1], left, right, cfg)


def test_equiangular_fit_recovers_a_v_shaped_minimum():
    from torchtrack.matching import _equiangular, _parabola

    delta = torch.tensor([-0.45, -0.3, 0.0, 0.1, 0.3, 0.45])
    lo, mid, hi = 7 * (1 + delta), 7 * delta.abs(), 7 * (1 - delta)
    torch.testing.assert_close(_equiangular(lo, mid, hi), delta)
    # the parabola pulls a V's vertex towards the integer (pixel-locking): 0.3 -> 0.21
    assert (_parabola(lo, mid, hi).abs() < delta.abs() - 0.02)[delta.abs() > 0.05].all()
    # a missing neighbour (window out of the image) gives no offset, as the parabola
    inf = torch.tensor([float("inf")])
    assert float(_equiangular(inf, torch.tensor([1.0]), torch.tensor([3.0]))) == 0.0


def _subpixel_pair(shift: float, h: int = 40, w: int = 80):
    """A smooth random texture and its copy shifted by a fractional ``shift`` (linear interpolation)."""
    rng = np.random.default_rng(5)
    base = rng.normal(0, 1, (h, w + 16))
    k = np.exp(-0.5 * (np.arange(-3, 4) / 1.2) ** 2)
    base = np.apply_along_axis(lambda r: np.convolve(r, k / k.sum(), "same"), 1, base)
    base = 128 + 60 * base / base.std()
    x = np.arange(w) + 8.0
    left = np.stack([np.interp(x - shift, np.arange(w + 16), row) for row in base])
    right = base[:, 8:8 + w]
    return (torch.from_numpy(left.astype(np.float32))[None], torch.from_numpy(right.astype(np.float32))[None])


def test_equiangular_disparity_has_less_pixel_locking():
    # left(x) = right(x - d) with d = 3.3: the parabola's estimate is pulled towards 3
    left, right = _subpixel_pair(3.3)
    bias = {}
    for fit in ("parabola", "equiangular"):
        res = disparity(left, right, make_cfg(disparity_subpixel=fit, uniqueness=-1.0))
        inner = res.disp_valid[0, 4:-4, 12:-12]
        bias[fit] = float((res.disp[0, 4:-4, 12:-12][inner] - 3.3).mean())
    assert bias["parabola"] < -0.03
    assert abs(bias["equiangular"]) < 0.5 * abs(bias["parabola"])


def test_search_range_scales_with_width():
    assert search_range(Config(), 320) == (128, 10)
    assert search_range(Config(), 384) == (154, 12)
    assert search_range(Config().replace(**{"matching.scale_with_width": False}), 640) == (128, 10)


def test_memory_stays_bounded_with_a_small_chunk():
    """A full cost volume here would be 2 x 160 x 256 x 241 floats (79 MiB); chunks of 4 need about 1.3 MiB each."""
    code = textwrap.dedent("""
        import resource, torch
        from torchtrack.config import Config
        from torchtrack.matching import disparity
        torch.set_num_threads(2)
        g = torch.Generator().manual_seed(0)
        left = torch.randint(0, 256, (2, 160, 256), generator=g).float()
        right = torch.roll(left, -5, dims=-1)
        cfg = Config().replace(**{"matching.chunk": 4, "matching.scale_with_width": False, "matching.d_max": 240})
        disparity(left[:1, :32], right[:1, :32], cfg)
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        disparity(left, right, cfg)
        print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
    grown_mib = float(out.stdout.split()[-1])
    assert grown_mib < 40, f"peak memory grew by {grown_mib:.0f} MiB"


def _padding_as_inf(best):
    """The streaming steps leave costs of windows reaching into the padding at >= _FAR / 2; the chunk steps, inf."""
    from torchtrack import matching as m

    return [torch.where(x >= m._FAR / 2, float("inf"), x) if x.is_floating_point() else x for x in best]


def test_streaming_step_equals_the_chunk_step():
    """The search step written for torch.compile, run eagerly here, gives the eager step's results."""
    from torchtrack import matching as m

    left, right = stereo_batch(9, 2, 17, 23)
    lf = left.flip(-1)
    rf, rf_far = (torch.nn.functional.pad(right.flip(-1), (0, 6), value=v) for v in (0.0, m._FAR))
    x0 = torch.zeros(2, dtype=torch.long)
    for chunk in (1, 4, 7):
        a = m._disparity_search(lf, rf, x0, 23, 6, 7, chunk)
        b = m._disparity_search(lf, rf_far, x0, 23, 6, 7, chunk, step=m._disparity_step_streaming)
        for x, y in zip(a, _padding_as_inf(b)):
            assert torch.equal(x, y)


def test_streaming_flow_row_equals_the_chunk_step():
    from torchtrack import matching as m

    prev, cur = flow_batch(2, 3, 19, 23)
    cf = cur.flip(-1, -2)
    pf, pf_far = (torch.nn.functional.pad(prev.flip(-1, -2), (2, 2, 2, 2), value=v) for v in (0.0, m._FAR))
    z = torch.zeros(3, dtype=torch.long)
    a = m._flow_search(cf, pf, z, z, 19, 23, 2, 7, 5)
    b = m._flow_search(cf, pf_far, z, z, 19, 23, 2, 7, 5, step=m._flow_row_streaming)
    for x, y in zip(a, _padding_as_inf(b)):
        assert torch.equal(x, y)


@pytest.mark.slow
def test_torch_compile_gives_the_same_result():
    left, right = stereo_batch(9, 2, 17, 23)
    eager = disparity(left, right, make_cfg())
    compiled = disparity(left, right, make_cfg(compile=True))
    for a, b in zip(eager, compiled):
        assert torch.equal(a, b)
    prev = torch.roll(left, (1, -1), dims=(1, 2))
    for a, b in zip(optical_flow(prev, left, make_cfg()), optical_flow(prev, left, make_cfg(compile=True))):
        assert torch.equal(a, b)
    roi = torch.tensor([[3, 2, 12, 11], [5, 4, 20, 16]])
    for a, b in zip(disparity(left, right, make_cfg(), roi), disparity(left, right, make_cfg(compile=True), roi)):
        assert torch.equal(a, b)
    small = {"tile_rows": 4, "tile_cols": 6, "flow_tile_rows": 4, "flow_tile_cols": 6,
             "tile_batch": 3}  # the last group padded to the compiled shape
    for a, b in zip(disparity(left, right, make_cfg(), roi), disparity(left, right, make_cfg(compile=True, **small),
                                                                       roi)):
        assert torch.equal(a, b)
    for a, b in zip(optical_flow(prev, left, make_cfg(), roi),
                    optical_flow(prev, left, make_cfg(compile=True, **small), roi)):
        assert torch.equal(a, b)


# ------------------------------------------------------------------ real images


def _read_grey(path):
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert img is not None, path
    return img


class TestRealImages:
    def test_tsukuba_disparity_is_mostly_right(self, data_root):
        import cv2
        import yaml

        scene = data_root / "middlebury-stereo" / "tsukuba"
        if not scene.is_dir():
            pytest.skip(f"{scene} not found")
        meta = yaml.safe_load((scene / "scene.yaml").read_text())
        gt = cv2.imread(str(scene / meta["gt"]), cv2.IMREAD_UNCHANGED).astype(np.float32) / meta["gt_scale"]
        left, right = (torch.from_numpy(_read_grey(scene / n)).float()[None] for n in ("left.png", "right.png"))
        res = disparity(left, right, Config())
        known = torch.from_numpy(gt > 0)
        valid = res.disp_valid[0] & known
        err = (res.disp[0] - torch.from_numpy(gt)).abs()[valid]
        # the target: StereoBM (blockSize 7, 64 disparities) has 72 % coverage, 9.1 % bad > 1 px
        assert valid.sum() / known.sum() > 0.9 * 0.72
        assert (err > 1).float().mean() < 0.091

    def test_rubberwhale_flow_is_mostly_right(self, data_root):
        scene = data_root / "middlebury-flow" / "RubberWhale"
        if not scene.is_dir():
            pytest.skip(f"{scene} not found")
        raw = np.fromfile(scene / "flow10.flo", dtype=np.float32)
        w, h = raw[1:3].view(np.int32)
        gt = raw[3:].reshape(h, w, 2)
        f10, f11 = (torch.from_numpy(_read_grey(scene / n)).float()[None] for n in ("frame10.png", "frame11.png"))
        res = optical_flow(f11, f10, Config())  # frame10's grid, pointing back: minus the ground truth
        known = torch.from_numpy((np.abs(gt) < 1e9).all(-1))
        valid = res.flow_valid[0] & known
        epe = (res.flow[0] + torch.from_numpy(gt)).norm(dim=-1)[valid]
        # the target: below Farneback's 0.36 px at 40 % coverage or more
        assert valid.sum() / known.sum() > 0.4
        assert epe.mean() < 0.36
