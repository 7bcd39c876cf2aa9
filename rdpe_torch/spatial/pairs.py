"""Exact pair lists by runs of cells: the fast path behind :func:`radius_graph`.

The engine's fixed-width lists (:mod:`.neighbors`) visit the 3^D Morton-ordered cells around
each particle. A flat pair list needs no fixed width and no rdpe candidate order, so here the
sort key is laid out to make candidates contiguous instead:

* the first axis (x) is cut ``subdivisions`` times finer than the search radius, the other axes
  at the radius;
* particles are sorted by ``(world, row, fine x cell)``, where a row is a line of cells along x
  with fixed coarse (y, z) cells;
* then the candidates of a particle in one row, all fine cells within ``subdivisions`` of its
  own, are one contiguous run of the sorted order, found with two lookups.

In 3D a particle has 9 runs (5 for a half list) instead of 27 cells (14), and the x-extent of
its candidate region is ``(2 + 1/subdivisions) r`` instead of ``3 r``. With
``subdivisions = 4`` this visits about 25% fewer candidates than the 27-cell search, and on the
CPU the cost is per candidate (gathers and a compaction), so it is that much faster. Periodic x
splits a run at the seam into two.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from . import cpu_loop
from .cells import shared_hash
from .geometry import minimum_image
from .recent import Recent
from .grid import CELL_MARGIN, Grid

DEFAULT_SUBDIVISIONS = 4


@dataclass(frozen=True)
class PairList:
    """Pairs within the radius, as original particle indices (deterministic order).

    Attributes:
        first, second: ``[E]`` int64. For a half list each unordered pair appears once (not
            oriented); for a full list every ordered pair appears, ``first`` being the center.
        dist2: ``[E]`` squared distances in the dtype of the positions.
    """

    first: Tensor
    second: Tensor
    dist2: Tensor


def _row_offsets(grid: Grid) -> list[tuple[int, ...]]:
    """Offsets of the rows to visit along axes 1..D-1, the last axis outermost, each -1, 0, +1
    (fewer on periodic axes of one or two cells, where the offsets would repeat a row)."""
    per_axis = []
    for n, wraps in zip(grid.shape[1:], grid.periodic[1:]):
        per_axis.append((0,) if wraps and n == 1 else (-1, 0) if wraps and n == 2 else (-1, 0, 1))
    return [tuple(reversed(c)) for c in itertools.product(*reversed(per_axis))]


def _dense_runs(keys: Tensor, num_keys: int) -> tuple[Tensor, Tensor]:
    """``(first, last)`` int32 ``[num_keys]``: where each key's run starts and ends in the sorted
    ``keys`` (all in ``[0, num_keys)``); equal to ``searchsorted`` of every key, left and right.
    On the CPU a count and a prefix sum (linear); elsewhere ``searchsorted`` (no atomics)."""
    if keys.device.type == "cpu":
        counts = torch.bincount(keys, minlength=num_keys).to(torch.int32)
        last = torch.cumsum(counts, 0, dtype=torch.int32)
        return last - counts, last
    all_keys = torch.arange(num_keys, device=keys.device)
    return (torch.searchsorted(keys, all_keys, out_int32=True),
            torch.searchsorted(keys, all_keys, right=True, out_int32=True))


@dataclass(frozen=True)
class _Rows:
    """Particles sorted by ``(world, row, fine x cell)`` and the lookup of a key range's run."""

    order: Tensor  # [M] the sort permutation
    cells: Tensor  # [M, D] sorted cell coordinates (fine along x)
    row: Tensor  # [M] sorted row ids (world included)
    row_stride: Tensor  # [D - 1] row id of a unit step along axes 1..
    fine_x: int  # fine cells along x
    subdivisions: int  # fine x cells per coarse cell
    lookup: Callable[[Tensor, Tensor], tuple[Tensor, Tensor]]  # (first key, last key) -> int32 (start, end)


