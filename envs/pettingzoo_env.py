"""A PettingZoo ``ParallelEnv`` view of one world of a multi-agent task (agents ``agent_0`` ...).

PettingZoo environments hold one world; for batched training use
:class:`rdpe_envs.torchrl_agents.AgentTorchRLEnv`. Observations, rewards and flags are numpy /
Python values keyed by agent, named as the task names them (``task.agent_names()``: ``agent_0``
... for one team; ``adversary_0`` ..., ``agent_0`` ... for ``VmasTag``), each with its own
observation space (its team's). All agents stay in ``agents`` until the episode ends, then
``agents`` is empty until ``reset``; in a task whose agents finish one by one
(``task.has_agent_done``) an agent leaves ``agents`` on the step it is terminated (PettingZoo's
parallel API: the step's dicts hold the agents that acted, those finishing with
``terminations`` True), and the rest go on until all are done or time runs out.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from pettingzoo import ParallelEnv

from .agent_groups import agent_bounds, agent_done, agent_obs_sizes
from .agent_tasks import AgentTask
from .core import EnvCore
from .discrete_actions import num_choices, to_continuous
from .torchrl_agents import make_agent_task


class ParticleParallelEnv(ParallelEnv):
    """One world of a multi-agent particle task as a PettingZoo ``ParallelEnv``.

    Args:
        task: a name from ``rdpe_envs.AGENT_TASKS`` or ``rdpe_envs.vmas_like.VMAS_TASKS``, or an
            :class:`AgentTask`.
        seed: the base seed (None: fresh entropy); ``reset(seed=...)`` reseeds.
        render_mode: None or ``"rgb_array"``.
        discrete_actions: each agent's action a ``Discrete(3^A)`` choice, VMAS's
            ``continuous_actions=False`` (:mod:`rdpe_envs.discrete_actions`); default ``Box(-1, 1)``.
        **task_kwargs: the task's arguments.

    Attributes:
        state_space: the ``Box`` of :meth:`state` (PettingZoo's convention for centralized critics).
    """

    metadata = {"render_modes": ["rgb_array"], "name": "rdpe_particles_v0", "render_fps": 20}

    def __init__(self, task: str | AgentTask = "Flocking", *, seed: int | None = None, render_mode: str | None = None,
                 device: str = "cpu", discrete_actions: bool = False, **task_kwargs: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.task = make_agent_task(task, task_kwargs)
        self.core = EnvCore(self.task, 1, device, seed)
        self.render_mode = render_mode
        self.possible_agents = self.task.agent_names()
        self.agents = list(self.possible_agents)
        self._sizes = agent_obs_sizes(self.task)
        bounds = [tuple(np.array(v, np.float32) for v in b) for b in agent_bounds(self.task)]
        self._obs_spaces = {a: gym.spaces.Box(*bounds[i], dtype=np.float32) for i, a in enumerate(self.possible_agents)}
        self.discrete_actions = bool(discrete_actions)
        self._act_space = (gym.spaces.Discrete(num_choices(self.task.action_size)) if self.discrete_actions
                           else gym.spaces.Box(-1.0, 1.0, (self.task.action_size,), np.float32))
        self.state_space = gym.spaces.Box(np.concatenate([b[0] for b in bounds]),
                                          np.concatenate([b[1] for b in bounds]), dtype=np.float32)

    def observation_space(self, agent: str) -> gym.spaces.Box:
        return self._obs_spaces[agent]

    def _own(self, obs: np.ndarray) -> list[np.ndarray]:
        """Each agent's own observation out of the core's padded ``[M, O]``."""
        return [obs[i, :n] for i, n in enumerate(self._sizes)]

    def action_space(self, agent: str) -> gym.spaces.Space:
        return self._act_space

    def _infos(self) -> dict:
        info = {k: v[0].item() for k, v in self.core.info.items()}
        return {a: dict(info) for a in self.agents}

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs = self._own(self.core.reset(seed=seed)[0].cpu().numpy())
        self.agents = list(self.possible_agents)
        return {a: obs[i] for i, a in enumerate(self.agents)}, self._infos()

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step: the episode has ended; call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions: expected an action for every agent, missing {missing}")
        # finished agents give no action (the task ignores theirs): any stands in
        if self.discrete_actions:
            choices = torch.as_tensor(np.stack([np.asarray(actions.get(a, 0)).reshape(())
                                                for a in self.possible_agents]))
            action = to_continuous(choices, self.task.action_size)
        else:
            zero = np.zeros(self.task.action_size, np.float32)
            action = torch.as_tensor(np.stack([np.asarray(actions.get(a, zero), np.float32)
                                               for a in self.possible_agents]))
        obs, reward, terminated, truncated = self.core.step(action[None].to(self.core.device))
        obs, reward = self._own(obs[0].cpu().numpy()), reward[0].cpu().numpy()
        term, trunc = bool(terminated[0]), bool(truncated[0])
        index = {a: i for i, a in enumerate(self.possible_agents)}
        agents = self.agents
        done = agent_done(self.core)
        terms = ({a: term for a in agents} if done is None
                 else {a: bool(done[0, index[a]]) for a in agents})
        infos = self._infos()
        out = ({a: obs[index[a]] for a in agents}, {a: float(reward[index[a]]) for a in agents},
               terms, {a: trunc and not terms[a] for a in agents}, infos)
        self.agents = [] if term or trunc else [a for a in agents if not terms[a]]
        return out

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self.core.render([0])[0].cpu().numpy()

    def state(self) -> np.ndarray:
        """Every agent's own observation, concatenated in agent order (for centralized critics);
        ``[sum of O_i]`` float32 (``[M * O]`` for one team), inside :attr:`state_space`."""
        return np.concatenate(self._own(self.core.obs[0].cpu().numpy()))

    def close(self) -> None:
        pass
