"""Conditions, actions and rules that run other rules for some particles only.

rdpe's event rules (``OnCondition``, ``Maybe``, ``Agent`` ...) take WGSL snippets: a condition
(``p.energy < 0.1``) and an action (``p.color = ...``) run per particle. Here:

* a **condition** is a function ``ctx -> [B, N] bool`` (``lambda ctx: ctx.value("energy") < 0.1``);
  it reads the step as it stands (``ctx.value`` gives a channel with the edits of earlier rules);
* an **action** is a :class:`~rdpe_torch.rules.base.Rule`, a sequence of rules, or a function
  ``fn(ctx)`` that writes through ``ctx`` (``ctx.set``, ``ctx.vel``; a returned tensor is an
  acceleration, as for :class:`~rdpe_torch.rules.custom.Custom`).

:func:`run_masked` runs an action for the particles of a mask only: the action runs on a
restricted copy of the step's running values, and its changes are taken where the mask holds
(velocity, position, every channel it set). An action therefore never needs to mask itself:
``Set("state", 2)`` under ``OnCondition`` changes only the particles that meet the condition.

:class:`Nested` is the base of rules holding other rules (the actions): it forwards their pair
terms (renamed ``"<k>:<name>"`` so that two inner rules never clash, and handed back under their
own names), neighbor radii, channels, periodic axes, and validation.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Sequence, Union

import torch
from torch import Tensor

from ..constants import constant
from ..pairwise.terms import PairTerm
from ..params import Input, resolve
from .base import Rule
from .checks import check_scalar, world_view
from .context import stored
from .custom import Custom

if TYPE_CHECKING:
    from ..scene import Scene
    from .context import StepContext

Condition = Callable[["StepContext"], Tensor]
Action = Union[Rule, Callable[["StepContext"], Any], Sequence[Union[Rule, Callable[["StepContext"], Any]]]]

BUILTIN = ("type", "alive", "age")


# ----------------------------------------------------------------------------- conditions
def evaluate(rule: Rule, name: str, condition: Condition, ctx: "StepContext") -> Tensor:
    """``condition(ctx)`` checked to be a ``[B, N]`` bool tensor (errors name the rule and parameter)."""
    value = condition(ctx)
    shape = (ctx.scene.num_worlds, ctx.scene.num_particles)
    if not isinstance(value, Tensor) or value.dtype != torch.bool or tuple(value.shape) != shape:
        got = f"{value.dtype} {tuple(value.shape)}" if isinstance(value, Tensor) else type(value).__name__
        raise ValueError(f"{type(rule).__name__}.{name}: the condition must return a bool tensor [B, N] = {shape}, got {got}")
    return value


def check_callable(rule: Rule, name: str, value: Any, optional: bool = False) -> None:
    if value is None and optional:
        return
    if not callable(value) or isinstance(value, Rule):
        raise TypeError(f"{type(rule).__name__}.{name}: expected a function ctx -> [B, N] bool, got {type(value).__name__}")


# ----------------------------------------------------------------------------- actions
def as_rules(action: Action | None, owner: str = "action") -> tuple[Rule, ...]:
    """An action as a tuple of rules (a function becomes a velocity-stage ``Custom``)."""
    if action is None:
        return ()
    if isinstance(action, Rule):
        return (action,)
    if callable(action):
        return (Custom(fn=action),)
    if isinstance(action, (list, tuple)) and all(isinstance(r, Rule) or callable(r) for r in action):
        return tuple(r if isinstance(r, Rule) else Custom(fn=r) for r in action)
    raise TypeError(f"{owner}: expected a Rule, a list of rules or a function of the step context, "
                    f"got {type(action).__name__}")


def run_rules(ctx: "StepContext", rules: Sequence[Rule], stage: str, group: int = 0) -> None:
    """Run ``rules`` (the nested rules of group ``group``) in ``stage`` on ``ctx``, each reading
    its own pair terms under its own names (see :class:`Nested`)."""
    mine = ctx.sums_by_path.get(ctx.path, {})
    for k, rule in enumerate(rules):
        prefix = f"{group}.{k}:"
        own = {name[len(prefix):]: v for name, v in mine.items() if name.startswith(prefix)}
        path = ctx.path + (group, k)  # its own random streams too
        inner = ctx.derived(path=path, sums_by_path={**ctx.sums_by_path, path: own})
        if stage == "velocity":
            rule.apply(inner)
        else:
            rule.constrain(inner)


def run_masked(ctx: "StepContext", rules: Sequence[Rule], mask: Tensor, stage: str, group: int = 0) -> None:
    """Run ``rules`` for the particles where ``mask [B, N]`` holds; their changes are merged there only."""
    if not rules:
        return
    child = ctx.restricted(mask)
    run_rules(child, rules, stage, group)
    ctx.merge(child, mask)


@dataclass(frozen=True, eq=False)
class Nested(Rule):
    """A rule that holds rules (its actions). Subclasses say which with :meth:`groups`: a tuple of
    rule tuples (e.g. ``then`` and ``else``); group ``g``'s ``k``-th rule runs with
    ``run_masked(..., group=g)``."""

    registered: ClassVar[bool] = False

    def groups(self) -> tuple[tuple[Rule, ...], ...]:
        return ()

    def _inner(self) -> tuple[Rule, ...]:
        return tuple(r for g in self.groups() for r in g)

    @property
    def velocity_constraint(self) -> bool:  # type: ignore[override]
        return any(r.velocity_constraint for r in self._inner())

    def pair_terms(self) -> tuple[PairTerm, ...]:
        out = []
        for g, rules in enumerate(self.groups()):
            for k, rule in enumerate(rules):
                out += [dataclasses.replace(t, name=f"{g}.{k}:{t.name}") for t in rule.pair_terms()]
        return tuple(out) + self.own_terms()

    def own_terms(self) -> tuple[PairTerm, ...]:
        """Pair terms the wrapper itself reads (not its actions')."""
        return ()

    def neighbor_radius(self):
        radii = [r.neighbor_radius() for r in self._inner() if r.neighbor_radius() is not None]
        if not radii:
            return None
        if all(isinstance(r, (int, float)) for r in radii):
            return max(radii)
        out = None
        for r in radii:
            r = r if isinstance(r, Tensor) else torch.tensor(float(r))
            out = r if out is None else torch.maximum(out, r.to(out.device, out.dtype))
        return out

    def periodic_axes(self, dim: int) -> tuple[int, ...]:
        return tuple(sorted({a for r in self._inner() for a in r.periodic_axes(dim)}))

    def declared_channels(self) -> dict:
        return {name: spec for r in self._inner() for name, spec in r.declared_channels().items()}

    def produced_types(self) -> tuple[int, ...]:
        return tuple(t for r in self._inner() for t in r.produced_types())

    def requires(self) -> frozenset[str]:
        return frozenset().union(*(r.requires() for r in self._inner())) if self._inner() else frozenset()

    def validate(self, scene: "Scene") -> None:
        super().validate(scene)
        for rule in self._inner():
            try:
                rule.validate(scene)
            except (ValueError, TypeError) as err:
                raise type(err)(f"{type(self).__name__} action {rule.label}: {err}") from None


# ----------------------------------------------------------------------------- channel helpers
def check_channel(rule: Rule, field: str, name: Any, scene: "Scene", *, kinds: Sequence[str] | None = None,
                  components: Sequence[int] | None = None, builtin: bool = True) -> None:
    """``name`` is a channel of the scene (a user channel, or type/alive/age if ``builtin``), of
    one of ``kinds`` ("float", "int", "bool") and ``components`` if given."""
    where = f"{type(rule).__name__}.{field}"
    if not isinstance(name, str) or not name:
        raise TypeError(f"{where}: expected a channel name, got {name!r}")
    if name in BUILTIN:
        if not builtin:
            raise ValueError(f"{where}: {name!r} is a built-in channel; this rule needs a user channel")
        kind = {"type": "int", "alive": "bool", "age": "float"}[name]
        comps = 0
    elif name in scene.channels:
        spec = scene.channels[name]
        kind, comps = spec.kind, spec.components
    else:
        raise ValueError(f"{where}: the scene has no channel {name!r}; declare it, e.g. "
                         f"Simulation(channels={{{name!r}: 0}})")
    if kinds is not None and kind not in kinds:
        raise ValueError(f"{where}: channel {name!r} is {kind}; expected {' or '.join(kinds)}")
    if components is not None and comps not in components:
        raise ValueError(f"{where}: channel {name!r} has {comps} components; expected {' or '.join(map(str, components))}")


def full_like(value: Any, like: Tensor) -> Tensor:
    """``value`` (a number or a broadcastable tensor) as a tensor like ``like`` (a device fill for
    numbers: no host-to-device copy inside a step)."""
    if isinstance(value, Tensor):
        return value.to(like.dtype).expand_as(like) if value.dim() <= like.dim() else value.to(like.dtype)
    return torch.full_like(like, value)


def read_float(ctx: "StepContext", name: str) -> Tensor:
    """A channel's current value in the scene's float dtype (int and bool channels converted)."""
    value = ctx.value(name)
    return value if value.dtype == ctx.dtype else value.to(ctx.dtype)


def write_alive(ctx: "StepContext", name: str, value: Tensor, where: Tensor | None = None) -> None:
    """Set a channel for alive particles only (and where ``where [B, N]``), keeping the others."""
    keep = ctx.alive() if where is None else ctx.alive() & where
    old = ctx.value(name)
    if keep.dim() < old.dim():
        keep = keep[..., None]
    value = stored(ctx, name, value, old.dtype) if isinstance(value, Tensor) else value
    ctx.set(name, torch.where(keep, value, old))


def operand(ctx: "StepContext", value: Any, ndim: int = 2) -> Any:
    """A rule operand: a channel name (its current value, as float) or a scalar parameter."""
    if isinstance(value, str):
        out = read_float(ctx, value)
        return out
    return ctx.scalar(value, ndim)


def check_operand(rule: Rule, field: str, value: Any, scene: "Scene", check: str = "any") -> None:
    """A channel name or a scalar parameter (number, ``[B]`` tensor, Input)."""
    if isinstance(value, str):
        check_channel(rule, field, value, scene)
    else:
        check_scalar(rule, field, value, scene, check=check)  # type: ignore[arg-type]


# ----------------------------------------------------------------------------- the basic actions
@dataclass(frozen=True, eq=False)
class Set(Rule):
    """Set a channel (or ``"vel"``) to ``value``: a number or bool, D/C numbers for a vector
    channel, a ``[B]`` tensor, an Input, another channel's name, or a function ``ctx -> tensor``
    of the channel's shape. Acts in the velocity stage, for alive particles (under an event rule:
    for the particles of its condition)."""

    channel: str = ""
    value: Any = 0.0

    def requires(self) -> frozenset[str]:
        names = set() if self.channel == "vel" else {self.channel}
        if isinstance(self.value, str):
            names.add(self.value)
        return frozenset(names)

    def validate(self, scene: "Scene") -> None:
        if self.channel != "vel":
            check_channel(self, "channel", self.channel, scene)
        value = self.value
        if isinstance(value, str):
            check_channel(self, "value", value, scene)
        elif isinstance(value, (bool, int, float, Input, Tensor)):
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                check_scalar(self, "value", value, scene)
        elif isinstance(value, (list, tuple)):
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise ValueError(f"{type(self).__name__}.value: expected numbers, got {value!r}")
            width = scene.dim if self.channel == "vel" else getattr(scene.channels.get(self.channel), "components", 0)
            if len(value) != width:
                raise ValueError(f"{type(self).__name__}.value: {self.channel!r} has {width} components, got {len(value)} values")
        elif not callable(value):
            raise TypeError(f"{type(self).__name__}.value: expected a number, a channel name, a tensor or a function, got {type(value).__name__}")

    def target(self, ctx: "StepContext") -> Tensor:
        return ctx.vel if self.channel == "vel" else ctx.value(self.channel)

    def raw(self, ctx: "StepContext", like: Tensor) -> Tensor:
        """The value as a tensor broadcastable to ``like``, not yet in ``like``'s dtype (numbers
        for an int channel stay integers, or float64: every int32 value exact)."""
        value = self.value
        integer = not like.is_floating_point() and like.dtype != torch.bool
        if isinstance(value, str):
            return ctx.value(value)
        if isinstance(value, Input):
            found = resolve(value, ctx.inputs)
            if value.per_particle is None:
                return world_view(found, like.dim())
            return found[..., None] if found.dim() < like.dim() else found
        if callable(value) and not isinstance(value, Tensor):
            return value(ctx)
        if isinstance(value, (list, tuple)):
            return constant(tuple(float(v) for v in value), torch.float64 if integer else ctx.dtype, ctx.device)
        if isinstance(value, bool):
            return constant(value, torch.bool, ctx.device)
        if integer and isinstance(value, (int, float)):
            return constant(value, torch.int64 if isinstance(value, int) else torch.float64, ctx.device)
        return ctx.param(value, like.dim())

    def resolved(self, ctx: "StepContext", like: Tensor) -> Tensor:
        value = stored(ctx, self.channel, self.raw(ctx, like), like.dtype)
        return torch.broadcast_to(value, like.shape)

    def apply(self, ctx: "StepContext") -> None:
        old = self.target(ctx)
        new = self.resolved(ctx, old)
        keep = ctx.alive()
        keep = keep.reshape(*keep.shape, *([1] * (old.dim() - 2)))
        new = torch.where(keep, new, old)
        if self.channel == "vel":
            ctx.vel = new
        else:
            ctx.set(self.channel, new)


@dataclass(frozen=True, eq=False)
class Add(Set):
    """Add ``value`` to a channel (or ``"vel"``) each step; with ``per_second`` it is a rate
    (``value * dt`` per step). Values as for :class:`Set`."""

    per_second: bool = False

    def resolved(self, ctx: "StepContext", like: Tensor) -> Tensor:
        if like.is_floating_point() or like.dtype == torch.bool:
            amount = super().resolved(ctx, like if like.is_floating_point() else like.to(ctx.dtype))
            if self.per_second:
                amount = amount * ctx.dt
            return like + amount.to(like.dtype) if like.is_floating_point() else (like.to(ctx.dtype) + amount).to(like.dtype)
        # an int channel: integer arithmetic (int64), or float64 for fractional amounts and rates
        amount = self.raw(ctx, like)
        if self.per_second:
            amount = amount.to(torch.float64) * ctx.dt
        if amount.is_floating_point():
            total = like.to(torch.float64) + amount.to(torch.float64)
        else:
            total = like.to(torch.int64) + amount.to(torch.int64)
        return torch.broadcast_to(stored(ctx, self.channel, total, like.dtype), like.shape)
