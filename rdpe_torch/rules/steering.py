"""Reynolds steering (Seek, Flee, Arrive) and Wander. Steering forces read the running velocity."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from .. import random as rnd
from ..scene import Scene
from .base import Rule
from .checks import scalar, vector
from .context import StepContext
from .vector_math import safe_norm, safe_unit

Vector = Sequence[float] | Tensor


def clamp_norm(v: Tensor, max_norm) -> Tensor:
    """``v`` scaled down where ``|v| > max_norm`` (a number or a broadcastable tensor)."""
    norm = safe_norm(v)
    scale = torch.where(norm > max_norm, max_norm / torch.where(norm > 0, norm, 1.0), 1.0)
    return v * scale[..., None]


def steer(ctx: StepContext, desired: Tensor, max_force, ok: Tensor) -> None:
    """Reynolds steering: accelerate by ``desired - v`` with its norm clamped to ``max_force``,
    where ``ok`` (``[B, N]``); ``desired`` is the wanted velocity ``[B, N, D]``."""
    force = clamp_norm(desired - ctx.vel, ctx.scalar(max_force, 2))
    ctx.accelerate(torch.where(ok[..., None], force, 0.0))


@dataclass(frozen=True, eq=False)
class Seek(Rule):
    """Steer toward ``target``: ``s = dir(T - x) * max_speed - v``, ``|s| <= max_force``, ``v += s dt``."""

    target: Vector = vector()
    max_speed: float | Tensor = scalar(1.0, "nonnegative")
    max_force: float | Tensor = scalar(1.0, "nonnegative")

    def apply(self, ctx: StepContext) -> None:
        unit, _, ok = safe_unit(ctx.vector(self.target) - ctx.state.pos, 1e-3)
        steer(ctx, unit * ctx.scalar(self.max_speed), self.max_force, ok)


@dataclass(frozen=True, eq=False)
class Flee(Rule):
    """Steer away from ``target`` within ``panic_radius`` (everywhere if 0), like :class:`Seek` reversed."""

    target: Vector = vector()
    max_speed: float | Tensor = scalar(1.0, "nonnegative")
    max_force: float | Tensor = scalar(1.0, "nonnegative")
    panic_radius: float | Tensor = scalar(0.0, "nonnegative")

    def apply(self, ctx: StepContext) -> None:
        unit, d, ok = safe_unit(ctx.state.pos - ctx.vector(self.target), 1e-3)
        panic = ctx.param(self.panic_radius, 2)
        ok = ok & ((panic <= 0) | (d < panic))
        steer(ctx, unit * ctx.scalar(self.max_speed), self.max_force, ok)


@dataclass(frozen=True, eq=False)
class Arrive(Rule):
    """Seek that slows down inside ``slowing_radius``: desired speed ``max_speed * min(1, d / slowing_radius)``."""

    target: Vector = vector()
    max_speed: float | Tensor = scalar(1.0, "nonnegative")
    max_force: float | Tensor = scalar(1.0, "nonnegative")
    slowing_radius: float | Tensor = scalar(0.5, "positive")

    def apply(self, ctx: StepContext) -> None:
        unit, d, ok = safe_unit(ctx.vector(self.target) - ctx.state.pos, 1e-3)
        speed = ctx.scalar(self.max_speed, 2) * (d / ctx.scalar(self.slowing_radius, 2)).clamp(max=1.0)
        steer(ctx, unit * speed[..., None], self.max_force, ok)


@dataclass(frozen=True, eq=False)
class Wander(Rule):
    """A random force in ``[-strength, strength]^D``, held for ``1 / frequency`` seconds, then redrawn.

    Seeded: the force is a hash of (world seed, the rule, the time bucket, the particle).
    """

    strength: float | Tensor = scalar(1.0, "nonnegative")
    frequency: float | Tensor = scalar(2.0, "positive")

    def apply(self, ctx: StepContext) -> None:
        freq = ctx.param(self.frequency, 1).to(torch.float64)
        bucket = torch.floor(ctx.time * freq).to(torch.int64).expand(ctx.scene.num_worlds)
        u = rnd.uniform(ctx.state.seed, bucket, ctx.stream(0), (ctx.scene.num_particles, ctx.scene.dim), ctx.dtype)
        ctx.accelerate((2 * u - 1) * ctx.scalar(self.strength))
