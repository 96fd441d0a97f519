"""End-to-end tracker benchmark: frames per second, stage shares, peak memory, the NumPy golden.

    python scripts/bench.py [--batches 1 8 32] [--frames N] [--no-compile] [--json PATH]

See ``python scripts/bench.py --help`` and docs/bench.md.
"""
import sys

from torchtrack.cli.bench import main

if __name__ == "__main__":
    sys.exit(main())
