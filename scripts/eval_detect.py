"""Score init: detect (HOG proposals kept by the stereo check) against the renderer's people.

    python scripts/eval_detect.py [--n N] [--seed S] [--json PATH]

See ``python scripts/eval_detect.py --help`` and docs/shape_and_init.md.
"""
import sys

from torchtrack.cli.eval_detect import main

if __name__ == "__main__":
    sys.exit(main())
