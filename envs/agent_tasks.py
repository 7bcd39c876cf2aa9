"""Multi-agent tasks: every particle is an agent with its own local observation, its own
acceleration (the :class:`rdpe_torch.rules.Thrust` input) and its own reward.

An :class:`AgentTask` is a :class:`~rdpe_envs.core.Task` whose observation is ``[B, M, O]``, whose
action is ``[B, M, A]`` (M = ``num_agents`` = the particles) and whose reward is ``[B, M]``;
episodes end for the whole team at once (``terminated`` ``[B]``). The counterparts in VMAS are
``flocking``, ``navigation`` and ``dispersion``.

A local observation holds the agent's own state, what the task gives it (a goal, a target) and
its ``k`` nearest neighbors within ``sense_radius`` (relative position, relative velocity, and a
mask flag; fixed shape, nearest first, padded with zeros and flag 0), from
:func:`rdpe_envs.neighborhoods.nearest`.

:class:`Centralized` turns an agent task into a single-agent task (one controller for the whole
team: concatenated observations and actions, the mean reward), so that Gymnasium, SB3 and the
single-agent TorchRL env run it too.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Input, Simulation
from rdpe_torch import rules as R
from rdpe_torch.constants import constant

from .core import Evaluation, Shape, Task, TaskState, world_uniform
from .neighborhoods import Neighborhood, nearest


@dataclass
class AgentTask(Task):
    """Base of the multi-agent tasks (see the module docstring). Every particle is an agent.

    Attributes:
        k: neighbor slots in each observation. sense_radius: how far agents see (scene units).
        thrust: the largest acceleration per axis (units/s^2); actions in [-1, 1] map onto it.
        contact_radius, contact_penalty: a collision (another agent closer than the radius) costs
            the penalty per step.
    """

    num_particles: int = 8
    k: int = 4
    sense_radius: float = 0.5
    thrust: float = 3.0
    contact_radius: float = 0.06
    contact_penalty: float = 0.5

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (-self.thrust,) * self.dim, (self.thrust,) * self.dim
        self.action_names = tuple(f"agent.acceleration[{a}]" for a in range(self.dim))

    def check(self) -> None:
        super().check()
        if self.num_particles < 1:
            raise ValueError(f"num_particles: a multi-agent task needs at least 1 agent, got {self.num_particles}")
        members = sorted(i for m in self.groups().values() for i in m)
        if members != list(range(self.num_agents)):
            raise ValueError(f"groups: expected every agent 0..{self.num_agents - 1} in exactly one group, got "
                             f"{self.groups()}")

    @property
    def num_agents(self) -> int:
        return self.num_particles

    @property
    def action_shape(self) -> tuple[int, ...]:
        return (self.num_agents, self.action_size)

    # ------------------------------------------------------------------ teams (see rdpe_envs.agent_groups)
    def groups(self) -> dict[str, list[int]]:
        """The teams: group name -> its agents' indices (into the agent axis M, in order). Default:
        one group ``"agents"`` of every agent. A task of several teams overrides this and
        :meth:`group_observation_bounds`; its observation ``[B, M, O]`` is then padded: agent i of
        group g fills the first ``O_g`` entries (its own observation), zeros the rest."""
        return {"agents": list(range(self.num_agents))}

    def agent_names(self) -> list[str]:
        """One name per agent, in agent order: ``agent_i`` for the one default group, else
        ``<group>_<j>`` (j: the index within its group), the names torchrl's ``VmasEnv`` groups by."""
        groups = self.groups()
        if list(groups) == ["agents"]:
            return [f"agent_{i}" for i in range(self.num_agents)]
        names = [""] * self.num_agents
        for group, members in groups.items():
            for j, i in enumerate(members):
                names[i] = f"{group}_{j}"
        return names

    def group_observation_bounds(self, group: str) -> tuple[list[float], list[float]]:
        """Bounds of the observation of ``group``'s agents (the first ``O_g`` entries of theirs)."""
        if group not in self.groups():
            raise KeyError(f"group: {type(self).__name__} has groups {list(self.groups())}, got {group!r}")
        return self.observation_bounds()

    @property
    def has_agent_done(self) -> bool:
        """Agents finish one by one (the task state's ``"agent_done"`` ``[B, M]`` bool): a finished
        agent gets reward 0 and its actions are ignored; the world terminates once all are done.
        Default False: the team's episode ends together."""
        return False

    # ------------------------------------------------------------------ shared pieces
    def agent_rules(self) -> list:
        """Thrust from the actions, drag, a speed limit, walls."""
        return [R.Thrust(input=Input("thrust", per_particle=self.dim), name="thrust"), R.Drag(k=1.0),
                R.SpeedLimit(max=1.0), R.BounceWalls()]

    def simulation(self, rules, num_worlds, device, seed, world_offset, spawn=None) -> Simulation:
        spawn = spawn or rt.Spawn(rt.Box(), speed=(0.0, 0.1))
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0, spawn=spawn,
                          dt=0.05, seed=seed, world_offset=world_offset, device=device,
                          neighbor_method=self.neighbor_method)

    def act(self, sim: Simulation, ts: TaskState, params: Tensor) -> TaskState:
        sim.set_inputs(check=False, thrust=params)
        return ts

    def neighbors(self, sim: Simulation) -> Neighborhood:
        return nearest(sim.state.pos, self.k, self.sense_radius)

    def neighbor_features(self, sim: Simulation, near: Neighborhood) -> Tensor:
        """``[B, M, k * (2D + 1)]``: relative positions, relative velocities and mask flags."""
        state = sim.state
        rel_vel = near.gather(state.vel) - torch.where(near.mask[..., None], state.vel[:, :, None], 0.0)
        per = torch.cat([near.disp, rel_vel, near.mask[..., None].to(state.dtype)], -1)
        return per.reshape(*per.shape[:2], -1)

    def neighbor_bounds(self) -> tuple[list[float], list[float]]:
        d, r = self.dim, self.sense_radius
        return ([-r] * d + [-2.0] * d + [0.0]) * self.k, ([r] * d + [2.0] * d + [1.0]) * self.k

    def contacts(self, near: Neighborhood) -> Tensor:
        """``[B, M]`` bool, another agent within ``contact_radius``."""
        return (near.mask[..., 0] & (near.dist[..., 0] < self.contact_radius))

    def clip_obs(self, obs: Tensor) -> Tensor:
        low, high = (constant(tuple(v), obs.dtype, obs.device) for v in self.observation_bounds())
        return torch.maximum(torch.minimum(obs, high), low).to(torch.float32)


