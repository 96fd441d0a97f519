"""Dataset folders: stereo sequences on disk, their calibration, targets and ground truth.

The layout (documented in ``docs/dataset.md``)::

    SEQ/
      left/000000.png ...        grey 8-bit PNG frames (RGB is converted to grey)
      right/000000.png ...       same numbers, same size
      calib.yaml                 f, cx, cy (px), baseline (m), and
                                 camera_height (m) + camera_tilt_deg, or Q_cw (4x4)
      init.yaml                  optional: targets: [{id: 1, box: [x0, y0, x1, y1]}]
      meta.yaml                  optional: free mapping (scenario, seed, target, renderer)
      gt/                        optional ground truth
        states.csv               frame, person, the 12-D state of docs/method.md section 4.3
        mask/000000.png          16-bit (or 8-bit) person id, 0 = background
        depth/000000.npy         float32 metres, inf where no surface
        disparity/000000.npy     float32 px, 0 = unknown (or KITTI 16-bit .png)
        flow/000001.flo          Middlebury .flo, from t-1 to t on frame t's grid

:func:`write_dataset` writes a folder atomically, :func:`read_dataset` validates
one and returns a lazy :class:`Sequence`, :func:`find_datasets` expands folder
trees, and :class:`BatchReader` yields ``(B, H, W)`` float32 image batches over
sequences of different lengths with a validity mask (docs/method.md section 3).

Every problem with a folder raises :class:`DatasetError` whose message names the
file and what is wrong with it.

The modules, each importing only those above it: ``errors`` (:class:`DatasetError`),
``images`` (PNG, ``.npy`` and ``.flo`` files), ``text`` (UTF-8 and YAML files), ``atomic``
(renaming a finished folder into place, the umask), ``calibration`` (:class:`Calibration`,
``calib.yaml``), ``sequence`` (:class:`Sequence`, :class:`Frame`, :class:`FrameTruth`),
``folders`` (the layout: :func:`read_dataset`, :func:`find_datasets`, :func:`group_by_size`,
``init.yaml``, ``gt/``), ``writer`` (:func:`write_dataset`) and ``reader`` (:class:`BatchReader`).

Example:
    >>> import tempfile, numpy as np
    >>> rng = np.random.default_rng(0)
    >>> frames = [Frame(rng.integers(0, 256, (24, 32), dtype=np.uint8),
    ...                 rng.integers(0, 256, (24, 32), dtype=np.uint8)) for _ in range(3)]
    >>> calib = Calibration.from_height_tilt(40.0, 15.5, 11.5, 0.1, height=1.2, tilt_rad=0.0)
    >>> root = tempfile.mkdtemp()
    >>> seq = read_dataset(write_dataset(root + "/seq", frames, calib, init={1: (4, 4, 20, 20)}))
    >>> seq.num_frames, seq.size, seq.init
    (3, (32, 24), {1: (4.0, 4.0, 20.0, 20.0)})
    >>> bool((seq.frame(2).left == frames[2].left).all())
    True
"""
from __future__ import annotations

from torchtrack.io.calibration import PRINCIPAL_POINT_MARGIN, TILT_RANGE_DEG, Calibration
from torchtrack.io.errors import DatasetError
from torchtrack.io.folders import STATE_COLUMNS, batches_by_size, find_datasets, group_by_size, is_dataset_folder, read_dataset
from torchtrack.io.images import read_flo, write_flo
from torchtrack.io.reader import BatchFrame, BatchReader
from torchtrack.io.sequence import Frame, FrameTruth, Sequence
from torchtrack.io.text import read_text
from torchtrack.io.writer import write_dataset

__all__ = [
    "DatasetError",
    "Calibration",
    "FrameTruth",
    "Frame",
    "Sequence",
    "BatchFrame",
    "BatchReader",
    "STATE_COLUMNS",
    "write_dataset",
    "read_dataset",
    "find_datasets",
    "group_by_size",
    "batches_by_size",
    "is_dataset_folder",
    "read_flo",
    "write_flo",
    "read_text",
    "TILT_RANGE_DEG",
    "PRINCIPAL_POINT_MARGIN",
]
