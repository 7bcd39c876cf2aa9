"""VMAS's ``passage`` (vmas/scenarios/passage.py, default arguments)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rdpe_torch.constants import constant

from .physics import BOX, BodyState, WorldConfig, agent, landmark
from .task import VmasTask


@dataclass
class VmasPassage(VmasTask):
    """## Description
    VMAS's ``passage``: 5 agents (radius 0.03333, force scale 0.7) in a cross formation must cross
    a wall of 20 boxes (0.103 x 0.2) along `y = 0` through ``n_passages`` gaps (boxes taken out
    at random slots) to the same formation at their goals, inside walls at `+-1`.

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force before its 0.7 scale (N).

    ## Observation Space
    Per agent (6 + 2 * n_passages): position (2), velocity (2), its goal minus its position (2),
    and every gap's center minus its position (2 each).

    ## Rewards
    Per agent (`shared_reward=False`): 100 times the decrease of its distance to its goal this
    step, -10 for every other agent it overlaps and -10 for every wall box it overlaps. With
    `shared_reward`, the team's summed decrease, and (VMAS's bookkeeping) agent k's penalties
    plus those of the agents before it.

    ## Starting State
    The formation (a center and four agents 0.1 from it on the axes, in random order) centered
    uniformly in `[-0.8, 0.8] x [-0.8, -0.3]`; the goals' formation, in the same order, in
    `[-0.8, 0.8] x [0.3, 0.8]`; at rest.

    ## Episode End
    Terminated when every agent is within half its radius of its goal; truncated after
    `max_episode_steps`.

    `info`: `distance` (mean to goal).
    """

    vmas_scenario = "passage"
    n_agents: int = 5
    n_passages: int = 1
    shared_reward: bool = False

    agent_radius = 0.03333
    agent_spacing = 0.1
    passage_width = 0.2
    passage_length = 0.103
    shaping_factor = 100.0

    def __post_init__(self) -> None:
        if self.n_agents != 5:
            raise ValueError(f"n_agents: VMAS's passage has 5 agents, got {self.n_agents}")
        if not 1 <= self.n_passages <= 20:
            raise ValueError(f"n_passages: expected 1 to 20, got {self.n_passages}")
        super().__post_init__()

    @property
    def n_boxes(self) -> int:
        return int((2 * 1 + 2 * self.agent_radius) // self.passage_length)

    def bodies(self):
        return ([agent(f"agent_{i}", radius=self.agent_radius, u_multiplier=0.7) for i in range(5)]
                + [landmark(f"goal {i}", radius=self.agent_radius, collide=False) for i in range(5)]
                + [landmark(f"passage {i}", BOX, length=self.passage_length, width=self.passage_width,
                            collide=i >= self.n_passages) for i in range(self.n_boxes)])

    def world_config(self):
        return WorldConfig(x_semidim=1.0, y_semidim=1.0)

    def obs_size(self):
        return 6 + 2 * self.n_passages

    def spawn(self, uniform, num_worlds, device):
        edge = 3 * self.agent_radius + self.agent_spacing
        u = uniform("centers", (4,))
        lo, hi = -1 + edge, 1 - edge
        agent_center = torch.stack([lo + u[:, 0] * (hi - lo), lo + u[:, 1] * (-edge - self.passage_width / 2 - lo)], 1)
        goal_lo = edge + self.passage_width / 2
        goal_center = torch.stack([lo + u[:, 2] * (hi - lo), goal_lo + u[:, 3] * (hi - goal_lo)], 1)
        s = self.agent_spacing
        slots = constant([[s, 0.0], [0.0, s], [-s, 0.0], [0.0, -s], [0.0, 0.0]], torch.get_default_dtype(), device)
        order = uniform("order", (5,)).argsort(1)  # agent order[i] takes slot i, its goal too
        offset = torch.zeros(num_worlds, 5, 2, device=device).scatter(
            1, order[..., None].expand(-1, -1, 2), slots.expand(num_worlds, -1, -1))
        agents, goals = agent_center[:, None] + offset, goal_center[:, None] + offset
        slot = uniform("passages", (self.n_boxes,)).argsort(1)  # box slot[i] goes to place i
        x = -1 - self.agent_radius + self.passage_length / 2 + self.passage_length * torch.arange(
            self.n_boxes, device=device, dtype=torch.float32)
        places = torch.stack([x, torch.zeros_like(x)], -1)
        boxes = torch.zeros(num_worlds, self.n_boxes, 2, device=device).scatter(
            1, slot[..., None].expand(-1, -1, 2), places.expand(num_worlds, -1, -1))
        pos = torch.cat([agents, goals, boxes], 1)
        zero = torch.zeros(pos.shape[:2], device=device)
        return BodyState(pos, torch.zeros_like(pos), zero, zero.clone()), {}

    def score(self, physics, s, ts, fresh, draw):
        agents, goals = s.pos[:, :5], s.pos[:, 5:10]
        distance = (agents - goals).norm(dim=-1)
        shaping = distance * self.shaping_factor
        gain = ts.get("shaping", shaping) - shaping
        pair = (agents[:, :, None] - agents[:, None]).norm(dim=-1) - 2 * self.agent_radius < 0
        pair = pair & ~torch.eye(5, dtype=torch.bool, device=pair.device)
        walls = [10 + i for i in range(self.n_passages, self.n_boxes)]
        on_wall = physics.overlapping(s, [a for a in range(5) for _ in walls], walls * 5).unflatten(1, (5, len(walls)))
        penalty = -10.0 * (pair.to(s.pos.dtype).sum(2) + on_wall.to(s.pos.dtype).sum(2))
        if self.shared_reward:
            reward = gain.sum(1, keepdim=True) + penalty.cumsum(1)
        else:
            reward = gain + penalty
        gaps = s.pos[:, 10:10 + self.n_passages]  # [B, P, 2]
        obs = torch.cat([agents, s.vel[:, :5], goals - agents, (gaps[:, None] - agents[:, :, None]).flatten(2)], -1)
        done = (distance <= self.agent_radius / 2).all(1)
        return obs, reward, done, {**ts, "shaping": shaping}, {"distance": distance.mean(1)}
