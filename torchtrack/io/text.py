"""Text files of a dataset folder: UTF-8 text, and YAML read and written (plain values)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import yaml

from torchtrack.io.errors import DatasetError
from torchtrack.yamlio import load_yaml

__all__ = ["read_text"]


def read_text(path: Path) -> str:
    """The UTF-8 text of ``path``; :class:`DatasetError` naming the file for an unreadable
    file, a folder, or bytes that are not UTF-8 (with the first bad byte and its offset)."""
    try:
        data = Path(path).read_bytes()
    except IsADirectoryError:
        raise DatasetError(f"{path}: is a folder, expected a file") from None
    except OSError as err:
        raise DatasetError(f"{path}: cannot read ({err.strerror or err})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DatasetError(f"{path}: not UTF-8 text (byte 0x{data[err.start]:02x} at offset {err.start})") from None


def _load_yaml(path: Path) -> Any:
    text = read_text(path)
    try:
        return load_yaml(text)
    except yaml.YAMLError as err:
        raise DatasetError(f"{path}: not valid YAML ({err})".replace("\n", " ")) from None


def _yaml_plain(value: Any) -> Any:
    """Numpy scalars and arrays as plain Python values, so ``yaml.safe_dump`` accepts them."""
    if isinstance(value, dict):
        return {_yaml_plain(k): _yaml_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_yaml_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _yaml_plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def _dump_yaml(path: Path, data: Any) -> None:
    path.write_text(yaml.safe_dump(_yaml_plain(data), sort_keys=False, default_flow_style=None))
