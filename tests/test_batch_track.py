"""batch_track end to end on small synthetic datasets (the demo scene, 3 frames at 160x120).

The tracker is run as few times as possible: one rendered dataset per session,
copied into the layouts each test needs, and one tracked output folder shared by
the read-only checks.
"""
from __future__ import annotations

import errno
import json
import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from torchtrack.cli import batch_track as bt
from torchtrack.cli.outputs import TracksError, TracksWriter, read_tracks, track_columns
from torchtrack.config import Config, load_config
from torchtrack.initialisation import size_of_stature
from torchtrack.runner import tracker_boxes
from torchtrack.state import STATE_NAMES
from torchtrack.tracker import Tracker

SIZE = (160, 120)  # the smallest size at which the demo's person starts (96x72 fails to start)
FRAMES = 3
FAST = ["--quiet", "--set", "candidates.max_candidates=4"]
K = 4


@pytest.fixture(scope="session")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="session")
def demo(cache) -> Path:
    return bt.demo_dataset(cache, size=SIZE, frames=FRAMES, progress=False)


def _layout(root: Path, demo: Path, names=("seq_a", "seq_b"), no_init=("seq_b",)) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copytree(demo, root / n)
        if n in no_init:
            (root / n / "init.yaml").unlink()
    return root


@pytest.fixture(scope="module")
def tracked(tmp_path_factory, demo):
    """One batch of three sequences tracked with all pictures: ``seq_a`` (init.yaml), ``seq_b``
    (none: initialised from motion) and ``bad``, whose frame 1 is corrupt."""
    base = tmp_path_factory.mktemp("tracked")
    data = _layout(base / "data", demo, names=("bad", "seq_a", "seq_b"))
    png = data / "bad" / "left" / "000001.png"
    png.write_bytes(png.read_bytes()[:64])  # header intact (the folder opens), image data cut
    out = base / "out"
    rc = bt.main([str(data), "--out", str(out), "--all-pictures", *FAST])
    return rc, data, out, png


def _partials(out: Path) -> list[Path]:
    return [p for p in out.iterdir() if p.name.startswith(".") and p.is_dir()] if out.exists() else []


