"""Gymnasium front ends: a native batched ``VectorEnv`` (B worlds = one batched simulation) and a
single-world ``Env`` view.

Arrays: by default observations, rewards and flags are numpy arrays and actions may be numpy
or torch. With ``array_backend="torch"`` everything stays a torch tensor on the environment's
device, end to end (no copies to the host); the spaces are still numpy-typed Gymnasium
spaces describing shapes, dtypes and bounds.
"""

from __future__ import annotations

from typing import Any, Literal

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core import EnvCore, Task
from .tasks import TASKS


def _spaces(task: Task) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    low, high = task.observation_bounds()
    obs = gym.spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (len(task.action_low),), np.float32)
    return obs, act


def _make_task(task: str | Task, kwargs: dict) -> Task:
    if isinstance(task, Task):
        if kwargs:
            raise ValueError("task: pass task arguments to the Task itself when giving a Task instance")
        return task
    if task not in TASKS:
        raise ValueError(f"task: unknown {task!r}; choose from {', '.join(TASKS)}")
    return TASKS[task](**kwargs)


class ParticleVectorEnv(VectorEnv):
    """B worlds of a particle task as one Gymnasium vector environment.

    Args:
        task: a task name (``"FlockSteer"``, ``"Herding"``, ``"EpidemicContainment"``) or a :class:`Task`.
        num_envs: B, worlds stepped together on ``device``.
        device: ``"cpu"`` or ``"cuda"``.
        seed: base seed (``reset(seed=...)`` reseeds).
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default), ``SAME_STEP`` or ``DISABLED``.
        array_backend: ``"numpy"`` (default) or ``"torch"`` (tensors on ``device``).
        render_mode: None or ``"rgb_array"`` (``render()`` returns a tuple of frames, one per world).
        max_episode_steps: overrides the task's truncation horizon.
        world_offset: the global index of the first world when this env is one shard of a
            larger batch (one process per GPU; see :mod:`rdpe_envs.sharded`).
        **task_kwargs: the task's arguments (see its docstring).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        task: str | Task = "FlockSteer",
        num_envs: int = 1,
        *,
        device: str | torch.device = "cpu",
        seed: int = 0,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        array_backend: Literal["numpy", "torch"] = "numpy",
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        world_offset: int = 0,
        **task_kwargs: Any,
    ) -> None:
        if max_episode_steps is not None:
            task_kwargs["max_episode_steps"] = max_episode_steps
        self.task = _make_task(task, task_kwargs)
        self.core = EnvCore(self.task, num_envs, device, seed, world_offset=world_offset)
        self.num_envs = num_envs
        self.device = self.core.device
        if array_backend not in ("numpy", "torch"):
            raise ValueError(f"array_backend: expected 'numpy' or 'torch', got {array_backend!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.array_backend = array_backend
        self.render_mode = render_mode
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.single_observation_space, self.single_action_space = _spaces(self.task)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._done = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self._returns = torch.zeros(num_envs, dtype=torch.float32, device=self.device)

    # ------------------------------------------------------------------ arrays
    def _out(self, value: torch.Tensor):
        return value if self.array_backend == "torch" else value.detach().cpu().numpy()

    def _action(self, action) -> torch.Tensor:
        if isinstance(action, np.ndarray):
            if action.dtype.kind != "f":
                raise TypeError(f"action: expected a float array, got {action.dtype}")
            action = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        elif not isinstance(action, torch.Tensor):
            raise TypeError(f"action: expected a numpy array or torch tensor, got {type(action).__name__}")
        return self.core.check_action(action)

    def _mask(self, mask) -> torch.Tensor:
        mask = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask, device=self.device)
        if mask.dtype != torch.bool or mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask: expected a bool array of shape ({self.num_envs},), got {mask.dtype} {tuple(mask.shape)}")
        return mask

    # ------------------------------------------------------------------ api
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        mask = None
        if options is not None and options.get("reset_mask") is not None:
            mask = self._mask(options["reset_mask"])  # read, not popped: wrappers inspect it after us
        obs = self.core.reset(mask, seed=seed)
        if mask is None:
            self._done[:] = False
            self._returns[:] = 0
        else:
            self._done = self._done & ~mask
            self._returns = torch.where(mask, 0.0, self._returns)
        return self._out(obs), {}

    def step(self, actions):
        action = self._action(actions)
        core = self.core
        if self.autoreset_mode == AutoresetMode.NEXT_STEP and bool(self._done.any()):
            # worlds that ended last step start over now; their action is ignored
            restart = self._done
            before = core.reset(restart)
            obs, reward, terminated, truncated = core.step(action)
            obs = torch.where(restart[:, None], before, obs)
            reward = torch.where(restart, 0.0, reward)
            terminated, truncated = terminated & ~restart, truncated & ~restart
            core.episode_step = torch.where(restart, 0, core.episode_step)
        else:
            obs, reward, terminated, truncated = core.step(action)
        done = terminated | truncated
        info: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.SAME_STEP and bool(done.any()):
            final = obs.detach().cpu().numpy()
            final_obs = np.empty(self.num_envs, dtype=object)
            done_np = done.cpu().numpy()
            for i in np.flatnonzero(done_np):
                final_obs[i] = final[i]
            info["final_obs"], info["_final_obs"] = final_obs, done_np
            info["final_info"], info["_final_info"] = {}, done_np
            obs = core.reset(done)
        self._done = done
        return self._out(obs), self._out(reward), self._out(terminated), self._out(truncated), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        frames = self.core.render()
        return tuple(frame.cpu().numpy() for frame in frames)


class ParticleEnv(gym.Env):
    """One world of a particle task as a Gymnasium ``Env`` (numpy in, numpy out).

    Same arguments as :class:`ParticleVectorEnv`, without ``num_envs`` and autoreset.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: str | Task = "FlockSteer", *, device: str | torch.device = "cpu", seed: int = 0,
                 render_mode: str | None = None, max_episode_steps: int | None = None, **task_kwargs: Any) -> None:
        self.vector = ParticleVectorEnv(task, 1, device=device, seed=seed, autoreset_mode=AutoresetMode.DISABLED,
                                        render_mode=render_mode, max_episode_steps=max_episode_steps, **task_kwargs)
        self.observation_space = self.vector.single_observation_space
        self.action_space = self.vector.single_action_space
        self.render_mode = render_mode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.vector.reset(seed=seed)
        return obs[0].copy(), info

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action: expected shape {self.action_space.shape}, got {action.shape}")
        obs, reward, terminated, truncated, info = self.vector.step(action[None])
        return obs[0].copy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def render(self):
        frames = self.vector.render()
        return None if frames is None else frames[0]