@dataclass
class Flocking(AgentTask):
    """## Description
    `num_particles` agents must flock around a target that circles the box center (radius 0.5,
    random phase and direction per episode, 0.6 rad/s): stay near it, move with their neighbors
    and not collide. VMAS counterpart: `flocking`.

    ## Action Space
    Per agent `Box(-1, 1, (2,), float32)`: its acceleration, mapped onto [-3, 3] units/s^2 per axis
    (top speed 1 unit/s, drag 1/s).

    ## Observation Space
    Per agent `Box(low, high, (6 + 5k,), float32)` (26 for k = 4): its velocity (2), the target
    relative to it (2), the target's velocity (2), and its k nearest agents within 0.5 (relative
    position, relative velocity, mask flag).

    ## Rewards
    Per agent and step: `-|x_i - target|` `+ 0.5 * alignment_i` (cosine between its velocity and
    its neighbors' mean velocity, 0 without neighbors or at rest) `- contact_penalty` on a
    collision (another agent within 0.06).

    ## Starting State
    Agents uniform in the box, nearly at rest.

    ## Episode End
    No termination; truncation after `max_episode_steps` (100). `info["is_success"]`: every agent
    within 0.3 of the target.

    ## Arguments
    `num_particles` (8 agents), `max_episode_steps` (100), `k` (4), `sense_radius` (0.5),
    `contact_penalty` (0.5).

    `info`: `distance` (mean agent-to-target), `alignment`, `contacts` (fraction of agents), `is_success`.
    """

    max_episode_steps: int = 100
    orbit_radius: float = 0.5
    orbit_speed: float = 0.6

    def build(self, num_worlds, device, seed, world_offset=0):
        return self.simulation(self.agent_rules(), num_worlds, device, seed, world_offset)

    def observation_bounds(self):
        d = self.dim
        low, high = self.neighbor_bounds()
        return [-1.0] * d + [-2.0] * d + [-1.0] * d + low, [1.0] * d + [2.0] * d + [1.0] * d + high

    def initial(self, sim):
        u = world_uniform(sim.state, "Flocking.orbit", (2,)).to(sim.scene.dtype)
        return {"phase": u[:, 0] * 2 * torch.pi, "turn": torch.where(u[:, 1] < 0.5, -1.0, 1.0).to(sim.scene.dtype)}, None

    def target(self, sim, ts) -> tuple[Tensor, Tensor]:
        """``[B, D]`` target position and velocity now."""
        angle = ts["phase"] + ts["turn"] * self.orbit_speed * sim.state.time.to(sim.scene.dtype)
        pos = self.orbit_radius * torch.stack([angle.cos(), angle.sin()], -1)
        vel = self.orbit_radius * self.orbit_speed * ts["turn"][:, None] * torch.stack([-angle.sin(), angle.cos()], -1)
        return pos, vel

    def evaluate(self, sim, ts, params):
        state = sim.state
        near = self.neighbors(sim)
        target, target_vel = self.target(sim, ts)
        rel = target[:, None] - state.pos
        distance = rel.norm(dim=-1)
        mean_vel = (near.gather(state.vel) * near.mask[..., None]).sum(2)
        speed, nspeed = state.vel.norm(dim=-1), mean_vel.norm(dim=-1)
        ok = (speed > 1e-3) & (nspeed > 1e-3)
        align = torch.where(ok, (state.vel * mean_vel).sum(-1) / (speed * nspeed).clamp(min=1e-6), 0.0)
        touching = self.contacts(near)
        reward = -distance + 0.5 * align - self.contact_penalty * touching.to(state.dtype)
        b, m = distance.shape
        obs = torch.cat([state.vel, rel, target_vel[:, None].expand(b, m, self.dim), self.neighbor_features(sim, near)], -1)
        metrics = {"distance": distance.mean(1).float(), "alignment": align.mean(1).float(),
                   "contacts": touching.float().mean(1)}
        never = torch.zeros(b, dtype=torch.bool, device=sim.device)
        success = (distance < 0.3).all(1)
        return Evaluation(self.clip_obs(obs), reward.float(), never, success, metrics, ts)

    def shapes(self, sim, ts):
        return [Shape(self.target(sim, ts)[0], 0.3, (80, 220, 120)),
                Shape(self.target(sim, ts)[0], 0.03, (80, 220, 120), filled=True)]

    def scripted(self, sim, ts):
        target, target_vel = self.target(sim, ts)
        near = self.neighbors(sim)
        state = sim.state
        away = -(near.disp / near.dist[..., None].clamp(min=0.02) ** 2 * (near.mask & (near.dist < 0.15))[..., None]).sum(2)
        desired = 2.0 * (target[:, None] - state.pos) + target_vel[:, None] - state.vel + 0.02 * away
        return (desired / 1.0).clamp(-1, 1).float()


