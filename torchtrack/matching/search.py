"""SAD cost volumes and the disparity and flow search kernels, eager and compiled (docs/method.md section 5).

See the docstring of :mod:`torchtrack.matching` for how the costs are built, the visiting order and exactness.
"""
from __future__ import annotations

from typing import NamedTuple

import torch

from torchtrack.config import MatchingConfig
from torchtrack.matching.constants import _FAR, _INF
from torchtrack.matching.filters import _box_mean
from torchtrack.matching.tiles import _Tiles

_COMPILED: dict[str, object] = {}  # torch.compile'd search steps, made on first use


def _compiled(fn):
    if fn.__name__ not in _COMPILED:
        _COMPILED[fn.__name__] = torch.compile(fn, dynamic=False)
    return _COMPILED[fn.__name__]


def _box_for(m: MatchingConfig):
    """The window mean of the mode: compiled with the search, or eager."""
    return _for_mode(_box_mean, m)


def _for_mode(fn, m: MatchingConfig):
    """``fn`` compiled (``m.compile``) or as it is."""
    return _compiled(fn) if m.compile else fn


def _pad_value(m: MatchingConfig) -> float:
    """Grey level beyond the image: :data:`_FAR` for the compiled search (no masks), 0 for the eager one.

    The eager search masks what leaves the image, and its running sums must
    not carry ``_FAR``: a sum along a column through rows of padding would
    pass 2^24 and lose the exactness of the windows after it.
    """
    return _FAR if m.compile else 0.0


def _window_sad(ref: torch.Tensor, shifted: torch.Tensor, win: int) -> torch.Tensor:
    """SAD of each full ``win x win`` window: ``(B, hh, ww)`` vs ``(B, n, hh, ww)`` -> ``(B, n, hh-win+1, ww-win+1)``.

    Absolute differences, then separable running sums with a zero first
    column/row so that each window is one subtraction. On integer-valued
    images every partial sum is an integer below 2^24 for any realistic image
    width and height, so the costs are exact.
    """
    b, n, hh, ww = shifted.shape
    a = torch.empty((b, n, hh, ww + 1), dtype=ref.dtype, device=ref.device)
    a[..., 0] = 0
    torch.sub(ref[:, None], shifted, out=a[..., 1:])
    a.abs_().cumsum_(-1)
    s = torch.empty((b, n, hh + 1, ww - win + 1), dtype=ref.dtype, device=ref.device)
    s[:, :, 0] = 0
    torch.sub(a[..., win:], a[..., :-win], out=s[:, :, 1:])
    del a
    s.cumsum_(-2)
    return s[:, :, win:] - s[:, :, :-win]


def _gather_clamped(t: torch.Tensor, idx: torch.Tensor, dim: int) -> torch.Tensor:
    """``t`` gathered at ``idx`` along ``dim`` (idx without that axis); ``inf`` where idx is out of range."""
    n = t.shape[dim]
    ok = (idx >= 0) & (idx < n)
    v = t.gather(dim, idx.clamp(0, n - 1).unsqueeze(dim)).squeeze(dim)
    return torch.where(ok, v, _INF)


def _min_away_from(c: torch.Tensor, centre: torch.Tensor, restore: bool) -> torch.Tensor:
    """Per pixel, the smallest of ``c`` (``(B, n, ...)``) outside indices ``centre - 1 .. centre + 1``.

    The three entries are set to ``inf`` in place (and put back when
    ``restore``): out-of-range neighbours clamp onto ``centre`` itself, or onto
    index 0 for ``centre == -1``, which excludes exactly what is near.
    """
    idx = (centre[:, None] + torch.arange(-1, 2, device=c.device).view(1, 3, *([1] * (c.dim() - 2))))
    idx = idx.clamp(0, c.shape[1] - 1)
    saved = c.gather(1, idx) if restore else None
    c.scatter_(1, idx, _INF)
    out = c.amin(1)
    if restore:
        c.scatter_(1, idx, saved)
    return out


