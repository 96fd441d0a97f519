"""Track the synthetic scenarios and score them against the renderer's ground truth.

    python scripts/eval_scenarios.py                       # the five scenarios of the paper
    python scripts/eval_scenarios.py --scenario rotate --json out/rotate.json
    python scripts/eval_scenarios.py --scenario my_scene.yaml --no-ablations

For each scenario: position RMSE of the body origin, median heading error,
survival (share of frames within 30 cm), the correct share (frames after the
elimination window where the reported candidate is within 10 deg and 30 cm of
the truth), the candidate choice (the reported candidate is the alive one
nearest the truth) and any track failure (``torchtrack.metrics``); then the
paper's ablations (docs/evaluation.md): without ``W_s`` and ``p_B`` in (11)
(``no_shape``), and the region from flow only (``flow_only``) or from disparity
only (``depth_only``). Scenarios of one image size are tracked as one batch.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from tqdm import tqdm

from torchtrack.camera import Camera
from torchtrack.cli.status import LossMonitor
from torchtrack.config import Config, ConfigError, load_config, resolve_device
from torchtrack.metrics import track_metrics
from torchtrack.runner import Frame, outputs_to_numpy, run
from torchtrack.tracker import Tracker

PAPER_SCENARIOS = ("rotate", "cross", "overlap", "approach", "occlude")
VARIANTS = {
    "full": {},
    "no_shape": {"ekf.use_shape": False},
    "flow_only": {"region.cues": "flow"},
    "depth_only": {"region.cues": "disparity"},
}


class Rendered:
    """All frames of one scenario, rendered once and kept in memory.

    :meth:`save` and :meth:`load` keep the frames in an ``.npz`` file (8-bit
    images when the scenario quantizes them, so that a loaded scene is the
    rendered one exactly), as ``scripts/eval_suite.py`` caches its scenes.
    """

    def __init__(self, scenario, device, *, progress: bool = True) -> None:
        from torchtrack.synth.sequence import init_box, iter_frames

        self.name = scenario.name
        self.camera = scenario.camera(device=device)
        lefts, rights, truth = [], [], []
        box = None
        for fr in tqdm(iter_frames(scenario, device=device), total=scenario.frames, disable=not progress,
                       desc=f"render {scenario.name}", unit="frame", leave=False):
            lefts.append(fr.left)
            rights.append(fr.right)
            state = fr.states.get(scenario.target)
            truth.append(np.full(12, np.nan) if state is None else np.asarray(state, dtype=np.float64))
            if box is None:
                b = init_box(fr.mask, scenario.target)  # inclusive pixels, as the tracker takes them
                box = b if b is not None else (math.nan,) * 4
        self.left = torch.stack(lefts)
        self.right = torch.stack(rights)
        self.truth = np.stack(truth)
        self.box = torch.tensor(box, dtype=torch.float32, device=device)

    def save(self, path: Path) -> Path:
        """Write the frames, truth and box to ``path`` (``.npz``; written atomically)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        left, right = self.left.cpu().numpy(), self.right.cpu().numpy()
        whole = bool(np.array_equal(left, np.round(left)) and np.array_equal(right, np.round(right))
                     and left.min() >= 0 and right.min() >= 0 and left.max() <= 255 and right.max() <= 255)
        if whole:
            left, right = left.astype(np.uint8), right.astype(np.uint8)
        # A name of this process' own: two runs that share a cache may render the same scene at once,
        # and each then replaces the file with a whole one of its own (the same frames).
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp.npz")
        try:
            np.savez_compressed(tmp, left=left, right=right, truth=self.truth, box=self.box.cpu().numpy(),
                                name=np.array(self.name))
            tmp.replace(path)
        finally:
            tmp.unlink(missing_ok=True)
        return path

    @classmethod
    def load(cls, path: Path, scenario, device) -> "Rendered":
        """The frames :meth:`save` wrote for ``scenario`` (whose camera is taken from the scenario)."""
        with np.load(Path(path)) as z:
            self = cls.__new__(cls)
            self.name = scenario.name
            self.camera = scenario.camera(device=device)
            self.left = torch.as_tensor(z["left"].astype(np.float32), device=device)
            self.right = torch.as_tensor(z["right"].astype(np.float32), device=device)
            self.truth = z["truth"].astype(np.float64)
            self.box = torch.as_tensor(z["box"], dtype=torch.float32, device=device)
        if self.frames != scenario.frames or self.size != (scenario.height, scenario.width):
            raise ValueError(f"{path}: holds {self.frames} frames of {self.size}, the scenario "
                             f"{scenario.frames} of {(scenario.height, scenario.width)}")
        return self

    @property
    def frames(self) -> int:
        return self.left.shape[0]

    @property
    def size(self) -> tuple[int, int]:
        return tuple(self.left.shape[-2:])


