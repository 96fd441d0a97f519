"""Evaluate SAD disparity and flow on real Middlebury images (and synthetic scenes), beside OpenCV.

    python scripts/eval_matching.py [--data ROOT] [--json PATH] [--out DIR] [--set matching.c_d=30 ...]

See ``python scripts/eval_matching.py --help`` and docs/matching.md.
"""
import sys

from torchtrack.cli.eval_matching import main

if __name__ == "__main__":
    sys.exit(main())