class _Best(NamedTuple):
    """What the search keeps per pixel: best cost and index, neighbour costs, far minimum."""

    cost: torch.Tensor    # smallest SAD
    index: torch.Tensor   # its displacement index (int64), first in visiting order
    prev: torch.Tensor    # cost at index - 1 (d - 1, or u - 1)
    next: torch.Tensor    # cost at index + 1
    up: torch.Tensor      # flow only: cost at v - 1
    down: torch.Tensor    # flow only: cost at v + 1
    far: torch.Tensor     # smallest cost more than one step away from the best


def _disparity_step(ref: torch.Tensor, shifted: torch.Tensor, col: torch.Tensor, e: torch.Tensor, limit: int,
                    win: int, cost: torch.Tensor, index: torch.Tensor, far: torch.Tensor, prev: torch.Tensor,
                    nxt: torch.Tensor, last: torch.Tensor):
    """One chunk ``d = e .. e+n-1`` of :func:`_disparity_search`; returns the updated per-pixel state."""
    n = shifted.shape[1]
    c = _window_sad(ref, shifted, win)  # (B, n, Hc, Wc)
    c = c.masked_fill(col + (torch.arange(n, device=c.device)[:, None, None] + e) > limit, _INF)
    cmin, rel = c.min(1)
    new = cmin < cost
    adjacent = index == e - 1  # the old best is just before this chunk: its d + 1 is c[:, 0]
    # far from a new best at rel: the chunk outside rel-1..rel+1, and everything before when rel > 0,
    # or everything before but the last when rel == 0 (that is the old far/prev when the old best was last)
    before = torch.where((rel == 0) & adjacent, torch.minimum(far, prev), cost)
    prev_new = torch.where(rel == 0, last, _gather_clamped(c, rel - 1, 1))
    next_new = _gather_clamped(c, rel + 1, 1)  # inf at the chunk end: filled by the next chunk
    next_old = torch.where(adjacent, c[:, 0], nxt)
    last = c[:, n - 1].clone()
    far_in = _min_away_from(c, torch.where(new, rel, -1), restore=False)
    far = torch.where(new, torch.minimum(far_in, before),
                      torch.minimum(far, torch.where(adjacent, far_in, cmin)))
    prev = torch.where(new, prev_new, prev)
    nxt = torch.where(new, next_new, next_old)
    index = torch.where(new, rel + e, index)
    cost = torch.where(new, cmin, cost)
    return cost, index, far, prev, nxt, last


def _disparity_step_streaming(ref: torch.Tensor, slab: torch.Tensor, e: torch.Tensor, win: int, cost: torch.Tensor,
                              index: torch.Tensor, far: torch.Tensor, prev: torch.Tensor, nxt: torch.Tensor,
                              last: torch.Tensor, before: torch.Tensor):
    """One chunk of the search written for ``torch.compile``: one displacement at a time.

    ``slab`` ``(B, hh, ww + n - 1)`` holds the other image's columns for ``d = e .. e+n-1``,
    :data:`_FAR` beyond the image, so a displacement whose window leaves the
    image costs at least ``_FAR / 2`` without a mask (the results treat such
    costs as missing, like ``inf``). The window sums are
    shifted-slice additions and the state is updated per displacement with a
    few element-wise operations, so the compiler fuses the chunk into a few
    loops without a cost volume in memory. ``before`` is the smallest cost up
    to ``d - 2``. Equal to :func:`_disparity_step` on integer-valued images
    (exact window sums either way).
    """
    hh, ww = ref.shape[-2:]
    n = slab.shape[-1] - ww + 1
    hc, wc = hh - win + 1, ww - win + 1
    for i in range(n):
        a = (ref - slab[..., i:i + ww]).abs()
        bx = a[..., 0:wc]
        for j in range(1, win):
            bx = bx + a[..., j:j + wc]
        c = bx[:, 0:hc]
        for r in range(1, win):
            c = c + bx[:, r:r + hc]
        d = e + i
        adjacent = index == d - 1
        nxt = torch.where(adjacent, c, nxt)
        new = c < cost
        far = torch.where(new, before, torch.where(adjacent, far, torch.minimum(far, c)))
        prev = torch.where(new, last, prev)
        nxt = torch.where(new, _INF, nxt)
        index = torch.where(new, d, index)
        cost = torch.where(new, c, cost)
        before = torch.minimum(before, last)
        last = c
    return cost, index, far, prev, nxt, last, before


