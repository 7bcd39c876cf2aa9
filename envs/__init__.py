"""rdpe_envs: Gymnasium and TorchRL environments in which agents steer the rule parameters of
batched particle scenes (built on :mod:`rdpe_torch`).

Importing the package registers the Gymnasium ids ``rdpe/FlockSteer-v0``, ``rdpe/Herding-v0``
and ``rdpe/EpidemicContainment-v0`` (``gym.make`` and
``gym.make_vec(..., vectorization_mode="vector_entry_point")``). The TorchRL environment is
:class:`rdpe_envs.torchrl_env.ParticleTorchRLEnv` (imported on first use of the name).
"""

from __future__ import annotations

import gymnasium as gym

from .core import EnvCore, Task
from .gym_env import ParticleEnv, ParticleVectorEnv
from .tasks import TASKS, EpidemicContainment, FlockSteer, Herding

for _name in TASKS:
    _id = f"rdpe/{_name}-v0"
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point="rdpe_envs.gym_env:ParticleEnv",
            vector_entry_point="rdpe_envs.gym_env:ParticleVectorEnv",
            kwargs={"task": _name},
        )


def __getattr__(name: str):
    if name == "ParticleTorchRLEnv":  # torchrl is slow to import: only when asked for
        from .torchrl_env import ParticleTorchRLEnv

        return ParticleTorchRLEnv
    raise AttributeError(f"module 'rdpe_envs' has no attribute {name!r}")


__all__ = ["EnvCore", "EpidemicContainment", "FlockSteer", "Herding", "ParticleEnv", "ParticleTorchRLEnv",
           "ParticleVectorEnv", "TASKS", "Task"]
