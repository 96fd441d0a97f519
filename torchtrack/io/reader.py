"""Batches of sequences: :class:`BatchReader` and the :class:`BatchFrame` it yields (docs/method.md section 3)."""
from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import torch

from torchtrack.camera import Camera
from torchtrack.io.errors import DatasetError
from torchtrack.io.sequence import Sequence

__all__ = ["BatchFrame", "BatchReader"]


class BatchFrame(NamedTuple):
    """Frame ``t`` of a batch: ``(B, H, W)`` float32 images in [0, 255], ``valid (B,)``.

    A sequence that has ended (or failed, see :class:`BatchReader`) has
    ``valid = False`` and zero images.
    """

    t: int
    left: torch.Tensor
    right: torch.Tensor
    valid: torch.Tensor


class BatchReader:
    """Stereo frames of ``B`` sequences of one image size and possibly different lengths.

    Iterating yields a :class:`BatchFrame` for ``t = 0 .. len(self) - 1`` with
    ``left``/``right`` ``(B, H, W)`` float32 on ``device``; entry ``b`` is zero and
    ``valid[b]`` False once sequence ``b`` has ended. Each entry equals what the
    sequence gives when read alone (batch invariance).

    Args:
        sequences: the batch (see :func:`group_by_size`).
        device: where the tensors are made.
        on_error: ``"raise"`` (default) propagates a :class:`DatasetError` from a
            corrupt frame; ``"stop"`` ends that sequence there instead (``valid``
            False from that frame on) and records the error in ``self.failures``
            (batch index -> error), so the other sequences go on.

    Raises:
        DatasetError: when the sequences do not all share one image size (naming two).
    """

    def __init__(self, sequences: list[Sequence], device=None, on_error: str = "raise"):
        sequences = list(sequences)
        if not sequences:
            raise DatasetError("BatchReader needs at least one sequence")
        if on_error not in ("raise", "stop"):
            raise ValueError(f"on_error must be 'raise' or 'stop', got {on_error!r}")
        first = sequences[0]
        for seq in sequences[1:]:
            if tuple(seq.size) != tuple(first.size):
                raise DatasetError(
                    f"sequences of one batch must share the image size: {seq.path} is "
                    f"{seq.size[0]}x{seq.size[1]} but {first.path} is {first.size[0]}x{first.size[1]} "
                    f"(use group_by_size)")
        self.sequences = sequences
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.on_error = on_error
        self.failures: dict[int, DatasetError] = {}
        self.lengths = torch.tensor([s.num_frames for s in sequences], device=self.device)

    @property
    def size(self) -> tuple[int, int]:
        """``(W, H)`` of every sequence in the batch."""
        return tuple(self.sequences[0].size)

    @property
    def cameras(self) -> Camera:
        """The ``B`` sequences' cameras as one :class:`Camera` batch."""
        return Camera.cat([s.calib.to_camera(device=self.device) for s in self.sequences])

    def __len__(self) -> int:
        return max(s.num_frames for s in self.sequences)

    def frame(self, t: int) -> BatchFrame:
        """The batch at frame ``t``."""
        w, h = self.size
        B = len(self.sequences)
        left = np.zeros((B, h, w), dtype=np.uint8)
        right = np.zeros((B, h, w), dtype=np.uint8)
        valid = np.zeros(B, dtype=bool)
        for b, seq in enumerate(self.sequences):
            if t >= seq.num_frames or b in self.failures:
                continue
            try:
                left[b], right[b] = seq.images(t)
            except DatasetError as err:
                if self.on_error == "raise":
                    raise
                self.failures[b] = err
                continue
            valid[b] = True
        return BatchFrame(
            t,
            torch.from_numpy(left).to(self.device, torch.float32),
            torch.from_numpy(right).to(self.device, torch.float32),
            torch.from_numpy(valid).to(self.device),
        )

    def __iter__(self) -> Iterator[BatchFrame]:
        for t in range(len(self)):
            yield self.frame(t)
