#!/usr/bin/env python
"""Compare the tracks of two ``batch_track`` output folders, bit for bit.

    python scripts/compare_tracks.py OUT_BEFORE OUT_AFTER

Every ``<sequence>/tracks.csv`` of either folder must exist in the other and hold the same rows,
character for character (the CSV writes every float in full; see docs/batch_track.md). Prints one
line per sequence and, for the first differing row, both versions. Exit code 0 when all are
identical, 1 when any differs or is missing, 2 on bad arguments. Used to check that a change of
the code's layout leaves the results as they were.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def compare(a: Path, b: Path) -> list[str]:
    """Lines describing the differences between the tracks under ``a`` and ``b`` (empty: identical)."""
    names_a = {p.parent.name for p in a.glob("*/tracks.csv")}
    names_b = {p.parent.name for p in b.glob("*/tracks.csv")}
    problems = [f"{n}: only in {a}" for n in sorted(names_a - names_b)]
    problems += [f"{n}: only in {b}" for n in sorted(names_b - names_a)]
    for name in sorted(names_a & names_b):
        ra = (a / name / "tracks.csv").read_text().splitlines()
        rb = (b / name / "tracks.csv").read_text().splitlines()
        diff = next((i for i, (x, y) in enumerate(zip(ra, rb)) if x != y), None)
        if diff is None and len(ra) == len(rb):
            print(f"{name}: identical ({len(ra) - 1} rows)")
            continue
        if diff is None:
            problems.append(f"{name}: {len(ra)} against {len(rb)} lines")
        else:
            problems.append(f"{name}: line {diff + 1} differs\n  {ra[diff]}\n  {rb[diff]}")
    return problems


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("before", type=Path, help="a batch_track --out folder")
    ap.add_argument("after", type=Path, help="another one")
    args = ap.parse_args(argv)
    for p in (args.before, args.after):
        if not p.is_dir():
            print(f"compare_tracks: {p} is not a folder", file=sys.stderr)
            return 2
    if not any(args.before.glob("*/tracks.csv")):
        print(f"compare_tracks: no <sequence>/tracks.csv under {args.before}", file=sys.stderr)
        return 2
    problems = compare(args.before, args.after)
    for p in problems:
        print(p)
    print("identical" if not problems else f"{len(problems)} sequence(s) differ")
    return 0 if not problems else 1


if __name__ == "__main__":
    raise SystemExit(main())
