"""Grid fields that particles deposit into, sense and follow; diffusion, decay and reaction-diffusion.

A :class:`Field` is declared in the scene; its values live in the state as ``state.fields[name]``,
``[B, C, *resolution]`` (C components, the grid axes in order x, y[, z]). Values are
**cell-centered**: cell ``i`` covers ``[lower + i dx, lower + (i + 1) dx)`` and its value sits at
``lower + (i + 0.5) dx`` (rdpe puts it at the lower corner, so its reads are biased by half a cell).

Particle coupling (:func:`deposit`, :func:`sample`, :func:`gradient`, :func:`consume`) uses
``"nearest"`` cells or ``"linear"`` (bi/trilinear) weights. Deposits are sums over particles:
on the CPU ``scatter_add_`` is deterministic; on other devices they are accumulated in 32.32
fixed point in int64 (integer sums do not depend on order, so they are deterministic with no
float atomics), which resolves amounts down to ``2**-32``.

Dynamics per step, consistent in ``dt``: deposits, then the reaction (if any), diffusion and
decay ``exp(-decay dt)``. Explicit diffusion checks its stability limit ``D dt / dx^2 <= 1 / (2 D_axes)``
and takes as many sub-steps as it needs (up to ``max_substeps``, else an error); ``"spectral"``
diffusion (periodic fields) applies the exact heat kernel in Fourier space at any ``dt``.
Boundaries: ``"zero_flux"`` (mass conserving walls) or ``"periodic"``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, Callable, Literal, Sequence

import torch
from torch import Tensor

from .constants import constant

Kernel = Literal["nearest", "linear"]
FIXED_POINT = float(1 << 32)


@dataclass(frozen=True)
class Field:
    """A grid field of the scene.

    Args:
        name: how rules and the state refer to it.
        resolution: cells per axis (one number for all axes, or one per axis).
        components: C, values per cell (1 for a scalar field; 2 for a two-species reaction).
        lower, upper: the region (default: the scene bounds).
        diffusion: diffusion coefficient in scene units^2 / s (one number, or one per component).
        decay: decay rate in 1/s (values fall by ``exp(-decay dt)`` per step).
        boundary: ``"zero_flux"`` or ``"periodic"`` (default: periodic if the scene wraps on every axis).
        method: ``"explicit"`` (stencil, stability-checked, sub-stepped) or ``"spectral"`` (periodic only).
        max_substeps: the most sub-steps explicit diffusion (and the reaction) may take per step.
        initial: the initial value, a number (all cells) or ``fn(shape) -> [C, *resolution]`` tensor.
        reaction: optional :class:`Reaction` acting on the components.
    """

    name: str
    resolution: int | Sequence[int] = 64
    components: int = 1
    lower: Sequence[float] | None = None
    upper: Sequence[float] | None = None
    diffusion: float | Sequence[float] = 0.0
    decay: float = 0.0
    boundary: Literal["zero_flux", "periodic"] | None = None
    method: Literal["explicit", "spectral"] = "explicit"
    max_substeps: int = 64
    initial: float | Callable[[tuple[int, ...]], Tensor] = 0.0
    reaction: "Reaction | None" = None

    def shape(self, dim: int) -> tuple[int, ...]:
        res = (self.resolution,) * dim if isinstance(self.resolution, int) else tuple(self.resolution)
        if len(res) != dim or not all(isinstance(r, int) and r >= 2 for r in res):
            raise ValueError(f"Field {self.name!r}.resolution: expected {dim} ints >= 2, got {self.resolution!r}")
        return res

    def diffusivities(self) -> tuple[float, ...]:
        d = (self.diffusion,) * self.components if isinstance(self.diffusion, (int, float)) else tuple(self.diffusion)
        if len(d) != self.components or not all(math.isfinite(v) and v >= 0 for v in d):
            raise ValueError(f"Field {self.name!r}.diffusion: expected {self.components} non-negative numbers, got {self.diffusion!r}")
        return d


@dataclass(frozen=True)
class FieldGrid:
    """A field's geometry in a scene: region, resolution, cell size, boundary."""

    spec: Field
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    shape: tuple[int, ...]
    periodic: bool

    @property
    def dim(self) -> int:
        return len(self.shape)

    @property
    def cell(self) -> tuple[float, ...]:
        return tuple((h - l) / n for l, h, n in zip(self.lower, self.upper, self.shape))

    @property
    def num_cells(self) -> int:
        return math.prod(self.shape)

    def stability(self, dt: float) -> float:
        """``max_c D_c dt sum_a 1/dx_a^2``; explicit diffusion is stable where this is at most 1/2."""
        inv = sum(1.0 / (c * c) for c in self.cell)
        return max(self.spec.diffusivities()) * dt * inv

    def substeps(self, dt: float) -> int:
        """Sub-steps the explicit update (diffusion and reaction) takes at ``dt``; raises past
        ``max_substeps``."""
        need = 1
        if self.spec.method == "explicit":
            need = max(1, math.ceil(self.stability(dt) / 0.45))
        if self.spec.reaction is not None:
            need = max(need, self.spec.reaction.substeps(dt))
        if need > self.spec.max_substeps:
            raise ValueError(
                f"Field {self.spec.name!r}: D dt / dx^2 = {self.stability(dt):.3g} needs {need} sub-steps for a stable "
                f"explicit diffusion and reaction (limit 1/2 per sub-step), more than max_substeps="
                f"{self.spec.max_substeps}; use a smaller dt, a coarser grid, method='spectral' (periodic) or a "
                f"larger max_substeps")
        return need


