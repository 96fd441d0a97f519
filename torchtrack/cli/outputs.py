"""Result files of ``batch_track``: ``tracks.csv``, ``summary.json``, atomic writes.

``tracks.csv`` has one row per (frame, target, candidate slot) and the columns
(documented in ``docs/batch_track.md``)::

    frame, target, candidate,
    rx, ry, rz, tx, ty, tz, rx_dot, ry_dot, rz_dot, tx_dot, ty_dot, tz_dot,
    var_<c> for each free component c (cfg.state.free, then their rates),
    criterion, alive, reported, n_obs, shape_reason, flags

Floats are written as the shortest decimal that reads back to the same value
(float32 or float64, whichever the tracker ran in), so :func:`read_tracks`
round-trips exactly.

Example:
    >>> import tempfile, numpy as np
    >>> path = tempfile.mkdtemp() + "/tracks.csv"
    >>> with TracksWriter(path, ("ry", "tx")) as w:
    ...     w.write(1, [7], np.zeros((1, 2, 12), np.float32), np.ones((1, 2, 4), np.float32),
    ...             np.zeros((1, 2)), np.array([[True, False]]), np.array([0]),
    ...             np.zeros((1, 2), int), ["no_shape"])
    >>> t = read_tracks(path)
    >>> t.columns[:4], len(t), t["reported"].tolist(), t["flags"].tolist()
    (('frame', 'target', 'candidate', 'rx'), 2, [1, 0], ['no_shape', 'no_shape'])
"""
from __future__ import annotations

import csv
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from torchtrack.io.atomic import umask
from torchtrack.state import STATE_NAMES, free_indices

__all__ = [
    "TracksError",
    "track_columns",
    "TracksWriter",
    "Tracks",
    "read_tracks",
    "atomic_write_text",
    "atomic_write_json",
    "read_json",
]

INT_COLUMNS = ("frame", "target", "candidate", "alive", "reported", "n_obs", "shape_reason")


class TracksError(ValueError):
    """A ``tracks.csv`` that cannot be read; the message names the file and line."""


def free_names(free: Sequence[str]) -> tuple[str, ...]:
    """Names of the free state components in filter order (pose components, then rates)."""
    return tuple(STATE_NAMES[i] for i in free_indices(free))


def track_columns(free: Sequence[str]) -> tuple[str, ...]:
    """The header of ``tracks.csv`` for the free components ``free`` (e.g. ``cfg.state.free``)."""
    return (("frame", "target", "candidate") + STATE_NAMES + tuple("var_" + n for n in free_names(free))
            + ("criterion", "alive", "reported", "n_obs", "shape_reason", "flags"))


def _fmt(values: np.ndarray) -> list[str]:
    """Shortest round-trip decimals of a float32/float64 array."""
    return [str(v) for v in values]


