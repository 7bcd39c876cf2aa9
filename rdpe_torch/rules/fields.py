"""Rules that couple particles to grid fields: Deposit, Sense, Consume, Gradient (chemotaxis),
Current, Sync (field-coupled oscillators) and the Physarum (slime mold) agent.

All rates are per second (rdpe deposits and consumes per frame). Reads use the start-of-step
field; writes are applied at the end of the step, before the field's own dynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from .. import fields as F
from ..scene import Scene
from .base import Rule
from .checks import scalar
from .context import StepContext
from .vector_math import perpendicular_2d, safe_unit


def _check_field(rule: Rule, scene: Scene, name: str, component: int | None) -> None:
    where = type(rule).__name__
    if name not in scene.fields:
        raise ValueError(f"{where}.field: the scene has no field {name!r} (fields: {sorted(scene.fields)})")
    c = scene.fields[name].spec.components
    if component is not None and not (isinstance(component, int) and 0 <= component < c):
        raise ValueError(f"{where}.component: expected an int in [0, {c}) for field {name!r}, got {component!r}")


def _in_component(amount: Tensor, components: int, component: int | None) -> Tensor:
    """Per-particle amounts ``[B, N]`` as ``[B, N, C]`` deposits into ``component`` (all if None)."""
    if component is None:
        return amount
    per = amount.new_zeros(*amount.shape, components)
    per[..., component] = amount
    return per


def _field_gradient(ctx: StepContext, field: str, component: int) -> Tensor:
    """``[B, N, D]`` gradient of one component of a field at the start-of-step positions."""
    grid = ctx.field_grid(field)
    return F.gradient(grid, ctx.field(field), ctx.state.pos)[:, :, component]


def _check_channel(rule: Rule, scene: Scene, channel: str | None) -> None:
    if channel is not None and channel not in scene.channels:
        raise ValueError(f"{type(rule).__name__}.channel: the scene has no channel {channel!r}; declare it in channels=")


@dataclass(frozen=True, eq=False)
class Deposit(Rule):
    """Particles add ``amount`` per second to a field at their (new) positions, in the position stage.

    Args:
        field: the field's name. component: which component (None: every component).
        amount: per particle per second (times ``channel``'s value if given).
        kernel: ``"nearest"`` (all into the particle's cell) or ``"linear"`` (spread over the
            2^D nearest cell centers). Both conserve the deposited mass exactly.
    """

    field: str = ""
    amount: float | Tensor = scalar(1.0)
    component: int | None = None
    kernel: Literal["nearest", "linear"] = "linear"
    channel: str | None = None

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel}) if self.channel else frozenset()

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_field(self, scene, self.field, self.component)
        _check_channel(self, scene, self.channel)
        if self.kernel not in ("nearest", "linear"):
            raise ValueError(f"Deposit.kernel: expected 'nearest' or 'linear', got {self.kernel!r}")

    def constrain(self, ctx: StepContext) -> None:
        grid = ctx.field_grid(self.field)
        amount = torch.ones(ctx.pos.shape[:2], dtype=ctx.dtype, device=ctx.device) * (ctx.scalar(self.amount, 2) * ctx.dt)
        if self.channel:
            amount = amount * ctx.value(self.channel)
        amount = torch.where(ctx.acting(), amount, 0.0)
        ctx.add_to_field(self.field, F.deposit(grid, ctx.pos, _in_component(amount, grid.spec.components, self.component),
                                               self.kernel))


@dataclass(frozen=True, eq=False)
class Sense(Rule):
    """Write the field's value at each particle (start of step) into a user channel."""

    field: str = ""
    channel: str = ""
    component: int = 0
    kernel: Literal["nearest", "linear"] = "linear"

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_field(self, scene, self.field, self.component)
        _check_channel(self, scene, self.channel)

    def apply(self, ctx: StepContext) -> None:
        grid = ctx.field_grid(self.field)
        value = F.sample(grid, ctx.field(self.field), ctx.state.pos, self.kernel)[..., self.component]
        ctx.set(self.channel, torch.where(ctx.acting(), value, ctx.value(self.channel)))


@dataclass(frozen=True, eq=False)
class Consume(Rule):
    """Particles take up to ``rate`` per second from their cell (component 0), never more than the
    cell holds however many ask (each then gets the same fraction); the amount taken is added to
    ``channel`` if given."""

    field: str = ""
    rate: float | Tensor = scalar(1.0, "nonnegative")
    channel: str | None = None

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel}) if self.channel else frozenset()

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_field(self, scene, self.field, 0)
        _check_channel(self, scene, self.channel)

    def apply(self, ctx: StepContext) -> None:
        grid = ctx.field_grid(self.field)
        request = torch.ones(ctx.state.pos.shape[:2], dtype=ctx.dtype, device=ctx.device) * (ctx.scalar(self.rate, 2) * ctx.dt)
        taken, removed = F.consume(grid, ctx.field_now(self.field), ctx.state.pos, request, ctx.acting())
        ctx.add_to_field(self.field, -removed)
        if self.channel:
            ctx.set(self.channel, ctx.value(self.channel) + taken)


