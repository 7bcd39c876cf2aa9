"""The uniform grid of cells that the spatial hash sorts particles into.

A :class:`Grid` is pure geometry: where the cells are, how large they are, and which axes wrap.
It knows nothing about particles. Cell coordinates are computed in float64 whatever the dtype
of the positions, and every cell is made slightly larger than the search radius
(:data:`CELL_MARGIN`), so that a pair whose distance rounds below the radius can never be two
cells apart: the 3^D-cell search stays exact under floating-point rounding.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from ..constants import constant

from .geometry import minimum_image
from .morton import MAX_BITS

CELL_MARGIN = 1e-6
"""Relative amount by which a cell exceeds the search radius it was built for."""


def _per_axis(value, dim: int, name: str) -> tuple[float, ...]:
    if isinstance(value, Tensor):
        value = value.detach().cpu().reshape(-1).tolist()
    if isinstance(value, (int, float)):
        return (float(value),) * dim
    values = tuple(float(v) for v in value)
    if len(values) == 1:
        return values * dim
    if len(values) != dim:
        raise ValueError(f"{name}: expected a number or {dim} values (one per axis), got {len(values)}")
    return values


@dataclass(frozen=True)
class Grid:
    """Cells of a D-dimensional uniform grid (D = 2 or 3).

    Attributes:
        origin: lower corner of cell ``(0, ..., 0)`` per axis, in scene units.
        cell_size: edge length of a cell per axis, in scene units.
        shape: number of cells per axis.
        periodic: per axis, whether the axis wraps. A periodic axis spans exactly
            ``[origin, origin + shape * cell_size)``; positions outside it are wrapped.
            On an open axis, positions outside the grid are clamped into the edge cells,
            which keeps the search exact (clamping is monotone) at the cost of larger edge cells.
    """

    origin: tuple[float, ...]
    cell_size: tuple[float, ...]
    shape: tuple[int, ...]
    periodic: tuple[bool, ...]

    def __post_init__(self) -> None:
        dim = len(self.origin)
        if dim not in (2, 3):
            raise ValueError(f"origin: expected 2 or 3 axes, got {dim}")
        for name in ("cell_size", "shape", "periodic"):
            if len(getattr(self, name)) != dim:
                raise ValueError(f"{name}: expected {dim} values, got {len(getattr(self, name))}")
        if not all(math.isfinite(c) and c > 0 for c in self.cell_size):
            raise ValueError(f"cell_size: expected positive finite values, got {self.cell_size}")
        if not all(math.isfinite(o) for o in self.origin):
            raise ValueError(f"origin: expected finite values, got {self.origin}")
        if not all(int(s) >= 1 for s in self.shape):
            raise ValueError(f"shape: expected at least one cell per axis, got {self.shape}")

    def check_morton(self) -> None:
        """Raise a clear error if the cells do not fit a Morton key (the spatial hash needs one;
        the run-based pair lists of :func:`radius_graph` do not)."""
        if max(self.shape) > 2 ** MAX_BITS[self.dim]:
            raise ValueError(
                f"shape: {self.shape} cells exceed the {MAX_BITS[self.dim]} bits per axis of a {self.dim}D "
                f"Morton key; use a larger cell size (Simulation(cell_size=...)) or a smaller region"
            )

    # ------------------------------------------------------------------ construction
    @classmethod
    def covering(
        cls,
        radius: float,
        lower: float | Sequence[float],
        upper: float | Sequence[float],
        *,
        periodic: bool | Sequence[bool] = False,
        cell_size: float | Sequence[float] | None = None,
        dim: int | None = None,
    ) -> "Grid":
        """A grid for exact searches up to ``radius`` over the box ``[lower, upper]``.

        Args:
            radius: the largest search radius the grid must serve (scene units, > 0).
            lower, upper: the box corners, a number (all axes) or one value per axis.
            periodic: per axis (or one flag for all), whether the axis wraps with period
                ``upper - lower``. The radius must not exceed half the period.
            cell_size: requested cell edge (defaults to ``radius``). It must be at least
                ``radius``: a smaller cell would miss neighbors two cells away.
            dim: the dimension when ``lower`` and ``upper`` are numbers.
        """
        if not (isinstance(radius, (int, float)) and math.isfinite(radius) and radius > 0):
            raise ValueError(f"radius: expected a positive finite number, got {radius!r}")
        if dim is None:
            dim = next((len(v) for v in (lower, upper) if not isinstance(v, (int, float))), None)
            if dim is None:
                raise ValueError("dim: required when lower and upper are both numbers")
        lo = _per_axis(lower, dim, "lower")
        hi = _per_axis(upper, dim, "upper")
        wrap = (bool(periodic),) * dim if isinstance(periodic, bool) else tuple(bool(p) for p in periodic)
        if len(wrap) != dim:
            raise ValueError(f"periodic: expected one flag or {dim} flags, got {len(wrap)}")
        cell = _per_axis(radius if cell_size is None else cell_size, dim, "cell_size")
        for axis in range(dim):
            if not (math.isfinite(lo[axis]) and math.isfinite(hi[axis])):
                raise ValueError(f"lower/upper: expected finite bounds, got [{lo[axis]}, {hi[axis]}] on axis {axis}")
            if hi[axis] < lo[axis]:
                raise ValueError(f"upper: {hi[axis]} is below lower {lo[axis]} on axis {axis}")
            if cell[axis] < radius:
                raise ValueError(
                    f"cell_size: {cell[axis]} on axis {axis} is smaller than the search radius {radius}; "
                    f"neighbors two cells away would be missed (rdpe misses them silently). "
                    f"Use cell_size >= {radius}"
                )
        min_cell = radius * (1.0 + CELL_MARGIN)
        sizes, shape = [], []
        for axis in range(dim):
            extent = hi[axis] - lo[axis]
            want = max(cell[axis], min_cell)
            if wrap[axis]:
                if not extent > 0:
                    raise ValueError(f"lower/upper: periodic axis {axis} needs upper > lower")
                if radius > extent / 2:
                    raise ValueError(
                        f"radius: {radius} exceeds half the periodic length {extent} of axis {axis}; "
                        f"the minimum-image convention would no longer give one image per pair"
                    )
                n = max(1, math.floor(extent / want))
                while n > 1 and extent / n / (1.0 + CELL_MARGIN) < radius:  # rounding: serve radius exactly
                    n -= 1
                sizes.append(extent / n)
            else:
                while want / (1.0 + CELL_MARGIN) < radius:  # rounding: max_radius must not fall below radius
                    want = math.nextafter(want, math.inf)
                n = max(1, math.ceil(extent / want))
                sizes.append(want)
            shape.append(int(n))
        return cls(tuple(lo), tuple(sizes), tuple(shape), wrap)

    @classmethod
    def around(
        cls,
        pos: Tensor,
        radius: float,
        *,
        box: Sequence[float] | Tensor | None = None,
        cell_size: float | Sequence[float] | None = None,
    ) -> "Grid":
        """A grid fitted to the points ``pos`` ``[..., D]`` (one host sync for their bounds, none
        when every axis is periodic).

        ``box`` gives per-axis periods of a box spanning ``[0, L)``; an axis whose length is
        ``inf`` (or 0) is open. Open axes span the points' range.
        """
        dim = pos.shape[-1]
        periodic = [False] * dim
        lengths = _per_axis(box, dim, "box") if box is not None else [math.inf] * dim
        for axis, length in enumerate(lengths):
            if math.isfinite(length) and length > 0:
                periodic[axis] = True
            elif not (length == 0 or length == math.inf):
                raise ValueError(f"box: expected positive lengths (inf or 0 for open axes), got {lengths}")
        flat = pos.detach().reshape(-1, dim)
        if flat.shape[0] > 0 and not all(periodic):
            lo = flat.amin(0).double().cpu().tolist()
            hi = flat.amax(0).double().cpu().tolist()
        else:
            lo, hi = [0.0] * dim, [0.0] * dim
        for axis in range(dim):
            if periodic[axis]:
                lo[axis], hi[axis] = 0.0, lengths[axis]
        return cls.covering(radius, lo, hi, periodic=periodic, cell_size=cell_size, dim=dim)

    # ------------------------------------------------------------------ properties
    @property
    def dim(self) -> int:
        return len(self.origin)

    @property
    def num_cells(self) -> int:
        return math.prod(self.shape)

    @property
    def morton_bits(self) -> int:
        """Bits per axis of the Morton code of a cell coordinate."""
        return max(1, max(int(s - 1).bit_length() for s in self.shape))

    @property
    def max_radius(self) -> float:
        """The largest search radius for which the 3^D-cell search is exact."""
        limit = min(self.cell_size) / (1.0 + CELL_MARGIN)
        for axis in range(self.dim):
            if self.periodic[axis]:
                limit = min(limit, self.shape[axis] * self.cell_size[axis] / 2)
        return limit

    @property
    def lengths(self) -> tuple[float, ...]:
        """Extent of the grid per axis (the period on periodic axes)."""
        return tuple(n * c for n, c in zip(self.shape, self.cell_size))

    @property
    def half_shell_ok(self) -> bool:
        """Whether the half-shell of offsets lists every pair once (fails on a periodic axis of two cells)."""
        return not any(p and n == 2 for p, n in zip(self.periodic, self.shape))

    def check_radius(self, radius: float) -> None:
        """Raise a ``ValueError`` naming ``radius`` if this grid cannot serve it exactly."""
        if not (math.isfinite(radius) and radius > 0):
            raise ValueError(f"radius: expected a positive finite number, got {radius!r}")
        if radius > self.max_radius:
            raise ValueError(
                f"radius: {radius} exceeds what this grid serves exactly ({self.max_radius:.6g}: "
                f"cell sizes {self.cell_size}, periodic {self.periodic}); build the grid for this radius"
            )

    # ------------------------------------------------------------------ geometry
    def cell_coords(self, pos: Tensor) -> Tensor:
        """Integer cell coordinates ``[..., D]`` (int64) of positions ``[..., D]``.

        Open axes clamp into ``[0, shape - 1]``; periodic axes wrap. Computed in float64.
        """
        origin = constant(self.origin, torch.float64, pos.device)
        cell = constant(self.cell_size, torch.float64, pos.device)
        u = torch.floor((pos.to(torch.float64) - origin) / cell)
        shape = constant(self.shape, torch.float64, pos.device)
        if any(self.periodic):
            wrapped = torch.remainder(u, shape)
            periodic = constant(self.periodic, torch.bool, pos.device)
            u = torch.where(periodic, wrapped, u)
        u = torch.minimum(torch.clamp(u, min=0.0), shape - 1)
        return u.to(torch.int64)

    def offsets(self, device: torch.device | str | None = None) -> Tensor:
        """Cell offsets ``[O, D]`` (int64) to visit around a cell: 3^D, fewer on tiny periodic axes.

        Order is rdpe's: the last axis outermost, the first axis (x) innermost, each -1, 0, +1.
        On a periodic axis of one cell only 0 is kept; of two cells, -1 and 0 (+1 is the same cell).
        """
        per_axis = []
        for n, wraps in zip(self.shape, self.periodic):
            if wraps and n == 1:
                per_axis.append((0,))
            elif wraps and n == 2:
                per_axis.append((-1, 0))
            else:
                per_axis.append((-1, 0, 1))
        rows = [tuple(reversed(combo)) for combo in itertools.product(*reversed(per_axis))]
        return constant(rows, torch.int64, device)

    def minimum_image(self, disp: Tensor) -> Tensor:
        """Displacements ``[..., D]`` mapped to their nearest periodic image (open axes unchanged)."""
        if not any(self.periodic):
            return disp
        lengths = constant([length if wraps else 1.0 for length, wraps in zip(self.lengths, self.periodic)],
                           disp.dtype, disp.device)
        return torch.where(constant(self.periodic, torch.bool, disp.device), minimum_image(disp, lengths), disp)

    def wrap(self, pos: Tensor) -> Tensor:
        """Positions ``[..., D]`` with periodic axes mapped into ``[origin, origin + length)``."""
        if not any(self.periodic):
            return pos
        origin = constant(self.origin, pos.dtype, pos.device)
        lengths = constant(self.lengths, pos.dtype, pos.device)
        wrapped = origin + torch.remainder(pos - origin, lengths)
        # remainder can round up to exactly `lengths` for tiny negative inputs
        wrapped = torch.where(wrapped >= origin + lengths, origin, wrapped)
        return torch.where(constant(self.periodic, torch.bool, pos.device), wrapped, pos)
