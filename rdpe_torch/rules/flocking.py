"""Boids: Separate, Cohere, Align, Flock (all three with one radius) and Avoid.

Each rule keeps its own accumulators (rdpe shares one per kind across rules, so two Cohere
rules pull toward their combined centroid). Pair terms read the snapshot on both sides.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .base import PairContext, Scene, StepContext, check_scalar
from .neighbor_base import NeighborRule
from .vector_math import safe_unit


def separation(p: PairContext, radius) -> Tensor:
    """``-sum(unit * (R - d) / R)`` over neighbors with ``1e-4 < d``: away from crowding."""
    w = (radius - p.dist) / radius
    return -p.sum(p.unit * w[..., None], where=p.dist > 1e-4)


def cohesion(p: PairContext, min_norm: float) -> tuple[Tensor, Tensor]:
    """(unit vector toward the neighbors' centroid, whether it exists)."""
    count = p.count()
    centroid = p.sum(p.disp) / count.clamp(min=1)[..., None]
    unit, _, ok = safe_unit(centroid, min_norm)
    return unit, ok & (count > 0)


def alignment(p: PairContext, own_vel: Tensor) -> Tensor:
    """Mean neighbor velocity minus one's own (0 without neighbors)."""
    count = p.count()
    mean = p.sum(p.vel) / count.clamp(min=1)[..., None]
    return torch.where((count > 0)[..., None], mean - own_vel, 0.0)


@dataclass(frozen=True, eq=False)
class Separate(NeighborRule):
    """Steer away from close neighbors: ``a = -strength * sum(dir_j * (R - d) / R)``."""

    radius: float | Tensor = 0.05
    strength: float | Tensor = 1.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        ctx.accelerate(separation(p, ctx.scalar(self.radius)) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Cohere(NeighborRule):
    """Steer toward the centroid of the neighbors with constant magnitude ``strength``.

    The centroid is the mean minimum-image displacement, so it is right across periodic seams;
    when it coincides with the particle there is no pull (rdpe divides by zero there).
    """

    radius: float | Tensor = 0.15
    strength: float | Tensor = 1.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)

    def apply(self, ctx: StepContext) -> None:
        unit, ok = cohesion(ctx.pairs(self.radius), 1e-6)
        ctx.accelerate(torch.where(ok[..., None], unit, 0.0) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Align(NeighborRule):
    """Match the neighbors' mean velocity: ``a = strength * (mean v_j - v_i)``."""

    radius: float | Tensor = 0.1
    strength: float | Tensor = 1.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(alignment(ctx.pairs(self.radius), ctx.state.vel) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Flock(NeighborRule):
    """Separation, cohesion and alignment over one radius, each with its own strength."""

    radius: float | Tensor = 0.1
    separation: float | Tensor = 1.0
    cohesion: float | Tensor = 1.0
    alignment: float | Tensor = 1.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        for name in ("separation", "cohesion", "alignment"):
            check_scalar(self, name, getattr(self, name), scene)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        toward, ok = cohesion(p, 1e-3)
        accel = separation(p, ctx.scalar(self.radius)) * ctx.scalar(self.separation)
        accel = accel + torch.where(ok[..., None], toward, 0.0) * ctx.scalar(self.cohesion)
        accel = accel + alignment(p, ctx.state.vel) * ctx.scalar(self.alignment)
        ctx.accelerate(accel)


@dataclass(frozen=True, eq=False)
class Avoid(NeighborRule):
    """Steer with constant magnitude away from the weighted mean direction of close neighbors."""

    radius: float | Tensor = 0.1
    strength: float | Tensor = 1.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        near = p.dist > 1e-3
        away = -p.sum(p.unit * (1 - p.dist / ctx.scalar(self.radius))[..., None], where=near)
        count = p.count(near)
        unit, _, ok = safe_unit(away / count.clamp(min=1)[..., None], 1e-3)
        ctx.accelerate(torch.where((ok & (count > 0))[..., None], unit, 0.0) * ctx.scalar(self.strength))
