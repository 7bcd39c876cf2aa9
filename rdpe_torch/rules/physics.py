"""Global physics: gravity, drag, constant acceleration, speed limits, ground friction, buoyancy.

Axis 1 (y) is "up" in 2D and 3D, as in rdpe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..constants import constant

from ..scene import Scene
from ..params import Input
from .base import Rule
from .checks import check_scalar, scalar, vector
from .context import StepContext
from .vector_math import safe_unit


@dataclass(frozen=True, eq=False)
class Gravity(Rule):
    """Uniform gravity: ``v_y -= g dt``. Conservative (potential ``g y`` per unit mass).

    Args:
        g: acceleration in scene units / s^2 (positive pulls toward -y).
    """

    g: float | Tensor = scalar(9.81)
    conservative = True

    def acceleration(self, ctx: StepContext) -> Tensor:
        a = torch.zeros_like(ctx.state.pos)
        a[..., 1] = -ctx.scalar(self.g, 2)
        return a

    def potential(self, ctx: StepContext) -> Tensor:
        energy = ctx.scalar(self.g, 2) * ctx.state.pos[..., 1]
        return torch.where(ctx.state.alive_mask(), energy, 0.0).sum(1)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(self.acceleration(ctx))


@dataclass(frozen=True, eq=False)
class Drag(Rule):
    """Linear drag: ``v *= exp(-k dt)`` (rdpe: ``1 - k dt``, which turns negative for ``k dt > 1``).

    Args:
        k: rate in 1/s (>= 0).
    """

    dissipative = True

    k: float | Tensor = scalar(1.0, "nonnegative")

    def apply(self, ctx: StepContext) -> None:
        k = ctx.scalar(self.k)
        factor = math.exp(-k * ctx.dt) if not isinstance(k, Tensor) else torch.exp(-k * ctx.dt)
        ctx.vel = ctx.vel * factor


@dataclass(frozen=True, eq=False)
class Acceleration(Rule):
    """Constant acceleration: ``v += a dt``.

    Args:
        a: D numbers, or a ``[D]`` / ``[B, D]`` tensor, in scene units / s^2.
    """

    a: tuple[float, ...] | Tensor = vector((0.0, 0.0, 0.0))

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(ctx.vector(self.a))


@dataclass(frozen=True, eq=False)
class Thrust(Rule):
    """A per-particle acceleration given from outside every step (agents' actions): ``v += a dt``.

    Args:
        input: the :class:`~rdpe_torch.params.Input` holding ``a``, declared with
            ``per_particle=D`` (scene units / s^2); set it with ``Simulation.set_inputs``.
        max: the largest magnitude applied (longer accelerations are scaled down); inf: none.
    """

    input: Input = None  # type: ignore[assignment]
    max: float = math.inf

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if not isinstance(self.input, Input) or self.input.per_particle != scene.dim:
            raise ValueError(f"Thrust.input: expected Input(name, per_particle={scene.dim}), got {self.input!r}")
        if not (isinstance(self.max, (int, float)) and self.max > 0):
            raise ValueError(f"Thrust.max: expected a positive number, got {self.max!r}")

    def apply(self, ctx: StepContext) -> None:
        a = ctx.inputs[self.input.name]
        if math.isfinite(self.max):
            norm = a.norm(dim=-1, keepdim=True)
            a = a * torch.where(norm > self.max, self.max / norm.clamp(min=1e-30), 1.0)
        ctx.accelerate(torch.where(ctx.alive()[..., None], a, 0.0))


@dataclass(frozen=True, eq=False)
class SpeedLimit(Rule):
    """Clamp the speed into ``[min, max]``, keeping the direction (a particle at rest stays at rest).

    Args:
        min, max: speeds in scene units / s, ``0 <= min <= max``.
    """

    dissipative = True

    min: float | Tensor = scalar(0.0, "nonnegative")
    max: float | Tensor = math.inf
    velocity_constraint = True

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if not (isinstance(self.max, (int, float)) and math.isinf(self.max) and self.max > 0):
            check_scalar(self, "max", self.max, scene, positive=True)
        if isinstance(self.min, (int, float)) and isinstance(self.max, (int, float)) and self.min > self.max:
            raise ValueError(f"SpeedLimit.min: {self.min} exceeds max {self.max}")

    def apply(self, ctx: StepContext) -> None:
        unit, speed, moving = safe_unit(ctx.vel, 1e-4)
        clamped = clamp(speed, ctx.scalar(self.min, 2), ctx.scalar(self.max, 2))
        ctx.vel = torch.where(moving[..., None], unit * clamped[..., None], ctx.vel)


def clamp(x: Tensor, lo, hi) -> Tensor:
    """``x`` clamped into ``[lo, hi]``, each bound a number or a broadcastable tensor."""
    x = torch.maximum(x, lo) if isinstance(lo, Tensor) else x.clamp(min=lo)
    return torch.minimum(x, hi) if isinstance(hi, Tensor) else x.clamp(max=hi)


@dataclass(frozen=True, eq=False)
class Friction(Rule):
    """Ground friction near ``y = ground_y`` and a floor there.

    Within ``threshold`` above the ground the horizontal velocity decays at
    ``strength * (1 - h / threshold)`` per second; below the ground a particle is put back on it
    and its downward velocity removed (in the position stage).

    Args:
        ground_y: height of the ground. strength: decay rate in 1/s. threshold: height of the layer.
    """

    dissipative = True

    ground_y: float | Tensor = scalar(0.0)
    strength: float | Tensor = scalar(1.0, "nonnegative")
    threshold: float | Tensor = scalar(0.05, "positive")

    def apply(self, ctx: StepContext) -> None:
        h = ctx.state.pos[..., 1] - ctx.scalar(self.ground_y, 2)
        thr = ctx.scalar(self.threshold, 2)
        # as rdpe's, the factor 1 - h/threshold keeps growing below the ground (h < 0)
        rate = torch.where(h < thr, ctx.scalar(self.strength, 2) * (1 - h / thr), 0.0)
        keep = torch.exp(-rate * ctx.dt)[..., None]
        horizontal = constant([0.0 if a == 1 else 1.0 for a in range(ctx.scene.dim)], ctx.dtype, ctx.device)
        ctx.vel = ctx.vel * (keep * horizontal + (1 - horizontal))

    def constrain(self, ctx: StepContext) -> None:
        ground = ctx.scalar(self.ground_y, 2)
        below = ctx.pos[..., 1] < ground
        y = torch.where(below, ground, ctx.pos[..., 1])
        vy = torch.where(below, ctx.vel[..., 1].clamp(min=0), ctx.vel[..., 1])
        ctx.pos = torch.cat([ctx.pos[..., :1], y[..., None], ctx.pos[..., 2:]], -1)
        ctx.vel = torch.cat([ctx.vel[..., :1], vy[..., None], ctx.vel[..., 2:]], -1)


@dataclass(frozen=True, eq=False)
class Buoyancy(Rule):
    """Below ``surface_y`` a particle rises with ``depth * density * 10`` and is damped at 0.5/s (rdpe's law).

    Args:
        surface_y: height of the surface. density: buoyancy per unit depth.
    """

    surface_y: float | Tensor = scalar(0.0)
    density: float | Tensor = scalar(1.0)

    def apply(self, ctx: StepContext) -> None:
        depth = ctx.scalar(self.surface_y, 2) - ctx.state.pos[..., 1]
        under = depth > 0
        lift = torch.where(under, depth * ctx.scalar(self.density, 2) * 10.0, 0.0)
        vel = ctx.vel.clone()
        vel[..., 1] = vel[..., 1] + lift * ctx.dt
        damp = 1.0 - under.to(ctx.dtype)[..., None] * (1.0 - math.exp(-0.5 * ctx.dt))
        ctx.vel = vel * damp
