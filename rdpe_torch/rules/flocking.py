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
    return -p.radial_sum(w, where=p.dist > 1e-4)


def smooth_window(p: PairContext) -> Tensor:
    """``(1 - (d/R)^2)^2`` inside the radius: 1 at d = 0, 0 with zero slope at d = R."""
    x2 = (p.dist2 / (p.radius * p.radius)).clamp(max=1.0)
    return torch.where(p.mask, (1 - x2) ** 2, 0.0)


def cohesion(p: PairContext, min_norm: float, smooth: bool = False) -> Tensor:
    """Unit vector toward the neighbors' centroid (0 where there is none).

    Smooth: the weighted centroid with :func:`smooth_window` weights ``w``, its direction
    softened near zero and scaled by ``tanh(sum w)``, so the pull fades in and out continuously.
    """
    if smooth:
        w = smooth_window(p)
        total = w.sum(2)
        centroid = p.weighted_sum(p.disp, w) / torch.where(total > 0, total, 1.0)[..., None]
        soft_radius = 0.01 * (p.radius.squeeze(-1) if isinstance(p.radius, Tensor) else p.radius)
        soft = torch.sqrt((centroid * centroid).sum(-1) + soft_radius * soft_radius)
        return centroid / soft[..., None] * torch.tanh(total)[..., None]
    count = p.count()
    centroid = p.weighted_sum(p.disp) / count.clamp(min=1)[..., None]
    unit, _, ok = safe_unit(centroid, min_norm)
    return torch.where((ok & (count > 0))[..., None], unit, 0.0)


def fused_cohesion(disp_sum: Tensor, count: Tensor, min_norm: float) -> Tensor:
    """:func:`cohesion` (hard cutoff) from the fused sums: the same formula."""
    centroid = disp_sum / count.clamp(min=1)[..., None]
    unit, _, ok = safe_unit(centroid, min_norm)
    return torch.where((ok & (count > 0))[..., None], unit, 0.0)


def fused_alignment(vel_sum: Tensor, count: Tensor, own_vel: Tensor) -> Tensor:
    """:func:`alignment` (hard cutoff) from the fused sums: the same formula."""
    mean = vel_sum / count.clamp(min=1)[..., None]
    return torch.where((count > 0)[..., None], mean - own_vel, 0.0)


def alignment(p: PairContext, own_vel: Tensor, smooth: bool = False) -> Tensor:
    """Mean neighbor velocity minus one's own (0 without neighbors); smooth: weighted, scaled by ``tanh(sum w)``."""
    if smooth:
        w = smooth_window(p)
        total = w.sum(2)
        mean = p.weighted_sum(p.vel, w) / torch.where(total > 0, total, 1.0)[..., None]
        return (mean - own_vel) * torch.tanh(total)[..., None]
    count = p.count()
    mean = p.weighted_sum(p.vel) / count.clamp(min=1)[..., None]
    return torch.where((count > 0)[..., None], mean - own_vel, 0.0)


@dataclass(frozen=True, eq=False)
class Separate(NeighborRule):
    """Steer away from close neighbors: ``a = -strength * sum(dir_j * (R - d) / R)``."""

    radius: float | Tensor = 0.05
    strength: float | Tensor = 1.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)

    def fused_terms(self):
        return [("separation", self.radius)]

    def apply(self, ctx: StepContext) -> None:
        summed = ctx.fused("separation")
        if summed is not None:
            ctx.accelerate(-summed * ctx.scalar(self.strength))
            return
        p = ctx.pairs(self.radius)
        if p.prefers_sparse:  # a small radius: work on the edges within it
            e = p.sparse(where=p.dist > 1e-4)
            r = e.per_edge(self.radius)
            away = e.sum(e.unit * ((r - e.dist) / r)[:, None])
            ctx.accelerate(-away * ctx.scalar(self.strength))
            return
        ctx.accelerate(separation(p, ctx.scalar(self.radius)) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Cohere(NeighborRule):
    """Steer toward the centroid of the neighbors with constant magnitude ``strength``.

    The centroid is the mean minimum-image displacement, so it is right across periodic seams;
    when it coincides with the particle there is no pull (rdpe divides by zero there).
    """

    radius: float | Tensor = 0.15
    strength: float | Tensor = 1.0
    smooth: bool = False

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)

    def fused_terms(self):
        return [] if self.smooth else [("cohesion", self.radius)]

    def apply(self, ctx: StepContext) -> None:
        summed = ctx.fused("cohesion") if not self.smooth else None
        if summed is not None:
            ctx.accelerate(fused_cohesion(*summed, 1e-6) * ctx.scalar(self.strength))
            return
        ctx.accelerate(cohesion(ctx.pairs(self.radius), 1e-6, self.smooth) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Align(NeighborRule):
    """Match the neighbors' mean velocity: ``a = strength * (mean v_j - v_i)`` (``smooth``: weighted)."""

    radius: float | Tensor = 0.1
    strength: float | Tensor = 1.0
    smooth: bool = False

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)

    def fused_terms(self):
        return [] if self.smooth else [("alignment", self.radius)]

    def apply(self, ctx: StepContext) -> None:
        summed = ctx.fused("alignment") if not self.smooth else None
        if summed is not None:
            ctx.accelerate(fused_alignment(*summed, ctx.state.vel) * ctx.scalar(self.strength))
            return
        ctx.accelerate(alignment(ctx.pairs(self.radius), ctx.state.vel, self.smooth) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Flock(NeighborRule):
    """Separation, cohesion and alignment over one radius, each with its own strength."""

    radius: float | Tensor = 0.1
    separation: float | Tensor = 1.0
    cohesion: float | Tensor = 1.0
    alignment: float | Tensor = 1.0
    smooth: bool = False

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        for name in ("separation", "cohesion", "alignment"):
            check_scalar(self, name, getattr(self, name), scene)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        accel = separation(p, ctx.scalar(self.radius)) * ctx.scalar(self.separation)
        accel = accel + cohesion(p, 1e-3, self.smooth) * ctx.scalar(self.cohesion)
        accel = accel + alignment(p, ctx.state.vel, self.smooth) * ctx.scalar(self.alignment)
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
        away = -p.radial_sum(1 - p.dist / ctx.scalar(self.radius), where=near)
        count = p.count(near)
        unit, _, ok = safe_unit(away / count.clamp(min=1)[..., None], 1e-3)
        ctx.accelerate(torch.where((ok & (count > 0))[..., None], unit, 0.0) * ctx.scalar(self.strength))