@dataclass
class MultiNavigation(AgentTask):
    """## Description
    Every agent has its own goal; agents must reach them without colliding. VMAS counterpart:
    `navigation`.

    ## Action Space
    Per agent `Box(-1, 1, (2,), float32)`: its acceleration, mapped onto [-3, 3] units/s^2 per axis.

    ## Observation Space
    Per agent `Box(low, high, (6 + 5k,), float32)` (21 for k = 3): its position (2), velocity (2),
    its goal relative to it (2), and its k nearest agents within 0.5 (relative position, relative
    velocity, mask flag).

    ## Rewards
    Per agent and step: `5 * (d_before - d_after)` (progress toward its own goal) `-
    contact_penalty` on a collision; when every agent is within `goal_radius` (0.1) of its goal,
    each gets `goal_bonus` (10) and the episode ends.

    ## Starting State
    Agents and goals uniform in `[-0.9, 0.9]^2`.

    ## Episode End
    Terminated when all agents are at their goals (success); truncated after
    `max_episode_steps` (100).

    ## Arguments
    `num_particles` (4 agents), `max_episode_steps` (100), `k` (3), `goal_radius` (0.1),
    `goal_bonus` (10.0), `contact_penalty` (0.5).

    `info`: `distance` (mean to own goal), `at_goal` (fraction of agents), `contacts`, `is_success`.
    """

    num_particles: int = 4
    max_episode_steps: int = 100
    k: int = 3
    goal_radius: float = 0.1
    goal_bonus: float = 10.0

    def build(self, num_worlds, device, seed, world_offset=0):
        return self.simulation(self.agent_rules(), num_worlds, device, seed, world_offset,
                               spawn=rt.Spawn(rt.Box(), speed=0.0))

    def observation_bounds(self):
        d = self.dim
        low, high = self.neighbor_bounds()
        return [-1.0] * d + [-1.0] * d + [-2.0] * d + low, [1.0] * d + [1.0] * d + [2.0] * d + high

    def initial(self, sim):
        goal = (world_uniform(sim.state, "MultiNavigation.goals", (self.num_agents, self.dim)) * 2 - 1) * 0.9
        zero = torch.zeros(sim.num_worlds, self.num_agents, dtype=sim.scene.dtype, device=sim.device)
        return {"goal": goal.to(sim.scene.dtype), "distance": zero}, None

    def evaluate(self, sim, ts, params):
        state = sim.state
        near = self.neighbors(sim)
        rel = ts["goal"] - state.pos
        distance = rel.norm(dim=-1)
        at_goal = distance < self.goal_radius
        done = at_goal.all(1)
        touching = self.contacts(near)
        dt = state.dtype
        reward = (5.0 * (ts["distance"] - distance) - self.contact_penalty * touching.to(dt)
                  + self.goal_bonus * done[:, None].to(dt))
        obs = torch.cat([state.pos, state.vel, rel, self.neighbor_features(sim, near)], -1)
        metrics = {"distance": distance.mean(1).float(), "at_goal": at_goal.float().mean(1),
                   "contacts": touching.float().mean(1)}
        return Evaluation(self.clip_obs(obs), reward.float(), done, done, metrics, {**ts, "distance": distance})

    def shapes(self, sim, ts):
        from rdpe_torch.render import TYPE_PALETTE  # noqa: PLC0415

        # each goal in its agent's colour (the render draws agent i in palette colour i mod 10)
        return [Shape(ts["goal"][:, a], self.goal_radius, tuple(int(c) for c in TYPE_PALETTE[a % len(TYPE_PALETTE)]))
                for a in range(self.num_agents)]

    def scripted(self, sim, ts):
        state = sim.state
        near = self.neighbors(sim)
        away = -(near.disp / near.dist[..., None].clamp(min=0.02) ** 2 * (near.mask & (near.dist < 0.15))[..., None]).sum(2)
        desired = 3.0 * (ts["goal"] - state.pos) - 1.0 * state.vel + 0.02 * away
        return desired.clamp(-1, 1).float()


