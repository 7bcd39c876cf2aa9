"""A functional, differentiable environment step (Brax style) over any task of this package.

``fenv = FunctionalEnv(core)`` (or ``functional(core)``) exposes::

    state = fenv.initial()                                   # from the core's worlds now
    state, obs, reward, done = fenv.step(state, action)      # pure torch, no side effects

``state`` is an :class:`EnvState` (the particle state, the task state, the episode step); every
tensor of it may carry gradients. ``step`` maps the action as the environment does
(``task.to_params``: clamped into [-1, 1], so the gradient is 0 outside), lets the task set its
inputs, advances the simulation ``task.sim_steps`` times with the engine's step program and
evaluates the task, all without touching the core's own state, so a return can be
backpropagated through the dynamics to the actions (analytic policy gradients, short-horizon
actor-critic). Shapes are the core's: ``obs`` ``[B, O]`` (``[B, M, O]``), ``reward`` ``[B]``
(``[B, M]``), ``done`` bool ``[B]`` (terminated or at the horizon).

What is differentiable is what the task's formulas are: distances, potentials and velocities
carry gradients; counts and indicators (a contact, an arrival bonus, a fraction inside a disk)
are piecewise constant and give none. There is no autoreset: a finished world keeps stepping
(mask it with ``done``). Neighbor indices are constants of the graph (the engine's convention,
see :class:`rdpe_torch.SimModule`).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import Tensor

from rdpe_torch import ParticleState, Simulation

from .core import EnvCore, TaskState


class EnvState(NamedTuple):
    """One step's state of B worlds. Attributes: ``particles`` (the simulation's state),
    ``task`` (the task's tensors by name, ``[B, ...]``), ``episode_step`` (int64 ``[B]``)."""

    particles: ParticleState
    task: TaskState
    episode_step: Tensor


class _View:
    """The simulation as a task's ``act``/``evaluate`` sees it, with ``state`` and the inputs
    replaced: attribute reads go to the simulation, ``set_inputs`` writes here only."""

    def __init__(self, sim: Simulation, state: ParticleState, inputs: dict[str, Tensor]) -> None:
        self._sim, self.state, self.inputs = sim, state, dict(inputs)

    def set_inputs(self, *, check: bool = True, **values: Any) -> None:
        for name, value in values.items():
            if name not in self._sim.inputs:
                raise KeyError(f"set_inputs: no input named {name!r} (inputs: {sorted(self._sim.inputs)})")
            self.inputs[name] = value.to(self._sim.scene.dtype)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._sim, name)


class FunctionalEnv:
    """The pure step of an :class:`~rdpe_envs.core.EnvCore`'s task (see the module docstring).

    Args:
        core: the environment whose task, simulation (rules, inputs, dt) and worlds are used; it
            is read, never changed.
    """

    def __init__(self, core: EnvCore) -> None:
        if not isinstance(core, EnvCore):
            raise TypeError(f"core: expected an EnvCore, got {type(core).__name__}")
        self.core, self.task, self.sim = core, core.task, core.sim
        self.program = core.sim.build_program()  # exact edge lists on the CPU: differentiable

    def initial(self) -> EnvState:
        """The core's worlds as they are now (detached copies)."""
        core = self.core
        return EnvState(core.sim.state.clone(), {k: v.clone() for k, v in core.task_state.items()},
                        core.episode_step.clone())

    def step(self, state: EnvState, action: Tensor) -> tuple[EnvState, Tensor, Tensor, Tensor]:
        """``(state, action [B, *action_shape] in [-1, 1]) -> (state, obs, reward, done)``."""
        if not isinstance(state, EnvState):
            raise TypeError(f"state: expected an EnvState, got {type(state).__name__}")
        shape = (self.core.num_worlds, *self.task.action_shape)
        if not isinstance(action, Tensor) or tuple(action.shape) != shape:
            raise ValueError(f"action: expected a tensor of shape {shape}, got "
                             f"{tuple(action.shape) if isinstance(action, Tensor) else type(action).__name__}")
        task = self.task
        params = task.to_params(action.to(self.sim.scene.dtype))
        view = _View(self.sim, state.particles, self.sim.inputs)
        ts = {**state.task, **task.act(view, state.task, params)}
        particles = state.particles
        for _ in range(task.sim_steps):
            particles, _info = self.program(particles, view.inputs)
        view.state = particles
        ev = task.evaluate(view, ts, params)
        steps = state.episode_step + 1
        done = ev.terminated | (steps >= task.max_episode_steps)
        return EnvState(particles, ev.state, steps), ev.obs, ev.reward, done


def functional(core: EnvCore) -> FunctionalEnv:
    """``FunctionalEnv(core)``: the pure, differentiable step of ``core``'s task."""
    return FunctionalEnv(core)