def field_grid(spec: Field, dim: int, scene_lower, scene_upper, scene_periodic: Sequence[bool]) -> FieldGrid:
    """Resolve a field's region and boundary in a scene (validating the spec)."""
    if not isinstance(spec, Field):
        raise TypeError(f"fields: expected Field objects, got {type(spec).__name__}")
    if not (isinstance(spec.components, int) and spec.components >= 1):
        raise ValueError(f"Field {spec.name!r}.components: expected a positive int, got {spec.components!r}")
    lower = tuple(float(v) for v in (spec.lower if spec.lower is not None else scene_lower))
    upper = tuple(float(v) for v in (spec.upper if spec.upper is not None else scene_upper))
    if len(lower) != dim or len(upper) != dim or not all(h > l for l, h in zip(lower, upper)):
        raise ValueError(f"Field {spec.name!r}.lower/upper: expected {dim} values each with upper > lower")
    boundary = spec.boundary or ("periodic" if all(scene_periodic) and spec.lower is None else "zero_flux")
    if boundary not in ("zero_flux", "periodic"):
        raise ValueError(f"Field {spec.name!r}.boundary: expected 'zero_flux' or 'periodic', got {boundary!r}")
    if spec.method not in ("explicit", "spectral"):
        raise ValueError(f"Field {spec.name!r}.method: expected 'explicit' or 'spectral', got {spec.method!r}")
    if spec.method == "spectral" and boundary != "periodic":
        raise ValueError(f"Field {spec.name!r}.method: 'spectral' needs a periodic field")
    if not (math.isfinite(spec.decay) and spec.decay >= 0):
        raise ValueError(f"Field {spec.name!r}.decay: expected a non-negative rate in 1/s, got {spec.decay!r}")
    spec.diffusivities()
    if spec.reaction is not None and spec.components != spec.reaction.components:
        raise ValueError(f"Field {spec.name!r}.reaction: needs {spec.reaction.components} components, the field has {spec.components}")
    return FieldGrid(spec, lower, upper, spec.shape(dim), boundary == "periodic")


def initial_values(grid: FieldGrid, num_worlds: int, dtype, device) -> Tensor:
    spec = grid.spec
    shape = (spec.components, *grid.shape)
    if callable(spec.initial):
        value = torch.as_tensor(spec.initial(shape), dtype=dtype, device=device)
        if value.shape != shape:
            raise ValueError(f"Field {spec.name!r}.initial: returned shape {tuple(value.shape)}, expected {shape}")
        return value.expand(num_worlds, *shape).clone()
    return torch.full((num_worlds, *shape), float(spec.initial), dtype=dtype, device=device)


