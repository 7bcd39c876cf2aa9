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


Shape = Union[Box, Sphere, Shell, Disk, Gaussian, Lattice]


@dataclass(frozen=True)
class Spawn:
    """How a simulation's particles start.

    Args:
        shape: where particles start (:class:`Box`, :class:`Sphere`, :class:`Shell`,
            :class:`Disk`, :class:`Gaussian`, :class:`Lattice`).
        speed: initial speed (scene units / s) in random directions: a number, or a
            ``(low, high)`` range drawn uniformly per particle.
        types: particle counts per type, in order (they must sum to N): the first
            ``types[0]`` particles get type 0, and so on.
        alive: how many particles start alive (the rest are dead slots for emitters);
            None for all.
    """

    shape: Shape = Box()
    speed: float | tuple[float, float] = 0.0
    types: Sequence[int] | None = None
    alive: int | None = None

    def check(self, num_particles: int) -> None:
        if self.types is not None:
            if any(not isinstance(c, int) or c < 0 for c in self.types) or sum(self.types) != num_particles:
                raise ValueError(f"Spawn.types: expected non-negative counts summing to {num_particles}, got {list(self.types)}")
        if self.alive is not None and not (isinstance(self.alive, int) and 0 <= self.alive <= num_particles):
            raise ValueError(f"Spawn.alive: expected an int in [0, {num_particles}], got {self.alive!r}")
        speed = self.speed if isinstance(self.speed, (tuple, list)) else (self.speed, self.speed)
        if len(speed) != 2 or not all(isinstance(s, (int, float)) and s >= 0 for s in speed) or speed[0] > speed[1]:
            raise ValueError(f"Spawn.speed: expected a non-negative number or a (low, high) range, got {self.speed!r}")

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
        out = {"pos": pos, "vel": vel}
        if self.types is not None:
            ids = torch.repeat_interleave(torch.arange(len(self.types), device=scene.device),
                                          constant(tuple(self.types), torch.int64, scene.device))
            out["type"] = ids.expand(scene.num_worlds, n).clone()
        if self.alive is not None:
            out["alive"] = (torch.arange(n, device=scene.device) < self.alive).expand(scene.num_worlds, n).clone()
        return out


Spawner = Union[Spawn, Callable[[SpawnContext], Mapping[str, Tensor]]]
