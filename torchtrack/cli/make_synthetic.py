"""``make_synthetic``: render a scenario into a dataset folder (``docs/dataset.md`` layout).

    python scripts/make_synthetic.py --scenario rotate --out data/synthetic/rotate
    python scripts/make_synthetic.py --scenario my_scene.yaml --out out/mine --frames 40 \\
        --size 640x480 --seed 3 --set render.noise=0 --set people.0.speed=1.3
    python scripts/make_synthetic.py --scenario cross --out data/cross_sbs --frames-format side_by_side

``--scenario`` takes a built-in name (``--list`` prints them) or the path of a
scenario YAML file (schema in ``docs/synthetic.md``).
"""
from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

from tqdm import tqdm

from torchtrack.io import DatasetError, write_dataset
from torchtrack.io.writer import FRAME_FORMATS
from torchtrack.synth.scenarios import Scenario, ScenarioError, load_scenario, scenario_names
from torchtrack.synth.sequence import calibration, init_box, iter_frames, to_dataset_frame

__all__ = ["main", "build_parser", "write_scenario"]

RENDERER = "torchtrack.synth 0.1.0"


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size must look like WIDTHxHEIGHT (e.g. 320x240), got {text!r}")
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"--size must be positive, got {text!r}")
    return w, h


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="make_synthetic", description="Render a synthetic stereo scenario "
                                 "into a dataset folder (images, calibration, init box, ground truth).")
    ap.add_argument("--scenario", help="built-in name or path of a scenario YAML file")
    ap.add_argument("--out", type=Path, help="dataset folder to create")
    ap.add_argument("--frames", type=int, help="number of frames (overrides the scenario)")
    ap.add_argument("--size", type=_size, help="image size WIDTHxHEIGHT (the focal length scales with the width)")
    ap.add_argument("--seed", type=int, help="random seed (textures, default clothes, sensor noise)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key, e.g. render.noise=0 or people.0.speed=1.3 (repeatable)")
    ap.add_argument("--device", default="cpu", help="torch device to render on (default cpu)")
    ap.add_argument("--frames-format", choices=FRAME_FORMATS, default="png",
                    help="how to store the frames: png (default) or jpg files in left/ and right/, or mp4v video: "
                         "side_by_side or top_bottom in stereo.mp4, pair in left.mp4 + right.mp4 (lossy)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing non-empty --out folder")
    ap.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    return ap


def write_scenario(scenario: Scenario, out: Path, *, device="cpu", progress: bool = True,
                   overwrite: bool = False, frames_format: str = "png") -> Path:
    """Render every frame of ``scenario`` and write the dataset folder ``out`` (with ``init.yaml``
    holding the target's rectangle in frame 0); ``frames_format`` as :func:`torchtrack.io.write_dataset`."""
    bar = tqdm(total=scenario.frames, unit="frame", desc=scenario.name, disable=not progress)
    rendered = iter_frames(scenario, device=device)
    first = next(rendered)
    box = init_box(first.mask, scenario.target)
    init = {scenario.target: box} if box is not None else None
    meta = {"scenario": scenario.name, "description": scenario.description, "seed": scenario.seed,
            "target": scenario.target, "fps": scenario.scene.fps, "frames": scenario.frames,
            "renderer": RENDERER, "spec": scenario.spec}

    def dataset_frames():
        for fr in itertools.chain([first], rendered):
            yield to_dataset_frame(fr)
            bar.update(1)

    try:
        return write_dataset(out, dataset_frames(), calibration(scenario), init=init, meta=meta,
                             overwrite=overwrite, frames_format=frames_format)
    finally:
        bar.close()


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.list:
        for name in scenario_names():
            print(f"{name:10s} {load_scenario(name).description}")
        return 0
    if not args.scenario or not args.out:
        ap.error("--scenario and --out are required (or --list)")
    if args.frames is not None and args.frames < 1:
        ap.error(f"--frames must be >= 1, got {args.frames}")
    try:
        sc = load_scenario(args.scenario, frames=args.frames, size=args.size, seed=args.seed,
                           overrides=args.overrides)
    except ScenarioError as e:
        ap.error(str(e))
    try:
        path = write_scenario(sc, args.out, device=args.device, progress=not args.quiet,
                              overwrite=args.overwrite, frames_format=args.frames_format)
    except DatasetError as e:
        ap.error(str(e))
    print(f"wrote {sc.frames} frames of '{sc.name}' to {path}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
