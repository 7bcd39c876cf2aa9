"""A Stable-Baselines3 ``VecEnv`` over one batched particle environment (no per-world Python objects).

``PPO("MlpPolicy", ParticleVecEnv("Herding", 16))`` trains with no glue. SB3's conventions are
kept: ``step_wait`` resets finished worlds in the same step (SAME_STEP) and puts the last
observation in ``infos[i]["terminal_observation"]``, with ``"TimeLimit.truncated"`` for time
limits and ``"is_success"`` (read by SB3's ``Monitor``/``EvalCallback`` logic); every info also
holds the task's metrics. ``seed(s)`` seeds the next ``reset``: world w plays the episode a standalone env
seeded ``s + w`` plays (``gym.make(id).reset(seed=s + w)``), whatever the batch, as under SB3's
``DummyVecEnv``.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from .core import EnvCore, Task
from .gym_env import make_spaces, make_task


class ParticleVecEnv(VecEnv):
    """B worlds of a (single-agent, or centralized multi-agent) task as an SB3 ``VecEnv``.

    Args:
        task: a task name or a :class:`Task`. num_envs: B. device: where the worlds live.
        seed: base seed (None: fresh entropy). render_mode: None or ``"rgb_array"``.
        **task_kwargs: the task's arguments.
    """

    def __init__(self, task: str | Task = "FlockSteer", num_envs: int = 8, *, device: str = "cpu",
                 seed: int | None = None, render_mode: str | None = None, **task_kwargs: Any) -> None:
        self.task = make_task(task, task_kwargs)
        self.core = EnvCore(self.task, num_envs, device, seed)
        obs_space, act_space = make_spaces(self.task)
        self.render_mode = render_mode
        super().__init__(num_envs, obs_space, act_space)
        self._actions: torch.Tensor | None = None

    def _infos(self) -> list[dict]:
        info = {k: v.cpu().numpy() for k, v in self.core.info.items()}
        return [{k: (bool(v[i]) if v.dtype == np.bool_ else float(v[i])) for k, v in info.items()}
                for i in range(self.num_envs)]

    def reset(self) -> np.ndarray:
        self._check_open("reset")
        seeds = [s for s in self._seeds] if any(s is not None for s in self._seeds) else None
        obs = self.core.reset(seed=seeds)
        self._reset_seeds()
        self.reset_infos = self._infos()
        return obs.cpu().numpy()

    def step_async(self, actions: np.ndarray) -> None:
        self._check_open("step")
        actions = np.asarray(actions, dtype=np.float32).reshape(self.num_envs, -1)
        self._actions = torch.as_tensor(actions, device=self.core.device)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("step_wait: call step_async first")
        obs, reward, terminated, truncated = self.core.step(self._actions)
        self._actions = None
        done = terminated | truncated
        infos = self._infos()
        done_np = done.cpu().numpy()
        if done_np.any():
            last = obs.cpu().numpy()
            trunc = (truncated & ~terminated).cpu().numpy()
            for i in np.flatnonzero(done_np):
                infos[i]["terminal_observation"] = last[i]
                infos[i]["TimeLimit.truncated"] = bool(trunc[i])
            obs = self.core.reset(done)
        return obs.cpu().numpy(), reward.cpu().numpy(), done_np, infos

    def close(self) -> None:
        self.closed = True

    def _check_open(self, method: str) -> None:
        if getattr(self, "closed", False):
            raise RuntimeError(f"{method}: the environment was closed (close() was called)")

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [frame for frame in self.core.render().cpu().numpy()]

    def render(self, mode: str | None = None):
        frames = self.get_images()
        return frames[0] if frames else None

    # one batched env stands for all worlds: attributes are the same for every index
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        value = getattr(self, attr_name) if hasattr(self, attr_name) else getattr(self.task, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        out = getattr(self, method_name)(*method_args, **method_kwargs)
        return [out for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]
