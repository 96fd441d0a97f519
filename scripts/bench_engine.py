"""The engines of batch_track side by side: the same clips through --engine local and --engine ray.

    python scripts/bench_engine.py [--clips 64] [--batch-size 32] [--frames 10] [--json PATH]

See ``python scripts/bench_engine.py --help`` and docs/bench.md.
"""
import sys

from torchtrack.cli.bench_engine import main

if __name__ == "__main__":
    sys.exit(main())