# ----------------------------------------------------------------------------- particles <-> grid
def _stencil(grid: FieldGrid, pos: Tensor, kernel: Kernel) -> tuple[Tensor, Tensor]:
    """Cells ``[B, N, S]`` (flat indices) and weights ``[B, N, S]`` touched by each particle."""
    lo = constant(grid.lower, pos.dtype, pos.device)
    cell = constant(grid.cell, pos.dtype, pos.device)
    shape = constant(grid.shape, torch.int64, pos.device)
    u = (pos - lo) / cell
    if kernel == "nearest":
        idx = torch.floor(u).to(torch.int64)
        idx = torch.remainder(idx, shape) if grid.periodic else torch.minimum(idx.clamp(min=0), shape - 1)
        return _flat(idx, grid.shape)[..., None], torch.ones(*pos.shape[:2], 1, dtype=pos.dtype, device=pos.device)
    if kernel != "linear":
        raise ValueError(f"kernel: expected 'nearest' or 'linear', got {kernel!r}")
    u = u - 0.5  # cell-centered values
    if not grid.periodic:
        # beyond the centers of the edge cells, the edge value (a flat extension; weights still sum to 1)
        u = torch.minimum(u.clamp(min=0), (shape - 1).to(pos.dtype))
        base = torch.minimum(torch.floor(u).to(torch.int64), shape - 2)
    else:
        base = torch.floor(u).to(torch.int64)
    frac = u - base.to(pos.dtype)
    cells, weights = [], []
    for corner in itertools.product((0, 1), repeat=grid.dim):
        idx = base + constant(corner, torch.int64, pos.device)
        if grid.periodic:
            idx = torch.remainder(idx, shape)
        w = torch.ones(pos.shape[:2], dtype=pos.dtype, device=pos.device)
        for a, c in enumerate(corner):
            w = w * (frac[..., a] if c else 1 - frac[..., a])
        cells.append(_flat(idx, grid.shape))
        weights.append(w)
    return torch.stack(cells, -1), torch.stack(weights, -1)


def _flat(idx: Tensor, shape: tuple[int, ...]) -> Tensor:
    flat = idx[..., 0]
    for a in range(1, len(shape)):
        flat = flat * shape[a] + idx[..., a]
    return flat


def segment_sums(index: Tensor, values: Tensor, size: int, fixed_point: bool) -> Tensor:
    """``out[b, j] = sum of values[b, i] where index[b, i] == j``, ``[B, size]``, order-independent.

    ``fixed_point=False`` sums in floating point with ``scatter_add`` (deterministic on the CPU
    only); ``fixed_point=True`` accumulates ``round(value * 2**32)`` in int64, whose sums do not
    depend on the order of addition on any device (amounts resolve to ``2**-32``). A world whose
    absolute amounts sum to ``2**31`` or more could overflow int64; it gets the float sum instead
    (correct, not bitwise reproducible), chosen on the device without a host sync. Gradients are
    those of the float sum in both modes.
    """
    zeros = torch.zeros(values.shape[0], size, dtype=values.dtype, device=values.device)
    floating = zeros.scatter_add(1, index, values)
    if not fixed_point:
        return floating
    exact = values.detach().to(torch.float64)
    fits = exact.abs().sum(1, keepdim=True) < 2.0**31
    fixed = torch.round(torch.where(fits, exact, 0.0) * FIXED_POINT).to(torch.int64)
    acc = torch.zeros(values.shape[0], size, dtype=torch.int64, device=values.device)
    acc.scatter_add_(1, index, fixed)
    out = torch.where(fits, (acc.to(torch.float64) / FIXED_POINT).to(values.dtype), floating.detach())
    return floating + (out - floating).detach() if values.requires_grad else out


def deposit(grid: FieldGrid, pos: Tensor, amount: Tensor, kernel: Kernel = "linear",
            alive: Tensor | None = None) -> Tensor:
    """The field increment ``[B, C, *shape]`` of particles at ``pos [B, N, D]`` depositing
    ``amount`` (``[B, N]`` for every component, or ``[B, N, C]``), total mass exactly ``sum(amount)``."""
    b, n = pos.shape[:2]
    c = grid.spec.components
    cells, weights = _stencil(grid, pos, kernel)
    amount = amount[..., None].expand(b, n, c) if amount.dim() == 2 else amount
    if alive is not None:
        amount = torch.where(alive[..., None], amount, 0.0)
    values = weights[..., None, :] * amount[..., :, None]  # [B, N, C, S]
    index = cells[:, :, None, :].expand_as(values)
    index = index + (torch.arange(c, device=pos.device) * grid.num_cells)[None, None, :, None]
    out = segment_sums(index.reshape(b, -1), values.reshape(b, -1), c * grid.num_cells,
                       fixed_point=pos.device.type != "cpu")
    return out.reshape(b, c, *grid.shape)


