"""Reading YAML and numbers the same way in config files, ``--set`` values and dataset files.

PyYAML implements YAML 1.1, which reads ``1e-3`` and ``1.5e2`` as strings (its
floats need a dot and a signed exponent); :func:`load_yaml` also reads YAML 1.2's
floats as numbers, and :func:`as_number` accepts whatever Python's ``float()``
reads.

Example:
    >>> load_yaml("acc_rot: 1e-3\\nf: 1.5e2\\nn: 8")
    {'acc_rot': 0.001, 'f': 150.0, 'n': 8}
    >>> as_number("2.5E+2"), as_number(True), as_number("x")
    (250.0, None, None)
"""
from __future__ import annotations

import re
from typing import Any

import yaml

__all__ = ["load_yaml", "yaml_loader", "as_number", "YAMLError"]

YAMLError = yaml.YAMLError


class _Yaml12Loader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's floats in e-notation (``1e-3``, ``2E+5``)."""


_Yaml12Loader.yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Yaml12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?(?:[eE][-+]?[0-9]+)?
                |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                |[-+]?\.(?:inf|Inf|INF)
                |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


def yaml_loader() -> type:
    """The loader class of :func:`load_yaml`, for a file format that adds its own tags."""
    return _Yaml12Loader


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` of ``text`` that also reads YAML 1.2 floats in e-notation as numbers
    (integers stay integers: the int resolver comes first)."""
    return yaml.load(text, Loader=_Yaml12Loader)


def as_number(value: Any) -> float | None:
    """``value`` as a float when it is a number or a string that Python's ``float()`` reads
    (``"1e-3"``, ``"1_000.5"``); ``None`` for anything else, booleans included."""
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            return None
    return None
