"""Text files of a dataset folder: UTF-8 text, and YAML read and written (plain values).

``calib.yaml`` may also be in the layout OpenCV's ``cv2.FileStorage`` writes: a ``%YAML:1.0``
(OpenCV 4) or ``%YAML 1.2`` (OpenCV 5) first line and matrices tagged ``!!opencv-matrix``
(``rows, cols, dt, data``) or ``!!opencv-nd-matrix`` (``sizes, dt, data``), which read as
NumPy arrays.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from torchtrack.io.errors import DatasetError
from torchtrack.yamlio import load_yaml, yaml_loader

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


class _OpenCVLoader(yaml_loader()):
    """The YAML loader of :func:`torchtrack.yamlio.load_yaml` that also reads OpenCV's matrices."""


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> np.ndarray:
    m = loader.construct_mapping(node, deep=True)
    shape = m.get("sizes") if "sizes" in m else [m.get("rows"), m.get("cols")]
    try:
        return np.array(m["data"], dtype=np.float64).reshape([int(v) for v in shape])
    except (KeyError, TypeError, ValueError):
        raise yaml.constructor.ConstructorError(None, None, f"an OpenCV matrix needs rows, cols (or sizes) and "
                                                f"data of that many numbers, got {m!r}", node.start_mark) from None


for _tag in ("opencv-matrix", "opencv-nd-matrix"):
    _OpenCVLoader.add_constructor(f"tag:yaml.org,2002:{_tag}", _opencv_matrix)
# OpenCV 4 writes "%YAML:1.0", which is no YAML directive: it is read as a comment.
_OPENCV_DIRECTIVE = re.compile(r"\A(\ufeff)?%YAML:[0-9.]+[ \t]*(\r?\n)")


def _load_yaml(path: Path, opencv: bool = False) -> Any:
    """The YAML of ``path``; with ``opencv`` also OpenCV ``FileStorage``'s layout (module docstring)."""
    text = read_text(path)
    try:
        if opencv:
            return yaml.load(_OPENCV_DIRECTIVE.sub(r"# \g<0>", text, count=1), Loader=_OpenCVLoader)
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