def _disparity_search(ref: torch.Tensor, other: torch.Tensor, x_origin: torch.Tensor, width: int,
                      d_max: int, win: int, chunk: int, step=None) -> _Best:
    """Streaming SAD search over ``d = 0..d_max`` on x-flipped images.

    ``ref`` ``(B, Hc+win-1, Wc+win-1)`` holds the windows of the ``Hc x Wc``
    centres; ``other`` ``(B, Hc+win-1, Wc+win-1+d_max)`` the same rows and
    columns extended by ``d_max`` (zeros beyond the image; :data:`_FAR` for ``step``). In flipped
    coordinates ``ref(x') ~ other(x' + d)``; the displacement is valid when the
    window at ``x' + d`` ends inside the image: ``x_origin + j + d <= width - win``
    for centre column ``j``.
    """
    b, hh, ww = ref.shape
    hc, wc = hh - win + 1, ww - win + 1
    dev = ref.device
    stack = other.unfold(-1, ww, 1).permute(0, 2, 1, 3)  # (B, d_max+1, hh, ww) view: [d] = other[x' + d]
    col = x_origin[:, None, None, None] + torch.arange(wc, device=dev)  # (B, 1, 1, Wc) absolute column
    inf = torch.full((b, hc, wc), _INF, device=dev)
    state = (inf, torch.full((b, hc, wc), -2, dtype=torch.long, device=dev), inf, inf, inf, inf)
    if step is None:
        for e in range(0, d_max + 1, chunk):
            n = min(chunk, d_max + 1 - e)
            state = _disparity_step(ref, stack[:, e:e + n], col, torch.tensor(e, device=dev), width - win, win,
                                    *state)
    else:
        # whole chunks and one shorter last chunk: two compiled graphs per tile shape; the state tensors
        # are distinct (aliasing is another graph); int32 indices keep float-width lanes in the compiled
        # loops (int64: 1.5x slower)
        state = (inf.clone(), state[1].int(), *(inf.clone() for _ in range(5)))
        for e in range(0, d_max + 1, chunk):
            n = min(chunk, d_max + 1 - e)
            state = step(ref, other[..., e:e + ww + n - 1], torch.tensor(e, dtype=torch.int32, device=dev), win,
                         *state)
        cost, index, far, prev, nxt = state[:5]
        return _Best(cost, index.long(), prev, nxt, inf, inf, far)
    cost, index, far, prev, nxt = state[:5]
    return _Best(cost, index, prev, nxt, inf, inf, far)


