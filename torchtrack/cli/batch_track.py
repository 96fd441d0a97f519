"""``batch_track``: track every sequence of one or more dataset folders, batched.

    python scripts/batch_track.py                        # render the demo scene, track it, draw it
    python scripts/batch_track.py data/ --out out/tracks --batch-size 8 --overlay --topview
    torchtrack data/cross data/rotate --set ekf.use_shape=false --frames 40 --force

Sequences (``docs/dataset.md`` layout) are grouped by image size and tracked
``--batch-size`` at a time: the matching of a frame is computed once per
sequence and shared by its targets (one per rectangle of ``init.yaml``, or one
initialised from motion without it). Each sequence gets ``OUT/<name>/`` with
``tracks.csv`` and ``summary.json`` (and the pictures asked for), written into a
hidden temporary folder and renamed when complete, so a folder there is always
a finished result. A rerun skips finished sequences (``--force`` redoes them);
a bad sequence is reported on the console and in ``OUT/failures.json`` while the
others go on. Exit code 0: all succeeded, 1: some failed, 2: bad arguments,
130: interrupted. Formats and flags: ``docs/batch_track.md``.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import math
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
from torchtrack.cli.outputs import (TracksWriter, atomic_write_json, flag_counts, free_names, read_json)
from torchtrack.config import Config, ConfigError, config_to_dict, load_config, resolve_device
from torchtrack.dataset import (BatchReader, DatasetError, Sequence, find_datasets, group_by_size,
                                read_dataset)
from torchtrack.tracker import Tracker, describe_flags

__all__ = ["main", "build_parser", "demo_dataset", "default_cache", "EXIT_OK", "EXIT_FAILED", "EXIT_USAGE"]

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
MOTION_TARGET = 0  # target id of a sequence without init.yaml (initialised from motion)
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


def _positive(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="torchtrack",
        description="Track people in 3-D through stereo dataset folders (Okada et al. 2001), batched. "
                    "With no INPUT, renders the demo scene into a cache folder and tracks it.",
        epilog="Exit codes: 0 all sequences succeeded, 1 some failed (see OUT/failures.json), "
               "2 bad arguments, 130 interrupted. Formats: docs/batch_track.md.")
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
    from torchtrack.synth.cli import write_scenario
    from torchtrack.synth.scenarios import load_scenario

    cache = default_cache() if cache is None else Path(cache)
    full = load_scenario(DEMO_SCENARIO)
    n = full.frames if frames is None else min(frames, full.frames)
    sc = load_scenario(DEMO_SCENARIO, frames=n, size=size)
    variant = (sc.width, sc.height, n) != (full.width, full.height, full.frames)
    path = cache / (f"{DEMO_SCENARIO}_{sc.width}x{sc.height}_{n}f" if variant else DEMO_SCENARIO)
    try:
        seq = read_dataset(path)
        if seq.num_frames == n and tuple(seq.size) == (sc.width, sc.height):
            return path
    except DatasetError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    if progress:
        tqdm.write(f"rendering the demo scene ({n} frames, {sc.width}x{sc.height}) into {path}")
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


def _output_names(sequences: Seq[Path]) -> list[str]:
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


def _remove_stale(out: Path, name: str) -> None:
    """Temporary folders of ``name`` left by a killed run."""
    for p in out.glob(f".{name}.*.partial"):
        shutil.rmtree(p, ignore_errors=True)


def _finished(out_dir: Path) -> dict | None:
    s = read_json(out_dir / SUMMARY)
    return s if isinstance(s, dict) and s.get("status") == "complete" else None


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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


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
    done: bool = False
    failed: bool = False


def _make_job(seq: Sequence, name: str, opts: Options) -> Job:
    frames = seq.num_frames if opts.frames is None else min(opts.frames, seq.num_frames)
    if seq.init:
        targets = sorted(seq.init)
        boxes = [seq.init[i] for i in targets]
    else:
        targets, boxes = [MOTION_TARGET], [None]
    return Job(seq, name, opts.out / name, frames, targets, boxes)


def _tracker_boxes(boxes: list[tuple | None]) -> torch.Tensor | None:
    """``init.yaml`` boxes (``x0 <= u < x1``) as the inclusive pixel boxes of the initialisation;
    NaN rows for targets initialised from motion."""
    if all(b is None for b in boxes):
        return None
    rows = [[math.nan] * 4 if b is None else [b[0], b[1], math.ceil(b[2]) - 1, math.ceil(b[3]) - 1]
            for b in boxes]
    return torch.tensor(rows, dtype=torch.float32)


def _open(job: Job, opts: Options, cfg: Config) -> None:
    _remove_stale(opts.out, job.name)
    job.tmp = Path(tempfile.mkdtemp(prefix=f".{job.name}.", suffix=".partial", dir=opts.out))
    job.writer = TracksWriter(job.tmp / "tracks.csv", cfg.state.free)
    if "overlay" in opts.pictures:
        (job.tmp / "overlay").mkdir()


def _discard(job: Job) -> None:
    if job.writer is not None:
        job.writer.close()
    if job.tmp is not None:
        shutil.rmtree(job.tmp, ignore_errors=True)
        job.tmp = None


def _move_into_place(tmp: Path, out_dir: Path) -> None:
    """Rename the finished temporary folder to ``out_dir``, replacing an older result."""
    old = None
    if out_dir.exists():
        old = out_dir.with_name(f".{out_dir.name}.{os.getpid()}.old.partial")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out_dir, old)
    os.replace(tmp, out_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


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
    if not job.out_frames:
        return written
    states = np.stack(job.states)  # (T, N, K, 12)
    reported = np.stack(job.reported)  # (T, N)
    t_idx = np.arange(len(frames))
    if "topview" in opts.pictures:
        tracks = {tid: states[t_idx, i, reported[:, i]].astype(np.float64) for i, tid in enumerate(job.targets)}
        truth = None
        if job.seq.has_truth:
            gt = job.seq.truth_states()
            truth = {tid: gt[tid][: job.frames] for tid in job.targets if tid in gt}
        plots.top_view(job.tmp / "topview.png", tracks, cfg.model, truth=truth, camera_xz=cam_xz,
                       title=f"{job.name}: top view (dashed: ground truth)" if truth else f"{job.name}: top view")
        written["topview"] = "topview.png"
    if "criterion" in opts.pictures:
        crit, alive = np.stack(job.criterion), np.stack(job.alive)
        s = slice(1, None) if len(frames) > 1 else slice(None)  # the initial state has no criterion
        plots.criterion_plot(job.tmp / "criterion.png", frames[s],
                             {tid: crit[s, i] for i, tid in enumerate(job.targets)},
                             {tid: alive[s, i] for i, tid in enumerate(job.targets)},
                             {tid: reported[s, i] for i, tid in enumerate(job.targets)},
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
    for i, tid in enumerate(job.targets):
        per_target[str(tid)] = flag_counts(f[i] for f in job.flags)
    w, h = job.seq.size
    summary = {
        "status": "complete",
        "sequence": job.name,
        "path": str(job.seq.path.resolve()),
        "size": [w, h],
        "frames": {"total": job.seq.num_frames, "used": job.frames, "rows": len(job.out_frames),
                   "first_row": job.out_frames[0] if job.out_frames else None},
        "targets": [{"id": tid, "init": "motion" if box is None else "box",
                     "box": None if box is None else list(box)} for tid, box in zip(job.targets, job.boxes)],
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
        "failures": job.warnings,
        "flags": per_target,
        "outputs": outputs,
        "versions": _versions(),
        "command": opts.command,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    }
    atomic_write_json(job.tmp / SUMMARY, summary)
    os.chmod(job.tmp, 0o777 & ~_umask())  # mkdtemp made it private
    _move_into_place(job.tmp, job.out_dir)
    job.tmp = None
    job.done = True


class BatchFailed(Exception):
    """The tracker raised while running a batch; ``unfinished`` are the jobs it took down."""

    def __init__(self, error: BaseException, frame: int, unfinished: list[Job]):
        super().__init__(str(error))
        self.error, self.frame, self.unfinished = error, frame, unfinished


def _failure(job: Job, error: BaseException, frame: int | None = None) -> dict[str, Any]:
    if isinstance(error, DatasetError):
        message = str(error)
    else:
        where = f" at frame {frame}" if frame is not None else ""
        message = f"{job.seq.path}: tracker error{where}: {type(error).__name__}: {error}"
    return {"sequence": job.name, "path": str(job.seq.path), "error": message,
            "type": type(error).__name__, "frame": frame}


def track_batch(jobs: list[Job], cfg: Config, device: torch.device, opts: Options,
                report) -> list[dict[str, Any]]:
    """Track one batch of same-size sequences; finished ones are renamed into place as they end.

    Returns the failures of sequences whose data is bad (corrupt frames); raises
    :class:`BatchFailed` when the tracker itself raises.
    """
    failures: list[dict[str, Any]] = []
    reader = BatchReader([j.seq for j in jobs], device=device, on_error="stop")
    cams = reader.cameras
    seq_index = [b for b, j in enumerate(jobs) for _ in j.targets]
    first = [sum(len(j.targets) for j in jobs[:b]) for b in range(len(jobs))]
    boxes = _tracker_boxes([box for j in jobs for box in j.boxes])
    timing = {"start": time.perf_counter(), "read_s": 0.0, "track_s": 0.0, "write_s": 0.0}
    lengths = torch.tensor([j.frames for j in jobs], device=device)
    H = jobs[0].seq.size[1]
    W = jobs[0].seq.size[0]
    overlay = "overlay" in opts.pictures
    if overlay:
        import cv2

        from torchtrack import plots
        scale = plots.overlay_scale((W, H))
    for j in jobs:
        _open(j, opts, cfg)
    bar = tqdm(total=sum(j.frames for j in jobs), unit="frame", desc="frames", leave=False,
               disable=not opts.progress, dynamic_ncols=True)
    bar.set_postfix_str(f"{len(jobs)} sequences, {len(seq_index)} targets", refresh=False)
    t = -1
    try:
        trk = Tracker(cfg, cams, seq=torch.tensor(seq_index, device=device),
                      boxes=None if boxes is None else boxes.to(device), compiled=opts.compiled)
        for t in range(max(j.frames for j in jobs)):
            t0 = time.perf_counter()
            batch = reader.frame(t)
            timing["read_s"] += time.perf_counter() - t0
            for b, err in reader.failures.items():
                if not jobs[b].failed:
                    jobs[b].failed = True
                    _discard(jobs[b])
                    failures.append(_failure(jobs[b], err, t))
                    report(failures[-1])
            valid = batch.valid & (t < lengths)
            t0 = time.perf_counter()
            try:
                out = trk.update(batch.left, batch.right, valid)
            except Exception as e:  # the tracker is at fault, not one sequence's data
                raise BatchFailed(e, t, [j for j in jobs if not j.done and not j.failed]) from e
            timing["track_s"] += time.perf_counter() - t0
            bar.update(int(valid.sum()))
            if out is None:
                continue
            t0 = time.perf_counter()
            state = out.state.detach().cpu().numpy()
            cov_diag = torch.diagonal(out.cov, dim1=-2, dim2=-1).detach().cpu().numpy()
            crit = out.criterion.detach().cpu().numpy()
            alive = out.alive.cpu().numpy()
            rep = out.reported.cpu().numpy()
            n_obs = out.n_obs.cpu().numpy()
            reason = out.shape_reason.cpu().numpy()
            names = describe_flags(out.flags.cpu())
            regions = out.region_mask((H, W)).cpu().numpy() if overlay else None
            for b, j in enumerate(jobs):
                if j.failed or j.done or not bool(valid[b]):
                    continue
                sl = slice(first[b], first[b] + len(j.targets))
                j.writer.write(t, j.targets, state[sl], cov_diag[sl], crit[sl], alive[sl], rep[sl],
                               n_obs[sl], names[sl], reason[sl])
                j.out_frames.append(t)
                j.states.append(state[sl])
                j.criterion.append(crit[sl])
                j.alive.append(alive[sl])
                j.reported.append(rep[sl])
                j.flags.append(names[sl])
                if overlay:
                    poses = out.state[sl][torch.arange(len(j.targets)), out.reported[sl]].detach().cpu()
                    image = batch.left[b].round().clamp(0, 255).to(torch.uint8).cpu().numpy()
                    pic = plots.overlay_frame(image, cams.index(slice(b, b + 1)).to("cpu"), poses, regions[sl],
                                              cfg.model, labels=[f"#{tid}" for tid in j.targets], scale=scale,
                                              title=f"{j.name}  frame {t}")
                    path = j.tmp / "overlay" / f"{t:06d}.png"
                    if not cv2.imwrite(str(path), pic[..., ::-1]):
                        raise OSError(f"{path}: could not write the overlay frame")
                    j.overlays.append(path)
            timing["write_s"] += time.perf_counter() - t0
            for b, j in enumerate(jobs):
                if not j.failed and not j.done and t == j.frames - 1:
                    q = cams.Q_cw[b].cpu()
                    try:
                        _finish(j, cfg, device, opts, dict(timing), jobs, (float(q[0, 3]), float(q[2, 3])))
                    except Exception as e:  # e.g. a picture that cannot be written
                        j.failed = True
                        _discard(j)
                        failures.append({"sequence": j.name, "path": str(j.seq.path), "type": type(e).__name__,
                                         "error": f"{j.seq.path}: writing the results failed: "
                                                  f"{type(e).__name__}: {e}", "frame": t})
                        report(failures[-1])
                        continue
                    report(done=j)
    finally:
        bar.close()
        for j in jobs:
            if not j.done:
                _discard(j)
    return failures


# ---------------------------------------------------------------- main


def _run(args: argparse.Namespace, argv: list[str], ap: argparse.ArgumentParser) -> int:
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
        device = resolve_device(cfg)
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
                   command=["torchtrack", *argv])
    if not demo:
        try:
            paths = find_datasets(args.inputs)
        except DatasetError as e:
            raise UsageError(str(e)) from None
    _check_writable(opts.out)
    if demo:
        try:
            paths = [demo_dataset(size=args.size, frames=args.frames, progress=opts.progress)]
        except (OSError, DatasetError) as e:
            raise UsageError(f"cannot render the demo into the cache folder {default_cache()}: {e} "
                             f"(set TORCHTRACK_CACHE to a writable folder)") from None

    failures: list[dict[str, Any]] = []
    finished: list[Job] = []
    skipped: list[Job] = []

    def report(failure: dict | None = None, done: Job | None = None) -> None:
        if failure is not None:
            tqdm.write(f"FAILED {failure['sequence']}: {failure['error']}", file=sys.stderr)
            seq_bar.update(1)
        if done is not None:
            finished.append(done)
            seq_bar.update(1)

    cfg_dict = config_to_dict(cfg)
    jobs: list[Job] = []
    sequences: list[Sequence] = []
    for path in paths:
        try:
            sequences.append(read_dataset(path))
        except DatasetError as e:
            failures.append({"sequence": path.name, "path": str(path), "error": str(e),
                             "type": "DatasetError", "frame": None})
            tqdm.write(f"FAILED {path.name}: {e}", file=sys.stderr)
    for seq, name in zip(sequences, _output_names([s.path for s in sequences])):
        job = _make_job(seq, name, opts)
        if job.frames < 2:
            failures.append({"sequence": name, "path": str(seq.path), "type": "DatasetError", "frame": None,
                             "error": f"{seq.path}: needs at least 2 frames to track, has {job.frames}"})
            tqdm.write(f"FAILED {name}: {failures[-1]['error']}", file=sys.stderr)
            continue
        previous = None if opts.force else _finished(job.out_dir)
        if previous is not None:
            skipped.append(job)
            why = _settings_differ(previous, cfg_dict, job.frames, opts.pictures)
            if why:
                tqdm.write(f"skipped {name}: {job.out_dir} holds results made with {', '.join(why)}; "
                           f"use --force to replace them (or another --out)")
            continue
        jobs.append(job)
    if skipped and opts.progress:
        tqdm.write(f"skipped {len(skipped)} sequence(s) already finished in {opts.out} (--force redoes them)")

    seq_bar = tqdm(total=len(jobs), unit="seq", desc="sequences", disable=not opts.progress, dynamic_ncols=True)
    try:
        for group in group_by_size([j.seq for j in jobs]):
            group_jobs = [next(j for j in jobs if j.seq is s) for s in group]
            for i in range(0, len(group_jobs), opts.batch_size):
                batch = group_jobs[i:i + opts.batch_size]
                try:
                    failures.extend(track_batch(batch, cfg, device, opts, report))
                except BatchFailed as e:
                    if len(batch) == 1:
                        failures.append(_failure(batch[0], e.error, e.frame))
                        report(failures[-1])
                        continue
                    for j in e.unfinished:  # again one by one, so that only the sequence at fault fails
                        single = _make_job(j.seq, j.name, opts)
                        try:
                            failures.extend(track_batch([single], cfg, device, opts, report))
                        except BatchFailed as e1:
                            failures.append(_failure(single, e1.error, e1.frame))
                            report(failures[-1])
    finally:
        seq_bar.close()
        atomic_write_json(opts.out / FAILURES, {
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "command": opts.command, "failures": failures})

    print(f"{len(finished)} sequence(s) tracked, {len(skipped)} skipped, {len(failures)} failed; "
          f"results in {opts.out}")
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
    if failures:
        print(f"failures are listed in {opts.out / FAILURES}", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code (see the module docstring)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    try:
        return _run(args, argv, ap)
    except UsageError as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{ap.prog}: interrupted; finished sequences are kept, unfinished ones left nothing",
              file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
