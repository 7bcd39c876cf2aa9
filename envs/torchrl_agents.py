"""A TorchRL ``EnvBase`` for the multi-agent tasks, with TorchRL's multi-agent key convention.

Agents are grouped as in ``torchrl.envs.utils.MarlGroupMapType``: ``ALL_IN_ONE_GROUP`` (default,
one group ``"agents"``: keys ``("agents", "observation")`` ``[B, M, O]``, ``("agents", "action")``
``[B, M, A]``, ``("agents", "reward")`` ``[B, M, 1]``) or ``ONE_GROUP_PER_AGENT`` (groups
``"agent_0"`` ... with ``[B, O]``, ``[B, A]``, ``[B, 1]``). ``done``, ``terminated`` and
``truncated`` ``[B, 1]`` are at the root (the team's episode ends together), as in TorchRL's VMAS
env; the task's metrics are under ``"info"``. ``group_map`` holds the agent names per group.
``n_agents``, ``agent_names`` and the ``unbatched_*_spec`` names are ``VmasEnv``'s, so TorchRL's
MAPPO tutorial (``multiagent_ppo``) runs with this env in place of ``VmasEnv`` by changing the
constructor only (``tests/test_env_marl.py`` runs it).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import MarlGroupMapType

from rdpe_torch.scene import resolve_device

from .agent_tasks import AGENT_TASKS, AgentTask
from .core import EnvCore
from .discrete_actions import num_choices, to_continuous
from .torchrl_env import _info_spec


def make_agent_task(task: str | AgentTask, kwargs: dict) -> AgentTask:
    if isinstance(task, AgentTask):
        if kwargs:
            raise ValueError("task: pass task arguments to the AgentTask itself when giving an instance")
        return task
    from .vmas_like import VMAS_TASKS  # noqa: PLC0415

    known = {**AGENT_TASKS, **VMAS_TASKS}
    if task not in known:
        raise ValueError(f"task: unknown multi-agent task {task!r}; choose from {', '.join(known)}")
    return known[task](**kwargs)


class AgentTorchRLEnv(EnvBase):
    """B worlds of a multi-agent particle task (one agent per particle) as a TorchRL environment.

    Args:
        task: a name from ``rdpe_envs.AGENT_TASKS`` or ``rdpe_envs.vmas_like.VMAS_TASKS``, or an
            :class:`AgentTask`.
        num_envs: B. device, seed (None: fresh entropy), world_offset: as :class:`ParticleTorchRLEnv`.
        group_map: ``MarlGroupMapType.ALL_IN_ONE_GROUP`` (default) or ``ONE_GROUP_PER_AGENT``.
        render_size: pixels per side of :meth:`render`.
        discrete_actions: one categorical action per agent of ``3^A`` choices (int64, shape
            ``[B, M]`` in the one group), VMAS's ``continuous_actions=False``
            (:mod:`rdpe_envs.discrete_actions`); default: continuous actions in ``[-1, 1]``.
        **task_kwargs: the task's arguments.
    """

    def __init__(self, task: str | AgentTask = "Flocking", num_envs: int = 1, *, device: str | torch.device = "cpu",
                 seed: int | None = None, world_offset: int = 0,
                 group_map: MarlGroupMapType = MarlGroupMapType.ALL_IN_ONE_GROUP, render_size: int = 256,
                 discrete_actions: bool = False, **task_kwargs: Any) -> None:
        task = make_agent_task(task, task_kwargs)
        device = resolve_device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.task = task
        self.render_size = render_size
        self.discrete_actions = bool(discrete_actions)
        self.core = EnvCore(task, num_envs, device, seed, world_offset=world_offset)
        self._seed = None
        m, b = task.num_agents, num_envs
        names = [f"agent_{i}" for i in range(m)]
        if not isinstance(group_map, MarlGroupMapType):
            raise ValueError(f"group_map: expected a MarlGroupMapType, got {group_map!r}")
        self.group_map = group_map.get_group_map(names)
        self._groups = {g: [names.index(a) for a in agents] for g, agents in self.group_map.items()}
        low = torch.tensor(task.observation_bounds()[0], device=device)
        high = torch.tensor(task.observation_bounds()[1], device=device)
        obs, act, rew = {}, {}, {}
        for group, members in self._groups.items():
            lead = (b, len(members)) if group_map == MarlGroupMapType.ALL_IN_ONE_GROUP else (b,)
            o = task.observation_size
            obs[group] = Composite(observation=Bounded(low=low.expand(*lead, o), high=high.expand(*lead, o),
                                                       shape=(*lead, o), dtype=torch.float32, device=device),
                                   shape=lead, device=device)
            if self.discrete_actions:
                action = Categorical(num_choices(task.action_size), shape=lead, dtype=torch.int64, device=device)
            else:
                action = Bounded(low=-1.0, high=1.0, shape=(*lead, task.action_size), dtype=torch.float32,
                                 device=device)
            act[group] = Composite(action=action, shape=lead, device=device)
            rew[group] = Composite(reward=Unbounded(shape=(*lead, 1), dtype=torch.float32, device=device),
                                   shape=lead, device=device)
        self._lead_agents = group_map == MarlGroupMapType.ALL_IN_ONE_GROUP
        self.observation_spec = Composite(**obs, info=_info_spec(self.core, b, device), shape=(b,), device=device)
        self.action_spec = Composite(**act, shape=(b,), device=device)
        self.reward_spec = Composite(**rew, shape=(b,), device=device)
        flag = lambda: Categorical(2, shape=(b, 1), dtype=torch.bool, device=device)  # noqa: E731
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), shape=(b,), device=device)

    @property
    def n_agents(self) -> int:
        """M, the number of agents (``VmasEnv.n_agents``, read by TorchRL's multi-agent tutorials)."""
        return self.task.num_agents

    @property
    def agent_names(self) -> list[str]:
        """``["agent_0", ...]`` (``VmasEnv.agent_names``)."""
        return [name for names in self.group_map.values() for name in names]

    # the names older TorchRL tutorials read from VmasEnv (the full specs without the batch dimension)
    @property
    def unbatched_action_spec(self) -> Composite:
        return self.full_action_spec_unbatched

    @property
    def unbatched_observation_spec(self) -> Composite:
        return self.full_observation_spec_unbatched

    @property
    def unbatched_reward_spec(self) -> Composite:
        return self.full_reward_spec_unbatched

    @property
    def unbatched_done_spec(self) -> Composite:
        return self.full_done_spec_unbatched

    def _set_seed(self, seed: int | None) -> None:
        self._seed = seed

    def _split(self, values: torch.Tensor, key: str) -> dict:
        out = {}
        for group, members in self._groups.items():
            v = values[:, members] if self._lead_agents else values[:, members[0]]
            lead = v.shape[:2] if self._lead_agents else v.shape[:1]
            out[group] = TensorDict({key: v}, batch_size=lead, device=self.device)
        return out

    def _info(self) -> TensorDict:
        return TensorDict({k: v.float() if v.dtype != torch.bool else v for k, v in self.core.info.items()},
                          batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(self.batch_size)
        seed, self._seed = self._seed, None
        obs = self.core.reset(mask, seed=seed)
        zeros = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        return TensorDict({**self._split(obs, "observation"), "info": self._info(), "done": zeros,
                           "terminated": zeros.clone(), "truncated": zeros.clone()},
                          batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDict) -> TensorDict:
        m = self.task.num_agents
        action = torch.empty(*self.batch_size, m, self.task.action_size, device=self.device)
        for group, members in self._groups.items():
            a = tensordict.get((group, "action"))
            if self.discrete_actions:
                a = to_continuous(a, self.task.action_size)
            action[:, members] = a if self._lead_agents else a[:, None]
        obs, reward, terminated, truncated = self.core.step(action)
        out = self._split(obs, "observation")
        for group, td in self._split(reward[..., None], "reward").items():
            out[group].update(td)
        return TensorDict({**out, "info": self._info(), "done": (terminated | truncated)[:, None],
                           "terminated": terminated[:, None], "truncated": truncated[:, None]},
                          batch_size=self.batch_size, device=self.device)

    def render(self, worlds=None):
        """``[B, H, W, 3]`` uint8 frames (numpy) of every world, or of the indices ``worlds``, task
        objects drawn; ``PixelRenderTransform`` and ``VideoRecorder`` store them per world."""
        return self.core.render(worlds, self.render_size).cpu().numpy()
