"""Typed behaviour: ``Typed`` (restrict any rule to a type), ``Convert`` (type change on contact
or spontaneously), ``Chase`` and ``Evade`` (nearest target of a type).

Types are read from the start-of-step snapshot: a particle converted during a step behaves as
its old type until the step ends (rdpe lets later rules and neighbors see the change at once,
so its results depend on order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from .base import Rule, Scene, StepContext, check_scalar
from .neighbor_base import NeighborRule


def _check_type(rule: Rule, name: str, value, scene: Scene, optional: bool = False) -> None:
    if value is None and optional:
        return
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(f"{type(rule).__name__}.{name}: expected a type id (an int >= 0), got {value!r}")
    if scene.num_types is not None and value >= scene.num_types:
        raise ValueError(f"{type(rule).__name__}.{name}: type {value} is not below the scene's {scene.num_types} types")


@dataclass(frozen=True, eq=False)
class Typed(Rule):
    """Apply ``rule`` to particles of ``self_type`` only; for a neighbor rule, count only
    neighbors of ``other_type`` (any type if None). Works for any rule (rdpe silently drops
    non-neighbor rules wrapped in Typed).
    """

    rule: Rule = None  # type: ignore[assignment]
    self_type: int = 0
    other_type: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.rule, Rule):
            raise TypeError(f"Typed.rule: expected a Rule, got {type(self.rule).__name__}")

    @property
    def conservative(self) -> bool:  # type: ignore[override]
        return False

    def neighbor_radius(self):
        return self.rule.neighbor_radius()

    def requires(self) -> frozenset[str]:
        return self.rule.requires() | {"type"}

    def prepare(self, scene: Scene) -> "Typed":
        inner = self.rule.prepare(scene)
        return self if inner is self.rule else Typed(inner, self.self_type, self.other_type, name=self.name)

    def validate(self, scene: Scene) -> None:
        _check_type(self, "self_type", self.self_type, scene)
        _check_type(self, "other_type", self.other_type, scene, optional=True)
        self.rule.validate(scene)

    def _mask(self, ctx: StepContext) -> Tensor:
        return ctx.state.type == self.self_type

    def _child(self, ctx: StepContext) -> StepContext:
        child = ctx.restricted(self.other_type)
        child.particle_mask = self._mask(ctx) if ctx.particle_mask is None else ctx.particle_mask & self._mask(ctx)
        return child

    def apply(self, ctx: StepContext) -> None:
        child = self._child(ctx)
        self.rule.apply(child)
        ctx.merge(child, self._mask(ctx))

    def constrain(self, ctx: StepContext) -> None:
        child = self._child(ctx)
        self.rule.constrain(child)
        ctx.merge(child, self._mask(ctx))


@dataclass(frozen=True, eq=False)
class Convert(Rule):
    """Turn particles of ``from_type`` into ``to_type``, seeded.

    With ``trigger_type``, conversion is by contact with neighbors of that type within
    ``radius``, and each contact is an independent chance; without it, conversion is
    spontaneous (e.g. recovery). Give exactly one of:

    * ``rate``: events per second (per contact), ``P = 1 - exp(-rate * contacts * dt)``;
      independent of the step size.
    * ``probability``: per step (per contact), ``P = 1 - (1 - p) ** contacts`` (rdpe's semantics).
    """

    from_type: int = 0
    to_type: int = 1
    trigger_type: int | None = None
    radius: float | Tensor | None = None
    rate: float | Tensor | None = None
    probability: float | Tensor | None = None

    def neighbor_radius(self):
        return self.radius if self.trigger_type is not None else None

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def validate(self, scene: Scene) -> None:
        _check_type(self, "from_type", self.from_type, scene)
        _check_type(self, "to_type", self.to_type, scene)
        _check_type(self, "trigger_type", self.trigger_type, scene, optional=True)
        if (self.rate is None) == (self.probability is None):
            raise ValueError("Convert: give exactly one of rate (per second) or probability (per step)")
        if self.rate is not None:
            check_scalar(self, "rate", self.rate, scene, nonnegative=True)
        else:
            check_scalar(self, "probability", self.probability, scene, nonnegative=True)
            if isinstance(self.probability, (int, float)) and self.probability > 1:
                raise ValueError(f"Convert.probability: expected at most 1, got {self.probability}")
        if self.trigger_type is not None:
            if self.radius is None:
                raise ValueError("Convert.radius: required with a trigger_type (the contact distance)")
            check_scalar(self, "radius", self.radius, scene, positive=True)
        elif self.radius is not None:
            raise ValueError("Convert.radius: only meaningful with a trigger_type")

    def apply(self, ctx: StepContext) -> None:
        types = ctx.state.type
        if self.trigger_type is not None:
            p = ctx.pairs(self.radius)
            contacts = p.count(p.gather(types) == self.trigger_type)
        else:
            contacts = torch.ones(types.shape, dtype=ctx.dtype, device=ctx.device)
        if self.rate is not None:
            chance = 1 - torch.exp(-ctx.scalar(self.rate, 2) * contacts * ctx.dt)
        else:
            chance = 1 - torch.pow(1 - ctx.param(self.probability, 2), contacts)
        hit = (ctx.uniform(ctx.scene.num_particles) < chance) & (types == self.from_type) & ctx.state.alive_mask()
        ctx.set("type", torch.where(hit, self.to_type, ctx.value("type")))


def _nearest_of_type(ctx: StepContext, radius, target_type: int) -> tuple[Tensor, Tensor]:
    """(unit vector to the nearest neighbor of ``target_type`` within ``radius``, whether found)."""
    p = ctx.pairs(radius)
    candidate = p.mask & (p.gather(ctx.state.type) == target_type)
    d2 = torch.where(candidate, p.dist2, math.inf)
    nearest = d2.argmin(-1, keepdim=True)
    found = candidate.any(-1)
    unit = torch.gather(p.unit, 2, nearest[..., None].expand(-1, -1, -1, ctx.scene.dim)).squeeze(2)
    return unit, found


@dataclass(frozen=True, eq=False)
class Chase(NeighborRule):
    """Particles of ``self_type`` accelerate at ``strength`` toward the nearest ``target_type`` within ``radius``."""

    self_type: int = 0
    target_type: int = 1
    radius: float | Tensor = 0.3
    strength: float | Tensor = 1.0

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_type(self, "self_type", self.self_type, scene)
        _check_type(self, "target_type", self.target_type, scene)
        check_scalar(self, "strength", self.strength, scene)

    def apply(self, ctx: StepContext) -> None:
        unit, found = _nearest_of_type(ctx, self.radius, self.target_type)
        act = (found & (ctx.state.type == self.self_type))[..., None]
        ctx.accelerate(torch.where(act, unit, 0.0) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Evade(NeighborRule):
    """Particles of ``self_type`` accelerate at ``strength`` away from the nearest ``threat_type`` within ``radius``."""

    self_type: int = 1
    threat_type: int = 0
    radius: float | Tensor = 0.3
    strength: float | Tensor = 1.0

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_type(self, "self_type", self.self_type, scene)
        _check_type(self, "threat_type", self.threat_type, scene)
        check_scalar(self, "strength", self.strength, scene)

    def apply(self, ctx: StepContext) -> None:
        unit, found = _nearest_of_type(ctx, self.radius, self.threat_type)
        act = (found & (ctx.state.type == self.self_type))[..., None]
        ctx.accelerate(-torch.where(act, unit, 0.0) * ctx.scalar(self.strength))
