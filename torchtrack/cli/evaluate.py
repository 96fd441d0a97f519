"""``evaluate``: score ``batch_track`` results against the datasets' ground truth.

    python scripts/evaluate.py out/tracks --data data/
    python scripts/evaluate.py out/tracks --data data/ --sweep --ablations --report out/report --json out/eval.json

For every sequence of RESULTS (``OUT/<sequence>/tracks.csv`` and ``summary.json``
of ``batch_track``) and its dataset folder of the same name (``gt/`` required):
position RMSE of the body origin, median heading error, survival, the correct
share, the candidate choice, the lost share and the track failure
(:func:`torchtrack.metrics.track_metrics`), per sequence and pooled over all. ``--sweep`` tracks the sequences
once more with the results' config, keeps the posterior (3) of the reported candidate and
thresholds it at every ``t_T`` to give the paper's Fig. 4 (``E_n``, ``E_p``
against ``t_T``, against the ``gt/`` mask of the target). ``--ablations``
tracks them with each override of :data:`ABLATIONS` and tabulates the same
figures. Exit code 0: done, 2: bad arguments or inputs (the message names the
path). Definitions and the report's layout: ``docs/evaluation.md``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence as Seq

import numpy as np
import torch
from tqdm import tqdm

from torchtrack.cli import run_tool
from torchtrack.cli.batch_track import MOTION_TARGET, SUMMARY, output_names, source_differs
from torchtrack.cli.inputs import as_recorded
from torchtrack.cli.eval_scenarios import VARIANTS
from torchtrack.cli.outputs import TracksError, atomic_write_json, atomic_write_text, read_json, read_tracks
from torchtrack.config import Config, ConfigError, config_to_dict, load_config, resolve_device
from torchtrack.metrics import LOST_M, heading_error_deg, pool_metrics, position_error_m, track_metrics
from torchtrack.io import BatchReader, DatasetError, Sequence, batches_by_size, find_datasets, read_dataset
from torchtrack.runner import Targets, run
from torchtrack.tracker import FrameOutput, Tracker

__all__ = ["main", "build_parser", "evaluate", "EvaluationError", "TargetRun", "load_results",
           "load_datasets", "results_runs", "track_sequences", "posterior_image", "region_errors",
           "THRESHOLDS", "ABLATIONS", "METRIC_KEYS", "EXIT_OK", "EXIT_USAGE"]

EXIT_OK, EXIT_USAGE = 0, 2
THRESHOLDS = tuple(round(0.05 * i, 2) for i in range(1, 20))  # t_T = 0.05, 0.10, ..., 0.95
ABLATIONS = {name: change for name, change in VARIANTS.items() if name != "full"}
LABELS = {"full": "full method", "no_shape": "no shape observation", "flow_only": "flow-only region",
          "depth_only": "disparity-only region"}
METRIC_KEYS = ("frames", "rmse_m", "max_error_m", "heading_median_deg", "heading_mean_deg", "survival",
               "correct_share", "candidate_choice", "lost_share", "track_failure", "track_failures",
               "failure_frame")


class EvaluationError(Exception):
    """Inputs that cannot be evaluated (exit code 2); the message names the path."""


# ---------------------------------------------------------------- inputs


@dataclass
class Result:
    """One finished sequence of a ``batch_track`` output folder."""

    name: str
    folder: Path
    summary: dict
    cfg: Config


@dataclass
class TargetRun:
    """Per-frame arrays of one tracked target and its truth.

    Attributes:
        sequence, target, person: output name, target id (``tracks.csv``), person id of ``gt/``.
        frames: ``(T,)`` frame numbers (the first is the initial frame).
        state: ``(T, 12)`` reported states; ``candidates`` ``(T, K, 12)``, ``alive`` ``(T, K)``,
            ``reported`` ``(T,)`` slot.
        truth: ``(T, 12)`` true states of ``person`` (NaN rows: absent).
    """

    sequence: str
    target: int
    person: int
    frames: np.ndarray
    state: np.ndarray
    candidates: np.ndarray
    alive: np.ndarray
    reported: np.ndarray
    truth: np.ndarray


def load_results(folder: Path) -> dict[str, Result]:
    """The finished sequences of a ``batch_track`` output folder, by name."""
    if not folder.exists():
        raise EvaluationError(f"results folder {folder}: does not exist")
    if not folder.is_dir():
        raise EvaluationError(f"results folder {folder}: not a folder")
    out: dict[str, Result] = {}
    for sub in sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith(".")):
        if not (sub / SUMMARY).exists():
            continue
        summary = read_json(sub / SUMMARY)
        if not isinstance(summary, dict) or summary.get("status") != "complete" or "config" not in summary:
            raise EvaluationError(f"{sub / SUMMARY}: not a finished batch_track summary")
        if not (sub / "tracks.csv").is_file():
            raise EvaluationError(f"{sub}: no tracks.csv beside {SUMMARY}")
        try:
            cfg = load_config(base=summary["config"])
        except ConfigError as e:
            raise EvaluationError(f"{sub / SUMMARY}: config: {e}") from None
        out[sub.name] = Result(sub.name, sub, summary, cfg)
    if not out:
        raise EvaluationError(f"results folder {folder}: not batch_track output "
                              f"(no <sequence>/{SUMMARY} with a tracks.csv)")
    return out


def load_datasets(paths: Seq[Path]) -> dict[str, Sequence]:
    """Dataset folders with ``gt/``, by the output name ``batch_track`` gives them."""
    try:
        found = find_datasets(paths)
        seqs = [read_dataset(p) for p in found]
    except DatasetError as e:
        raise EvaluationError(str(e)) from None
    for s in seqs:
        if not s.has_truth:
            raise EvaluationError(f"{s.path}: no gt/ folder, nothing to compare the tracks with")
    return dict(zip(output_names([s.path for s in seqs]), seqs))


def match_sequences(results: dict[str, Result], datasets: dict[str, Sequence],
                    results_dir: Path) -> list[str]:
    """Names present in both; every dataset needs its result, made from that dataset.

    A result belongs to a dataset when the source its ``summary.json`` records (the
    fingerprint of the calibration, targets and frame list; for older results the folder)
    is the dataset's: a result of another dataset of the same name is an error.
    """
    missing = [n for n in datasets if n not in results]
    if missing:
        raise EvaluationError(
            f"{datasets[missing[0]].path}: no result named {missing[0]!r} in {results_dir} "
            f"(it holds {', '.join(sorted(results))}); sequence names must match the dataset folder names")
    for n, seq in datasets.items():
        summary = results[n].summary
        try:
            seq = datasets[n] = as_recorded(seq, summary)   # the layout and frame range it was tracked with
            why = source_differs(summary.get("source"), seq, summary)
        except DatasetError as e:
            raise EvaluationError(str(e)) from None
        if why:
            raise EvaluationError(f"{results[n].folder}: the results are not of {seq.path} ({'; '.join(why)}); "
                                  f"compare them with the dataset they were made from, or track this one")
    return list(datasets)


def _detected_person(seq: Sequence, target: int, box: Seq[float]) -> int:
    """The ``gt/`` person whose frame-0 mask box the box of a target found by detection overlaps most
    (intersection over union, at least 0.5)."""
    import torch

    from torchtrack.detection import box_overlap
    from torchtrack.synth.sequence import init_box

    mask = torch.from_numpy(seq.frame_truth(0).mask.astype(np.int64))
    persons = [int(p) for p in torch.unique(mask).tolist() if p > 0]
    boxes = [init_box(mask, p) for p in persons]
    ov = box_overlap(torch.tensor([list(box)], dtype=torch.float32), torch.tensor(boxes, dtype=torch.float32)
                     .reshape(-1, 4))[0] if persons else torch.zeros(0)
    if not persons or float(ov.max()) < 0.5:
        raise EvaluationError(f"{seq.path}: target {target} was found by detection at {list(box)}, which matches no "
                              f"person of gt/mask/000000 (best overlap {float(ov.max()) if persons else 0:.2f})")
    return persons[int(ov.argmax())]


def person_of(seq: Sequence, target: int, truth: dict[int, np.ndarray], started: dict | None = None) -> int:
    """The ``gt/`` person id of a target: the same id, ``meta.yaml``'s ``target`` for a target
    initialised from motion, or for a target found by detection (``started``, its ``summary.json``
    record, says ``init: detect``) the person its box matches in frame 0."""
    if started is not None and started.get("init") == "detect":
        return _detected_person(seq, target, started["box"])
    if target in truth:
        return target
    meta_target = seq.meta.get("target") if isinstance(seq.meta, dict) else None
    if target == MOTION_TARGET and meta_target in truth:
        return int(meta_target)
    raise EvaluationError(f"{seq.path}: target {target} of the results is no person of gt/states.csv "
                          f"(persons {sorted(truth)}; meta.yaml 'target' names the one tracked from motion)")


def results_runs(result: Result, seq: Sequence) -> list[TargetRun]:
    """The targets of one result's ``tracks.csv`` with their truth."""
    path = result.folder / "tracks.csv"
    try:
        t = read_tracks(path)
    except TracksError as e:
        raise EvaluationError(str(e)) from None
    if not len(t):
        raise EvaluationError(f"{path}: no rows")
    if t["frame"].max() >= seq.num_frames:
        raise EvaluationError(f"{path}: frame {t['frame'].max()} beyond the {seq.num_frames} frames of {seq.path}")
    truth = seq.truth_states()
    started = {t.get("id"): t for t in result.summary.get("targets", []) if isinstance(t, dict)}
    runs = []
    for tid in t.targets:
        sel = t["target"] == tid
        frames = np.unique(t["frame"][sel])
        K = int(t["candidate"][sel].max()) + 1
        fi = np.searchsorted(frames, t["frame"][sel])
        k = t["candidate"][sel]
        cand = np.full((len(frames), K, 12), np.nan)
        alive = np.zeros((len(frames), K), dtype=bool)
        cand[fi, k] = t.state[sel]
        alive[fi, k] = t["alive"][sel] == 1
        rep_rows = t["reported"][sel] == 1
        reported = np.zeros(len(frames), dtype=np.int64)
        reported[fi[rep_rows]] = k[rep_rows]
        person = person_of(seq, tid, truth, started.get(tid))
        runs.append(TargetRun(result.name, tid, person, frames, cand[np.arange(len(frames)), reported], cand,
                              alive, reported, truth[person][frames]))
    return runs


