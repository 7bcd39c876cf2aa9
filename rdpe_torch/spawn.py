"""Declarative initial states: shapes to fill, speeds, per-type counts, or a callable.

All sampling is seeded per world (:mod:`rdpe_torch.random`): world ``w`` starts from the same
particles whatever the number of worlds, and a reset world starts afresh from its new seed.
Sphere and disk samplers are uniform (rdpe's sphere samplers cluster at the poles).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence, Union

import torch
from torch import Tensor

from .constants import constant
from . import random as rnd
from .scene import Scene


@dataclass(frozen=True)
class SpawnContext:
    """What a spawner needs: the scene and per-world seeds ``[B]``."""

    scene: Scene
    seed: Tensor

    def uniform(self, *shape: int, stream: str) -> Tensor:
        """``[B, *shape]`` uniform numbers in [0, 1) from the named stream."""
        zero = torch.zeros_like(self.seed)
        return rnd.uniform(self.seed, zero, rnd.stream_id("spawn." + stream), shape, self.scene.dtype)

    def normal(self, *shape: int, stream: str) -> Tensor:
        zero = torch.zeros_like(self.seed)
        return rnd.normal(self.seed, zero, rnd.stream_id("spawn." + stream), shape, self.scene.dtype)

    def directions(self, stream: str) -> Tensor:
        """``[B, N, D]`` unit vectors uniform on the circle or sphere."""
        n, d = self.scene.num_particles, self.scene.dim
        v = self.normal(n, d, stream=stream)
        return v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12)

    def vector(self, value, default: Sequence[float]) -> Tensor:
        value = default if value is None else value
        if isinstance(value, Tensor):
            return value.to(self.scene.dtype).reshape(1, 1, -1)
        return constant(tuple(value), self.scene.dtype, self.scene.device).reshape(1, 1, -1)  # no copy in a graph


def _center(scene: Scene) -> list[float]:
    return [(lo + hi) / 2 for lo, hi in zip(scene.lower, scene.upper)]


@dataclass(frozen=True)
class Box:
    """Uniform in ``[lower, upper]`` (default: the scene bounds)."""

    lower: Sequence[float] | None = None
    upper: Sequence[float] | None = None

    def sample(self, ctx: SpawnContext) -> Tensor:
        lo = ctx.vector(self.lower, ctx.scene.lower)
        hi = ctx.vector(self.upper, ctx.scene.upper)
        return lo + ctx.uniform(ctx.scene.num_particles, ctx.scene.dim, stream="box") * (hi - lo)


@dataclass(frozen=True)
class Sphere:
    """Uniform in the ball of ``radius`` around ``center`` (default: the scene center)."""

    radius: float = 0.5
    center: Sequence[float] | None = None

    def sample(self, ctx: SpawnContext) -> Tensor:
        n, d = ctx.scene.num_particles, ctx.scene.dim
        r = self.radius * ctx.uniform(n, stream="sphere.r") ** (1.0 / d)
        return ctx.vector(self.center, _center(ctx.scene)) + ctx.directions("sphere.dir") * r[..., None]


@dataclass(frozen=True)
class Shell:
    """Uniform on the sphere of ``radius`` (within ``thickness`` of it) around ``center``."""

    radius: float = 0.5
    thickness: float = 0.0
    center: Sequence[float] | None = None

    def sample(self, ctx: SpawnContext) -> Tensor:
        n = ctx.scene.num_particles
        r = self.radius + self.thickness * (ctx.uniform(n, stream="shell.r") - 0.5)
        return ctx.vector(self.center, _center(ctx.scene)) + ctx.directions("shell.dir") * r[..., None]


@dataclass(frozen=True)
class Disk:
    """Uniform in a disk of ``radius`` around ``center``: the plane in 2D, the xz plane in 3D."""

    radius: float = 0.5
    center: Sequence[float] | None = None

    def sample(self, ctx: SpawnContext) -> Tensor:
        n, d = ctx.scene.num_particles, ctx.scene.dim
        r = self.radius * torch.sqrt(ctx.uniform(n, stream="disk.r"))
        phi = 2 * math.pi * ctx.uniform(n, stream="disk.phi")
        x, z = r * torch.cos(phi), r * torch.sin(phi)
        flat = torch.stack([x, z], -1) if d == 2 else torch.stack([x, torch.zeros_like(x), z], -1)
        return ctx.vector(self.center, _center(ctx.scene)) + flat


@dataclass(frozen=True)
class Gaussian:
    """Normal around ``center`` with standard deviation ``std`` per axis."""

    std: float = 0.1
    center: Sequence[float] | None = None

    def sample(self, ctx: SpawnContext) -> Tensor:
        n, d = ctx.scene.num_particles, ctx.scene.dim
        return ctx.vector(self.center, _center(ctx.scene)) + self.std * ctx.normal(n, d, stream="gauss")


@dataclass(frozen=True)
class Lattice:
    """A regular grid filling ``[lower, upper]`` (default: the scene bounds), ``ceil(N^(1/D))``
    points per axis at cell centers, the first N kept; ``jitter`` moves each point by up to that
    fraction of the spacing."""

    lower: Sequence[float] | None = None
    upper: Sequence[float] | None = None
    jitter: float = 0.0

    def sample(self, ctx: SpawnContext) -> Tensor:
        n, d = ctx.scene.num_particles, ctx.scene.dim
        per_axis = max(1, math.ceil(n ** (1.0 / d) - 1e-9))
        lo = ctx.vector(self.lower, ctx.scene.lower)
        hi = ctx.vector(self.upper, ctx.scene.upper)
        axes = [torch.arange(per_axis, dtype=ctx.scene.dtype, device=ctx.scene.device)] * d
        grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d)[:n]
        spacing = (hi - lo) / per_axis
        pos = lo + (grid + 0.5) * spacing
        if self.jitter:
            pos = pos + (ctx.uniform(n, d, stream="lattice") - 0.5) * 2 * self.jitter * spacing
        return pos.expand(ctx.scene.num_worlds, n, d).clone()


# ----------------------------------------------------------------------------- crystals (MD starts)
CRYSTALS: dict[str, tuple[tuple[float, ...], tuple[tuple[float, ...], ...]]] = {
    # kind: (cell edge lengths in units of the lattice constant a, basis in fractions of the cell)
    "sc": ((1.0, 1.0, 1.0), ((0.0, 0.0, 0.0),)),
    "bcc": ((1.0, 1.0, 1.0), ((0.0, 0.0, 0.0), (0.5, 0.5, 0.5))),
    "fcc": ((1.0, 1.0, 1.0), ((0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.5, 0.0, 0.5), (0.0, 0.5, 0.5))),
    # hcp (ideal c/a = sqrt(8/3)) in its orthorhombic 4-atom cell a x sqrt(3) a x c
    "hcp": ((1.0, math.sqrt(3.0), math.sqrt(8.0 / 3.0)),
            ((0.0, 0.0, 0.0), (0.5, 0.5, 0.0), (0.5, 5.0 / 6.0, 0.5), (0.0, 1.0 / 3.0, 0.5))),
    "square": ((1.0, 1.0), ((0.0, 0.0),)),
    # the triangular (hexagonal) lattice in its rectangular 2-atom cell a x sqrt(3) a
    "hex": ((1.0, math.sqrt(3.0)), ((0.0, 0.0), (0.5, 0.5))),
}
"""The crystal kinds of :class:`Crystal` and :func:`crystal_box`: 3D ``sc``, ``bcc``, ``fcc``,
``hcp``; 2D ``square``, ``hex``."""


def _crystal_kind(kind: str, dim: int, where: str):
    if kind not in CRYSTALS:
        raise ValueError(f"{where}: expected one of {sorted(CRYSTALS)}, got {kind!r}")
    edges, basis = CRYSTALS[kind]
    if len(edges) != dim:
        fits = sorted(k for k, (e, _) in CRYSTALS.items() if len(e) == dim)
        raise ValueError(f"{where}: {kind!r} is a {len(edges)}D lattice, the scene is {dim}D (use one of {fits})")
    return edges, basis


def crystal_box(kind: str, cells: int | Sequence[int], density: float, lower: float = 0.0
                ) -> tuple[int, tuple[tuple[float, ...], tuple[float, ...]]]:
    """The particle count and the periodic box of ``cells`` unit cells of a crystal at ``density``.

    Args:
        kind: a key of :data:`CRYSTALS` (``"fcc"``, ``"bcc"``, ``"hcp"``, ``"sc"``; 2D ``"hex"``, ``"square"``).
        cells: unit cells per axis (one int for every axis, or one per axis).
        density: particles per unit volume (per unit area in 2D), e.g. the reduced LJ density rho*.
        lower: the box's lower corner on every axis.

    Returns:
        ``(num_particles, (lower, upper))``, to pass as ``Simulation(num_particles, bounds=...)``
        with ``spawn=Spawn(Crystal(kind), ...)``; the box holds the cells exactly, so the
        lattice is periodic in it.
    """
    dim = len(CRYSTALS[kind][0]) if kind in CRYSTALS else 3
    edges, basis = _crystal_kind(kind, dim, "crystal_box.kind")
    cells = (cells,) * dim if isinstance(cells, int) and not isinstance(cells, bool) else tuple(cells)
    if len(cells) != dim or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 1 for c in cells):
        raise ValueError(f"crystal_box.cells: expected a positive int or {dim} positive ints, got {cells!r}")
    if not (isinstance(density, (int, float)) and math.isfinite(density) and density > 0):
        raise ValueError(f"crystal_box.density: expected a positive number, got {density!r}")
    n = len(basis) * math.prod(cells)
    a = (len(basis) / (density * math.prod(edges))) ** (1.0 / dim)
    upper = tuple(lower + c * e * a for c, e in zip(cells, edges))
    return n, ((float(lower),) * dim, upper)


@dataclass(frozen=True)
class Crystal:
    """A perfect crystal filling the scene box (or ``[lower, upper]``) exactly: whole unit cells of
    ``kind`` (:data:`CRYSTALS`), so that the lattice is periodic in the box.

    The lattice constant follows from N and the box (density N / volume); the number of cells
    per axis is ``box length / (cell edge)``, which must come out whole: N must be
    ``basis * n_x * n_y (* n_z)`` with the box's aspect ratio (e.g. ``4 n^3`` for fcc in a
    cube). Anything else is an error naming ``num_particles`` and the nearest valid counts
    (no partial fill: a crystal with holes is not an MD start). :func:`crystal_box` gives N and
    the box for a number of cells and a density. ``density``, if given, is checked against N /
    volume. ``jitter`` moves each atom by up to that fraction of the lattice constant
    (uniformly per axis, seeded per world).
    """

    kind: str = "fcc"
    density: float | None = None
    lower: Sequence[float] | None = None
    upper: Sequence[float] | None = None
    jitter: float = 0.0

    def sample(self, ctx: SpawnContext) -> Tensor:
        scene = ctx.scene
        n, d = scene.num_particles, scene.dim
        edges, basis = _crystal_kind(self.kind, d, "Crystal.kind")
        lo = [float(v) for v in (self.lower if self.lower is not None else scene.lower)]
        hi = [float(v) for v in (self.upper if self.upper is not None else scene.upper)]
        if len(lo) != d or len(hi) != d or not all(h > l for l, h in zip(lo, hi)):
            raise ValueError(f"Crystal.lower/upper: expected {d} values per corner with lower < upper")
        lengths = [h - l for l, h in zip(lo, hi)]
        volume = math.prod(lengths)
        if n == 0:
            raise ValueError("num_particles: a Crystal needs at least one unit cell of particles, got 0")
        if self.density is not None and not math.isclose(self.density, n / volume, rel_tol=1e-9):
            raise ValueError(f"Crystal.density: {self.density} differs from num_particles / volume = {n / volume:.12g}; "
                             f"use crystal_box({self.kind!r}, cells, density) for the box")
        a = (len(basis) * volume / (n * math.prod(edges))) ** (1.0 / d)
        cells = [length / (e * a) for length, e in zip(lengths, edges)]
        whole = [round(c) for c in cells]
        if any(w < 1 or abs(c - w) > 1e-6 * max(c, 1.0) for c, w in zip(cells, whole)):
            near = self._valid_counts(lengths, edges, len(basis), n)
            raise ValueError(f"num_particles: {n} particles are not whole {self.kind} cells in this box (cells per axis "
                             f"would be {', '.join(f'{c:.3f}' for c in cells)}); valid counts for this box shape "
                             f"near {n}: {near}; or size the box with crystal_box()")
        axes = [torch.arange(w, dtype=torch.float64) for w in whole]
        corners = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d)
        frac = torch.tensor(basis, dtype=torch.float64)
        cell = torch.tensor([e * a for e in edges], dtype=torch.float64)
        box = torch.tensor(lengths, dtype=torch.float64)
        # a quarter lattice constant in from the corner (no atom on a face of the box), wrapped into it
        pos = torch.remainder(((corners[:, None, :] + frac[None]) * cell).reshape(-1, d) + 0.25 * a, box)
        pos = pos + torch.tensor(lo, dtype=torch.float64)
        pos = pos.to(device=scene.device, dtype=scene.dtype)
        pos = pos.expand(scene.num_worlds, n, d).clone()
        if self.jitter:
            pos = pos + (ctx.uniform(n, d, stream="crystal") - 0.5) * (2 * self.jitter * a)
        return pos

    @staticmethod
    def _valid_counts(lengths, edges, per_cell: int, n: int) -> list[int]:
        """Counts ``per_cell * prod(n_k)`` with whole cells of the box's aspect ratio, near ``n``."""
        ratio = [length / e for length, e in zip(lengths, edges)]
        found = set()
        for scale in range(1, 64):
            cells = [r / ratio[0] * scale for r in ratio]
            if all(abs(c - round(c)) < 1e-6 and round(c) >= 1 for c in cells):
                found.add(per_cell * math.prod(round(c) for c in cells))
        below = sorted(c for c in found if c < n)[-2:]
        above = sorted(c for c in found if c > n)[:2]
        return below + above or ["none: the box's aspect ratio fits no whole number of cells"]


