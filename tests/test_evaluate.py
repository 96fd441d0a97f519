"""evaluate on a tiny synthetic dataset (the demo scene, 4 frames at 160x120) tracked by batch_track.

The dataset is rendered and tracked once per module; the sweep (one more tracking pass)
once; the ablations (three more) only in the slow test.
"""
from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from torchtrack.cli import batch_track as bt
from torchtrack.cli import evaluate as ev
from torchtrack.config import load_config
from torchtrack.metrics import track_metrics
from torchtrack.io import read_dataset
from torchtrack.state import STATE_NAMES
from torchtrack.tracker import FrameOutput

SIZE = (160, 120)  # the smallest where the demo person initialises
FRAMES = 4
K = 4
FAST = ["--quiet", "--set", f"candidates.max_candidates={K}"]


@pytest.fixture(scope="module")
def tracked(tmp_path_factory):
    """``data/demo`` (with gt/) and its batch_track results ``out/demo``."""
    base = tmp_path_factory.mktemp("evaluate")
    demo = bt.demo_dataset(base / "cache", size=SIZE, frames=FRAMES, progress=False)
    data = base / "data"
    data.mkdir()
    shutil.copytree(demo, data / "demo")
    out = base / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == 0
    return base, data, out


@pytest.fixture(scope="module")
def evaluated(tracked):
    base, data, out = tracked
    js, rep = base / "eval.json", base / "report"
    rc = ev.main([str(out), "--data", str(data), "--json", str(js), "--report", str(rep), "--sweep", "--quiet"])
    assert rc == 0
    return json.loads(js.read_text()), rep


def _independent(tracks_csv: Path, gt: np.ndarray, skip: int) -> dict:
    """Figures recomputed from the CSV rows and the truth without the evaluate module."""
    by_frame: dict[int, dict[int, tuple]] = {}
    with open(tracks_csv, newline="") as f:
        for row in csv.DictReader(f):
            state = np.array([float(row[n]) for n in STATE_NAMES])
            by_frame.setdefault(int(row["frame"]), {})[int(row["candidate"])] = (
                state, row["alive"] == "1", row["reported"] == "1")
    frames = sorted(by_frame)
    cand = np.array([[by_frame[t][k][0] for k in range(K)] for t in frames])
    alive = np.array([[by_frame[t][k][1] for k in range(K)] for t in frames])
    reported = np.array([next(k for k in range(K) if by_frame[t][k][2]) for t in frames])
    est = cand[np.arange(len(frames)), reported]
    return track_metrics(est, gt[frames], candidates=cand, alive=alive, reported=reported, skip=skip,
                         frames=np.array(frames))


class TestReport:
    def test_json_keys(self, evaluated):
        report, _ = evaluated
        for key in ("results", "datasets", "sequences", "overall", "per_frame", "sweep", "command"):
            assert key in report
        assert list(report["sequences"]) == ["demo"]
        for m in (report["overall"], report["sequences"]["demo"], report["sequences"]["demo"]["targets"]["1"]):
            for key in ev.METRIC_KEYS:
                assert key in m
        assert report["sequences"]["demo"]["targets"]["1"]["person"] == 1
        per = report["per_frame"]["demo/1"]
        assert per["frames"] == list(range(1, FRAMES))
        assert len(per["position_error_m"]) == len(per["heading_error_deg"]) == FRAMES - 1
        assert "ablations" not in report

    def test_report_files(self, evaluated):
        _, rep = evaluated
        text = (rep / "report.md").read_text()
        assert "scripts/batch_track.py" in text and "scripts/evaluate.py" in text
        assert "scripts/make_synthetic.py --scenario demo" in text
        for png in ("errors.png", "sweep.png"):
            assert (rep / png).stat().st_size > 1000
            assert f"({png})" in text
        assert "| t_T | E_n | E_p |" in text and "**overall**" in text

    def test_metrics_equal_independent_recomputation(self, tracked, evaluated):
        report, _ = evaluated
        _, data, out = tracked
        gt = read_dataset(data / "demo").truth_states()[1]
        skip = load_config().candidates.elim_frames
        want = _independent(out / "demo" / "tracks.csv", gt, skip)
        got = report["sequences"]["demo"]
        for key in ("frames", "rmse_m", "max_error_m", "heading_median_deg", "survival"):
            assert got[key] == pytest.approx(want[key], rel=1e-9, abs=1e-12), key
        for key in ("correct_share", "candidate_choice", "lost_share"):
            if math.isnan(want[key]):
                assert got[key] is None, key
            else:
                assert got[key] == pytest.approx(want[key]), key
        assert got["track_failure"] == want["track_failure"]
        assert got["failure_frame"] == want["failure_frame"]
        assert report["overall"]["rmse_m"] == pytest.approx(want["rmse_m"], rel=1e-9)

    def test_sweep_is_monotone(self, evaluated):
        sw = evaluated[0]["sweep"]
        assert sw["t_T"] == pytest.approx([0.05 * i for i in range(1, 20)])
        e_n, e_p = np.array(sw["E_n"], dtype=float), np.array(sw["E_p"], dtype=float)
        assert np.isfinite(e_n).all() and np.isfinite(e_p).all()
        assert ((0 <= e_n) & (e_n <= 1)).all() and ((0 <= e_p) & (e_p <= 1)).all()
        assert (np.diff(e_n) <= 0).all(), e_n   # a higher threshold takes fewer pixels as target
        assert (np.diff(e_p) >= 0).all(), e_p
        assert sw["pixels"]["target"] > 0 and sw["pixels"]["background"] > 0
        # The sweep's tracking pass reproduces the results.
        assert sw["max_position_difference_m"] < 1e-4