# ---------------------------------------------------------------- figures


def pooled_metrics(runs: Seq[TargetRun], skip: int) -> dict[str, Any]:
    """:func:`track_metrics` over the frames of several targets together (one target: its own).

    The shares (correct share, candidate choice, lost share) leave out the first ``skip`` frames of
    each target (the elimination window) and pool the rest; ``track_failures`` counts the targets
    with a track failure, ``failure_frame`` is the earliest (:func:`torchtrack.metrics.pool_metrics`).
    """
    out = track_metrics(np.concatenate([r.state for r in runs]), np.concatenate([r.truth for r in runs]))
    parts = []
    for r in runs:
        if not (np.isfinite(r.truth).all(-1) & np.isfinite(r.state).all(-1)).any():
            continue
        parts.append(track_metrics(r.state, r.truth, candidates=r.candidates, alive=r.alive,
                                   reported=r.reported, skip=skip, frames=r.frames))
    return pool_metrics(parts, out)


def _metrics_of(runs: Seq[TargetRun], skip: int, names: Seq[str]) -> dict[str, Any]:
    """Per sequence (its targets pooled), per target and overall figures."""
    per_seq = {}
    for name in names:
        mine = [r for r in runs if r.sequence == name]
        per_seq[name] = {**pooled_metrics(mine, skip),
                         "targets": {str(r.target): {"person": r.person, **pooled_metrics([r], skip)}
                                     for r in mine}}
    return {"sequences": per_seq, "overall": pooled_metrics(runs, skip)}


