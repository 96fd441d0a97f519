"""Render a synthetic stereo scenario into a dataset folder.

    python scripts/make_synthetic.py --scenario rotate --out out/rotate

See ``python scripts/make_synthetic.py --help`` and docs/synthetic.md.
"""
import sys

from torchtrack.cli.make_synthetic import main

if __name__ == "__main__":
    sys.exit(main())
