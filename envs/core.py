"""The batched environment core shared by the Gymnasium and TorchRL front ends.

A :class:`Task` says how a scene is built, how an action ``[B, A]`` maps onto rule
parameters (one value per world), what is observed, rewarded and terminated. The
:class:`EnvCore` runs B worlds of one :class:`rdpe_torch.Simulation` on one device, all in
torch: ``reset(mask)`` restarts only the masked worlds (each reproducibly, from its own seed
chain), ``step(action)`` returns observation, reward, terminated and truncated for every world.
Nothing here imports gymnasium or torchrl.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Sequence

import torch
from torch import Tensor

from rdpe_torch import Simulation


@dataclass
class Task:
    """A steering task. Subclasses implement :meth:`build`, :meth:`apply_action`,
    :meth:`observe`, :meth:`reward` and optionally :meth:`terminated` and :meth:`on_reset`.

    Attributes:
        action_low, action_high: bounds of the rule parameters the action sets, one entry per
            action component. The agent's action lies in ``[-1, 1]`` per component and is mapped
            affinely onto ``[low, high]`` (so every task has a normalized action space).
        action_names: what each component sets.
        observation_size: the length of the observation vector.
        max_episode_steps: episodes are truncated after this many steps.
    """

    num_particles: int = 64
    dim: int = 2
    max_episode_steps: int = 200
    sim_steps: int = 1
    observe_positions: bool = False
    neighbor_method: str = "auto"
    action_low: tuple[float, ...] = field(default=(), init=False)
    action_high: tuple[float, ...] = field(default=(), init=False)
    action_names: tuple[str, ...] = field(default=(), init=False)

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        """The batched scene of ``num_worlds`` worlds; pass ``seed`` and ``world_offset`` on to
        :class:`Simulation` so that a shard of worlds reproduces the same worlds of one batch."""
        raise NotImplementedError

    def bind(self, sim: Simulation, extra: dict[str, Tensor]) -> None:
        """Once, after :meth:`build`: give the steered rule parameters tensors (in ``extra``)
        that :meth:`apply_action` then updates in place, so a step rebuilds no rules."""

    def apply_action(self, sim: Simulation, action: Tensor, extra: dict[str, Tensor]) -> None:
        """Write the action's rule parameters ``[B, A]`` into the bound tensors (in place)."""
        raise NotImplementedError

    def summary(self, sim: Simulation, extra: dict[str, Tensor]) -> Tensor:
        raise NotImplementedError

    def summary_bounds(self) -> list[tuple[float, float, int]]:
        """(low, high, count) runs that bound the summary vector, in order."""
        raise NotImplementedError

    bounds: float = 1.0
    max_speed: float = 1.0

    def observation_bounds(self) -> tuple[list[float], list[float]]:
        """Per-entry lower and upper bounds of the observation (every observation lies within)."""
        runs = list(self.summary_bounds())
        if self.observe_positions:
            runs += [(-self.bounds, self.bounds, self.num_particles * self.dim),
                     (-self.max_speed, self.max_speed, self.num_particles * self.dim)]
        low = [lo for lo, _, n in runs for _ in range(n)]
        high = [hi for _, hi, n in runs for _ in range(n)]
        return low, high

    def reward(self, sim: Simulation, action: Tensor, extra: dict[str, Tensor]) -> Tensor:
        raise NotImplementedError

    def terminated(self, sim: Simulation, extra: dict[str, Tensor]) -> Tensor:
        return torch.zeros(sim.num_worlds, dtype=torch.bool, device=sim.device)

    def on_reset(self, sim: Simulation, mask: Tensor, extra: dict[str, Tensor]) -> None:
        """Reset task state of the masked worlds (e.g. a shepherd's position)."""

    @property
    def observation_size(self) -> int:
        return len(self.observation_bounds()[0])

    def observe(self, sim: Simulation, extra: dict[str, Tensor]) -> Tensor:
        obs = self.summary(sim, extra)
        if self.observe_positions:
            s = sim.state
            obs = torch.cat([obs, s.pos.reshape(s.num_worlds, -1), s.vel.reshape(s.num_worlds, -1)], 1)
        return obs.to(torch.float32)