def sample(grid: FieldGrid, field: Tensor, pos: Tensor, kernel: Kernel = "linear") -> Tensor:
    """Field values ``[B, N, C]`` at ``pos [B, N, D]`` (cell-centered bi/trilinear interpolation)."""
    b, c = field.shape[:2]
    cells, weights = _stencil(grid, pos, kernel)
    flat = field.reshape(b, c, -1)
    gathered = torch.gather(flat, 2, cells.reshape(b, 1, -1).expand(b, c, -1)).reshape(b, c, *cells.shape[1:])
    return (gathered * weights[:, None]).sum(-1).permute(0, 2, 1)


def gradient(grid: FieldGrid, field: Tensor, pos: Tensor) -> Tensor:
    """``[B, N, C, D]`` gradient at ``pos`` of the linear interpolant (exact derivative, piecewise constant)."""
    b, c = field.shape[:2]
    dtype, device = pos.dtype, pos.device
    lo = constant(grid.lower, dtype, device)
    cell = constant(grid.cell, dtype, device)
    shape = constant(grid.shape, torch.int64, device)
    u = (pos - lo) / cell - 0.5
    base = torch.floor(u)
    frac = u - base
    base = base.to(torch.int64)
    inside = torch.ones_like(frac, dtype=torch.bool)
    if not grid.periodic:
        upper_c = (shape - 1).to(dtype)
        inside = (u >= 0) & (u <= upper_c)  # beyond the edge centers the field is extended flat
        frac = frac.clamp(0, 1)
        base = torch.minimum(base.clamp(min=0), shape - 2)
    flat = field.reshape(b, c, -1)
    grads = []
    for axis in range(grid.dim):
        total = torch.zeros(b, c, pos.shape[1], dtype=dtype, device=device)
        for corner in itertools.product((0, 1), repeat=grid.dim):
            idx = base + constant(corner, torch.int64, device)
            if grid.periodic:
                idx = torch.remainder(idx, shape)
            w = torch.ones(pos.shape[:2], dtype=dtype, device=device)
            for a, k in enumerate(corner):
                if a == axis:
                    w = w * (1.0 if k else -1.0)
                else:
                    w = w * (frac[..., a] if k else 1 - frac[..., a])
            values = torch.gather(flat, 2, _flat(idx, grid.shape)[:, None, :].expand(b, c, -1))
            total = total + values * w[:, None]
        grads.append(torch.where(inside[:, None, :, axis], total / grid.cell[axis], 0.0))
    return torch.stack(grads, -1).permute(0, 2, 1, 3)


def consume(grid: FieldGrid, field: Tensor, pos: Tensor, request: Tensor, alive: Tensor | None = None
            ) -> tuple[Tensor, Tensor]:
    """Particles take up to ``request [B, N]`` each from their (nearest) cell of component 0.

    When a cell holds less than its particles ask for, each gets the same fraction of its
    request, so the cell is emptied but never driven negative. Returns (taken ``[B, N]``, the
    field decrement ``[B, C, *shape]``).
    """
    b = pos.shape[0]
    cells, _ = _stencil(grid, pos, "nearest")
    cells = cells[..., 0]
    request = request.clamp(min=0)
    if alive is not None:
        request = torch.where(alive, request, 0.0)
    one = Field(grid.spec.name, grid.shape, 1)
    asked = deposit(FieldGrid(one, grid.lower, grid.upper, grid.shape, grid.periodic), pos, request, "nearest").reshape(b, -1)
    available = field[:, 0].reshape(b, -1).clamp(min=0)
    share = torch.where(asked > available, available / torch.where(asked > 0, asked, 1.0), 1.0)
    taken = request * torch.gather(share, 1, cells)
    removed = torch.zeros_like(field)
    removed[:, 0] = (asked * share).reshape(b, *grid.shape)
    return taken, removed


