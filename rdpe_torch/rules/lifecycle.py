"""Lifecycle: ``Age``, ``Lifetime`` (the alive mask) and emitters that revive dead slots.

The particle pool is fixed (like rdpe's): death clears ``alive``, and emitters bring dead slots
back. Emitters act in the position stage, so a revived particle starts its life at the end of
the step at its emission point. A slot that died in a step is free from the next step on (see
:mod:`rdpe_torch.rules.slots`: every death and revival goes through one place, which clears the
slot's bonds and resets its channels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Sequence

import torch
from torch import Tensor

from ..constants import constant

from ..scene import Scene
from .base import Rule
from .checks import check_vector, scalar, vector
from .context import StepContext
from .slots import free_slots
from .vector_math import safe_unit

Vector = Sequence[float] | Tensor


@dataclass(frozen=True, eq=False)
class Age(Rule):
    """``age += dt`` for alive particles."""

    def requires(self) -> frozenset[str]:
        return frozenset({"age"})

    def apply(self, ctx: StepContext) -> None:
        age = ctx.value("age")
        ctx.set("age", torch.where(ctx.alive(), age + ctx.dt, age))


@dataclass(frozen=True, eq=False)
class Lifetime(Rule):
    """Particles older than ``seconds`` die (needs an Age rule to advance their age)."""

    seconds: float | Tensor = scalar(1.0, "positive")

    def requires(self) -> frozenset[str]:
        return frozenset({"age", "alive"})

    def apply(self, ctx: StepContext) -> None:
        ctx.set("alive", ctx.alive() & ~(ctx.value("age") > ctx.scalar(self.seconds, 2)))


def random_directions(ctx: StepContext, stream: int) -> Tensor:
    """``[B, N, D]`` unit vectors uniform on the circle or sphere (rdpe's sampler is biased to the poles)."""
    n, d = ctx.scene.num_particles, ctx.scene.dim
    if d == 2:
        angle = 2 * math.pi * ctx.uniform(n, stream=stream)
        return torch.stack([torch.cos(angle), torch.sin(angle)], -1)
    z = 2 * ctx.uniform(n, stream=stream) - 1
    phi = 2 * math.pi * ctx.uniform(n, stream=stream + 1)
    r = torch.sqrt((1 - z * z).clamp(min=0))
    return torch.stack([r * torch.cos(phi), r * torch.sin(phi), z], -1)


def _cone_directions(ctx: StepContext, axis: Tensor, spread, stream: int) -> Tensor:
    """Unit vectors uniform within ``spread`` radians of ``axis [.., D]``."""
    n, d = ctx.scene.num_particles, ctx.scene.dim
    axis, _, _ = safe_unit(axis.expand(ctx.scene.num_worlds, n, d))
    if d == 2:
        base = torch.atan2(axis[..., 1], axis[..., 0])
        angle = base + (2 * ctx.uniform(n, stream=stream) - 1) * spread
        return torch.stack([torch.cos(angle), torch.sin(angle)], -1)
    cos_max = torch.cos(spread) if isinstance(spread, Tensor) else math.cos(spread)
    cos_t = 1 - ctx.uniform(n, stream=stream) * (1 - cos_max)
    sin_t = torch.sqrt((1 - cos_t * cos_t).clamp(min=0))
    phi = 2 * math.pi * ctx.uniform(n, stream=stream + 1)
    helper = torch.where(axis[..., :1].abs() < 0.9, constant([1.0, 0.0, 0.0], ctx.dtype, ctx.device),
                         constant([0.0, 1.0, 0.0], ctx.dtype, ctx.device))
    u, _, _ = safe_unit(torch.cross(axis, helper, dim=-1))
    v = torch.cross(axis, u, dim=-1)
    return axis * cos_t[..., None] + (u * torch.cos(phi)[..., None] + v * torch.sin(phi)[..., None]) * sin_t[..., None]


@dataclass(frozen=True, eq=False)
class Emitter(Rule):
    """Revive dead slots at ``rate`` particles per second per world (in expectation).

    Each dead slot revives with probability ``rate * dt / dead`` per step (rdpe divides by all
    slots, so its effective rate shrinks with the dead fraction). A revived particle gets
    ``alive``, ``age = 0`` and ``type = emit_type`` (where those channels exist). The pool is
    fixed: when fewer slots are dead than the rate asks for, the shortfall is added to
    ``Simulation.diagnostics["rules[i].unmet_emissions"]`` (per world), never dropped silently.

    Shapes: ``"point"`` (at ``position``, random directions), ``"sphere"`` (on the sphere of
    ``radius`` around ``position``, moving outward), ``"box"`` (uniform in ``[lower, upper]``
    with velocity ``velocity``), ``"cone"`` (at ``position``, within ``spread`` radians of
    ``direction``). Speeds in scene units / s.
    """

    shape: Literal["point", "sphere", "box", "cone"] = "point"
    rate: float | Tensor = scalar(100.0, "nonnegative")
    position: Vector | None = None
    radius: float | Tensor = scalar(0.1, "positive")
    speed: float | Tensor = scalar(1.0, "nonnegative")
    direction: Vector | None = None
    spread: float | Tensor = scalar(0.3, "nonnegative")
    lower: Vector | None = None
    upper: Vector | None = None
    velocity: Vector | None = vector(None, optional=True)
    emit_type: int = 0

    def requires(self) -> frozenset[str]:
        return frozenset({"alive"})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if self.shape not in ("point", "sphere", "box", "cone"):
            raise ValueError(f"Emitter.shape: expected 'point', 'sphere', 'box' or 'cone', got {self.shape!r}")
        needed = {"point": ("position",), "sphere": ("position",), "cone": ("position", "direction"),
                  "box": ("lower", "upper")}[self.shape]
        for name in needed:
            if getattr(self, name) is None:
                raise ValueError(f"Emitter.{name}: required for shape {self.shape!r}")
            check_vector(self, name, getattr(self, name), scene)

    def emission(self, ctx: StepContext) -> tuple[Tensor, Tensor]:
        """Fresh positions and velocities ``[B, N, D]`` for every slot (only revived ones are used)."""
        n, d = ctx.scene.num_particles, ctx.scene.dim
        speed = ctx.scalar(self.speed)
        if self.shape == "box":
            lo, hi = ctx.vector(self.lower), ctx.vector(self.upper)
            pos = lo + ctx.uniform(n, d, stream=1) * (hi - lo)
            vel = ctx.vector(self.velocity).expand_as(pos) if self.velocity is not None else torch.zeros_like(pos)
            return pos, vel
        origin = ctx.vector(self.position)
        if self.shape == "cone":
            direction = _cone_directions(ctx, ctx.vector(self.direction), ctx.scalar(self.spread), stream=2)
        else:
            direction = random_directions(ctx, stream=2)
        pos = origin + direction * ctx.scalar(self.radius) if self.shape == "sphere" else origin.expand_as(direction)
        return pos.clone(), direction * speed

    def constrain(self, ctx: StepContext) -> None:
        dead = free_slots(ctx)  # dead, and not dead of this step (see rules.slots)
        num_dead = dead.sum(1, keepdim=True).to(ctx.dtype)
        wanted = ctx.scalar(self.rate, 2) * ctx.dt
        chance = (wanted / num_dead.clamp(min=1)).clamp(max=1)
        revive = dead & (ctx.uniform(ctx.scene.num_particles) < chance)
        # a pool without enough dead slots cannot emit at the rate asked: report the shortfall
        ctx.report("unmet_emissions", (wanted - num_dead).clamp(min=0).reshape(-1).expand(ctx.scene.num_worlds))
        _revive(ctx, revive, *self.emission(ctx), self.emit_type)


@dataclass(frozen=True, eq=False)
class Burst(Emitter):
    """Revive ``count`` dead slots at once (the lowest-indexed ones), in the step where the
    world's time reaches ``at_time`` seconds, moving outward from ``position`` at ``speed``."""

    shape: Literal["point", "sphere", "box", "cone"] = "point"
    count: int = 100
    at_time: float = 0.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if not (isinstance(self.count, int) and self.count >= 0):
            raise ValueError(f"Burst.count: expected a non-negative int, got {self.count!r}")

    def constrain(self, ctx: StepContext) -> None:
        t = ctx.time
        fires = (t <= self.at_time) & (self.at_time < t + ctx.dt)  # [B]
        dead = free_slots(ctx)
        rank = torch.cumsum(dead.to(torch.int64), 1)
        revive = dead & (rank <= self.count) & fires[:, None]
        ctx.report("unmet_emissions", (fires * self.count - revive.sum(1)).to(ctx.dtype))
        _revive(ctx, revive, *self.emission(ctx), self.emit_type)


def _revive(ctx: StepContext, revive: Tensor, pos: Tensor, vel: Tensor, emit_type: int) -> None:
    """Revive the free slots ``revive [B, N]`` at ``pos``/``vel`` with type ``emit_type``: the
    revival itself (bonds cleared, channels back to their defaults, age 0) is
    :func:`rdpe_torch.rules.slots.change_alive`, through ``ctx.set("alive")``."""
    m = revive[..., None]
    ctx.pos = torch.where(m, pos, ctx.pos)
    ctx.vel = torch.where(m, vel, ctx.vel)
    ctx.set("alive", ctx.alive() | revive)
    if ctx.state.age is not None:
        ctx.set("age", torch.where(revive, 0.0, ctx.value("age")))
    if ctx.state.type is not None:
        ctx.set("type", torch.where(revive, emit_type, ctx.value("type")))