class EnvCore:
    """B worlds of one task on one device (all tensors; no host synchronization in ``step``).

    Args:
        task: the :class:`Task`.
        num_worlds: B.
        device: where the worlds live.
        seed: the base seed (world w's first episode derives from it).
        world_offset: the global index of the first world, when these worlds are one shard of
            a larger batch (:mod:`rdpe_envs.sharded`).
        sync_every: env steps between host synchronizations (default 1 on the CPU, 32 on
            GPUs). In between, steps run with deferred checks: a neighbor-list overflow is
            detected at the next synchronization, the capacity grows, and the overflow is
            reported (a warning and ``overflowed_steps``) since the steps before cannot be
            redone; a non-finite state raises :class:`rdpe_torch.NonFiniteStateError`. Neighbor
            capacity gets 2x headroom in this mode so that overflows stay rare.
    """

    def __init__(self, task: Task, num_worlds: int, device: torch.device | str = "cpu", seed: int = 0,
                 sync_every: int | None = None, world_offset: int = 0) -> None:
        if not (isinstance(num_worlds, int) and num_worlds >= 1):
            raise ValueError(f"num_envs: expected a positive int, got {num_worlds!r}")
        self.task = task
        self.sim = task.build(num_worlds, torch.device(device), seed, world_offset)
        self.device = self.sim.device  # normalized ("cuda" -> "cuda:0"), as tensors report it
        self.num_worlds = num_worlds
        self.sync_every = sync_every or (1 if self.device.type == "cpu" else 32)
        if not (isinstance(self.sync_every, int) and self.sync_every >= 1):
            raise ValueError(f"sync_every: expected a positive int, got {sync_every!r}")
        self.deferred = self.sync_every > 1
        if self.deferred and self.sim.search is not None:
            self.sim.search.slack = 2.0
        self.overflowed_steps = 0
        self._unchecked = 0
        self.low = torch.tensor(task.action_low, dtype=torch.float32, device=self.device)
        self.high = torch.tensor(task.action_high, dtype=torch.float32, device=self.device)
        self.extra: dict[str, Tensor] = {}
        self.episode_step = torch.zeros(num_worlds, dtype=torch.int64, device=self.device)
        task.bind(self.sim, self.extra)
        task.on_reset(self.sim, torch.ones(num_worlds, dtype=torch.bool, device=self.device), self.extra)

    @property
    def action_size(self) -> int:
        return len(self.task.action_low)

    def check_action(self, action: Tensor) -> Tensor:
        """Validate an action batch ``[B, A]`` (shape, dtype, device, bounds) with clear errors."""
        b, a = self.num_worlds, self.action_size
        if not isinstance(action, Tensor):
            raise TypeError(f"action: expected a tensor or array of shape ({b}, {a}), got {type(action).__name__}")
        if action.shape != (b, a):
            raise ValueError(f"action: expected shape ({b}, {a}), got {tuple(action.shape)}")
        if not action.is_floating_point():
            raise TypeError(f"action: expected a float tensor, got {action.dtype}")
        if action.device != self.device:
            raise ValueError(f"action: on {action.device}, but the environment runs on {self.device}")
        return action.to(torch.float32)

    def observe(self) -> Tensor:
        return self.task.observe(self.sim, self.extra)

    def reset(self, mask: Tensor | None = None, seed: int | None = None) -> Tensor:
        """Restart the worlds in ``mask`` (all if None); returns the observation of every world."""
        mask = torch.ones(self.num_worlds, dtype=torch.bool, device=self.device) if mask is None else mask.to(self.device)
        self.sim.reset(mask, seed=seed)
        self.episode_step = torch.where(mask, 0, self.episode_step)
        self.task.on_reset(self.sim, mask, self.extra)
        return self.observe()

    def parameters_of(self, action: Tensor) -> Tensor:
        """The rule parameters ``[B, A]`` an action in ``[-1, 1]`` stands for (clipped into range)."""
        return self.low + (action.clamp(-1, 1) + 1) * 0.5 * (self.high - self.low)

    def step(self, action: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Act and advance; returns (obs, reward, terminated, truncated), each ``[B]`` or ``[B, O]``."""
        params = self.parameters_of(self.check_action(action))
        self.task.apply_action(self.sim, params.to(self.sim.scene.dtype), self.extra)
        for _ in range(self.task.sim_steps):
            self.sim.step(check=not self.deferred)
        self._unchecked += 1
        if self.deferred and self._unchecked >= self.sync_every:
            self.synchronize()
        self.episode_step = self.episode_step + 1
        obs = self.observe()
        reward = self.task.reward(self.sim, params, self.extra).to(torch.float32)
        terminated = self.task.terminated(self.sim, self.extra)
        truncated = (self.episode_step >= self.task.max_episode_steps) & ~terminated
        return obs, reward, terminated, truncated

    def synchronize(self) -> None:
        """Resolve the deferred checks of the steps since the last synchronization."""
        overflowed, nonfinite = self.sim.resolve_deferred()
        steps, self._unchecked = self._unchecked, 0
        if nonfinite:
            from rdpe_torch import NonFiniteStateError  # noqa: PLC0415

            raise NonFiniteStateError(f"non-finite positions or velocities in the last {steps} environment steps")
        if overflowed:
            self.overflowed_steps += steps
            warnings.warn(
                f"neighbor lists overflowed within the last {steps} environment steps (those steps saw incomplete "
                f"neighbor lists); capacity grown to {self.sim.search.capacity}. Pass sync_every=1 to check every step.",
                RuntimeWarning, stacklevel=3)

    def render(self, worlds: Sequence[int] | None = None, size: int = 256) -> Tensor:
        """``[B', H, W, 3]`` uint8 frames of the chosen worlds (all if None)."""
        from rdpe_torch.render import Renderer  # noqa: PLC0415

        if getattr(self, "_renderer", None) is None or self._renderer.size != (size, size):
            self._renderer = Renderer.for_scene(self.sim, size=(size, size))
        return self._renderer(self.sim.state, worlds)
