"""VMAS's ``navigation`` (vmas/scenarios/navigation.py, default arguments)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .lidar import cast_rays
from .physics import BodyState, WorldConfig, agent, landmark
from .task import VmasTask, spawn_apart


@dataclass
class VmasNavigation(VmasTask):
    """## Description
    VMAS's ``navigation``: ``n_agents`` agents (spheres of radius 0.1, mass 1) must each reach
    their own goal in an unbounded plane, sensing one another with a 12-ray LIDAR (range 0.35).
    Physics: VMAS's (drag 0.25, 2 substeps of 0.05 s, contact force 100).

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force (N).

    ## Observation Space
    Per agent (18): position (2), velocity (2), position minus its goal's (2), and
    `0.35 - d` for each LIDAR ray (12; `d` the distance to the first other agent, 0.35 if none).

    ## Rewards
    Shared (`shared_rew=True`): the sum over agents of the decrease in distance to their goals
    this step (`pos_shaping_factor` 1), plus `final_reward` (0.01) when every agent is within 0.05
    of its goal; per agent, `agent_collision_penalty` (-1) for every other agent it overlaps
    (distance between surfaces <= 0.005 where the spheres touch).

    ## Starting State
    Agents uniform in `[-1, 1]^2` at least 0.25 apart, then goals likewise (apart from the agents
    and each other); at rest.

    ## Episode End
    Terminated when every agent is within 0.1 (its radius) of its goal; truncated after
    `max_episode_steps`.

    With `per_agent_done=True` (not VMAS's; off by default) an agent is done once within 0.1 of
    its goal: from the next step on it is held where it is (at rest; the others still bump into
    it), its actions are ignored and its reward is 0, while its observation goes on; the world
    terminates when every agent is done (or truncates). The front ends report the agents' own
    flags (TorchRL: `("agents", "terminated")` `[B, M, 1]`; PettingZoo: per-agent
    `terminations`, done agents leave `agents`).

    `info`: `distance` (mean to goal), `on_goal` (fraction within 0.05).
    """

    vmas_scenario = "navigation"
    agent_radius: float = 0.1
    lidar_range: float = 0.35
    n_lidar_rays: int = 12
    final_reward: float = 0.01
    agent_collision_penalty: float = -1.0
    pos_shaping_factor: float = 1.0
    shared_rew: bool = True
    per_agent_done: bool = False

    @property
    def has_agent_done(self) -> bool:
        return self.per_agent_done

    def bodies(self):
        return ([agent(f"agent_{i}", radius=self.agent_radius) for i in range(self.n_agents)]
                + [landmark(f"goal {i}", collide=False) for i in range(self.n_agents)])

    def world_config(self):
        return WorldConfig(substeps=2)

    def obs_size(self):
        return 6 + self.n_lidar_rays

    def spawn(self, uniform, num_worlds, device):
        n = self.n_agents
        gap = self.agent_radius * 2 + 0.05
        agents = spawn_apart(uniform, "agents", n, gap, (-1, 1), (-1, 1))
        goals = spawn_apart(uniform, "goals", n, gap, (-1, 1), (-1, 1), occupied=agents)
        pos = torch.cat([agents, goals], 1)
        zero = torch.zeros(num_worlds, 2 * n, device=device)
        s = BodyState(pos, torch.zeros_like(pos), zero, zero.clone())
        ts = {"shaping": (agents - goals).norm(dim=-1) * self.pos_shaping_factor}
        if self.per_agent_done:
            ts["agent_done"] = torch.zeros(num_worlds, n, dtype=torch.bool, device=device)
        return s, ts

    def score(self, physics, s, ts, fresh, draw):
        n = self.n_agents
        agents, goals = s.pos[:, :n], s.pos[:, n:2 * n]
        distance = (agents - goals).norm(dim=-1)  # [B, M]
        shaping = distance * self.pos_shaping_factor
        own = ts["shaping"] - shaping
        pos_rew = own.sum(1, keepdim=True).expand(-1, n) if self.shared_rew else own
        on_goal = distance < 0.05  # the goal's radius (VMAS's default landmark)
        final = torch.where(on_goal.all(1), self.final_reward, 0.0)[:, None]
        gap = (agents[:, :, None] - agents[:, None]).norm(dim=-1)  # [B, M, M]
        reach = 2 * self.agent_radius
        near = gap <= reach  # VMAS counts a pair's collision only where it can collide (its cull)
        if self.vmas_batch_cull:
            near = near.any(0, keepdim=True)
        hit = near & (gap - reach <= 0.005)
        hit = hit & ~torch.eye(n, dtype=torch.bool, device=hit.device)
        collision = self.agent_collision_penalty * hit.to(s.pos.dtype).sum(2)
        reward = pos_rew + final + collision
        lidar = cast_rays(physics, s, range(n), range(n), self.n_lidar_rays, self.lidar_range)
        obs = torch.cat([agents, s.vel[:, :n], agents - goals, self.lidar_range - lidar], -1)
        arrived = distance < self.agent_radius
        metrics = {"distance": distance.mean(1), "on_goal": on_goal.float().mean(1)}
        if not self.per_agent_done:
            return obs, reward, arrived.all(1), {**ts, "shaping": shaping}, metrics
        before = ts["agent_done"]  # held during this step: nothing more to earn or lose
        finished = before | arrived
        reward = torch.where(before, 0.0, reward)
        return obs, reward, finished.all(1), {**ts, "shaping": shaping, "agent_done": finished}, metrics