class TracksWriter:
    """Stream ``tracks.csv`` rows frame by frame (use as a context manager).

    Args:
        path: file to write (the caller makes it atomic, e.g. inside a temporary folder).
        free: the free pose components (``cfg.state.free``): one ``var_`` column each and per rate.
    """

    def __init__(self, path: str | os.PathLike, free: Sequence[str]) -> None:
        self.path = Path(path)
        self.columns = track_columns(free)
        self.n_var = len(free_names(free))
        self._file = open(self.path, "w", newline="")
        self._csv = csv.writer(self._file, lineterminator="\n")
        self._csv.writerow(self.columns)
        self.rows = 0

    def write(self, frame: int, targets: Sequence[int], state: np.ndarray, cov_diag: np.ndarray,
              criterion: np.ndarray, alive: np.ndarray, reported: np.ndarray, n_obs: np.ndarray,
              flags: Sequence[str], shape_reason: np.ndarray | None = None) -> None:
        """One frame: ``state (N, K, 12)``, ``cov_diag (N, K, n)``, ``criterion``, ``alive``,
        ``n_obs``, ``shape_reason`` ``(N, K)``, ``reported (N,)`` slot, ``flags`` N names, for
        the ``N`` targets (``shape_reason`` 0 when not given)."""
        N, K = alive.shape
        if cov_diag.shape[-1] != self.n_var:
            raise ValueError(f"cov_diag has {cov_diag.shape[-1]} components, the header {self.n_var}")
        for i in range(N):
            for k in range(K):
                self._csv.writerow([frame, int(targets[i]), k, *_fmt(state[i, k]), *_fmt(cov_diag[i, k]),
                                    str(criterion[i, k]), int(bool(alive[i, k])),
                                    int(k == int(reported[i])), int(n_obs[i, k]),
                                    0 if shape_reason is None else int(shape_reason[i, k]), flags[i]])
        self.rows += N * K

    def close(self) -> None:
        """Flush, sync and close; the file is closed also when flushing fails (a full disk)."""
        if not self._file.closed:
            try:
                self._file.flush()
                os.fsync(self._file.fileno())
            finally:
                self._file.close()

    def __enter__(self) -> "TracksWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Tracks:
    """A read ``tracks.csv``: columns by name as NumPy arrays (``t["tx"]``).

    Integer columns (``frame``, ``target``, ``candidate``, ``alive``, ``reported``,
    ``n_obs``) are int64, ``flags`` is a str array, every other column float64.
    """

    def __init__(self, columns: tuple[str, ...], data: dict[str, np.ndarray]) -> None:
        self.columns = columns
        self.data = data

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    def __len__(self) -> int:
        return len(self.data["frame"])

    @property
    def targets(self) -> list[int]:
        return sorted(set(self.data["target"].tolist()))

    @property
    def state(self) -> np.ndarray:
        """``(N, 12)`` states of the rows."""
        return np.stack([self.data[n] for n in STATE_NAMES], -1)

    def reported(self, target: int) -> tuple[np.ndarray, np.ndarray]:
        """``(frames (T,), states (T, 12))`` of the reported candidate of ``target``."""
        sel = (self.data["target"] == target) & (self.data["reported"] == 1)
        order = np.argsort(self.data["frame"][sel], kind="stable")
        return self.data["frame"][sel][order], self.state[sel][order]


def read_tracks(path: str | os.PathLike) -> Tracks:
    """Read a ``tracks.csv`` written by :class:`TracksWriter`.

    Raises:
        TracksError: naming the file (and line) for a missing column or a bad value.
    """
    path = Path(path)
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise TracksError(f"{path}: cannot read ({e.strerror or e})") from None
    if not rows:
        raise TracksError(f"{path}: empty file (expected a header)")
    header = tuple(rows[0])
    required = ("frame", "target", "candidate") + STATE_NAMES + ("criterion", "alive", "reported", "flags")
    missing = [c for c in required if c not in header]
    if missing:
        raise TracksError(f"{path}: missing columns {missing}")
    cols: dict[str, list[str]] = {c: [] for c in header}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise TracksError(f"{path}:{line}: {len(row)} fields, the header has {len(header)}")
        for c, v in zip(header, row):
            cols[c].append(v)
    data: dict[str, np.ndarray] = {}
    for c, values in cols.items():
        try:
            if c == "flags":
                data[c] = np.array(values, dtype=str)
            elif c in INT_COLUMNS:
                data[c] = np.array([int(v) for v in values], dtype=np.int64)
            else:
                data[c] = np.array([float(v) for v in values], dtype=np.float64)
        except ValueError as e:
            raise TracksError(f"{path}: column {c!r}: {e}") from None
    return Tracks(header, data)


# ------------------------------------------------------------------ atomic files


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary sibling and ``os.replace``: readers see
    the old file or the new one, never a part of it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def atomic_write_json(path: str | os.PathLike, data: Any) -> Path:
    """:func:`atomic_write_text` of ``data`` as indented JSON (tuples as lists, NumPy scalars as numbers)."""
    return atomic_write_text(path, json.dumps(_plain(data), indent=2, allow_nan=True) + "\n")


def read_json(path: str | os.PathLike) -> Any | None:
    """The JSON in ``path``, or ``None`` when it is missing or not valid JSON."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def flag_counts(flags: Iterable[str]) -> dict[str, int]:
    """How often each flag name occurs in ``'|'``-joined flag strings (``'none'`` for empty ones)."""
    counts: dict[str, int] = {}
    for text in flags:
        for name in (text.split("|") if text else ["none"]):
            counts[name] = counts.get(name, 0) + 1
    return dict(sorted(counts.items()))
