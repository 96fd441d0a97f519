"""Moved to torchtrack.cli.make_synthetic."""
from torchtrack.cli.make_synthetic import *  # noqa: F401,F403
from torchtrack.cli.make_synthetic import RENDERER, __all__, build_parser, main, write_scenario  # noqa: F401
