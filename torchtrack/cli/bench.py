"""End-to-end speed of the tracker: frames per second, stage shares, peak memory, the NumPy golden.

    python scripts/bench.py                              # B = 1, 8, 32, eager and compiled
    python scripts/bench.py --batches 1 8 --frames 6 --no-compile --json out/bench.json

Every scenario of the synthetic set is rendered once at 320x240 (``--size``);
a batch of ``B`` sequences, one target each, cycles through them. Frames 0 and
1 initialise (docs/method.md section 12); the figures are over the tracked frames 2..T-1:
``fps = B x frames / seconds`` in aggregate. ``compiled`` runs the matching
(``matching.compile=true``) and the region stages (prior and posterior,
``Tracker(compiled=True)``) through ``torch.compile``; its first pass over the
clip (the compilation) is timed apart and left out of the fps. The NumPy golden
(``tests/golden/tracker.py``, plain loops) tracks a short clip at a small size in
the same run, and the torch tracker (eager) tracks the same clip, alone and as a
batch of copies (the largest ``B``), for the ratio: ``ratio_golden`` is the
better aggregate fps over the golden's (one sequence at a time, it has no
batch); both figures are printed and written. Peak
memory is the resident set size (VmHWM, reset before each batch size where the
kernel allows it).
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import resource
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Iterator, NamedTuple, Sequence

import torch

from torchtrack.camera import Camera
from torchtrack.config import Config, ConfigError, load_config

STAGES = ("matching", "prior", "observation", "region", "features", "ekf")


class Clip(NamedTuple):
    """One rendered sequence: camera ``(1,)``, images ``(T, H, W)``, first rectangle ``(4,)`` half-open."""

    name: str
    camera: Camera
    left: torch.Tensor
    right: torch.Tensor
    box: torch.Tensor


class StageClock:
    """A :data:`torchtrack.tracker.StageTimer` that adds up wall-clock seconds per stage name."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - t0


def render_clips(names: Sequence[str], frames: int, size: tuple[int, int],
                 cache: Path | None = None) -> list[Clip]:
    """Render ``frames`` frames of each named scenario at ``size = (W, H)``, kept in ``cache`` (a folder).

    A cached clip with at least ``frames`` frames is reused (rendering is slow on a CPU).
    """
    from torchtrack.synth.scenarios import load_scenario
    from torchtrack.synth.sequence import init_box, iter_frames

    clips = []
    for name in names:
        path = None if cache is None else cache / f"{name}_{size[0]}x{size[1]}.pt"
        if path is not None and path.exists():
            saved = torch.load(path)
            if saved["left"].shape[0] >= frames:
                clips.append(Clip(name, Camera(*saved["camera"]), saved["left"][:frames],
                                  saved["right"][:frames], saved["box"]))
                continue
        sc = load_scenario(name, frames=frames, size=size)
        rendered = list(iter_frames(sc))
        b = init_box(rendered[0].mask, sc.target)
        # init_box is inclusive; the tracker takes [x0, x1) x [y0, y1).
        box = torch.tensor([b[0], b[1], b[2] + 1, b[3] + 1], dtype=torch.float32)
        clip = Clip(name, sc.camera(), torch.stack([f.left for f in rendered]),
                    torch.stack([f.right for f in rendered]), box)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            torch.save({"camera": tuple(clip.camera), "left": clip.left, "right": clip.right, "box": box}, tmp)
            os.replace(tmp, path)
        clips.append(clip)
    return clips


def _batch(clips: Sequence[Clip], B: int) -> tuple[Camera, list[int], torch.Tensor]:
    pick = [i % len(clips) for i in range(B)]
    cams = Camera(*(torch.cat([getattr(clips[i].camera, f) for i in pick]) for f in Camera._fields))
    return cams, pick, torch.stack([clips[i].box for i in pick])


