"""State machines: ``State`` (a transition table) and ``Agent`` (states with entry, update and
exit actions, a state timer, and guarded transitions by priority).

Per-particle state ids live in an int (or float) channel; every step acts on all particles of
all worlds at once, one masked pass per state (no loop over particles). Conditions and actions
are those of :mod:`rdpe_torch.rules.actions`: conditions ``ctx -> [B, N] bool``, actions rules
or functions of the step context, run only for the particles in the state concerned.

Both act in the velocity stage, for alive particles, and follow rdpe's generated code line by
line (``rules.rs`` State and Agent arms): the transition blocks run in the order the states are
listed, each reading the state as the previous blocks left it, so ``A -> B -> C`` can cascade
within one step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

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
)
from .context import StepContext


def _check_id(owner: str, value) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < 0:
        raise ValueError(f"{owner}: expected a state id (an int >= 0), got {value!r}")


def _set_state(ctx: StepContext, channel: str, mask: Tensor, to: int) -> None:
    old = ctx.value(channel)
    ctx.set(channel, torch.where(mask, torch.full_like(old, to), old))


@dataclass(frozen=True, eq=False)
class State(Nested):
    """A transition table on the state channel ``channel``: for each ``(from, to, condition)``
    in order, alive particles in state ``from`` where ``condition(ctx)`` holds move to ``to``.
    Later entries see earlier moves (rdpe's sequence of ``if p.f == from && cond { p.f = to }``)."""

    channel: str = "state"
    transitions: Sequence[tuple[int, int, Condition]] = ()

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel})

    def validate(self, scene: Scene) -> None:
        check_channel(self, "channel", self.channel, scene, kinds=("int", "float"), components=(0,))
        for k, entry in enumerate(self.transitions):
            if not (isinstance(entry, (tuple, list)) and len(entry) == 3):
                raise ValueError(f"State.transitions[{k}]: expected (from, to, condition), got {entry!r}")
            _check_id(f"State.transitions[{k}] from", entry[0])
            _check_id(f"State.transitions[{k}] to", entry[1])
            check_callable(self, f"transitions[{k}] condition", entry[2])

    def apply(self, ctx: StepContext) -> None:
        alive = ctx.alive()
        for k, (start, to, condition) in enumerate(self.transitions):
            here = (ctx.value(self.channel) == start) & alive
            move = here & evaluate(self, f"transitions[{k}]", condition, ctx)
            _set_state(ctx, self.channel, move, to)


@dataclass(frozen=True)
class Transition:
    """A guarded move to state ``to``; of a state's transitions the highest ``priority`` whose
    condition holds is taken (ties keep the listed order)."""

    to: int
    condition: Condition
    priority: int = 0


@dataclass(frozen=True)
class AgentState:
    """One state of an :class:`Agent`: its id, an optional name, actions run on entry (``enter``),
    every step while in it (``update``) and on exit (``exit``), and its transitions. Built like rdpe's ``AgentState``::

        AgentState(0, "wandering").on_enter(Set("color", (0.3, 0.5, 0.8, 1.0)))
            .transition(1, lambda ctx: ctx.value("food_detected") > 0.5)
    """

    id: int
    name: str | None = None
    enter: Action | None = None
    update: Action | None = None
    exit: Action | None = None
    transitions: tuple[Transition, ...] = field(default_factory=tuple)

    def named(self, name: str) -> "AgentState":
        return replace(self, name=name)

    def on_enter(self, action: Action) -> "AgentState":
        return replace(self, enter=action)

    def on_update(self, action: Action) -> "AgentState":
        return replace(self, update=action)

    def on_exit(self, action: Action) -> "AgentState":
        return replace(self, exit=action)

    def transition(self, to: int, condition: Condition, priority: int = 0) -> "AgentState":
        return replace(self, transitions=self.transitions + (Transition(to, condition, priority),))

    def ordered(self) -> list[Transition]:
        """The transitions by priority, highest first (stable, like Rust's ``sort_by``)."""
        return sorted(self.transitions, key=lambda t: -t.priority)

    @property
    def label(self) -> str:
        return f"state {self.id}" + (f" ({self.name})" if self.name else "")