@dataclass(frozen=True, eq=False)
class Gradient(Rule):
    """Chemotaxis: accelerate at ``strength`` along the field's gradient direction (descending if
    not ``ascending``), where the gradient is larger than 1e-6."""

    field: str = ""
    strength: float | Tensor = scalar(1.0)
    component: int = 0
    ascending: bool = True

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_field(self, scene, self.field, self.component)

    def apply(self, ctx: StepContext) -> None:
        unit, _, _ = safe_unit(_field_gradient(ctx, self.field, self.component), 1e-6)
        sign = 1.0 if self.ascending else -1.0
        ctx.accelerate(unit * (sign * ctx.scalar(self.strength)))


@dataclass(frozen=True, eq=False)
class Current(Rule):
    """Accelerate along the field's gradient itself (magnitude included): ``a = strength * grad f``."""

    field: str = ""
    strength: float | Tensor = scalar(1.0)
    component: int = 0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_field(self, scene, self.field, self.component)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(_field_gradient(ctx, self.field, self.component) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Sync(Rule):
    """Field-coupled oscillators (fireflies, firing neurons), rdpe's ``Sync``.

    Each particle's phase ``theta`` (channel ``phase``, radians in ``[0, 2 pi)``) advances by
    ``2 pi frequency dt``; where the field it senses (start of step) exceeds
    ``detection_threshold``, it then advances further by ``2 pi coupling sin(theta / 2) s dt``
    at the advanced phase (rdpe's order)
    (``s`` the sensed value), which pulls phases toward firing together. When ``theta``
    reaches ``2 pi`` the particle fires: ``theta -= 2 pi`` and it adds ``emit_amount`` (once,
    not per second) to the field at its position, which its neighbors then sense. ``fired``
    (optional channel) is set to 1 in the steps where a particle fires, else 0.

    Args:
        field, component: the field sensed and written.
        phase: the phase channel (declare it: ``channels={"phase": 0}``).
        frequency: natural frequency in Hz. coupling: dimensionless gain per unit of field.
    """

    field: str = ""
    phase: str = "phase"
    frequency: float | Tensor = scalar(1.0, "nonnegative")
    emit_amount: float | Tensor = scalar(1.0, "nonnegative")
    coupling: float | Tensor = scalar(0.5)
    detection_threshold: float | Tensor = scalar(0.0)
    component: int = 0
    fired: str | None = None

    def requires(self) -> frozenset[str]:
        return frozenset({self.phase} | ({self.fired} if self.fired else set()))

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_field(self, scene, self.field, self.component)
        _check_channel(self, scene, self.phase)
        _check_channel(self, scene, self.fired)

    def apply(self, ctx: StepContext) -> None:
        grid = ctx.field_grid(self.field)
        sensed = F.sample(grid, ctx.field(self.field), ctx.state.pos)[..., self.component]
        theta = ctx.value(self.phase)
        step = 2 * math.pi * ctx.dt
        acting = ctx.acting()
        # as rdpe: the natural advance first, then the coupling at the advanced phase
        advanced = theta + step * ctx.scalar(self.frequency, 2)
        nudged = advanced + torch.where(sensed > ctx.scalar(self.detection_threshold, 2),
                                        step * ctx.scalar(self.coupling, 2) * torch.sin(advanced / 2) * sensed, 0.0)
        theta = torch.where(acting, nudged, theta)
        fire = acting & (theta >= 2 * math.pi)
        ctx.set(self.phase, torch.where(fire, torch.remainder(theta, 2 * math.pi), theta))
        if self.fired:
            ctx.set(self.fired, fire.to(ctx.dtype))
        amount = torch.where(fire, torch.ones_like(theta) * ctx.scalar(self.emit_amount, 2), 0.0)
        ctx.add_to_field(self.field, F.deposit(grid, ctx.state.pos, _in_component(amount, grid.spec.components, self.component),
                                               "linear"))


@dataclass(frozen=True, eq=False)
class Physarum(Rule):
    """The slime-mold agent (Jones 2010), 2D: three sensors at ``sensor_distance`` ahead, straight
    and at +-``sensor_angle``, read the trail; the agent keeps its heading if the front reads
    most, turns by ``rotation_angle`` toward the stronger side, or turns randomly (seeded) if both
    sides beat the front; then it moves at ``speed``. Pair it with :class:`Deposit` on the same field.

    Angles in radians, distances in scene units, speed in units/s.
    """

    field: str = ""
    speed: float = 0.5
    sensor_angle: float = math.pi / 4
    sensor_distance: float = 0.05
    rotation_angle: float = math.pi / 4
    component: int = 0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if scene.dim != 2:
            raise ValueError("Physarum: the agent is defined in 2D")
        _check_field(self, scene, self.field, self.component)
        for name in ("speed", "sensor_angle", "sensor_distance", "rotation_angle"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"Physarum.{name}: expected a non-negative number, got {value!r}")

    def apply(self, ctx: StepContext) -> None:
        grid = ctx.field_grid(self.field)
        heading, _, moving = safe_unit(ctx.vel)
        n = ctx.scene.num_particles
        random_dir = torch.stack([torch.cos(a := 2 * math.pi * ctx.uniform(n, stream=1)), torch.sin(a)], -1)
        heading = torch.where(moving[..., None], heading, random_dir)
        side = perpendicular_2d(heading)  # +90 degrees: the left
        c, s = math.cos(self.sensor_angle), math.sin(self.sensor_angle)
        sensors = torch.stack([heading, heading * c + side * s, heading * c - side * s], 2)  # [B, N, 3, 2]
        where = ctx.state.pos[:, :, None, :] + self.sensor_distance * sensors
        reads = F.sample(grid, ctx.field(self.field), where.reshape(ctx.scene.num_worlds, -1, 2))
        front, left, right = reads[..., self.component].reshape(ctx.scene.num_worlds, n, 3).unbind(-1)
        coin = ctx.uniform(n, stream=2) < 0.5
        turn_left = torch.where((left > front) & (right > front), coin, left > right) & ~((front >= left) & (front >= right))
        turn_right = ~turn_left & ~((front >= left) & (front >= right))
        angle = torch.where(turn_left, self.rotation_angle, torch.where(turn_right, -self.rotation_angle, 0.0)).to(ctx.dtype)
        ca, sa = torch.cos(angle)[..., None], torch.sin(angle)[..., None]
        new_heading = heading * ca + perpendicular_2d(heading) * sa
        ctx.vel = torch.where(ctx.acting()[..., None], new_heading * self.speed, ctx.vel)
