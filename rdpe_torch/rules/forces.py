"""Point and field forces: attractors, repellers, softened point gravity, springs, radial fields
with falloffs, vortices, orbits, shockwaves, pulses and oscillation.

``point``/``center``/``anchor`` parameters are D numbers or ``[D]``/``[B, D]`` tensors. Forces act
per unit mass (they are accelerations, scene units / s^2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum
from typing import Sequence

import torch
from torch import Tensor

from ..scene import Scene
from .base import Rule
from .checks import scalar, vector
from .context import StepContext
from .vector_math import perpendicular_2d, safe_norm, safe_unit

Vector = Sequence[float] | Tensor


@dataclass(frozen=True, eq=False)
class AttractTo(Rule):
    """Constant-magnitude pull toward ``point``: ``v += dir(P - x) * strength * dt`` (beyond 1e-3)."""

    point: Vector = vector()
    strength: float | Tensor = scalar(1.0)

    def apply(self, ctx: StepContext) -> None:
        unit, _, _ = safe_unit(ctx.vector(self.point) - ctx.state.pos, 1e-3)
        ctx.accelerate(unit * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class RepelFrom(Rule):
    """Push away from ``point`` within ``radius``, fading linearly: ``strength * (R - d) / R``."""

    point: Vector = vector()
    strength: float | Tensor = scalar(1.0)
    radius: float | Tensor = scalar(0.5, "positive")

    def apply(self, ctx: StepContext) -> None:
        unit, d, ok = safe_unit(ctx.state.pos - ctx.vector(self.point), 1e-3)
        r = ctx.scalar(self.radius, 2)
        fall = torch.where(ok & (d < r), (r - d) / r, 0.0)
        ctx.accelerate(unit * (fall * ctx.scalar(self.strength, 2))[..., None])


@dataclass(frozen=True, eq=False)
class PointGravity(Rule):
    """Softened attraction to ``point``: ``a = strength * (P - x) / s^3``, ``s^2 = |P - x|^2 + softening^2``.

    Conservative: potential ``-strength / s`` per unit mass.
    """

    point: Vector = vector()
    strength: float | Tensor = scalar(1.0)
    softening: float | Tensor = scalar(0.05, "positive")
    conservative = True

    def _s(self, ctx: StepContext) -> tuple[Tensor, Tensor]:
        delta = ctx.vector(self.point) - ctx.state.pos
        eps = ctx.scalar(self.softening, 2)
        return delta, torch.sqrt((delta * delta).sum(-1) + eps * eps)

    def acceleration(self, ctx: StepContext) -> Tensor:
        delta, s = self._s(ctx)
        return delta * (ctx.scalar(self.strength, 2) / (s * s * s))[..., None]

    def potential(self, ctx: StepContext) -> Tensor:
        _, s = self._s(ctx)
        return torch.where(ctx.state.alive_mask(), -ctx.scalar(self.strength, 2) / s, 0.0).sum(1)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(self.acceleration(ctx))


@dataclass(frozen=True, eq=False)
class Spring(Rule):
    """Damped spring to ``anchor``: ``a = stiffness (A - x) - damping v``.

    Conservative when ``damping == 0`` (potential ``stiffness |A - x|^2 / 2``); the damping term
    is applied in the velocity stage in any case.
    """

    anchor: Vector = vector()
    stiffness: float | Tensor = scalar(1.0)
    damping: float | Tensor = scalar(0.0, "nonnegative")

    @property
    def conservative(self) -> bool:  # type: ignore[override]
        return isinstance(self.damping, (int, float)) and self.damping == 0

    def acceleration(self, ctx: StepContext) -> Tensor:
        return (ctx.vector(self.anchor) - ctx.state.pos) * ctx.scalar(self.stiffness)

    def potential(self, ctx: StepContext) -> Tensor:
        delta = ctx.vector(self.anchor) - ctx.state.pos
        energy = 0.5 * ctx.scalar(self.stiffness, 2) * (delta * delta).sum(-1)
        return torch.where(ctx.state.alive_mask(), energy, 0.0).sum(1)

    def apply(self, ctx: StepContext) -> None:
        # the damping reads the running velocity, as rdpe's ``-p.velocity * damping`` and Drag do
        ctx.accelerate(self.acceleration(ctx) - ctx.vel * ctx.scalar(self.damping))


class Falloff(str, Enum):
    """How a radial force fades with distance d (R the radius)."""

    CONSTANT = "constant"  # 1
    LINEAR = "linear"  # 1 - d / R
    INVERSE = "inverse"  # 1 / (d + 0.01)
    INVERSE_SQUARE = "inverse_square"  # 1 / (d^2 + 1e-4)
    SMOOTH = "smooth"  # 1 - smoothstep(0, R, d)

    def weight(self, d: Tensor, radius) -> Tensor:
        if self is Falloff.CONSTANT:
            return torch.ones_like(d)
        if self is Falloff.LINEAR:
            return 1 - d / radius
        if self is Falloff.INVERSE:
            return 1 / (d + 0.01)
        if self is Falloff.INVERSE_SQUARE:
            return 1 / (d * d + 1e-4)
        t = (d / radius).clamp(0, 1)
        return 1 - t * t * (3 - 2 * t)


@dataclass(frozen=True, eq=False)
class Radial(Rule):
    """Radial force from ``point``, positive outward: ``a = dir(x - P) * strength * falloff(d)``.

    Acts where ``d < radius`` (everywhere if ``radius`` is 0) and ``d > 1e-3``. The linear and
    smooth falloffs need a positive radius (rdpe yields NaN there).
    """

    point: Vector = vector()
    strength: float | Tensor = scalar(1.0)
    radius: float | Tensor = scalar(0.0, "nonnegative")
    falloff: Falloff | str = Falloff.CONSTANT

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        try:
            falloff = Falloff(self.falloff)
        except ValueError:
            raise ValueError(f"Radial.falloff: expected one of {[f.value for f in Falloff]}, got {self.falloff!r}") from None
        if falloff in (Falloff.LINEAR, Falloff.SMOOTH) and isinstance(self.radius, (int, float)) and self.radius <= 0:
            raise ValueError(f"Radial.radius: the {falloff.value} falloff needs a positive radius")

    def apply(self, ctx: StepContext) -> None:
        unit, d, ok = safe_unit(ctx.state.pos - ctx.vector(self.point), 1e-3)
        r = ctx.param(self.radius, 2)
        everywhere = r <= 0
        within = ok & ((d < r) | everywhere)
        weight = torch.where(within, Falloff(self.falloff).weight(d, torch.where(everywhere, 1.0, r)), 0.0)
        ctx.accelerate(unit * (weight * ctx.scalar(self.strength, 2))[..., None])


def _axis(ctx: StepContext, axis) -> Tensor:
    a = ctx.vector(axis)
    unit, _, ok = safe_unit(a)
    default = torch.zeros_like(a)
    default[..., 1] = 1.0
    return torch.where(ok[..., None], unit, default)


@dataclass(frozen=True, eq=False)
class Vortex(Rule):
    """Swirl around ``center``: a tangential push of constant magnitude ``strength``.

    3D: around ``axis`` (default +y; a zero axis means +y); ``a = (axis x r_perp) / |r_perp|``.
    2D: counter-clockwise in the plane (``axis`` must be None).
    """

    center: Vector = vector()
    strength: float | Tensor = scalar(1.0)
    axis: Vector | None = vector(None, optional=True)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if self.axis is not None:
            if scene.dim == 2:
                raise ValueError("Vortex.axis: a 2D vortex turns in the plane; leave axis as None")

    def apply(self, ctx: StepContext) -> None:
        rel = ctx.state.pos - ctx.vector(self.center)
        if ctx.scene.dim == 2:
            tangent = perpendicular_2d(rel)
        else:
            axis = _axis(ctx, self.axis if self.axis is not None else (0.0, 1.0, 0.0))
            perp = rel - (rel * axis).sum(-1, keepdim=True) * axis
            tangent = torch.cross(axis.expand_as(perp), perp, dim=-1)
        unit, _, ok = safe_unit(tangent, 1e-3)
        ctx.accelerate(unit * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Orbit(Rule):
    """rdpe's orbit: a pull toward ``center`` plus a nudge of the tangential speed toward
    ``sqrt(strength * d)``. The tangent lies in the xz plane in 3D (rdpe), in the plane in 2D."""

    center: Vector = vector()
    strength: float | Tensor = scalar(1.0, "nonnegative")

    def apply(self, ctx: StepContext) -> None:
        delta = ctx.vector(self.center) - ctx.state.pos
        unit, d, ok = safe_unit(delta, 1e-3)
        k = ctx.scalar(self.strength, 2)
        if ctx.scene.dim == 2:
            tangent = perpendicular_2d(delta)
        else:
            zero = torch.zeros_like(delta[..., 0])
            tangent = torch.stack([-delta[..., 2], zero, delta[..., 0]], -1)
        tangent = tangent / torch.where(ok, d, 1.0)[..., None]
        along = (ctx.vel * tangent).sum(-1)
        kd = k * d
        target = torch.where(kd > 0, torch.sqrt(torch.where(kd > 0, kd, 1.0)), 0.0)
        accel = unit * ctx.scalar(self.strength) + tangent * ((target - along) * 0.1)[..., None]
        ctx.accelerate(torch.where(ok[..., None], accel, 0.0))


@dataclass(frozen=True, eq=False)
class Shockwave(Rule):
    """An expanding ring from ``origin`` at ``speed``, ``width`` thick, pushing outward with
    ``strength * (1 - |d - rho| / width)``; ``rho = speed * t`` (``t mod repeat`` if repeat > 0)."""

    origin: Vector = vector()
    speed: float | Tensor = scalar(1.0, "nonnegative")
    width: float | Tensor = scalar(0.1, "positive")
    strength: float | Tensor = scalar(1.0)
    repeat: float | Tensor = scalar(0.0, "nonnegative")

    def apply(self, ctx: StepContext) -> None:
        unit, d, ok = safe_unit(ctx.state.pos - ctx.vector(self.origin), 1e-3)
        t = ctx.world_time(2)
        rep = ctx.param(self.repeat, 2)
        tau = torch.where(rep > 0, torch.remainder(t, torch.where(rep > 0, rep, 1.0)), t)
        w = (d - tau * ctx.scalar(self.speed, 2)).abs()
        width = ctx.scalar(self.width, 2)
        push = torch.where(ok & (w < width), (1 - w / width) * ctx.scalar(self.strength, 2), 0.0)
        ctx.accelerate(unit * push[..., None])


@dataclass(frozen=True, eq=False)
class Pulse(Rule):
    """Radial push that breathes: ``strength * sin(2 pi f t)`` outward within ``radius`` (0: everywhere)."""

    point: Vector = vector()
    strength: float | Tensor = scalar(1.0)
    frequency: float | Tensor = scalar(1.0)
    radius: float | Tensor = scalar(0.0, "nonnegative")

    def apply(self, ctx: StepContext) -> None:
        unit, d, ok = safe_unit(ctx.state.pos - ctx.vector(self.point), 1e-3)
        r = ctx.param(self.radius, 2)
        within = ok & ((r <= 0) | (d < r))
        wave = torch.sin(2 * math.pi * ctx.scalar(self.frequency, 2) * ctx.world_time(2))
        push = torch.where(within, wave * ctx.scalar(self.strength, 2), 0.0)
        ctx.accelerate(unit * push[..., None])


@dataclass(frozen=True, eq=False)
class Oscillate(Rule):
    """Oscillation along ``axis``: ``a = axis * amplitude * sin(2 pi f t - rho * spatial_scale)``,
    rho the distance from the axis line through the origin (a travelling wave when spatial_scale > 0)."""

    axis: Vector = vector()
    amplitude: float | Tensor = scalar(1.0)
    frequency: float | Tensor = scalar(1.0)
    spatial_scale: float | Tensor = scalar(0.0, "nonnegative")

    def apply(self, ctx: StepContext) -> None:
        axis = _axis(ctx, self.axis)
        pos = ctx.state.pos
        rho = safe_norm(pos - (pos * axis).sum(-1, keepdim=True) * axis)
        phase = 2 * math.pi * ctx.scalar(self.frequency, 2) * ctx.world_time(2) - rho * ctx.scalar(self.spatial_scale, 2)
        ctx.accelerate(axis * (torch.sin(phase) * ctx.scalar(self.amplitude, 2))[..., None])