def _flow_row_streaming(ref: torch.Tensor, slab: torch.Tensor, a: torch.Tensor, win: int, cost: torch.Tensor,
                        best_a: torch.Tensor,
                        best_b: torch.Tensor, far: torch.Tensor, prev: torch.Tensor, nxt: torch.Tensor,
                        up: torch.Tensor, down: torch.Tensor, rows_before: torch.Tensor,
                        last_row: torch.Tensor):
    """One displacement row ``v = a - R`` of the flow search written for ``torch.compile``.

    ``slab`` ``(B, hh, ww + 2R)``: the other image's rows for this ``v`` (:data:`_FAR`
    beyond the image). Like :func:`_disparity_step_streaming`, one displacement at a time without a cost
    volume; the next row needs this one's costs ``(B, nb, Hc, Wc)`` (the v - 1
    neighbour, and its smallest cost outside columns ``b-1 .. b+1`` for the
    uniqueness test), so they are returned.
    """
    hh, ww = ref.shape[-2:]
    nb = slab.shape[-1] - ww + 1
    hc, wc = hh - win + 1, ww - win + 1
    inf = torch.full_like(cost, _INF)
    row, before_in_row, last_in_row = [], inf, inf
    suffix = [last_row[:, nb - 1]] * nb  # last row's smallest cost from column b on
    for b in range(nb - 2, -1, -1):
        suffix[b] = torch.minimum(suffix[b + 1], last_row[:, b])
    prefix = inf  # last row's smallest cost up to column b - 2
    for b in range(nb):
        d = (ref - slab[..., b:b + ww]).abs()
        bx = d[..., 0:wc]
        for j in range(1, win):
            bx = bx + d[..., j:j + wc]
        c = bx[:, 0:hc]
        for r in range(1, win):
            c = c + bx[:, r:r + hc]
        in_last_row = best_a == a - 1
        near = (in_last_row & ((best_b - b).abs() <= 1)) | ((best_a == a) & (best_b == b - 1))
        down = torch.where(in_last_row & (best_b == b), c, down)
        nxt = torch.where((best_a == a) & (best_b == b - 1), c, nxt)
        new = c < cost
        if b >= 2:
            prefix = torch.minimum(prefix, last_row[:, b - 2])
        away = torch.minimum(prefix, suffix[b + 2]) if b + 2 < nb else prefix
        far_new = torch.minimum(torch.minimum(rows_before, away), before_in_row)
        far = torch.where(new, far_new, torch.where(near, far, torch.minimum(far, c)))
        prev = torch.where(new, last_in_row, prev)
        nxt = torch.where(new, _INF, nxt)
        up = torch.where(new, last_row[:, b], up)
        down = torch.where(new, _INF, down)
        best_a = torch.where(new, a, best_a)
        best_b = torch.where(new, b, best_b)
        cost = torch.where(new, c, cost)
        before_in_row = torch.minimum(before_in_row, last_in_row)
        last_in_row = c
        row.append(c)
    rows_before = torch.minimum(rows_before, suffix[0])
    return cost, best_a, best_b, far, prev, nxt, up, down, rows_before, torch.stack(row, 1)