def _per_world(value, num_worlds: int, where: str) -> list[float]:
    values = [value] * num_worlds if isinstance(value, (int, float)) and not isinstance(value, bool) else list(value)
    if len(values) != num_worlds or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and
                                            math.isfinite(v) and v >= 0 for v in values):
        raise ValueError(f"{where}: expected a non-negative number or {num_worlds} of them (one per world), got {value!r}")
    return [float(v) for v in values]


def maxwell_boltzmann(ctx: SpawnContext, temperature: float | Sequence[float], count: int | None = None) -> Tensor:
    """``[B, N, D]`` Maxwell-Boltzmann velocities (unit masses, k_B = 1) at ``temperature`` (a
    number, or one per world), with the centre-of-mass momentum removed and then rescaled so
    that the kinetic temperature ``sum v^2 / (D (n - 1))`` is exactly the target (the D
    centre-of-mass degrees of freedom removed). Only the first ``count`` particles move (default
    all; the rest, dead slots, stay at rest). Seeded per world (stream ``spawn.maxwell``)."""
    scene = ctx.scene
    b, n, d = scene.num_worlds, scene.num_particles, scene.dim
    temps = _per_world(temperature, b, "Spawn.temperature")
    count = n if count is None else count
    vel = ctx.normal(n, d, stream="maxwell").to(torch.float64)
    moving = (torch.arange(n, device=vel.device) < count)[None, :, None]
    vel = torch.where(moving, vel, 0.0)
    if count > 1:
        vel = torch.where(moving, vel - vel.sum(1, keepdim=True) / count, 0.0)
        dof = d * (count - 1)
    else:
        dof = d * count
    target = torch.tensor(temps, dtype=torch.float64, device=vel.device)
    now = (vel * vel).sum((1, 2)) / max(dof, 1)
    scale = torch.where(now > 0, torch.sqrt(target / now.clamp(min=1e-300)), 0.0)
    return (vel * scale[:, None, None]).to(scene.dtype)


