"""BenchMARL tasks over the multi-agent particle tasks: :class:`RdpeTask` (a BenchMARL ``Task``
enum) and :class:`RdpeTaskClass` (its ``TaskClass``), so BenchMARL's algorithms (MAPPO, IPPO,
MASAC with continuous actions; IQL, VDN, QMIX, MAPPO, ... with discrete ones) train on
:class:`rdpe_envs.AgentTorchRLEnv` with no glue.

Install: ``pip install -c constraints.txt -e '.[marl]'``. BenchMARL 1.5 pins ``torchrl<0.12``;
this project's ``envs`` extra admits torchrl 0.11 to 0.16, so the ``marl`` extra resolves to
torchrl 0.11.1 and tensordict 0.11.0 (the lower end, tested by ``tests/test_benchmarl.py`` in
CI's second venv; the ``dev`` venv tests torchrl 0.15 without BenchMARL).

Usage (BenchMARL's own Python API; the task's arguments go in ``config``)::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from rdpe_envs.benchmarl_task import RdpeTask

    task = RdpeTask.FLOCKING.get_task(config={"num_particles": 4, "max_episode_steps": 50})
    experiment = Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
                            model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
                            seed=0, config=ExperimentConfig.get_from_yaml())
    experiment.run()

Members: one per name of ``rdpe_envs.AGENT_TASKS`` and ``rdpe_envs.vmas_like.VMAS_TASKS``, in
BenchMARL's upper snake case (``FLOCKING``, ``MULTI_NAVIGATION``, ``DISPERSION``,
``VMAS_NAVIGATION``, ...). ``RdpeTask.X.get_from_yaml()`` (no path) gives the task's own defaults,
since BenchMARL's ``conf/task`` folder has no file for these tasks; ``get_from_yaml(path)`` reads
a YAML file of task arguments. BenchMARL's hydra command line (``benchmarl/run.py task=...``)
does not know these tasks.

What BenchMARL reads (``env`` being the env BenchMARL built, transforms around
``AgentTorchRLEnv``):

* ``group_map``: ``{"agents": ["agent_0", ...]}``, or one group per team for a task of several
  (``VmasTag``: ``{"adversary": [...], "agent": [...]}``, as BenchMARL's VMAS ``simple_tag``);
  ``group_map=MarlGroupMapType.ONE_GROUP_PER_AGENT`` in ``config`` gives one group per agent.
* ``observation_spec``: ``(group, "observation")`` ``[M, O]`` per group, bounded; ``action_spec``:
  ``(group, "action")`` ``[M, A]`` in [-1, 1], or with discrete actions (BenchMARL's
  ``prefer_continuous_actions=False`` or a discrete-only algorithm) one categorical choice of
  ``3^A`` per agent, ``[M]`` int64: VMAS's ``continuous_actions=False`` mapping
  (:mod:`rdpe_envs.discrete_actions`), as BenchMARL's VMAS tasks with ``categorical_actions=True``.
* ``state_spec``: None. The tasks have no global state beyond the agents' observations, so MAPPO's
  and MASAC's centralised critics read every agent's observation (as BenchMARL does for VMAS).
* ``info_spec``: None. The task's metrics (per world, not per agent) are at the root
  ``"info"`` key, which BenchMARL excludes from the training batches and logs as
  ``collection/info/<metric>``; :meth:`RdpeTaskClass.log_info` adds
  ``collection/info/is_success_at_done`` (the success rate of the episodes that ended).
* ``max_steps``: the task's ``max_episode_steps`` (the env truncates there).
* rewards ``(group, "reward")`` ``[M, 1]`` and the team's ``done``/``terminated``/``truncated``
  at the root, as VMAS's; BenchMARL expands them to the agents.
* rendering: the first world's frame, ``[H, W, 3]`` uint8 (BenchMARL's evaluation video).
  BenchMARL writes that video through torchvision, which must match torch's build: PyPI's
  torchvision does not load beside a CPU-only torch wheel (``operator torchvision::nms does not
  exist``), so there set ``ExperimentConfig.render = False`` (the evaluation itself runs).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Callable
from typing import Any

try:
    from benchmarl.environments.common import Task, TaskClass
except ImportError as err:  # pragma: no cover - the message is the point
    raise ImportError(
        "rdpe_envs.benchmarl_task needs BenchMARL: pip install -c constraints.txt -e '.[marl]' "
        "(BenchMARL 1.5 pins torchrl<0.12, and that extra installs the versions it accepts; "
        f"BenchMARL installed without its dependencies over a newer torchrl fails to import: {err})") from err

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs import EnvBase

from .agent_tasks import AGENT_TASKS
from .torchrl_agents import AgentTorchRLEnv, make_agent_task
from .vmas_like import VMAS_TASKS

TASK_NAMES = [*AGENT_TASKS, *VMAS_TASKS]
"""The task names a :class:`RdpeTaskClass` accepts (``rdpe_envs.AgentTorchRLEnv``'s)."""


def member_name(task: str) -> str:
    """``"MultiNavigation"`` -> ``"MULTI_NAVIGATION"`` (BenchMARL's enum convention)."""
    return re.sub(r"(?<!^)(?=[A-Z])", "_", task).upper()


_BY_MEMBER = {member_name(name): name for name in TASK_NAMES}


def _base(env: EnvBase) -> AgentTorchRLEnv:
    """The :class:`AgentTorchRLEnv` under BenchMARL's ``TransformedEnv`` layers."""
    while not isinstance(env, AgentTorchRLEnv):
        if not hasattr(env, "base_env"):
            raise TypeError(f"env: expected an AgentTorchRLEnv or transforms around one, got {type(env).__name__}")
        env = env.base_env
    return env


class RdpeTaskClass(TaskClass):
    """A BenchMARL task over :class:`rdpe_envs.AgentTorchRLEnv`.

    Args:
        name: a task name (``"Flocking"``, a key of ``AGENT_TASKS`` or ``VMAS_TASKS``) or its
            :class:`RdpeTask` member name (``"FLOCKING"``).
        config: the task's arguments (``num_particles``, ``max_episode_steps``, ...) and
            ``AgentTorchRLEnv``'s ``group_map``; ``{}`` for the task's defaults.
    """

    def __init__(self, name: str, config: dict[str, Any] | None) -> None:
        task = _BY_MEMBER.get(name, name)
        if task not in TASK_NAMES:
            raise ValueError(f"name: unknown multi-agent task {name!r}; choose from {', '.join(TASK_NAMES)}")
        if config is not None and not isinstance(config, dict):
            raise TypeError(f"config: expected a dict of task arguments, got {type(config).__name__}")
        super().__init__(name=name, config=config)
        self.task_name = task
        reserved = {"num_envs", "seed", "device", "discrete_actions"} & set(self.config)
        if reserved:
            raise ValueError(f"config: {sorted(reserved)} are set by BenchMARL's experiment, not by the task config")
        task_kwargs = {k: v for k, v in self.config.items() if k != "group_map"}
        make_agent_task(task, copy.deepcopy(task_kwargs)).check()  # bad arguments fail here, not in BenchMARL's setup

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: str | torch.device) -> Callable[[], EnvBase]:
        config, task, discrete = copy.deepcopy(self.config), self.task_name, not continuous_actions
        return lambda: AgentTorchRLEnv(task, num_envs, seed=seed, device=device, discrete_actions=discrete, **config)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return True

    def has_render(self, env: EnvBase) -> bool:
        return True

    def max_steps(self, env: EnvBase) -> int:
        return _base(env).task.max_episode_steps

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return _base(env).group_map

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        del spec["info"]  # the task's metrics (root level, per world): logged, not observed
        return spec

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None

    def info_spec(self, env: EnvBase) -> Composite | None:
        return None

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "rdpe"

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        """``collection/info/is_success_at_done``: the success rate of the episodes that ended in the batch."""
        done = batch.get(("next", "done"), None)
        success = batch.get(("next", "info", "is_success"), None)
        if done is None or success is None:
            return {}
        done = done.reshape(success.shape)
        if not done.any():
            return {}
        return {"collection/info/is_success_at_done": success[done].float().mean().item()}

    @staticmethod
    def render_callback(experiment, env: EnvBase, data: TensorDictBase):
        return _base(env).render([0])[0]


