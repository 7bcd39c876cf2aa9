"""rdpe_envs: reinforcement-learning environments on batched particle worlds (built on :mod:`rdpe_torch`).

Single-agent tasks (``TASKS``; Gymnasium ids from :func:`gym_id`): ``rdpe/FlockSteer-v1``,
``rdpe/Herding-v1``, ``rdpe/EpidemicContainment-v1``, ``rdpe/Navigation-v0``,
``rdpe/TemperatureControl-v0``, ``rdpe/Evasion-v0``. Importing the package registers them for
``gym.make`` and ``gym.make_vec(..., vectorization_mode="vector_entry_point")``, with
``spec.max_episode_steps`` set. Multi-agent tasks (``AGENT_TASKS``: ``Flocking``,
``MultiNavigation``, ``Dispersion``; one agent per particle) run as
:class:`rdpe_envs.torchrl_agents.AgentTorchRLEnv` (TorchRL's multi-agent keys),
:class:`rdpe_envs.pettingzoo_env.ParticleParallelEnv` (PettingZoo), or centralized under the ids
``rdpe/<Name>-v0`` (one controller for the team). VMAS's own scenarios with VMAS's physics,
observations and rewards (``Vmas<Scenario>``, matched step by step against VMAS) are in
:mod:`rdpe_envs.vmas_like` (``VMAS_TASKS``; by name in the TorchRL and PettingZoo envs).

Front ends: :class:`ParticleVectorEnv` / :class:`ParticleEnv` (Gymnasium), :mod:`rdpe_envs.sb3`
(a Stable-Baselines3 ``VecEnv``), :class:`ParticleTorchRLEnv` (TorchRL), :mod:`rdpe_envs.benchmarl_task`
(BenchMARL's ``Task`` enum of the multi-agent tasks; the ``marl`` extra), :mod:`rdpe_envs.wrappers`
(torch-native statistics and normalization wrappers), :mod:`rdpe_envs.functional` (a pure,
differentiable ``step(state, action)``; ``EnvCore.functional()``). See ``docs/environments.md``.
"""

from __future__ import annotations

import gymnasium as gym

from .agent_tasks import AGENT_TASKS, AgentTask, Centralized, Dispersion, Flocking, MultiNavigation
from .core import EnvCore, Evaluation, Shape, Task
from .gym_env import ParticleEnv, ParticleVectorEnv
from .tasks import TASKS, EpidemicContainment, Evasion, FlockSteer, Herding, Navigation, TemperatureControl, gym_id

for _name, _cls in {**TASKS, **AGENT_TASKS}.items():
    _id = gym_id(_name) if _name in TASKS else f"rdpe/{_name}-v0"
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point="rdpe_envs.gym_env:ParticleEnv",
            vector_entry_point="rdpe_envs.gym_env:ParticleVectorEnv",
            max_episode_steps=_cls.max_episode_steps,
            kwargs={"task": _name},
        )

_LAZY = {"ParticleTorchRLEnv": ("torchrl_env", "ParticleTorchRLEnv"),
         "AgentTorchRLEnv": ("torchrl_agents", "AgentTorchRLEnv"),
         "ParticleParallelEnv": ("pettingzoo_env", "ParticleParallelEnv"),
         "ParticleVecEnv": ("sb3", "ParticleVecEnv")}


# submodules reachable as attributes (``rdpe_envs.wrappers.RecordEpisodeStatistics``) after ``import rdpe_envs``
_SUBMODULES = ("agent_tasks", "bench", "benchmarl_task", "core", "evaluation", "functional", "gym_env", "neighborhoods",
               "observations", "pettingzoo_env", "scaling", "sb3", "sharded", "tasks", "torchrl_agents",
               "torchrl_env", "training", "vmas_like", "wrappers")


def __getattr__(name: str):
    import importlib  # noqa: PLC0415

    if name in _LAZY:  # torchrl, pettingzoo and SB3 are slow or optional imports: only when asked for
        module, attr = _LAZY[name]
        return getattr(importlib.import_module(f".{module}", __name__), attr)
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module 'rdpe_envs' has no attribute {name!r}")


__all__ = ["AGENT_TASKS", "AgentTask", "AgentTorchRLEnv", "Centralized", "Dispersion", "EnvCore", "EpidemicContainment",
           "Evaluation", "Evasion", "FlockSteer", "Flocking", "Herding", "MultiNavigation", "Navigation", "ParticleEnv",
           "ParticleParallelEnv", "ParticleTorchRLEnv", "ParticleVecEnv", "ParticleVectorEnv", "Shape", "TASKS", "Task",
           "TemperatureControl", "gym_id"]
