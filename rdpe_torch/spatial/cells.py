"""Sorting particles into cells: Morton keys, one stable sort, and the cell table.

Every particle of every world gets the key ``world << (D * bits) | morton(cell)``, so a single
``torch.sort(stable=True)`` orders all worlds at once and the particles of one cell form one
contiguous run of the sorted order (in ascending particle index, by stability). A cell's run is
found with ``torch.searchsorted`` on the sorted keys. Two table layouts answer "where is the run
of cell c":

* **dense**: the start and end of every cell of every world, ``2 * B * prod(shape)`` int64,
  built by one ``searchsorted`` of all cell keys (on the CPU by a count per cell and a prefix
  sum, the same table); a lookup is an index computation and a gather.
* **sparse**: nothing is stored beyond the sorted keys; each lookup is a ``searchsorted``.

``table="auto"`` takes dense while the table holds at most ``max(2**16, 8 * M)`` cells
(M = particles of all worlds), sparse beyond, so memory stays proportional to the particles
however large the region is. Dead particles get a sentinel key that sorts after every real key
and is never looked up: they belong to no cell.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from ..constants import constant

from .grid import Grid
from .morton import morton_encode
from .recent import Recent

SENTINEL_KEY = 1 << 62
"""Key of dead particles: above every real key (real keys use at most 62 bits)."""

TableKind = Literal["auto", "dense", "sparse"]


@dataclass(frozen=True)
class CellTable:
    """Particles of all worlds sorted by cell. Built once per step by :meth:`SpatialHash.build`.

    Attributes:
        grid: the grid the table was built on.
        num_worlds: B, the number of worlds sharing the table.
        order: ``[M]`` int64, sorted position -> flat particle index (``world * N + n``).
        keys: ``[M]`` int64 sorted keys; dead particles hold :data:`SENTINEL_KEY` and come last.
        cells: ``[M, D]`` int64 cell coordinates of the sorted particles.
        world: ``[M]`` int64 world of the sorted particles.
        start, end: dense layout only, ``[B * prod(shape)]`` int64 run of each cell
            (world-major, then ``x + nx * (y + ny * z)``); ``None`` for the sparse layout.
        margin: how far (scene units) a particle has moved at most since the table was built
            (0: built at the positions it is read with; a table kept by :class:`~.skin.SkinTables`
            carries the largest move, under half the skin). A test on the cells' boxes must
            widen itself by it.
    """

    grid: Grid
    num_worlds: int
    order: Tensor
    keys: Tensor
    cells: Tensor
    world: Tensor
    start: Tensor | None
    end: Tensor | None
    margin: float = 0.0

    @property
    def num_particles(self) -> int:
        """M, the particles of all worlds (alive or not)."""
        return self.order.shape[0]

    @property
    def key_shift(self) -> int:
        return self.grid.dim * self.grid.morton_bits

    def ranges(self, cells: Tensor, world: Tensor, offsets: Tensor) -> tuple[Tensor, Tensor]:
        """Runs ``[start, end)`` in sorted order of the cells at ``cells + offsets``.

        Args:
            cells: ``[Q, D]`` int64 query cells.
            world: ``[Q]`` int64 world of each query.
            offsets: ``[O, D]`` int64 offsets (from :meth:`Grid.offsets`).

        Returns:
            ``start, end``, each ``[Q, O]`` int64. Cells outside an open axis give empty runs.
        """
        grid = self.grid
        shape = constant(grid.shape, torch.int64, cells.device)
        nb = cells[:, None, :] + offsets[None, :, :]
        inside = torch.ones(nb.shape[:2], dtype=torch.bool, device=cells.device)
        if any(grid.periodic):
            nb = torch.where(constant(grid.periodic, torch.bool, cells.device), torch.remainder(nb, shape), nb)
        if not all(grid.periodic):
            inside = ((nb >= 0) & (nb < shape)).all(-1)
            nb = torch.minimum(nb.clamp(min=0), shape - 1)
        if self.start is not None:
            stride = [1]
            for n in grid.shape[:-1]:
                stride.append(stride[-1] * n)
            lin = (nb * constant(stride, torch.int64, cells.device)).sum(-1)
            slot = world[:, None] * grid.num_cells + lin
            start = self.start[slot]
            end = self.end[slot]
        else:
            key = (world[:, None] << self.key_shift) | morton_encode(nb)
            start = torch.searchsorted(self.keys, key)
            end = torch.searchsorted(self.keys, key, right=True)
        end = torch.where(inside, end, start)
        return start, end


class SpatialHash:
    """Sorts the particles of B worlds into the cells of one :class:`Grid`.

    Args:
        grid: the cells.
        num_worlds: B, worlds whose particles share one sort (their keys differ in the high bits).
        table: cell-table layout, ``"dense"``, ``"sparse"`` or ``"auto"`` (see the module docstring).
    """

    def __init__(self, grid: Grid, num_worlds: int = 1, table: TableKind = "auto") -> None:
        if not isinstance(grid, Grid):
            raise TypeError(f"grid: expected a Grid, got {type(grid).__name__}")
        if not (isinstance(num_worlds, int) and num_worlds >= 1):
            raise ValueError(f"num_worlds: expected a positive int, got {num_worlds!r}")
        if table not in ("auto", "dense", "sparse"):
            raise ValueError(f"table: expected 'auto', 'dense' or 'sparse', got {table!r}")
        grid.check_morton()
        world_bits = (num_worlds - 1).bit_length()
        cell_bits = grid.dim * grid.morton_bits
        if cell_bits + world_bits > 62:
            raise ValueError(
                f"grid: {grid.shape} cells need {cell_bits} key bits and {num_worlds} worlds need "
                f"{world_bits}, more than the 62 of an int64 key; use larger cells or fewer worlds"
            )
        self.grid = grid
        self.num_worlds = num_worlds
        self.table = table
        self._all_keys: dict[torch.device, Tensor] = {}
        self._ranks: dict[torch.device, Tensor] = {}

    def uses_dense(self, num_particles: int) -> bool:
        """Whether :meth:`build` takes the dense layout for ``num_particles`` particles."""
        if self.table != "auto":
            return self.table == "dense"
        return self.num_worlds * self.grid.num_cells <= max(1 << 16, 8 * num_particles)

    def _cell_keys(self, device: torch.device) -> Tensor:
        """Keys of every cell of every world, world-major, then ``x + nx * (y + ny * z)``."""
        keys = self._all_keys.get(device)
        if keys is None:
            grid = self.grid
            axes = [torch.arange(n, dtype=torch.int64, device=device) for n in grid.shape]
            coords = torch.stack(torch.meshgrid(*reversed(axes), indexing="ij")[::-1], dim=-1)
            morton = morton_encode(coords.reshape(-1, grid.dim))
            worlds = torch.arange(self.num_worlds, dtype=torch.int64, device=device)
            keys = ((worlds[:, None] << (grid.dim * grid.morton_bits)) | morton[None, :]).reshape(-1)
            self._all_keys[device] = keys
        return keys

    def _dense_runs(self, keys: Tensor, cells: Tensor, world: Tensor, alive: Tensor | None) -> tuple[Tensor, Tensor]:
        """The dense table: ``(start, end)`` of every cell of every world in the sorted ``keys``.

        On the CPU a count per cell and a prefix sum in key order (linear in cells + particles);
        elsewhere one ``searchsorted`` of all cell keys (no atomics, no host synchronization).
        Both give the same table."""
        all_keys = self._cell_keys(keys.device)
        if keys.device.type != "cpu":
            return torch.searchsorted(keys, all_keys), torch.searchsorted(keys, all_keys, right=True)
        grid = self.grid
        linear = torch.zeros_like(world)
        for axis in reversed(range(grid.dim)):
            linear = linear * grid.shape[axis] + cells[:, axis]
        linear = world * grid.num_cells + linear
        num = all_keys.shape[0]
        if alive is not None:
            linear = torch.where(alive.reshape(-1), linear, torch.full_like(linear, num))  # one bucket past the end
        counts = torch.bincount(linear, minlength=num + 1)[:num]
        rank = self._key_rank(keys.device)  # cells in key order
        in_key_order = counts.index_select(0, rank)
        ends = torch.cumsum(in_key_order, 0)
        start, end = torch.empty_like(ends), torch.empty_like(ends)
        start[rank], end[rank] = ends - in_key_order, ends
        return start, end

    def _key_rank(self, device: torch.device) -> Tensor:
        """The cells (indices into :meth:`_cell_keys`) in ascending key order."""
        rank = self._ranks.get(device)
        if rank is None:
            rank = self._ranks[device] = torch.argsort(self._cell_keys(device))
        return rank

    def build(self, pos: Tensor, alive: Tensor | None = None, world: Tensor | None = None) -> CellTable:
        """Sort particles into cells.

        Args:
            pos: ``[B, N, D]`` positions of B worlds, or ``[M, D]`` flat positions with ``world``.
            alive: optional bool mask (``[B, N]`` or ``[M]``); dead particles belong to no cell.
            world: ``[M]`` int64 world ids for flat positions (any order); default all 0.
                Must be in ``[0, num_worlds)``; out-of-range ids are not checked here.

        Returns:
            The :class:`CellTable`. No host synchronization happens here. On the CPU the last
            two tables are kept and returned again for bitwise-equal inputs (:mod:`.recent`):
            a state hashed twice (the step and a reward's neighbor count, the step and its edge
            lists) is sorted once. Treat the table as read-only.
        """
        grid = self.grid
        if pos.dim() == 3:
            if pos.shape[0] != self.num_worlds:
                raise ValueError(f"pos: expected {self.num_worlds} worlds, got shape {tuple(pos.shape)}")
            if world is not None:
                raise ValueError("world: only for flat [M, D] positions; [B, N, D] positions imply it")
            num_per_world = pos.shape[1]
            flat = pos.reshape(-1, pos.shape[-1])
            world = torch.arange(self.num_worlds, device=pos.device).repeat_interleave(num_per_world)
        elif pos.dim() == 2:
            flat = pos
            if world is None:
                if self.num_worlds != 1:
                    raise ValueError("world: required for flat positions when num_worlds > 1")
                world = torch.zeros(flat.shape[0], dtype=torch.int64, device=pos.device)
            elif world.shape != (flat.shape[0],):
                raise ValueError(f"world: expected shape ({flat.shape[0]},), got {tuple(world.shape)}")
            world = world.to(torch.int64)
        else:
            raise ValueError(f"pos: expected [B, N, D] or [M, D], got shape {tuple(pos.shape)}")
        if flat.shape[-1] != grid.dim:
            raise ValueError(f"pos: expected {grid.dim} coordinates per particle, got {flat.shape[-1]}")

        options = (grid, self.num_worlds, self.table)
        inputs = (flat, world, None if alive is None else alive.reshape(-1))
        found = _recent_tables.get(options, inputs)
        if found is not None:
            return found
        table = self._build(flat, world, alive)
        _recent_tables.put(options, inputs, table, table.num_particles)
        return table

    def _build(self, flat: Tensor, world: Tensor, alive: Tensor | None) -> CellTable:
        grid = self.grid
        cells = grid.cell_coords(flat)
        keys = (world << (grid.dim * grid.morton_bits)) | morton_encode(cells)
        if alive is not None:
            keys = torch.where(alive.reshape(-1), keys, torch.full_like(keys, SENTINEL_KEY))
        keys, order = torch.sort(keys, stable=True)
        start = end = None
        if self.uses_dense(flat.shape[0]):
            start, end = self._dense_runs(keys, cells, world, alive)
        return CellTable(grid, self.num_worlds, order, keys, cells[order], world[order], start, end)


_recent_tables = Recent(size=2)
"""The last tables built on the CPU, by hashes of any instance (see :meth:`SpatialHash.build`)."""

_SHARED: dict[tuple, SpatialHash] = {}


def shared_hash(grid: Grid, num_worlds: int = 1, table: TableKind = "auto") -> SpatialHash:
    """A :class:`SpatialHash` kept per ``(grid, num_worlds, table)`` (its cell keys and their
    order are made once), for callers that are handed a grid each call rather than a hash."""
    key = (grid, num_worlds, table)
    hashing = _SHARED.get(key)
    if hashing is None:
        if len(_SHARED) >= 16:
            _SHARED.pop(next(iter(_SHARED)))
        hashing = _SHARED[key] = SpatialHash(grid, num_worlds, table)
    return hashing
