"""VMAS's ``balance`` (vmas/scenarios/balance.py, default arguments)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rdpe_torch.constants import constant

from .physics import BOX, LINE, BodyState, WorldConfig, agent, landmark
from .task import VmasTask


@dataclass
class VmasBalance(VmasTask):
    """## Description
    VMAS's ``balance``: ``n_agents`` agents (radius 0.03, force scale 0.7) carry a bar (a line of
    length 0.8, mass 5, free to move and turn) with a ball on it (radius 0.05, mass
    ``package_mass`` 5) under gravity (0, -0.05) and must bring the ball to a goal without the
    bar or the ball touching the floor (a box below `y = -1.03`; walls at `y = +-1`).

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force before its 0.7 scale (N).

    ## Observation Space
    Per agent (16): position (2), velocity (2), position minus the ball's (2) and the bar's (2),
    the ball's position minus the goal's (2), the ball's velocity (2), the bar's velocity (2),
    angular velocity (1) and angle mod pi (1).

    ## Rewards
    Shared: 100 times the decrease of the ball-to-goal distance this step, and `fall_reward`
    (-10) while the bar or the ball overlaps the floor.

    ## Starting State
    The bar flat at `y = -0.94`, its center uniform in `x in [-0.6, 0.6]`; the ball on it at a
    uniform offset in `[-0.35, 0.35]`; the agents evenly spaced under the bar; the goal uniform in
    `[-1, 1] x [0, 1]`; at rest.

    ## Episode End
    Terminated when the bar or the ball touches the floor, or the ball overlaps the goal;
    truncated after `max_episode_steps`.

    `info`: `distance` (ball to goal), `on_the_ground`.
    """

    vmas_scenario = "balance"
    n_agents: int = 3
    package_mass: float = 5.0
    random_package_pos_on_line: bool = True

    line_length = 0.8
    agent_radius = 0.03
    shaping_factor = 100.0
    fall_reward = -10.0

    def __post_init__(self) -> None:
        if self.n_agents < 2:
            raise ValueError(f"n_agents: balance needs at least 2 agents, got {self.n_agents}")
        super().__post_init__()

    def bodies(self):
        return ([agent(f"agent_{i}", radius=self.agent_radius, u_multiplier=0.7) for i in range(self.n_agents)]
                + [landmark("goal", collide=False),
                   landmark("package", movable=True, mass=self.package_mass),
                   landmark("line", LINE, length=self.line_length, movable=True, rotatable=True, mass=5.0),
                   landmark("floor", BOX, length=10.0, width=1.0)])

    def world_config(self):
        return WorldConfig(gravity=(0.0, -0.05), y_semidim=1.0)

    def obs_size(self):
        return 16

    def spawn(self, uniform, num_worlds, device):
        n, half = self.n_agents, self.line_length / 2
        u = uniform("start", (4,))
        goal = torch.stack([u[:, 0] * 2 - 1, u[:, 1]], 1)
        line = torch.stack([(u[:, 2] * 2 - 1) * (1 - half), torch.full_like(u[:, 2], -1 + 2 * self.agent_radius)], 1)
        span = half - 0.05 if self.random_package_pos_on_line else 0.0
        package = line + torch.stack([(u[:, 3] * 2 - 1) * span, torch.full_like(u[:, 3], 0.05)], 1)
        spacing = (self.line_length - self.agent_radius) / (n - 1)
        offsets = constant([[-(self.line_length - self.agent_radius) / 2 + i * spacing, -2 * self.agent_radius]
                            for i in range(n)], torch.get_default_dtype(), device)
        agents = line[:, None] + offsets
        floor = constant([0.0, -1.0 - 0.5 - self.agent_radius], torch.get_default_dtype(), device).expand(num_worlds, 2)
        pos = torch.cat([agents, torch.stack([goal, package, line, floor], 1)], 1)
        zero = torch.zeros(pos.shape[:2], device=device)
        return BodyState(pos, torch.zeros_like(pos), zero, zero.clone()), {}

    def score(self, physics, s, ts, fresh, draw):
        n = self.n_agents
        goal, package, line, floor = n, n + 1, n + 2, n + 3
        ground = physics.overlapping(s, line, floor) | physics.overlapping(s, package, floor)
        distance = (s.pos[:, package] - s.pos[:, goal]).norm(dim=-1)
        shaping = distance * self.shaping_factor
        before = ts.get("shaping", shaping)
        team = torch.where(ground, self.fall_reward, 0.0) + (before - shaping)
        reward = team[:, None].expand(-1, n)
        agents = s.pos[:, :n]
        per = lambda v: v[:, None].expand(-1, n, -1)  # noqa: E731
        obs = torch.cat([agents, s.vel[:, :n], agents - s.pos[:, package:package + 1], agents - s.pos[:, line:line + 1],
                         per(s.pos[:, package] - s.pos[:, goal]), per(s.vel[:, package]), per(s.vel[:, line]),
                         per(s.ang_vel[:, line:line + 1]), per(s.rot[:, line:line + 1] % torch.pi)], -1)
        done = ground | physics.overlapping(s, package, goal)
        metrics = {"distance": distance, "on_the_ground": ground.float()}
        return obs, reward, done, {**ts, "shaping": shaping}, metrics
