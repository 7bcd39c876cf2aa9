"""``SimModule``: a simulation as a differentiable ``torch.nn.Module`` for training loops.

Chosen rule parameters become ``nn.Parameter``s (one value, or one per world); the models of
:class:`~rdpe_torch.rules.LearnedPairForce` rules become submodules. ``forward(state, steps)``
returns the state after ``steps`` steps, differentiable with respect to those parameters and
to the initial state: neighbor indices from the spatial hash are constants of the graph, the
gathers and reductions over them carry gradients. Long horizons: ``detach_every`` truncates
backpropagation, ``checkpoint_every`` recomputes chunks of steps in the backward pass
(``torch.utils.checkpoint``), so memory stays bounded.

Each step uses :meth:`Simulation.step_function` (fixed neighbor capacity, no host
synchronization inside, so it can be compiled with ``fullgraph=True``). After a forward pass
the module checks the steps' overflow and finiteness flags once: an overflow grows the
capacity and redoes the pass; a NaN or inf raises :class:`NonFiniteStateError`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import torch
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

from .rules.base import Rule
from .rules.learned import LearnedPairForce
from .simulation import NonFiniteStateError, Simulation
from .step_flags import StepInfo, combine
from .spatial import NeighborCapacity
from .state import ParticleState, flatten_state, unflatten_state


def _parse(key: str, sim: Simulation) -> tuple[int, str]:
    """``"Separate.strength"``, ``"2.strength"`` or ``"rules[2].strength"`` -> (rule index, field)."""
    if "." not in key:
        raise ValueError(f"learn: expected 'Rule.parameter' keys (e.g. 'Separate.strength'), got {key!r}")
    rule, field = key.rsplit(".", 1)
    if rule.startswith("rules[") and rule.endswith("]"):
        rule = rule[6:-1]
    index = sim.rule_index(int(rule) if rule.isdigit() else rule)
    names = {f.name for f in dataclasses.fields(sim.rules[index])}
    if field not in names:
        raise ValueError(f"learn: {sim.rules[index].label} has no parameter {field!r} (it has {sorted(names - {'name'})})")
    return index, field


class NonFiniteGradientError(FloatingPointError):
    """A backward pass through ``SimModule`` produced NaN or inf gradients."""


class GradientWatch:
    """Where the gradient of a rollout first goes non-finite, found in one host sync per backward.

    Each step's state gets tensor hooks that record, on the device, whether the gradient
    reaching it is finite; each learned parameter gets a hook that checks its final gradient
    and, if it is not finite, raises :class:`NonFiniteGradientError` naming the parameter and
    the latest step (backpropagating from the last) whose state gradient was non-finite.
    """

    def __init__(self) -> None:
        self.flags: dict[int, list[Tensor]] = {}

    def state(self, state: ParticleState, step: int) -> None:
        for name in ("pos", "vel"):
            t = getattr(state, name)
            if t.requires_grad:
                t.register_hook(lambda g, step=step: self._flag(g, step))

    def _flag(self, grad: Tensor | None, step: int) -> None:
        if grad is not None:  # (None where a caller backpropagates an undefined gradient, as gradcheck does)
            self.flags.setdefault(step, []).append(~torch.isfinite(grad).all())

    def check(self, name: str, grad: Tensor, total: int) -> None:
        if bool(torch.isfinite(grad).all()):
            return
        bad = sorted(k for k, v in self.flags.items() if bool(torch.stack(v).any()))
        where = (f"the gradient of the state became non-finite at step {bad[-1]} of {total} (backpropagating from "
                 f"the last step)" if bad else "no state gradient was non-finite (the parameter's own use is)")
        raise NonFiniteGradientError(
            f"non-finite gradient of {name}: {where}. Chaotic or stiff rollouts grow gradients exponentially: "
            f"use a smaller dt, fewer steps, detach_every=k (truncated backpropagation), or smooth rule variants (Cohere/Align smooth=True, potentials with mode='force_shift')")


class SimModule(nn.Module):
    """A :class:`Simulation` whose chosen parameters are learnable.

    Args:
        sim: the scene (its rules, spawn, dt and integrator are used; its state is the default
            initial state).
        learn: parameters to learn, ``"Rule.parameter"`` (rule by name, class name or index)
            mapped to an initial value, or None to start from the rule's current value.
        per_world: one value per world (``[B]``) instead of one shared scalar.
        detach_every: truncate backpropagation every k steps (None: never).
        checkpoint_every: recompute chunks of k steps in the backward pass (None: keep all).
        compile: compile the step with ``torch.compile(fullgraph=True)``.
        check_gradients: raise :class:`NonFiniteGradientError` from ``backward()`` when a learned
            parameter's gradient is NaN or inf, naming it and the step where the state's gradient
            first went non-finite (one host sync per backward).

    Keeping gradients bounded: gradients through a chaotic or stiff scene grow exponentially
    with the horizon (Lennard-Jones at a large dt overflows within tens of steps). Use a smaller
    ``dt``, fewer steps, ``detach_every`` (truncated backpropagation through time) and the
    ``smooth=True`` variants of Cohere and Align, and ``mode="force_shift"`` LennardJones and NBodyGravity.
    """

    def __init__(
        self,
        sim: Simulation,
        learn: Mapping[str, Any] | Sequence[str] = (),
        *,
        per_world: bool = False,
        detach_every: int | None = None,
        checkpoint_every: int | None = None,
        compile: bool = False,
        check_gradients: bool = True,
    ) -> None:
        super().__init__()
        if not isinstance(sim, Simulation):
            raise TypeError(f"sim: expected a Simulation, got {type(sim).__name__}")
        for name, value in (("detach_every", detach_every), ("checkpoint_every", checkpoint_every)):
            if value is not None and not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name}: expected None or a positive int, got {value!r}")
        self.sim = sim
        self.detach_every = detach_every
        self.checkpoint_every = checkpoint_every
        self.compile = compile
        learn = dict.fromkeys(learn) if not isinstance(learn, Mapping) else dict(learn)
        self.targets: dict[str, tuple[int, str]] = {}
        self.params = nn.ParameterDict()
        shape = (sim.num_worlds,) if per_world else ()
        for key, init in learn.items():
            index, field = _parse(key, sim)
            value = getattr(sim.rules[index], field) if init is None else init
            value = torch.as_tensor(value, dtype=sim.scene.dtype, device=sim.device).detach().clone()
            if value.numel() == 1:
                value = value.reshape(()).expand(shape).clone()
            elif per_world and (value.dim() == 0 or value.shape[0] != sim.num_worlds):
                value = value.expand(sim.num_worlds, *value.shape).clone()
            safe = key.replace(".", "__").replace("[", "_").replace("]", "_")
            self.params[safe] = nn.Parameter(value)
            self.targets[safe] = (index, field)
        self.models = nn.ModuleList([r.model for r in sim.rules if isinstance(r, LearnedPairForce)])
        self.check_gradients = check_gradients
        self._watch = GradientWatch()
        self._steps_total = 0
        if check_gradients:
            named = [(f"rules[{i}].{f} ({sim.rules[i].label}.{f})", self.params[k]) for k, (i, f) in self.targets.items()]
            named += [(f"models.{n}", p) for n, p in self.models.named_parameters()]
            for name, param in named:
                param.register_hook(lambda g, name=name: self._watch.check(name, g, self._steps_total))
        self._step = None
        self._step_key: tuple = ()
        self._capacity: NeighborCapacity | None = None
        self.search_radius: float | None = None

    # ------------------------------------------------------------------ binding
    def bound_rules(self) -> list[Rule]:
        """The simulation's rules with the learnable parameters put in (validated like ``set_params``)."""
        rules = list(self.sim.rules)
        changed = set()
        for safe, (index, field) in self.targets.items():
            rules[index] = dataclasses.replace(rules[index], **{field: self.params[safe]})
            changed.add(index)
        for index in changed:
            rules[index] = self.sim.bind_rule(rules[index], f"rules[{index}]")
        return rules

    def _step_function(self):
        """A synchronization-free step of the bound rules: the program is built from them, so
        every backend (the fused kernel included) sees the learned parameters."""
        sim = self.sim
        rules = self.bound_rules()
        sim.cover(rules)  # the search follows learned (or grown) radii
        # a synchronization-free backend where it pays (compiled steps, GPUs); on the CPU the
        # exact edge lists are both faster and differentiable
        sync_free = self.compile or sim.device.type != "cpu"
        program = sim.build_program(rules, capacity=self._capacity, sync_free=sync_free)
        if program.neighbors is not None:
            self._capacity = program.neighbors.capacity
        self.search_radius = None if program.neighbors is None else program.neighbors.radius

        def step(state: ParticleState) -> tuple[ParticleState, StepInfo]:
            return program(state, sim.inputs)

        return torch.compile(step, fullgraph=True, dynamic=False) if self.compile else step

    def _radius_grew(self) -> bool:
        """Whether a learned radius now exceeds the search the step was built with (one host sync)."""
        if self.search_radius is None:
            return False
        radius = Simulation.radius_of(self.bound_rules())
        return radius is not None and radius > self.search_radius

    # ------------------------------------------------------------------ forward
    def forward(self, state: ParticleState | None = None, steps: int = 1, *, trajectory: bool = False,
                every: int = 1) -> ParticleState | tuple[ParticleState, dict[str, Tensor]]:
        """The state after ``steps`` steps from ``state`` (default: the simulation's state).

        With ``trajectory``, also ``{"pos": [T, B, N, D], "vel": ...}`` every ``every`` steps
        (the start included).
        """
        if not (isinstance(steps, int) and steps >= 0):
            raise ValueError(f"steps: expected a non-negative int, got {steps!r}")
        state = self.sim.state if state is None else state
        self._watch, self._steps_total = GradientWatch(), steps
        while True:
            key = tuple(id(self.params[k]) for k in self.targets)  # changes under torch.func.functional_call
            if self._step is None or self._step_key != key or self._radius_grew():
                self._step, self._step_key = self._step_function(), key
            final, frames, infos = self._roll(state, steps, trajectory, every)
            report = combine(infos)
            reported = report is not None and report.radius is not None  # else fix reads no radius
            if self.sim.fix(report, state=state, rules=self.bound_rules() if reported else None) is not None:
                # a radius outgrew the search or a list overflowed: the search now fits; rebuild
                # (and recompile) the step with it and redo the pass
                self._step, self._capacity = None, None
                continue
            if report is not None and bool(report.nonfinite):
                raise NonFiniteStateError("non-finite positions or velocities during SimModule.forward")
            break
        if trajectory:
            return final, {k: torch.stack(v) for k, v in frames.items()}
        return final

    def _roll(self, state: ParticleState, steps: int, trajectory: bool, every: int):
        frames: dict[str, list[Tensor]] = {"pos": [state.pos], "vel": [state.vel]} if trajectory else {}
        infos: list[StepInfo] = []
        done = 0
        chunk = self.checkpoint_every or steps or 1
        while done < steps:
            k = min(chunk, steps - done)
            if self.detach_every:
                k = min(k, self.detach_every - done % self.detach_every)
            if self.checkpoint_every and torch.is_grad_enabled():
                state, chunk_infos, chunk_frames = self._checkpointed(state, k, done, trajectory, every)
                self._watch.state(state, done + k)
            else:
                state, chunk_infos, chunk_frames = self._chunk(state, k, done, trajectory, every, watch=True)
            infos += chunk_infos
            for name, values in chunk_frames.items():
                frames[name] += values
            done += k
            if self.detach_every and done % self.detach_every == 0:
                state = state.detach()
        return state, frames, infos

    def _chunk(self, state: ParticleState, k: int, done: int, trajectory: bool, every: int, watch: bool = False):
        infos, frames = [], {"pos": [], "vel": []} if trajectory else {}
        for i in range(k):
            state, info = self._step(state)
            infos.append(info)
            if watch and self.check_gradients:
                self._watch.state(state, done + i + 1)
            if trajectory and (done + i + 1) % every == 0:
                frames["pos"].append(state.pos)
                frames["vel"].append(state.vel)
        return state, infos, frames

    def _checkpointed(self, state: ParticleState, k: int, done: int, trajectory: bool, every: int):
        leaves, spec = flatten_state(state)
        holder: dict[str, Any] = {}

        def run(*flat: Tensor):
            new, infos, frames = self._chunk(unflatten_state(flat, spec), k, done, trajectory, every)
            new_leaves, new_spec = flatten_state(new)
            holder.update(spec=new_spec, count=len(new_leaves), infos=infos,
                          frame_counts={n: len(v) for n, v in frames.items()})
            return (*new_leaves, *[t for v in frames.values() for t in v])

        outputs = checkpoint(run, *leaves, use_reentrant=False)
        n_leaves = holder["count"]
        new = unflatten_state(outputs[:n_leaves], holder["spec"])
        frames, at = {}, n_leaves
        for name, count in holder["frame_counts"].items():
            frames[name] = list(outputs[at: at + count])
            at += count
        return new, holder["infos"], frames
