"""Track every sequence of dataset folders, batched; with no arguments, the demo scene.

    python scripts/batch_track.py                                   # demo: render, track, draw
    python scripts/batch_track.py data/ --out out/tracks --overlay --topview --criterion-plot

See ``python scripts/batch_track.py --help`` and docs/batch_track.md.
"""
import sys

from torchtrack.cli.batch_track import main

if __name__ == "__main__":
    sys.exit(main())
