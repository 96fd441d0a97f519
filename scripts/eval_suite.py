"""Track the randomised benchmark scenes and check the suite's targets.

    python scripts/eval_suite.py --n N --seed S [--json PATH] [--cache DIR] [--batch-size B]

See ``python scripts/eval_suite.py --help`` and docs/evaluation.md.
"""
import sys

from torchtrack.cli.eval_suite import main

if __name__ == "__main__":
    sys.exit(main())