def posterior_image(out: FrameOutput, image_size: tuple[int, int], slot: torch.Tensor | None = None) -> torch.Tensor:
    """``(B, H, W)`` posterior (3) of the reported (or given) candidate in image coordinates;
    NaN where it was not evaluated (outside the candidate's window)."""
    H, W = image_size
    post = out.posterior
    B, K, hc, wc = post.shape
    idx = out.reported if slot is None else slot
    b = torch.arange(B, device=idx.device)
    p, x0, y0 = post[b, idx], out.window_x0[b, idx], out.window_y0[b, idx]
    v = (y0[:, None, None] + torch.arange(hc, device=p.device)[None, :, None]).expand_as(p)
    u = (x0[:, None, None] + torch.arange(wc, device=p.device)[None, None, :]).expand_as(p)
    ok = torch.isfinite(p) & (v >= 0) & (v < H) & (u >= 0) & (u < W)
    img = torch.full((B, H, W), math.nan, dtype=p.dtype, device=p.device)
    img[b[:, None, None].expand_as(p)[ok], v[ok], u[ok]] = p[ok]
    return img


def region_errors(posterior: np.ndarray, target: np.ndarray, thresholds: Seq[float]) -> dict[str, np.ndarray]:
    """Pixel counts of Fig. 4 for one frame.

    ``S(t_T)`` = pixels whose posterior exceeds ``t_T`` (the window's pixels only: elsewhere it
    is not evaluated). Background taken as target: ``S & ~target`` over the window's background
    pixels; target taken as background: ``target & ~S`` over all the target's pixels (those the
    window misses count as missed).

    Args:
        posterior: ``(H, W)`` float, NaN outside the window.
        target: ``(H, W)`` bool, the true silhouette of the tracked person.
        thresholds: ``(M,)`` values of ``t_T``.

    Returns:
        ``fp (M,)``, ``background ()``, ``fn (M,)``, ``target ()`` counts.

    Example:
        >>> post = np.array([[np.nan, 0.9, 0.6], [0.1, 0.4, np.nan]])
        >>> target = np.array([[True, True, False], [False, True, True]])
        >>> c = region_errors(post, target, [0.3, 0.5])
        >>> c["fp"].tolist(), int(c["background"]), c["fn"].tolist(), int(c["target"])
        ([1, 1], 2, [2, 3], 4)
    """
    window = np.isfinite(posterior)
    p = np.where(window, posterior, -np.inf)
    s = p[None] > np.asarray(thresholds, dtype=np.float64)[:, None, None]
    return {"fp": (s & ~target).sum((1, 2)), "background": np.sum(window & ~target),
            "fn": (~s & target).sum((1, 2)), "target": np.sum(target)}


