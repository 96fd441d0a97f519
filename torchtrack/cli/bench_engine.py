"""The engines of ``batch_track`` side by side: the same clips through ``--engine local`` and ``--engine ray``.

    python scripts/bench_engine.py                                  # 64 clips, B = 32, local 2 threads, Ray 2 x 1
    python scripts/bench_engine.py --clips 16 --batch-size 8 --frames 6 --json out/bench_engine.json

Every scenario of the synthetic set is rendered once into a dataset folder (``--size``,
``--frames``; kept in the torchtrack cache folder, ``bench_engine/``), and ``--clips`` dataset
folders are laid out from them in turn (hard links where the file system allows). Both engines
track them with the same arguments, one after the other in this process: the local engine with
``--local-threads`` torch threads, then a Ray instance of the benchmark's own with ``--workers``
workers of ``--threads-per-worker`` threads (its CPUs are ``workers x threads``).

Printed, per engine: the wall seconds of the command and the frames per second over them (all
frames of all clips), the tracking seconds (``track_s`` of the summaries, per batch) and, for the
Ray path, where the rest of a batch's round trip went: inside the batch but outside the tracker
(reading frames, writing results, building the tracker: the same work as the local engine's),
and Ray's own (scheduling, serialising the batch and its reply, the workers' messages); the
start of the Ray instance and of the workers is once per run and printed apart. Peak memory is
each worker's resident set (VmHWM) over its batches.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import torch

from torchtrack.cli import batch_track as bt
from torchtrack.cli.outputs import read_json

LOCAL, RAY = "local", "ray"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench_engine", description=__doc__.split("\n")[0])
    p.add_argument("--clips", type=int, default=64, help="dataset folders tracked (default 64)")
    p.add_argument("--batch-size", type=int, default=32, help="--batch-size of both runs (default 32)")
    p.add_argument("--frames", type=int, default=10, help="frames per clip (default 10; two initialise)")
    p.add_argument("--size", type=int, nargs=2, default=[320, 240], metavar=("W", "H"), help="image size")
    p.add_argument("--scenario", nargs="+", default=None, help="scenarios (default: the whole set)")
    p.add_argument("--local-threads", type=int, default=2, help="torch threads of the local engine (default 2)")
    p.add_argument("--workers", type=int, default=2, help="Ray workers (default 2)")
    p.add_argument("--threads-per-worker", type=int, default=1, help="torch threads per worker (default 1)")
    p.add_argument("--compile", action="store_true", help="--compile for both runs")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for both runs (default candidates.max_candidates=4)")
    p.add_argument("--cache", type=Path, default=None, help="folder of the rendered clips "
                   "(default: the torchtrack cache folder, bench_engine/)")
    p.add_argument("--json", type=Path, default=None, help="write the figures here")
    return p


def lay_out(cache: Path, names: Sequence[str], clips: int, frames: int, size: tuple[int, int]) -> Path:
    """``clips`` dataset folders, ``NNNN_<scenario>``, cycling through the scenarios ``names``."""
    sources = [bt.scenario_dataset(n, cache, size=size, frames=frames, progress=False) for n in names]
    root = cache / f"clips_{size[0]}x{size[1]}_{frames}f_{clips}_{'-'.join(names)}"
    if root.is_dir() and len(list(root.iterdir())) == clips:
        return root
    shutil.rmtree(root, ignore_errors=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=cache))
    for i in range(clips):
        src = sources[i % len(sources)]
        try:
            shutil.copytree(src, tmp / f"{i:04d}_{src.name}", copy_function=os.link)
        except OSError:
            shutil.copytree(src, tmp / f"{i:04d}_{src.name}", dirs_exist_ok=True)
    os.replace(tmp, root)
    return root


def batch_seconds(out: Path) -> list[dict[str, float]]:
    """Per batch, from the summaries: its ``track_s`` and ``total_s`` (the last sequence's to finish)."""
    batches: dict[tuple, dict[str, float]] = {}
    for path in sorted(out.glob("*/summary.json")):
        s = read_json(path) or {}
        key = tuple(s["batch"]["sequences"])
        b = batches.setdefault(key, {"track_s": 0.0, "total_s": 0.0})
        b["track_s"] = max(b["track_s"], s["timings"]["track_s"])
        b["total_s"] = max(b["total_s"], s["timings"]["total_s"])
    return list(batches.values())


def _run(engine: str, argv: list[str], out: Path, threads: int, ray_engine=None) -> dict[str, Any]:
    """One ``batch_track`` command, timed; its figures."""
    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):   # the list of results
        rc = bt.main([*argv, "--out", str(out)], engine=ray_engine)
    wall = time.perf_counter() - t0
    if rc not in (bt.EXIT_OK, bt.EXIT_LOST, bt.EXIT_NOT_STARTED):
        raise RuntimeError(f"the {engine} run ended with exit code {rc}")
    batches = batch_seconds(out)
    frames = sum((read_json(p) or {})["frames"]["used"] for p in out.glob("*/summary.json"))
    got = {"wall_s": wall, "frames": frames, "fps": frames / wall, "batches": len(batches),
           "track_s": sum(b["track_s"] for b in batches), "in_batch_s": sum(b["total_s"] for b in batches)}
    if ray_engine is not None:
        records = ray_engine.batches
        got.update(startup_s=ray_engine.startup_s, round_trip_s=sum(r["round_trip_s"] for r in records),
                   worker_s=sum(r["seconds"] for r in records),
                   peak_rss_gib=max((r["peak_rss_gib"] for r in records), default=None))
    got["outside_in_batch"] = (got["in_batch_s"] - got["track_s"]) / got["track_s"]
    return got


