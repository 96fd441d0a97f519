"""``batch_track``: track every sequence of one or more dataset folders, batched.

    python scripts/batch_track.py                        # render the demo scene, track it, draw it
    python scripts/batch_track.py data/ --out out/tracks --batch-size 8 --overlay --topview
    torchtrack data/cross data/rotate --set ekf.use_shape=false --frames 40 --force

Sequences (``docs/dataset.md`` layout) are grouped by image size and tracked
``--batch-size`` at a time: the matching of a frame is computed once per
sequence and shared by its targets (one per rectangle of ``init.yaml``, one
initialised from motion without it, or the persons found in the first frames
with ``init: detect`` or where there is no motion: :mod:`torchtrack.cli.starts`).
Each sequence gets ``OUT/<name>/`` with ``tracks.csv`` and ``summary.json`` (and
the pictures asked for), written into a hidden temporary folder and renamed when
complete, so a folder there is always
a finished result. A rerun skips finished sequences (``--force`` redoes them);
a bad sequence is reported on the console and in ``OUT/failures.json`` while the
others go on. Each target is tracked, lost at a frame, or failed to start
(:mod:`torchtrack.cli.status`). One run at a time writes into an output folder
(a lock). Exit code 0: every target tracked, 1: some sequence failed, 2: bad
arguments, 3: some target lost, 4: some target failed to start, 130: interrupted.
Formats and flags: ``docs/batch_track.md``.
"""
from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import errno
import os
import platform
import shutil
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence as Seq

import numpy as np
import torch
from tqdm import tqdm

import torchtrack
from torchtrack.cli import run_tool
from torchtrack.cli.inputs import (InputOptions, add_input_options, estimate_floor, floor_lines, floor_warnings,
                                  open_dataset)
from torchtrack.cli.starts import MOTION_TARGET, Start, given_start, settle_starts
from torchtrack.cli.outputs import (TracksWriter, atomic_write_json, flag_counts, free_names, read_json)
from torchtrack.cli.status import FAILED_TO_START, LOST, TRACKED, LossMonitor, TargetStatus, worst
from torchtrack.config import Config, ConfigError, config_to_dict, load_config, resolve_device
from torchtrack.io import BatchReader, DatasetError, Sequence, batches_by_size, find_datasets, read_dataset
from torchtrack.io.atomic import move_into_place, umask
from torchtrack.initialisation import stature_of_size
from torchtrack.runner import Step, Targets, TrackingError, outputs_to_numpy, run
from torchtrack.tracker import Tracker, describe_flags

