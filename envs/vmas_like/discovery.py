"""VMAS's ``discovery`` (vmas/scenarios/discovery.py, default arguments)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .lidar import cast_rays
from .physics import BodyState, WorldConfig, agent, landmark
from .task import Uniform, VmasTask, spawn_apart


@dataclass
class VmasDiscovery(VmasTask):
    """## Description
    VMAS's ``discovery``: ``n_agents`` agents (radius 0.05) must find ``n_targets`` fixed targets
    (radius 0.05) that they see only with a 15-ray LIDAR (range 0.35); a target is covered when
    ``agents_per_target`` (2) agents are within ``covering_range`` (0.25) of it, and then moves
    to a random free place (at least 0.2 from every agent and target). Walls at `+-1`; contact
    force 500, 2 substeps.

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force (N).

    ## Observation Space
    Per agent (19): position (2), velocity (2), the LIDAR's distances to targets (15; 0.35 where
    none).

    ## Rewards
    Per agent (`shared_reward=False`): the number of covered targets it is within range of
    (`covering_rew_coeff` 1), plus `agent_collision_penalty` (0) per agent closer than 0.005
    between surfaces and `time_penalty` (0) per step. With `shared_reward`: the sum over agents
    of those coverings, halved where non-zero (VMAS's definition).

    ## Starting State
    Targets, then agents, uniform in `[-1, 1]^2` at least 0.2 apart; at rest.

    ## Episode End
    Never terminated (targets respawn); truncated after `max_episode_steps`.

    `info`: `covered` (targets covered this step).

    A moved target's new place is in the task state (``"targets"``) at once (observations use it)
    and in the simulation's particles from the next step on.
    """

    vmas_scenario = "discovery"
    n_agents: int = 5
    n_targets: int = 7
    min_dist_between_entities: float = 0.2
    lidar_range: float = 0.35
    covering_range: float = 0.25
    n_lidar_rays_entities: int = 15
    agents_per_target: int = 2
    shared_reward: bool = False
    agent_collision_penalty: float = 0.0
    covering_rew_coeff: float = 1.0
    time_penalty: float = 0.0

    agent_radius = 0.05

    def bodies(self):
        return ([agent(f"agent_{i}", radius=self.agent_radius) for i in range(self.n_agents)]
                + [landmark(f"target_{i}", radius=self.agent_radius) for i in range(self.n_targets)])

    def world_config(self):
        return WorldConfig(x_semidim=1.0, y_semidim=1.0, collision_force=500.0, substeps=2)

    def obs_size(self):
        return 4 + self.n_lidar_rays_entities

    def spawn(self, uniform, num_worlds, device):
        placed = spawn_apart(uniform, "entities", self.n_targets + self.n_agents, self.min_dist_between_entities,
                             (-1, 1), (-1, 1))
        targets, agents = placed[:, :self.n_targets], placed[:, self.n_targets:]
        pos = torch.cat([agents, targets], 1)
        zero = torch.zeros(pos.shape[:2], device=device)
        return BodyState(pos, torch.zeros_like(pos), zero, zero.clone()), {"targets": targets}

    def act(self, sim, ts, params):
        """The targets moved at the last evaluation take their places before the step."""
        st = sim.state
        sim.state = st.replace(pos=torch.cat([st.pos[:, :self.n_agents], ts["targets"].to(st.dtype)], 1))
        return super().act(sim, ts, params)

    def respawn(self, agents: Tensor, targets: Tensor, covered: Tensor, draw: Uniform) -> Tensor:
        """New target positions ``[B, T, 2]``: each covered target, in order, moved to a uniform
        place at least ``min_dist_between_entities`` from the agents and the other targets (the first
        of 16 uniform candidates that fits: all 16 miss with a probability below 1e-7 at the defaults)."""
        # nothing to move: skipped on the CPU only (no host sync elsewhere; none while compiled)
        if covered.device.type == "cpu" and not torch.compiler.is_compiling() and not bool(covered.any()):
            return targets
        targets = targets.clone()
        for i in range(self.n_targets):
            others = torch.cat([agents, targets[:, :i], targets[:, i + 1:]], 1)
            new = spawn_apart(lambda name, shape, counter=-1, i=i: draw(f"{name}{i}", shape), "respawn", 1,
                              self.min_dist_between_entities, (-1, 1), (-1, 1), occupied=others, tries=16)[:, 0]
            targets[:, i] = torch.where(covered[:, i, None], new, targets[:, i])
        return targets

    def score(self, physics, s, ts, fresh, draw):
        n, t = self.n_agents, self.n_targets
        agents, targets = s.pos[:, :n], s.pos[:, n:]
        within = torch.cdist(agents, targets) < self.covering_range  # [B, M, T]
        covered = within.to(torch.int).sum(1) >= self.agents_per_target  # [B, T]
        own = (within & covered[:, None]).sum(-1).to(s.pos.dtype) * self.covering_rew_coeff  # [B, M]
        gap = (agents[:, :, None] - agents[:, None]).norm(dim=-1) - 2 * self.agent_radius
        hit = (gap < 0.005) & ~torch.eye(n, dtype=torch.bool, device=gap.device)
        collision = self.agent_collision_penalty * hit.to(s.pos.dtype).sum(2)
        if self.shared_reward:
            team = own.sum(1, keepdim=True)
            covering = torch.where(team != 0, team / 2, team).expand(-1, n)
        else:
            covering = own
        reward = collision + covering + self.time_penalty
        # VMAS moves the covered targets before it observes (not at a reset: VMAS computes no reward there)
        moved = self.respawn(agents, targets, covered & ~fresh[:, None], draw)
        s = BodyState(torch.cat([agents, moved], 1), s.vel, s.rot, s.ang_vel)
        lidar = cast_rays(physics, s, range(n), range(n, n + t), self.n_lidar_rays_entities, self.lidar_range)
        obs = torch.cat([agents, s.vel[:, :n], lidar], -1)
        done = torch.zeros(s.pos.shape[0], dtype=torch.bool, device=s.pos.device)
        return obs, reward, done, {**ts, "targets": moved}, {"covered": covered.float().sum(1)}