def _rates(counts: dict[str, np.ndarray]) -> tuple[list[float], list[float]]:
    n_bg, n_t = float(counts["background"]), float(counts["target"])
    e_n = (counts["fp"] / n_bg).tolist() if n_bg > 0 else [math.nan] * len(counts["fp"])
    e_p = (counts["fn"] / n_t).tolist() if n_t > 0 else [math.nan] * len(counts["fn"])
    return e_n, e_p


# ---------------------------------------------------------------- tracking


@dataclass
class _Item:
    name: str
    seq: Sequence
    frames: int
    targets: list[int]
    persons: list[int]
    boxes: list[tuple | None]   # what each target started from: its box (init.yaml's, or found), None: motion


def _start_box(result: Result, seq: Sequence, target: int) -> tuple | None:
    """The box a target of ``result`` started from: the one its ``summary.json`` records (a person found
    by detection has no box in ``init.yaml``), else ``init.yaml``'s; ``None``: from motion."""
    for t in result.summary.get("targets", []):
        if isinstance(t, dict) and t.get("id") == target and t.get("box") is not None:
            return tuple(t["box"])
    return seq.init.get(target)


def track_sequences(items: Seq[_Item], cfg: Config, device: torch.device, *, batch_size: int = 8,
                    thresholds: Seq[float] | None = None, progress: bool = False,
                    desc: str = "track") -> tuple[list[TargetRun], dict[str, dict[str, np.ndarray]]]:
    """Track the targets of dataset sequences (batched by image size) as ``batch_track`` does.

    With ``thresholds``, the posterior of each reported candidate is thresholded at every
    ``t_T`` on each frame after the initial one and compared with the target's ``gt/`` mask.

    Returns:
        the runs, and per sequence the summed :func:`region_errors` counts (empty without
        ``thresholds``).
    """
    runs: list[TargetRun] = []
    counts: dict[str, dict[str, np.ndarray]] = {}
    by_seq = {id(it.seq): it for it in items}
    for batch in batches_by_size([it.seq for it in items], batch_size):
        runs.extend(_track_batch([by_seq[id(s)] for s in batch], cfg, device, thresholds, counts, progress, desc))
    return runs, counts


def _track_batch(batch: list[_Item], cfg: Config, device: torch.device, thresholds, counts,
                 progress: bool, desc: str) -> list[TargetRun]:
    reader = BatchReader([it.seq for it in batch], device=device)
    targets = Targets.of([len(it.targets) for it in batch], [box for it in batch for box in it.boxes])
    trk = Tracker(cfg, reader.cameras, seq=torch.tensor(targets.seq, device=device),
                  boxes=None if targets.boxes is None else targets.boxes.to(device))
    W, H = reader.size
    rec = [[{"frame": [], "cand": [], "alive": [], "reported": []} for _ in it.targets] for it in batch]
    initial = True
    bar = tqdm(total=max(it.frames for it in batch), desc=desc, unit="frame", leave=False, disable=not progress)
    for step in run(trk, reader.frame, [it.frames for it in batch], progress=lambda n: bar.update(1)):
        t, out = step.t, step.out
        if out is None:
            continue
        cand = out.state.detach().cpu().numpy().astype(np.float64)
        alive, rep = out.alive.cpu().numpy(), out.reported.cpu().numpy()
        post = None
        if thresholds is not None and not initial:
            post = posterior_image(out, (H, W)).cpu().numpy()
        for b, it in enumerate(batch):
            if not bool(step.active[b]):
                continue
            mask = it.seq.frame_truth(t).mask if post is not None else None
            for i, person in enumerate(it.persons):
                j = targets.first[b] + i
                r = rec[b][i]
                r["frame"].append(t)
                r["cand"].append(cand[j])
                r["alive"].append(alive[j])
                r["reported"].append(int(rep[j]))
                if post is not None:
                    c = region_errors(post[j], mask == person, thresholds)
                    acc = counts.setdefault(it.name, {k: np.zeros_like(v) for k, v in c.items()})
                    for k, v in c.items():
                        acc[k] = acc[k] + v
        initial = False
    bar.close()
    runs = []
    for b, it in enumerate(batch):
        truth = it.seq.truth_states()
        for i, (tid, person) in enumerate(zip(it.targets, it.persons)):
            r = rec[b][i]
            frames = np.array(r["frame"], dtype=np.int64)
            cand, reported = np.stack(r["cand"]), np.array(r["reported"], dtype=np.int64)
            runs.append(TargetRun(it.name, tid, person, frames, cand[np.arange(len(frames)), reported], cand,
                                  np.stack(r["alive"]), reported, truth[person][frames]))
    return runs


