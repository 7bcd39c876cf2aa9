"""VMAS's ``transport`` (vmas/scenarios/transport.py, default arguments)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .physics import BOX, BodyState, WorldConfig, agent, landmark
from .task import VmasTask, spawn_apart


@dataclass
class VmasTransport(VmasTask):
    """## Description
    VMAS's ``transport``: ``n_agents`` agents (radius 0.03, force scale 0.6) push ``n_packages``
    heavy square packages (0.15 x 0.15, mass 50) onto a goal disc (radius 0.15) inside walls at
    `+-1.21`.

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force before its 0.6 scale (N).

    ## Observation Space
    Per agent (4 + 7 * n_packages): position (2), velocity (2), and for every package its position
    minus the goal's (2), minus the agent's (2), its velocity (2) and its on-goal flag (1).

    ## Rewards
    Shared: for every package not on the goal, 100 times the decrease of its distance to the
    goal this step.

    ## Starting State
    Agents uniform in `[-1, 1]^2` at least 0.06 apart; the goal and packages uniform there, at least
    0.266 from one another and from the agents; at rest.

    ## Episode End
    Terminated when every package overlaps the goal; truncated after `max_episode_steps`.

    `info`: `distance` (mean package-to-goal), `on_goal` (fraction of packages).
    """

    vmas_scenario = "transport"
    n_packages: int = 1
    package_width: float = 0.15
    package_length: float = 0.15
    package_mass: float = 50.0

    agent_radius = 0.03
    shaping_factor = 100.0

    def bodies(self):
        return ([agent(f"agent_{i}", radius=self.agent_radius, u_multiplier=0.6) for i in range(self.n_agents)]
                + [landmark("goal", radius=0.15, collide=False)]
                + [landmark(f"package {i}", BOX, length=self.package_length, width=self.package_width, movable=True,
                            mass=self.package_mass) for i in range(self.n_packages)])

    def world_config(self):
        semi = 1 + 2 * self.agent_radius + max(self.package_length, self.package_width)
        return WorldConfig(x_semidim=semi, y_semidim=semi)

    def obs_size(self):
        return 4 + 7 * self.n_packages

    def spawn(self, uniform, num_worlds, device):
        agents = spawn_apart(uniform, "agents", self.n_agents, 2 * self.agent_radius, (-1, 1), (-1, 1))
        circ = ((self.package_length / 2) ** 2 + (self.package_width / 2) ** 2) ** 0.5
        rest = spawn_apart(uniform, "goal_packages", 1 + self.n_packages, circ + 0.15 + 0.01, (-1, 1), (-1, 1),
                           occupied=agents)
        pos = torch.cat([agents, rest], 1)
        zero = torch.zeros(pos.shape[:2], device=device)
        return BodyState(pos, torch.zeros_like(pos), zero, zero.clone()), {}

    def score(self, physics, s, ts, fresh, draw):
        n, g = self.n_agents, self.n_agents
        packages = list(range(n + 1, n + 1 + self.n_packages))
        goal = s.pos[:, g]
        on_goal = torch.stack([physics.overlapping(s, p, g) for p in packages], 1)  # [B, P]
        shaping = (s.pos[:, physics.index(packages)] - goal[:, None]).norm(dim=-1) * self.shaping_factor
        before = ts.get("shaping", shaping)
        team = torch.where(on_goal, 0.0, before - shaping).sum(1)
        reward = team[:, None].expand(-1, n)
        agents = s.pos[:, :n]
        parts = []
        for k, p in enumerate(packages):
            pp = s.pos[:, p:p + 1]
            parts += [(pp - goal[:, None]).expand(-1, n, -1), pp - agents, s.vel[:, p:p + 1].expand(-1, n, -1),
                      on_goal[:, k, None, None].expand(-1, n, 1).to(s.pos.dtype)]
        obs = torch.cat([agents, s.vel[:, :n], *parts], -1)
        done = on_goal.all(1)
        metrics = {"distance": shaping.mean(1) / self.shaping_factor, "on_goal": on_goal.float().mean(1)}
        return obs, reward, done, {**ts, "shaping": shaping}, metrics
