"""Solid (3-D) procedural textures, evaluated at surface points in a part's own frame.

A texture maps a point ``p`` of a part's local frame (metres) to a reflectance
in ``[0, 1]``. Because the coordinates are those of the part, the pattern moves
rigidly with it, which is what makes the renderer's optical flow exact. Kinds:

- ``plain``: constant ``albedo`` (plus ``grain``).
- ``noise``: multi-scale value noise (fBm, ``octaves`` octaves, coarsest
  feature ``scale`` m), clothing- or plaster-like.
- ``stripes``: soft square wave of period ``period`` along the local ``axis``.
- ``checks``: checkerboard of cell ``period`` across the surface (blended by the normal).
- ``bricks``: rows of bricks (height ``period``, length ``2 period``) in the
  local x-y plane, per-brick shade and dark mortar.
- ``image``: a grey image file tiled over the surface (``image_size`` metres),
  projected along the local axis nearest the surface normal.

Every kind is modulated as ``albedo * (1 + contrast * pattern + grain * fine_noise)``,
and ``plain_fraction`` of the surface (patches of size ``plain_scale``) fades
the pattern out, leaving deliberately textureless areas.

All textures of a batch of scenes are packed into one ``(B, P, N_PARAMS)``
table (:func:`pack`) and evaluated for all pixels at once (:func:`shade_albedo`).

Example:
    >>> import torch
    >>> tex = Texture(kind="stripes", albedo=0.5, contrast=0.4, period=0.1)
    >>> table = pack([[tex]], seeds=[[7]])
    >>> p = torch.tensor([[[0.0, 0.025, 0.0], [0.0, 0.075, 0.0]]])
    >>> a = shade_albedo(p, torch.zeros(1, 2, dtype=torch.long), table)
    >>> bool(a[0, 0] > a[0, 1])
    True
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import Tensor

__all__ = ["Texture", "KINDS", "pack", "shade_albedo", "fbm", "TextureTable"]

KINDS = ("plain", "noise", "stripes", "checks", "bricks", "image")
AXES = ("x", "y", "z")

# Layout of one row of the packed parameter table.
_KIND, _ALBEDO, _CONTRAST, _SCALE, _OCTAVES, _PERIOD, _AXIS, _GRAIN, _GRAIN_SCALE, \
    _PLAIN_FRACTION, _PLAIN_SCALE, _IMAGE = range(12)
N_PARAMS = 12
_MAX_OCTAVES = 5
# Empirical standard deviation of the summed value noise below, so that
# ``contrast`` is roughly the pattern's relative amplitude whatever the octaves.
_FBM_STD = 0.27


@dataclass(frozen=True)
class Texture:
    """One surface texture (see the module docstring for the kinds)."""

    kind: str = "noise"
    albedo: float = 0.5
    contrast: float = 0.35
    scale: float = 0.08
    octaves: int = 4
    period: float = 0.1
    axis: str = "y"
    grain: float = 0.08
    grain_scale: float = 0.012
    plain_fraction: float = 0.0
    plain_scale: float = 0.6
    path: str | None = None
    image_size: tuple[float, float] = (1.0, 1.0)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"texture kind must be one of {list(KINDS)}, got {self.kind!r}")
        if self.axis not in AXES:
            raise ValueError(f"texture axis must be one of {list(AXES)}, got {self.axis!r}")
        for name in ("scale", "period", "grain_scale", "plain_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"texture {name} must be > 0, got {getattr(self, name)!r}")
        if not 0 <= self.albedo <= 1:
            raise ValueError(f"texture albedo must be in [0, 1], got {self.albedo!r}")
        if not 0 <= self.plain_fraction <= 1:
            raise ValueError(f"texture plain_fraction must be in [0, 1], got {self.plain_fraction!r}")
        if not 1 <= self.octaves <= _MAX_OCTAVES:
            raise ValueError(f"texture octaves must be in [1, {_MAX_OCTAVES}], got {self.octaves!r}")
        if self.kind == "image" and not self.path:
            raise ValueError("texture kind 'image' needs a path")

    def replace(self, **kw) -> "Texture":
        return dataclasses.replace(self, **kw)


class TextureTable:
    """Packed textures of a batch of scenes: ``params (B, P, N_PARAMS)``, ``seed (B, P)``, images."""

    def __init__(self, params: Tensor, seed: Tensor, images: list[Tensor], image_sizes: list[tuple]):
        self.params, self.seed, self.images, self.image_sizes = params, seed, images, image_sizes

    def to(self, device) -> "TextureTable":
        return TextureTable(self.params.to(device), self.seed.to(device),
                            [im.to(device) for im in self.images], self.image_sizes)

    def scene(self, b: int) -> "TextureTable":
        """The table of scene ``b`` alone (a batch of one; the images are shared)."""
        return TextureTable(self.params[b:b + 1], self.seed[b:b + 1], self.images, self.image_sizes)


_IMAGE_CACHE: dict[str, Tensor] = {}


def _load_image(path: str) -> Tensor:
    """Grey image in ``[0, 1]`` as ``(1, 1, h, w)``."""
    if path not in _IMAGE_CACHE:
        import cv2

        img = cv2.imread(str(Path(path)), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise ValueError(f"texture image {path!r} cannot be read")
        _IMAGE_CACHE[path] = torch.from_numpy(img.astype(np.float32) / 255.0)[None, None]
    return _IMAGE_CACHE[path]


def pack(textures: Sequence[Sequence[Texture | None]], seeds: Sequence[Sequence[int]]) -> TextureTable:
    """Pack per-scene lists of textures (``None`` for padding) into a :class:`TextureTable`."""
    B = len(textures)
    P = max((len(t) for t in textures), default=0)
    params = torch.zeros(B, P, N_PARAMS)
    seed = torch.zeros(B, P, dtype=torch.long)
    images: list[Tensor] = []
    sizes: list[tuple] = []
    index: dict[tuple, int] = {}
    for b, row in enumerate(textures):
        for p, tex in enumerate(row):
            if tex is None:
                continue
            img = -1.0
            if tex.kind == "image":
                key = (tex.path, tuple(tex.image_size))
                if key not in index:
                    index[key] = len(images)
                    images.append(_load_image(tex.path))
                    sizes.append(tuple(tex.image_size))
                img = float(index[key])
            params[b, p] = torch.tensor([
                KINDS.index(tex.kind), tex.albedo, tex.contrast, tex.scale, tex.octaves, tex.period,
                AXES.index(tex.axis), tex.grain, tex.grain_scale, tex.plain_fraction,
                tex.plain_scale, img])
            seed[b, p] = int(seeds[b][p]) & 0x7FFFFFFF
    return TextureTable(params, seed, images, sizes)


# ------------------------------------------------------------------ noise

_M32 = 0xFFFFFFFF


_HX, _HY, _HZ, _HS = 0x8DA6B343, 0xD8163841, 0xCB1AB31F, 0x9E3779B1


def _mix(h: Tensor) -> Tensor:
    """32-bit finaliser (xor-shift-multiply) of int64 tensors holding values below 2^32."""
    h = h ^ (h >> 16)
    h = (h * 0x85EBCA6B) & _M32
    h = h ^ (h >> 13)
    h = (h * 0xC2B2AE35) & _M32
    return h ^ (h >> 16)


def _to_unit(h: Tensor) -> Tensor:
    return (h & 0xFFFFFF).to(torch.float32) * (2.0 / 0xFFFFFF) - 1.0


def _hash(ix: Tensor, iy: Tensor, iz: Tensor, seed: Tensor) -> Tensor:
    """Integer lattice hash -> uniform values in ``[-1, 1]`` (int64 arithmetic, exact on any device)."""
    return _to_unit(_mix((ix * _HX + iy * _HY + iz * _HZ + seed * _HS) & _M32))


def _value_noise(p: Tensor, seed: Tensor) -> Tensor:
    """Smooth value noise at points ``p (..., 3)`` in lattice units, seeds ``(...)``."""
    cell = torch.floor(p)
    frac = p - cell
    w = frac * frac * (3.0 - 2.0 * frac)
    i = cell.to(torch.long)
    base = i[..., 0] * _HX + i[..., 1] * _HY + i[..., 2] * _HZ + seed * _HS
    wx, wy, wz = w.unbind(-1)
    out = torch.zeros_like(wx)
    for dx in (0, 1):
        fx = wx if dx else 1.0 - wx
        for dy in (0, 1):
            fxy = fx * (wy if dy else 1.0 - wy)
            for dz in (0, 1):
                fz = wz if dz else 1.0 - wz
                corner = _to_unit(_mix((base + (dx * _HX + dy * _HY + dz * _HZ)) & _M32))
                out = out + fxy * fz * corner
    return out


def _subset(mask: Tensor, fn, *args: Tensor) -> Tensor:
    """``fn(*args)`` where ``mask`` (1-D) holds and 0 elsewhere, computing only the selected elements."""
    if bool(mask.all()):
        return fn(*args)
    out = torch.zeros(mask.shape, dtype=torch.float32, device=mask.device)
    idx = torch.nonzero(mask, as_tuple=True)[0]
    if idx.numel():
        out[idx] = fn(*(a[idx] for a in args))
    return out


def fbm(p: Tensor, scale: Tensor, octaves: Tensor, seed: Tensor, footprint: Tensor | None = None) -> Tensor:
    """Fractal value noise, roughly zero mean and unit std, at points ``p (M, 3)`` metres.

    ``scale`` (coarsest feature, m), ``octaves`` (1..5) and ``seed`` are ``(M,)``;
    octave ``k`` has lattice ``scale / 2^k`` and weight ``2^-k``. With ``footprint``
    (the size of a pixel on the surface, m) octaves finer than 2 pixels fade out
    (a camera integrates over its pixels; point-sampling them would alias).
    """
    total = torch.zeros_like(p[..., 0])
    norm = torch.zeros_like(total)
    for k in range(_MAX_OCTAVES):
        on = (octaves > k).to(p.dtype)
        if not bool(on.any()):
            break
        amp = on * 0.5 ** k
        lattice = scale / 2.0 ** k
        norm = norm + amp * amp
        if footprint is not None:
            amp = amp * ((lattice / footprint - 2.0) / 1.5).clamp(0.0, 1.0)
        noise = _subset(amp > 0, lambda q, sd: _value_noise(q + 17.31 * k, sd + 101 * k),
                        p / lattice.unsqueeze(-1), seed)
        total = total + amp * noise
    return total / (torch.sqrt(norm.clamp_min(1e-12)) * _FBM_STD)


def _square_wave(x: Tensor, period: Tensor, footprint: Tensor) -> Tensor:
    """Square wave of ``period`` in about ``[-1, 1]`` at ``x``, its edges softened over ~1.5 pixels.

    ``tanh(k sin(2 pi x / period))`` has edges ``period / (pi k)`` wide; ``k`` is
    chosen so that this is 1.5 ``footprint`` (at most 4: crisp, at least 0.3: a sine).
    """
    k = (period / (1.5 * torch.pi * footprint.clamp_min(1e-6))).clamp(0.3, 4.0)
    return torch.tanh(k * torch.sin(2.0 * torch.pi * x / period)) / torch.tanh(k)


def _noise_pattern(p, prm, seed, footprint):
    n = fbm(p, prm[:, _SCALE], prm[:, _OCTAVES].round(), seed, footprint)
    return n.clamp(-2.5, 2.5) / 1.5


def _stripes(p, prm, footprint):
    axis = prm[:, _AXIS].round().to(torch.long)
    coord = torch.gather(p, -1, axis.unsqueeze(-1)).squeeze(-1)
    return _square_wave(coord, prm[:, _PERIOD], footprint)


def _in_plane(p: Tensor, normal: Tensor) -> tuple[Tensor, Tensor]:
    """The two local coordinates across the dominant axis of the normal: x -> (z, y), y -> (x, z), z -> (x, y)."""
    axis = normal.abs().argmax(-1)
    u = torch.where(axis == 0, p[..., 2], p[..., 0])
    v = torch.where(axis == 1, p[..., 2], p[..., 1])
    return u, v


def _checks(p, normal, prm, footprint):
    # Checks across each axis, blended by the squared normal components (continuous around
    # cylinders; a 3-D parity pattern would go flat on faces that lie near a cell boundary).
    period = 2.0 * prm[:, _PERIOD]
    sx, sy, sz = (_square_wave(p[:, i], period, footprint) for i in range(3))
    w = normal * normal
    w = w / w.sum(-1, keepdim=True).clamp_min(1e-12)
    return w[:, 0] * sy * sz + w[:, 1] * sx * sz + w[:, 2] * sx * sy


def _bricks(p, prm, seed):
    period = prm[:, _PERIOD]
    row_f = p[:, 1] / period
    row = torch.floor(row_f)
    col_f = p[:, 0] / (2.0 * period) + 0.5 * (row % 2)
    col = torch.floor(col_f)
    mortar = torch.minimum(torch.minimum(row_f - row, 1 - (row_f - row)) * period,
                           torch.minimum(col_f - col, 1 - (col_f - col)) * 2 * period)
    shade = _hash(col.to(torch.long), row.to(torch.long), torch.zeros_like(seed), seed)
    joint = (mortar < 0.1 * period).to(p.dtype)
    return (1 - joint) * 0.6 * shade - joint * 1.0


def _pattern(p: Tensor, normal: Tensor, prm: Tensor, seed: Tensor, table: TextureTable,
             footprint: Tensor) -> Tensor:
    """Zero-mean pattern in about ``[-1, 1]`` for every kind, selected by the kind column (flat ``(M, ...)``)."""
    kind = prm[:, _KIND].round().to(torch.long)
    out = torch.zeros_like(prm[:, 0])
    for name, fn, args in (("noise", _noise_pattern, (p, prm, seed, footprint)),
                           ("stripes", _stripes, (p, prm, footprint)),
                           ("checks", _checks, (p, normal, prm, footprint)),
                           ("bricks", _bricks, (p, prm, seed)),
                           ("image", lambda *a: _image_pattern(*a, table), (p, normal, prm))):
        sel = kind == KINDS.index(name)
        if bool(sel.any()):
            out = out + _subset(sel, fn, *args)
    return out


def _image_pattern(p: Tensor, normal: Tensor, prm: Tensor, table: TextureTable) -> Tensor:
    """Tiled image lookup (bilinear), projected along the dominant axis of the local normal."""
    out = torch.zeros_like(p[..., 0])
    u, v = _in_plane(p, normal)
    which = prm[..., _IMAGE].round().to(torch.long)
    for k, img in enumerate(table.images):
        sel = which == k
        if not bool(sel.any()):
            continue
        w_m, h_m = table.image_sizes[k]
        gu = torch.remainder(u / w_m, 1.0) * 2 - 1
        gv = 1 - torch.remainder(v / h_m, 1.0) * 2  # image rows go down, local y goes up
        grid = torch.stack([gu, gv], -1).reshape(1, 1, -1, 2)
        val = torch.nn.functional.grid_sample(img.to(p.device), grid, mode="bilinear",
                                              padding_mode="border", align_corners=False)
        val = val.reshape(u.shape) * 2 - 1
        out = torch.where(sel, val, out)
    return out


def shade_albedo(p: Tensor, part: Tensor, table: TextureTable, normal: Tensor | None = None,
                 footprint: Tensor | None = None) -> Tensor:
    """Reflectance ``(B, N)`` in ``[0, 1]`` of local points ``p (B, N, 3)`` on parts ``part (B, N)``.

    ``part`` indexes the table's second axis; ``normal (B, N, 3)`` (local frame)
    is needed only by image textures; ``footprint (B, N)`` (pixel size on the
    surface, m) removes noise octaves finer than the pixels.
    """
    B, N = part.shape
    T = table.params.shape[-1]
    idx = part.clamp_min(0)
    prm = torch.gather(table.params, 1, idx.unsqueeze(-1).expand(B, N, T)).reshape(B * N, T)
    seed = torch.gather(table.seed, 1, idx).reshape(B * N)
    p = p.reshape(B * N, 3)
    normal = torch.zeros_like(p) if normal is None else normal.reshape(B * N, 3)
    footprint = torch.zeros_like(p[:, 0]) if footprint is None else footprint.reshape(B * N)
    pattern = _pattern(p, normal, prm, seed, table, footprint)
    two = torch.full_like(pattern, 2.0)
    grain = _subset(prm[:, _GRAIN] > 0, lambda q, s_, sd, fp, o: fbm(q, s_, o, sd + 7919, fp),
                    p, prm[:, _GRAIN_SCALE], seed, footprint, two)
    frac = prm[:, _PLAIN_FRACTION]
    # Low-frequency noise thresholded at the frac-quantile of a roughly unit-std variable.
    thresh = torch.erfinv((2 * frac - 1).clamp(-0.999, 0.999)) * np.sqrt(2.0)
    patchy = _subset(frac > 0, lambda q, s_, sd, th, o: torch.sigmoid(4.0 * (fbm(q, s_, o, sd + 104729) - th)),
                     p, prm[:, _PLAIN_SCALE], seed, thresh, two)
    keep = torch.where(frac > 0, patchy, torch.ones_like(patchy))
    keep = torch.where(frac >= 1, torch.zeros_like(keep), keep)
    albedo = prm[:, _ALBEDO] * (1 + prm[:, _CONTRAST] * keep * pattern + prm[:, _GRAIN] * grain)
    return albedo.clamp(0.0, 1.0).view(B, N)