class TestOutputs:
    def test_corrupt_frame_fails_that_sequence_only(self, tracked):
        rc, _, out, png = tracked
        assert rc == 1
        assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["seq_a", "seq_b"]
        assert _partials(out) == []
        (failure,) = json.loads((out / "failures.json").read_text())["failures"]
        assert failure["sequence"] == "bad" and failure["frame"] == 1
        assert str(png) in failure["error"] and "corrupt" in failure["error"]

    def test_csv_columns_and_rows(self, tracked):
        out = tracked[2]
        cfg = load_config()
        for name, targets in (("seq_a", [1]), ("seq_b", [bt.MOTION_TARGET])):
            t = read_tracks(out / name / "tracks.csv")
            assert t.columns == track_columns(cfg.state.free)
            assert t.columns[:15] == ("frame", "target", "candidate") + STATE_NAMES
            assert "var_ry" in t.columns and "var_rx" not in t.columns
            # one row per frame (1 .. T-1) x target x candidate slot
            assert len(t) == (FRAMES - 1) * len(targets) * K
            assert t.targets == targets
            assert sorted(set(t["frame"].tolist())) == list(range(1, FRAMES))
            assert sorted(set(t["candidate"].tolist())) == list(range(K))
            # exactly one reported candidate per frame and target
            for f in range(1, FRAMES):
                assert t["reported"][t["frame"] == f].sum() == len(targets)
            assert set(t["alive"].tolist()) <= {0, 1}
            frames, states = t.reported(targets[0])
            assert frames.tolist() == list(range(1, FRAMES)) and states.shape == (FRAMES - 1, 12)

    def test_summary_complete(self, tracked):
        _, data, out, _ = tracked
        s = json.loads((out / "seq_a" / "summary.json").read_text())
        for key in ("status", "sequence", "path", "size", "frames", "targets", "config", "timings", "fps",
                    "batch", "failures", "flags", "outputs", "versions", "command", "created"):
            assert key in s, key
        assert s["status"] == "complete"
        assert s["frames"] == {"total": FRAMES, "used": FRAMES, "rows": FRAMES - 1, "first_row": 1}
        assert s["targets"][0]["id"] == 1 and s["targets"][0]["init"] == "box"
        assert s["config"]["candidates"]["max_candidates"] == K
        assert set(s["timings"]) == {"read_s", "track_s", "write_s", "plots_s", "total_s"}
        assert s["batch"]["sequences"] == ["bad", "seq_a", "seq_b"]
        assert sum(s["flags"]["1"].values()) >= FRAMES - 1
        assert {"torchtrack", "torch", "numpy", "opencv"} <= set(s["versions"])
        b = json.loads((out / "seq_b" / "summary.json").read_text())
        size = {k: b["targets"][0].pop(k) for k in ("scale", "stature_m")}
        assert b["targets"] == [{"id": bt.MOTION_TARGET, "init": "motion", "box": None, "status": "tracked",
                                 "frame": None, "since": None, "reason": ""}]
        # The scenes' people are the model's own size (1.70 m): the measured scale within 5 %, and the
        # head-top height it stands for gives that scale back (init.head_exponent: a head scaled less).
        assert abs(size["scale"] - 1.0) < 0.05 and abs(size["stature_m"] - 1.7) < 0.05 * 1.7
        back = size_of_stature(torch.tensor([size["stature_m"]], dtype=torch.float64), Config().model,
                               Config().init.head_exponent)
        assert float(back) == pytest.approx(size["scale"], abs=1e-3)
        assert s["outcome"] == b["outcome"] == "tracked"
        assert set(s["source"]) == {"path", "calib", "init", "frames", "all"}
        assert s["source"]["path"] == str((data / "seq_a").resolve())

    def test_pictures(self, tracked):
        out = tracked[2]
        d = out / "seq_a"
        s = json.loads((d / "summary.json").read_text())
        assert s["outputs"]["pictures"] == ["criterion", "overlay", "topview"]
        pngs = sorted((d / "overlay").glob("*.png"))
        assert [p.name for p in pngs] == [f"{t:06d}.png" for t in range(1, FRAMES)]
        assert (d / s["outputs"]["video"]).stat().st_size > 0
        assert (d / "topview.png").stat().st_size > 0 and (d / "criterion.png").stat().st_size > 0

    def test_rerun_skips(self, tracked, capsys):
        _, data, out, _ = tracked
        before = (out / "seq_a" / "summary.json").stat().st_mtime_ns
        assert bt.main([str(data), "--out", str(out), "--all-pictures", *FAST]) == 1  # bad fails again
        assert (out / "seq_a" / "summary.json").stat().st_mtime_ns == before
        assert "0 sequence(s) tracked, 2 skipped, 1 failed" in capsys.readouterr().out

    def test_rerun_other_settings_warns_and_skips(self, tracked, capsys):
        _, data, out, _ = tracked
        assert bt.main([str(data / "seq_a"), "--out", str(out), *FAST, "--set", "ekf.acc_rot=0.02"]) == 0
        captured = capsys.readouterr()
        assert "another config" in captured.out and "use --force" in captured.out
        assert json.loads((out / "seq_a" / "summary.json").read_text())["config"]["ekf"]["acc_rot"] == 0.01

    def test_force_redoes(self, tracked):
        _, data, out, _ = tracked
        old = json.loads((out / "seq_a" / "summary.json").read_text())
        old_rows = read_tracks(out / "seq_a" / "tracks.csv")
        assert bt.main([str(data / "seq_a"), "--out", str(out), "--force", "--frames", "2", *FAST]) == 0
        new = json.loads((out / "seq_a" / "summary.json").read_text())
        assert new["outputs"]["pictures"] == [] and old["outputs"]["pictures"]
        new_rows = read_tracks(out / "seq_a" / "tracks.csv")
        assert new["frames"]["used"] == 2 and len(new_rows) == K
        # alone, the sequence gives the rows it gave in the batch of three (batch invariance)
        first = old_rows["frame"] == 1
        # The initial state (docs/method.md section 12): test_initialisation.py's rounding bound, about 1e-4 m and rad
        # (a mean over 2304 rays of up to 0.11 m and 100 roundings of the scene's 4 m); the
        # candidates are exact away from a tie of W_s(r_y) with the measured width.
        np.testing.assert_allclose(new_rows.state, old_rows.state[first], rtol=0, atol=2e-4)
        np.testing.assert_array_equal(new_rows["alive"], old_rows["alive"][first])
        assert not (out / "seq_a" / "overlay").exists()
        assert _partials(out) == []


