"""Viewing an environment: the viewer steps it with a policy (or uniform random actions in
[-1, 1]) and draws its task objects (goals, landmarks) over the particles."""

from __future__ import annotations

from typing import Any, Callable

import torch
from torch import Tensor


def env_core(env: Any):
    """The :class:`rdpe_envs.core.EnvCore` behind a Gymnasium, TorchRL, PettingZoo or SB3 front
    end (or the core itself)."""
    seen = set()
    while id(env) not in seen:
        seen.add(id(env))
        if hasattr(env, "task") and hasattr(env, "sim") and hasattr(env, "check_action"):
            return env
        for attr in ("core", "vector", "venv", "unwrapped", "env"):
            inner = getattr(env, attr, None)
            if inner is not None and inner is not env:
                env = inner
                break
        else:
            break
    raise TypeError(f"env: expected an rdpe_envs environment (with an EnvCore), got {type(env).__name__}")


class EnvDriver:
    """Advances an environment: one viewer step is one environment step (``task.sim_steps``
    simulation steps), actions from ``policy(obs [B, O]) -> [B, A]`` or uniform in [-1, 1];
    worlds that ended restart on the next step. ``episode_return`` is the running return per world
    (``[B]``, or ``[B, A]`` per agent of a multi-agent task)."""

    def __init__(self, env: Any, policy: Callable[[Tensor], Tensor] | None = None, seed: int = 0) -> None:
        self.core = env_core(env)
        self.policy = policy
        self.generator = torch.Generator().manual_seed(seed)
        self.done: Tensor | None = None
        self.episode_return = torch.zeros(self.core.sim.num_worlds)

    @property
    def sim(self):
        return self.core.sim

    def action(self) -> Tensor:
        core = self.core
        if self.policy is not None:
            with torch.no_grad():
                act = self.policy(core.obs)
            act = torch.as_tensor(act, dtype=torch.float32, device=core.device)
        else:
            shape = (core.sim.num_worlds, *core.task.action_shape)
            act = (torch.rand(shape, generator=self.generator) * 2 - 1).to(core.device)
        return act

    def advance(self, steps: int) -> None:
        for _ in range(steps):
            obs, reward, terminated, truncated = self.core.step(self.action(), self.done)
            self.done = terminated | truncated
            r = reward.detach().cpu()  # [B] or, for multi-agent tasks, [B, A]
            if self.episode_return.shape != r.shape:
                self.episode_return = torch.zeros_like(r)
            done = self.done.cpu().reshape(r.shape[:1] + (1,) * (r.dim() - 1))
            self.episode_return = torch.where(done, 0.0, self.episode_return + r)

    def reset(self, seed: int | None = None) -> None:
        self.core.reset(seed=seed)
        self.done = None

    def shapes(self) -> list:
        return list(self.core.task.shapes(self.core.sim, self.core.task_state))


def view_env(env: Any, policy: Callable[[Tensor], Tensor] | None = None, *, block: bool = True, **kw: Any):
    """Show an environment acting live in the browser: ``policy(obs) -> action`` (a callable on
    ``[B, O]`` observations; None: uniform random actions). Keywords go to
    :class:`~rdpe_torch.viewer.Viewer` (``port``, ``world``, ``steps_per_frame``, ...)."""
    from .server import Viewer  # noqa: PLC0415

    driver = EnvDriver(env, policy)
    kw.setdefault("color_by", "type" if driver.sim.state.type is not None else "speed")
    viewer = Viewer(driver.sim, driver=driver, **kw)
    if block:
        viewer.run()
        return viewer
    return viewer.start()
