"""Neighbor lists from a :class:`CellTable`: exact by default, fixed width, overflow reported.

Two ways build the same :class:`Neighbors` from the same table:

* ``method="compact"`` enumerates exactly the candidates in the 3^D cells around each particle
  (``repeat_interleave`` over the cell runs), in chunks of about ``chunk_size`` candidates. Its
  shapes depend on the data, so it synchronizes with the host; on the CPU that costs nothing and
  this is the fastest way.
* ``method="padded"`` gathers ``[Q, 3^D * cell_capacity]`` candidates per chunk of Q particles,
  fixed shapes throughout and no host synchronization, so it runs under ``torch.compile`` and
  CUDA graphs. A cell holding more than ``cell_capacity`` particles sets the overflow flag.

In both, the neighbors of a particle come in a fixed order: cell offsets in rdpe's order
(:meth:`Grid.offsets`), then ascending particle index within a cell. Nothing is dropped
silently: a list longer than the capacity sets ``overflow`` and ``needed`` says what capacity
would have held everything. :class:`NeighborSearch` re-allocates and repeats on overflow.

Caps (``max_neighbors``) are explicit and have a named strategy:

* ``"first"``: rdpe's semantics (inventory §3.5): keep the within-radius particles among the
  first ``max_neighbors`` *candidates* (alive, not self) in cell order, before any radius test.
* ``"nearest"``: keep the ``max_neighbors`` nearest within the radius (ties in cell order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from . import cpu_loop
from .cells import SENTINEL_KEY, CellTable, SpatialHash, TableKind
from .geometry import minimum_image
from .grid import Grid
from .skin import SkinTables, check_skin

Strategy = Literal["first", "nearest"]
Method = Literal["auto", "compact", "padded", "triton"]

DEFAULT_CHUNK = 1 << 18
"""Candidates per chunk of the compact method (keeps its temporaries in cache)."""
DEFAULT_PADDED_BUDGET = 1 << 22
"""Candidate slots per chunk of the padded method (bounds its memory)."""


@dataclass(frozen=True)
class NeighborCapacity:
    """Fixed widths for :func:`find_neighbors`.

    Attributes:
        neighbors: K, the neighbor slots per particle.
        cell: particles per cell the padded method reserves (unused by the compact method).
    """

    neighbors: int
    cell: int

    def __post_init__(self) -> None:
        if not (isinstance(self.neighbors, int) and self.neighbors >= 0):
            raise ValueError(f"neighbors: expected a non-negative int, got {self.neighbors!r}")
        if not (isinstance(self.cell, int) and self.cell >= 1):
            raise ValueError(f"cell: expected a positive int, got {self.cell!r}")

    def grown(self, needed: Tensor | tuple[int, int], slack: float = 1.25) -> "NeighborCapacity":
        """A capacity that holds ``needed`` = (neighbors, cell) with headroom (one host sync for a tensor)."""
        most, occupancy = (int(v) for v in (needed.tolist() if isinstance(needed, Tensor) else needed))
        return NeighborCapacity(max(self.neighbors, round_capacity(most, slack)), max(self.cell, round_capacity(occupancy, slack)))


@dataclass(frozen=True)
class Neighbors:
    """Neighbors within ``radius`` of every particle, padded to K slots.

    Indices are flat particle indices ``world * N + n`` into ``[B * N]``; neighbors never cross
    worlds. Padded slots hold the particle's own index, so gathers stay in bounds; ``mask`` is
    False there. Dead particles have no neighbors and are nobody's neighbor.

    Attributes:
        index: ``[M, K]`` int64 neighbor indices.
        mask: ``[M, K]`` bool, True where a slot holds a neighbor.
        count: ``[M]`` int64 neighbors in each row (``mask.sum(-1)``).
        overflow: ``[]`` bool tensor, True if some list did not fit (K too small) or, with the
            padded method, a cell held more particles than its capacity. Then the lists are
            incomplete and must be rebuilt with ``needed``.
        needed: ``[2]`` int64 tensor, the capacity that would have held everything seen:
            (neighbors within the radius of the fullest particle, particles in the fullest cell).
        radius: the search radius.
        grid: the grid (for periodic minimum images).
    """

    index: Tensor
    mask: Tensor
    count: Tensor
    overflow: Tensor
    needed: Tensor
    radius: float
    grid: Grid

    @property
    def width(self) -> int:
        """K, the slots per particle."""
        return self.index.shape[1]

    def displacement(self, pos: Tensor) -> Tensor:
        """``[M, K, D]`` vectors from each particle to its neighbors, ``x_j - x_i`` (minimum image).

        ``pos`` is ``[M, D]`` or ``[B, N, D]``; padded slots give zero vectors.
        """
        flat = pos.reshape(-1, pos.shape[-1])
        return self.grid.minimum_image(flat[self.index] - flat[:, None, :])

    def to_edge_index(self) -> Tensor:
        """``[2, E]`` (neighbor, center) pairs of the valid slots, sorted by center, then slot."""
        center = torch.arange(self.index.shape[0], device=self.index.device)[:, None].expand_as(self.index)
        return torch.stack([self.index[self.mask], center[self.mask]])


def check_cap(max_neighbors: int | None, strategy: str) -> None:
    """Raise a clear error for a bad cap (``max_neighbors``) or strategy."""
    if strategy not in ("first", "nearest"):
        raise ValueError(f"strategy: expected 'first' or 'nearest', got {strategy!r}")
    if max_neighbors is not None and not (isinstance(max_neighbors, int) and max_neighbors >= 0):
        raise ValueError(f"max_neighbors: expected None or a non-negative int, got {max_neighbors!r}")


def _exclusive_cumsum(x: Tensor, dim: int = -1) -> Tensor:
    return torch.cumsum(x, dim) - x


@dataclass(frozen=True)
class _Pairs:
    """Pairs within the radius, in sorted positions, grouped by ascending ``center``."""

    center: Tensor  # [E] sorted position of the query
    other: Tensor  # [E] sorted position of the neighbor
    dist2: Tensor  # [E] squared distance (dtype of the positions)
    rank: Tensor | None  # [E] candidate rank among the center's (alive, not self) candidates
    num_alive: int
    occupancy: int  # particles in the fullest cell


def compact_pairs(
    table: CellTable,
    pos: Tensor,
    radius: float,
    *,
    half: bool = False,
    with_rank: bool = False,
    chunk_size: int = DEFAULT_CHUNK,
) -> _Pairs:
    """Exact pairs by enumerating the candidates of the 3^D cells (host synchronizes).

    ``pos`` is ``[M, D]`` flat positions. With ``half`` each unordered pair appears once (the
    grid must be :attr:`Grid.half_shell_ok`); otherwise each ordered pair appears, self excluded.
    On the CPU the compiled loop (:mod:`.cpu_loop`) builds them where it is available, else the
    torch code below; both give the same pairs in the same order, bit for bit.
    """
    grid = table.grid
    device = pos.device
    num_alive = int(torch.searchsorted(table.keys, torch.tensor(SENTINEL_KEY, device=device)))
    empty = torch.zeros(0, dtype=torch.int64, device=device)
    if num_alive == 0:
        return _Pairs(empty, empty, pos.new_zeros(0), empty if with_rank else None, 0, 0)
    if half and not grid.half_shell_ok:
        raise ValueError("half: this grid has a periodic axis of two cells; use the full list")
    if cpu_loop.applies(pos):
        found = cpu_loop.table_pairs(table, pos, radius, half=half, with_rank=with_rank, num_alive=num_alive)
        return _Pairs(found.center, found.other, found.dist2, found.rank, num_alive, found.occupancy)
    return _compact_pairs_torch(table, pos, radius, num_alive, half, with_rank, chunk_size)


def _compact_pairs_torch(table: CellTable, pos: Tensor, radius: float, num_alive: int, half: bool, with_rank: bool,
                         chunk_size: int) -> _Pairs:
    """:func:`compact_pairs` in torch: ``repeat_interleave`` over the cell runs, in chunks."""
    grid = table.grid
    device = pos.device
    empty = torch.zeros(0, dtype=torch.int64, device=device)
    keys = table.keys[:num_alive]
    _, inverse, counts = torch.unique_consecutive(keys, return_inverse=True, return_counts=True)
    cell_first = _exclusive_cumsum(counts)
    offsets = grid.offsets(device)
    center_slot = int((offsets == 0).all(-1).nonzero())
    if half:
        if not grid.half_shell_ok:
            raise ValueError("half: this grid has a periodic axis of two cells; use the full list")
        offsets = offsets[center_slot:]
    start, end = table.ranges(table.cells[cell_first], table.world[cell_first], offsets)
    start, end = start[inverse], end[inverse]  # per query, [A, O]
    own = 0 if half else center_slot
    if half:
        start[:, 0] = torch.arange(1, num_alive + 1, device=device)
    num_offsets = offsets.shape[0]
    seg_count = (end - start).clamp(min=0)
    per_query = seg_count.sum(1)
    query_end = torch.cumsum(per_query, 0)
    total = int(query_end[-1])

    # one contiguous column per axis: 1-D index_select is the fastest gather on the CPU
    columns = pos.index_select(0, table.order[:num_alive]).t().contiguous()
    periodic = [(axis, length) for axis, (length, wraps) in enumerate(zip(grid.lengths, grid.periodic)) if wraps]
    r2 = radius * radius
    bounds = [0]
    if total > chunk_size:
        marks = torch.arange(chunk_size, total, chunk_size, device=device, dtype=query_end.dtype)
        bounds += (torch.searchsorted(query_end, marks, right=True) + 1).clamp(max=num_alive).tolist()
    bounds.append(num_alive)
    centers, others, dist2s, ranks = [], [], [], []
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b <= a:
            continue
        counts_ab = seg_count[a:b].reshape(-1)
        n_cand = int(query_end[b - 1]) - (int(query_end[a - 1]) if a > 0 else 0)
        if n_cand == 0:
            continue
        seg = torch.repeat_interleave(counts_ab, output_size=n_cand)
        cand = torch.arange(n_cand, device=device)
        other = cand + (start[a:b].reshape(-1) - _exclusive_cumsum(counts_ab)).index_select(0, seg)
        center = torch.repeat_interleave(per_query[a:b], output_size=n_cand) + a
        dist2 = None
        for axis in range(grid.dim):
            col = columns[axis]
            d = col.index_select(0, other) - col.index_select(0, center)
            for wrapped_axis, length in periodic:
                if wrapped_axis == axis:
                    d = minimum_image(d, length)
            dist2 = d * d if dist2 is None else torch.addcmul(dist2, d, d)
        keep = dist2 < r2
        if not half:
            keep &= other != center
        hit = keep.nonzero().squeeze(1)
        c = center.index_select(0, hit)
        centers.append(c)
        others.append(other.index_select(0, hit))
        dist2s.append(dist2.index_select(0, hit))
        if with_rank:
            local_first = _exclusive_cumsum(per_query[a:b])
            rank = hit - local_first[c - a]
            # position of the center itself among its candidates, then skip over it
            self_at = seg_count[c, :own].sum(1) + (c - start[c, own])
            ranks.append(rank - (rank > self_at).to(rank.dtype))
    occupancy = int(counts.max())
    if not centers:
        return _Pairs(empty, empty, pos.new_zeros(0), empty if with_rank else None, num_alive, occupancy)
    return _Pairs(
        torch.cat(centers),
        torch.cat(others),
        torch.cat(dist2s),
        torch.cat(ranks) if with_rank else None,
        num_alive,
        occupancy,
    )


def _rank_in_group(group: Tensor, num_groups: int) -> tuple[Tensor, Tensor]:
    """For ``group`` ascending ``[E]``: (rank of each element in its group, group sizes)."""
    sizes = torch.bincount(group, minlength=num_groups)
    rank = torch.arange(group.shape[0], device=group.device) - _exclusive_cumsum(sizes)[group]
    return rank, sizes


def capped_pairs(table: CellTable, pos: Tensor, radius: float, max_neighbors: int | None, strategy: str,
                 chunk_size: int = DEFAULT_CHUNK) -> tuple[_Pairs, Tensor, Tensor, int]:
    """The compact pairs, capped per center with ``strategy`` if ``max_neighbors`` is given:
    ``(pairs, rank of each pair in its center's list, kept neighbors per center, most found)``."""
    pairs = compact_pairs(table, pos, radius, with_rank=max_neighbors is not None and strategy == "first",
                          chunk_size=chunk_size)
    rank, row_count = _rank_in_group(pairs.center, pairs.num_alive)
    most = int(row_count.max()) if row_count.numel() else 0
    if max_neighbors is None:
        return pairs, rank, row_count, most
    center, other, dist2 = pairs.center, pairs.other, pairs.dist2
    if strategy == "first":
        keep = pairs.rank < max_neighbors
        center, other, dist2 = center[keep], other[keep], dist2[keep]
    else:
        # stable sort by distance, then stable by center: rows ordered by distance, ties in cell order
        by_dist = torch.sort(dist2, stable=True).indices
        by_center = torch.sort(center[by_dist], stable=True).indices
        perm = by_dist[by_center]
        center, other, dist2 = center[perm], other[perm], dist2[perm]
    rank, row_count = _rank_in_group(center, pairs.num_alive)
    keep = rank < max_neighbors
    capped = _Pairs(center[keep], other[keep], dist2[keep], None, pairs.num_alive, pairs.occupancy)
    return capped, rank[keep], row_count.clamp(max=max_neighbors), most


def _neighbors_compact(
    table: CellTable,
    pos: Tensor,
    radius: float,
    width: int,
    max_neighbors: int | None,
    strategy: str,
    chunk_size: int,
) -> Neighbors:
    """Lists of ``width`` slots (with a cap: as wide as the longest capped list, never wider than the cap)."""
    device = pos.device
    num = table.num_particles
    pairs, rank, row_count, most = capped_pairs(table, pos, radius, max_neighbors, strategy, chunk_size)
    center, other = pairs.center, pairs.other
    if max_neighbors is not None:
        width = min(max_neighbors, most)
    if most > width:  # only the pairs that fit (an overflow, reported below)
        fits = rank < width
        center, other, rank = center[fits], other[fits], rank[fits]
    order = table.order
    slot = order.index_select(0, center) * width + rank
    index = torch.arange(num, device=device)[:, None].repeat(1, width)
    mask = torch.zeros(num, width, dtype=torch.bool, device=device)
    index.view(-1).index_copy_(0, slot, order.index_select(0, other))
    mask.view(-1).index_fill_(0, slot, True)
    count = torch.zeros(num, dtype=torch.int64, device=device)
    count[order[: pairs.num_alive]] = row_count.clamp(max=width)
    overflow = max_neighbors is None and most > width
    return Neighbors(
        index,
        mask,
        count,
        torch.tensor(overflow, device=device),
        torch.tensor([most, pairs.occupancy], device=device),
        radius,
        table.grid,
    )


def _neighbors_padded(
    table: CellTable,
    pos: Tensor,
    radius: float,
    capacity: NeighborCapacity,
    max_neighbors: int | None,
    strategy: str,
    budget: int,
) -> Neighbors:
    grid = table.grid
    device = pos.device
    num = table.num_particles
    cap = capacity.cell
    width = capacity.neighbors if max_neighbors is None else max_neighbors
    offsets = grid.offsets(device)
    slots = offsets.shape[0] * cap
    order = table.order
    pos_sorted = pos[order]
    alive = table.keys != SENTINEL_KEY
    start, end = table.ranges(table.cells, table.world, offsets)
    occupancy = (end - start).amax() if num else torch.zeros((), dtype=torch.int64, device=device)
    r2 = radius * radius
    index = torch.arange(num, device=device)[:, None].repeat(1, width)
    mask = torch.zeros(num, width, dtype=torch.bool, device=device)
    count = torch.zeros(num, dtype=torch.int64, device=device)
    most = torch.zeros((), dtype=torch.int64, device=device)
    step = max(1, budget // slots)
    lane = torch.arange(cap, device=device)
    for a in range(0, num, step):
        b = min(num, a + step)
        q = torch.arange(a, b, device=device)
        cand = start[a:b, :, None] + lane
        valid = (lane < (end[a:b] - start[a:b])[..., None]).reshape(b - a, slots)
        cand = cand.reshape(b - a, slots).clamp(max=max(num - 1, 0))
        valid &= (cand != q[:, None]) & alive[a:b, None]
        disp = grid.minimum_image(pos_sorted[cand] - pos_sorted[a:b, None, :])
        d2 = (disp * disp).sum(-1)
        within = valid & (d2 < r2)
        most = torch.maximum(most, within.sum(1).amax())
        if max_neighbors is not None and strategy == "first":
            within &= torch.cumsum(valid, 1) <= max_neighbors
        if max_neighbors is not None and strategy == "nearest":
            key = torch.where(within, d2, torch.full_like(d2, math.inf))
            chosen = torch.sort(key, dim=1, stable=True).indices[:, :width]
            put = torch.gather(within, 1, chosen)
            cols = torch.gather(cand, 1, chosen)
            if chosen.shape[1] < width:
                pad = width - chosen.shape[1]
                put = torch.cat([put, put.new_zeros(b - a, pad)], 1)
                cols = torch.cat([cols, q[:, None].expand(-1, pad)], 1)
            row_index = torch.where(put, order[cols], order[q][:, None])
            row_mask = put
        else:
            slot = torch.cumsum(within, 1) - 1
            put = within & (slot < width)
            row_index = torch.full((b - a, width + 1), -1, dtype=torch.int64, device=device)
            row_index.scatter_(1, torch.where(put, slot, width), order[cand])
            row_index = row_index[:, :width]
            row_mask = row_index >= 0
            row_index = torch.where(row_mask, row_index, order[q][:, None])
        rows = order[a:b]
        index[rows] = row_index
        mask[rows] = row_mask
        count[rows] = row_mask.sum(1)
    overflow = occupancy > cap
    if max_neighbors is None:
        overflow = overflow | (most > width)
    return Neighbors(index, mask, count, overflow, torch.stack([most, occupancy]), radius, grid)


def find_neighbors(
    table: CellTable,
    pos: Tensor,
    radius: float,
    capacity: NeighborCapacity,
    *,
    max_neighbors: int | None = None,
    strategy: Strategy = "nearest",
    method: Method = "auto",
    chunk_size: int = DEFAULT_CHUNK,
    padded_budget: int = DEFAULT_PADDED_BUDGET,
) -> Neighbors:
    """Neighbor lists of fixed width from a cell table (the update step).

    Args:
        table: from :meth:`SpatialHash.build` on the same positions.
        pos: ``[B, N, D]`` or ``[M, D]`` positions.
        radius: search radius (at most ``table.grid.max_radius``); a pair is a neighbor when
            its squared distance, computed in the dtype of ``pos``, is below ``radius**2``.
        capacity: widths from :func:`estimate_capacity` (K is ignored when ``max_neighbors`` is set).
        max_neighbors: None for exact lists, or a cap applied with ``strategy``.
        strategy: ``"first"`` (rdpe's candidate order) or ``"nearest"``; see the module docstring.
        method: ``"compact"``, ``"padded"``, ``"triton"`` (the fused CUDA kernel, same lists as
            padded; dense tables, float32, no cap or ``"first"``), or ``"auto"``: compact on the
            CPU, triton on CUDA where it applies, padded otherwise.
        chunk_size, padded_budget: memory bounds of the two methods (candidates per chunk).
    """
    check_cap(max_neighbors, strategy)
    table.grid.check_radius(radius)
    flat = pos.reshape(-1, pos.shape[-1])
    if flat.shape[0] != table.num_particles:
        raise ValueError(f"pos: expected {table.num_particles} particles (the table's), got {flat.shape[0]}")
    if method == "auto":
        if flat.device.type == "cpu":
            method = "compact"
        else:
            method = "triton" if _triton_applies(table, flat, max_neighbors, strategy) else "padded"
    if method == "triton":
        if not _triton_applies(table, flat, max_neighbors, strategy):
            raise ValueError("method: 'triton' needs CUDA with Triton, a dense table, float32 positions and no cap or 'first'")
        return _neighbors_triton(table, flat, radius, capacity, max_neighbors)
    if method == "compact":
        return _neighbors_compact(table, flat, radius, capacity.neighbors, max_neighbors, strategy, chunk_size)
    if method == "padded":
        return _neighbors_padded(table, flat, radius, capacity, max_neighbors, strategy, padded_budget)
    raise ValueError(f"method: expected 'auto', 'compact', 'padded' or 'triton', got {method!r}")


def _triton_applies(table: CellTable, pos: Tensor, max_neighbors: int | None, strategy: str) -> bool:
    from . import triton_neighbors  # noqa: PLC0415

    return (triton_neighbors.available(pos.device) and table.start is not None and pos.dtype == torch.float32
            and (max_neighbors is None or strategy == "first"))


def _neighbors_triton(table: CellTable, pos: Tensor, radius: float, capacity: NeighborCapacity,
                      max_neighbors: int | None) -> Neighbors:
    from .triton_neighbors import neighbors_triton  # noqa: PLC0415

    width = capacity.neighbors if max_neighbors is None else max_neighbors
    index, mask, found = neighbors_triton(table, pos, radius, width, max_neighbors)
    most = found.amax().to(torch.int64) if found.numel() else torch.zeros((), dtype=torch.int64, device=pos.device)
    occupancy = (table.end - table.start).amax() if table.end.numel() else torch.zeros_like(most)
    overflow = most > width if max_neighbors is None else torch.zeros((), dtype=torch.bool, device=pos.device)
    count = mask.sum(1)
    return Neighbors(index, mask, count, overflow, torch.stack([most, occupancy.to(torch.int64)]), radius, table.grid)


@dataclass(frozen=True)
class NeighborPlan:
    """How a step finds neighbor lists: fixed for one compiled or captured step.

    Attributes:
        grid: the hash grid (cells at least ``radius`` wide).
        radius: the search radius, the largest radius of the step's neighbor rules.
        capacity: list widths for padded lists (None where only exact edge lists are used).
        method: how padded lists are built: ``"compact"``, ``"padded"`` or ``"triton"``.
        max_neighbors, strategy: an optional cap on the lists (see :func:`find_neighbors`).
    """

    grid: Grid
    radius: float
    capacity: NeighborCapacity | None = None
    method: str = "padded"
    max_neighbors: int | None = None
    strategy: str = "nearest"

    def lists(self, table: CellTable, pos: Tensor) -> Neighbors:
        """The padded :class:`Neighbors` of ``pos`` at the search radius."""
        if self.capacity is None:
            raise RuntimeError("NeighborPlan.lists: no capacity allocated")
        return find_neighbors(table, pos, self.radius, self.capacity, max_neighbors=self.max_neighbors,
                              strategy=self.strategy, method=self.method)


def round_capacity(needed: int, slack: float = 1.25, multiple: int = 8) -> int:
    """A capacity above ``needed`` with headroom ``slack``, rounded up to ``multiple``."""
    want = max(1, math.ceil(needed * slack))
    return -(-want // multiple) * multiple


def estimate_capacity(
    table: CellTable, pos: Tensor, radius: float, *, slack: float = 1.25, multiple: int = 8
) -> NeighborCapacity:
    """Capacities that hold the current lists with headroom (the allocate step; syncs with the host)."""
    flat = pos.reshape(-1, pos.shape[-1])
    pairs = compact_pairs(table, flat, radius)
    _, sizes = _rank_in_group(pairs.center, pairs.num_alive)
    most = int(sizes.max()) if sizes.numel() else 0
    return NeighborCapacity(round_capacity(most, slack, multiple), round_capacity(pairs.occupancy, slack, multiple))


class NeighborSearch:
    """Neighbor lists that are always complete: allocate once, update, re-allocate on overflow.

    Each call builds the cell table, fills fixed-width lists and checks the overflow flag
    (one host synchronization per call); on overflow it grows the capacity and repeats, so the
    result is never truncated. Use :func:`find_neighbors` with a fixed capacity where no
    synchronization may happen (compiled or captured steps) and handle ``overflow`` yourself.

    Args:
        grid: cells at least ``radius`` wide.
        radius: search radius.
        num_worlds: B.
        max_neighbors, strategy: an optional cap (see :func:`find_neighbors`).
        method, table: see :func:`find_neighbors` and :class:`SpatialHash`.
        slack: headroom factor when (re-)allocating.
        skin: a Verlet skin (scene units, >= 0): the grid must serve ``radius + skin``, and the
            step's tables come from ``tables`` (:class:`~.skin.SkinTables`: reused while no
            particle moved ``skin / 2``; ``tables.builds`` and ``tables.reuses`` count them).
    """

    def __init__(
        self,
        grid: Grid,
        radius: float,
        num_worlds: int = 1,
        *,
        max_neighbors: int | None = None,
        strategy: Strategy = "nearest",
        method: Method = "auto",
        table: TableKind = "auto",
        slack: float = 1.25,
        skin: float = 0.0,
    ) -> None:
        self.skin = check_skin(skin)
        grid.check_radius(radius + self.skin)
        check_cap(max_neighbors, strategy)
        self.hash = SpatialHash(grid, num_worlds, table)
        self.tables = SkinTables(self.hash, self.skin)
        self.radius = float(radius)
        self.max_neighbors = max_neighbors
        self.strategy = strategy
        self.method = method
        self.slack = slack
        self.capacity: NeighborCapacity | None = None
        self.reallocations = 0
        self.pending_overflow: Tensor | None = None
        self.pending_needed: Tensor | None = None

    @property
    def grid(self) -> Grid:
        return self.hash.grid

    def __call__(
        self, pos: Tensor, alive: Tensor | None = None, world: Tensor | None = None, *, check: bool = True
    ) -> Neighbors:
        """Neighbor lists of ``pos``.

        With ``check`` (default) the result is always complete. With ``check=False`` nothing
        synchronizes with the host (after the first call, which allocates): the lists use the
        current capacity and an overflow is only recorded in ``pending_overflow``; call
        :meth:`resolve_pending` later and redo the work if it returns True.
        """
        table = self.hash.build(pos, alive, world)
        if self.capacity is None:
            self.capacity = estimate_capacity(table, pos, self.radius, slack=self.slack)
        while True:
            nbrs = find_neighbors(
                table, pos, self.radius, self.capacity,
                max_neighbors=self.max_neighbors, strategy=self.strategy, method=self.method,
            )
            if not check:
                self._record(nbrs)
                return nbrs
            if not bool(nbrs.overflow):
                return nbrs
            self.grow(nbrs.needed)

    def record(self, overflow: Tensor, needed: Tensor) -> None:
        """Remember an unchecked overflow flag and the capacity it needed (no host sync)."""
        if self.pending_overflow is None:
            self.pending_overflow, self.pending_needed = overflow, needed
        else:
            self.pending_overflow = self.pending_overflow | overflow
            self.pending_needed = torch.maximum(self.pending_needed, needed)

    def _record(self, nbrs: Neighbors) -> None:
        self.record(nbrs.overflow, nbrs.needed)

    def grow(self, needed: Tensor | tuple[int, int]) -> None:
        """Grow the capacity to hold ``needed`` (neighbors, cell) with the search's slack."""
        self.capacity = (self.capacity or NeighborCapacity(0, 1)).grown(needed, self.slack)
        self.reallocations += 1

    def allocate(self, table: CellTable, pos: Tensor) -> NeighborCapacity:
        """The capacity, estimated from ``pos`` on first use (one host sync)."""
        if self.capacity is None:
            self.capacity = estimate_capacity(table, pos, self.radius, slack=self.slack)
        return self.capacity

    def plan(self, method: str) -> "NeighborPlan":
        """The search as a :class:`NeighborPlan` whose dense lists are built with ``method``."""
        return NeighborPlan(self.grid, self.radius, self.capacity, method, self.max_neighbors, self.strategy)

    def resolve_pending(self) -> bool:
        """Whether an unchecked call since the last resolve overflowed (one host sync); if so,
        the capacity has been grown to what those calls needed."""
        overflowed = self.pending_overflow is not None and bool(self.pending_overflow)
        if overflowed:
            self.grow(self.pending_needed)
        self.pending_overflow = self.pending_needed = None
        return overflowed
