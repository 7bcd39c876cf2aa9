"""VMAS's ``flocking`` (vmas/scenarios/flocking.py, default arguments)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rdpe_torch.constants import constant

from .lidar import cast_rays
from .physics import Body, BodyState, WorldConfig, agent, landmark
from .task import VmasTask, spawn_apart


@dataclass
class VmasFlocking(VmasTask):
    """## Description
    VMAS's ``flocking``: ``n_agents`` agents (radius 0.05) flock around a scripted target agent
    that drives itself with the force `(cos(t / 30), sin(t / 30))` (t: steps so far) among
    ``n_obstacles`` fixed obstacles (radius 0.1), which the agents sense with a 12-ray LIDAR
    (range 0.2). Physics: VMAS's (contact force 400, 5 substeps of 0.02 s, drag 0.25, unbounded).

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force (N).

    ## Observation Space
    Per agent (18): position (2), velocity (2), position minus the target's (2), and the LIDAR's
    distances to obstacles (12; 0.2 where none).

    ## Rewards
    Per agent: the decrease this step of `mean over the other agents and the target of
    (distance - 0.1)^2` (`dist_shaping_factor` 1), plus `collision_reward` (-0.1) for every other
    agent or the target whose surface is within 0.005 of its own.

    ## Starting State
    The target at (0, -1); agents and obstacles uniform in `[-1, 1]^2`, at least 0.15 apart and from
    the target; at rest.

    ## Episode End
    Never terminated; truncated after `max_episode_steps`.

    `info`: `spread` (mean shaping term), `collisions` (fraction of agents colliding).
    """

    vmas_scenario = "flocking"
    n_obstacles: int = 5
    min_dist_between_entities: float = 0.15
    n_lidar_rays: int = 12
    collision_reward: float = -0.1
    dist_shaping_factor: float = 1.0

    def bodies(self):
        target = Body("target", movable=True, rotatable=True, agent=True, scripted=True)
        return ([target] + [agent(f"agent_{i}") for i in range(self.n_agents)]
                + [landmark(f"obstacle_{i}", radius=0.1) for i in range(self.n_obstacles)])

    def world_config(self):
        return WorldConfig(collision_force=400.0, substeps=5)

    def obs_size(self):
        return 6 + self.n_lidar_rays

    def spawn(self, uniform, num_worlds, device):
        target = torch.zeros(num_worlds, 1, 2, device=device)
        target[:, :, 1] = -1.0
        placed = spawn_apart(uniform, "entities", self.n_obstacles + self.n_agents, self.min_dist_between_entities,
                             (-1, 1), (-1, 1), occupied=target)
        obstacles, agents = placed[:, :self.n_obstacles], placed[:, self.n_obstacles:]
        pos = torch.cat([target, agents, obstacles], 1)
        zero = torch.zeros(pos.shape[:2], device=device)
        return BodyState(pos, torch.zeros_like(pos), zero, zero.clone()), {
            "t": torch.zeros(num_worlds, device=device)}

    def script(self, s, ts):
        t = ts["t"] / 30
        force = torch.zeros_like(s.pos)
        force[:, 0] = torch.stack([torch.cos(t), torch.sin(t)], 1)
        return force, {**ts, "t": ts["t"] + 1}

    def _spread(self, team):
        """``[B, n+1]``: each body's mean of ``(distance - 0.1)^2`` over the others of the team."""
        k = team.shape[1]
        gap = (team[:, :, None] - team[:, None]).norm(dim=-1)  # [B, k, k]
        others = constant([[j for j in range(k) if j != i] for i in range(k)], torch.long, team.device)
        gap = torch.gather(gap, 2, others[None].expand(gap.shape[0], -1, -1))  # [B, k, k - 1]
        return (gap - 0.1).pow(2).mean(-1) * self.dist_shaping_factor

    def score(self, physics, s, ts, fresh, draw):
        n = self.n_agents
        team = s.pos[:, :n + 1]  # the target, then the agents
        gap = (team[:, :, None] - team[:, None]).norm(dim=-1) - 0.1  # radii 0.05 + 0.05
        hit = (gap <= 0.005) & ~torch.eye(n + 1, dtype=torch.bool, device=gap.device)
        collision = self.collision_reward * hit[:, 1:].to(s.pos.dtype).sum(2)
        spread = self._spread(team)[:, 1:]
        # VMAS keeps each agent's previous shaping term; at a reset it is the spawn's
        before = torch.where(fresh[:, None], spread, ts.get("spread", spread))
        reward = collision + (before - spread)
        lidar = cast_rays(physics, s, range(1, n + 1), range(n + 1, n + 1 + self.n_obstacles), self.n_lidar_rays, 0.2)
        agents = s.pos[:, 1:n + 1]
        obs = torch.cat([agents, s.vel[:, 1:n + 1], agents - s.pos[:, :1], lidar], -1)
        done = torch.zeros(s.pos.shape[0], dtype=torch.bool, device=s.pos.device)
        metrics = {"spread": spread.mean(1), "collisions": hit[:, 1:].any(2).float().mean(1)}
        return obs, reward, done, {**ts, "spread": spread}, metrics