@dataclass
class Dispersion(AgentTask):
    """## Description
    Agents must spread out to cover `num_particles` landmarks (one agent within `cover_radius`
    covers a landmark) without two of them going for the same one; the team shares the coverage
    reward. VMAS counterpart: `dispersion` (where agents start at the center; here they start
    spread, which a short training run can learn from).

    ## Action Space
    Per agent `Box(-1, 1, (2,), float32)`: its acceleration, mapped onto [-3, 3] units/s^2 per axis.

    ## Observation Space
    Per agent `Box(low, high, (7 + 3L + 5k,), float32)` (34 for 4 agents, L = 4 landmarks,
    k = 3): its position (2), velocity (2), the nearest landmark no other agent covers, relative
    to it (2, zeros if none) with a flag (1: there is one), every landmark relative to it, nearest
    first (2 each) with a flag (1: not covered by another agent), and its k nearest agents
    (relative position, relative velocity, mask flag).

    ## Rewards
    Per agent and step: the team's `5 * (phi_after - phi_before)` with `phi = covered_fraction -
    mean over landmarks of the distance to the nearest agent`, plus its own `5 * (psi_after -
    psi_before)` with `psi = -distance to the nearest landmark that no other agent covers` (0 when
    none is left), `- contact_penalty` for its own collision (another agent within 0.06), and `cover_bonus` (10) to every agent
    when all landmarks are covered, which ends the episode.

    ## Starting State
    Agents uniform in the box, at rest; landmarks uniform in `[-0.9, 0.9]^2`.

    ## Episode End
    Terminated when every landmark is covered (success); truncated after `max_episode_steps` (100).

    ## Arguments
    `num_particles` (4 agents and as many landmarks), `max_episode_steps` (100), `k` (3),
    `cover_radius` (0.1), `cover_bonus` (10.0), `contact_penalty` (0.5).

    `info`: `covered` (fraction of landmarks), `distance` (mean landmark-to-nearest-agent), `contacts`, `is_success`.
    """

    num_particles: int = 4
    max_episode_steps: int = 100
    k: int = 3
    cover_radius: float = 0.1
    cover_bonus: float = 10.0

    def build(self, num_worlds, device, seed, world_offset=0):
        return self.simulation(self.agent_rules(), num_worlds, device, seed, world_offset,
                               spawn=rt.Spawn(rt.Box(), speed=0.0))

    def observation_bounds(self):
        d, n = self.dim, self.num_agents
        low, high = self.neighbor_bounds()
        return ([-1.0] * d + [-1.0] * d + ([-2.0] * d + [0.0]) * (n + 1) + low,
                [1.0] * d + [1.0] * d + ([2.0] * d + [1.0]) * (n + 1) + high)

    def initial(self, sim):
        marks = (world_uniform(sim.state, "Dispersion.landmarks", (self.num_agents, self.dim)) * 2 - 1) * 0.9
        zero = torch.zeros(sim.num_worlds, dtype=sim.scene.dtype, device=sim.device)
        own = torch.zeros(sim.num_worlds, self.num_agents, dtype=sim.scene.dtype, device=sim.device)
        return {"landmarks": marks.to(sim.scene.dtype), "potential": zero, "own": own}, None

    def evaluate(self, sim, ts, params):
        state = sim.state
        near = self.neighbors(sim)
        marks = ts["landmarks"]  # [B, L, D]
        rel = marks[:, None] - state.pos[:, :, None]  # [B, M, L, D]
        dist = rel.norm(dim=-1)  # [B, M, L]
        covered_by = dist < self.cover_radius
        covered = covered_by.any(1)  # [B, L]
        fraction = covered.float().mean(1).to(state.dtype)
        nearest_agent = dist.min(1).values  # [B, L]
        potential = fraction - nearest_agent.mean(1)
        done = covered.all(1)
        touching = self.contacts(near)
        dt = state.dtype
        # landmarks nearest first, flagged 1 when no *other* agent covers them
        order = dist.argsort(-1)
        others = (covered_by.sum(1, keepdim=True) - covered_by.to(torch.int64)) > 0  # [B, M, L]
        free_dist, target = torch.where(others, torch.full_like(dist, float("inf")), dist).min(-1)
        has_target = torch.isfinite(free_dist)
        own = torch.where(has_target, -free_dist, 0.0)  # [B, M]
        target_rel = torch.gather(rel, 2, target[..., None, None].expand(*target.shape, 1, rel.shape[-1]))[:, :, 0]
        target_rel = torch.where(has_target[..., None], target_rel, 0.0)
        team = 5.0 * (potential - ts["potential"]) + self.cover_bonus * done.to(dt)
        reward = team[:, None] + 5.0 * (own - ts["own"]) - self.contact_penalty * touching.to(dt)
        rel_sorted = torch.gather(rel, 2, order[..., None].expand_as(rel))
        free = torch.gather((~others).to(dt), 2, order)
        b, m = dist.shape[:2]
        marks_obs = torch.cat([rel_sorted, free[..., None]], -1).reshape(b, m, -1)
        obs = torch.cat([state.pos, state.vel, target_rel, has_target[..., None].to(dt), marks_obs,
                         self.neighbor_features(sim, near)], -1)
        metrics = {"covered": fraction.float(), "distance": nearest_agent.mean(1).float(),
                   "contacts": touching.float().mean(1)}
        return Evaluation(self.clip_obs(obs), reward.float(), done, done, metrics,
                          {**ts, "potential": potential, "own": own})

    def shapes(self, sim, ts):
        return [Shape(ts["landmarks"][:, a], self.cover_radius, (80, 220, 120)) for a in range(self.num_agents)]

    def scripted(self, sim, ts):
        """Greedy assignment in agent order: each agent takes the nearest landmark no earlier agent took."""
        state = sim.state
        marks = ts["landmarks"]
        b, m = state.pos.shape[:2]
        taken = torch.zeros(b, marks.shape[1], dtype=torch.bool, device=sim.device)
        goals = []
        for a in range(m):
            d = (marks - state.pos[:, a:a + 1]).norm(dim=-1).masked_fill(taken, float("inf"))
            pick = d.argmin(1)
            taken = taken | torch.nn.functional.one_hot(pick, marks.shape[1]).bool()
            goals.append(marks[torch.arange(b, device=sim.device), pick])
        goal = torch.stack(goals, 1)
        return (3.0 * (goal - state.pos) - state.vel).clamp(-1, 1).float()