def test_posterior_threshold_is_the_region():
    """``posterior_image > t_T`` is ``region_mask``: the sweep thresholds what the tracker used."""
    g = torch.Generator().manual_seed(0)
    B, Kk, hc, wc, H, W = 2, 3, 5, 6, 8, 9
    post = torch.rand(B, Kk, hc, wc, generator=g, dtype=torch.float64)
    post[:, :, 0, :2] = math.nan  # not evaluated there
    x0 = torch.tensor([[0, 1, 2], [3, 2, 3]])  # windows inside the image, as the tracker places them
    y0 = torch.tensor([[0, 3, 1], [2, 0, 3]])
    z = torch.zeros(B, Kk)
    out = FrameOutput(state=torch.zeros(B, Kk, 12), cov=z, criterion=z, alive=z.bool(),
                      reported=torch.tensor([1, 2]), flags=torch.zeros(B), shape_reason=z, n_obs=z,
                      region=torch.nan_to_num(post, nan=0.0) > 0.5, window_x0=x0, window_y0=y0,
                      shape_obs=torch.zeros(B, Kk, 3), posterior=post)
    img = ev.posterior_image(out, (H, W))
    assert torch.equal(img > 0.5, out.region_mask((H, W)))
    expected = torch.full((B, H, W), math.nan, dtype=post.dtype)
    for b in range(B):
        k = int(out.reported[b])
        for i in range(hc):
            for j in range(wc):
                v, u = int(y0[b, k]) + i, int(x0[b, k]) + j
                if v < H and u < W and math.isfinite(post[b, k, i, j]):
                    expected[b, v, u] = post[b, k, i, j]
    assert torch.equal(img.nan_to_num(-1.0), expected.nan_to_num(-1.0))


def test_region_errors_counts():
    post = np.array([[np.nan, 0.9, 0.6], [0.1, 0.4, np.nan]])
    target = np.array([[True, True, False], [False, True, True]])
    c = ev.region_errors(post, target, [0.3, 0.5, 0.95])
    assert c["background"] == 2 and c["target"] == 4  # background in the window; all the target
    assert c["fp"].tolist() == [1, 1, 0]               # 0.6 (background) above 0.3 and 0.5
    assert c["fn"].tolist() == [2, 3, 4]               # NaN target pixels always missed


# ---------------------------------------------------------------- bad inputs


def _fails(argv, capsys, *needles) -> str:
    assert ev.main(argv) == ev.EXIT_USAGE
    err = capsys.readouterr().err
    for n in needles:
        assert str(n) in err, err
    return err


def test_missing_results_folder(tmp_path, tracked, capsys):
    _fails([str(tmp_path / "nope"), "--data", str(tracked[1])], capsys, tmp_path / "nope", "does not exist")


def test_not_batch_track_output(tmp_path, tracked, capsys):
    (tmp_path / "res" / "demo").mkdir(parents=True)
    _fails([str(tmp_path / "res"), "--data", str(tracked[1])], capsys, tmp_path / "res", "not batch_track output")


def test_dataset_without_gt(tmp_path, tracked, capsys):
    _, data, out = tracked
    shutil.copytree(data / "demo", tmp_path / "demo")
    shutil.rmtree(tmp_path / "demo" / "gt")
    _fails([str(out), "--data", str(tmp_path / "demo")], capsys, tmp_path / "demo", "no gt/")


def test_sequence_names_do_not_match(tmp_path, tracked, capsys):
    _, data, out = tracked
    shutil.copytree(data / "demo", tmp_path / "other")
    _fails([str(out), "--data", str(tmp_path / "other")], capsys, tmp_path / "other", "'other'", out)


def test_results_of_another_dataset_of_the_same_name_are_refused(tmp_path, tracked, capsys):
    _, data, out = tracked
    other = tmp_path / "data2"
    shutil.copytree(data / "demo", other / "demo")
    init = other / "demo" / "init.yaml"
    init.write_text(init.read_text().replace("- id: 1", "- id: 1", 1) + "- id: 7\n  box: [0, 0, 10, 10]\n")
    err = _fails([str(out), "--data", str(other)], capsys, out / "demo", f"not of {other / 'demo'}")
    assert "its targets (init.yaml) differ" in err
    # The dataset they were made from, moved: still theirs.
    moved = tmp_path / "moved"
    shutil.copytree(data / "demo", moved / "demo")
    assert ev.main([str(out), "--data", str(moved), "--quiet"]) == 0


def test_not_a_dataset(tmp_path, tracked, capsys):
    (tmp_path / "empty").mkdir()
    _fails([str(tracked[2]), "--data", str(tmp_path / "empty")], capsys, tmp_path / "empty")


@pytest.mark.slow
def test_ablations(tracked, tmp_path):
    _, data, out = tracked
    js = tmp_path / "eval.json"
    assert ev.main([str(out), "--data", str(data), "--ablations", "--json", str(js),
                    "--report", str(tmp_path / "rep"), "--quiet"]) == 0
    report = json.loads(js.read_text())
    ab = report["ablations"]
    assert list(ab) == ["full", "no_shape", "flow_only", "depth_only"]
    assert ab["no_shape"]["overrides"] == {"ekf.use_shape": False}
    assert ab["flow_only"]["overrides"] == {"region.cues": "flow"}
    assert ab["depth_only"]["overrides"] == {"region.cues": "disparity"}
    assert ab["full"]["overall"] == report["overall"]
    for v in ab.values():
        for key in ev.METRIC_KEYS:
            assert key in v["overall"]
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "disparity-only region" in text and (tmp_path / "rep" / "ablations.png").exists()
