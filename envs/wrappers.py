"""Torch-native vector wrappers with the names and semantics of Gymnasium's
(``gymnasium.wrappers.vector``): ``RecordEpisodeStatistics``, ``NormalizeObservation``,
``NormalizeReward``, ``ClipAction``.

Gymnasium's own vector wrappers work on this package's environments with the numpy backend;
with ``array_backend="torch"`` they fail (they call numpy functions on tensors). These do the
same on tensors, on the environment's device, with no host synchronization on accelerators
(where Gymnasium adds ``info["episode"]`` only on steps in which an episode ended, these add it
on every step on accelerators, with ``info["_episode"]`` marking the worlds whose episode ended;
on the CPU they add it only when some episode ended, as Gymnasium does). They follow the
environment's ``metadata["autoreset_mode"]`` as Gymnasium's do: in NEXT_STEP the step after a
done is not counted (it is the reset step), in SAME_STEP every step counts.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any

import numpy as np
import torch
from gymnasium.spaces import Box
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space
from torch import Tensor

__all__ = ["ClipAction", "NormalizeObservation", "NormalizeReward", "RecordEpisodeStatistics", "RunningMeanStd"]


def _device(env: VectorEnv) -> torch.device:
    return getattr(env.unwrapped, "device", torch.device("cpu"))


def _mode(env: VectorEnv) -> AutoresetMode:
    return env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)


def _mask(options: dict | None, num_envs: int, device) -> Tensor | None:
    if options is None or options.get("reset_mask") is None:
        return None
    return torch.as_tensor(options["reset_mask"], device=device).to(torch.bool).reshape(num_envs)


class RunningMeanStd:
    """Mean, variance and count of values seen (Gymnasium's parallel update), in float64 tensors;
    ``update(x, weight)`` takes a batch ``[n, ...]`` and optional 0/1 weights ``[n]`` (no host sync)."""

    def __init__(self, shape: tuple[int, ...] = (), device: torch.device | str = "cpu", epsilon: float = 1e-4) -> None:
        self.mean = torch.zeros(shape, dtype=torch.float64, device=device)
        self.var = torch.ones(shape, dtype=torch.float64, device=device)
        self.count = torch.tensor(epsilon, dtype=torch.float64, device=device)

    def update(self, x: Tensor, weight: Tensor | None = None) -> None:
        x = x.to(torch.float64)
        w = torch.ones(x.shape[0], dtype=torch.float64, device=x.device) if weight is None else weight.to(torch.float64)
        w = w.reshape(-1, *([1] * (x.dim() - 1)))
        n = w.sum(0)
        safe = n.clamp(min=1e-12)
        batch_mean = (x * w).sum(0) / safe
        batch_var = (((x - batch_mean) ** 2) * w).sum(0) / safe
        n = n.reshape(()) if n.dim() else n
        delta = batch_mean - self.mean
        total = self.count + n
        new_mean = self.mean + delta * n / total
        m2 = self.var * self.count + batch_var * n + delta ** 2 * self.count * n / total
        self.mean, self.var, self.count = new_mean, m2 / total, total


class RecordEpisodeStatistics(VectorWrapper):
    """Episode returns, lengths and times in ``info["episode"]`` (``"r"``, ``"l"``, ``"t"``
    tensors ``[B]``, 0 where no episode ended) with ``info["_episode"]``; ``return_queue``,
    ``length_queue`` and ``time_queue`` keep the last ``buffer_length`` finished episodes (filled
    on the CPU only: on accelerators read ``info["episode"]``)."""

    def __init__(self, env: VectorEnv, buffer_length: int = 100, stats_key: str = "episode") -> None:
        super().__init__(env)
        self._stats_key = stats_key
        self._autoreset_mode = _mode(env)
        self.device = _device(env)
        self.episode_count = 0
        self.return_queue: deque = deque(maxlen=buffer_length)
        self.length_queue: deque = deque(maxlen=buffer_length)
        self.time_queue: deque = deque(maxlen=buffer_length)
        self._clear(None)

    def _clear(self, mask: Tensor | None) -> None:
        b, d = self.num_envs, self.device
        now = torch.full((b,), time.perf_counter(), dtype=torch.float64, device=d)
        if mask is None:
            self.episode_returns = torch.zeros(b, dtype=torch.float64, device=d)
            self.episode_lengths = torch.zeros(b, dtype=torch.int64, device=d)
            self.episode_start_times = now
            self.prev_dones = torch.zeros(b, dtype=torch.bool, device=d)
        else:
            self.episode_returns = torch.where(mask, 0.0, self.episode_returns)
            self.episode_lengths = torch.where(mask, 0, self.episode_lengths)
            self.episode_start_times = torch.where(mask, now, self.episode_start_times)
            self.prev_dones = self.prev_dones & ~mask

    def reset(self, *, seed=None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._clear(_mask(options, self.num_envs, self.device))
        return obs, info

    def step(self, actions):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        reward = torch.as_tensor(rewards, device=self.device).to(torch.float64)
        if self._autoreset_mode == AutoresetMode.SAME_STEP:
            self.episode_returns = self.episode_returns + reward
            self.episode_lengths = self.episode_lengths + 1
        else:
            self.episode_returns = torch.where(self.prev_dones, 0.0, self.episode_returns + reward)
            self.episode_lengths = torch.where(self.prev_dones, 0, self.episode_lengths + 1)
            now = torch.full_like(self.episode_start_times, time.perf_counter())
            self.episode_start_times = torch.where(self.prev_dones, now, self.episode_start_times)
        dones = torch.as_tensor(terminations, device=self.device) | torch.as_tensor(truncations, device=self.device)
        self.prev_dones = dones
        on_cpu = self.device.type == "cpu"
        if not on_cpu or bool(dones.any()):
            if self._stats_key in infos or f"_{self._stats_key}" in infos:
                raise ValueError(f"Attempted to add episode stats with key '{self._stats_key}' but this key already "
                                 f"exists in info: {list(infos.keys())}")
            elapsed = time.perf_counter() - self.episode_start_times
            infos[self._stats_key] = {"r": torch.where(dones, self.episode_returns, 0.0),
                                      "l": torch.where(dones, self.episode_lengths, 0),
                                      "t": torch.where(dones, elapsed, 0.0)}
            infos[f"_{self._stats_key}"] = dones
            if on_cpu:
                index = dones.nonzero().flatten()
                self.episode_count += int(index.numel())
                self.return_queue.extend(self.episode_returns[index].tolist())
                self.length_queue.extend(self.episode_lengths[index].tolist())
                self.time_queue.extend(elapsed[index].tolist())
            if self._autoreset_mode == AutoresetMode.SAME_STEP:
                self._clear(dones)
        return obs, rewards, terminations, truncations, infos


class NormalizeObservation(VectorWrapper):
    """Observations shifted and scaled by their running mean and variance:
    ``(obs - mean) / sqrt(var + epsilon)`` (float32 tensors); ``update_running_mean`` freezes
    the statistics. As Gymnasium's, it needs NEXT_STEP autoreset and refuses partial resets;
    the observation space becomes unbounded."""

    def __init__(self, env: VectorEnv, epsilon: float = 1e-8) -> None:
        super().__init__(env)
        if env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP) != AutoresetMode.NEXT_STEP:
            raise ValueError(f"Expected env.metadata['autoreset_mode'] to be AutoresetMode.NEXT_STEP, got "
                             f"{env.metadata['autoreset_mode']}")
        self.single_observation_space = Box(-np.inf, np.inf, env.single_observation_space.shape, np.float32)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.obs_rms = RunningMeanStd(env.single_observation_space.shape, _device(env))
        self.epsilon = epsilon
        self.update_running_mean = True

    def _normalize(self, obs) -> Tensor:
        obs = torch.as_tensor(obs)
        if self.update_running_mean:
            self.obs_rms.update(obs)
        return ((obs - self.obs_rms.mean) / torch.sqrt(self.obs_rms.var + self.epsilon)).to(torch.float32)

    def reset(self, *, seed=None, options: dict | None = None):
        if options is not None and options.get("reset_mask") is not None and not bool(np.all(np.asarray(
                options["reset_mask"].cpu() if isinstance(options["reset_mask"], Tensor) else options["reset_mask"]))):
            raise ValueError("NormalizeObservation does not support partial resets. The 'reset_mask' must contain all True values.")
        obs, info = self.env.reset(seed=seed, options=options)
        return self._normalize(obs), info

    def step(self, actions):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        return self._normalize(obs), rewards, terminations, truncations, infos


class NormalizeReward(VectorWrapper):
    """Rewards divided by the running standard deviation of the discounted return,
    ``reward / sqrt(var + epsilon)`` (Gymnasium's semantics, tensors)."""

    def __init__(self, env: VectorEnv, gamma: float = 0.99, epsilon: float = 1e-8) -> None:
        super().__init__(env)
        if not 0 <= gamma <= 1:
            raise ValueError(f"gamma: expected a number in [0, 1], got {gamma}")
        if not epsilon > 0:
            raise ValueError(f"epsilon: expected a positive number, got {epsilon}")
        self.device = _device(env)
        self.return_rms = RunningMeanStd((), self.device)
        self.accumulated_reward = torch.zeros(self.num_envs, dtype=torch.float64, device=self.device)
        self._prev_dones = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self.gamma, self.epsilon = gamma, epsilon
        self.update_running_mean = True
        self._autoreset_mode = _mode(env)

    def reset(self, *, seed=None, options: dict | None = None):
        self.accumulated_reward = torch.zeros_like(self.accumulated_reward)
        self._prev_dones = torch.zeros_like(self._prev_dones)
        return self.env.reset(seed=seed, options=options)

    def step(self, actions):
        obs, rewards, terminations, truncations, infos = self.env.step(actions)
        reward = torch.as_tensor(rewards, device=self.device).to(torch.float64)
        terminated = torch.as_tensor(terminations, device=self.device)
        if self._autoreset_mode == AutoresetMode.SAME_STEP:
            active = torch.ones_like(terminated)
        else:
            active = ~self._prev_dones
        updated = self.accumulated_reward * self.gamma * (~terminated).to(torch.float64) + reward
        self.accumulated_reward = torch.where(active, updated, self.accumulated_reward)
        if self.update_running_mean:
            self.return_rms.update(self.accumulated_reward, active)
        dones = terminated | torch.as_tensor(truncations, device=self.device)
        if self._autoreset_mode == AutoresetMode.SAME_STEP:
            self.accumulated_reward = torch.where(dones, 0.0, self.accumulated_reward)
        self._prev_dones = dones
        normalized = (reward / torch.sqrt(self.return_rms.var + self.epsilon)).to(torch.float32)
        return obs, normalized, terminations, truncations, infos


class ClipAction(VectorWrapper):
    """Actions clipped into the action space's bounds (tensors or arrays)."""

    def __init__(self, env: VectorEnv) -> None:
        super().__init__(env)
        space = env.single_action_space
        if not isinstance(space, Box):
            raise TypeError(f"env: ClipAction needs a Box action space, got {type(space).__name__}")
        self._low, self._high = space.low, space.high

    def step(self, actions):
        if isinstance(actions, Tensor):
            low = torch.as_tensor(self._low, dtype=actions.dtype, device=actions.device)
            high = torch.as_tensor(self._high, dtype=actions.dtype, device=actions.device)
            actions = torch.maximum(torch.minimum(actions, high), low)
        else:
            actions = np.clip(actions, self._low, self._high)
        return self.env.step(actions)