AGENT_TASKS = {"Flocking": Flocking, "MultiNavigation": MultiNavigation, "Dispersion": Dispersion}


class Centralized(Task):
    """An :class:`AgentTask` under one controller: observation ``[M * O]``, action ``[M * A]``,
    reward the mean of the agents' rewards (the same episodes and bounds)."""

    def __init__(self, agents: AgentTask) -> None:
        if not isinstance(agents, AgentTask):
            raise TypeError(f"agents: expected an AgentTask, got {type(agents).__name__}")
        teams = {g: len(agents.group_observation_bounds(g)[0]) for g in agents.groups()}
        if len(set(teams.values())) > 1:
            raise ValueError(f"agents: {type(agents).__name__}'s teams observe different lengths ({teams}); one "
                             "controller's observation cannot hold them: use AgentTorchRLEnv or ParticleParallelEnv")
        self.agents = agents
        self.num_particles, self.dim = agents.num_particles, agents.dim
        self.max_episode_steps, self.sim_steps = agents.max_episode_steps, agents.sim_steps
        self.neighbor_method, self.dims = agents.neighbor_method, agents.dims
        m = agents.num_agents
        self.action_low, self.action_high = agents.action_low * m, agents.action_high * m
        self.action_names = tuple(f"agent{i}.{n}" for i in range(m) for n in agents.action_names)

    def __repr__(self) -> str:
        return f"Centralized({self.agents!r})"

    def check(self) -> None:
        self.agents.check()

    def build(self, num_worlds, device, seed, world_offset=0):
        return self.agents.build(num_worlds, device, seed, world_offset)

    def observation_bounds(self):
        low, high = self.agents.observation_bounds()
        return low * self.agents.num_agents, high * self.agents.num_agents

    def _split(self, params: Tensor) -> Tensor:
        return params.reshape(params.shape[0], self.agents.num_agents, self.agents.action_size)

    def initial(self, sim):
        return self.agents.initial(sim)

    def act(self, sim, ts, params):
        return self.agents.act(sim, ts, self._split(params))

    def evaluate(self, sim, ts, params):
        ev = self.agents.evaluate(sim, ts, self._split(params))
        return ev._replace(obs=ev.obs.reshape(ev.obs.shape[0], -1), reward=ev.reward.mean(1))

    def shapes(self, sim, ts):
        return self.agents.shapes(sim, ts)

    def scripted(self, sim, ts):
        return self.agents.scripted(sim, ts).reshape(sim.num_worlds, -1)
