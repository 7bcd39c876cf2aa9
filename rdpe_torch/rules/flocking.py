"""Boids: Separate, Cohere, Align, Flock (all three with one radius) and Avoid.

Each rule keeps its own accumulators (rdpe shares one per kind across rules, so two Cohere
rules pull toward their combined centroid). Pair terms read the snapshot on both sides.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..expr.ops import minimum
from ..pairwise.terms import PairTerm
from .base import NeighborRule
from .checks import scalar
from .context import StepContext
from .vector_math import safe_unit


# ----------------------------------------------------------------------------- pair terms
def crowding(p):
    """Separation: ``unit * (R - d) / R``, away from a close neighbor once negated."""
    return p.unit * ((p.radius - p.dist) / p.radius)


def beyond_contact(p, **_):
    """Pairs farther apart than 1e-4 (closer ones have no reliable direction)."""
    return p.dist > 1e-4


def beyond_touch(p, **_):
    """Pairs farther apart than 1e-3."""
    return p.dist > 1e-3


def offset(p):
    """The displacement to the neighbor, ``x_j - x_i``."""
    return p.disp


def neighbor_velocity(p):
    return p.vel_j


def smooth_window(p):
    """``(1 - (d/R)^2)^2``: 1 at d = 0, 0 with zero slope at d = R."""
    return (1 - minimum(p.dist2 / (p.radius * p.radius), 1.0)) ** 2


def weighted_offset(p):
    return p.disp * smooth_window(p)


def weighted_velocity(p):
    return p.vel_j * smooth_window(p)


def fading_crowding(p):
    """Avoid's weight ``unit * (1 - d/R)``."""
    return p.unit * (1 - p.dist / p.radius)


def cohesion_terms(radius, smooth: bool) -> tuple[PairTerm, ...]:
    if smooth:
        return PairTerm("offset", weighted_offset, radius), PairTerm("weight", smooth_window, radius)
    return PairTerm("offset", offset, radius), PairTerm("count", 1.0, radius)


def alignment_terms(radius, smooth: bool) -> tuple[PairTerm, ...]:
    if smooth:
        return PairTerm("velocity", weighted_velocity, radius), PairTerm("weight", smooth_window, radius)
    return PairTerm("velocity", neighbor_velocity, radius), PairTerm("count", 1.0, radius)


# ----------------------------------------------------------------------------- per-particle formulas
def cohesion(sums: dict, ctx: StepContext, radius, min_norm: float, smooth: bool) -> Tensor:
    """Unit vector toward the neighbors' centroid (0 where there is none).

    Smooth: the centroid with :func:`smooth_window` weights ``w``, its direction softened near
    zero and scaled by ``tanh(sum w)``, so the pull fades in and out continuously.
    """
    if smooth:
        total = sums["weight"]
        centroid = sums["offset"] / torch.where(total > 0, total, 1.0)[..., None]
        soft_radius = 0.01 * ctx.scalar(radius, 2)
        soft = torch.sqrt((centroid * centroid).sum(-1) + soft_radius * soft_radius)
        return centroid / soft[..., None] * torch.tanh(total)[..., None]
    count = sums["count"]
    centroid = sums["offset"] / count.clamp(min=1)[..., None]
    unit, _, ok = safe_unit(centroid, min_norm)
    return torch.where((ok & (count > 0))[..., None], unit, 0.0)


def alignment(sums: dict, own_vel: Tensor, smooth: bool) -> Tensor:
    """Mean neighbor velocity minus one's own (0 without neighbors); smooth: weighted, scaled by ``tanh(sum w)``."""
    if smooth:
        total = sums["weight"]
        mean = sums["velocity"] / torch.where(total > 0, total, 1.0)[..., None]
        return (mean - own_vel) * torch.tanh(total)[..., None]
    count = sums["count"]
    mean = sums["velocity"] / count.clamp(min=1)[..., None]
    return torch.where((count > 0)[..., None], mean - own_vel, 0.0)


@dataclass(frozen=True, eq=False)
class Separate(NeighborRule):
    """Steer away from close neighbors: ``a = -strength * sum(dir_j * (R - d) / R)`` over ``d > 1e-4``."""

    radius: float | Tensor = scalar(0.05, "positive")
    strength: float | Tensor = scalar(1.0)

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return (PairTerm("away", crowding, self.radius, where=beyond_contact),)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(-ctx.sums()["away"] * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Cohere(NeighborRule):
    """Steer toward the centroid of the neighbors with constant magnitude ``strength``.

    The centroid is the mean minimum-image displacement, so it is right across periodic seams;
    when it coincides with the particle there is no pull (rdpe divides by zero there).
    """

    radius: float | Tensor = scalar(0.15, "positive")
    strength: float | Tensor = scalar(1.0)
    smooth: bool = False

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return cohesion_terms(self.radius, self.smooth)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(cohesion(ctx.sums(), ctx, self.radius, 1e-6, self.smooth) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Align(NeighborRule):
    """Match the neighbors' mean velocity: ``a = strength * (mean v_j - v_i)`` (``smooth``: weighted)."""

    radius: float | Tensor = scalar(0.1, "positive")
    strength: float | Tensor = scalar(1.0)
    smooth: bool = False

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return alignment_terms(self.radius, self.smooth)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(alignment(ctx.sums(), ctx.state.vel, self.smooth) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Flock(NeighborRule):
    """Separation, cohesion and alignment over one radius, each with its own strength."""

    radius: float | Tensor = scalar(0.1, "positive")
    separation: float | Tensor = scalar(1.0)
    cohesion: float | Tensor = scalar(1.0)
    alignment: float | Tensor = scalar(1.0)
    smooth: bool = False

    def pair_terms(self) -> tuple[PairTerm, ...]:
        cohesive = cohesion_terms(self.radius, self.smooth)
        aligned = alignment_terms(self.radius, self.smooth)[:1]  # shares the count (or weight) with cohesion
        return (PairTerm("away", crowding, self.radius, where=beyond_contact), *cohesive, *aligned)

    def apply(self, ctx: StepContext) -> None:
        sums = ctx.sums()
        accel = -sums["away"] * ctx.scalar(self.separation)
        accel = accel + cohesion(sums, ctx, self.radius, 1e-3, self.smooth) * ctx.scalar(self.cohesion)
        accel = accel + alignment(sums, ctx.state.vel, self.smooth) * ctx.scalar(self.alignment)
        ctx.accelerate(accel)


@dataclass(frozen=True, eq=False)
class Avoid(NeighborRule):
    """Steer with constant magnitude away from the weighted mean direction of close neighbors
    (weights ``1 - d/R``, neighbors beyond 1e-3)."""

    radius: float | Tensor = scalar(0.1, "positive")
    strength: float | Tensor = scalar(1.0)

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return (PairTerm("toward", fading_crowding, self.radius, where=beyond_touch),
                PairTerm("count", 1.0, self.radius, where=beyond_touch))

    def apply(self, ctx: StepContext) -> None:
        sums = ctx.sums()
        count = sums["count"]
        unit, _, ok = safe_unit(-sums["toward"] / count.clamp(min=1)[..., None], 1e-3)
        ctx.accelerate(torch.where((ok & (count > 0))[..., None], unit, 0.0) * ctx.scalar(self.strength))
