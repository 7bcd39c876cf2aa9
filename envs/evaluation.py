"""Policy evaluation on a fixed seed set, and the baselines a trained policy is compared with:
random, zero, the best constant action (grid search on common worlds, the zero action among the
finalists) and the task's scripted policy.

One episode per world: world w of ``EnvCore(task, len(seeds))`` plays the episode of ``seeds[w]``
alone (the one ``gym.make(id).reset(seed=seeds[w])`` plays, whatever w; the order of the seeds
changes no score), runs until it terminates or is truncated, and
its return is the sum of its rewards (for multi-agent tasks: the mean over agents of each agent's
sum). Worlds that have finished keep stepping (their rewards are not counted), so a batch always
steps together.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import Tensor

from .core import EnvCore, Task

Policy = Callable[[EnvCore, Tensor], Tensor]  # (core, obs) -> action [B, *action_shape] in [-1, 1]

SEEDS = tuple(range(1000, 1032))  # the fixed evaluation seed set of the baseline tables


@dataclass
class Result:
    """Returns of one episode per world. Attributes: ``returns`` ``[W]``, ``success`` ``[W]`` (bool)."""

    returns: np.ndarray
    success: np.ndarray

    @property
    def mean(self) -> float:
        return float(self.returns.mean())

    @property
    def std(self) -> float:
        return float(self.returns.std())

    @property
    def success_rate(self) -> float:
        return float(self.success.mean())

    def __str__(self) -> str:
        return f"{self.mean:.2f} ± {self.std:.2f} ({100 * self.success_rate:.0f} % success)"


def run_episodes(task: Task, policy: Policy, seeds: Sequence[int] = SEEDS, device: str = "cpu") -> Result:
    """One episode per seed under ``policy`` (see the module docstring)."""
    core = EnvCore(task, len(seeds), device, seed=0)
    obs = core.reset(seed=[int(s) for s in seeds])
    b = len(seeds)
    returns = torch.zeros(b, dtype=torch.float64)
    running = torch.ones(b, dtype=torch.bool)
    success = torch.zeros(b, dtype=torch.bool)
    with torch.no_grad():
        for _ in range(task.max_episode_steps):
            action = policy(core, obs)
            obs, reward, terminated, truncated = core.step(action.to(core.device))
            r = reward.double().cpu()
            if r.dim() == 2:
                r = r.mean(1)
            returns += torch.where(running, r, 0.0)
            done = (terminated | truncated).cpu()
            success |= running & done & core.info["is_success"].cpu()
            running &= ~done
            if not running.any():
                break
    return Result(returns.numpy(), success.numpy())


def random_policy(seed: int = 0) -> Policy:
    generator = torch.Generator().manual_seed(seed)

    def policy(core: EnvCore, obs: Tensor) -> Tensor:
        return torch.rand(core.num_worlds, *core.task.action_shape, generator=generator) * 2 - 1

    return policy


def constant_policy(action: Sequence[float]) -> Policy:
    """The same action in every world (and for every agent of a multi-agent task)."""

    def policy(core: EnvCore, obs: Tensor) -> Tensor:
        a = torch.tensor(action, dtype=torch.float32)
        return a.expand(core.num_worlds, *core.task.action_shape[:-1], a.shape[0]).clone()

    return policy


def zero_policy(core: EnvCore, obs: Tensor) -> Tensor:
    return torch.zeros(core.num_worlds, *core.task.action_shape)


def scripted_policy(core: EnvCore, obs: Tensor) -> Tensor:
    return core.task.scripted(core.sim, core.task_state)


LEVELS = (-1.0, -0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75, 1.0)  # the grid of :func:`best_constant`


@dataclass
class BestConstant:
    """What :func:`best_constant` found. Attributes: ``action`` (the winner), ``result`` (its
    episodes on the evaluation seeds), ``grid_return`` (its mean on the grid's common worlds),
    ``finalists`` (every re-evaluated action, the zero action included, with its mean on the
    evaluation seeds), ``points`` (grid points searched)."""

    action: tuple[float, ...]
    result: Result
    grid_return: float
    finalists: list[tuple[tuple[float, ...], float]]
    points: int


def best_constant(task: Task, levels: Sequence[float] = LEVELS, worlds_per_point: int = 8, seed: int = 7,
                  max_points: int = 729, finalists: int = 4, seeds: Sequence[int] = SEEDS) -> BestConstant:
    """The best constant action (the same in every world; for agents, one action for all).

    Grid search over ``levels`` per component (cut to (-1, -0.5, 0, 0.5, 1), then to (-1, 0, 1),
    while the grid would exceed ``max_points``) on *common* worlds: every point plays the same
    ``worlds_per_point`` episodes (seeds ``seed * 100_000 + i``, disjoint from the evaluation
    seeds), so points differ only by their action. The ``finalists`` best points and the zero
    action are then re-evaluated on ``seeds`` (the evaluation set), and the best of them there is
    returned: never worse than the zero action on the evaluation seeds."""
    a = task.action_size
    for grid_levels in (tuple(levels), (-1.0, -0.5, 0.0, 0.5, 1.0), (-1.0, 0.0, 1.0)):
        grid = list(itertools.product(grid_levels, repeat=a))
        if len(grid) <= max_points:
            break
    points = torch.tensor(grid, dtype=torch.float32)  # [P, A]
    per_world = points.repeat_interleave(worlds_per_point, 0)  # [P * W, A]

    def policy(core: EnvCore, obs: Tensor) -> Tensor:
        shape = core.task.action_shape
        return per_world.reshape(per_world.shape[0], *([1] * (len(shape) - 1)), a).expand(per_world.shape[0], *shape)

    common = [seed * 100_000 + i for i in range(worlds_per_point)]
    result = run_episodes(task, policy, common * len(grid))  # a world's episode depends on its seed alone
    means = result.returns.reshape(len(grid), worlds_per_point).mean(1)
    order = [int(i) for i in np.argsort(-means, kind="stable")[:finalists]]
    candidates = [tuple(float(v) for v in grid[i]) for i in order]
    zero = (0.0,) * a
    if zero not in candidates:
        candidates.append(zero)
    evaluated = [(c, run_episodes(task, constant_policy(c), seeds)) for c in candidates]
    best, best_result = max(evaluated, key=lambda cr: cr[1].mean)
    on_grid = {tuple(float(v) for v in g): float(m) for g, m in zip(grid, means)}
    return BestConstant(best, best_result, on_grid.get(best, float("nan")),
                        [(c, r.mean) for c, r in evaluated], len(grid))