def _config_groups(names: Seq[str], results: dict[str, Result]) -> list[tuple[Config, list[str]]]:
    """Sequences tracked with the same config, grouped (normally one group)."""
    groups: dict[str, tuple[Config, list[str]]] = {}
    for n in names:
        key = json.dumps(config_to_dict(results[n].cfg), sort_keys=True)
        groups.setdefault(key, (results[n].cfg, []))[1].append(n)
    return list(groups.values())


def _retrack(names, results, datasets, runs_by_seq, change: dict, device_name: str | None, batch_size: int,
             thresholds, progress: bool, desc: str):
    runs: list[TargetRun] = []
    counts: dict[str, dict[str, np.ndarray]] = {}
    for cfg, group in _config_groups(names, results):
        cfg = cfg.replace(**change) if change else cfg
        if device_name:
            cfg = cfg.replace(device=device_name)
        try:
            device = resolve_device(cfg)
        except ConfigError as e:
            raise EvaluationError(str(e)) from None
        items = [_Item(n, datasets[n], int(results[n].summary["frames"]["used"]),
                       [r.target for r in runs_by_seq[n]], [r.person for r in runs_by_seq[n]],
                       [_start_box(results[n], datasets[n], r.target) for r in runs_by_seq[n]]) for n in group]
        got, c = track_sequences(items, cfg, device, batch_size=batch_size, thresholds=thresholds,
                                 progress=progress, desc=desc)
        runs.extend(got)
        counts.update(c)
    return runs, counts


def _largest_difference(runs: Seq[TargetRun], again: Seq[TargetRun]) -> float:
    """Largest body-origin distance between the results and the same sequences tracked again
    (the sweep's run): 0 up to rounding when the tracking is reproducible."""
    by_key = {(r.sequence, r.target): r for r in runs}
    worst = 0.0
    for r in again:
        old = by_key[(r.sequence, r.target)]
        if not np.array_equal(old.frames, r.frames):
            return math.inf
        d = position_error_m(old.state, r.state)
        worst = max(worst, float(np.nanmax(d)) if np.isfinite(d).any() else 0.0)
    return worst


# ---------------------------------------------------------------- evaluation


def evaluate(results_dir: Path, data: Seq[Path], *, sweep: bool = False, ablations: bool = False,
             thresholds: Seq[float] = THRESHOLDS, device: str | None = None, batch_size: int = 8,
             progress: bool = False) -> tuple[dict[str, Any], dict[str, list[TargetRun]]]:
    """All figures (the ``--json`` layout, see ``docs/evaluation.md``) and the runs behind them
    (``"results"`` and, with ``ablations``, one entry per variant)."""
    results = load_results(results_dir)
    datasets = load_datasets(data)
    names = match_sequences(results, datasets, results_dir)
    skip = {n: results[n].cfg.candidates.elim_frames for n in names}
    runs_by_seq = {n: results_runs(results[n], datasets[n]) for n in names}
    runs = [r for n in names for r in runs_by_seq[n]]
    elim = max(skip.values())
    report: dict[str, Any] = {
        "results": str(results_dir),
        "datasets": {n: str(datasets[n].path) for n in names},
        "not_evaluated": sorted(set(results) - set(names)),
        "lost_m": LOST_M,
        "skip_frames": elim,
        **_metrics_of(runs, elim, names),
        "per_frame": {f"{r.sequence}/{r.target}": {
            "frames": r.frames.tolist(),
            "position_error_m": position_error_m(r.state, r.truth).round(5).tolist(),
            "heading_error_deg": heading_error_deg(r.state[:, 1], r.truth[:, 1]).round(3).tolist()}
            for r in runs},
    }
    all_runs: dict[str, list[TargetRun]] = {"results": runs}
    if sweep:
        again, counts = _retrack(names, results, datasets, runs_by_seq, {}, device, batch_size, thresholds,
                                 progress, "sweep")
        zero = {"fp": np.zeros(len(thresholds), np.int64), "background": 0, "fn": np.zeros(len(thresholds), np.int64),
                "target": 0}  # no frame after the initial one
        total = {k: sum((counts[n][k] for n in counts), zero[k]) for k in zero}
        e_n, e_p = _rates(total)
        report["sweep"] = {
            "t_T": list(thresholds), "E_n": e_n, "E_p": e_p,
            "t_T_used": sorted({results[n].cfg.region.t_T for n in names}),
            "pixels": {"background": int(total["background"]), "target": int(total["target"])},
            "sequences": {n: dict(zip(("E_n", "E_p"), _rates(counts[n]))) for n in names if n in counts},
            "max_position_difference_m": _largest_difference(runs, again),
        }
    if ablations:
        report["ablations"] = {"full": {"overrides": {}, **_metrics_of(runs, elim, names)}}
        for variant, change in ABLATIONS.items():
            got, _ = _retrack(names, results, datasets, runs_by_seq, change, device, batch_size, None,
                              progress, variant)
            all_runs[variant] = got
            report["ablations"][variant] = {"overrides": dict(change), **_metrics_of(got, elim, names)}
    return report, all_runs


