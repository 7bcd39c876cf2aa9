"""VMAS's ``wheel`` (vmas/scenarios/wheel.py, default arguments)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .physics import LINE, BodyState, WorldConfig, agent, landmark
from .task import VmasTask


@dataclass
class VmasWheel(VmasTask):
    """## Description
    VMAS's ``wheel``: ``n_agents`` agents (radius 0.03, force scale 0.6) must spin a heavy bar
    (a line of length 2, mass 30, pinned at the origin: it rotates but does not move) at
    ``desired_velocity`` (0.05 rad/s) by pushing it.

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force before its 0.6 scale (N).

    ## Observation Space
    Per agent (13): position (2), velocity (2), the bar's center, first and second end minus the
    agent's position (6), the bar's angle mod pi (1), its |angular velocity| (1) and
    `| |w| - desired_velocity |` (1).

    ## Rewards
    Shared: `-| |w| - desired_velocity |`.

    ## Starting State
    Agents uniform in `[-1, 1]^2` at rest; the bar's angle uniform in `[-pi/2, pi/2]`, at rest.

    ## Episode End
    Never terminated; truncated after `max_episode_steps`.

    `info`: `angular_speed`.
    """

    vmas_scenario = "wheel"
    line_length: float = 2.0
    line_mass: float = 30.0
    desired_velocity: float = 0.05

    def bodies(self):
        return ([agent(f"agent_{i}", radius=0.03, u_multiplier=0.6) for i in range(self.n_agents)]
                + [landmark("line", LINE, length=self.line_length, rotatable=True, mass=self.line_mass),
                   landmark("center", radius=0.02, collide=False)])

    def world_config(self):
        return WorldConfig()

    def obs_size(self):
        return 13

    def spawn(self, uniform, num_worlds, device):
        agents = uniform("agents", (self.n_agents, 2)) * 2 - 1
        pos = torch.cat([agents, torch.zeros(num_worlds, 2, 2, device=device)], 1)
        rot = torch.zeros(pos.shape[:2], device=device)
        rot[:, self.n_agents] = (uniform("line", ()) * 2 - 1) * (torch.pi / 2)
        return BodyState(pos, torch.zeros_like(pos), rot, torch.zeros_like(rot)), {}

    def score(self, physics, s, ts, fresh, draw):
        n, line = self.n_agents, self.n_agents
        rot, w = s.rot[:, line:line + 1], s.ang_vel[:, line:line + 1]  # [B, 1]
        miss = (w.abs() - self.desired_velocity).abs()
        reward = (-miss).expand(-1, n)
        end = torch.cat([(self.line_length / 2) * torch.cos(rot), (self.line_length / 2) * torch.sin(rot)], 1)
        agents = s.pos[:, :n]
        per = lambda v: v[:, None].expand(-1, n, -1)  # noqa: E731
        obs = torch.cat([agents, s.vel[:, :n], s.pos[:, line:line + 1] - agents, per(end) - agents, per(-end) - agents,
                         per(rot % torch.pi), per(w.abs()), per(miss)], -1)
        done = torch.zeros(s.pos.shape[0], dtype=torch.bool, device=s.pos.device)
        return obs, reward, done, ts, {"angular_speed": w[:, 0].abs()}