def _sort_rows(pos: Tensor, grid: Grid, world: Tensor | None, num_worlds: int, sub: int) -> _Rows:
    device = pos.device
    fine_x = grid.shape[0] * sub
    fine = Grid(grid.origin, (grid.cell_size[0] / sub,) + grid.cell_size[1:], (fine_x,) + grid.shape[1:], grid.periodic)
    cells = fine.cell_coords(pos)
    rows_per_world = 1
    for n in grid.shape[1:]:
        rows_per_world *= n
    row_stride = [1]
    for n in grid.shape[1:-1]:
        row_stride.append(row_stride[-1] * n)
    row_stride_t = torch.tensor(row_stride, dtype=torch.int64, device=device)
    row = (cells[:, 1:] * row_stride_t).sum(-1)
    if world is not None:
        row = row + world.to(torch.int64) * rows_per_world
    keys, order = torch.sort(row * fine_x + cells[:, 0], stable=True)
    num_keys = num_worlds * rows_per_world * fine_x
    if num_keys >= 2**62:
        raise ValueError(f"pos: the points span {grid.shape} cells in {num_worlds} worlds, too many for int64 keys; use a larger radius or split the points")
    if num_keys <= max(1 << 16, 8 * pos.shape[0]):
        first_at, last_at = _dense_runs(keys, num_keys)

        def lookup(key_lo: Tensor, key_hi: Tensor) -> tuple[Tensor, Tensor]:
            return first_at[key_lo], last_at[key_hi]
    else:

        def lookup(key_lo: Tensor, key_hi: Tensor) -> tuple[Tensor, Tensor]:
            return (
                torch.searchsorted(keys, key_lo, out_int32=True),
                torch.searchsorted(keys, key_hi, right=True, out_int32=True),
            )

    return _Rows(order, cells[order], row[order], row_stride_t, fine_x, sub, lookup)


def _candidate_runs(pos: Tensor, radius: float, grid: Grid, rows: _Rows, half: bool) -> tuple[Tensor, Tensor]:
    """``(start, count)`` int32 ``[M, R]``: the runs of sorted positions each sorted particle
    tests, one (or two, at a periodic seam) per row it reaches.

    A row is visited only along the chord the sphere cuts through it: with g the distance from
    the particle to the row across axes 1.., the x-window is x +- sqrt(r'^2 - g^2), r' = r (1 + margin)."""
    device = pos.device
    num = pos.shape[0]
    cells, fine_x, row_stride_t = rows.cells, rows.fine_x, rows.row_stride
    wrap_x = grid.periodic[0]
    whole_row = wrap_x and grid.shape[0] <= 2  # the window covers the whole ring
    shape_t = torch.tensor(grid.shape, dtype=torch.int64, device=device)
    periodic_t = torch.tensor(grid.periodic, device=device)
    x64 = pos.index_select(0, rows.order).to(torch.float64)
    origin = torch.tensor(grid.origin, dtype=torch.float64, device=device)
    coarse = torch.tensor(grid.cell_size, dtype=torch.float64, device=device)
    u = (x64 - origin) / coarse  # position in coarse-cell units
    frac = torch.where(periodic_t, u - torch.floor(u), u - cells.to(torch.float64))[:, 1:]
    reach2 = (radius * (1.0 + CELL_MARGIN)) ** 2
    fine_size = grid.cell_size[0] / rows.subdivisions
    fx = cells[:, 0]
    fx_unwrapped = torch.floor((x64[:, 0] - grid.origin[0]) / fine_size).to(torch.int64)
    world_row0 = rows.row - (cells[:, 1:] * row_stride_t).sum(-1)
    starts, ends = [], []
    arange_next = torch.arange(1, num + 1, dtype=torch.int32, device=device)
    for offset in _row_offsets(grid):
        if half and offset < (0,) * (grid.dim - 1):
            continue
        own_row = not any(offset)
        gap2 = torch.zeros(num, dtype=torch.float64, device=device)
        for axis, o in enumerate(offset, start=1):
            if o == 0:
                continue
            t = frac[:, axis - 1]
            gap = (1.0 - t).clamp(min=0) if o > 0 else t.clamp(min=0)
            if grid.periodic[axis] and grid.shape[axis] == 2:  # the one other row lies on both sides
                gap = torch.minimum(t.clamp(min=0), (1.0 - t).clamp(min=0))
            gap2 = gap2 + (gap * grid.cell_size[axis]) ** 2
        half_width = torch.sqrt((reach2 - gap2).clamp(min=0))
        reachable = gap2 < reach2
        nb = cells[:, 1:] + torch.tensor(offset, dtype=torch.int64, device=device)
        nb = torch.where(periodic_t[1:], torch.remainder(nb, shape_t[1:]), nb)
        inside = ((nb >= 0) & (nb < shape_t[1:])).all(-1) & reachable
        nb = torch.minimum(nb.clamp(min=0), shape_t[1:] - 1)
        row_key = (world_row0 + (nb * row_stride_t).sum(-1)) * fine_x
        lo_unwrapped = torch.floor((x64[:, 0] - half_width - grid.origin[0]) / fine_size).to(torch.int64)
        hi_unwrapped = torch.floor((x64[:, 0] + half_width - grid.origin[0]) / fine_size).to(torch.int64)
        if whole_row:
            pieces = [(torch.zeros_like(fx), torch.full_like(fx, fine_x - 1))]
        elif not wrap_x:
            pieces = [(lo_unwrapped.clamp(0, fine_x - 1), hi_unwrapped.clamp(0, fine_x - 1))]
        else:
            lo = fx + (lo_unwrapped - fx_unwrapped)
            hi = fx + (hi_unwrapped - fx_unwrapped)
            # the part of the window beyond the seam; empty (hi < lo) where it does not wrap
            seam_lo = torch.where(lo < 0, lo + fine_x, torch.zeros_like(lo))
            seam_hi = torch.where(lo < 0, torch.full_like(hi, fine_x - 1), hi - fine_x)
            pieces = [(lo.clamp(min=0), hi.clamp(max=fine_x - 1)), (seam_lo, seam_hi)]
        for piece, (a, b) in enumerate(pieces):
            nonempty = inside & (b >= a)
            s, e = rows.lookup(row_key + a.clamp(min=0), row_key + b.clamp(min=0))
            if half and own_row:
                if piece == 0:
                    s = arange_next
                elif wrap_x and not whole_row:
                    # the seam piece of the own row lies behind the particle unless the window wrapped forward
                    nonempty &= hi >= fine_x
            e = torch.where(nonempty, e, s)
            starts.append(s)
            ends.append(e)
    start = torch.stack(starts, 1)
    return start, (torch.stack(ends, 1) - start).clamp(min=0)