def track_batch(seqs: Sequence[Rendered], cfg: Config, desc: str = "track",
                progress: bool = True) -> list[dict[str, np.ndarray]]:
    """Track the target of every rendered scenario (one batch, one image size); per-frame arrays per scenario
    (``frame``, ``state``, ``cand``, ``alive``, ``reported``, ``flags``, ``truth``, and ``seconds`` of the batch)."""
    cams = Camera.cat([s.camera for s in seqs])
    trk = Tracker(cfg, cams, boxes=torch.stack([s.box for s in seqs]))
    S, dev = len(seqs), cams.f.device
    rec = [{"state": [], "cand": [], "alive": [], "reported": [], "flags": [], "frame": []} for _ in seqs]
    monitors = [LossMonitor.from_config(cfg) for _ in seqs]   # the verdict batch_track would give
    q_cw = cams.Q_cw.cpu().double().numpy()
    everyone = torch.ones(S, dtype=torch.bool, device=dev)

    def read(t: int) -> Frame:
        return Frame(torch.stack([s.left[min(t, s.frames - 1)] for s in seqs]),
                     torch.stack([s.right[min(t, s.frames - 1)] for s in seqs]), everyone)

    bar = tqdm(total=max(s.frames for s in seqs), desc=desc, unit="frame", leave=False, disable=not progress)
    start = time.perf_counter()
    for step in run(trk, read, [s.frames for s in seqs], progress=lambda n: bar.update(1)):
        if step.out is None:
            continue
        out, a = step.out, outputs_to_numpy(step.out)
        rep = a["state"][np.arange(S), a["reported"]]
        for i in np.flatnonzero(step.active.cpu().numpy()):
            r = rec[i]
            r["frame"].append(step.t)
            r["state"].append(rep[i])
            r["cand"].append(a["state"][i])
            r["alive"].append(a["alive"][i])
            r["reported"].append(int(a["reported"][i]))
            r["flags"].append(int(a["flags"][i]))
            monitors[i].update(step.t, int(a["flags"][i]), bool(a["alive"][i].any()), rep[i][3:6], q_cw[i],
                               heading=float(rep[i][1]))
    elapsed = time.perf_counter() - start
    bar.close()
    result = []
    for i, s in enumerate(seqs):
        r = {k: np.asarray(v) for k, v in rec[i].items()}
        r["seconds"] = elapsed
        r["truth"] = s.truth[r["frame"]]
        r["verdict"] = monitors[i].result(s.frames - 1)
        result.append(r)
    return result


def score(run: dict[str, np.ndarray], cfg: Config) -> dict[str, Any]:
    """Figures of one tracked scenario (the elimination window after initialisation is skipped)."""
    out = track_metrics(run["state"], run["truth"], candidates=run["cand"], alive=run["alive"],
                        reported=run["reported"], skip=cfg.candidates.elim_frames, frames=run["frame"])
    if "verdict" in run:   # what the tool itself says: tracked, lost at frame k, failed to start
        out["verdict"] = run["verdict"].status
        out["verdict_frame"] = run["verdict"].frame
    return out


