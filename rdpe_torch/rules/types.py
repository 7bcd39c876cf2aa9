"""Typed behaviour: ``Typed`` (restrict any rule to a type), ``Convert`` (type change on contact
or spontaneously), ``Chase`` and ``Evade`` (nearest target of a type).

Types are read from the start-of-step snapshot: a particle converted during a step behaves as
its old type until the step ends (rdpe lets later rules and neighbors see the change at once,
so its results depend on order).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch
from torch import Tensor

from ..pairwise.terms import PairTerm
from .base import NeighborRule, Rule
from .checks import scalar
from .context import StepContext


def check_type(rule: Rule, name: str, value, scene, optional: bool = False) -> None:
    """``value`` is a type id of the scene (or None when ``optional``)."""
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

    @property
    def velocity_constraint(self) -> bool:  # type: ignore[override]
        return self.rule.velocity_constraint

    @property
    def dissipative(self) -> bool:  # type: ignore[override]
        return self.rule.dissipative

    def neighbor_radius(self):
        return self.rule.neighbor_radius()

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return tuple(t.restricted(self.self_type, self.other_type) for t in self.rule.pair_terms())

    def periodic_axes(self, dim: int) -> tuple[int, ...]:
        return self.rule.periodic_axes(dim)

    def declared_channels(self) -> dict:
        return self.rule.declared_channels()

    def produced_types(self) -> tuple[int, ...]:
        return self.rule.produced_types()

    def requires(self) -> frozenset[str]:
        return self.rule.requires() | {"type"}

    def prepare(self, scene) -> "Typed":
        inner = self.rule.prepare(scene)
        return self if inner is self.rule else Typed(inner, self.self_type, self.other_type, name=self.name)

    def validate(self, scene) -> None:
        check_type(self, "self_type", self.self_type, scene)
        check_type(self, "other_type", self.other_type, scene, optional=True)
        self.rule.validate(scene)
        for term in self.rule.pair_terms():
            if self.other_type is not None and term.neighbor_type not in (None, self.other_type):
                raise ValueError(f"Typed.other_type: {self.other_type} contradicts the neighbor type "
                                 f"{term.neighbor_type} that {self.rule.label} already reads")

    def _child(self, ctx: StepContext) -> tuple[StepContext, Tensor]:
        mask = ctx.state.type == self.self_type
        return ctx.restricted(mask, self.other_type), mask

    def apply(self, ctx: StepContext) -> None:
        child, mask = self._child(ctx)
        self.rule.apply(child)
        ctx.merge(child, mask)

    def constrain(self, ctx: StepContext) -> None:
        child, mask = self._child(ctx)
        self.rule.constrain(child)
        ctx.merge(child, mask)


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
    radius: float | Tensor | None = scalar(None, "positive", optional=True)
    rate: float | Tensor | None = scalar(None, "nonnegative", optional=True)
    probability: float | Tensor | None = scalar(None, "fraction", optional=True)

    def pair_terms(self) -> tuple[PairTerm, ...]:
        if self.trigger_type is None:
            return ()
        return (PairTerm("contacts", 1.0, self.radius, own_type=self.from_type, neighbor_type=self.trigger_type),)

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def produced_types(self) -> tuple[int, ...]:
        return (self.to_type,) if isinstance(self.to_type, int) else ()

    def validate(self, scene) -> None:
        super().validate(scene)
        check_type(self, "from_type", self.from_type, scene)
        check_type(self, "to_type", self.to_type, scene)
        check_type(self, "trigger_type", self.trigger_type, scene, optional=True)
        if (self.rate is None) == (self.probability is None):
            raise ValueError("Convert: give exactly one of rate (per second) or probability (per step)")
        if self.trigger_type is not None and self.radius is None:
            raise ValueError("Convert.radius: required with a trigger_type (the contact distance)")
        if self.trigger_type is None and self.radius is not None:
            raise ValueError("Convert.radius: only meaningful with a trigger_type")

    def apply(self, ctx: StepContext) -> None:
        types = ctx.state.type
        if self.trigger_type is not None:
            contacts = ctx.sums()["contacts"]
        else:
            contacts = torch.ones(types.shape, dtype=ctx.dtype, device=ctx.device)
        if self.rate is not None:
            chance = 1 - torch.exp(-ctx.scalar(self.rate, 2) * contacts * ctx.dt)
        else:
            chance = 1 - torch.pow(1 - ctx.param(self.probability, 2), contacts)
        hit = (ctx.uniform(ctx.scene.num_particles) < chance) & (types == self.from_type) & ctx.state.alive_mask()
        ctx.set("type", torch.where(hit, self.to_type, ctx.value("type")))


def toward(p):
    """The unit vector to the neighbor (0 if coincident)."""
    return p.unit


def distance(p):
    """The distance to the neighbor."""
    return p.dist


@dataclass(frozen=True, eq=False)
class _Pursuit(NeighborRule):
    """Particles of ``self_type`` accelerate at ``strength`` relative to the nearest particle of
    :meth:`_target` within ``radius``: toward it (``sign = +1``, Chase) or away (-1, Evade)."""

    sign: ClassVar[float] = 1.0

    def _target(self) -> int:
        raise NotImplementedError

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def validate(self, scene) -> None:
        super().validate(scene)
        check_type(self, "self_type", self.self_type, scene)  # type: ignore[attr-defined]
        check_type(self, "target_type" if self.sign > 0 else "threat_type", self._target(), scene)

    def pair_terms(self) -> tuple[PairTerm, ...]:
        kw = dict(reduce="nearest", own_type=self.self_type, neighbor_type=self._target())  # type: ignore[attr-defined]
        return (PairTerm("nearest", toward, self.radius, **kw),  # type: ignore[attr-defined]
                PairTerm("distance", distance, self.radius, **kw))  # type: ignore[attr-defined]

    def apply(self, ctx: StepContext) -> None:
        unit, found = ctx.sums()["nearest"]
        # rdpe steers only when the nearest target is farther than 1e-3 (rules.rs 6436, 6447)
        far = ctx.sums()["distance"].value > 1e-3
        act = (found & far & (ctx.state.type == self.self_type))[..., None]  # type: ignore[attr-defined]
        ctx.accelerate(torch.where(act, unit, 0.0) * (self.sign * ctx.scalar(self.strength)))  # type: ignore[attr-defined]


@dataclass(frozen=True, eq=False)
class Chase(_Pursuit):
    """Particles of ``self_type`` accelerate at ``strength`` toward the nearest ``target_type`` within ``radius``."""

    self_type: int = 0
    target_type: int = 1
    radius: float | Tensor = scalar(0.3, "positive")
    strength: float | Tensor = scalar(1.0)

    def _target(self) -> int:
        return self.target_type


@dataclass(frozen=True, eq=False)
class Evade(_Pursuit):
    """Particles of ``self_type`` accelerate at ``strength`` away from the nearest ``threat_type`` within ``radius``."""

    self_type: int = 1
    threat_type: int = 0
    radius: float | Tensor = scalar(0.3, "positive")
    strength: float | Tensor = scalar(1.0)
    sign: ClassVar[float] = -1.0

    def _target(self) -> int:
        return self.threat_type
