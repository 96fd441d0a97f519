"""Atomic changes on disk: a finished folder renamed into place, and the process's umask.

A folder is written under a hidden temporary name next to its destination and renamed
when complete, so that a reader sees the old folder or the new one, never a part of one.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

__all__ = ["umask", "move_into_place"]


def umask() -> int:
    """The process's umask (set to 0 and put back at once): what a new file's mode leaves out."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def move_into_place(tmp: Path, out: Path, old: Path) -> None:
    """Rename the finished temporary folder ``tmp`` to ``out``, replacing an existing ``out``.

    An existing ``out`` is first renamed to ``old`` (a hidden sibling name; whatever an earlier
    run left there is deleted first) and deleted once ``tmp`` is in its place.
    """
    moved = out.exists()
    if moved:
        shutil.rmtree(old, ignore_errors=True)
        os.replace(out, old)
    os.replace(tmp, out)
    if moved:
        shutil.rmtree(old, ignore_errors=True)
