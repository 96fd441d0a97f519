"""The error of every problem with a dataset folder or a file in it."""
from __future__ import annotations

__all__ = ["DatasetError"]


class DatasetError(ValueError):
    """A dataset folder, or a file in it, is missing or malformed; the message names the file."""