def _test_candidates(pos: Tensor, radius: float, grid: Grid, order: Tensor, start: Tensor, seg_count: Tensor,
                     half: bool, by_first: bool, chunk_size: int) -> PairList:
    """The candidates of the runs tested against the radius, in chunks of about ``chunk_size``."""
    device = pos.device
    num, dim = pos.shape
    visit = None  # the sorted position of the k-th center visited (k itself in cell order)
    if by_first:
        visit = torch.empty_like(order)
        visit[order] = torch.arange(num, device=device)
        start, seg_count = start.index_select(0, visit), seg_count.index_select(0, visit)
    num_runs = start.shape[1]
    per_query = seg_count.sum(1, dtype=torch.int32)
    query_end = torch.cumsum(per_query, 0, dtype=torch.int64)
    total = int(query_end[-1]) if num else 0

    columns = pos.index_select(0, order).t().contiguous()
    periodic = {axis: length for axis, (length, wraps) in enumerate(zip(grid.lengths, grid.periodic)) if wraps}
    r2 = radius * radius
    bounds = [0]
    if total > chunk_size:
        marks = torch.arange(chunk_size, total, chunk_size, device=device)
        bounds += (torch.searchsorted(query_end, marks, right=True) + 1).clamp(max=num).tolist()
    bounds.append(num)
    ends_host = [0] + query_end.tolist() if total else []
    flat_start = start.reshape(-1)
    flat_count = seg_count.reshape(-1)
    firsts, seconds, dist2s = [], [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b <= a or not total:
            continue
        n_cand = ends_host[b] - ends_host[a]
        if n_cand == 0:
            continue
        counts = flat_count[a * num_runs : b * num_runs]
        seg = torch.repeat_interleave(counts, output_size=n_cand)
        base = flat_start[a * num_runs : b * num_runs] - (torch.cumsum(counts, 0, dtype=torch.int32) - counts)
        other = torch.arange(n_cand, dtype=torch.int32, device=device) + base.index_select(0, seg)
        center = torch.repeat_interleave(per_query[a:b], output_size=n_cand) + a
        if visit is not None:
            center = visit.index_select(0, center)
        dist2 = None
        for axis in range(dim):
            col = columns[axis]
            d = col.index_select(0, other) - col.index_select(0, center)
            if axis in periodic:
                d = minimum_image(d, periodic[axis])
            dist2 = d * d if dist2 is None else torch.addcmul(dist2, d, d)
        keep = dist2 < r2
        if not half:
            keep &= other != center
        hit = keep.nonzero().squeeze(1)
        firsts.append(center.index_select(0, hit))
        seconds.append(other.index_select(0, hit))
        dist2s.append(dist2.index_select(0, hit))
    if not firsts:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return PairList(empty, empty, pos.new_zeros(0))
    first = order.index_select(0, torch.cat(firsts))
    second = order.index_select(0, torch.cat(seconds))
    return PairList(first, second, torch.cat(dist2s))


def cell_table(pos: Tensor, grid: Grid, world: Tensor | None, num_worlds: int):
    """The Morton cell table of ``pos`` for the compiled CPU loop, or None where the loop does not
    serve these positions (not the CPU, another dtype, unavailable, or cells beyond a Morton key)."""
    if not cpu_loop.applies(pos) or (world is None and num_worlds > 1):
        return None
    try:
        hashing = shared_hash(grid, num_worlds)
    except ValueError:  # too many cells or worlds for an int64 Morton key (the runs need none)
        return None
    return hashing.build(pos, world=None if world is None else world.to(torch.int64))


def _compiled_candidates(pos: Tensor, radius: float, grid: Grid, order: Tensor, start: Tensor, count: Tensor,
                         half: bool, by_first: bool) -> PairList:
    """:func:`_test_candidates` by the compiled loop: the same pairs, order and distances."""
    visit = None
    if by_first:
        visit = torch.empty_like(order)
        visit[order] = torch.arange(order.shape[0])
    first, second, dist2 = cpu_loop.run_pairs(pos.index_select(0, order).contiguous(), start, count, visit, order,
                                              grid, radius, half)
    return PairList(first, second, dist2)


def pair_list(
    pos: Tensor,
    radius: float,
    grid: Grid,
    world: Tensor | None = None,
    num_worlds: int = 1,
    *,
    half: bool = True,
    by_first: bool = False,
    subdivisions: int = DEFAULT_SUBDIVISIONS,
    chunk_size: int = 1 << 18,
) -> PairList:
    """All pairs closer than ``radius`` (squared distance in the dtype of ``pos`` below ``radius**2``).

    Args:
        pos: ``[M, D]`` positions.
        radius: at most ``grid.max_radius``.
        grid: cells at least ``radius`` wide (its x cells are subdivided here).
        world: ``[M]`` int64 world ids in ``[0, num_worlds)`` (any order); pairs never cross worlds.
        half: each unordered pair once (needs :attr:`Grid.half_shell_ok`), else each ordered pair.
        by_first: pairs grouped by ``first`` ascending (centers visited in index order, not in
            cell order: a little less locality, no sort needed to group them).
        subdivisions: fine x cells per coarse cell.
        chunk_size: candidates processed at a time (bounds temporaries; about 20 bytes each).

    On the CPU the candidate test runs in the compiled loop (:mod:`.cpu_loop`) where it is
    available: the same pairs in the same order with the same squared distances as the torch
    code (``chunk_size`` does not apply there).
    The last two results are kept and returned again for bitwise-equal inputs (treat the
    returned tensors as read-only).
    """
    grid.check_radius(radius)
    if half and not grid.half_shell_ok:
        raise ValueError("half: this grid has a periodic axis of two cells; use the full list")
    if pos.shape[0] >= 2**31:
        raise ValueError(f"pos: {pos.shape[0]} points exceed the 2**31 - 1 that int32 candidate indices hold")
    sub = int(subdivisions)
    if sub < 1:
        raise ValueError(f"subdivisions: expected a positive int, got {subdivisions!r}")
    compiled = cpu_loop.applies(pos)
    options = (float(radius), grid, num_worlds, half, by_first, sub, chunk_size, compiled)
    found = _recent.get(options, (pos, world))
    if found is not None:
        return found
    rows = _sort_rows(pos, grid, world, num_worlds, sub)
    start, count = _candidate_runs(pos, radius, grid, rows, half)
    if compiled:
        found = _compiled_candidates(pos, radius, grid, rows.order, start, count, half, by_first)
    else:
        found = _test_candidates(pos, radius, grid, rows.order, start, count, half, by_first, chunk_size)
    _recent.put(options, (pos, world), found, found.first.shape[0])
    return found


_recent = Recent(size=2)
"""The last :func:`pair_list` results (see :mod:`.recent`)."""
