"""batch_track --engine ray on a Ray instance of the tests' own (2 CPUs), against the local engine.

The oracle is the local engine on the same sequences: the demo scene at 160x120, long (8 frames)
and short (3 frames) copies, one of them with a corrupt frame in the middle. Batches of two, so
that a short sequence finishes while its batch-mate is still tracked: the moment at which a
worker is killed, and a driver.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from torchtrack.cli import batch_track as bt  # noqa: E402
from torchtrack.cli.engine_ray import RayEngine  # noqa: E402

SIZE = (160, 120)
LONG, SHORT = 8, 3
FAST = ["--quiet", "--batch-size", "2", "--topview", "--set", "candidates.max_candidates=4"]
RAY = ["--engine", "ray", "--workers", "2"]
# In batch order (find_datasets sorts): [a_long, b_short], [c_bad, d_short], [e_long].
NAMES = ("a_long", "b_short", "c_bad", "d_short", "e_long")
BAD_FRAME = 4
# What differs between two runs of the same work: when and how fast it ran (with the batch's
# fps_aggregate), and the command line.
VOLATILE = ("timings", "fps", "created", "command")


@pytest.fixture(scope="module")
def cluster():
    """A Ray instance of this module's own, stopped at the end."""
    ray.init(num_cpus=2, include_dashboard=False, logging_level="warning")
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    cache = tmp_path_factory.mktemp("cache")
    demo = bt.demo_dataset(cache, size=SIZE, frames=LONG, progress=False)
    root = tmp_path_factory.mktemp("data")
    for name in NAMES:
        shutil.copytree(demo, root / name)
        if name.endswith("short"):
            shutil.rmtree(root / name / "gt")
            for side in ("left", "right"):
                for t in range(SHORT, LONG):
                    (root / name / side / f"{t:06d}.png").unlink()
    (root / "d_short" / "init.yaml").unlink()   # a target started from motion
    png = root / "c_bad" / "left" / f"{BAD_FRAME:06d}.png"
    png.write_bytes(png.read_bytes()[:64])     # the folder opens; frame 4 is corrupt
    return root


@pytest.fixture(scope="module")
def local(tmp_path_factory, data) -> Path:
    """The oracle: the local engine's results."""
    out = tmp_path_factory.mktemp("local") / "out"
    assert bt.main([str(data), "--out", str(out), *FAST]) == bt.EXIT_FAILED   # c_bad fails
    return out


@pytest.fixture(scope="module")
def on_ray(tmp_path_factory, cluster, data):
    """The same sequences under --engine ray: ``(exit code, out, engine)``."""
    out = tmp_path_factory.mktemp("ray") / "out"
    engine = RayEngine(workers=2, quiet=True)
    rc = bt.main([str(data), "--out", str(out), *FAST, *RAY], engine=engine)
    return rc, out, engine


def _summary(out: Path, name: str, drop=()) -> dict:
    s = json.loads((out / name / "summary.json").read_text())
    for key in (*VOLATILE, *drop):
        s.pop(key)
    s.get("batch", {}).pop("fps_aggregate", None)
    return s


def _results(out: Path) -> list[str]:
    return sorted(p.name for p in out.iterdir() if not p.name.startswith("."))


def assert_same_results(out: Path, local: Path, drop=()) -> None:
    """``out`` holds the sequences, tracks, summaries and failures of the local engine's ``local``."""
    assert _results(out) == _results(local) == ["a_long", "b_short", "d_short", "e_long", "failures.json"]
    for name in ("a_long", "b_short", "d_short", "e_long"):
        # Byte for byte: the batches are formed as in the local engine and a sequence's rows do
        # not depend on its batch-mates (a rerun batch holds fewer); checked, not assumed.
        assert (out / name / "tracks.csv").read_bytes() == (local / name / "tracks.csv").read_bytes(), name
        assert _summary(out, name, drop) == _summary(local, name, drop), name
    failures, expected = (json.loads((o / "failures.json").read_text()) for o in (out, local))
    assert failures["failures"] == expected["failures"] and failures["counts"] == expected["counts"]
    (bad,) = failures["failures"]
    assert bad["sequence"] == "c_bad" and bad["frame"] == BAD_FRAME and "corrupt" in bad["error"]
    assert [p for p in out.iterdir() if p.name.startswith(".")] == []   # no debris, no lock