# ---------------------------------------------------------------- tables, plots, report


def _f(v: Any, scale: float = 1.0, digits: int = 1) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{scale * v:.{digits}f}"


def metrics_table(report: dict[str, Any]) -> str:
    """Per sequence and overall (Markdown)."""
    rows = ["| sequence | frames | RMSE (cm) | max error (cm) | heading median (deg) | survival "
            "| correct share | candidate choice | lost share | track failure |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    entries = list(report["sequences"].items()) + [("**overall**", report["overall"])]
    for name, m in entries:
        rows.append(f"| {name} | {m['frames']} | {_f(m['rmse_m'], 100)} | {_f(m['max_error_m'], 100)} | "
                    f"{_f(m['heading_median_deg'])} | {_f(m['survival'], 1, 2)} | {_shares(m)} |")
    return "\n".join(rows)


def _failure(m: dict[str, Any]) -> str:
    """``no``, ``at frame k`` (one target) or ``n, first at frame k`` (several)."""
    if not m.get("track_failure"):
        return "no"
    n = m.get("track_failures", 1)
    return f"at frame {m['failure_frame']}" if n <= 1 else f"{n}, first at frame {m['failure_frame']}"


def _shares(m: dict[str, Any]) -> str:
    """The correct share, candidate choice, lost share and track failure cells."""
    return (f"{_f(m.get('correct_share'), 1, 2)} | {_f(m.get('candidate_choice'), 1, 2)} | "
            f"{_f(m.get('lost_share'), 1, 2)} | {_failure(m)}")


def sweep_table(sweep: dict[str, Any]) -> str:
    """``E_n``, ``E_p`` against ``t_T`` (Markdown)."""
    rows = ["| t_T | E_n | E_p |", "|---|---|---|"]
    for t, en, ep in zip(sweep["t_T"], sweep["E_n"], sweep["E_p"]):
        rows.append(f"| {t:.2f} | {_f(en, 1, 4)} | {_f(ep, 1, 4)} |")
    return "\n".join(rows)


def ablation_table(ablations: dict[str, Any]) -> str:
    """Overall figures of each variant (Markdown)."""
    rows = ["| variant | overrides | RMSE (cm) | max error (cm) | heading median (deg) | survival "
            "| correct share | candidate choice | lost share | track failure |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for name, a in ablations.items():
        m = a["overall"]
        ov = ", ".join(f"`{k}={json.dumps(v)}`" for k, v in a["overrides"].items()) or "-"
        rows.append(f"| {LABELS.get(name, name)} | {ov} | {_f(m['rmse_m'], 100)} | {_f(m['max_error_m'], 100)} | "
                    f"{_f(m['heading_median_deg'])} | {_f(m['survival'], 1, 2)} | {_shares(m)} |")
    return "\n".join(rows)


def _save(fig, path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp)
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(tmp, 0o666 & ~mask)  # mkstemp made it private
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def plot_errors(path: Path, runs_by_variant: dict[str, list[TargetRun]], title: str) -> Path:
    """Position and heading error per frame, one line per sequence/target (and variant)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, 5.6), dpi=100)
    ax_p, ax_h = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2, sharex=None)
    styles = {"results": "-", "no_shape": "--", "flow_only": ":", "depth_only": "-."}
    for variant, runs in runs_by_variant.items():
        for r in runs:
            label = f"{r.sequence} #{r.target}"
            if len(runs_by_variant) > 1:
                label += f" ({LABELS.get('full' if variant == 'results' else variant, variant)})"
            ls = styles.get(variant, "-")
            line, = ax_p.plot(r.frames, 100 * position_error_m(r.state, r.truth), ls, marker=".", ms=3, lw=1.2,
                              label=label)
            ax_h.plot(r.frames, heading_error_deg(r.state[:, 1], r.truth[:, 1]), ls, marker=".", ms=3, lw=1.2,
                      color=line.get_color())
    ax_p.axhline(100 * LOST_M, color="grey", lw=0.8, ls="--")
    ax_p.set_ylabel("position error (cm)\n(dashed: lost)")
    ax_h.set_ylabel("heading error (deg)")
    ax_h.set_xlabel("frame")
    for ax in (ax_p, ax_h):
        ax.grid(True, alpha=0.3)
    ax_p.legend(fontsize=7, ncol=2, loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_sweep(path: Path, sweep: dict[str, Any]) -> Path:
    """Fig. 4: ``E_n`` and ``E_p`` against ``t_T``."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6, 4), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    t = np.asarray(sweep["t_T"])
    ax.plot(t, np.asarray(sweep["E_n"], dtype=float), "-o", ms=3, label="E_n: background taken as target")
    ax.plot(t, np.asarray(sweep["E_p"], dtype=float), "-s", ms=3, label="E_p: target taken as background")
    for used in sweep["t_T_used"]:
        ax.axvline(used, color="grey", lw=0.8, ls="--")
    ax.axvspan(0.2, 0.8, color="grey", alpha=0.08)
    ax.set_xlabel("t_T (dashed: the tracker's; shaded: the paper's flat range)")
    ax.set_ylabel("error rate")
    ax.set_xlim(0, 1)
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("region error rates against the threshold (Fig. 4)")
    fig.tight_layout()
    return _save(fig, path)


def _synth_command(seq: Sequence, data_arg: str) -> str | None:
    """The ``make_synthetic`` command that renders a synthetic dataset, from its ``meta.yaml``."""
    meta = seq.meta if isinstance(seq.meta, dict) else {}
    if "scenario" not in meta or "renderer" not in meta:
        return None
    try:
        from torchtrack.synth.scenarios import load_scenario

        sc = load_scenario(str(meta["scenario"]))
    except Exception:
        return None
    cmd = ["python", "scripts/make_synthetic.py", "--scenario", str(meta["scenario"]), "--out", data_arg]
    if seq.num_frames != sc.frames:
        cmd += ["--frames", str(seq.num_frames)]
    if tuple(seq.size) != (sc.width, sc.height):
        cmd += ["--size", f"{seq.size[0]}x{seq.size[1]}"]
    if meta.get("seed") is not None and meta.get("seed") != sc.seed:
        cmd += ["--seed", str(meta["seed"])]
    return shlex.join(cmd)


def write_report(folder: Path, report: dict[str, Any], runs: dict[str, list[TargetRun]],
                 commands: Seq[str]) -> Path:
    """``report.md`` and its PNG plots in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    plot_errors(folder / "errors.png", {"results": runs["results"]}, "error per frame (results)")
    lines = ["# Tracking evaluation", "", "Made with:", "", "```bash", *commands, "```", "",
             f"Position error of the body origin, heading error of `r_y`; survival: share of frames within "
             f"{100 * report['lost_m']:.0f} cm of the truth; correct share: share of the frames after the first "
             f"{report['skip_frames']} (the elimination window) where the reported candidate is alive, within "
             f"10 degrees of the true heading and {100 * report['lost_m']:.0f} cm of the true position; candidate "
             f"choice: share of the same frames where the reported candidate is the alive one nearest the truth "
             f"in heading, or any within 10 degrees of it (however far the candidates are); lost share: share "
             f"where no candidate is correct; track failure: the first lost frame after which the reported "
             f"candidate is never again correct for 10 frames in a row. Definitions: `docs/evaluation.md`.", "",
             "## Per sequence", "", metrics_table(report), "", "![error per frame](errors.png)", ""]
    if report.get("not_evaluated"):
        lines += [f"Results without a dataset given, not evaluated: {', '.join(report['not_evaluated'])}.", ""]
    if "sweep" in report:
        sw = report["sweep"]
        plot_sweep(folder / "sweep.png", sw)
        lines += ["## Region error rates against t_T (Fig. 4)", "",
                  "The sequences tracked once with the results' config; the posterior (3) of the reported "
                  "candidate thresholded at each `t_T` and compared with the `gt/` mask of the target over "
                  f"the frames after the initial one ({sw['pixels']['target']} target and "
                  f"{sw['pixels']['background']} window background pixels in all). `E_n`: window background "
                  "pixels taken as target / window background pixels; `E_p`: target pixels taken as "
                  "background / target pixels.", "",
                  "![E_n and E_p against t_T](sweep.png)", "", sweep_table(sw), ""]
    if "ablations" in report:
        plot_errors(folder / "ablations.png", runs, "error per frame: full method and ablations")
        lines += ["## Ablations", "",
                  "The sequences tracked again with one config override each (over the results' config); "
                  "the full method is the results themselves. Figures pooled over all sequences.", "",
                  ablation_table(report["ablations"]), "", "![error per frame of each variant](ablations.png)", ""]
    out = folder / "report.md"
    atomic_write_text(out, "\n".join(lines))
    return out


def plain_json(value: Any) -> Any:
    """``value`` with dict keys as strings, arrays and NumPy scalars as Python values, non-finite floats None."""
    """JSON-ready: NaN as null, NumPy as Python."""
    if isinstance(value, dict):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return plain_json(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ---------------------------------------------------------------- main


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="evaluate.py",
        description="Compare batch_track results with the datasets' ground truth: position RMSE, heading "
                    "error, survival, correct share, candidate choice, lost share, track failure; "
                    "optionally the Fig. 4 sweep and the ablations.",
        epilog="Exit codes: 0 done, 2 bad arguments or inputs. Definitions: docs/evaluation.md.")
    ap.add_argument("results", type=Path, metavar="RESULTS_DIR", help="batch_track output folder (--out)")
    ap.add_argument("--data", type=Path, nargs="+", required=True, metavar="DATASET",
                    help="the dataset folders tracked (or folders holding them), each with gt/")
    ap.add_argument("--json", type=Path, metavar="PATH", help="write the figures as JSON here")
    ap.add_argument("--report", type=Path, metavar="DIR", help="write report.md and its plots here")
    ap.add_argument("--sweep", action="store_true",
                    help="E_n and E_p against t_T in [0.05, 0.95] (tracks the sequences once more)")
    ap.add_argument("--ablations", action="store_true",
                    help="no shape observation, flow-only and disparity-only region (tracks three more times)")
    ap.add_argument("--batch-size", type=int, default=8, help="sequences tracked together (default 8)")
    ap.add_argument("--device", choices=("cpu", "cuda", "auto"), help="where to track (default: the results' config)")
    ap.add_argument("--quiet", action="store_true", help="no progress bars")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    return run_tool(build_parser(), _checked_evaluate, EvaluationError, argv,
                    finish=lambda args, result: _print_and_write(args, argv, *result), usage_code=EXIT_USAGE)


def _checked_evaluate(args: argparse.Namespace) -> tuple[dict[str, Any], dict[str, list[TargetRun]]]:
    """Check the output arguments and evaluate: ``(report, runs)``, or :class:`EvaluationError`."""
    if args.batch_size < 1:
        raise EvaluationError(f"--batch-size must be >= 1, got {args.batch_size}")
    if args.json is not None and args.json.is_dir():
        raise EvaluationError(f"--json {args.json}: is a folder")
    if args.report is not None and args.report.exists() and not args.report.is_dir():
        raise EvaluationError(f"--report {args.report}: exists and is not a folder")
    return evaluate(args.results, args.data, sweep=args.sweep, ablations=args.ablations,
                    device=args.device, batch_size=args.batch_size, progress=not args.quiet)


def _print_and_write(args: argparse.Namespace, argv: list[str], report: dict[str, Any],
                     runs: dict[str, list[TargetRun]]) -> int:
    """Print the tables and write the JSON and the report asked for; the exit code."""
    report["command"] = ["python", "scripts/evaluate.py", *argv]
    print(metrics_table(report))
    if "sweep" in report:
        print("\n" + sweep_table(report["sweep"]))
    if "ablations" in report:
        print("\n" + ablation_table(report["ablations"]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(args.json, plain_json(report))
        print(f"figures: {args.json}")
    if args.report:
        commands = _commands(report, runs, args, argv)
        print(f"report: {write_report(args.report, report, runs, commands)}")
    return EXIT_OK


def _commands(report: dict, runs, args, argv: list[str]) -> list[str]:
    """The command lines behind the report: rendering (synthetic data), tracking, this evaluation."""
    results = load_results(args.results)
    datasets = load_datasets(args.data)
    lines: list[str] = []
    for n in report["sequences"]:
        c = _synth_command(datasets[n], str(datasets[n].path))
        if c and c not in lines:
            lines.append(c)
    for n in report["sequences"]:
        cmd = results[n].summary.get("command")
        if cmd:
            c = shlex.join(["python", "scripts/batch_track.py", *cmd[1:]] if cmd[0] == "torchtrack" else cmd)
            if c not in lines:
                lines.append(c)
    lines.append(shlex.join(["python", "scripts/evaluate.py", *argv]))
    return lines


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
