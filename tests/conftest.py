"""Shared fixtures."""
import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def data_root() -> Path:
    """The real test data (``../shared/data`` beside the repository, or ``$TORCHTRACK_DATA``)."""
    root = Path(os.environ.get("TORCHTRACK_DATA", REPO_ROOT.parent / "shared" / "data"))
    if not root.is_dir():
        pytest.skip(f"real test data not found at {root} (set TORCHTRACK_DATA to its folder)")
    return root