def evaluate(scenarios: Sequence, cfg: Config, *, ablations: bool = True, device=None,
             variants: Sequence[str] | None = None) -> dict[str, Any]:
    """Render, track and score; returns the JSON layout of ``--json``.

    ``variants`` (default: all, or only ``full`` without ``ablations``) picks which of
    :data:`VARIANTS` run; the report holds the full method's figures when ``full`` ran
    and an ``ablations`` entry with whichever ablations ran.
    """
    device = device or resolve_device(cfg)
    rendered = [Rendered(sc, device) for sc in scenarios]
    groups: dict[tuple[int, int], list[int]] = {}
    for i, r in enumerate(rendered):
        groups.setdefault(r.size, []).append(i)
    chosen = list(variants) if variants else (list(VARIANTS) if ablations else ["full"])
    unknown = [v for v in chosen if v not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown variants {unknown}; valid: {list(VARIANTS)}")
    runs: dict[str, list] = {v: [None] * len(rendered) for v in chosen}
    for name in chosen:
        change = VARIANTS[name]
        vcfg = cfg.replace(**change) if change else cfg
        for idx in groups.values():
            out = track_batch([rendered[i] for i in idx], vcfg, desc=f"{name}")
            for i, run in zip(idx, out):
                runs[name][i] = run
    report: dict[str, Any] = {}
    for i, r in enumerate(rendered):
        entry: dict[str, Any] = {}
        if "full" in runs:
            run = runs["full"][i]
            entry.update(score(run, cfg), seconds=run["seconds"])
            entry["errors_m"] = np.linalg.norm(run["state"][:, 3:6] - run["truth"][:, 3:6],
                                               axis=-1).round(4).tolist()
        abl = {name: score(runs[name][i], cfg) for name in chosen if name != "full"}
        if abl:
            entry["ablations"] = abl
        report[r.name] = entry
    return report


def format_table(report: dict[str, Any]) -> str:
    """The scenario table (Markdown)."""
    head = ("| scenario | RMSE (cm) | heading median (deg) | max error (cm) | survival | correct share "
            "| candidate choice | track failure | no shape RMSE (cm) | flow-only survival | depth-only survival |")
    rows = [head, "|" + "---|" * 11]
    def cell(entry: dict | None, key: str, scale: float = 1.0, digits: int = 2) -> str:
        return "-" if not entry or key not in entry else f"{scale * entry[key]:.{digits}f}"

    def failure(entry: dict) -> str:
        if "track_failure" not in entry:
            return "-"
        return f"at frame {entry['failure_frame']}" if entry["track_failure"] else "no"

    for name, e in report.items():
        ab = e.get("ablations", {})
        rows.append(
            f"| {name} | {cell(e, 'rmse_m', 100, 1)} | {cell(e, 'heading_median_deg', 1, 1)} "
            f"| {cell(e, 'max_error_m', 100, 1)} | {cell(e, 'survival')} | {cell(e, 'correct_share')} "
            f"| {cell(e, 'candidate_choice')} | {failure(e)} "
            f"| {cell(ab.get('no_shape'), 'rmse_m', 100, 1)} | {cell(ab.get('flow_only'), 'survival')} "
            f"| {cell(ab.get('depth_only'), 'survival')} |")
    return "\n".join(rows)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eval_scenarios.py", description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", nargs="+", default=list(PAPER_SCENARIOS),
                   help="scenario names or YAML files (default: %(default)s)")
    p.add_argument("--json", type=Path, help="write the figures as JSON here")
    p.add_argument("--markdown", type=Path, help="write the table as Markdown here")
    p.add_argument("--frames", type=int, help="override every scenario's frame count")
    p.add_argument("--size", help="override the image size, WxH")
    p.add_argument("--no-ablations", action="store_true", help="only the full method")
    p.add_argument("--variants", nargs="+", choices=list(VARIANTS),
                   help="which runs to make (default: all; with --no-ablations: full)")
    p.add_argument("--merge", type=Path, help="a JSON of an earlier run to merge into (--json is then written "
                                              "with both; this run's figures win)")
    add_config_options(p)
    return p


def config_and_size(args: argparse.Namespace) -> tuple[Config, tuple[int, int] | None]:
    """The configuration of ``--config``/``--set``/``--device`` and the ``--size`` WxH (or None)."""
    overrides = list(args.set) + ([f"device={args.device}"] if args.device else [])
    cfg = load_config(args.config, overrides)
    size = None
    if args.size:
        w, h = args.size.lower().split("x")
        size = (int(w), int(h))
    return cfg, size


def add_config_options(p: argparse.ArgumentParser) -> None:
    """``--config``, ``--set`` and ``--device``, shared by the evaluation tools."""
    p.add_argument("--config", action="append", default=[], type=Path, help="config YAML (repeatable)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override")
    p.add_argument("--device", choices=("cpu", "cuda", "auto"), help="overrides the config's device")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from torchtrack.synth.scenarios import ScenarioError, load_scenario

    try:
        cfg, size = config_and_size(args)
        scenarios = [load_scenario(s, frames=args.frames, size=size) for s in args.scenario]
    except (ConfigError, ScenarioError, ValueError) as e:
        print(f"eval_scenarios: {e}", file=sys.stderr)
        return 2
    report = evaluate(scenarios, cfg, ablations=not args.no_ablations, variants=args.variants)
    if args.merge:
        try:
            earlier = json.loads(args.merge.read_text())
        except (OSError, ValueError) as e:
            print(f"eval_scenarios: {args.merge}: cannot read it ({e})", file=sys.stderr)
            return 2
        for name, entry in report.items():
            old = earlier.setdefault(name, {})
            ablations = {**old.get("ablations", {}), **entry.pop("ablations", {})}
            old.update(entry)
            if ablations:
                old["ablations"] = ablations
        report = earlier
    table = format_table(report)
    print(table)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(args.json.suffix + ".tmp")
        tmp.write_text(json.dumps(report, indent=2))
        tmp.replace(args.json)
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
