"""Teams and per-agent done of a multi-agent task, as the front ends read them.

An :class:`~rdpe_envs.agent_tasks.AgentTask` declares its teams with ``groups()`` (group name ->
agent indices; default one group ``"agents"``) and each team's observation bounds with
``group_observation_bounds(group)``. The :class:`~rdpe_envs.core.EnvCore` carries one observation
tensor ``[B, M, O]`` with ``O`` the longest team's length: agent i of team g fills its first
``O_g`` entries and the rest are zeros. The front ends cut each agent's own part out
(:func:`agent_obs_sizes`): ``AgentTorchRLEnv`` per TorchRL group, ``ParticleParallelEnv`` per
agent. Padding keeps every task one dense tensor through the core, its CUDA graph and its
functional step; a front end that can only show one observation shape (the single-agent
``Centralized`` view, so Gymnasium's and SB3's) refuses a task whose teams differ.

Per-agent done (``task.has_agent_done``): the task keeps ``"agent_done"`` ``[B, M]`` bool in its
task state (set on the step an agent finishes, then held until the world restarts); the world's
``terminated`` is every agent done.
"""

from __future__ import annotations

from torch import Tensor

from .agent_tasks import AgentTask


def agent_obs_sizes(task: AgentTask) -> list[int]:
    """Each agent's own observation length, in agent order."""
    sizes = [0] * task.num_agents
    for group, members in task.groups().items():
        n = len(task.group_observation_bounds(group)[0])
        for i in members:
            sizes[i] = n
    return sizes


def agent_bounds(task: AgentTask) -> list[tuple[list[float], list[float]]]:
    """Each agent's observation bounds (its team's), in agent order."""
    out: list = [None] * task.num_agents
    for group, members in task.groups().items():
        bounds = task.group_observation_bounds(group)
        for i in members:
            out[i] = bounds
    return out


def is_heterogeneous(task: AgentTask) -> bool:
    """The agents' observations differ in length or bounds (one ``[M, O]`` box cannot hold them)."""
    bounds = agent_bounds(task)
    return any(b != bounds[0] for b in bounds)


def agent_done(core) -> Tensor | None:
    """``[B, M]`` bool: the agents finished so far in each world (None for a task without per-agent done)."""
    if not getattr(core.task, "has_agent_done", False):
        return None
    return core.task_state["agent_done"]
