"""``--engine ray``: the batches of ``batch_track`` tracked by the workers of a Ray cluster.

    torchtrack data/ --engine ray                               # a Ray instance of the run's own, here
    torchtrack data/ --engine ray --address auto --batch-size 32 --compile
    torchtrack data/ --engine ray --address HEAD:6379 --gpus-per-worker 1

The driver (the process running the command) does what the local engine does around the
tracking: it finds the sequences, leaves out those already finished in ``--out``, groups the
others into the same batches (:func:`~torchtrack.cli.batch_track.plan_batches`), holds the
output folder's lock, shows the one progress bar and writes ``failures.json``. Each batch goes
to a worker: a Ray actor (:class:`TrackWorker`) that lives for the whole run, so its imports,
thread pool and ``torch.compile`` graphs are made once, and that tracks batch after batch with
the local engine's own :func:`~torchtrack.cli.batch_track.track_isolating` (the loop of
:func:`torchtrack.runner.run`). The worker writes the results into ``--out`` as the local
engine does, into a hidden folder renamed when complete; ``--out`` and the datasets must be on
a file system that every node sees, at the same path.

Faults. A worker that dies (killed, out of memory, its node gone) is replaced by a new one, and
its batch goes again, first, to the next idle worker, up to ``--retries`` times per batch; the
rerun leaves out the sequences this run has already finished or failed, so none is written
twice. A batch whose worker died more often than that fails its unfinished sequences, and the
other batches go on. (The driver re-runs the batch itself rather than through Ray's
``max_task_retries``: Ray counts a retry each time it finds the actor still restarting, so the
retries ran out before a worker that imports torch was back.) A sequence that fails on its
own is isolated as in the local engine. The workers tell the driver what they do through a
small actor (:class:`Ledger`): the frames tracked, each sequence finished (with its verdicts)
or failed; the driver's :class:`Dispatch` keeps the books.
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import platform
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tqdm import tqdm

from torchtrack.cli.batch_track import (Job, Options, UsageError, _finished, _remove_debris, track_isolating)
from torchtrack.cli.bench import peak_rss_gib, reset_peak_rss
from torchtrack.cli.status import TargetStatus
from torchtrack.config import Config, resolve_device

__all__ = ["RayEngine", "Dispatch", "TrackWorker", "Ledger", "placed_by_this_run", "NO_RAY"]

NO_RAY = ("--engine ray needs Ray, which is not installed: pip install 'torchtrack[ray]' "
          "(or pip install ray)")
DEFAULT_RETRIES = 3
STOP_WAIT_S = 30.0    # how long the driver waits for a killed worker to be gone
START_WAIT_S = 600.0  # how long a batch waits for a new worker when no other one is left


def _ray():
    try:
        import ray
    except ImportError:
        raise UsageError(NO_RAY) from None
    return ray


# ---------------------------------------------------------------- the workers' side


def folder_id(path: Path) -> int | None:
    """The inode of the folder ``path`` (``None``: there is none)."""
    try:
        return path.stat().st_ino
    except OSError:
        return None


def placed_by_this_run(job: Job, before: int | None) -> list[TargetStatus] | None:
    """The verdicts of ``job``'s result when this run has put it in place already, else ``None``.

    ``before`` is :func:`folder_id` of ``OUT/<sequence>`` when the run planned (an older result
    under ``--force``, or none): a complete result in another folder is this run's own (the run
    holds the output folder's lock, and a result is renamed into place while the old one still
    exists, so the two never share an inode).
    """
    now = folder_id(job.out_dir)
    summary = None if now is None or now == before else _finished(job.out_dir)
    if summary is None:
        return None
    return [TargetStatus(t["status"], t.get("frame"), t.get("since"), t.get("reason", ""))
            for t in summary.get("targets", [])]


class Ledger:
    """What the workers tell the driver, in order: frames tracked, sequences finished or failed.

    Each entry is ``(kind, sequence, value)``: ``("frames", None, n)``, ``("done", name,
    verdicts)``, ``("failed", name, failures.json entry)``. A sequence is settled once; what a
    batch run again says of it a second time is dropped.
    """

    def __init__(self) -> None:
        self.entries: list[tuple[str, str | None, Any]] = []
        self.settled: set[str] = set()

    def tell(self, kind: str, name: str | None, value: Any) -> None:
        if kind != "frames":
            if name in self.settled:
                return
            self.settled.add(name)
        self.entries.append((kind, name, value))

    def unsettled(self, names: list[str]) -> list[str]:
        return [n for n in names if n not in self.settled]

    def take(self) -> list[tuple[str, str | None, Any]]:
        entries, self.entries = self.entries, []
        return entries


class SharedFolderError(RuntimeError):
    """A worker does not see the output folder that the driver made."""


class TrackWorker:
    """A Ray actor that tracks batch after batch with ``threads`` torch threads.

    Args:
        threads: torch threads (the CPUs it asked Ray for).
        cwd: the driver's working folder: the paths of the run are read from there.
    """

    def __init__(self, threads: int, cwd: str) -> None:
        torch.set_num_threads(threads)
        self.cwd = cwd
        self.ledger = None

    def where(self) -> dict[str, Any]:
        return {"node": platform.node(), "pid": os.getpid()}

    def _tell(self, kind: str, name: str | None, value: Any) -> None:
        import ray

        ray.get(self.ledger.tell.remote(kind, name, value))  # before going on: a death loses nothing told

    def track(self, batch: list[Job], before: list[int | None], cfg: Config, opts: Options,
              ledger) -> dict[str, Any]:
        """Track ``batch`` (``before``: :func:`folder_id` of each result when the run planned), but
        the sequences this run has settled, telling the run's :class:`Ledger` actor ``ledger`` as
        it goes; returns where it ran, its seconds and peak memory."""
        import ray

        t0 = time.perf_counter()
        self.ledger = ledger
        reset_peak_rss()
        if os.path.isdir(self.cwd):
            os.chdir(self.cwd)
        if not opts.out.is_dir():
            raise SharedFolderError(
                f"the output folder {opts.out} (from {self.cwd}) is not there on node {platform.node()}: --out and "
                f"the datasets must be on a file system that every node sees, at the same path")
        open_names = set(ray.get(self.ledger.unsettled.remote([j.name for j in batch])))
        todo = []
        for job, seen in zip(batch, before):
            if job.name not in open_names:
                continue
            verdicts = placed_by_this_run(job, seen)  # finished by an earlier try of this batch
            if verdicts is None:
                todo.append(job)
            else:
                self._tell("done", job.name, verdicts)

        def report(failure: dict | None = None, done: Job | None = None) -> None:
            if failure is not None:
                self._tell("failed", failure["sequence"], failure)
            if done is not None:
                self._tell("done", done.name, done.statuses)

        if todo:
            track_isolating(todo, cfg, resolve_device(cfg), opts, report, [],
                            frames=lambda n: self._tell("frames", None, n))
        return {**self.where(), "seconds": time.perf_counter() - t0, "peak_rss_gib": peak_rss_gib()}


# ---------------------------------------------------------------- the driver's side


class ClusterBar:
    """The driver's one progress bar: the frames tracked on the whole cluster, with the sequences
    settled; ``update(1)`` counts a sequence (as the local engine's bar does)."""

    def __init__(self, frames: int, sequences: int, workers: int, opts: Options) -> None:
        self.bar = tqdm(total=frames, unit="frame", desc="frames", disable=not opts.progress, dynamic_ncols=True)
        self.sequences, self.settled, self.workers = sequences, 0, workers
        self._show()

    def frames(self, n: int) -> None:
        self.bar.update(n)

    def update(self, n: int = 1) -> None:
        self.settled += n
        self._show()

    def _show(self) -> None:
        self.bar.set_postfix_str(f"{self.settled}/{self.sequences} sequences, {self.workers} workers")

    def close(self) -> None:
        self.bar.close()


@dataclass
class RayEngine:
    """``--engine ray`` (the engine parts of :class:`~torchtrack.cli.batch_track.LocalEngine`).

    Args:
        address: the cluster to join (``auto``, ``HOST:PORT``); ``None``: a Ray instance of the
            run's own on this machine. Ray already initialised in the process (``ray.init``) is used as it is.
        workers: tracking processes (``None``: as many as the cluster's CPUs, or GPUs, hold; never
            more than there are batches).
        threads: torch threads and CPUs asked of Ray per worker.
        gpus: GPUs per worker; > 0 tracks on CUDA (Ray gives each worker its own device).
        retries: times a batch is run again after its worker died (a new worker takes the dead
            one's place each time).

    After a run, ``startup_s`` holds the seconds until every worker was ready, ``started`` where
    each worker ran (``node``, ``pid``) and ``batches`` one record per batch: its ``sequences``
    and ``frames``, the worker's ``node`` and ``pid``, ``seconds`` in the worker, ``round_trip_s``
    from sending to the result, the worker's ``peak_rss_gib``.
    """

    address: str | None = None
    workers: int | None = None
    threads: int = 1
    gpus: float = 0.0
    retries: int = DEFAULT_RETRIES
    quiet: bool = False
    startup_s: float | None = None
    started: list[dict[str, Any]] = field(default_factory=list)
    batches: list[dict[str, Any]] = field(default_factory=list)
    _pool: list = field(default_factory=list, repr=False)
    _ledger: Any = field(default=None, repr=False)
    _actor: Any = field(default=None, repr=False)
    _bar: ClusterBar | None = field(default=None, repr=False)

    @classmethod
    def from_args(cls, args) -> "RayEngine":
        """The engine of the command line ``args`` (:class:`UsageError` without Ray)."""
        _ray()
        return cls(args.address, args.workers, args.threads_per_worker or 1, args.gpus_per_worker or 0.0,
                   DEFAULT_RETRIES if args.retries is None else args.retries, quiet=args.quiet)

    def place(self, cfg: Config, device: str | None) -> tuple[Config, torch.device]:
        """The config the workers run (``device`` cuda with GPUs, else cpu) and their device; ``device``
        is the ``--device`` flag."""
        if self.gpus > 0:
            if device == "cpu":
                raise UsageError("--device cpu and --gpus-per-worker contradict each other: with GPUs the "
                                 "workers track on CUDA")
            return cfg.replace(device="cuda"), torch.device("cuda")
        if cfg.device == "cuda":
            raise UsageError("the Ray workers have no GPU unless they ask for one: give --gpus-per-worker "
                             "with --device cuda (or the config's device: cuda)")
        return cfg.replace(device="cpu"), torch.device("cpu")

    # -- the engine parts

    @contextlib.contextmanager
    def open(self, batches: list[list[Job]], opts: Options):
        """The cluster and its workers for the run (none when nothing is to be tracked)."""
        if not batches:
            yield
            return
        ray = _ray()
        started = self._connect(ray)
        try:
            self._start(ray, len(batches))
            yield
        finally:
            self._stop(ray, opts.out)
            if started:
                ray.shutdown()

    def progress(self, jobs: list[Job], opts: Options) -> ClusterBar:
        self._bar = ClusterBar(sum(j.frames for j in jobs), len(jobs), len(self._pool), opts)
        return self._bar

    def run(self, batches: list[list[Job]], cfg: Config, device: torch.device, opts: Options, report,
            failures: list[dict[str, Any]]) -> None:
        """Track ``batches`` on the workers (:class:`Dispatch`); an interrupt stops them first."""
        ray = _ray()
        try:
            Dispatch(self, ray, batches, cfg, opts, report, failures).loop()
        except BaseException:
            self._stop(ray, opts.out)   # no worker writes on once the driver has stopped
            raise

    # -- the cluster, the workers, their results

    def _result(self, ray, ref, batch: list[Job], t0: float) -> tuple[bool, str | None]:
        """Record a batch that came back: ``(whether its worker lives on, None or why the batch's
        unsettled sequences failed)``."""
        try:
            got = ray.get(ref)
        except ray.exceptions.RayTaskError as e:  # raised in the worker's own code: the worker lives on
            cause = e.cause if isinstance(getattr(e, "cause", None), BaseException) else e
            text = str(cause) if isinstance(cause, SharedFolderError) else f"{type(cause).__name__}: {cause}"
            return True, f"the worker failed: {text}"
        except ray.exceptions.RayError as e:  # the worker died (RayActorError), its node, its memory
            return False, (str(e).strip().splitlines() or [type(e).__name__])[0]
        self.batches.append({**got, "sequences": len(batch), "frames": sum(j.frames for j in batch),
                             "round_trip_s": time.perf_counter() - t0})
        return True, None

    def _connect(self, ray) -> bool:
        """Join the cluster, or start one here; whether this run started it (and so shuts it down)."""
        if ray.is_initialized():
            return False
        level = logging.WARNING if self.quiet else logging.INFO
        try:
            if self.address:
                ray.init(address=self.address, logging_level=level)
            else:
                ray.init(address="local", include_dashboard=False, logging_level=level)
        except (ConnectionError, RuntimeError, ValueError) as e:
            where = f"the Ray cluster at {self.address}" if self.address else "a Ray instance on this machine"
            raise UsageError(f"cannot start or join {where}: {e}") from None
        return True

    def _start(self, ray, n_batches: int) -> None:
        """The run's ledger and workers, ready (or :class:`UsageError`: nothing has been written)."""
        total = ray.cluster_resources()
        cpus, gpus = total.get("CPU", 0.0), total.get("GPU", 0.0)
        fit = int(cpus // self.threads)
        if self.gpus > 0:
            fit = min(fit, int(gpus // self.gpus))
        n = self.workers or fit
        if n < 1 or n > fit:
            gpu = f" and {self.gpus:g} GPU(s)" if self.gpus else ""
            ask = f"{n or 1} worker(s) of {self.threads} thread(s){gpu}"
            raise UsageError(f"the Ray cluster has {cpus:g} CPU(s) and {gpus:g} GPU(s): {ask} do not fit; "
                             f"give fewer --workers, --threads-per-worker or --gpus-per-worker")
        t0 = time.perf_counter()
        self._ledger = ray.remote(Ledger).options(num_cpus=0).remote()
        self._actor = ray.remote(TrackWorker).options(num_cpus=self.threads, num_gpus=self.gpus)
        for _ in range(min(n, n_batches)):
            self._spawn()
        try:
            self.started = ray.get([w.where.remote() for w in self._pool])
        except ray.exceptions.RayError as e:
            raise UsageError(f"the Ray workers could not start: {e}") from None
        self.startup_s = time.perf_counter() - t0

    def _spawn(self):
        """A new worker, in the pool (Ray restarts none: the driver replaces a dead one itself)."""
        worker = self._actor.remote(self.threads, os.getcwd())
        self._pool.append(worker)
        return worker

    def _stop(self, ray, out: Path) -> None:
        """Kill the workers, wait until they are gone, and remove what they left unfinished in ``out``."""
        pool, self._pool = self._pool, []
        for w in pool:
            ray.kill(w, no_restart=True)
        deadline = time.monotonic() + STOP_WAIT_S
        for w in pool:
            while time.monotonic() < deadline:
                try:
                    ray.get(w.where.remote(), timeout=max(0.1, deadline - time.monotonic()))
                except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
                    break
                time.sleep(0.05)
        if pool:
            _remove_debris(out)
        if self._ledger is not None:
            ray.kill(self._ledger)
            self._ledger = None


class Dispatch:
    """One run on the driver: the batches to send, those out on a worker, the workers idle or
    starting, the sequences settled.

    Each batch goes to an idle worker; what the workers tell is settled as it comes (reported, and
    each failure added to ``failures``), until every batch is back. A batch whose worker died goes
    again, first, to the next idle worker (``engine.retries`` times), and a new worker takes the
    dead one's place; a batch given up fails its sequences that nobody settled.
    """

    def __init__(self, engine: RayEngine, ray, batches: list[list[Job]], cfg: Config, opts: Options, report,
                 failures: list[dict[str, Any]]) -> None:
        self.engine, self.ray, self.cfg, self.report, self.failures = engine, ray, cfg, report, failures
        self.opts = dataclasses.replace(opts, progress=False)   # the driver's bar counts for all
        self.jobs = {j.name: j for b in batches for j in b}
        self.before = {name: folder_id(j.out_dir) for name, j in self.jobs.items()}
        self.settled: set[str] = set()
        self.todo = deque((batch, 0) for batch in batches)      # (batch, times its worker died)
        self.idle, self.pending, self.starting = list(engine._pool), {}, {}

    def loop(self) -> None:
        while self.todo or self.pending:
            while self.todo and self.idle:
                self.send(self.idle.pop(), *self.todo.popleft())
            if not self.pending and not self.workers_coming():
                for batch, _ in self.todo:
                    self.give_up(batch, "no worker is left to track it (each died, or could not start)")
                return
            ready, _ = self.ray.wait([*self.pending, *self.starting], num_returns=1, timeout=0.25)
            self.take()
            for ref in ready:
                if ref in self.starting:
                    self.started(ref)
                else:
                    self.returned(ref)

    def send(self, worker, batch: list[Job], died: int) -> None:
        ref = worker.track.remote(batch, [self.before[j.name] for j in batch], self.cfg, self.opts,
                                  self.engine._ledger)
        self.pending[ref] = (worker, batch, died, time.perf_counter())

    def workers_coming(self) -> bool:
        """Whether a new worker may still start (one that cannot be placed, its node gone, is given up)."""
        for ref in [r for r, (_, t0) in self.starting.items() if time.monotonic() - t0 > START_WAIT_S]:
            del self.starting[ref]
        return bool(self.starting)

    def started(self, ref) -> None:
        worker, _ = self.starting.pop(ref)
        with contextlib.suppress(self.ray.exceptions.RayError):   # it could not start: the others go on
            self.ray.get(ref)
            self.idle.append(worker)

    def returned(self, ref) -> None:
        worker, batch, died, t0 = self.pending.pop(ref)
        alive, why = self.engine._result(self.ray, ref, batch, t0)
        if alive:
            self.idle.append(worker)
            if why is not None:
                self.give_up(batch, why)
        elif died < self.engine.retries:
            self.todo.appendleft((batch, died + 1))
            new = self.engine._spawn()
            self.starting[new.where.remote()] = (new, time.monotonic())
        else:
            self.give_up(batch, f"its worker died {died + 1} time(s) while tracking it ({why}); "
                                f"--retries {self.engine.retries}")

    def take(self) -> None:
        """Settle what the workers have told since the last time."""
        for kind, name, value in self.ray.get(self.engine._ledger.take.remote()):
            if kind == "frames":
                self.engine._bar.frames(value)
            else:
                self.settle(kind, name, value)

    def settle(self, kind: str, name: str, value: Any) -> None:
        self.settled.add(name)
        if kind == "failed":
            self.failures.append(value)
            self.report(value)
        else:
            self.jobs[name].statuses = value
            self.report(done=self.jobs[name])

    def give_up(self, batch: list[Job], why: str) -> None:
        for j in batch:
            if j.name in self.settled:
                continue
            verdicts = placed_by_this_run(j, self.before[j.name])   # finished just before its worker died
            if verdicts is not None:
                self.settle("done", j.name, verdicts)
            else:
                self.settle("failed", j.name, {"sequence": j.name, "path": str(j.seq.path), "type": "WorkerFailed",
                                               "frame": None, "status": "failed", "error": f"{j.seq.path}: {why}"})
