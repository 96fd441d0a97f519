"""The randomised benchmark: track N random ordinary scenes and check the targets of the suite.

    python scripts/eval_suite.py --n 30 --seed 0                       # the tuning set (seeds 0-99)
    python scripts/eval_suite.py --n 100 --seed 1000 --json out/suite.json   # the evaluation set
    python scripts/eval_suite.py --n 5 --seed 40 --dump-yaml out/scenes --set ekf.acc_rot=0.02

Scene ``S`` is :func:`torchtrack.synth.random_scenes.random_scenario` of seed
``S``; seeds ``S..S+N-1`` are rendered (cached in ``--cache`` by seed and a
hash of the scenario mapping, so that a change of the generator renders anew),
tracked in batches of one image size and scored with
:mod:`torchtrack.metrics`. Printed: the distribution of each figure over
the scenes (median, 10th and 90th percentiles), the targets of the suite as
pass/fail lines and the worst scenes, each with the commands that replay it.
Exit code 0 whether or not the targets pass (they are figures, not a test);
2 on bad arguments. See docs/evaluation.md, "The benchmark suite".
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
from tqdm import tqdm

from torchtrack.config import Config, ConfigError, resolve_device
from torchtrack.cli.eval_scenarios import add_config_options, config_and_size
from torchtrack.cli.evaluate import plain_json

__all__ = ["main", "build_parser", "run_suite", "suite_scenes", "distribution", "check_targets",
           "format_report", "FIGURES", "TARGETS"]

DEFAULT_CACHE = Path(".cache") / "suite"

# Figures of each scene: key, label, scale for printing, unit, whether lower is better.
FIGURES = (
    ("rmse_m", "position RMSE", 100.0, "cm", True),
    ("heading_median_deg", "heading median", 1.0, "deg", True),
    ("max_error_m", "max position error", 100.0, "cm", True),
    ("survival", "survival", 1.0, "", False),
    ("correct_share", "correct share", 1.0, "", False),
    ("candidate_choice", "candidate choice", 1.0, "", False),
    ("lost_share", "lost share", 1.0, "", True),
)


def _nan(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _median(values) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else float("nan")


def _p90(values) -> float:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, 90)) if len(v) else float("nan")


def _share(scenes: list[dict], test) -> float:
    return float(np.mean([bool(test(e)) for e in scenes])) if scenes else float("nan")


# The targets of the suite (issue 18): name, the figure checked, its value, the limit, pass.
TARGETS = (
    ("median position RMSE <= 5 cm", lambda s: _median([_nan(e["rmse_m"]) for e in s]), 0.05, "<="),
    ("90th percentile of position RMSE <= 10 cm",
     lambda s: _p90([_nan(e["rmse_m"]) for e in s]), 0.10, "<="),
    ("heading median <= 10 deg in >= 90 % of the scenes",
     lambda s: _share(s, lambda e: _nan(e["heading_median_deg"]) <= 10.0), 0.90, ">="),
    ("median correct share >= 0.90",
     lambda s: _median([_nan(e["correct_share"]) for e in s]), 0.90, ">="),
    ("correct share >= 0.75 in >= 90 % of the scenes",
     lambda s: _share(s, lambda e: _nan(e["correct_share"]) >= 0.75), 0.90, ">="),
    ("track failure in <= 2 % of the scenes", lambda s: _share(s, lambda e: e["track_failure"]), 0.02, "<="),
    ("no track failure silent (each declared lost or failed to start by the tool)",
     lambda s: float(sum(bool(e["track_failure"]) and e.get("verdict", "tracked") == "tracked" for e in s)), 0.0, "<="),
)


def suite_scenes(seed: int, n: int, *, frames: int | None = None, size: tuple[int, int] | None = None,
                 limits: dict | None = None) -> list[dict]:
    """The scenario mappings of seeds ``seed..seed+n-1`` (``frames``/``size`` override each)."""
    from torchtrack.synth.random_scenes import random_scenario

    out = []
    for s in range(seed, seed + n):
        d = random_scenario(s, **(limits or {}))
        if frames is not None:
            d["frames"] = int(frames)
        if size is not None:
            d["image"] = {"width": int(size[0]), "height": int(size[1])}
        out.append(d)
    return out


def _kind(d: dict) -> str:
    return d["name"].split("-", 1)[1] if "-" in d["name"] else d["name"]


def run_suite(scenes: Sequence[dict], cfg: Config, *, cache: Path | None = DEFAULT_CACHE, batch_size: int = 8,
              device=None, progress: bool = True) -> dict[str, Any]:
    """Render (or load from ``cache``), track and score every scene; the ``"scenes"`` part of the JSON."""
    import torch

    from torchtrack.cli.eval_scenarios import Rendered, score, track_batch
    from torchtrack.synth.random_scenes import scenario_hash
    from torchtrack.synth.scenarios import load_scenario

    device = device or resolve_device(cfg)
    loaded = [load_scenario(d) for d in scenes]
    keys = [f"{d['seed']:05d}-{scenario_hash(d)}" for d in scenes]
    groups: dict[tuple[int, int], list[int]] = {}
    for i, sc in enumerate(loaded):
        groups.setdefault((sc.width, sc.height), []).append(i)
    batches = []
    for size in sorted(groups):
        idx = sorted(groups[size], key=lambda i: loaded[i].frames)  # similar lengths in one batch
        batches += [idx[k:k + batch_size] for k in range(0, len(idx), batch_size)]
    results: dict[int, dict] = {}
    bar = tqdm(total=len(scenes), desc="scenes", unit="scene", disable=not progress)
    for batch in batches:
        rendered, render_s = [], {}
        for i in batch:
            path = cache / f"{keys[i]}.npz" if cache is not None else None
            t0 = time.perf_counter()
            r = None
            if path is not None and path.is_file():
                try:
                    r = Rendered.load(path, loaded[i], device)
                except (OSError, ValueError, KeyError):
                    r = None
            if r is None:
                bar.set_postfix_str(f"render {loaded[i].name}")
                r = Rendered(loaded[i], device, progress=progress)
                render_s[i] = time.perf_counter() - t0
                if path is not None:
                    r.save(path)
            rendered.append(r)
        bar.set_postfix_str(f"track {len(batch)} of {loaded[batch[0]].width}x{loaded[batch[0]].height}")
        runs = track_batch(rendered, cfg, desc=f"track {len(batch)}", progress=progress)
        for i, run in zip(batch, runs):
            sc, d = loaded[i], scenes[i]
            entry = {"seed": d["seed"], "name": sc.name, "kind": _kind(d), "hash": keys[i].split("-", 1)[1],
                     "description": d.get("description", ""), "scene_frames": sc.frames,
                     "size": [sc.width, sc.height], "passers": len(d["people"]) - 1,
                     "render_seconds": render_s.get(i), "track_seconds": run["seconds"] / len(batch)}
            entry.update(score(run, cfg))
            err = np.linalg.norm(run["state"][:, 3:6] - run["truth"][:, 3:6], axis=-1)
            entry["errors_m"] = np.round(err, 4).tolist()
            entry["positions_m"] = np.round(run["state"][:, 3:6], 4).tolist()   # the reported body origin
            entry["headings_deg"] = np.round(np.degrees(run["state"][:, 1]), 2).tolist()   # its r_y
            entry["true_headings_deg"] = np.round(np.degrees(run["truth"][:, 1]), 2).tolist()
            entry["flags"] = [int(f) for f in run["flags"]]
            entry["reported_slots"] = [int(k) for k in run["reported"]]   # which candidate slot was reported
            results[i] = entry
        del rendered, runs
        if device is not None and getattr(torch.device(device), "type", "cpu") == "cuda":  # pragma: no cover
            torch.cuda.empty_cache()
        bar.update(len(batch))
    bar.close()
    return {results[i]["name"]: results[i] for i in range(len(scenes))}


def distribution(scenes: list[dict]) -> dict[str, dict[str, float]]:
    """Median, 10th and 90th percentile and mean of every figure of :data:`FIGURES` over the scenes."""
    out = {}
    for key, *_ in FIGURES:
        v = np.array([_nan(e.get(key)) for e in scenes], dtype=float)
        v = v[np.isfinite(v)]
        if len(v) == 0:
            out[key] = {"median": math.nan, "p10": math.nan, "p90": math.nan, "mean": math.nan, "n": 0}
            continue
        out[key] = {"median": float(np.median(v)), "p10": float(np.percentile(v, 10)),
                    "p90": float(np.percentile(v, 90)), "mean": float(np.mean(v)), "n": int(len(v))}
    fails = [e for e in scenes if e.get("track_failure")]
    out["track_failure"] = {"share": len(fails) / len(scenes) if scenes else math.nan, "n": len(fails),
                            # a failure the tool did not declare (verdict "tracked") is silent
                            "silent": sum(e.get("verdict", "tracked") == "tracked" for e in fails)}
    out["declared"] = {v: sum(e.get("verdict") == v for e in scenes) for v in ("tracked", "lost", "failed_to_start")}
    # declared lost or failed to start on a scene without a track failure
    out["declared"]["false_alarms"] = sum(e.get("verdict", "tracked") != "tracked" and not e.get("track_failure")
                                          for e in scenes)
    return out


def check_targets(scenes: list[dict]) -> list[dict[str, Any]]:
    """Each target of :data:`TARGETS` with its value and whether it passes."""
    out = []
    for name, fn, limit, op in TARGETS:
        value = fn(scenes) if scenes else math.nan
        ok = bool(value <= limit if op == "<=" else value >= limit) if math.isfinite(value) else False
        out.append({"target": name, "value": value, "limit": limit, "pass": ok})
    return out


def worst(scenes: list[dict], k: int = 10) -> list[dict]:
    """The ``k`` worst scenes: failures first, then by correct share, then by RMSE."""
    def key(e):
        cs = _nan(e.get("correct_share"))
        return (not e.get("track_failure"), cs if math.isfinite(cs) else -1.0, -_nan(e.get("rmse_m")))
    return sorted(scenes, key=key)[:k]


def _fmt(v: float, scale: float = 1.0, digits: int = 2) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{scale * v:.{digits}f}"


def replay_commands(entry: dict, yaml_dir: Path | None, extra: str = "") -> list[str]:
    """Commands that replay one scene: through the suite, and as a scenario YAML through eval_scenarios
    (``extra``: the run's ``--frames``/``--size`` options, which the YAML of ``--dump-yaml`` holds)."""
    cmds = [f"python scripts/eval_suite.py --n 1 --seed {entry['seed']}{extra}"]
    folder = yaml_dir or Path("out/suite_scenes")
    path = folder / f"{entry['name']}.yaml"
    if yaml_dir is None:
        cmds.append(f"python -m torchtrack.synth.random_scenes {entry['seed']} --out {folder}")
        if extra:
            return cmds[:1]  # the YAML of the generator would lack the overrides
    cmds.append(f"python scripts/eval_scenarios.py --scenario {path} --no-ablations")
    return cmds


def scene_table(scenes: list[dict]) -> str:
    """One row per scene (Markdown)."""
    rows = ["| scene | frames | size | passers | RMSE (cm) | heading median (deg) | survival | correct share "
            "| candidate choice | lost share | track failure |", "|" + "---|" * 11]
    for e in scenes:
        fail = f"at frame {e['failure_frame']}" if e.get("track_failure") else "no"
        rows.append(f"| {e['name']} | {e['scene_frames']} | {e['size'][0]}x{e['size'][1]} | {e['passers']} "
                    f"| {_fmt(e.get('rmse_m'), 100, 1)} | {_fmt(e.get('heading_median_deg'), 1, 1)} "
                    f"| {_fmt(e.get('survival'))} | {_fmt(e.get('correct_share'))} "
                    f"| {_fmt(e.get('candidate_choice'))} | {_fmt(e.get('lost_share'))} | {fail} |")
    return "\n".join(rows)


def distribution_table(dist: dict) -> str:
    """The distribution of each figure (Markdown)."""
    rows = ["| figure | median | 10th percentile | 90th percentile | mean |", "|---|---|---|---|---|"]
    for key, label, scale, unit, _ in FIGURES:
        d = dist[key]
        lab = f"{label} ({unit})" if unit else label
        digits = 1 if unit else 2
        rows.append(f"| {lab} | {_fmt(d['median'], scale, digits)} | {_fmt(d['p10'], scale, digits)} "
                    f"| {_fmt(d['p90'], scale, digits)} | {_fmt(d['mean'], scale, digits)} |")
    tf = dist["track_failure"]
    rows.append(f"| track failure (share of scenes) | {_fmt(tf['share'])} ({tf['n']}, {tf.get('silent', 0)} silent) "
                f"| | | |")
    if "declared" in dist:
        d = dist["declared"]
        rows.append(f"| declared by the tool | tracked {d['tracked']}, lost {d['lost']}, "
                    f"failed to start {d['failed_to_start']}; {d.get('false_alarms', 0)} on scenes without "
                    f"a track failure | | | |")
    return "\n".join(rows)


def targets_lines(targets: list[dict]) -> list[str]:
    out = []
    for t in targets:
        v = t["value"]
        shown = f"{100 * v:.1f} cm" if "cm" in t["target"] and "RMSE" in t["target"] else _fmt(v, 1, 3)
        out.append(f"{'PASS' if t['pass'] else 'FAIL'}  {t['target']}: {shown}")
    return out


def format_report(report: dict, *, n_worst: int = 10, yaml_dir: Path | None = None, extra: str = "") -> str:
    """The console report: distribution, targets, worst scenes with replay commands."""
    scenes = list(report["scenes"].values())
    by_kind: dict[str, list[dict]] = {}
    for e in scenes:
        by_kind.setdefault(e["kind"], []).append(e)
    lines = [f"## Suite: seeds {report['seeds'][0]}-{report['seeds'][1]} ({len(scenes)} scenes)", "",
             distribution_table(report["distribution"]), "", "Targets:", ""]
    lines += [f"    {s}" for s in targets_lines(report["targets"])]
    lines += ["", "By path kind (scenes / median RMSE cm / median heading deg / median correct share / failures):", ""]
    for kind in sorted(by_kind):
        es = by_kind[kind]
        med = lambda k: _median([_nan(e.get(k)) for e in es])  # noqa: E731
        lines.append(f"    {kind:12s} {len(es):3d}  {_fmt(med('rmse_m'), 100, 1):>6s}  "
                     f"{_fmt(med('heading_median_deg'), 1, 1):>6s}  {_fmt(med('correct_share')):>5s}  "
                     f"{sum(bool(e.get('track_failure')) for e in es)}")
    lines += ["", f"Worst {min(n_worst, len(scenes))} scenes:", ""]
    for e in worst(scenes, n_worst):
        fail = f", track failure at frame {e['failure_frame']}" if e.get("track_failure") else ""
        lines.append(f"- {e['name']} (seed {e['seed']}): RMSE {_fmt(e.get('rmse_m'), 100, 1)} cm, heading "
                     f"{_fmt(e.get('heading_median_deg'), 1, 1)} deg, correct share {_fmt(e.get('correct_share'))}, "
                     f"lost share {_fmt(e.get('lost_share'))}{fail}; {e['description']}")
        for c in replay_commands(e, yaml_dir, extra):
            lines.append(f"      {c}")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="eval_suite.py", description=__doc__.split("\n\n")[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", type=int, default=30, help="number of scenes (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="first seed (default: %(default)s; 0-99 tuning set, 1000-1099 evaluation set)")
    p.add_argument("--json", type=Path, help="write the figures of every scene and the summary as JSON here")
    p.add_argument("--markdown", type=Path, help="write the distribution, targets and scene tables here")
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE,
                   help="folder of rendered scenes (default: %(default)s)")
    p.add_argument("--no-cache", action="store_true", help="render every scene anew and keep nothing")
    p.add_argument("--batch-size", type=int, default=8, help="scenes tracked together (default: %(default)s)")
    p.add_argument("--dump-yaml", type=Path, metavar="DIR",
                   help="write each scene's scenario YAML here (replay with eval_scenarios.py --scenario)")
    p.add_argument("--frames", type=int, help="override every scene's frame count (a quick look)")
    p.add_argument("--size", help="override every scene's image size, WxH (the view is kept for 4:3)")
    p.add_argument("--worst", type=int, default=10, help="how many worst scenes to list (default: %(default)s)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument("--merge", type=Path, nargs="+", metavar="JSON",
                   help="track nothing: one report of the scenes of these --json files (parts of one suite run "
                        "side by side, e.g. --seed 1000 and --seed 1050), written to --json / --markdown")
    add_config_options(p)
    return p


def merge_reports(paths: Sequence[Path]) -> dict[str, Any]:
    """One report of the scenes of several ``--json`` files; ``ValueError`` naming the file for one that is
    not such a report, holds a scene another one holds, or ran with other config overrides."""
    scenes: dict[str, dict] = {}
    commands, overrides, seconds = [], None, {"total": 0.0, "render": 0.0, "track": 0.0}
    for path in paths:
        try:
            part = json.loads(Path(path).read_text())
            part_scenes, part_over = part["scenes"], list(part.get("config_overrides", []))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: not a report of eval_suite.py --json ({e})") from None
        if overrides is not None and part_over != overrides:
            raise ValueError(f"{path}: config overrides {part_over} differ from {overrides} of {paths[0]}")
        overrides = part_over
        if not isinstance(part_scenes, dict) or not part_scenes or not all(
                isinstance(e, dict) and isinstance(e.get("seed"), int) for e in part_scenes.values()):
            raise ValueError(f"{path}: not a report of eval_suite.py --json (no scenes with their seeds)")
        for name, e in part_scenes.items():
            if name in scenes:
                raise ValueError(f"{path}: scene {name} is in an earlier file too")
            scenes[name] = e
        commands += part["commands"] if "commands" in part else [part.get("command")]
        for k in seconds:
            seconds[k] += float((part.get("seconds") or {}).get(k) or 0.0)
    seeds = sorted(e["seed"] for e in scenes.values())
    ordered = dict(sorted(scenes.items(), key=lambda kv: kv[1]["seed"]))
    entries = list(ordered.values())
    return {"seeds": [seeds[0], seeds[-1]], "commands": commands, "config_overrides": overrides,
            "distribution": distribution(entries), "targets": check_targets(entries),
            "seconds": {**seconds, "parts": len(paths)}, "scenes": ordered}


def write_outputs(report: dict[str, Any], json_path: Path | None, markdown_path: Path | None) -> None:
    """The report as JSON (written whole, then moved into place) and as Markdown tables."""
    if json_path:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = json_path.with_suffix(json_path.suffix + ".tmp")
        try:
            tmp.write_text(json.dumps(plain_json(report), indent=1))
            tmp.replace(json_path)
        finally:
            tmp.unlink(missing_ok=True)   # nothing half-written left where the write failed
    if markdown_path:
        markdown_path.parent.mkdir(parents=True, exist_ok=True)
        markdown_path.write_text("\n\n".join([distribution_table(report["distribution"]),
                                               "\n".join(f"- {s}" for s in targets_lines(report["targets"])),
                                               scene_table(list(report["scenes"].values()))]) + "\n")


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from torchtrack.synth.random_scenes import write_yaml

    if args.merge:
        try:
            report = merge_reports(args.merge)
        except ValueError as e:
            print(f"eval_suite: {e}", file=sys.stderr)
            return 2
        print(format_report(report, n_worst=args.worst))
        print(f"\n{len(report['scenes'])} scenes from {len(args.merge)} files")
        write_outputs(report, args.json, args.markdown)
        return 0
    try:
        if args.n < 1 or args.seed < 0 or args.batch_size < 1:
            raise ValueError("--n and --batch-size must be >= 1, --seed >= 0")
        cfg, size = config_and_size(args)
        overrides = list(args.set) + ([f"device={args.device}"] if args.device else [])
        if args.frames is not None and args.frames < 2:
            raise ValueError("--frames must be >= 2")
    except (ConfigError, ValueError) as e:
        print(f"eval_suite: {e}", file=sys.stderr)
        return 2
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    start = time.perf_counter()
    scenes = suite_scenes(args.seed, args.n, frames=args.frames, size=size)
    if args.dump_yaml:
        for d in scenes:
            write_yaml(d, args.dump_yaml / f"{d['name']}.yaml")
    results = run_suite(scenes, cfg, cache=None if args.no_cache else args.cache, batch_size=args.batch_size,
                        progress=not args.quiet)
    entries = list(results.values())
    report = {
        "seeds": [args.seed, args.seed + args.n - 1],
        "command": ["python", "scripts/eval_suite.py", *(sys.argv[1:] if argv is None else list(argv))],
        "config_overrides": overrides,
        "distribution": distribution(entries),
        "targets": check_targets(entries),
        "seconds": {"total": time.perf_counter() - start,
                    "render": sum(e["render_seconds"] or 0.0 for e in entries),
                    "track": sum(e["track_seconds"] for e in entries),
                    "threads": args.threads or int(os.environ.get("OMP_NUM_THREADS", "0")) or None},
        "scenes": results,
    }
    extra = (f" --frames {args.frames}" if args.frames else "") + (f" --size {args.size}" if args.size else "")
    print(format_report(report, n_worst=args.worst, yaml_dir=args.dump_yaml, extra=extra))
    sec = report["seconds"]
    print(f"\n{len(entries)} scenes in {sec['total']:.0f} s (render {sec['render']:.0f} s, track {sec['track']:.0f} s)")
    write_outputs(report, args.json, args.markdown)
    return 0


if __name__ == "__main__":
    sys.exit(main())