def _print(figures: dict[str, dict[str, Any]], args: argparse.Namespace) -> None:
    local, ray = figures[LOCAL], figures[RAY]
    print()
    print(f"{args.clips} clips x {args.frames} frames at {args.size[0]}x{args.size[1]}, --batch-size {args.batch_size}"
          f"{', compiled' if args.compile else ', eager'}; load average {os.getloadavg()[0]:.1f}")
    print("| engine | wall s | frames/s | tracking s (sum of batches) | outside the tracker in the batches |")
    print("|---|---|---|---|---|")
    for name, f, label in ((LOCAL, local, f"local, {args.local_threads} threads"),
                           (RAY, ray, f"ray, {args.workers} workers x {args.threads_per_worker} thread(s)")):
        print(f"| {label} | {f['wall_s']:.1f} | {f['fps']:.2f} | {f['track_s']:.1f} | "
              f"{100 * f['outside_in_batch']:.1f} % |")
    own = ray["round_trip_s"] - ray["in_batch_s"]
    path = ray["round_trip_s"] - ray["track_s"]
    steady = ray["frames"] / (ray["wall_s"] - ray["startup_s"])   # the instance started before the command
    print()
    print(f"Ray path, over the tracking time: outside the tracker {100 * path / ray['track_s']:.1f} % "
          f"(Ray's own: scheduling, serialisation, messages {100 * own / ray['track_s']:.1f} %; "
          f"reading, writing, building the tracker {100 * ray['outside_in_batch']:.1f} %)")
    print(f"once per run: the Ray instance {ray['cluster_s']:.1f} s, its workers {ray['startup_s']:.1f} s; "
          f"without them {steady:.2f} frames/s ({100 * (steady / local['fps'] - 1):+.1f} % on the local engine; "
          f"with them {100 * (ray['fps'] / local['fps'] - 1):+.1f} %)")
    print(f"per batch of {args.batch_size}: {ray['worker_s'] / ray['batches']:.1f} s in the worker "
          f"({ray['track_s'] / ray['batches']:.1f} s tracking), peak RSS per worker {ray['peak_rss_gib']:.2f} GiB")


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit code (2: bad arguments or no Ray)."""
    args = build_parser().parse_args(argv)
    try:
        import ray
    except ImportError:
        print("bench_engine: needs Ray: pip install 'torchtrack[ray]'", file=sys.stderr)
        return 2
    from torchtrack.cli.engine_ray import RayEngine
    from torchtrack.synth.scenarios import scenario_names

    names = args.scenario or scenario_names()
    size = (int(args.size[0]), int(args.size[1]))
    cache = args.cache or bt.default_cache() / "bench_engine"
    t0 = time.perf_counter()
    data = lay_out(cache, names, args.clips, args.frames, size)
    print(f"{args.clips} clips of {len(names)} scenarios in {data} ({time.perf_counter() - t0:.1f} s)", flush=True)
    common = [str(data), "--batch-size", str(args.batch_size), "--quiet",
              *(["--compile"] if args.compile else []),
              *(x for kv in ["candidates.max_candidates=4", *args.set] for x in ("--set", kv))]
    figures: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="bench_engine.") as tmp:
        figures[LOCAL] = _run(LOCAL, common, Path(tmp) / LOCAL, args.local_threads)
        print(f"local: {figures[LOCAL]['fps']:.2f} frames/s", flush=True)
        t0 = time.perf_counter()
        ray.init(num_cpus=args.workers * args.threads_per_worker, include_dashboard=False, logging_level="warning")
        cluster_s = time.perf_counter() - t0
        try:
            engine = RayEngine(workers=args.workers, threads=args.threads_per_worker, quiet=True)
            figures[RAY] = _run(RAY, [*common, "--engine", "ray"], Path(tmp) / RAY, args.local_threads, engine)
        finally:
            ray.shutdown()
        figures[RAY]["cluster_s"] = cluster_s
    _print(figures, args)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"args": {k: (str(v) if isinstance(v, Path) else v)
                                                  for k, v in vars(args).items()}, **figures}, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