__all__ = ["main", "build_parser", "demo_dataset", "scenario_dataset", "default_cache", "lock_output", "plan_batches",
           "track_batch", "track_isolating", "LocalEngine", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE", "EXIT_LOST",
           "EXIT_NOT_STARTED", "EXIT_INTERRUPTED"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_LOST, EXIT_NOT_STARTED, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130
LOCK = ".torchtrack.lock"
DEMO_SCENARIO = "demo"
SUMMARY = "summary.json"
FAILURES = "failures.json"
PICTURES = ("overlay", "topview", "criterion")


class UsageError(Exception):
    """Bad arguments or an unusable input/output folder (exit code 2)."""


# ---------------------------------------------------------------- arguments


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"must look like WIDTHxHEIGHT (e.g. 320x240), got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"must be at least 16x16, got {text!r}")
    return w, h


def _at_least(least: int):
    """An argparse type: an integer ``>= least``."""
    def integer(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
        if n < least:
            raise argparse.ArgumentTypeError(f"must be >= {least}, got {n}")
        return n
    return integer


_positive, _count = _at_least(1), _at_least(0)


def _gpus(text: str) -> float:
    try:
        g = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not 0 <= g <= 64:
        raise argparse.ArgumentTypeError(f"must be in 0..64, got {text}")
    return g


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="torchtrack",
        description="Track people in 3-D through stereo dataset folders (Okada et al. 2001), batched. "
                    "With no INPUT, renders the demo scene into a cache folder and tracks it.",
        epilog="Exit codes: 0 every target tracked, 1 some sequence failed (see OUT/failures.json), "
               "2 bad arguments or an output folder in use, 3 some target lost, 4 some target failed to "
               "start, 130 interrupted. Formats: docs/batch_track.md.")
    ap.add_argument("inputs", nargs="*", type=Path, metavar="INPUT",
                    help="dataset folders, or folders holding dataset folders (searched recursively)")
    ap.add_argument("--out", type=Path, default=Path("out/tracks"),
                    help="output folder, one sub-folder per sequence (default: out/tracks)")
    ap.add_argument("--batch-size", type=_positive, default=8,
                    help="sequences tracked together (same image size; default 8)")
    ap.add_argument("--device", choices=("cpu", "cuda", "auto"),
                    help="where to compute (default: the config's 'device', cpu)")
    ap.add_argument("--config", action="append", default=[], type=Path, metavar="FILE",
                    help="YAML config file(s), applied in order over the defaults (configs/default.yaml)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a config key, e.g. --set ekf.use_shape=false (repeatable)")
    ap.add_argument("--frames", type=_positive, metavar="N",
                    help="track only the first N frames of each sequence (quick looks)")
    ap.add_argument("--overlay", action="store_true",
                    help="overlay PNG frames (region, outline, shoulder line, vertex, body origin) and a video")
    ap.add_argument("--no-video", action="store_true", help="with --overlay: PNG frames only, no video")
    ap.add_argument("--topview", action="store_true", help="top view of the trajectories (topview.png)")
    ap.add_argument("--criterion-plot", action="store_true", help="criterion of the candidates (criterion.png)")
    ap.add_argument("--all-pictures", action="store_true",
                    help="--overlay --topview --criterion-plot (the default of the demo run)")
    ap.add_argument("--force", action="store_true", help="redo sequences that already have results in OUT")
    ap.add_argument("--size", type=_size, metavar="WxH",
                    help="demo only: image size to render the demo scene at (default 320x240)")
    ap.add_argument("--compile", action="store_true",
                    help="torch.compile the matching search and the region stages: about 2.5x the frames/s "
                         "at batch size 32, after a first batch that compiles (30-60 s); results agree with "
                         "the eager run to float32 rounding")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    add_input_options(ap)
    ray = ap.add_argument_group("engine", "where the batches are tracked (docs/scaling.md)")
    ray.add_argument("--engine", choices=("local", "ray"), default="local",
                     help="local: in this process (default); ray: on the workers of a Ray cluster, "
                          "needs pip install 'torchtrack[ray]'")
    ray.add_argument("--address", metavar="auto|HOST:PORT",
                     help="--engine ray: the cluster to join (auto: the one started on this machine with "
                          "ray start); default: a Ray instance of this run's own, on this machine")
    ray.add_argument("--workers", type=_positive, metavar="N",
                     help="--engine ray: tracking processes (default: as many as the cluster's CPUs, or GPUs, hold)")
    ray.add_argument("--threads-per-worker", type=_positive, metavar="T",
                     help="--engine ray: torch threads, and CPUs asked of Ray, per worker (default 1)")
    ray.add_argument("--gpus-per-worker", type=_gpus, metavar="G",
                     help="--engine ray: GPUs per worker (e.g. 1, or 0.5 for two per GPU); the workers track on "
                          "CUDA (default 0: on the CPU)")
    ray.add_argument("--retries", type=_count, metavar="N",
                     help="--engine ray: times a batch is run again, on a new worker, after its worker died "
                          "(default 3)")
    return ap


@dataclass
class Options:
    out: Path
    batch_size: int
    frames: int | None
    pictures: frozenset
    video: bool
    force: bool
    progress: bool
    compiled: bool
    config_files: list[str]
    overrides: list[str]
    command: list[str]
    inputs: InputOptions = field(default_factory=InputOptions)


# ---------------------------------------------------------------- demo


def default_cache() -> Path:
    """``$TORCHTRACK_CACHE``, else ``$XDG_CACHE_HOME/torchtrack``, else ``~/.cache/torchtrack``."""
    if os.environ.get("TORCHTRACK_CACHE"):
        return Path(os.environ["TORCHTRACK_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "torchtrack"


def demo_dataset(cache: Path | None = None, *, size: tuple[int, int] | None = None,
                 frames: int | None = None, progress: bool = True) -> Path:
    """The dataset folder of the ``demo`` scenario in ``cache``, rendered on first use.

    ``size`` ``(W, H)`` and ``frames`` (capped at the scenario's length) pick a variant;
    the default one lives in ``cache/demo``, others in ``cache/demo_WxH_Nf``.
    """
    return scenario_dataset(DEMO_SCENARIO, cache, size=size, frames=frames, progress=progress)


def scenario_dataset(scenario: str, cache: Path | None = None, *, size: tuple[int, int] | None = None,
                     frames: int | None = None, progress: bool = True) -> Path:
    """The dataset folder of a synthetic scenario in ``cache`` (default :func:`default_cache`),
    rendered on first use: ``cache/<scenario>``, or ``cache/<scenario>_WxH_Nf`` for a variant
    (``size`` ``(W, H)``, ``frames`` capped at the scenario's length)."""
    from torchtrack.cli.make_synthetic import write_scenario
    from torchtrack.synth.scenarios import load_scenario

    cache = default_cache() if cache is None else Path(cache)
    full = load_scenario(scenario)
    n = full.frames if frames is None else min(frames, full.frames)
    sc = load_scenario(scenario, frames=n, size=size)
    variant = (sc.width, sc.height, n) != (full.width, full.height, full.frames)
    path = cache / (f"{scenario}_{sc.width}x{sc.height}_{n}f" if variant else scenario)
    try:
        seq = read_dataset(path)
        if seq.num_frames == n and tuple(seq.size) == (sc.width, sc.height):
            return path
    except DatasetError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    if progress:
        tqdm.write(f"rendering the {scenario} scene ({n} frames, {sc.width}x{sc.height}) into {path}")
    return write_scenario(sc, path, progress=progress, overwrite=True)


# ---------------------------------------------------------------- output folder


def _check_writable(out: Path) -> None:
    """Create ``out`` and check a file can be written there, else :class:`UsageError`."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"output folder {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        raise UsageError(f"output folder {out}: not writable ({e.strerror or e})") from None


class OutputLock:
    """An exclusive lock on an output folder: the file ``OUT/.torchtrack.lock`` held with
    ``flock`` and holding the owner's pid. :meth:`release` (also at exit: the kernel drops the
    lock of a killed process) removes the file."""

    def __init__(self, out: Path, fd: int, path: Path) -> None:
        self.out, self.fd, self.path = out, fd, path

    def release(self) -> None:
        if self.fd < 0:
            return
        try:
            self.path.unlink(missing_ok=True)  # while holding it: no other run has it open and locked
        except OSError:
            pass
        os.close(self.fd)
        self.fd = -1

    def __enter__(self) -> "OutputLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_output(out: Path) -> OutputLock:
    """Take the output folder ``out`` for this run, or :class:`UsageError` naming the run that has it.

    Two runs into one folder would delete each other's unfinished (``.partial``) folders and
    race on ``failures.json``.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        return OutputLock(out, -1, out / LOCK)
    path = out / LOCK
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666 & ~umask())
        except OSError as e:
            raise UsageError(f"output folder {out}: cannot create the lock file ({e.strerror or e})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            try:
                pid = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            finally:
                os.close(fd)
            if e.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise UsageError(f"{out} is in use by another run (pid {pid}); wait for it to finish, "
                                 f"or give another --out") from None
            raise UsageError(f"output folder {out}: cannot lock it ({e.strerror or e})") from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the previous owner removed the file as we opened it: take a fresh one
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        return OutputLock(out, fd, path)


def _available_memory(device: torch.device) -> int | None:
    """Bytes the run may still allocate on ``device`` (``None``: unknown)."""
    if device.type == "cuda":
        try:
            return int(torch.cuda.mem_get_info(device)[0])
        except Exception:  # pragma: no cover - no CUDA runtime
            return None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def memory_needed(sequences: int, targets: int, slots: int, size: tuple[int, int]) -> int:
    """Bytes a batch surely allocates: the initial frame's ``(targets, slots, H, W)`` region (bool)
    and posterior (float32), and per sequence a frame's images and matching maps (12 float32
    maps, twice: this frame and the last). A lower bound: the rest depends on the windows."""
    w, h = size
    return targets * slots * h * w * 5 + sequences * h * w * 4 * 24


def _check_memory(jobs: list["Job"], cfg: Config, device: torch.device, batch_size: int) -> None:
    """:class:`UsageError` when a batch of ``jobs`` would need more memory than there is."""
    available = _available_memory(device)
    if available is None:
        return
    K = cfg.candidates.max_candidates
    for batch in plan_batches(jobs, batch_size):
        need = memory_needed(len(batch), sum(len(j.targets) for j in batch), K, batch[0].seq.size)
        if need > available:
            w, h = batch[0].seq.size
            raise UsageError(
                f"tracking {sum(len(j.targets) for j in batch)} target(s) of {len(batch)} sequence(s) of "
                f"{w}x{h} with candidates.max_candidates={K} needs at least {need / 2**30:.1f} GiB, and "
                f"{available / 2**30:.1f} GiB are available on {device}; use a smaller --batch-size "
                f"or fewer candidate slots")


def plan_batches(jobs: list["Job"], batch_size: int) -> list[list["Job"]]:
    """The batches ``jobs`` are tracked in: grouped by image size (groups in order of first
    appearance), then ``batch_size`` at a time in the order given."""
    job_of = {id(j.seq): j for j in jobs}
    return [[job_of[id(s)] for s in batch] for batch in batches_by_size([j.seq for j in jobs], batch_size)]


def output_names(sequences: Seq[Path]) -> list[str]:
    """One output folder name per sequence: its folder name, with parents prepended where two clash."""
    names = [p.name for p in sequences]
    depth = 1
    while len(set(names)) < len(names) and depth < 8:
        depth += 1
        dup = {n for n in names if names.count(n) > 1}
        names = ["_".join(p.parts[-depth:]) if n in dup else n for n, p in zip(names, sequences)]
    seen: dict[str, int] = {}
    out = []
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out


def _remove_debris(out: Path) -> None:
    """What killed runs left in ``out``: unfinished ``.partial`` folders and ``.tmp`` files. Only
    called with the folder's lock held, so no live run is writing them."""
    for p in out.glob(".*.partial"):
        shutil.rmtree(p, ignore_errors=True)
    for p in out.glob(".*.tmp"):
        try:
            p.unlink()
        except OSError:
            pass


def _remove_stale(out: Path, name: str) -> None:
    """Temporary folders of ``name`` left by a killed run."""
    for p in out.glob(f".{name}.*.partial"):
        shutil.rmtree(p, ignore_errors=True)


def _finished(out_dir: Path) -> dict | None:
    s = read_json(out_dir / SUMMARY)
    return s if isinstance(s, dict) and s.get("status") == "complete" else None


def _source(seq: Sequence) -> dict[str, str]:
    """What ``summary.json`` records of a result's source: its folder and fingerprint."""
    return {"path": str(seq.path.resolve()), **seq.fingerprint()}


def source_differs(recorded: dict | None, seq: Sequence, summary: dict | None = None) -> list[str]:
    """How the source ``recorded`` in a summary differs from ``seq`` (empty: the same data).

    The fingerprint decides (a moved folder is the same data); a summary without one (an
    older version) is compared by its folder path.
    """
    if not isinstance(recorded, dict) or "all" not in recorded:
        old_path = (summary or {}).get("path")
        now = str(seq.path.resolve())
        return [] if old_path == now else [f"another dataset folder ({old_path}, now {now}; no fingerprint recorded)"]
    now = seq.fingerprint()
    if recorded.get("all") == now["all"]:
        return []
    what = {"calib": "its calibration", "init": "its targets (init.yaml)", "frames": "its frames"}
    why = [f"{label} differ{'s' if k == 'calib' else ''}" for k, label in what.items() if recorded.get(k) != now[k]]
    if recorded.get("path") != str(seq.path.resolve()):
        why.insert(0, f"another dataset folder ({recorded.get('path')})")
    return why or ["its fingerprint differs"]


def _settings_differ(summary: dict, cfg_dict: dict, frames: int, pictures: frozenset) -> list[str]:
    why = []
    if summary.get("config") != cfg_dict:
        why.append("another config")
    if (summary.get("frames") or {}).get("used") != frames:
        why.append(f"{(summary.get('frames') or {}).get('used')} frames instead of {frames}")
    missing = sorted(pictures - set((summary.get("outputs") or {}).get("pictures", [])))
    if missing:
        why.append("no " + ", ".join(missing))
    return why


def _versions() -> dict[str, str]:
    import cv2
    import kornia

    return {"torchtrack": torchtrack.__version__, "torch": torch.__version__, "numpy": np.__version__,
            "opencv": cv2.__version__, "kornia": kornia.__version__, "python": platform.python_version(),
            "platform": platform.platform()}


# ---------------------------------------------------------------- one batch


@dataclass(eq=False)
class Job:
    """A sequence being tracked: where its results go and what has been gathered so far."""

    seq: Sequence
    name: str
    out_dir: Path
    frames: int                      # frames used (after --frames)
    targets: list[int]
    boxes: list[tuple | None]
    start: Start
    tmp: Path | None = None
    writer: TracksWriter | None = None
    out_frames: list[int] = field(default_factory=list)
    states: list[np.ndarray] = field(default_factory=list)       # (N, K, 12) per frame
    criterion: list[np.ndarray] = field(default_factory=list)    # (N, K)
    alive: list[np.ndarray] = field(default_factory=list)
    reported: list[np.ndarray] = field(default_factory=list)     # (N,)
    flags: list[list[str]] = field(default_factory=list)
    overlays: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    monitors: list[LossMonitor] = field(default_factory=list)  # one per target
    shown: list[int] | None = None   # targets (indices) that started: those written, from frame 1
    sizes: list[float] | None = None  # each target's size over the model's (init.body_size), from frame 1
    statuses: list[TargetStatus] = field(default_factory=list)
    done: bool = False
    failed: bool = False

    @property
    def shown_targets(self) -> list[int]:
        return [self.targets[i] for i in (self.shown or [])]


def _make_job(seq: Sequence, name: str, opts: Options, start: Start | None = None) -> Job:
    """A job of ``seq``; without ``start`` (and without rectangles in ``init.yaml``) a target from
    motion until :func:`_settle_starts` says how the sequence starts."""
    frames = seq.num_frames if opts.frames is None else min(opts.frames, seq.num_frames)
    start = start or given_start(seq) or Start("motion", [MOTION_TARGET], [None])
    return Job(seq, name, opts.out / name, frames, start.targets, start.boxes, start)


def _settle_starts(jobs: list[Job], cfg: Config, device: torch.device, opts: Options, failed) -> list[Job]:
    """The jobs with their targets (motion, or the persons found); a sequence with none goes to ``failed``."""
    if opts.progress and any(given_start(j.seq) is None for j in jobs):
        tqdm.write("checking for motion, and finding the persons where there is none (init: detect)")
    out = []
    for j, start in zip(jobs, settle_starts([j.seq for j in jobs], [j.frames for j in jobs], cfg, device,
                                            opts.batch_size)):
        if isinstance(start, Exception):
            failed({"sequence": j.name, "path": str(j.seq.path), "type": type(start).__name__, "frame": None,
                    "status": "failed", "error": str(start)})
        else:
            out.append(_make_job(j.seq, j.name, opts, start))
    return out


def _open(job: Job, opts: Options, cfg: Config) -> None:
    _remove_stale(opts.out, job.name)
    job.tmp = Path(tempfile.mkdtemp(prefix=f".{job.name}.", suffix=".partial", dir=opts.out))
    job.writer = TracksWriter(job.tmp / "tracks.csv", cfg.state.free)
    if "overlay" in opts.pictures:
        (job.tmp / "overlay").mkdir()
    job.monitors = [LossMonitor.from_config(cfg) for _ in job.targets]


def _discard(job: Job) -> None:
    """Close and delete the job's unfinished folder (also on a full disk: deleting frees space)."""
    if job.writer is not None:
        try:
            job.writer.close()
        except OSError:
            pass
    if job.tmp is not None:
        shutil.rmtree(job.tmp, ignore_errors=True)
        job.tmp = None


def _os_error_text(e: BaseException) -> str:
    """``No space left on device (ENOSPC)``, or the error's own text."""
    if isinstance(e, OSError) and e.errno is not None:
        name = errno.errorcode.get(e.errno, str(e.errno))
        text = f"{e.strerror or os.strerror(e.errno)} ({name})"
        return f"{text}: {e.filename}" if e.filename else text
    return f"{type(e).__name__}: {e}"


def _write_failure(job: Job, error: BaseException, frame: int | None) -> dict[str, Any]:
    """A job whose results could not be written: its failure entry (its folder is discarded)."""
    return {"sequence": job.name, "path": str(job.seq.path), "type": type(error).__name__, "frame": frame,
            "status": "failed",
            "error": f"{job.seq.path}: the results could not be written to {job.out_dir}: {_os_error_text(error)}"}


def _pictures(job: Job, cfg: Config, cam_xz: tuple[float, float], opts: Options) -> dict[str, Any]:
    """Top view, criterion plot and overlay video of a finished job; returns the outputs written."""
    from torchtrack import plots

    written: dict[str, Any] = {"pictures": sorted(opts.pictures)}
    frames = np.array(job.out_frames)
    if "overlay" in opts.pictures:
        written["overlay"] = "overlay/"
        if opts.video and job.overlays:
            fps = float(job.seq.meta.get("fps", 10)) if isinstance(job.seq.meta, dict) else 10.0
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                video = plots.write_video(job.overlays, job.tmp / "overlay.mp4", fps=fps)
            job.warnings.extend(str(w.message) for w in caught)
            if video is not None:
                written["video"] = video.name
    if not job.out_frames or not job.shown:
        if job.out_frames and opts.pictures - {"overlay"}:
            job.warnings.append("no target started: no top view or criterion plot")
        return written
    states = np.stack(job.states)  # (T, N, K, 12), the targets that started
    reported = np.stack(job.reported)  # (T, N)
    t_idx = np.arange(len(frames))
    shown = job.shown_targets
    if "topview" in opts.pictures:
        tracks = {tid: states[t_idx, i, reported[:, i]].astype(np.float64) for i, tid in enumerate(shown)}
        truth = None
        if job.seq.has_truth:
            gt = job.seq.truth_states()
            truth = {tid: gt[tid][: job.frames] for tid in shown if tid in gt}
        plots.top_view(job.tmp / "topview.png", tracks, cfg.model, truth=truth, camera_xz=cam_xz,
                       title=f"{job.name}: top view (dashed: ground truth)" if truth else f"{job.name}: top view")
        written["topview"] = "topview.png"
    if "criterion" in opts.pictures:
        crit, alive = np.stack(job.criterion), np.stack(job.alive)
        s = slice(1, None) if len(frames) > 1 else slice(None)  # the initial state has no criterion
        plots.criterion_plot(job.tmp / "criterion.png", frames[s],
                             {tid: crit[s, i] for i, tid in enumerate(shown)},
                             {tid: alive[s, i] for i, tid in enumerate(shown)},
                             {tid: reported[s, i] for i, tid in enumerate(shown)},
                             title=f"{job.name}: criterion (15) of the candidates")
        written["criterion"] = "criterion.png"
    return written


def _finish(job: Job, cfg: Config, device: torch.device, opts: Options, timing: dict[str, float],
            batch: list[Job], cam_xz: tuple[float, float]) -> None:
    """Close the job's files, draw its pictures, write ``summary.json`` and rename the folder."""
    job.writer.close()
    t0 = time.perf_counter()
    outputs = {"tracks": "tracks.csv", **_pictures(job, cfg, cam_xz, opts)}
    plots_s = time.perf_counter() - t0
    track_s = timing["track_s"]
    per_target = {}
    for i, tid in enumerate(job.shown_targets):
        per_target[str(tid)] = flag_counts(f[i] for f in job.flags)
    last = job.out_frames[-1] if job.out_frames else None
    job.statuses = [m.result(last) for m in job.monitors]
    w, h = job.seq.size
    rows = len(job.out_frames) if job.shown else 0
    summary = {
        "status": "complete",
        "outcome": worst(st.status for st in job.statuses),
        "sequence": job.name,
        "path": str(job.seq.path.resolve()),
        "source": _source(job.seq),
        "size": [w, h],
        "frames": {"total": job.seq.num_frames, "used": job.frames, "rows": rows,
                   "first_row": job.out_frames[0] if rows else None},
        "targets": [{"id": tid, "init": job.start.how, "box": None if box is None else list(box),
                     **st.to_dict(), **_target_size(job, i, cfg), **_detected(job, i)}
                    for i, (tid, box, st) in enumerate(zip(job.targets, job.boxes, job.statuses))],
        **({"detection": job.start.detection} if job.start.detection is not None else {}),
        "candidate_slots": cfg.candidates.max_candidates,
        "covariance_columns": ["var_" + n for n in free_names(cfg.state.free)],
        "config": config_to_dict(cfg),
        "config_files": opts.config_files,
        "overrides": opts.overrides,
        "device": str(device),
        "timings": {"read_s": timing["read_s"], "track_s": track_s, "write_s": timing["write_s"],
                    "plots_s": plots_s, "total_s": time.perf_counter() - timing["start"]},
        "fps": job.frames / track_s if track_s > 0 else None,
        "batch": {"sequences": [j.name for j in batch], "targets": sum(len(j.targets) for j in batch),
                  "fps_aggregate": sum(j.frames for j in batch) / track_s if track_s > 0 else None},
        "failures": job.warnings + floor_warnings(job.seq),
        **job.seq.describe(),
        "flags": per_target,
        "outputs": outputs,
        "versions": _versions(),
        "command": opts.command,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    atomic_write_json(job.tmp / SUMMARY, summary)
    os.chmod(job.tmp, 0o777 & ~umask())  # mkdtemp made it private
    # Replace an older result; a killed run's .partial folder is removed by _remove_stale.
    old = job.out_dir.with_name(f".{job.out_dir.name}.{os.getpid()}.old.partial")
    move_into_place(job.tmp, job.out_dir, old)
    job.tmp = None
    job.done = True


class BatchFailed(Exception):
    """The tracker raised while running a batch; ``unfinished`` are the jobs it took down,
    ``failures`` those of its sequences that had failed on their own before (a corrupt frame)."""

    def __init__(self, error: BaseException, frame: int, unfinished: list[Job], failures: list[dict[str, Any]]):
        super().__init__(str(error))
        self.error, self.frame, self.unfinished, self.failures = error, frame, unfinished, failures


def _failure(job: Job, error: BaseException, frame: int | None = None) -> dict[str, Any]:
    if isinstance(error, DatasetError):
        message = str(error)
    else:
        where = f" at frame {frame}" if frame is not None else ""
        message = f"{job.seq.path}: tracker error{where}: {type(error).__name__}: {error}"
    return {"sequence": job.name, "path": str(job.seq.path), "error": message,
            "type": type(error).__name__, "frame": frame, "status": "failed"}


def _target_size(job: Job, i: int, cfg: Config) -> dict[str, Any]:
    """summary.json's size of target ``i``: its scale over the model and its head-top height (None: not started)."""
    if job.sizes is None or i not in (job.shown or []):
        return {"scale": None, "stature_m": None}
    s = job.sizes[i]
    return {"scale": round(s, 4), "stature_m": round(stature_of_size(s, cfg.model, cfg.init.head_exponent), 3)}


def _detected(job: Job, i: int) -> dict[str, Any]:
    """summary.json's record of how target ``i`` was found (only for the persons found)."""
    return {"detection": job.start.persons[i].to_dict()} if job.start.persons else {}


def _first_frame(job: Job, out_alive: np.ndarray, sizes: np.ndarray) -> None:
    """On the initial frame: the targets with an alive candidate are those that started; their sizes."""
    job.shown = [i for i in range(len(job.targets)) if bool(out_alive[i].any())]
    job.sizes = [float(v) for v in sizes]


def _write_frame(job: Job, t: int, sl: slice, arrays: dict[str, Any], overlay_args) -> None:
    """Rows (and the overlay frame) of frame ``t`` for the job's targets that started."""
    keep = job.shown
    if not keep:
        return
    pick = [sl.start + i for i in keep]
    a = {k: (v[pick] if isinstance(v, np.ndarray) else [v[i] for i in pick]) for k, v in arrays.items()}
    job.writer.write(t, job.shown_targets, a["state"], a["cov"], a["crit"], a["alive"], a["rep"], a["n_obs"],
                     a["names"], a["reason"])
    job.states.append(a["state"])
    job.criterion.append(a["crit"])
    job.alive.append(a["alive"])
    job.reported.append(a["rep"])
    job.flags.append(a["names"])
    if overlay_args is not None:
        import cv2

        from torchtrack import plots
        out, batch, b, cams, regions, cfg, scale = overlay_args
        idx = torch.tensor(pick)
        poses = out.state[idx][torch.arange(len(pick)), out.reported[idx]].detach().cpu()
        image = batch.left[b].round().clamp(0, 255).to(torch.uint8).cpu().numpy()
        pic = plots.overlay_frame(image, cams.index(slice(b, b + 1)).to("cpu"), poses, regions[pick],
                                  cfg.model, labels=[f"#{tid}" for tid in job.shown_targets], scale=scale,
                                  title=f"{job.name}  frame {t}", sizes=[job.sizes[i] for i in keep])
        path = job.tmp / "overlay" / f"{t:06d}.png"
        if not cv2.imwrite(str(path), pic[..., ::-1]):
            full = shutil.disk_usage(path.parent).free < pic.nbytes
            raise OSError(errno.ENOSPC if full else errno.EIO,
                          os.strerror(errno.ENOSPC) if full else "could not write the overlay frame", str(path))
        job.overlays.append(path)


def track_batch(jobs: list[Job], cfg: Config, device: torch.device, opts: Options,
                report, frames=None) -> list[dict[str, Any]]:
    """Track one batch of same-size sequences; finished ones are renamed into place as they end.

    Returns the failures of sequences whose data is bad (corrupt frames) or whose results
    cannot be written (a full disk, ...); raises :class:`BatchFailed` when the tracker itself
    raises. ``frames`` is called after each frame with the number of sequences that had it
    (default: the batch's own progress bar counts them).
    """
    failures: list[dict[str, Any]] = []
    reader = BatchReader([j.seq for j in jobs], device=device, on_error="stop")
    cams = reader.cameras
    targets = Targets.of([len(j.targets) for j in jobs], [box for j in jobs for box in j.boxes])
    timing = {"start": time.perf_counter(), "read_s": 0.0, "track_s": 0.0, "write_s": 0.0}
    H, W = jobs[0].seq.size[1], jobs[0].seq.size[0]
    scale = None
    if "overlay" in opts.pictures:
        from torchtrack import plots
        scale = plots.overlay_scale((W, H))

    def fail(j: Job, entry: dict[str, Any]) -> None:
        j.failed = True
        _discard(j)
        failures.append(entry)
        report(entry)

    for j in jobs:
        try:
            _open(j, opts, cfg)
        except OSError as e:
            fail(j, _write_failure(j, e, None))
    bar = tqdm(total=sum(j.frames for j in jobs), unit="frame", desc="frames", leave=False,
               disable=not opts.progress, dynamic_ncols=True)
    bar.set_postfix_str(f"{len(jobs)} sequences, {len(targets.seq)} targets", refresh=False)
    try:
        trk = Tracker(cfg, cams, seq=torch.tensor(targets.seq, device=device),
                      boxes=None if targets.boxes is None else targets.boxes.to(device), compiled=opts.compiled)
        steps = run(trk, reader.frame, [j.frames for j in jobs], stop=lambda: all(j.failed or j.done for j in jobs),
                    progress=frames or bar.update, clock=timing)
        q_cw = cams.Q_cw.detach().cpu().numpy()
        for step in steps:
            for b, err in reader.failures.items():
                if not jobs[b].failed:
                    fail(jobs[b], _failure(jobs[b], err, step.t))
            if step.out is None:
                continue
            t0 = time.perf_counter()
            _write_outputs(jobs, step, trk, targets, (cams, q_cw), (H, W), cfg, scale, fail)
            timing["write_s"] += time.perf_counter() - t0
            _finish_ended(jobs, step.t, cams, cfg, device, opts, timing, fail, report)
    except TrackingError as e:  # the tracker is at fault, not one sequence's data
        raise BatchFailed(e.cause, e.frame, [j for j in jobs if not j.done and not j.failed], failures) from e.cause
    finally:
        bar.close()
        for j in jobs:
            j.seq.close()
            if not j.done:
                _discard(j)
    return failures


def _write_outputs(jobs: list[Job], step: Step, trk: Tracker, targets: Targets, cameras, size: tuple[int, int],
                   cfg: Config, scale, fail) -> None:
    """The frame's rows (and overlay) of every running sequence of the batch; its verdicts follow.
    ``cameras`` is ``(cams, q_cw)``, ``size`` ``(H, W)``, ``scale`` the overlay's (``None``: no overlay)."""
    cams, q_cw = cameras
    out, t = step.out, step.t
    a = outputs_to_numpy(out)
    arrays = {"state": a["state"], "cov": a["cov"], "crit": a["criterion"], "alive": a["alive"],
              "rep": a["reported"], "n_obs": a["n_obs"], "reason": a["reason"],
              "names": describe_flags(out.flags.cpu())}
    regions = None if scale is None else out.region_mask(size).cpu().numpy()
    for b, j in enumerate(jobs):
        if j.failed or j.done or not bool(step.active[b]):
            continue
        sl = slice(targets.first[b], targets.first[b] + len(j.targets))
        if j.shown is None:
            _first_frame(j, arrays["alive"][sl], trk.scale[sl].detach().cpu().numpy())
        for i, m in enumerate(j.monitors):
            g = targets.first[b] + i
            rep = int(arrays["rep"][g])
            m.update(t, int(a["flags"][g]), bool(arrays["alive"][g].any()), arrays["state"][g, rep, 3:6], q_cw[b],
                     heading=float(arrays["state"][g, rep, 1]))
        try:
            overlay = None if scale is None else (out, step.frame, b, cams, regions, cfg, scale)
            _write_frame(j, t, sl, arrays, overlay)
            j.out_frames.append(t)
        except OSError as e:  # e.g. a full disk: this sequence's results are lost, the others go on
            fail(j, _write_failure(j, e, t))


def _finish_ended(jobs: list[Job], t: int, cams, cfg: Config, device: torch.device, opts: Options,
                  timing: dict[str, float], fail, report) -> None:
    """The sequences whose last frame is ``t``: summary, pictures, renamed into place."""
    for b, j in enumerate(jobs):
        if j.failed or j.done or t != j.frames - 1:
            continue
        q = cams.Q_cw[b].cpu()
        try:
            _finish(j, cfg, device, opts, dict(timing), jobs, (float(q[0, 3]), float(q[2, 3])))
        except OSError as e:
            fail(j, _write_failure(j, e, t))
            continue
        except Exception as e:  # e.g. a picture that cannot be drawn
            fail(j, {"sequence": j.name, "path": str(j.seq.path), "type": type(e).__name__,
                     "error": f"{j.seq.path}: writing the results failed: {type(e).__name__}: {e}",
                     "frame": t, "status": "failed"})
            continue
        report(done=j)


# ---------------------------------------------------------------- main


def _run(args: argparse.Namespace, argv: list[str], ap: argparse.ArgumentParser, engine=None) -> int:
    demo = not args.inputs
    if args.size is not None and not demo:
        raise UsageError("--size only applies to the demo run (no INPUT folders)")
    if args.no_video and not (args.overlay or args.all_pictures or demo):
        raise UsageError("--no-video needs --overlay")
    try:
        cfg = load_config(args.config, args.overrides)
        if args.compile:
            cfg = cfg.replace(**{"matching.compile": True})
        if args.device:
            cfg = cfg.replace(device=args.device)
        engine, cfg, device = _engine(args, cfg, engine)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    pictures = {"overlay"} if args.overlay else set()
    if args.topview:
        pictures.add("topview")
    if args.criterion_plot:
        pictures.add("criterion")
    if args.all_pictures or (demo and not pictures):
        pictures = set(PICTURES)
    opts = Options(out=args.out, batch_size=args.batch_size, frames=args.frames, pictures=frozenset(pictures),
                   video=not args.no_video, force=args.force, progress=not args.quiet, compiled=args.compile,
                   config_files=[str(p) for p in args.config], overrides=list(args.overrides),
                   command=["torchtrack", *argv], inputs=InputOptions.from_args(args))
    if not demo:
        try:
            paths = find_datasets(args.inputs)
        except DatasetError as e:
            raise UsageError(str(e)) from None
    _check_writable(opts.out)
    with lock_output(opts.out):
        _remove_debris(opts.out)
        if demo:
            try:
                paths = [demo_dataset(size=args.size, frames=args.frames, progress=opts.progress)]
            except (OSError, DatasetError) as e:
                raise UsageError(f"cannot render the demo into the cache folder {default_cache()}: {e} "
                                 f"(set TORCHTRACK_CACHE to a writable folder)") from None
        return _track_all(paths, cfg, device, opts, engine)


ENGINE_FLAGS = ("address", "workers", "threads_per_worker", "gpus_per_worker", "retries")


def _engine(args: argparse.Namespace, cfg: Config, engine=None) -> tuple[Any, Config, torch.device]:
    """The engine (``engine``, else the one ``--engine`` names), the config it runs and the device it tracks on."""
    if engine is None and args.engine == "ray":
        from torchtrack.cli.engine_ray import RayEngine

        engine = RayEngine.from_args(args)
    elif engine is None:
        given = [f"--{name.replace('_', '-')}" for name in ENGINE_FLAGS if getattr(args, name) is not None]
        if given:
            raise UsageError(f"{', '.join(given)} only apply with --engine ray")
        engine = LocalEngine()
    return (engine, *engine.place(cfg, args.device))


def _target_entries(job: Job, statuses: list[dict], previous: bool) -> list[dict[str, Any]]:
    """``failures.json`` entries of a sequence's targets that were not tracked."""
    out = []
    for st in statuses:
        if st.get("status") in (LOST, FAILED_TO_START):
            entry = {"sequence": job.name, "path": str(job.seq.path), "target": st.get("id"),
                     "status": st["status"], "frame": st.get("frame"), "since": st.get("since"),
                     "reason": st.get("reason", "")}
            if previous:
                entry["already_finished"] = True
            out.append(entry)
    return out


def _read_sequences(paths: list[Path], failed, inputs: InputOptions = InputOptions()) -> list[Sequence]:
    """The dataset of each of ``paths``; one that cannot be read is handed to ``failed``."""
    sequences: list[Sequence] = []
    for path in paths:
        try:
            sequences.append(open_dataset(path, inputs))
        except DatasetError as e:
            failed({"sequence": path.name, "path": str(path), "error": str(e), "type": "DatasetError",
                    "frame": None, "status": "failed"})
        except Exception as e:  # whatever else a broken folder raises: that sequence fails, not the run
            failed({"sequence": path.name, "path": str(path), "type": type(e).__name__, "frame": None,
                    "status": "failed", "error": f"{path}: cannot be read: {_os_error_text(e)}"})
    return sequences


def _plan_jobs(sequences: list[Sequence], cfg: Config, opts: Options, failed) -> tuple[list[Job], list[Job]]:
    """``(to track, skipped as already finished)``; a sequence too short or in conflict goes to ``failed``."""
    cfg_dict = config_to_dict(cfg)
    jobs: list[Job] = []
    skipped: list[Job] = []
    for seq, name in zip(sequences, output_names([s.path for s in sequences])):
        job = _make_job(seq, name, opts)
        if job.frames < 2:
            failed({"sequence": name, "path": str(seq.path), "type": "DatasetError", "frame": None,
                    "status": "failed", "error": f"{seq.path}: needs at least 2 frames to track, has {job.frames}"})
            continue
        previous = None if opts.force else _finished(job.out_dir)
        if previous is not None:
            try:
                other = source_differs(previous.get("source"), seq, previous)
            except DatasetError as e:
                other = [str(e)]
            if other:
                failed({"sequence": name, "path": str(seq.path), "type": "ResultConflict", "frame": None,
                        "status": "failed",
                        "error": f"{job.out_dir} holds the results of another source than {seq.path} "
                                 f"({'; '.join(other)}); they are neither skipped nor replaced: use --force "
                                 f"to replace them, or another --out"})
                continue
            skipped.append(job)
            why = _settings_differ(previous, cfg_dict, job.frames, opts.pictures)
            if why:
                tqdm.write(f"skipped {name}: {job.out_dir} holds results made with {', '.join(why)}; "
                           f"use --force to replace them (or another --out)")
            continue
        jobs.append(job)
    return jobs, skipped


def _estimate_floors(jobs: list[Job], cfg: Config, device: torch.device, failed) -> list[Job]:
    """The jobs, each sequence without a camera pose given the floor's (``cli.inputs.estimate_floor``,
    in this process: on the CPU where ``device`` is a GPU it does not have); one where no floor is
    found goes to ``failed``."""
    here = device if device.type != "cuda" or torch.cuda.is_available() else torch.device("cpu")
    kept = []
    for j in jobs:
        try:
            j.seq = estimate_floor(j.seq, cfg, here)
        except Exception as e:  # a corrupt frame, no floor in view, ...: that sequence fails, not the run
            failed({"sequence": j.name, "path": str(j.seq.path), "type": type(e).__name__, "frame": None,
                    "status": "failed", "error": str(e) if isinstance(e, DatasetError) else
                    f"{j.seq.path}: the floor could not be estimated: {type(e).__name__}: {e}"})
            continue
        if j.seq.floor is not None:
            tqdm.write(floor_lines(j.seq, j.name))
        for w in floor_warnings(j.seq):
            tqdm.write(f"warning: {j.name}: {w}", file=sys.stderr)
        kept.append(j)
    return kept


def track_isolating(batch: list[Job], cfg: Config, device: torch.device, opts: Options, report,
                    failures: list[dict[str, Any]], frames=None) -> None:
    """Track one batch (:func:`track_batch`), its failures added to ``failures``; when the tracker
    raises, the batch's unfinished sequences are tracked again one at a time, so that only the
    one at fault fails. ``frames`` as in :func:`track_batch`."""
    def tracker_failed(job: Job, e: BatchFailed) -> None:
        failures.extend(e.failures)   # the batch-mates that had failed on their own (reported then)
        failures.append(_failure(job, e.error, e.frame))
        report(failures[-1])

    try:
        failures.extend(track_batch(batch, cfg, device, opts, report, frames))
    except BatchFailed as e:
        if len(batch) == 1:
            tracker_failed(batch[0], e)
            return
        failures.extend(e.failures)
        for j in e.unfinished:  # again one by one, so that only the sequence at fault fails
            single = _make_job(j.seq, j.name, opts, j.start)
            try:
                failures.extend(track_batch([single], cfg, device, opts, report, frames))
            except BatchFailed as e1:
                tracker_failed(single, e1)


class LocalEngine:
    """``--engine local``: the batches tracked one after another in this process.

    An engine (``--engine ray``: :class:`torchtrack.cli.engine_ray.RayEngine`) has four parts:
    ``place(cfg, device flag)``, the config it runs and the device it tracks on; ``open(batches,
    opts)``, a context manager around the run that holds what the engine needs (a
    :class:`UsageError` there stops the run before anything is written); ``progress(jobs, opts)``,
    the progress bar, whose ``update(1)`` counts a sequence finished or failed; and ``run(batches,
    cfg, device, opts, report, failures)``, which tracks the batches, adding each failure to
    ``failures`` and telling ``report`` of it and of each finished sequence.
    """

    def place(self, cfg: Config, device: str | None) -> tuple[Config, torch.device]:
        return cfg, resolve_device(cfg)

    def open(self, batches: list[list[Job]], opts: Options):
        return contextlib.nullcontext()

    def progress(self, jobs: list[Job], opts: Options) -> tqdm:
        return tqdm(total=len(jobs), unit="seq", desc="sequences", disable=not opts.progress, dynamic_ncols=True)

    def run(self, batches: list[list[Job]], cfg: Config, device: torch.device, opts: Options, report,
            failures: list[dict[str, Any]]) -> None:
        for batch in batches:
            track_isolating(batch, cfg, device, opts, report, failures)


def _write_failures(opts: Options, failures: list[dict[str, Any]], finished: list[Job],
                    skipped: list[Job]) -> tuple[list[dict[str, Any]], bool]:
    """Write ``failures.json``: ``(the entries of the targets not tracked, whether it was written)``."""
    targets: list[dict[str, Any]] = []
    for j in finished:
        targets += _target_entries(j, [{"id": tid, **st.to_dict()} for tid, st in zip(j.targets, j.statuses)],
                                   previous=False)
    for j in skipped:
        targets += _target_entries(j, (read_json(j.out_dir / SUMMARY) or {}).get("targets", []), previous=True)
    counts = {"sequences_failed": len(failures),
              "targets_lost": sum(t["status"] == LOST for t in targets),
              "targets_failed_to_start": sum(t["status"] == FAILED_TO_START for t in targets)}
    try:
        atomic_write_json(opts.out / FAILURES, {
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "command": opts.command, "counts": counts, "failures": failures, "targets": targets})
    except OSError as e:
        print(f"torchtrack: error: {opts.out / FAILURES} could not be written: {_os_error_text(e)}",
              file=sys.stderr)
        return targets, False
    return targets, True


def _print_results(finished: list[Job], skipped: list[Job], failures: list[dict[str, Any]],
                   targets: list[dict[str, Any]], opts: Options) -> None:
    """The closing lines: counts, then per sequence its tracks, pictures, warnings and targets not tracked."""
    lost = [t for t in targets if t["status"] == LOST]
    not_started = [t for t in targets if t["status"] == FAILED_TO_START]
    print(f"{len(finished)} sequence(s) tracked, {len(skipped)} skipped, {len(failures)} failed; "
          f"{len(lost)} target(s) lost, {len(not_started)} failed to start; results in {opts.out}")
    for j in finished + skipped:
        s = read_json(j.out_dir / SUMMARY) or {}
        outs = s.get("outputs", {})
        fps = s.get("fps")
        line = f"  {j.out_dir}/tracks.csv ({(s.get('frames') or {}).get('used')} frames"
        line += f", {fps:.2f} frames/s" if fps else ""
        print(line + (", already finished)" if j in skipped else ")"))
        for key in ("video", "overlay", "topview", "criterion"):
            if key in outs and not (key == "overlay" and "video" in outs):
                print(f"  {j.out_dir / outs[key]}")
        for w in s.get("failures", []):
            print(f"  warning: {w}")
        for st in s.get("targets", []):
            if st.get("status") in (LOST, FAILED_TO_START):
                verdict = TargetStatus(st["status"], st.get("frame"), st.get("since"), st.get("reason", ""))
                print(f"  target {st.get('id')}: {verdict.describe()}")


def _exit_code(failures: list[dict[str, Any]], targets: list[dict[str, Any]], written: bool, opts: Options) -> int:
    """The run's exit code (see the module docstring), with its closing line on stderr."""
    if failures or not written:
        if written:
            print(f"failures are listed in {opts.out / FAILURES}", file=sys.stderr)
        return EXIT_FAILED
    lost = any(t["status"] == LOST for t in targets)
    not_started = any(t["status"] == FAILED_TO_START for t in targets)
    if not_started or lost:
        print(f"targets not tracked are listed in {opts.out / FAILURES}", file=sys.stderr)
        return EXIT_NOT_STARTED if not_started else EXIT_LOST
    return EXIT_OK


def _track_all(paths: list[Path], cfg: Config, device: torch.device, opts: Options, engine) -> int:
    """Read, track (with ``engine``, see :class:`LocalEngine`) and write every sequence of ``paths``
    into the (locked) output folder."""
    failures: list[dict[str, Any]] = []
    finished: list[Job] = []

    def report(failure: dict | None = None, done: Job | None = None) -> None:
        if failure is not None:
            tqdm.write(f"FAILED {failure['sequence']}: {failure['error']}", file=sys.stderr)
            seq_bar.update(1)
        if done is not None:
            finished.append(done)
            for tid, st in zip(done.targets, done.statuses):
                if st.status != TRACKED:
                    tqdm.write(f"{'LOST' if st.status == LOST else 'FAILED TO START'} {done.name} target {tid}: "
                               f"{st.describe()}", file=sys.stderr)
            seq_bar.update(1)

    def failed(entry: dict[str, Any]) -> None:
        failures.append(entry)
        tqdm.write(f"FAILED {entry['sequence']}: {entry['error']}", file=sys.stderr)

    jobs, skipped = _plan_jobs(_read_sequences(paths, failed, opts.inputs), cfg, opts, failed)
    jobs = _estimate_floors(jobs, cfg, device, failed)
    if skipped and opts.progress:
        tqdm.write(f"skipped {len(skipped)} sequence(s) already finished in {opts.out} (--force redoes them)")
    jobs = _settle_starts(jobs, cfg, device, opts, failed)
    _check_memory(jobs, cfg, device, opts.batch_size)
    batches = plan_batches(jobs, opts.batch_size)

    with engine.open(batches, opts):
        seq_bar = engine.progress(jobs, opts)
        try:
            engine.run(batches, cfg, device, opts, report, failures)
        finally:
            seq_bar.close()
            targets, written = _write_failures(opts, failures, finished, skipped)
    _print_results(finished, skipped, failures, targets, opts)
    return _exit_code(failures, targets, written, opts)


def _interruptible(args: argparse.Namespace, argv: list[str], ap: argparse.ArgumentParser, engine=None) -> int:
    """:func:`_run`, with an interrupt reported and turned into its exit code."""
    try:
        return _run(args, argv, ap, engine)
    except KeyboardInterrupt:
        print(f"{ap.prog}: interrupted; finished sequences are kept, unfinished ones left nothing",
              file=sys.stderr)
        return EXIT_INTERRUPTED


def main(argv: list[str] | None = None, *, engine=None) -> int:
    """Command-line entry point; returns the exit code (see the module docstring). ``engine``, an
    engine object (:class:`LocalEngine`, :class:`~torchtrack.cli.engine_ray.RayEngine`), stands
    for the one ``--engine`` names (and keeps its figures for the caller)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    return run_tool(ap, lambda args: _interruptible(args, argv, ap, engine), UsageError, argv, usage_code=EXIT_USAGE)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
