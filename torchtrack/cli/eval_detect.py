"""How well ``init: detect`` finds the renderer's people: detection on N random scenes against their masks.

    python scripts/eval_detect.py --n 40 --seed 0                  # the tuning set (seeds 0-99)
    python scripts/eval_detect.py --n 40 --seed 1000 --json out/detect.json   # the evaluation set

Scene ``S`` is :func:`torchtrack.synth.random_scenes.random_scenario` of seed ``S``: its first
``detect.frames`` frames are rendered and :func:`torchtrack.detection.detect` runs on them. The
truth is frame 0's person mask: a person's box is :func:`torchtrack.synth.sequence.init_box`
around its pixels. A person is **clear** when its box does not touch the image's edge, is at least
``detect.min_height`` of the image tall and no other person's box covers a fifth of it or more (the
others are behind or in front of someone, or partly out of view). Figures:

- ``found_clear``: the share of clear persons that a detected box overlaps by at least 0.5
  (intersection over union); ``found_all``, the same over every person in view;
- ``overlap_median``: the median over clear persons of the best overlap of a detected box;
- ``unmatched``: detected boxes that overlap no person's by 0.5; ``on_nobody``: those of them of
  which less than a tenth of the pixels are a person's (an invented target: a pillar, a patch of wall).

Exit code 0 (figures, not a test); 2 on bad arguments.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from torchtrack.cli.eval_scenarios import add_config_options, config_and_size
from torchtrack.config import Config, ConfigError, resolve_device
from torchtrack.detection import box_overlap, detect

__all__ = ["main", "build_parser", "score_scene", "summarise", "truth_boxes"]

MATCH = 0.5          # a detected box matches a person's when they overlap by this much (intersection over union)
CROWDED = 0.2        # a person whose box another's covers this much is not clear
ON_NOBODY = 0.1      # a detected box with fewer person pixels than this share is on nobody


def truth_boxes(mask: torch.Tensor, min_height: float) -> dict[int, tuple[tuple[int, int, int, int], bool]]:
    """``person -> (box, clear)`` of the persons in view in ``mask (H, W)`` (module docstring)."""
    from torchtrack.synth.sequence import init_box

    H, W = mask.shape
    ids = [int(p) for p in torch.unique(mask).tolist() if p > 0]
    boxes = {p: init_box(mask, p) for p in ids}
    out = {}
    for p, b in boxes.items():
        edge = b[0] <= 0 or b[1] <= 0 or b[2] >= W or b[3] >= H
        area = (b[2] - b[0]) * (b[3] - b[1])
        covered = max([max(0, min(b[2], o[2]) - max(b[0], o[0])) * max(0, min(b[3], o[3]) - max(b[1], o[1])) / area
                       for q, o in boxes.items() if q != p], default=0.0)
        out[p] = (b, not edge and b[3] - b[1] >= min_height * H and covered < CROWDED)
    return out


def score_scene(left: torch.Tensor, right: torch.Tensor, mask: torch.Tensor, cam, cfg: Config) -> dict[str, Any]:
    """Detection on one scene's first frames ``left, right (N, H, W)`` scored against frame 0's ``mask``."""
    t0 = time.perf_counter()
    det = detect(left, right, cam, cfg)
    seconds = time.perf_counter() - t0
    truth = truth_boxes(mask, cfg.detect.min_height)
    found = torch.tensor([p.box for p in det.persons], dtype=torch.float32).reshape(-1, 4)
    true = torch.tensor([b for b, _ in truth.values()], dtype=torch.float32).reshape(-1, 4)
    ov = box_overlap(true, found) if len(true) and len(found) else torch.zeros(len(true), len(found))
    best = ov.max(1).values if ov.shape[1] else torch.zeros(len(true))
    persons = {p: {"box": list(b), "clear": clear, "overlap": round(float(best[i]), 3)}
               for i, (p, (b, clear)) in enumerate(truth.items())}
    unmatched = [j for j in range(len(found)) if not ov.shape[0] or float(ov[:, j].max()) < MATCH]
    on_nobody = 0
    for j in unmatched:
        x0, y0, x1, y1 = (int(round(v)) for v in found[j].tolist())
        if float((mask[y0:y1, x0:x1] > 0).float().mean()) < ON_NOBODY:
            on_nobody += 1
    return {"persons": persons, "found": [p.to_dict() | {"box": list(p.box)} for p in det.persons],
            "unmatched": len(unmatched), "on_nobody": on_nobody, "proposals": det.proposals,
            "rejected": det.rejected, "seconds": round(seconds, 2)}


def summarise(scenes: dict[int, dict[str, Any]]) -> dict[str, Any]:
    """The figures of the module docstring over the scored ``scenes``."""
    persons = [p for s in scenes.values() for p in s["persons"].values()]
    clear = [p for p in persons if p["clear"]]

    def share(ps):
        return sum(p["overlap"] >= MATCH for p in ps) / len(ps) if ps else float("nan")

    return {"scenes": len(scenes), "persons": len(persons), "clear": len(clear),
            "found_clear": share(clear), "found_all": share(persons),
            "overlap_median": float(np.median([p["overlap"] for p in clear])) if clear else float("nan"),
            "detected": sum(len(s["found"]) for s in scenes.values()),
            "unmatched": sum(s["unmatched"] for s in scenes.values()),
            "on_nobody": sum(s["on_nobody"] for s in scenes.values()),
            "scenes_with_one_on_nobody": sum(s["on_nobody"] > 0 for s in scenes.values()),
            "seconds_median": float(np.median([s["seconds"] for s in scenes.values()])) if scenes else float("nan")}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eval_detect", description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=20, help="number of scenes (default 20)")
    p.add_argument("--seed", type=int, default=1000, help="first seed (default 1000, the evaluation set)")
    p.add_argument("--json", type=Path, help="write every scene's scores and the summary here")
    add_config_options(p)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from torchtrack.synth.random_scenes import random_scenario
    from torchtrack.synth.scenarios import load_scenario
    from torchtrack.synth.sequence import calibration, render_frames

    args.size = None
    try:
        cfg, _ = config_and_size(args)
        device = resolve_device(cfg)
    except (ConfigError, ValueError) as e:
        print(f"eval_detect: {e}", file=sys.stderr)
        return 2
    if args.n < 1:
        print("eval_detect: --n must be >= 1", file=sys.stderr)
        return 2
    scenes = {}
    for seed in range(args.seed, args.seed + args.n):
        sc = load_scenario(random_scenario(seed), frames=cfg.detect.frames)
        frames = [render_frames([sc], t, device=device, flow=False)[0] for t in range(cfg.detect.frames)]
        left = torch.cat([f.left for f in frames]).round()
        right = torch.cat([f.right for f in frames]).round()
        scenes[seed] = score_scene(left, right, frames[0].mask[0], calibration(sc).to_camera(device=device), cfg)
        s = scenes[seed]
        line = " ".join(f"p{p}{'' if v['clear'] else '*'}:{v['overlap']:.2f}" for p, v in s["persons"].items())
        print(f"seed {seed} {sc.width}x{sc.height}: {line} | {len(s['found'])} found, {s['unmatched']} unmatched "
              f"({s['on_nobody']} on nobody), {s['seconds']:.1f} s", flush=True)
    summary = summarise(scenes)
    print(f"{summary['scenes']} scenes, seeds {args.seed}-{args.seed + args.n - 1}: clear persons found "
          f"{summary['found_clear']:.0%} of {summary['clear']} (all persons {summary['found_all']:.0%} of "
          f"{summary['persons']}), median overlap {summary['overlap_median']:.2f}; {summary['detected']} detected, "
          f"{summary['unmatched']} matching no person, {summary['on_nobody']} on nobody "
          f"(in {summary['scenes_with_one_on_nobody']} scenes); median {summary['seconds_median']:.1f} s a scene")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"summary": summary, "scenes": scenes}, indent=1))
    return 0