def track_batch(cfg: Config, clips: Sequence[Clip], B: int, timer: StageClock | None = None,
                compiled: bool = False) -> tuple[float, int]:
    """Track ``B`` cycled clips; ``(seconds of the tracked frames, number of tracked frames)``."""
    from torchtrack.runner import Frame, run
    from torchtrack.tracker import Tracker

    cams, pick, boxes = _batch(clips, B)
    trk = Tracker(cfg, cams, boxes=boxes, compiled=compiled)
    T = min(c.left.shape[0] for c in clips)
    everyone = torch.ones(B, dtype=torch.bool)

    def read(t: int) -> Frame:
        return Frame(torch.stack([clips[i].left[t] for i in pick]), torch.stack([clips[i].right[t] for i in pick]),
                     everyone)

    seconds, steps = 0.0, 0
    for step in run(trk, read, [T] * B):
        if step.t >= 2:
            seconds += step.seconds
            steps += 1
        if step.t == 1:
            trk.timer = timer          # the stages of the tracked frames 2..T-1
    return seconds, steps


def reset_peak_rss() -> bool:
    """Start the process's peak resident set size afresh (where the kernel allows it: ``/proc/self/clear_refs``)."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def peak_rss_gib() -> float:
    """Peak resident set size of this process since the last reset, GiB."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 2 ** 20
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def golden_fps(cfg: Config, clip: Clip) -> tuple[float, int]:
    """Frames per second of the NumPy golden tracker frame on ``clip`` (tracked frames 2..T-1).

    The golden covers the per-frame step; frames 0 and 1 are initialised by the
    torch tracker and its state handed over.
    """
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from tests.golden import tracker as golden
    from torchtrack.tracker import Tracker

    trk = Tracker(cfg, clip.camera, boxes=clip.box[None])
    trk.update(clip.left[0][None], clip.right[0][None])
    trk.update(clip.left[1][None], clip.right[1][None])
    est, track = trk.state.est, trk.state.track
    state = golden.state_of(est.mean[0].double().numpy(), est.cov[0].double().numpy(),
                            *(t[0].numpy() for t in track))
    c = clip.camera
    cam = golden.Camera(c.f[0], c.cx[0], c.cy[0], c.baseline[0], c.Q_cw[0].double().numpy())
    seconds, steps = 0.0, 0
    for t in range(2, clip.left.shape[0]):
        t0 = time.perf_counter()
        state, _ = golden.track_frame(state, cam, clip.left[t - 1].double().numpy(),
                                      clip.left[t].double().numpy(), clip.right[t].double().numpy(), cfg)
        seconds += time.perf_counter() - t0
        steps += 1
    return steps / seconds, steps


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench", description=__doc__.split("\n")[0])
    p.add_argument("--batches", type=int, nargs="+", default=[1, 8, 32], help="batch sizes B (default 1 8 32)")
    p.add_argument("--frames", type=int, default=16, help="frames per clip, the first two initialise (default 16)")
    p.add_argument("--size", type=int, nargs=2, default=[320, 240], metavar=("W", "H"), help="image size")
    p.add_argument("--scenario", nargs="+", default=None, help="scenarios (default: the whole set)")
    p.add_argument("--no-compile", action="store_true", help="eager only")
    p.add_argument("--repeats", type=int, default=2, help="timed runs per setting; the best counts (default 2)")
    p.add_argument("--golden-frames", type=int, default=3, help="golden clip length, >= 3 (default 3)")
    p.add_argument("--golden-size", type=int, nargs=2, default=[120, 90], metavar=("W", "H"),
                   help="golden clip image size (default 120 90)")
    p.add_argument("--golden-scenario", default="demo", help="golden clip scenario (default demo)")
    p.add_argument("--no-golden", action="store_true", help="skip the golden")
    p.add_argument("--config", action="append", default=[], help="YAML config file(s)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override (default candidates.max_candidates=4)")
    p.add_argument("--cache", type=Path, default=None,
                   help="folder of rendered clips (default: the torchtrack cache folder, bench/)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--json", type=Path, default=None, help="write the figures here")
    return p


def _fmt(x: float | None, nd: int = 2) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"


class Timings(NamedTuple):
    """The figures per batch size ``B``: fps per mode, compile seconds, peak RSS GiB, the best runs' stage seconds."""

    fps: dict[int, dict[str, float]]
    compile_s: dict[int, float]
    rss: dict[int, float]
    stage_seconds: dict[int, dict[str, dict[str, float]]]


