"""A native TorchRL ``EnvBase``: batch_size ``[B]``, one batched simulation, the rule parameters
steered by the agent as the action (PendulumEnv-style), partial resets through ``"_reset"``."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from rdpe_torch.scene import resolve_device

from .core import EnvCore, Task
from .gym_env import _make_task


class ParticleTorchRLEnv(EnvBase):
    """B worlds of a particle task as a TorchRL environment.

    Keys: ``"observation"`` ``[B, O]`` float32, ``"action"`` ``[B, A]`` float32 in ``[-1, 1]`` (the
    task's rule parameters, mapped onto their ranges), ``"reward"`` ``[B, 1]``,
    ``"done"``/``"terminated"``/``"truncated"`` ``[B, 1]``.

    Args:
        task: a task name or a :class:`Task`.
        num_envs: B. device: where the worlds and tensors live. seed: the base seed.
        world_offset: the global index of the first world when this env is one shard of a larger
            batch (e.g. one env per device in a multi-process collector).
        **task_kwargs: the task's arguments.
    """

    def __init__(self, task: str | Task = "FlockSteer", num_envs: int = 1, *, device: str | torch.device = "cpu",
                 seed: int = 0, world_offset: int = 0, **task_kwargs: Any) -> None:
        task = _make_task(task, task_kwargs)
        device = resolve_device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.task = task
        self._seed = seed
        self.core = EnvCore(task, num_envs, device, seed, world_offset=world_offset)
        b = num_envs
        self.observation_spec = Composite(
            observation=Unbounded(shape=(b, task.observation_size), dtype=torch.float32, device=device),
            shape=(b,), device=device)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(b, len(task.action_low)), dtype=torch.float32, device=device)
        self.reward_spec = Unbounded(shape=(b, 1), dtype=torch.float32, device=device)
        flag = lambda: Categorical(2, shape=(b, 1), dtype=torch.bool, device=device)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(b,), device=device)

    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed
        self._reseed = seed is not None

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(self.batch_size)
        seed = self._seed if getattr(self, "_reseed", False) else None
        self._reseed = False
        obs = self.core.reset(mask, seed=seed)
        zeros = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return TensorDict(observation=obs, done=zeros, terminated=zeros.clone(), truncated=zeros.clone(),
                          batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDict) -> TensorDict:
        obs, reward, terminated, truncated = self.core.step(tensordict.get("action"))
        return TensorDict(
            observation=obs,
            reward=reward[:, None],
            done=(terminated | truncated)[:, None],
            terminated=terminated[:, None],
            truncated=truncated[:, None],
            batch_size=self.batch_size,
            device=self.device,
        )
