"""Moved to :mod:`torchtrack.io`; this module re-exports its names so that existing imports keep working."""
from __future__ import annotations

from torchtrack.io import (PRINCIPAL_POINT_MARGIN, STATE_COLUMNS, TILT_RANGE_DEG, BatchFrame, BatchReader,
                           Calibration, DatasetError, Frame, FrameTruth, Sequence, find_datasets, group_by_size,
                           is_dataset_folder, read_dataset, read_flo, read_text, write_dataset, write_flo)
from torchtrack.io import __all__ as _public
# Names outside __all__ that existing code imports from here.
from torchtrack.io.folders import _check_init  # noqa: F401
from torchtrack.io.images import FLO_MAGIC, FLO_UNKNOWN, FLO_UNKNOWN_THRESHOLD, KITTI_DISPARITY_SCALE  # noqa: F401

__all__ = list(_public)