def _setup(args: argparse.Namespace) -> tuple[Config, list[str], tuple[int, int], list[Clip]] | None:
    """The config, scenario names, size and rendered clips of ``args``; ``None`` (said on stderr): bad arguments."""
    if args.threads:
        torch.set_num_threads(args.threads)
    try:
        cfg = load_config(args.config, ["candidates.max_candidates=4"] + list(args.set))
    except ConfigError as e:
        print(f"bench: {e}", file=sys.stderr)
        return None
    if args.frames < 3 or args.golden_frames < 3:
        print("bench: --frames and --golden-frames must be at least 3 (two frames initialise)", file=sys.stderr)
        return None
    from torchtrack.synth.scenarios import scenario_names

    names = args.scenario or scenario_names()
    size = (int(args.size[0]), int(args.size[1]))
    t0 = time.perf_counter()
    if args.cache is None:
        from torchtrack.cli.batch_track import default_cache

        args.cache = default_cache() / "bench"
    clips = render_clips(names, args.frames, size, args.cache)
    print(f"rendered {len(clips)} scenarios x {args.frames} frames at {size[0]}x{size[1]} "
          f"in {time.perf_counter() - t0:.1f} s; torch threads {torch.get_num_threads()}, "
          f"load average {os.getloadavg()[0]:.1f}")
    return cfg, names, size, clips


def _time_modes(cfg: Config, clips: Sequence[Clip], B: int, modes: Sequence[str],
                repeats: int) -> tuple[dict[str, float], float | None, dict[str, dict[str, float]]]:
    """Per mode at batch size ``B``: the best run's fps, the compile seconds (compiled) and its stage seconds."""
    fps: dict[str, float] = {}
    compile_s = None
    stages: dict[str, dict[str, float]] = {}
    for mode in modes:
        mcfg = cfg.replace(**{"matching.compile": mode == "compiled"})
        if mode == "compiled":
            first, steps = track_batch(mcfg, clips, B, compiled=True)  # compiles on first use
        best = math.inf
        for _ in range(max(1, repeats)):
            # The clock costs two perf_counter calls per stage: it stays on.
            clock = StageClock()
            sec, steps = track_batch(mcfg, clips, B, clock, compiled=mode == "compiled")
            if sec < best:
                best = sec
                stages[mode] = dict(clock.seconds)
        fps[mode] = B * steps / best
        if mode == "compiled":
            compile_s = max(0.0, first - best)
    return fps, compile_s, stages


def _time_batches(cfg: Config, clips: Sequence[Clip], batches: Sequence[int], modes: Sequence[str],
                  repeats: int) -> Timings:
    """Time every batch size in every mode, printing a line per batch size."""
    t = Timings({}, {}, {}, {})
    track_batch(cfg, clips[:1], 1)  # warm-up: one-time initialisation stays out of the first timing
    for B in batches:
        reset_peak_rss()
        t.fps[B], compile_s, stages = _time_modes(cfg, clips, B, modes, repeats)
        if stages:
            t.stage_seconds[B] = stages
        if compile_s is not None:
            t.compile_s[B] = compile_s
        t.rss[B] = peak_rss_gib()
        line = "  ".join(f"{m} {t.fps[B][m]:7.2f} fps" for m in modes)
        print(f"B={B:3d}  {line}  peak RSS {t.rss[B]:.2f} GiB", flush=True)
    return t


def _stage_shares(spent_by_mode: dict[str, dict[str, float]], modes: Sequence[str]) -> dict[str, dict[str, float]]:
    """Each mode's share of the time per stage (of :data:`STAGES`)."""
    shares = {}
    for mode in modes:
        spent = spent_by_mode[mode]
        shares[mode] = {k: spent.get(k, 0.0) / max(sum(spent.values()), 1e-12) for k in STAGES}
    return shares


def _golden(cfg: Config, args: argparse.Namespace, big: int) -> tuple[float, dict[int, float], tuple[int, int]]:
    """``(golden fps, torch eager fps on its clip per batch size 1 and big, the golden clip's size)``."""
    gsize = (int(args.golden_size[0]), int(args.golden_size[1]))
    gclip = render_clips([args.golden_scenario], args.golden_frames, gsize, args.cache)[0]
    g_fps, _ = golden_fps(cfg, gclip)
    ref_by_b = {}
    for B in sorted({1, big}):  # the golden is one sequence at a time; torch also batches copies of it
        best = math.inf
        for _ in range(max(1, args.repeats)):
            best = min(best, track_batch(cfg, [gclip], B)[0])
        ref_by_b[B] = B * (args.golden_frames - 2) / best
    return g_fps, ref_by_b, gsize