def _task_config_from_yaml(path: str) -> dict[str, Any]:
    import yaml  # BenchMARL's hydra brings PyYAML

    with open(path) as f:
        config = yaml.safe_load(f) or {}
    if not isinstance(config, dict):
        raise TypeError(f"path: {path} holds {type(config).__name__}, expected a mapping of task arguments")
    config.pop("defaults", None)  # a hydra defaults list, as BenchMARL's own task files have
    return config


class RdpeTask(Task):
    """BenchMARL's enum of this package's multi-agent tasks: one member per name of
    ``AGENT_TASKS`` and ``VMAS_TASKS`` (``member_name`` of it; a test keeps the lists equal)."""

    FLOCKING = None
    MULTI_NAVIGATION = None
    DISPERSION = None
    VMAS_NAVIGATION = None
    VMAS_DISPERSION = None
    VMAS_FLOCKING = None
    VMAS_TRANSPORT = None
    VMAS_WHEEL = None
    VMAS_BALANCE = None
    VMAS_PASSAGE = None
    VMAS_GIVE_WAY = None
    VMAS_SAMPLING = None
    VMAS_DISCOVERY = None
    VMAS_TAG = None

    @staticmethod
    def associated_class():
        return RdpeTaskClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """The task with its defaults (``path=None``) or with the arguments in the YAML file ``path``."""
        return self.get_task(config={} if path is None else _task_config_from_yaml(path))


__all__ = ["TASK_NAMES", "RdpeTask", "RdpeTaskClass", "member_name"]
