"""Track the synthetic scenarios and score them against ground truth.

    python scripts/eval_scenarios.py [--scenario NAME_OR_YAML ...] [--json PATH]

See ``python scripts/eval_scenarios.py --help`` and docs/tracking.md.
"""
import sys

from torchtrack.cli.eval_scenarios import main

if __name__ == "__main__":
    sys.exit(main())