# ----------------------------------------------------------------------------- dynamics
def laplacian(grid: FieldGrid, field: Tensor) -> Tensor:
    """``[B, C, *shape]`` discrete Laplacian (2D+1-point stencil); zero-flux walls reflect (mass conserving)."""
    out = torch.zeros_like(field)
    for axis in range(grid.dim):
        dim = axis + 2
        if grid.periodic:
            up, down = torch.roll(field, -1, dim), torch.roll(field, 1, dim)
        else:
            first = field.narrow(dim, 0, 1)
            last = field.narrow(dim, field.shape[dim] - 1, 1)
            up = torch.cat([field.narrow(dim, 1, field.shape[dim] - 1), last], dim)
            down = torch.cat([first, field.narrow(dim, 0, field.shape[dim] - 1)], dim)
        out = out + (up + down - 2 * field) / (grid.cell[axis] ** 2)
    return out


def _spectral_decay(grid: FieldGrid, dt: float, dtype, device) -> Tensor:
    """``exp(-D |k|^2 dt)`` per component on the rfft grid (the discrete Laplacian's eigenvalues)."""
    factors = None
    for axis, (n, dx) in enumerate(zip(grid.shape, grid.cell)):
        m = n // 2 + 1 if axis == grid.dim - 1 else n
        k = torch.arange(m, dtype=torch.float64, device=device)
        eig = (2 - 2 * torch.cos(2 * math.pi * k / n)) / (dx * dx)  # of the same stencil as laplacian()
        shape = [1] * grid.dim
        shape[axis] = m
        eig = eig.reshape(shape)
        factors = eig if factors is None else factors + eig
    d = constant(list(grid.spec.diffusivities()), torch.float64, device).reshape(-1, *([1] * grid.dim))
    return torch.exp(-d * factors * dt)


def advance_field(grid: FieldGrid, field: Tensor, dt: float) -> Tensor:
    """One step of reaction, diffusion and decay (deposits are added before)."""
    spec = grid.spec
    has_diffusion = any(d > 0 for d in spec.diffusivities())
    if spec.reaction is not None or (has_diffusion and spec.method == "explicit"):
        steps = grid.substeps(dt)
        h = dt / steps
        d = constant(spec.diffusivities(), field.dtype, field.device).reshape(1, -1, *([1] * grid.dim))
        for _ in range(steps):
            change = torch.zeros_like(field)
            if has_diffusion and spec.method == "explicit":
                change = change + d * laplacian(grid, field)
            if spec.reaction is not None:
                change = change + spec.reaction(field)
            field = field + h * change
    if has_diffusion and spec.method == "spectral":
        dims = tuple(range(2, 2 + grid.dim))
        spectrum = torch.fft.rfftn(field.to(torch.float64), dim=dims)
        field = torch.fft.irfftn(spectrum * _spectral_decay(grid, dt, field.dtype, field.device), s=grid.shape, dim=dims).to(field.dtype)
    if spec.decay > 0:
        field = field * math.exp(-spec.decay * dt)
    return field


# ----------------------------------------------------------------------------- reactions
@dataclass(frozen=True)
class Reaction:
    """Reaction terms ``dC/dt = f(C)`` on a field's components.

    Args:
        fn: ``fn(values [B, C, *shape]) -> rates [B, C, *shape]`` (per second).
        components: C.
        max_rate: an upper bound of ``|df/dC|`` used to sub-step the explicit update (rate * h <= 0.5).
    """

    fn: Callable[[Tensor], Tensor]
    components: int = 2
    max_rate: float = 1.0

    def __call__(self, values: Tensor) -> Tensor:
        return self.fn(values)

    def substeps(self, dt: float) -> int:
        return max(1, math.ceil(self.max_rate * dt / 0.5))


def gray_scott(feed: float, kill: float) -> Reaction:
    """Gray-Scott: ``du/dt = -u v^2 + F (1 - u)``, ``dv/dt = u v^2 - (F + k) v`` (components u, v)."""

    def rates(values: Tensor) -> Tensor:
        u, v = values[:, 0], values[:, 1]
        uvv = u * v * v
        return torch.stack([-uvv + feed * (1 - u), uvv - (feed + kill) * v], 1)

    return Reaction(rates, components=2, max_rate=1.0 + feed + kill)


def two_species(fn: Callable[[Tensor, Tensor], tuple[Tensor, Tensor]], max_rate: float = 1.0) -> Reaction:
    """A general two-species reaction ``(du/dt, dv/dt) = fn(u, v)``."""

    def rates(values: Tensor) -> Tensor:
        du, dv = fn(values[:, 0], values[:, 1])
        return torch.stack([du, dv], 1)

    return Reaction(rates, components=2, max_rate=max_rate)