def _workers_released(timeout: float = 10.0) -> bool:
    """The run's workers are gone: every CPU of the instance is free again."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if ray.available_resources().get("CPU", 0) == 2:
            return True
        time.sleep(0.1)
    return False


def test_results_equal_the_local_engine(on_ray, local):
    rc, out, engine = on_ray
    assert rc == bt.EXIT_FAILED
    assert_same_results(out, local)
    # Every batch went to a worker, and both workers took part; then they were stopped.
    assert sorted(b["sequences"] for b in engine.batches) == [1, 2, 2]
    assert len({b["pid"] for b in engine.batches}) == 2 and len(engine.started) == 2
    assert _workers_released()


def test_finished_sequences_are_not_sent_to_a_worker(on_ray, data, tmp_path):
    _, out, _ = on_ray
    shutil.copytree(out, tmp_path / "out")
    before = {n: (tmp_path / "out" / n / "summary.json").stat().st_mtime_ns for n in ("a_long", "e_long")}
    engine = RayEngine(workers=2, quiet=True)
    assert bt.main([str(data / "a_long"), str(data / "e_long"), "--out", str(tmp_path / "out"), *FAST, *RAY],
                   engine=engine) == bt.EXIT_OK
    assert engine.batches == [] and engine.startup_s is None   # no worker was even started
    assert {n: (tmp_path / "out" / n / "summary.json").stat().st_mtime_ns for n in before} == before


def _pids_of_workers() -> set[int]:
    pids = set()
    for d in Path("/proc").iterdir():
        try:
            if d.name.isdigit() and (d / "cmdline").read_bytes().startswith(b"ray::TrackWorker"):
                pids.add(int(d.name))
        except OSError:
            pass
    return pids


def _holds_file_under(pid: int, prefix: str) -> bool:
    try:
        return any(os.readlink(fd).startswith(prefix) for fd in Path(f"/proc/{pid}/fd").iterdir())
    except OSError:
        return False


def _wait_for(condition, timeout: float, what: str) -> None:
    t0 = time.monotonic()
    while not condition():
        assert time.monotonic() - t0 < timeout, f"timed out waiting for {what}"
        time.sleep(0.01)


def test_killed_worker_gives_complete_results(on_ray, data, local, tmp_path):
    """--force over finished results; the worker tracking a_long is killed (SIGKILL) once its
    batch-mate b_short is in place: a new worker takes its place, the batch runs again without b_short."""
    _, finished, _ = on_ray
    out = tmp_path / "out"
    shutil.copytree(finished, out)
    old = {n: (out / n).stat().st_ino for n in ("a_long", "b_short", "d_short", "e_long")}
    killed: dict = {}

    def kill_a_long_worker() -> None:
        # The limit guards against a hang; it is not a speed test: on a 2-core machine busy with
        # other work, starting ray and tracking b_short took more than 120 s.
        _wait_for(lambda: (out / "b_short").exists() and (out / "b_short").stat().st_ino != old["b_short"],
                  600, "b_short to be done")
        killed["b_short"] = (out / "b_short").stat().st_ino
        pid = next(p for p in _pids_of_workers() if _holds_file_under(p, f"{out}/.a_long."))
        os.kill(pid, signal.SIGKILL)
        killed["pid"] = pid

    killer = threading.Thread(target=kill_a_long_worker, daemon=True)
    killer.start()
    engine = RayEngine(workers=2, quiet=True)
    rc = bt.main([str(data), "--out", str(out), "--force", *FAST, *RAY], engine=engine)
    killer.join(timeout=5)
    assert "pid" in killed, "the worker was not killed while tracking a_long"
    assert rc == bt.EXIT_FAILED
    # a_long's batch came back from a new process, with a_long alone; b_short was not redone.
    a_long = json.loads((out / "a_long" / "summary.json").read_text())
    assert a_long["batch"]["sequences"] == ["a_long"]
    assert killed["pid"] not in {b["pid"] for b in engine.batches}
    assert (out / "b_short").stat().st_ino == killed["b_short"]
    assert all((out / n).stat().st_ino != ino for n, ino in old.items())   # every result is this run's
    assert_same_results(out, local, drop=("batch",))
    assert _workers_released()


class _Interrupted(RayEngine):
    """Ctrl-C on the driver as the first sequence is settled (the progress bar counts it)."""

    def progress(self, jobs, opts):
        bar = super().progress(jobs, opts)

        def update(n: int = 1) -> None:
            raise KeyboardInterrupt

        bar.update = update
        return bar


def test_interrupted_driver_stops_its_workers_and_leaves_no_unfinished_folder(cluster, data, tmp_path):
    out = tmp_path / "out"
    rc = bt.main([str(data), "--out", str(out), *FAST, *RAY], engine=_Interrupted(workers=2, quiet=True))
    assert rc == bt.EXIT_INTERRUPTED
    assert _workers_released()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []   # no .partial folder, no lock
    assert "failures.json" in _results(out)
    for name in set(_results(out)) - {"failures.json"}:   # what is there is complete
        assert json.loads((out / name / "summary.json").read_text())["status"] == "complete"


_DRIVER = r"""
import sys
from torchtrack.cli import batch_track as bt
sys.exit(bt.main(sys.argv[1:]))
"""


def test_rerun_after_a_killed_driver_resumes(cluster, data, local, tmp_path):
    """A driver joined to the instance (--address) is killed (SIGKILL) once a first sequence is in
    place; Ray ends its workers; a rerun tracks only what is missing."""
    out = tmp_path / "out"
    theirs = _pids_of_workers()
    with open(tmp_path / "driver.log", "w") as log:
        driver = subprocess.Popen([sys.executable, "-c", _DRIVER, str(data), "--out", str(out), *FAST, *RAY,
                                   "--address", cluster], stdout=log, stderr=subprocess.STDOUT,
                                  env={**os.environ, "OMP_NUM_THREADS": "1"})
        try:
            _wait_for(lambda: driver.poll() is not None or list(out.glob("*/summary.json")), 120,
                      "a first result")
            assert driver.poll() is None, (tmp_path / "driver.log").read_text()
            theirs = _pids_of_workers() - theirs
            driver.kill()
        finally:
            driver.wait(timeout=60)
    _wait_for(lambda: not (theirs & _pids_of_workers()), 60, "the dead driver's workers to end")
    assert theirs and _workers_released()
    done = {p.parent.name: p.parent.stat().st_ino for p in out.glob("*/summary.json")}
    assert 1 <= len(done) < 4
    for name in done:   # what is there is complete
        assert json.loads((out / name / "summary.json").read_text())["status"] == "complete"

    engine = RayEngine(workers=2, quiet=True)
    rc = bt.main([str(data), "--out", str(out), *FAST, *RAY], engine=engine)
    assert rc == bt.EXIT_FAILED
    assert {n: (out / n).stat().st_ino for n in done} == done   # kept, not tracked again
    assert sum(b["sequences"] for b in engine.batches) == 5 - len(done)
    assert_same_results(out, local, drop=("batch",))


# ---------------------------------------------------------------- usage, without a cluster


def test_without_ray_the_message_says_how_to_install_it(data, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)   # import ray fails
    out = tmp_path / "out"
    assert bt.main([str(data / "a_long"), "--out", str(out), "--engine", "ray"]) == bt.EXIT_USAGE
    assert "pip install 'torchtrack[ray]'" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("flags, message", [
    (["--workers", "2"], "--workers only apply with --engine ray"),
    (["--engine", "ray", "--device", "cuda"], "give --gpus-per-worker"),
    (["--engine", "ray", "--gpus-per-worker", "1", "--device", "cpu"], "contradict"),
    (["--engine", "ray", "--gpus-per-worker", "-1"], "must be in 0..64"),
])
def test_engine_flags_are_checked(data, tmp_path, capsys, flags, message):
    out = tmp_path / "out"
    assert bt.main([str(data / "a_long"), "--out", str(out), *flags]) == bt.EXIT_USAGE
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_more_workers_than_the_cluster_holds_is_a_usage_error(cluster, data, tmp_path, capsys):
    out = tmp_path / "out"
    rc = bt.main([str(data), "--out", str(out), *FAST, "--engine", "ray", "--workers", "2",
                  "--threads-per-worker", "2"])
    assert rc == bt.EXIT_USAGE
    assert "the Ray cluster has 2 CPU(s) and 0 GPU(s): 2 worker(s) of 2 thread(s) do not fit" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == []   # nothing written, lock released
