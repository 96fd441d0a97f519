"""Tiling of large images and regions of interest: fixed-size tiles, crops, cutting and pasting."""
from __future__ import annotations

from typing import NamedTuple

import torch


class _Tiles(NamedTuple):
    """Fixed-size tiles of pixel centres covering every sequence's box, in search coordinates."""

    seq: torch.Tensor     # (N,) sequence of each tile
    y0: torch.Tensor      # (N,) first centre row
    x0: torch.Tensor      # (N,) first centre column
    hc: int               # centre rows per tile
    wc: int               # centre columns per tile
    inside: torch.Tensor  # (B, H, W) bool: the centre is in its box and its window in the image


def _box_pixels(roi: torch.Tensor, device: torch.device) -> torch.Tensor:
    """``(B, 4)`` long half-open pixel boxes of a ROI, float corners rounded outwards."""
    box = roi.to(device)
    return torch.cat([box[:, :2].floor(), box[:, 2:].ceil()], 1).long() if box.is_floating_point() else box.long()


def _tiles(roi: torch.Tensor | None, b: int, h: int, w: int, win: int, flip_y: bool, rows: int, cols: int,
           device: torch.device) -> _Tiles:
    """Tiles of ``rows x cols`` centres (fewer when the image is smaller) covering each sequence's box.

    Each box (the whole image without ``roi``) is cut into a grid of tiles;
    the last tile of a row or column is moved back to end at the box's edge
    (it overlaps its neighbour, whose results it repeats exactly), and tiles
    are kept inside the image. So every sequence pays for its own box only,
    and every tile has the same shape (one compiled graph).
    """
    r = win // 2
    if roi is None:
        box = torch.tensor([[0, 0, w, h]], device=device).expand(b, 4)
    else:
        box = _box_pixels(roi, device)
    x0, y0, x1, y1 = box.unbind(1)
    x0, x1 = w - x1, w - x0  # the search runs on x-flipped images
    if flip_y:
        y0, y1 = h - y1, h - y0
    x0, y0 = x0.clamp(r, w - r), y0.clamp(r, h - r)
    x1, y1 = torch.maximum(x1.clamp(r, w - r), x0), torch.maximum(y1.clamp(r, h - r), y0)
    ys = torch.arange(h, device=device)
    xs = torch.arange(w, device=device)
    inside = ((ys[:, None] >= y0[:, None, None]) & (ys[:, None] < y1[:, None, None])
              & (xs >= x0[:, None, None]) & (xs < x1[:, None, None]))
    hc, wc = min(rows, h - 2 * r), min(cols, w - 2 * r)
    ny, nx = -(-(y1 - y0) // hc), -(-(x1 - x0) // wc)  # (B,) tiles per column / row; 0 for an empty box
    if int((ny * nx).sum()) == 0:
        e = torch.zeros(0, dtype=torch.long, device=device)
        return _Tiles(e, e, e, hc, wc, inside)
    i = torch.arange(int(ny.max()), device=device)
    j = torch.arange(int(nx.max()), device=device)
    ty = torch.minimum(y0[:, None] + i * hc, y1[:, None] - hc).clamp(r, h - r - hc)  # (B, NY)
    tx = torch.minimum(x0[:, None] + j * wc, x1[:, None] - wc).clamp(r, w - r - wc)  # (B, NX)
    keep = (i < ny[:, None])[:, :, None] & (j < nx[:, None])[:, None, :]  # (B, NY, NX)
    seq, a, c = keep.nonzero(as_tuple=True)
    return _Tiles(seq, ty[seq, a], tx[seq, c], hc, wc, inside)


def _cut(img: torch.Tensor, seq: torch.Tensor, y0: torch.Tensor, x0: torch.Tensor, hh: int,
         ww: int) -> torch.Tensor:
    """``(N, hh, ww)`` crops of ``img[seq]`` starting at ``(y0, x0)`` (indexing a view of all crops: 3x faster)."""
    return img.unfold(1, hh, 1).unfold(2, ww, 1)[seq, y0, x0]


def _paste(values: torch.Tensor, tiles: _Tiles, h: int, w: int, fill: float) -> torch.Tensor:
    """Tile values ``(N, hc, wc)`` into ``(B, H, W)`` (``fill`` elsewhere; overlaps agree exactly).

    Written through a view of all tile positions (4x faster than indexing every pixel).
    """
    out = torch.full((tiles.inside.shape[0], h, w), fill, dtype=values.dtype, device=values.device)
    out.unfold(1, tiles.hc, 1).unfold(2, tiles.wc, 1)[tiles.seq, tiles.y0, tiles.x0] = values
    return out


class _Crops(NamedTuple):
    """One crop per sequence, all of one size, holding its box and a margin (or the image's edge)."""

    y0: torch.Tensor  # (B,) long
    x0: torch.Tensor
    hh: int
    ww: int


def _crops(roi: torch.Tensor | None, b: int, h: int, w: int, margin: int, device: torch.device) -> _Crops | None:
    """Where the per-pixel maps are needed: each box grown by ``margin``; ``None`` for the whole image.

    A filter reaching less than ``margin`` pixels gives, inside the box, exactly its
    full-image values (a crop's edge is either the image's own edge or ``margin``
    away from the box). ``None`` without a ROI or when the crops would not be much
    smaller than the image.
    """
    if roi is None:
        return None
    box = _box_pixels(roi, device)
    x0, y0 = box[:, 0].clamp(0, w), box[:, 1].clamp(0, h)
    x1, y1 = torch.maximum(box[:, 2].clamp(0, w), x0), torch.maximum(box[:, 3].clamp(0, h), y0)
    hh = min(h, int((y1 - y0).max()) + 2 * margin)
    ww = min(w, int((x1 - x0).max()) + 2 * margin)
    if hh * ww * 2 > h * w:
        return None
    return _Crops((y0 - margin).clamp(0, h - hh), (x0 - margin).clamp(0, w - ww), hh, ww)


def _on_crops(fn, crops: _Crops | None, image: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """``fn``, a per-pixel map ``(B, h, w) -> (B, h, w)``, on each sequence's crop (``fill`` elsewhere).

    Without crops ``fn`` runs on the whole ``(B, H, W)`` image.
    """
    if crops is None:
        return fn(image)
    seq = torch.arange(image.shape[0], device=image.device)
    values = fn(_cut(image, seq, crops.y0, crops.x0, crops.hh, crops.ww))
    out = image.new_full(image.shape, fill, dtype=values.dtype)
    out.unfold(1, crops.hh, 1).unfold(2, crops.ww, 1)[seq, crops.y0, crops.x0] = values
    return out