def _print_figures(args: argparse.Namespace, cfg: Config, size: tuple[int, int], modes: Sequence[str], t: Timings,
                   shares: dict[str, dict[str, float]], golden: tuple | None, ratio: float | None) -> None:
    """The table of fps per batch size, the stage shares, the golden ratio and the batch speed-up."""
    big = max(args.batches)
    print()
    print(f"frames/s in aggregate (B x frames / s), {size[0]}x{size[1]}, "
          f"{cfg.candidates.max_candidates} candidate slots, {args.frames - 2} tracked frames")
    head = "| B | " + " | ".join(modes) + (" | compile s" if "compiled" in modes else "") + " | peak RSS GiB |"
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for B in args.batches:
        cells = [f"{t.fps[B][m]:.2f}" for m in modes]
        if "compiled" in modes:
            cells.append(f"{t.compile_s[B]:.1f}")
        print(f"| {B} | " + " | ".join(cells) + f" | {t.rss[B]:.2f} |")
    print()
    for mode in modes:
        print(f"stage shares at B={big} ({mode}): "
              + ", ".join(f"{k} {100 * v:.1f}%" for k, v in shares[mode].items()))
    if golden is not None:
        g_fps, ref_by_b, gsize = golden
        print(f"golden {gsize[0]}x{gsize[1]} '{args.golden_scenario}': {g_fps:.3f} fps; torch eager on the same clip: "
              + ", ".join(f"B={B} {f:.2f} fps ({f / g_fps:.0f}x)" for B, f in ref_by_b.items())
              + f"; ratio {ratio:.0f}x")
    if len(args.batches) > 1:
        lo = min(args.batches)
        print(f"speed-up of B={big} over B={lo} (eager, aggregate): {t.fps[big]['eager'] / t.fps[lo]['eager']:.2f}x; "
              f"peak RSS ratio {t.rss[big] / t.rss[lo]:.2f} for a batch ratio {big / lo:.0f}")
    print(f"load average now {os.getloadavg()[0]:.1f}")


def _write_json(args: argparse.Namespace, names: Sequence[str], size: tuple[int, int], t: Timings,
                shares: dict[str, dict[str, float]], golden: tuple | None, ratio: float | None) -> None:
    """Write the figures to ``args.json``."""
    g_fps, ref_by_b = (None, None) if golden is None else golden[:2]
    out = {"fps": {str(B): t.fps[B] for B in args.batches}, "golden_fps": g_fps, "ratio_golden": ratio,
           "peak_rss_gib": max(t.rss.values()), "peak_rss_gib_per_batch": {str(B): t.rss[B] for B in args.batches},
           "compile_s": {str(B): s for B, s in t.compile_s.items()}, "stage_shares": shares["eager"],
           "stage_shares_by_mode": shares,
           "stage_seconds": {str(B): s for B, s in t.stage_seconds.items()},
           "golden_ref_fps": None if ref_by_b is None else ref_by_b[1],
           "golden_ref_fps_by_batch": None if g_fps is None else {str(B): f for B, f in ref_by_b.items()},
           "size": list(size), "frames": args.frames,
           "scenarios": list(names), "threads": torch.get_num_threads(),
           "load_average": os.getloadavg()[0]}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}")


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code (2: bad arguments)."""
    args = build_parser().parse_args(argv)
    setup = _setup(args)
    if setup is None:
        return 2
    cfg, names, size, clips = setup
    modes = ["eager"] if args.no_compile else ["eager", "compiled"]
    timings = _time_batches(cfg, clips, args.batches, modes, args.repeats)
    shares = _stage_shares(timings.stage_seconds[max(args.batches)], modes)
    golden = None if args.no_golden else _golden(cfg, args, max(args.batches))
    ratio = None if golden is None else max(golden[1].values()) / golden[0]
    _print_figures(args, cfg, size, modes, timings, shares, golden, ratio)
    if args.json:
        _write_json(args, names, size, timings, shares, golden, ratio)
    return 0
