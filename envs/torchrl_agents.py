"""A TorchRL ``EnvBase`` for the multi-agent tasks, with TorchRL's multi-agent key convention.

Agents are grouped by default as the task's teams (``task.groups()``), as TorchRL's ``VmasEnv``
groups VMAS's agents by their name's prefix: one group ``"agents"`` for the one-team tasks (keys
``("agents", "observation")`` ``[B, M, O]``, ``("agents", "action")`` ``[B, M, A]``,
``("agents", "reward")`` ``[B, M, 1]``, the same as ``MarlGroupMapType.ALL_IN_ONE_GROUP``), and
one group per team for a task of several (``VmasTag``: ``("adversary", "observation")``
``[B, 3, 16]``, ``("agent", "observation")`` ``[B, 1, 14]``). ``ONE_GROUP_PER_AGENT`` gives groups
named by the agents (``"agent_0"`` ..., ``[B, O_i]``, ``[B, A]``, ``[B, 1]``); a dict maps group
names to agent names (a group's agents must observe the same length). ``done``, ``terminated``
and ``truncated`` ``[B, 1]`` are at the root, as in TorchRL's VMAS env; a task whose agents
finish one by one (``task.has_agent_done``) also has them per group (``(group, "done")``
``[B, M_g, 1]``; ``terminated``: the agent finished, ``truncated``: the world's time ran out
before it did), as TorchRL's PettingZoo env; the root's ``terminated`` is every agent's. The
task's metrics are under ``"info"``. ``group_map`` holds the agent names per group.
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
from torchrl.envs.utils import MarlGroupMapType, check_marl_grouping

from rdpe_torch.scene import resolve_device

from .agent_groups import agent_bounds, agent_done, agent_obs_sizes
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
        group_map: None (default: the task's teams), ``MarlGroupMapType.ALL_IN_ONE_GROUP`` (one
            group ``"agents"``; only where every agent observes the same length),
            ``ONE_GROUP_PER_AGENT``, or a dict of group name -> agent names.
        render_size: pixels per side of :meth:`render`.
        discrete_actions: one categorical action per agent of ``3^A`` choices (int64, shape
            ``[B, M]`` in the one group), VMAS's ``continuous_actions=False``
            (:mod:`rdpe_envs.discrete_actions`); default: continuous actions in ``[-1, 1]``.
        **task_kwargs: the task's arguments.
    """

    def __init__(self, task: str | AgentTask = "Flocking", num_envs: int = 1, *, device: str | torch.device = "cpu",
                 seed: int | None = None, world_offset: int = 0,
                 group_map: MarlGroupMapType | dict[str, list[str]] | None = None, render_size: int = 256,
                 discrete_actions: bool = False, **task_kwargs: Any) -> None:
        task = make_agent_task(task, task_kwargs)
        device = resolve_device(device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.task = task
        self.render_size = render_size
        self.discrete_actions = bool(discrete_actions)
        self.core = EnvCore(task, num_envs, device, seed, world_offset=world_offset)
        self._seed = None
        b = num_envs
        names = task.agent_names()
        self.group_map = _group_map(task, names, group_map)
        self._lead_agents = group_map != MarlGroupMapType.ONE_GROUP_PER_AGENT
        self._groups = {g: [names.index(a) for a in agents] for g, agents in self.group_map.items()}
        sizes, bounds = agent_obs_sizes(task), agent_bounds(task)
        self._obs_sizes = {}
        obs, act, rew, flags = {}, {}, {}, {}
        for group, members in self._groups.items():
            lead = (b, len(members)) if self._lead_agents else (b,)
            o = self._obs_sizes[group] = sizes[members[0]]
            low = torch.tensor([bounds[i][0] for i in members], device=device).amin(0)
            high = torch.tensor([bounds[i][1] for i in members], device=device).amax(0)
            obs[group] = Composite(observation=Bounded(low=low.expand(*lead, o), high=high.expand(*lead, o),
                                                       shape=(*lead, o), dtype=torch.float32, device=device),
                                   shape=lead, device=device)
            flags[group] = Composite(**{k: Categorical(2, shape=(*lead, 1), dtype=torch.bool, device=device)
                                        for k in ("done", "terminated", "truncated")}, shape=lead, device=device)
            if self.discrete_actions:
                action = Categorical(num_choices(task.action_size), shape=lead, dtype=torch.int64, device=device)
            else:
                action = Bounded(low=-1.0, high=1.0, shape=(*lead, task.action_size), dtype=torch.float32,
                                 device=device)
            act[group] = Composite(action=action, shape=lead, device=device)
            rew[group] = Composite(reward=Unbounded(shape=(*lead, 1), dtype=torch.float32, device=device),
                                   shape=lead, device=device)
        self.observation_spec = Composite(**obs, info=_info_spec(self.core, b, device), shape=(b,), device=device)
        self.action_spec = Composite(**act, shape=(b,), device=device)
        self.reward_spec = Composite(**rew, shape=(b,), device=device)
        flag = lambda: Categorical(2, shape=(b, 1), dtype=torch.bool, device=device)  # noqa: E731
        per_agent = flags if task.has_agent_done else {}
        self.done_spec = Composite(done=flag(), terminated=flag(), truncated=flag(), **per_agent, shape=(b,),
                                   device=device)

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

    def _split(self, values: torch.Tensor, key: str, obs: bool = False) -> dict:
        out = {}
        for group, members in self._groups.items():
            v = values[:, members] if self._lead_agents else values[:, members[0]]
            if obs:  # the agents' own observations (a shorter team's are padded in the core's)
                v = v[..., :self._obs_sizes[group]]
            lead = v.shape[:2] if self._lead_agents else v.shape[:1]
            out[group] = TensorDict({key: v}, batch_size=lead, device=self.device)
        return out

    def _info(self) -> TensorDict:
        return TensorDict({k: v.float() if v.dtype != torch.bool else v for k, v in self.core.info.items()},
                          batch_size=self.batch_size, device=self.device)

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None and tensordict is not None:  # only per-group resets: a world whose agents all ask
            asked = [tensordict.get((g, "_reset"), None) for g in self._groups]
            asked = [a.reshape(*self.batch_size, -1) for a in asked if a is not None]
            if asked:
                mask = torch.cat(asked, 1).all(1)
        if mask is not None:
            mask = mask.reshape(self.batch_size)
        if mask is not None and self.task.has_agent_done and not bool(mask.any()):
            obs = self.core.obs  # only agents finished (their group's "_reset"): the worlds go on
        else:
            seed, self._seed = self._seed, None
            obs = self.core.reset(mask, seed=seed)
        zeros = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        out = self._split(obs, "observation", obs=True)
        self._add_agent_flags(out, torch.zeros_like(zeros[:, 0]))
        return TensorDict({**out, "info": self._info(), "done": zeros,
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
        out = self._split(obs, "observation", obs=True)
        for group, td in self._split(reward[..., None], "reward").items():
            out[group].update(td)
        self._add_agent_flags(out, truncated)
        return TensorDict({**out, "info": self._info(), "done": (terminated | truncated)[:, None],
                           "terminated": terminated[:, None], "truncated": truncated[:, None]},
                          batch_size=self.batch_size, device=self.device)

    def _add_agent_flags(self, out: dict, truncated: torch.Tensor) -> None:
        """Per-group done flags of a task whose agents finish one by one (``truncated`` ``[B]``)."""
        done = agent_done(self.core)
        if done is None:
            return
        trunc = truncated[:, None] & ~done
        for group, td in self._split(done[..., None], "terminated").items():
            td.set("truncated", self._split(trunc[..., None], "truncated")[group]["truncated"])
            td.set("done", td["terminated"] | td["truncated"])
            out[group].update(td)

    def render(self, worlds=None):
        """``[B, H, W, 3]`` uint8 frames (numpy) of every world, or of the indices ``worlds``, task
        objects drawn; ``PixelRenderTransform`` and ``VideoRecorder`` store them per world."""
        return self.core.render(worlds, self.render_size).cpu().numpy()


def _group_map(task: AgentTask, names: list[str], group_map) -> dict[str, list[str]]:
    """The agent names per TorchRL group (see the module docstring); a group must hold one observation length."""
    if group_map is None:
        out = {g: [names[i] for i in members] for g, members in task.groups().items()}
    elif isinstance(group_map, MarlGroupMapType):
        out = group_map.get_group_map(names)
    elif isinstance(group_map, dict):
        out = {g: list(agents) for g, agents in group_map.items()}
        try:
            check_marl_grouping(out, names)
        except ValueError as err:
            raise ValueError(f"group_map: expected every agent of {names} in exactly one group: {err}") from None
    else:
        raise ValueError(f"group_map: expected None, a MarlGroupMapType or a dict of agent names, got {group_map!r}")
    sizes = agent_obs_sizes(task)
    for group, agents in out.items():
        lengths = {a: sizes[names.index(a)] for a in agents}
        if len(set(lengths.values())) > 1:
            raise ValueError(f"group_map: group {group!r} stacks agents whose observations differ in length "
                             f"({lengths}); pass group_map=None (the task's teams) or ONE_GROUP_PER_AGENT")
    return out
