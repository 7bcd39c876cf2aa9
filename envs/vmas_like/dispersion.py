"""VMAS's ``dispersion`` (vmas/scenarios/dispersion.py, default arguments)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .physics import BodyState, WorldConfig, agent, landmark
from .task import VmasTask


@dataclass
class VmasDispersion(VmasTask):
    """## Description
    VMAS's ``dispersion``: ``n_agents`` agents (radius 0.035, no collisions) start at the center
    of `[-1, 1]^2` (walls at the box's edges) and must eat ``n_food`` food landmarks (radius
    0.05); food stays eaten once an agent has touched it.

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force (N).

    ## Observation Space
    Per agent (4 + 3 * n_food): position (2), velocity (2), and for every food its position
    relative to the agent (2) and its eaten flag (1).

    ## Rewards
    Per agent (`share_reward=False`): for every uneaten food it touches (centers closer than the
    radii's sum), 1 / the number of agents touching it; with `share_reward`, every agent gets 1 per
    food first eaten this step. With `penalise_by_time`, a zero reward becomes -0.01.

    ## Starting State
    Agents at the origin at rest; food uniform in `[-1, 1]^2`, uneaten.

    ## Episode End
    Terminated when all food is eaten; truncated after `max_episode_steps`.

    `info`: `eaten` (fraction of the food).
    """

    vmas_scenario = "dispersion"
    n_food: int | None = None
    food_radius: float = 0.05
    share_reward: bool = False
    penalise_by_time: bool = False

    @property
    def foods(self) -> int:
        return self.n_agents if self.n_food is None else self.n_food

    def bodies(self):
        return ([agent(f"agent_{i}", radius=0.035, collide=False) for i in range(self.n_agents)]
                + [landmark(f"food_{i}", radius=self.food_radius, collide=False) for i in range(self.foods)])

    def world_config(self):
        return WorldConfig(x_semidim=1.0, y_semidim=1.0)

    def obs_size(self):
        return 4 + 3 * self.foods

    def spawn(self, uniform, num_worlds, device):
        food = uniform("food", (self.foods, 2)) * 2 - 1
        pos = torch.cat([torch.zeros(num_worlds, self.n_agents, 2, device=device), food], 1)
        zero = torch.zeros(pos.shape[:2], device=device)
        return BodyState(pos, torch.zeros_like(pos), zero, zero.clone()), {
            "eaten": torch.zeros(num_worlds, self.foods, dtype=torch.bool, device=device)}

    def score(self, physics, s, ts, fresh, draw):
        n = self.n_agents
        agents, food = s.pos[:, :n], s.pos[:, n:]
        rel = food[:, None] - agents[:, :, None]  # [B, M, L, 2]
        on = (agents[:, :, None] - food[:, None]).norm(dim=-1) < 0.035 + self.food_radius  # [B, M, L]
        count = on.sum(1)  # [B, L]
        eaten = ts["eaten"]
        fresh_food = on.any(1) & ~eaten
        if self.share_reward:
            reward = fresh_food.to(s.pos.dtype).sum(1, keepdim=True).expand(-1, n)
        else:
            share = torch.where(count > 0, 1.0 / count.clamp(min=1).to(s.pos.dtype), 0.0)
            reward = (torch.where(on & ~eaten[:, None], share[:, None], 0.0)).sum(2)
        if self.penalise_by_time:
            reward = torch.where(reward == 0, -0.01, reward)
        eaten = torch.where(fresh[:, None], eaten, eaten | on.any(1))
        flags = eaten[:, None, :, None].expand(-1, n, -1, -1).to(s.pos.dtype)
        obs = torch.cat([agents, s.vel[:, :n], torch.cat([rel, flags], -1).flatten(2)], -1)
        done = eaten.all(1)
        return obs, reward, done, {**ts, "eaten": eaten}, {"eaten": eaten.float().mean(1)}