Shape = Union[Box, Sphere, Shell, Disk, Gaussian, Lattice, Crystal]


@dataclass(frozen=True)
class Spawn:
    """How a simulation's particles start.

    Args:
        shape: where particles start (:class:`Box`, :class:`Sphere`, :class:`Shell`,
            :class:`Disk`, :class:`Gaussian`, :class:`Lattice`).
        speed: initial speed (scene units / s) in random directions: a number, or a
            ``(low, high)`` range drawn uniformly per particle.
        temperature: instead of ``speed``, Maxwell-Boltzmann velocities at this temperature
            (energy units, unit masses, k_B = 1; a number or one per world), the centre-of-mass
            momentum removed and rescaled to exactly this kinetic temperature (see
            :func:`maxwell_boltzmann`).
        types: particle counts per type, in order (they must sum to N): the first
            ``types[0]`` particles get type 0, and so on.
        alive: how many particles start alive (the rest are dead slots for emitters);
            None for all.
    """

    shape: Shape = Box()
    speed: float | tuple[float, float] = 0.0
    types: Sequence[int] | None = None
    alive: int | None = None
    temperature: float | Sequence[float] | None = None

    def check(self, num_particles: int) -> None:
        if self.types is not None:
            if any(not isinstance(c, int) or c < 0 for c in self.types) or sum(self.types) != num_particles:
                raise ValueError(f"Spawn.types: expected non-negative counts summing to {num_particles}, got {list(self.types)}")
        if self.alive is not None and not (isinstance(self.alive, int) and 0 <= self.alive <= num_particles):
            raise ValueError(f"Spawn.alive: expected an int in [0, {num_particles}], got {self.alive!r}")
        speed = self.speed if isinstance(self.speed, (tuple, list)) else (self.speed, self.speed)
        if len(speed) != 2 or not all(isinstance(s, (int, float)) and s >= 0 for s in speed) or speed[0] > speed[1]:
            raise ValueError(f"Spawn.speed: expected a non-negative number or a (low, high) range, got {self.speed!r}")
        if self.temperature is not None:
            if speed[1] > 0:
                raise ValueError("Spawn.temperature: give either speed or temperature, not both")
            values = [self.temperature] if isinstance(self.temperature, (int, float)) else self.temperature
            if isinstance(self.temperature, bool) or not all(
                    isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and t >= 0 for t in values):
                raise ValueError(f"Spawn.temperature: expected a non-negative number or one per world, got {self.temperature!r}")

    @property
    def num_types(self) -> int | None:
        return None if self.types is None else len(self.types)

    def __call__(self, ctx: SpawnContext) -> dict[str, Tensor]:
        scene = ctx.scene
        n = scene.num_particles
        pos = self.shape.sample(ctx)
        low, high = self.speed if isinstance(self.speed, (tuple, list)) else (self.speed, self.speed)
        vel = torch.zeros_like(pos)
        if high > 0:
            speed = low + (high - low) * ctx.uniform(n, stream="speed")
            vel = ctx.directions("velocity") * speed[..., None]
        if self.temperature is not None:
            vel = maxwell_boltzmann(ctx, self.temperature, self.alive)
        out = {"pos": pos, "vel": vel}
        if self.types is not None:
            # a cached constant: no host synchronization (repeat_interleave's output size), so a reset
            # inside a captured CUDA graph works
            ids = constant(tuple(t for t, count in enumerate(self.types) for _ in range(count)), torch.int64, scene.device)
            out["type"] = ids.expand(scene.num_worlds, n).clone()
        if self.alive is not None:
            out["alive"] = (torch.arange(n, device=scene.device) < self.alive).expand(scene.num_worlds, n).clone()
        return out


Spawner = Union[Spawn, Callable[[SpawnContext], Mapping[str, Tensor]]]