def test_not_a_dataset_exit_2_writes_nothing(tmp_path, capsys):
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    out = tmp_path / "out"
    assert bt.main([str(tmp_path / "empty"), "--out", str(out), "--quiet"]) == 2
    assert "no dataset folder found" in capsys.readouterr().err
    assert not out.exists()
    assert bt.main([str(tmp_path / "missing"), "--out", str(out), "--quiet"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not out.exists()


def test_missing_calibration_fails_the_sequence(tmp_path, demo, capsys):
    data = _layout(tmp_path / "data", demo, names=("nocalib",), no_init=())
    (data / "nocalib" / "calib.yaml").unlink()
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), "--quiet"]) == 1
    assert "calib.yaml" in capsys.readouterr().err
    (failure,) = json.loads((out / "failures.json").read_text())["failures"]
    assert failure["sequence"] == "nocalib" and "calib.yaml" in failure["error"]
    assert [p.name for p in out.iterdir()] == ["failures.json"]


def test_unwritable_output_exit_2(tmp_path, demo, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert bt.main([str(demo), "--out", str(blocker / "out"), "--quiet"]) == 2
    assert "not writable" in capsys.readouterr().err
    assert bt.main([str(demo), "--out", str(blocker), "--quiet"]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert blocker.read_text() == ""


def test_bad_arguments_exit_2(tmp_path, demo, capsys):
    assert bt.main([str(demo), "--out", str(tmp_path / "o"), "--set", "ekf.acc_rt=1"]) == 2
    assert "acc_rt" in capsys.readouterr().err
    assert bt.main([str(demo), "--batch-size", "0"]) == 2
    assert bt.main([str(demo), "--size", "64x48", "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def _failing_update(monkeypatch, error: BaseException, at_call: int) -> None:
    original = Tracker.update
    calls = {"n": 0}

    def update(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == at_call:
            raise error
        return original(self, *a, **k)

    monkeypatch.setattr(Tracker, "update", update)


def test_interrupt_leaves_no_half_written_folder(tmp_path, demo, monkeypatch):
    out = tmp_path / "out"
    _failing_update(monkeypatch, KeyboardInterrupt(), at_call=3)  # after frame 1's rows are written
    assert bt.main([str(demo), "--out", str(out), "--overlay", *FAST]) == bt.EXIT_INTERRUPTED
    assert [p.name for p in out.iterdir()] == ["failures.json"]


def test_debris_of_a_killed_run_is_removed_by_the_next(tmp_path, demo):
    out = tmp_path / "out"
    (out / ".gone.4242.partial" / "overlay").mkdir(parents=True)   # a killed run's, of another sequence
    (out / ".failures.json.abc.tmp").write_text("{")
    (out / bt.LOCK).write_text("4242\n")                           # its lock file (the kernel freed the lock)
    assert bt.main([str(demo), "--out", str(out), *FAST]) == bt.EXIT_OK
    assert sorted(p.name for p in out.iterdir()) == sorted(["failures.json", demo.name])


def test_tracker_error_is_reported(tmp_path, demo, monkeypatch):
    out = tmp_path / "out"
    _failing_update(monkeypatch, RuntimeError("boom"), at_call=2)
    assert bt.main([str(demo), "--out", str(out), *FAST]) == 1
    (failure,) = json.loads((out / "failures.json").read_text())["failures"]
    assert "tracker error at frame 1" in failure["error"] and "boom" in failure["error"]
    assert str(demo) in failure["error"]
    assert not (out / demo.name).exists() and _partials(out) == []


def test_corrupt_frame_then_tracker_error_in_the_same_batch(tmp_path, demo, monkeypatch):
    """A sequence fails on its own corrupt frame 1, then the tracker raises on frame 2 of the same
    batch: the first failure is kept in failures.json (and the exit code) beside the batch's retry."""
    data = _layout(tmp_path / "data", demo, names=("bad", "seq_a"), no_init=())
    png = data / "bad" / "left" / "000001.png"
    png.write_bytes(png.read_bytes()[:64])
    out = tmp_path / "out"
    _failing_update(monkeypatch, RuntimeError("boom"), at_call=3)  # frame 2 of the batch of two
    assert bt.main([str(data), "--out", str(out), *FAST]) == 1
    (failure,) = json.loads((out / "failures.json").read_text())["failures"]
    assert failure["sequence"] == "bad" and failure["frame"] == 1 and "corrupt" in failure["error"]
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["seq_a"]   # tracked again alone
    assert _partials(out) == []


def test_demo_without_arguments(tmp_path, cache, demo, monkeypatch, capsys):
    monkeypatch.setenv("TORCHTRACK_CACHE", str(cache))
    monkeypatch.chdir(tmp_path)
    assert bt.main(["--size", f"{SIZE[0]}x{SIZE[1]}", "--frames", str(FRAMES), *FAST]) == 0
    out = tmp_path / "out" / "tracks" / demo.name
    assert json.loads((out / "summary.json").read_text())["outputs"]["pictures"] == ["criterion", "overlay",
                                                                                    "topview"]
    printed = capsys.readouterr().out
    assert "topview.png" in printed and "tracks.csv" in printed


def test_demo_cache_is_reused(cache, demo, monkeypatch):
    import torchtrack.cli.make_synthetic as synth_cli

    def no_render(*a, **k):
        raise AssertionError("rendered again")

    monkeypatch.setattr(synth_cli, "write_scenario", no_render)
    assert bt.demo_dataset(cache, size=SIZE, frames=FRAMES, progress=False) == demo


def test_tracker_boxes_are_inclusive():
    boxes = tracker_boxes([(10.0, 20.0, 30.0, 40.0), None, (1.5, 2.0, 7.5, 9.0)])
    assert boxes[0].tolist() == [10.0, 20.0, 29.0, 39.0]
    assert torch.isnan(boxes[1]).all()
    assert boxes[2].tolist() == [1.5, 2.0, 7.0, 8.0]
    assert tracker_boxes([None]) is None


def test_output_names_disambiguate():
    paths = [Path("a/x/seq"), Path("a/y/seq"), Path("b/other")]
    assert bt.output_names(paths) == ["x_seq", "y_seq", "other"]


def test_tracks_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "tracks.csv"
    free = ("ry", "tx", "ty", "tz")
    frames = {}
    with TracksWriter(path, free) as w:
        for f in (1, 2):
            data = dict(state=rng.normal(size=(2, 3, 12)).astype(np.float32),
                        cov=rng.random((2, 3, 8)).astype(np.float32), crit=rng.random((2, 3)),
                        alive=rng.random((2, 3)) > 0.5, rep=np.array([2, 0]),
                        n_obs=rng.integers(0, 500, (2, 3)), flags=["no_shape", ""])
            w.write(f, [4, 9], data["state"], data["cov"], data["crit"], data["alive"], data["rep"],
                    data["n_obs"], data["flags"], rng.integers(0, 4, (2, 3)))
            frames[f] = data
    t = read_tracks(path)
    assert len(t) == 2 * 2 * 3
    sel = (t["frame"] == 2) & (t["target"] == 9)
    np.testing.assert_array_equal(t.state[sel].astype(np.float32), frames[2]["state"][1])
    np.testing.assert_array_equal(t["var_tz_dot"][sel].astype(np.float32), frames[2]["cov"][1, :, 7])
    np.testing.assert_array_equal(t["criterion"][sel], frames[2]["crit"][1])
    np.testing.assert_array_equal(t["alive"][sel], frames[2]["alive"][1])
    assert t["reported"][sel].tolist() == [1, 0, 0]
    assert t["flags"][sel].tolist() == ["", "", ""]
    assert set(t["shape_reason"].tolist()) <= {0, 1, 2, 3}
    assert t.targets == [4, 9]


def test_tracks_reader_errors(tmp_path):
    p = tmp_path / "tracks.csv"
    p.write_text("frame,target\n1,2\n")
    with pytest.raises(TracksError, match="missing columns"):
        read_tracks(p)
    with pytest.raises(TracksError, match="cannot read"):
        read_tracks(tmp_path / "none.csv")


@pytest.mark.slow
def test_compile_gives_the_eager_tracks(tmp_path, demo):
    """``--compile`` (compiled search and region stages) tracks like the eager run."""
    data = _layout(tmp_path / "data", demo, names=("seq_a",), no_init=())
    runs = {}
    for name, extra in (("eager", []), ("compiled", ["--compile"])):
        out = tmp_path / name
        assert bt.main([str(data), "--out", str(out), *FAST, *extra]) == 0
        runs[name] = read_tracks(out / "seq_a" / "tracks.csv")
        summary = json.loads((out / "seq_a" / "summary.json").read_text())
        assert summary["config"]["matching"]["compile"] is bool(extra)
    a, b = runs["eager"], runs["compiled"]
    for col in ("alive", "reported", "candidate", "frame"):
        assert a[col].tolist() == b[col].tolist()
    np.testing.assert_allclose(b.reported(1)[1], a.reported(1)[1], rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------- one bad input must not stop a batch


def _failures(out: Path) -> dict:
    return json.loads((out / "failures.json").read_text())


@pytest.mark.parametrize("name, content, message", [
    ("calib.yaml", "# café\n".encode("latin-1"), r"calib\.yaml: not UTF-8 text \(byte 0xe9 at offset 5\)"),
    ("init.yaml", b"\xff\xfe binary", r"init\.yaml: not UTF-8 text \(byte 0xff at offset 0\)"),
    ("meta.yaml", b"scenario: caf\xe9\n", r"meta\.yaml: not UTF-8 text \(byte 0xe9 at offset 13\)"),
    ("gt/states.csv", b"frame,person\xe9\n", r"states\.csv: not UTF-8 text \(byte 0xe9 at offset 12\)"),
])
def test_non_utf8_file_fails_that_sequence_only(tmp_path, demo, capsys, name, content, message):
    data = _layout(tmp_path / "data", demo, names=("bad", "seq_a"), no_init=())
    (data / "bad" / name).write_bytes(content)
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_FAILED
    import re
    assert re.search(r"FAILED bad: .*" + message, capsys.readouterr().err)
    (failure,) = _failures(out)["failures"]
    assert failure["sequence"] == "bad" and re.search(message, failure["error"])
    assert (out / "seq_a" / "summary.json").exists() and _partials(out) == []


def test_unreadable_left_folder_fails_that_sequence_only(tmp_path, demo, capsys, monkeypatch):
    data = _layout(tmp_path / "data", demo, names=("bad", "seq_a"), no_init=())
    # As root the permission bits do not stop a read: the folder's listing is made to fail.
    real = Path.iterdir

    def iterdir(self):
        if self == data / "bad" / "left":
            raise PermissionError(13, "Permission denied", str(self))
        return real(self)

    monkeypatch.setattr(Path, "iterdir", iterdir)
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_FAILED
    assert f"{data / 'bad' / 'left'}: cannot list the folder (Permission denied)" in capsys.readouterr().err
    assert [f["sequence"] for f in _failures(out)["failures"]] == ["bad"]
    assert (out / "seq_a" / "summary.json").exists()


@pytest.mark.parametrize("kind, message", [
    ("folder", "is a folder, not a config file"),
    ("png", "a PNG image, not a YAML config file"),
    ("latin-1", "not UTF-8 text (byte 0xe9 at offset 23)"),
    ("binary", "not UTF-8 text (byte 0x80 at offset 128)"),
])
def test_config_that_is_not_a_config_file_is_a_clear_error(tmp_path, demo, capsys, kind, message):
    path = tmp_path / "cfg.yaml"
    if kind == "folder":
        path.mkdir()
    elif kind == "png":
        path.write_bytes((demo / "left" / "000000.png").read_bytes())
    elif kind == "latin-1":
        path.write_bytes("ekf:\n  acc_rot: 0.02 # é\n".encode("latin-1"))
    else:
        path.write_bytes(bytes(range(256)))
    out = tmp_path / "out"
    assert bt.main([str(demo), "--out", str(out), "--config", str(path), *FAST]) == bt.EXIT_USAGE
    err = capsys.readouterr().err
    assert f"error: {path}: " in err and message in err and "Traceback" not in err
    assert not out.exists()


def _enospc(*_a, **_k):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@pytest.mark.parametrize("where", ["rows", "summary"])
def test_disk_full_fails_that_sequence_only_and_leaves_no_debris(tmp_path, demo, capsys, monkeypatch, where):
    data = _layout(tmp_path / "data", demo, names=("seq_a", "seq_b"), no_init=())
    out = tmp_path / "out"
    if where == "rows":
        real = bt.TracksWriter.write
        monkeypatch.setattr(bt.TracksWriter, "write", lambda self, *a, **k: _enospc() if ".seq_b." in str(self.path)
                            else real(self, *a, **k))
    else:
        real = bt.atomic_write_json
        monkeypatch.setattr(bt, "atomic_write_json", lambda path, data: _enospc() if ".seq_b." in str(path)
                            else real(path, data))
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_FAILED
    err = capsys.readouterr().err
    assert f"FAILED seq_b: {data / 'seq_b'}: the results could not be written to {out / 'seq_b'}: " \
           f"No space left on device (ENOSPC)" in err
    assert "Traceback" not in err
    (failure,) = _failures(out)["failures"]
    assert failure["sequence"] == "seq_b" and "ENOSPC" in failure["error"]
    assert sorted(p.name for p in out.iterdir()) == ["failures.json", "seq_a"]   # seq_a kept, nothing else
    monkeypatch.undo()
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_OK   # the next run is not tripped
    assert "1 sequence(s) tracked, 1 skipped, 0 failed" in capsys.readouterr().out


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs (mounting needs the right to: skipped elsewhere)."""
    import subprocess

    mnt = tmp_path / "disk"
    mnt.mkdir()
    if not hasattr(os, "geteuid") or os.geteuid() != 0 or subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True).returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root and the right to mount)")
    yield mnt
    subprocess.run(["umount", str(mnt)], capture_output=True)


def test_full_tmpfs_keeps_what_is_finished_and_the_rerun_completes(tmp_path, demo, small_disk, capsys):
    data = _layout(tmp_path / "data", demo, names=("seq_a", "seq_b", "seq_c"), no_init=())
    out = small_disk / "out"
    out.mkdir()
    filler = small_disk / "filler"
    with open(filler, "wb") as f:  # leave about 16 KiB: less than three sequences' results
        f.write(b"\0" * (shutil.disk_usage(small_disk).free - 16 * 1024))
    rc = bt.main([str(data), "--out", str(out), *FAST])
    captured = capsys.readouterr()
    assert rc == bt.EXIT_FAILED and "Traceback" not in captured.err
    assert "No space left on device (ENOSPC)" in captured.err
    assert _partials(out) == [] and not list(out.glob(".*.tmp"))
    for d in (p for p in out.iterdir() if p.is_dir()):   # what is there is complete
        assert json.loads((d / "summary.json").read_text())["status"] == "complete"
        read_tracks(d / "tracks.csv")
    filler.unlink()
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_OK
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["seq_a", "seq_b", "seq_c"]


_HOLDER = r"""
import pathlib, sys, time
from torchtrack.cli import batch_track as bt
from torchtrack.tracker import Tracker
ready, go = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
original, calls = Tracker.update, [0]
def update(self, *a, **k):
    calls[0] += 1
    if calls[0] == 2:          # frame 1: rows are about to be written into the .partial folder
        ready.touch()
        t0 = time.time()
        while not go.exists() and time.time() - t0 < 120:
            time.sleep(0.05)
    return original(self, *a, **k)
Tracker.update = update
sys.exit(bt.main(sys.argv[3:]))
"""


def test_two_runs_into_one_output_folder(tmp_path, demo):
    """Two real processes: the second is refused while the first runs, and the first finishes."""
    import subprocess
    import sys
    import time

    out, ready, go = tmp_path / "out", tmp_path / "ready", tmp_path / "go"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    first = subprocess.Popen([sys.executable, "-c", _HOLDER, str(ready), str(go), str(demo), "--out", str(out),
                              *FAST], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.time()
        while not ready.exists():
            assert first.poll() is None, first.communicate()
            assert time.time() - t0 < 120, "the first run did not start"
            time.sleep(0.05)
        partials = _partials(out)
        assert len(partials) == 1   # the first run's unfinished folder
        second = subprocess.run([sys.executable, str(Path(bt.__file__).resolve().parents[2] / "scripts" /
                                                     "batch_track.py"), str(demo), "--out", str(out), *FAST],
                                env=env, capture_output=True, text=True, timeout=120)
        assert second.returncode == bt.EXIT_USAGE
        assert f"{out} is in use by another run (pid {first.pid})" in second.stderr
        assert _partials(out) == partials   # untouched
    finally:
        go.touch()
        stdout, stderr = first.communicate(timeout=120)
    assert first.returncode == bt.EXIT_OK, stderr
    assert json.loads((out / demo.name / "summary.json").read_text())["status"] == "complete"
    assert not (out / bt.LOCK).exists() and _partials(out) == []
    # Free again: a third run gets the folder.
    assert bt.main([str(demo), "--out", str(out), *FAST]) == bt.EXIT_OK


# ---------------------------------------------------------------- nothing passes for a result that is not one


def test_result_of_another_source_with_the_same_name_is_not_taken_as_finished(tmp_path, demo, capsys):
    one = _layout(tmp_path / "one", demo, names=("walk",), no_init=())
    two = _layout(tmp_path / "two", demo, names=("walk",), no_init=())
    calib = (two / "walk" / "calib.yaml")
    calib.write_text(calib.read_text().replace("baseline: 0.12", "baseline: 0.15"))
    out = tmp_path / "out"
    assert bt.main([str(one / "walk"), "--out", str(out), *FAST]) == bt.EXIT_OK
    before = (out / "walk" / "summary.json").read_text()
    assert bt.main([str(two / "walk"), "--out", str(out), *FAST]) == bt.EXIT_FAILED
    err = capsys.readouterr().err
    assert f"{out / 'walk'} holds the results of another source than {two / 'walk'}" in err
    assert "another dataset folder" in err and "its calibration differs" in err and "--force" in err
    assert (out / "walk" / "summary.json").read_text() == before   # neither skipped nor replaced
    # The same data moved elsewhere is the same source: skipped as finished.
    shutil.move(str(one), str(tmp_path / "moved"))
    assert bt.main([str(tmp_path / "moved" / "walk"), "--out", str(out), *FAST]) == bt.EXIT_OK
    assert "0 sequence(s) tracked, 1 skipped" in capsys.readouterr().out


def test_same_dataset_given_twice_is_tracked_once(tmp_path, demo, capsys):
    data = _layout(tmp_path / "data", demo, names=("seq_a",), no_init=())
    os.symlink(data, tmp_path / "link")
    out = tmp_path / "out"
    again = [str(data), str(data) + "/", str(data / ".." / "data"), str(tmp_path / "link"),
             str(data / "seq_a")]
    assert bt.main([*again, "--out", str(out), *FAST, "--set", "ekf.acc_rot=1e-3"]) == bt.EXIT_OK
    assert "1 sequence(s) tracked, 0 skipped, 0 failed" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["failures.json", "seq_a"]
    assert json.loads((out / "seq_a" / "summary.json").read_text())["config"]["ekf"]["acc_rot"] == 0.001


def test_implausible_calibration_fails_that_sequence_naming_the_value(tmp_path, demo, capsys):
    data = _layout(tmp_path / "data", demo, names=("tilted",), no_init=())
    (data / "tilted" / "calib.yaml").write_text(
        "f: 150.0\ncx: 79.5\ncy: 59.5\nbaseline: 0.12\ncamera_height: 1.2\ncamera_tilt_deg: 90\n")
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_FAILED
    assert "calib.yaml: camera_tilt_deg 90 is outside -60..60 degrees" in capsys.readouterr().err


def test_memory_needs_are_checked_before_tracking(tmp_path, demo, capsys, monkeypatch):
    monkeypatch.setattr(bt, "_available_memory", lambda device: 1 << 20)  # 1 MiB
    out = tmp_path / "out"
    assert bt.main([str(demo), "--out", str(out), *FAST]) == bt.EXIT_USAGE
    err = capsys.readouterr().err
    assert "needs at least" in err and "GiB are available" in err and "--batch-size" in err
    assert not (out / demo.name).exists() and _partials(out) == []
    w, h = SIZE
    assert bt.memory_needed(1, 1, K, SIZE) >= K * w * h * 5


# ---------------------------------------------------------------- failed to start, lost


def test_target_with_no_valid_observation_fails_to_start(tmp_path, capsys):
    """Flat black frames: the initialisation measures nothing; no track starts and no state is invented."""
    from torchtrack.io import Calibration, Frame, write_dataset

    w, h = SIZE
    black = np.zeros((h, w), np.uint8)
    calib = Calibration.from_height_tilt(150.0, 79.5, 59.5, 0.12, height=1.2, tilt_rad=0.07)
    data = tmp_path / "data"
    write_dataset(data / "black", [Frame(black, black) for _ in range(FRAMES)], calib, init={1: (60, 20, 90, 110)})
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_NOT_STARTED
    captured = capsys.readouterr()
    assert "FAILED TO START black target 1: failed to start: no valid observation of the target at " \
           "initialisation" in captured.err
    assert "1 failed to start" in captured.out
    s = json.loads((out / "black" / "summary.json").read_text())
    assert s["outcome"] == "failed_to_start"
    assert s["targets"][0]["status"] == "failed_to_start" and s["targets"][0]["frame"] == 1
    assert len(read_tracks(out / "black" / "tracks.csv")) == 0   # no invented state
    f = _failures(out)
    assert f["failures"] == [] and f["counts"]["targets_failed_to_start"] == 1
    (entry,) = f["targets"]
    assert (entry["sequence"], entry["target"], entry["status"]) == ("black", 1, "failed_to_start")
    # A rerun skips it and still says so.
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_NOT_STARTED
    assert _failures(out)["targets"][0]["already_finished"] is True


def test_target_unobserved_for_longer_than_lost_after_is_lost(tmp_path, cache, capsys):
    src = bt.demo_dataset(cache, size=SIZE, frames=6, progress=False)
    data = tmp_path / "data"
    shutil.copytree(src, data / "dark")
    w, h = SIZE
    for t in (3, 4, 5):  # the lights go out after frame 2
        for side in ("left", "right"):
            cv2.imwrite(str(data / "dark" / side / f"{t:06d}.png"), np.zeros((h, w), np.uint8))
    out = tmp_path / "out"
    assert bt.main([str(data), "--out", str(out), *FAST, "--set", "candidates.lost_after=2"]) == bt.EXIT_LOST
    captured = capsys.readouterr()
    assert "LOST dark target 1: lost at frame 5: no observation of its reported candidate for more than 2 " \
           "frames in a row (from frame 3" in captured.err
    s = json.loads((out / "dark" / "summary.json").read_text())
    assert s["outcome"] == "lost"
    assert {k: s["targets"][0][k] for k in ("status", "frame", "since")} == {"status": "lost", "frame": 5,
                                                                             "since": 3}
    assert _failures(out)["targets"][0]["status"] == "lost"
    # With the default (50 frames) the same sequence is tracked.
    assert bt.main([str(data), "--out", str(tmp_path / "out2"), *FAST]) == bt.EXIT_OK


def test_exit_codes_are_distinct():
    codes = [bt.EXIT_OK, bt.EXIT_FAILED, bt.EXIT_USAGE, bt.EXIT_LOST, bt.EXIT_NOT_STARTED, bt.EXIT_INTERRUPTED]
    assert len(set(codes)) == len(codes)
