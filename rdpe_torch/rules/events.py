"""Event rules: run an action for the particles of a condition, an interval, a chance, a birth
or a death; ``Die`` kills on a condition.

Conditions and actions are described in :mod:`rdpe_torch.rules.actions`: a condition is a
function ``ctx -> [B, N] bool``, an action a rule, a list of rules or a function of the step
context, run only for the particles that qualify (their changes are merged there only). Only
alive particles qualify (rdpe skips dead slots), except for ``OnDeath``.

Each event rule runs its action's velocity stage (``apply``) in the velocity stage and its
position stage (``constrain``) in the position stage, evaluating its condition afresh in each,
on the values of that moment. ``OnSpawn`` and ``OnDeath`` act in the position stage only (after
emitters, which revive there, and after every velocity-stage death): there they run the
action's ``apply`` and then its ``constrain``.

Times: rdpe's ``uniforms.time`` during a frame is the time at its end, ``t = t0 + dt`` where
``t0`` is the world's time at the start of the step (``state.time``, float64). An interval
boundary ``k I`` is reached in the step where ``t0 < k I <= t0 + dt`` (within 1e-9 of an
interval, so accumulated float64 times hit exact boundaries).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..scene import Scene
from .actions import (
    Action,
    Condition,
    Nested,
    as_rules,
    check_callable,
    check_channel,
    evaluate,
    run_masked,
    run_rules,
)
from .base import Rule
from .checks import scalar
from .context import StepContext
from .slots import born, died

_BOUNDARY_TOLERANCE = 1e-9


def interval_reached(t0: Tensor, dt: float, interval: Any, phase: Tensor | None = None) -> Tensor:
    """Whether a multiple of ``interval`` lies in ``(t0 + φ I, t0 + φ I + dt]`` (float64; ``t0 [B]``,
    ``interval`` a number or ``[B]``, ``phase`` an optional ``[B, N]`` fraction of the interval).
    Returns ``[B]`` (no phase) or ``[B, N]``."""
    t0 = t0.to(torch.float64)
    interval = interval.to(torch.float64) if isinstance(interval, Tensor) else float(interval)
    if phase is not None:
        t0 = t0[:, None]
        if isinstance(interval, Tensor):
            interval = interval.reshape(-1, 1)
        t0 = t0 + phase.to(torch.float64) * interval
    now = torch.floor((t0 + dt) / interval + _BOUNDARY_TOLERANCE)
    before = torch.floor(t0 / interval + _BOUNDARY_TOLERANCE)
    return now != before


def _interval(ctx: StepContext, value: Any) -> Any:
    """An interval parameter: a number, or a ``[B]`` tensor (an Input's current value; a value that
    is not positive fires never, as an infinite interval would)."""
    value = ctx.scalar(value, 1)
    if isinstance(value, Tensor):
        value = value.reshape(-1).to(torch.float64)
        return torch.where(value > 0, value, torch.inf)
    return value


@dataclass(frozen=True, eq=False)
class _Event(Nested):
    """An action run for the particles that :meth:`qualify` (subclasses declare ``action``,
    after their own parameters, in rdpe's order)."""

    def groups(self):
        return (as_rules(self.action, f"{type(self).__name__}.action"),)

    def validate(self, scene: Scene) -> None:
        if self.action is None:  # type: ignore[attr-defined]
            raise ValueError(f"{type(self).__name__}.action: required (a rule, a list of rules or a function)")
        super().validate(scene)

    def qualify(self, ctx: StepContext) -> Tensor:
        raise NotImplementedError

    def apply(self, ctx: StepContext) -> None:
        run_masked(ctx, self.groups()[0], self.qualify(ctx) & ctx.alive(), "velocity")

    def constrain(self, ctx: StepContext) -> None:
        run_masked(ctx, self.groups()[0], self.qualify(ctx) & ctx.alive(), "position")


@dataclass(frozen=True, eq=False)
class OnCondition(_Event):
    """Run ``action`` for the alive particles where ``condition(ctx)`` holds (rdpe's ``if cond { action }``)."""

    condition: Condition = None  # type: ignore[assignment]
    action: Action = None  # type: ignore[assignment]

    def validate(self, scene: Scene) -> None:
        check_callable(self, "condition", self.condition)
        super().validate(scene)

    def qualify(self, ctx: StepContext) -> Tensor:
        return evaluate(self, "condition", self.condition, ctx)


@dataclass(frozen=True, eq=False)
class Trigger(OnCondition):
    """rdpe's ``Trigger``: the same as :class:`OnCondition`."""


@dataclass(frozen=True, eq=False)
class Gate(OnCondition):
    """rdpe's ``Gate``: the same as :class:`OnCondition`."""


@dataclass(frozen=True, eq=False)
class OnInterval(_Event):
    """Run ``action`` for every alive particle in the steps where the world's time crosses a
    multiple of ``interval`` seconds (``floor(t / I) > floor((t - dt) / I)``, ``t`` the step's end)."""

    interval: float | Tensor = scalar(1.0, "positive")
    action: Action = None  # type: ignore[assignment]

    def qualify(self, ctx: StepContext) -> Tensor:
        fires = interval_reached(ctx.time, ctx.dt, _interval(ctx, self.interval))
        return fires[:, None].expand(ctx.scene.num_worlds, ctx.scene.num_particles)


@dataclass(frozen=True, eq=False)
class Periodic(_Event):
    """Run ``action`` every ``interval`` seconds, per particle shifted by the float channel
    ``phase`` (a fraction of the interval; none: all in step): it fires where
    ``floor((t + φ I) / I)`` changes during the step."""

    interval: float | Tensor = scalar(1.0, "positive")
    action: Action = None  # type: ignore[assignment]
    phase: str | None = None

    def requires(self) -> frozenset[str]:
        return super().requires() | ({self.phase} if self.phase else set())

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if self.phase is not None:
            check_channel(self, "phase", self.phase, scene, kinds=("float",), components=(0,))

    def qualify(self, ctx: StepContext) -> Tensor:
        interval = _interval(ctx, self.interval)
        if self.phase is None:
            fires = interval_reached(ctx.time, ctx.dt, interval)
            return fires[:, None].expand(ctx.scene.num_worlds, ctx.scene.num_particles)
        return interval_reached(ctx.time, ctx.dt, interval, ctx.value(self.phase))


@dataclass(frozen=True, eq=False)
class Maybe(_Event):
    """Run ``action`` for each alive particle with ``probability`` per step (rdpe: per frame),
    drawn from the rule's seeded stream (rdpe's ``sin`` hash of index and wall-clock time is the
    same for every Maybe rule of a frame; each Maybe rule here has its own numbers)."""

    probability: float | Tensor = scalar(0.5, "fraction")
    action: Action = None  # type: ignore[assignment]

    def qualify(self, ctx: StepContext) -> Tensor:
        return ctx.uniform(ctx.scene.num_particles, stream=7) < ctx.scalar(self.probability, 2)


@dataclass(frozen=True, eq=False)
class Switch(Nested):
    """Run ``then_rule`` for the alive particles where ``condition`` holds and ``else_rule`` (if
    any) for the others. Any rule may be switched, neighbor rules too (rdpe drops a Switch whose
    inner rule reads neighbors)."""

    condition: Condition = None  # type: ignore[assignment]
    then_rule: Action = None  # type: ignore[assignment]
    else_rule: Action | None = None

    def groups(self):
        return (as_rules(self.then_rule, "Switch.then_rule"), as_rules(self.else_rule, "Switch.else_rule"))

    def validate(self, scene: Scene) -> None:
        check_callable(self, "condition", self.condition)
        if self.then_rule is None:
            raise ValueError("Switch.then_rule: required")
        super().validate(scene)

    def _run(self, ctx: StepContext, stage: str) -> None:
        cond = evaluate(self, "condition", self.condition, ctx)
        alive = ctx.alive()
        then, other = self.groups()
        run_masked(ctx, then, cond & alive, stage, group=0)
        run_masked(ctx, other, ~cond & alive, stage, group=1)

    def apply(self, ctx: StepContext) -> None:
        self._run(ctx, "velocity")

    def constrain(self, ctx: StepContext) -> None:
        self._run(ctx, "position")


@dataclass(frozen=True, eq=False)
class _LifeEvent(_Event):
    """An action for particles whose ``alive`` flag changed this step (position stage only)."""

    action: Action = None  # type: ignore[assignment]

    def requires(self) -> frozenset[str]:
        return super().requires() | {"alive"}

    def apply(self, ctx: StepContext) -> None:
        pass

    def constrain(self, ctx: StepContext) -> None:
        mask = self.qualify(ctx)
        rules = self.groups()[0]
        if not rules:
            return
        child = ctx.restricted(mask)
        # the action acts on these particles as rules act on alive ones (the dead included, for OnDeath)
        alive_now = ctx.alive()
        pretend = alive_now | mask
        child.changes.edits["alive"] = pretend
        run_rules(child, rules, "velocity")
        run_rules(child, rules, "position")
        if child.changes.edits.get("alive") is pretend:  # the action did not change alive: keep the true flags
            child.changes.edits["alive"] = alive_now
        else:  # the action changed alive: the slots alive only in pretence stay dead
            child.changes.edits["alive"] = child.changes.edits["alive"] & ~(pretend & ~alive_now)
        ctx.merge(child, mask)


@dataclass(frozen=True, eq=False)
class OnSpawn(_LifeEvent):
    """Run ``action`` for the particles revived this step (by the rules before it): put it
    after the emitters. Each birth fires it once (see :mod:`rdpe_torch.rules.slots`). rdpe runs
    OnSpawn right after its emitters, at the start of the frame."""

    def qualify(self, ctx: StepContext) -> Tensor:
        return born(ctx)


@dataclass(frozen=True, eq=False)
class OnDeath(_LifeEvent):
    """Run ``action`` for the particles that died this step, like rdpe's OnDeath after
    integration; it sees deaths of the velocity stage and of the position-stage rules before it,
    each once (see :mod:`rdpe_torch.rules.slots`: a slot that died is not refilled in the same step)."""

    def qualify(self, ctx: StepContext) -> Tensor:
        return died(ctx)


@dataclass(frozen=True, eq=False)
class Die(Rule):
    """Kill the alive particles where ``condition(ctx)`` holds (velocity stage): ``channel``
    (default ``alive``; any bool or int channel, set to False / 0) is cleared."""

    condition: Condition = None  # type: ignore[assignment]
    channel: str = "alive"

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel, "alive"})

    def validate(self, scene: Scene) -> None:
        check_callable(self, "condition", self.condition)
        check_channel(self, "channel", self.channel, scene, kinds=("bool", "int"))

    def apply(self, ctx: StepContext) -> None:
        hit = evaluate(self, "condition", self.condition, ctx) & ctx.alive()
        old = ctx.value(self.channel)
        ctx.set(self.channel, torch.where(hit, torch.zeros((), dtype=old.dtype, device=old.device), old))