@dataclass(frozen=True, eq=False)
class Agent(Nested):
    """A per-particle finite-state machine (rdpe's ``Rule::Agent``).

    Channels: ``state`` and ``prev_state`` (int, or float, holding state ids), and an optional
    float ``timer`` (seconds in the current state). Each step, for alive particles, in rdpe's order:

    1. ``changed = state != prev_state``; where changed the timer restarts at 0;
    2. where changed, the ``on_exit`` action of the previous state, then the ``on_enter`` action
       of the current one (so entry and exit run one step after the transition, as in rdpe);
    3. ``prev_state = state``;
    4. the ``on_update`` action of the current state; then ``timer += dt``;
    5. the transitions: for each state in the listed order, its particles take the first
       transition (by priority) whose condition holds.
    """

    state: str = "state"
    prev_state: str = "prev_state"
    timer: str | None = None
    states: Sequence[AgentState] = ()

    def groups(self):
        out = []
        for s in self.states:
            out += [as_rules(s.exit, f"Agent {s.label} exit"), as_rules(s.enter, f"Agent {s.label} enter"),
                    as_rules(s.update, f"Agent {s.label} update")]
        return tuple(out)

    def requires(self) -> frozenset[str]:
        names = {self.state, self.prev_state} | ({self.timer} if self.timer else set())
        return super().requires() | names

    def validate(self, scene: Scene) -> None:
        check_channel(self, "state", self.state, scene, kinds=("int", "float"), components=(0,))
        check_channel(self, "prev_state", self.prev_state, scene, kinds=("int", "float"), components=(0,))
        if self.timer is not None:
            check_channel(self, "timer", self.timer, scene, kinds=("float",), components=(0,))
        seen = set()
        for s in self.states:
            if not isinstance(s, AgentState):
                raise TypeError(f"Agent.states: expected AgentState values, got {type(s).__name__}")
            _check_id(f"Agent {s.label}", s.id)
            if s.id in seen:
                raise ValueError(f"Agent.states: state id {s.id} appears twice")
            seen.add(s.id)
            for t in s.transitions:
                _check_id(f"Agent {s.label} transition to", t.to)
                check_callable(self, f"{s.label} transition to {t.to}", t.condition)
        super().validate(scene)

    def apply(self, ctx: StepContext) -> None:
        alive = ctx.alive()
        changed = (ctx.value(self.state) != ctx.value(self.prev_state)) & alive
        if self.timer is not None:
            timer = ctx.value(self.timer)
            ctx.set(self.timer, torch.where(changed, torch.zeros((), dtype=timer.dtype, device=timer.device), timer))
        groups = self.groups()
        for k, s in enumerate(self.states):  # exits, by the previous state
            run_masked(ctx, groups[3 * k], changed & (ctx.value(self.prev_state) == s.id), "velocity", group=3 * k)
        for k, s in enumerate(self.states):  # entries, by the current state
            run_masked(ctx, groups[3 * k + 1], changed & (ctx.value(self.state) == s.id), "velocity", group=3 * k + 1)
        prev = ctx.value(self.prev_state)
        ctx.set(self.prev_state, torch.where(alive, ctx.value(self.state).to(prev.dtype), prev))
        for k, s in enumerate(self.states):  # updates
            run_masked(ctx, groups[3 * k + 2], alive & (ctx.value(self.state) == s.id), "velocity", group=3 * k + 2)
        if self.timer is not None:
            timer = ctx.value(self.timer)
            ctx.set(self.timer, torch.where(alive, timer + ctx.dt, timer))
        for s in self.states:  # transitions, a block per state in order (later blocks see earlier moves)
            if not s.transitions:
                continue
            here = alive & (ctx.value(self.state) == s.id)
            taken = torch.zeros_like(here)
            target = ctx.value(self.state)
            for t in s.ordered():
                move = here & ~taken & evaluate(self, f"{s.label} transition to {t.to}", t.condition, ctx)
                target = torch.where(move, torch.full_like(target, t.to), target)
                taken = taken | move
            ctx.set(self.state, target)
