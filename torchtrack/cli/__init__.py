"""Command-line tools around the core pipeline."""
from __future__ import annotations

import argparse
import sys
from typing import Any, Callable, Sequence

__all__ = ["run_tool"]


def run_tool(parser: argparse.ArgumentParser, run: Callable[[argparse.Namespace], Any],
             errors: type[BaseException] | tuple[type[BaseException], ...], argv: Sequence[str], *,
             finish: Callable[[argparse.Namespace, Any], int] | None = None, usage_code: int = 2) -> int:
    """A tool's exit code: parse ``argv`` with ``parser`` and return ``run(args)``.

    An argparse exit (``--help``, bad arguments) becomes its code; one of ``errors`` raised by ``run``
    is printed as ``prog: error: ...`` and gives ``usage_code``. With ``finish``, ``run`` returns a
    result and the code is ``finish(args, result)``, called outside the ``errors`` guard.
    """
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:
        return int(e.code or 0)
    try:
        result = run(args)
    except errors as e:
        print(f"{parser.prog}: error: {e}", file=sys.stderr)
        return usage_code
    return result if finish is None else finish(args, result)
