"""A native TorchRL ``EnvBase`` for the single-agent tasks: batch_size ``[B]``, one batched
simulation, partial resets through ``"_reset"``, bounded observation specs, ``render``."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from rdpe_torch.scene import resolve_device

from .core import EnvCore, Task
from .gym_env import make_task


def _info_spec(core: EnvCore, b: int, device) -> Composite:
    specs = {k: (Categorical(2, shape=(b,), dtype=torch.bool, device=device) if v.dtype == torch.bool
                 else Unbounded(shape=(b,), dtype=torch.float32, device=device)) for k, v in core.info.items()}
    return Composite(specs, shape=(b,), device=device)


class ParticleTorchRLEnv(EnvBase):
    """B worlds of a single-agent particle task as a TorchRL environment.

    Keys: ``"observation"`` ``[B, O]`` float32 (``Bounded`` by the task's bounds, as the
    Gymnasium space), ``"action"`` ``[B, A]`` float32 in ``[-1, 1]`` (mapped onto the task's rule
    parameters), ``"reward"`` ``[B, 1]``, ``"done"``/``"terminated"``/``"truncated"`` ``[B, 1]``,
    and ``"info"``: the task's metrics and ``"is_success"`` ``[B]``.

    Args:
        task: a task name or a :class:`Task` (a multi-agent task name gives its centralized view;
            for per-agent keys use :class:`rdpe_envs.torchrl_agents.AgentTorchRLEnv`).
        num_envs: B. device: where the worlds and tensors live. seed: the base seed (None:
            fresh entropy).
        world_offset: the global index of the first world when this env is one shard of a larger
            batch (e.g. one env per device in a multi-process collector).
        render_size: pixels per side of :meth:`render`'s frames.
        **task_kwargs: the task's arguments.
    """

    def __init__(self, task: str | Task = "FlockSteer", num_envs: int = 1, *, device: str | torch.device = "cpu",
                 seed: int | None = None, world_offset: int = 0, render_size: int = 256, **task_kwargs: Any) -> None:
        task = make_task(task, task_kwargs)
        device = resolve_device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.task = task
        self.render_size = render_size
        self.core = EnvCore(task, num_envs, device, seed, world_offset=world_offset)
        self._seed = None
        b = num_envs
        low, high = task.observation_bounds()
        self.observation_spec = Composite(
            observation=Bounded(low=torch.tensor(low, device=device).expand(b, -1),
                                high=torch.tensor(high, device=device).expand(b, -1),
                                shape=(b, task.observation_size), dtype=torch.float32, device=device),
            info=_info_spec(self.core, b, device), shape=(b,), device=device)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(b, task.action_size), dtype=torch.float32, device=device)
        self.reward_spec = Unbounded(shape=(b, 1), dtype=torch.float32, device=device)
        flag = lambda: Categorical(2, shape=(b, 1), dtype=torch.bool, device=device)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(b,), device=device)

    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed

    def _info(self) -> TensorDict:
        return TensorDict({k: v.float() if v.dtype != torch.bool else v for k, v in self.core.info.items()},
                          batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(self.batch_size)
        seed, self._seed = self._seed, None  # a seed set with set_seed applies to the next reset
        obs = self.core.reset(mask, seed=seed)
        zeros = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return TensorDict(observation=obs, info=self._info(), done=zeros, terminated=zeros.clone(),
                          truncated=zeros.clone(), batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDict) -> TensorDict:
        obs, reward, terminated, truncated = self.core.step(tensordict.get("action"))
        return TensorDict(observation=obs, info=self._info(), reward=reward[:, None],
                          done=(terminated | truncated)[:, None], terminated=terminated[:, None],
                          truncated=truncated[:, None], batch_size=self.batch_size, device=self.device)

    def view(self, policy=None, **kw):
        """Watch the environment act live in the browser: ``policy`` maps the observation tensor
        ``[B, O]`` to actions ``[B, A]`` (None: random); see :func:`rdpe_torch.viewer.view_env`."""
        return self.core.view(policy, **kw)

    def render(self, worlds=None):
        """``[B, H, W, 3]`` uint8 frames (numpy) of every world, or of the indices ``worlds``, task
        objects drawn; ``PixelRenderTransform`` and ``VideoRecorder`` store them per world."""
        return self.core.render(worlds, self.render_size).cpu().numpy()
