#!/usr/bin/env python
"""Benchmark SAD disparity and flow: pixel-displacement evaluations per second, beside OpenCV StereoBM.

Usage:
    python scripts/bench_matching.py [--json PATH] [--batches 1 8 32] [--repeat 3] [--no-compile]

Disparity at 320x240 with d_max 128 (129 displacements) and W 7; flow with
R 10 (441 displacements); B = 1, 8, 32; eager and ``torch.compile``d (the
per-chunk kernels), for a few chunk sizes. OpenCV StereoBM runs on the same
image with numDisparities 128, blockSize 7, with as many OpenCV threads as
each row's torch threads, so every ratio compares like with like. A rate is
``B * H * W * displacements / seconds`` (best of ``--repeat``). ``--json``
writes ``stereobm_rate`` (at the thread count of the best disparity
configuration), ``stereobm_rates`` (per thread count), ``disparity_rate``,
``flow_rate`` (best configuration at the largest B), ``ratio`` =
disparity_rate / stereobm_rate, ``peak_rss_gib`` and the full table.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from torchtrack.config import Config  # noqa: E402
from torchtrack.matching import disparity, optical_flow  # noqa: E402

H, W = 240, 320


def scene(b: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Smooth random texture, the right image shifted by 7 px."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, (b, H // 4 + 1, W // 4 + 8)).astype(np.float32)
    img = np.stack([cv2.resize(x, None, fx=4, fy=4, interpolation=cv2.INTER_LINEAR) for x in base])
    left = torch.from_numpy(np.round(img[:, :H, 7:W + 7]).copy())
    right = torch.from_numpy(np.round(img[:, :H, :W]).copy())
    return left, right


def timed(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument("--chunks", type=int, nargs="+", default=[8, 16, 32])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--compiled-chunk", type=int, default=16, help="chunk of the compiled runs")
    ap.add_argument("--threads", type=int, nargs="+", default=[torch.get_num_threads()])
    ap.add_argument("--no-compile", action="store_true")
    args = ap.parse_args(argv)

    left1, right1 = scene(1)
    l8, r8 = left1[0].numpy().astype(np.uint8), right1[0].numpy().astype(np.uint8)
    bm = cv2.StereoBM_create(numDisparities=128, blockSize=7)
    stereobm = {}  # threads -> (seconds, rate)
    for threads in args.threads:
        cv2.setNumThreads(threads)
        bm.compute(l8, r8)
        t_bm = timed(lambda: bm.compute(l8, r8), max(args.repeat, 10))
        stereobm[threads] = (t_bm, H * W * 128 / t_bm)

    base = Config().replace(**{"matching.scale_with_width": False, "matching.d_max": 128,
                               "matching.flow_radius": 10, "matching.sad_window": 7})
    modes = ["eager"] + ([] if args.no_compile else ["compiled"])
    rows = []
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}, "
          f"load average {os.getloadavg()[0]:.1f}")
    for threads, (t_bm, rate) in stereobm.items():
        print(f"StereoBM 320x240 D 128 W 7, {threads} thread(s): {t_bm * 1e3:.2f} ms, "
              f"{rate / 1e6:,.0f} M pixel-disparities/s")
    print(f"{'stage':<10} {'mode':<9} {'chunk':>5} {'thr':>3} {'B':>3} {'ms/frame':>9} {'M px-disp/s':>12} "
          f"{'x StereoBM':>10}")
    for b in args.batches:
        left, right = scene(b)
        prev = torch.roll(left, (1, -2), dims=(1, 2))
        runs = [("eager", c) for c in args.chunks] + [("compiled", args.compiled_chunk) for _ in modes[1:]]
        for threads in args.threads:
            torch.set_num_threads(threads)
            bm_rate = stereobm[threads][1]
            for mode, chunk in runs:
                cfg = base.replace(**{"matching.chunk": chunk, "matching.compile": mode == "compiled"})
                for stage, fn, n_disp in (
                        ("disparity", lambda: disparity(left, right, cfg), 129),
                        ("flow", lambda: optical_flow(prev, left, cfg), 441)):
                    fn()  # warm-up (compiles)
                    t = timed(fn, args.repeat)
                    rate = b * H * W * n_disp / t
                    rows.append({"stage": stage, "mode": mode, "chunk": chunk, "threads": threads, "B": b,
                                 "seconds": t, "rate": rate, "ratio": rate / bm_rate})
                    print(f"{stage:<10} {mode:<9} {chunk:>5} {threads:>3} {b:>3} {t / b * 1e3:9.1f} "
                          f"{rate / 1e6:12,.0f} {rate / bm_rate:10.3f}", flush=True)
    big = max(args.batches)
    best = {s: max((r for r in rows if r["stage"] == s and r["B"] == big), key=lambda r: r["rate"])
            for s in ("disparity", "flow")}
    stereobm_rate = stereobm[best["disparity"]["threads"]][1]
    out = {"stereobm_rate": stereobm_rate, "stereobm_rates": {str(k): v[1] for k, v in stereobm.items()},
           "disparity_rate": best["disparity"]["rate"],
           "flow_rate": best["flow"]["rate"], "ratio": best["disparity"]["rate"] / stereobm_rate,
           "peak_rss_gib": peak_rss_gib(), "best": best, "table": rows,
           "torch": torch.__version__, "load_average": os.getloadavg()[0]}
    print(f"best at B={big}: disparity {out['disparity_rate'] / 1e6:,.0f} M/s ({out['ratio']:.3f} x StereoBM, "
          f"{best['disparity']['mode']}, chunk {best['disparity']['chunk']}, {best['disparity']['threads']} threads), flow {out['flow_rate'] / 1e6:,.0f} M/s; "
          f"peak RSS {out['peak_rss_gib']:.2f} GiB")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