def _flow_search(ref: torch.Tensor, other: torch.Tensor, y_origin: torch.Tensor, x_origin: torch.Tensor,
                 height: int, width: int, radius: int, win: int, chunk: int, step=None) -> _Best:
    """Streaming SAD search over ``(v, u) in [-R, R]^2`` on images flipped in x and y.

    ``ref`` ``(B, Hc+win-1, Wc+win-1)``; ``other`` the same region extended by
    ``R`` on every side (zeros beyond the image; :data:`_FAR` for ``step``). In flipped coordinates
    ``ref(p') ~ other(p' + (u, v))``. Displacement rows (one ``v``, all ``u``)
    are visited in order, ``max(1, chunk // (2R+1))`` rows per chunk: the
    uniqueness test needs the previous row's costs.
    """
    b, hh, ww = ref.shape
    hc, wc = hh - win + 1, ww - win + 1
    nb = 2 * radius + 1
    dev = ref.device
    rows_per_chunk = max(1, chunk // nb)
    stack = other.unfold(1, hh, 1).unfold(2, ww, 1)  # (B, nb(v), nb(u), hh, ww) view
    row = y_origin[:, None, None] + torch.arange(hc, device=dev)[:, None]  # (B, Hc, 1)
    col = x_origin[:, None, None] + torch.arange(wc, device=dev)  # (B, 1, Wc)
    u = torch.arange(-radius, radius + 1, device=dev)[:, None, None]  # (nb, 1, 1)
    col_bad = ((col[:, None] + u < 0) | (col[:, None] + u > width - win))  # (B, nb, 1, Wc)
    inf = torch.full((b, hc, wc), _INF, device=dev)
    cost, far, rows_before = inf, inf, inf  # rows_before: min over rows <= a-2
    prev, nxt, up, down = inf, inf, inf, inf
    index = torch.full((b, hc, wc), -2 * nb, dtype=torch.long, device=dev)  # (v + R) * nb + (u + R)
    last_row, last_min = None, inf
    if step is not None:
        slab_rows = other.unfold(1, hh, 1)  # (B, nb, ww + 2R, hh): [a] = other rows a .. a+hh-1
        st = (inf.clone(), torch.full((b, hc, wc), -2, dtype=torch.int32, device=dev),
              torch.zeros((b, hc, wc), dtype=torch.int32, device=dev), *(inf.clone() for _ in range(6)),
              torch.full((b, nb, hc, wc), _INF, device=dev))
        for a in range(nb):
            st = step(ref, slab_rows[:, a].transpose(-1, -2), torch.tensor(a, dtype=torch.int32, device=dev), win,
                      *st)
        cost, best_a, best_b, far, prev, nxt, up, down = st[:8]
        return _Best(cost, best_a.long() * nb + best_b.long(), prev, nxt, up, down, far)
    for a0 in range(0, nb, rows_per_chunk):
        na = min(rows_per_chunk, nb - a0)
        cc = _window_sad(ref, stack[:, a0:a0 + na].flatten(1, 2), win).unflatten(1, (na, nb))
        for i in range(na):
            a = a0 + i
            c = cc[:, i]  # (B, nb, Hc, Wc)
            c.masked_fill_(col_bad, _INF)
            c.masked_fill_(((row + a - radius < 0) | (row + a - radius > height - win))[:, None], _INF)
            cmin, rel = c.min(1)
            new = cmin < cost
            kb = index % nb
            adjacent = index // nb == a - 1  # old best in the previous row: its u-1..u+1 here are near
            prev = torch.where(new, _gather_clamped(c, rel - 1, 1), prev)
            nxt = torch.where(new, _gather_clamped(c, rel + 1, 1), nxt)
            down = torch.where(new, inf, torch.where(adjacent, c.gather(1, kb.clamp(0)[:, None]).squeeze(1), down))
            # far from a new best at (a, rel): rows <= a-2, and rows a-1 and a outside columns rel-1..rel+1
            far_new = rows_before
            if last_row is not None:
                up = torch.where(new, last_row.gather(1, rel[:, None]).squeeze(1), up)
                far_new = torch.minimum(far_new, _min_away_from(last_row, rel, restore=False))
            far_in = _min_away_from(c, torch.where(new, rel, kb), restore=True)
            far = torch.where(new, torch.minimum(far_new, far_in),
                              torch.minimum(far, torch.where(adjacent, far_in, cmin)))
            index = torch.where(new, rel + a * nb, index)
            cost = torch.where(new, cmin, cost)
            rows_before = torch.minimum(rows_before, last_min)
            last_row, last_min = c, cmin
    return _Best(cost, index, prev, nxt, up, down, far)


def _search_tiles(tiles: _Tiles, m: MatchingConfig, search) -> _Best:
    """``search(seq, y0, x0)`` over groups of ``m.tile_batch`` tiles, concatenated.

    In compiled mode a short last group is padded with copies of its last tile,
    so that every call has one shape.
    """
    n, size, out = tiles.seq.shape[0], m.tile_batch, None
    for g in range(0, n, size):
        idx = torch.arange(g, min(g + size, n), device=tiles.seq.device)
        k = idx.shape[0]
        if m.compile and k < size:
            idx = torch.cat([idx, idx[-1:].expand(size - k)])
        best = search(tiles.seq[idx], tiles.y0[idx], tiles.x0[idx])
        if out is None:
            out = [x.new_empty((n, *x.shape[1:])) for x in best]
        for o, x in zip(out, best):
            o[g:g + k] = x[:k]
    return _Best(*out)
