"""A Verlet skin for the cell table: reuse the last table while no particle has moved half the skin.

A :class:`~.cells.CellTable` built at positions ``x0`` on cells at least ``r + skin`` wide stays
exact for a search radius ``r`` while every particle has moved less than ``skin / 2`` since
``x0``: two particles closer than ``r`` now were closer than ``r + skin`` at ``x0``, so their
cells of ``x0`` are at most one apart and the 3^D-cell search around a particle's cell of
``x0`` still meets every neighbor. Every reader of the table tests *current* distances (it
reads current positions through ``table.order``); what must know that a table is stale is a
test on the cells' boxes, which reads ``table.margin`` (the largest distance a particle has
moved since the build, measured by the check: the C pair kernel widens its cell test by it,
the compiled list loop skips the test where it is not 0).

:class:`SkinTables` decides per step, with one host synchronization: the largest displacement
since the build (minimum image on periodic axes, Euclidean over the axes, alive particles only,
float64) below ``skin / 2`` and the same alive mask: the old table; otherwise a new one. Where
the step may not synchronize (inside ``torch.compile`` tracing or a CUDA-graph capture) it
builds a table every call and keeps nothing. The test is made for whatever positions it is
given, so a reused table is exact for them; :meth:`SkinTables.invalidate` (new state, reset)
only drops the reference early.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from torch import Tensor

from .cells import CellTable, SpatialHash


def check_skin(skin: float) -> float:
    """``skin`` as a float, or a ``ValueError`` naming it (a finite number >= 0 in scene units)."""
    if isinstance(skin, bool) or not isinstance(skin, (int, float)) or not math.isfinite(skin) or skin < 0:
        raise ValueError(f"skin: expected a non-negative finite number (scene units), got {skin!r}")
    return float(skin)


def may_synchronize() -> bool:
    """Whether the caller may read a value back to the host (not while tracing or capturing)."""
    if torch.compiler.is_compiling():
        return False
    return not (torch.cuda.is_available() and torch.cuda.is_current_stream_capturing())


class SkinTables:
    """Cell tables of one :class:`SpatialHash`, reused while no particle moved ``skin / 2``.

    Args:
        hashing: the hash, whose grid must have cells at least ``radius + skin`` wide.
        skin: the skin (scene units, >= 0); 0 builds a table every call (no check, no sync).

    Attributes:
        builds: tables built by :meth:`table` (with a skin), reuses: calls that returned the last one.
    """

    def __init__(self, hashing: SpatialHash, skin: float) -> None:
        self.hash = hashing
        self.skin = check_skin(skin)
        self.builds = 0
        self.reuses = 0
        self.invalidate()

    @property
    def kept(self) -> CellTable | None:
        """The table kept from the last build (None: the next call builds one)."""
        return self._table

    def invalidate(self) -> None:
        """Forget the last table: the next call builds one (a new state, a reset)."""
        self._table: CellTable | None = None
        self._pos: Tensor | None = None
        self._alive: Tensor | None = None

    def table(self, pos: Tensor, alive: Tensor | None = None) -> CellTable:
        """The cell table for ``pos`` ``[B, N, D]`` and ``alive`` ``[B, N]`` (see the module docstring)."""
        if self.skin == 0 or not may_synchronize():
            return self.hash.build(pos, alive)
        most = self.kept_move(pos, alive) if self._table is not None else None
        if most is not None:
            self.reuses += 1
            return dataclasses.replace(self._table, margin=most) if most > 0 else self._table
        table = self.hash.build(pos, alive)
        self._table, self._pos = table, pos.detach().clone()
        self._alive = None if alive is None else alive.clone()
        self.builds += 1
        return table

    def largest_move(self, pos: Tensor, alive: Tensor | None = None) -> Tensor:
        """``[]`` float64: the largest displacement of an alive particle since the last build
        (minimum image on periodic axes); NaN where a position is not finite."""
        ref = self._pos
        wide = torch.float64 if pos.device.type != "mps" else pos.dtype
        disp = self.hash.grid.minimum_image(pos.detach().to(wide) - ref.to(wide))
        d2 = (disp * disp).sum(-1)
        if alive is not None:
            d2 = torch.where(alive, d2, torch.zeros((), dtype=d2.dtype, device=d2.device))
        return d2.amax().sqrt() if d2.numel() else d2.new_zeros(())

    def kept_move(self, pos: Tensor, alive: Tensor | None) -> float | None:
        """The largest move since the last build if the last table serves ``pos`` and ``alive``
        exactly (under half the skin, the same alive mask), else None (one host sync)."""
        ref = self._pos
        if ref is None or pos.shape != ref.shape or pos.dtype != ref.dtype or pos.device != ref.device:
            return None
        if (alive is None) != (self._alive is None):
            return None
        moved = self.largest_move(pos, alive)
        changed = (alive != self._alive).any().to(moved.dtype) if alive is not None else torch.zeros_like(moved)
        most, births = torch.stack([moved, changed]).tolist()
        return most if births == 0 and most < self.skin / 2 else None  # NaN compares False: a rebuild
