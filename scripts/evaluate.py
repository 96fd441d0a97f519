"""Compare batch_track results with the datasets' ground truth; the Fig. 4 sweep and the ablations.

    python scripts/evaluate.py out/tracks --data data/ [--json PATH] [--report DIR] [--sweep] [--ablations]

See ``python scripts/evaluate.py --help`` and docs/evaluation.md.
"""
import sys

from torchtrack.cli.evaluate import main

if __name__ == "__main__":
    sys.exit(main())
