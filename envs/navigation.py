"""Navigation: steer one particle to a goal through a crowd of wandering obstacles."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Input, Simulation
from rdpe_torch import rules as R
from rdpe_torch.constants import constant

from .core import Evaluation, Shape, Task, TaskState, world_uniform
from .neighborhoods import nearest

AGENT, OBSTACLE = 0, 1


@dataclass
class Navigation(Task):
    """## Description
    One agent particle (type 0, particle 0) must reach a goal through `num_particles - 1`
    obstacles (type 1) that wander, keep apart and bounce off the walls of `[-1, 1]^2`. The agent
    accelerates (a Thrust input); it senses its own velocity, the goal and the `k` nearest
    obstacles within `sense_radius`. Touching an obstacle costs reward every step.

    ## Action Space
    `Box(-1, 1, (2,), float32)`: the agent's acceleration, mapped onto [-3, 3] units/s^2 per
    axis (top speed 1 unit/s, drag 1/s).

    ## Observation Space
    `Box(low, high, (4 + 5k,), float32)` (34 for k = 6), bounded: the agent's velocity (2), the
    goal relative to the agent (2), and for each of the k nearest obstacles (nearest first) its
    relative position (2), relative velocity (2) and a mask flag (1: a real neighbor, 0: padding).

    ## Rewards
    Per step `5 * (d_before - d_after)` (progress toward the goal) `- contact_penalty` while the
    agent is within `contact_radius` of an obstacle, and `goal_bonus` (10) on arrival (within
    `goal_radius`), which ends the episode.

    ## Starting State
    Everything uniform in the box; the goal uniform in `[-0.8, 0.8]^2`, at least 0.8 from the agent
    (the agent is moved there if needed).

    ## Episode End
    Terminated on arrival (success); truncated after `max_episode_steps` (150).

    ## Arguments
    `num_particles` (33: the agent and 32 obstacles), `max_episode_steps` (150), `k` (6),
    `sense_radius` (0.5), `contact_radius` (0.08), `contact_penalty` (0.5), `goal_radius` (0.1),
    `goal_bonus` (10.0), `sim_steps` (1).

    `info`: `distance`, `contacts` (steps in contact this episode), `is_success`.
    """

    num_particles: int = 33
    max_episode_steps: int = 150
    k: int = 6
    sense_radius: float = 0.5
    contact_radius: float = 0.08
    contact_penalty: float = 0.5
    goal_radius: float = 0.1
    goal_bonus: float = 10.0
    thrust: float = 3.0

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (-self.thrust,) * self.dim, (self.thrust,) * self.dim
        self.action_names = tuple(f"agent.acceleration[{a}]" for a in range(self.dim))

    def check(self) -> None:
        super().check()
        if self.num_particles < 1:
            raise ValueError(f"num_particles: Navigation needs at least 1 (the agent), got {self.num_particles}")

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        obstacles = self.num_particles - 1
        rules = [
            R.Thrust(input=Input("thrust", per_particle=self.dim), name="thrust"),
            R.Typed(rule=R.Wander(strength=1.0, frequency=1.0), self_type=OBSTACLE),
            R.Typed(rule=R.Separate(radius=0.1, strength=1.0), self_type=OBSTACLE, other_type=OBSTACLE),
            R.Drag(k=1.0),
            R.SpeedLimit(max=1.0),
            R.BounceWalls(),
        ]
        spawn = rt.Spawn(rt.Box(), speed=(0.0, 0.2), types=[1, obstacles])
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0, spawn=spawn,
                          dt=0.05, seed=seed, world_offset=world_offset, device=device, num_types=2,
                          neighbor_method=self.neighbor_method)

    def observation_bounds(self):
        d, k = self.dim, self.k
        low = [-1.0] * d + [-2.0] * d + ([-self.sense_radius] * d + [-2.0] * d + [0.0]) * k
        high = [1.0] * d + [2.0] * d + ([self.sense_radius] * d + [2.0] * d + [1.0]) * k
        return low, high

    def initial(self, sim: Simulation):
        state = sim.state
        u = world_uniform(state, "Navigation.start", (2, self.dim)).to(state.dtype)
        goal = (u[:, 0] * 2 - 1) * 0.8
        agent = state.pos[:, 0]
        far = (agent - goal).norm(dim=-1, keepdim=True) >= 0.8
        # too close: put the agent on the far side of the box from the goal
        moved = torch.where(far, agent, (-goal.sign() * (0.5 + 0.4 * u[:, 1])).clamp(-0.95, 0.95))
        pos = state.pos.clone()
        pos[:, 0] = moved
        zero = torch.zeros(sim.num_worlds, dtype=state.dtype, device=sim.device)
        return {"goal": goal, "distance": zero, "contacts": zero.clone()}, state.replace(pos=pos)

    def act(self, sim: Simulation, ts: TaskState, params: Tensor) -> TaskState:
        thrust = torch.zeros(sim.num_worlds, sim.num_particles, self.dim, dtype=params.dtype, device=sim.device)
        thrust[:, 0] = params
        sim.set_inputs(check=False, thrust=thrust)
        return ts

    def evaluate(self, sim: Simulation, ts: TaskState, params: Tensor) -> Evaluation:
        state = sim.state
        agent, vel = state.pos[:, :1], state.vel[:, :1]
        near = nearest(state.pos, self.k, self.sense_radius, observers=torch.zeros(1, dtype=torch.long, device=sim.device),
                       candidates=state.type == OBSTACLE)
        rel_vel = near.gather(state.vel) - torch.where(near.mask[..., None], vel[:, :, None], 0.0)
        closest = torch.where(near.mask[:, 0, 0], near.dist[:, 0, 0], torch.full_like(near.dist[:, 0, 0], 9.0))
        touching = closest < self.contact_radius
        goal = ts["goal"]
        distance = (agent[:, 0] - goal).norm(dim=-1)
        arrived = distance < self.goal_radius
        dtype = state.dtype
        reward = (5.0 * (ts["distance"] - distance) - self.contact_penalty * touching.to(dtype)
                  + self.goal_bonus * arrived.to(dtype))
        per = torch.cat([near.disp[:, 0], rel_vel[:, 0], near.mask[:, 0, :, None].to(dtype)], -1)  # [B, k, 2D+1]
        obs = torch.cat([vel[:, 0], goal - agent[:, 0], per.reshape(sim.num_worlds, -1)], 1)
        low, high = (constant(tuple(v), dtype, sim.device) for v in self.observation_bounds())
        obs = torch.maximum(torch.minimum(obs, high), low).to(torch.float32)
        contacts = ts["contacts"] + touching.to(dtype)
        metrics = {"distance": distance.float(), "contacts": contacts.float()}
        return Evaluation(obs, reward.float(), arrived, arrived, metrics, {**ts, "distance": distance, "contacts": contacts})

    def shapes(self, sim: Simulation, ts: TaskState) -> list[Shape]:
        return [Shape(ts["goal"], self.goal_radius, (80, 220, 120)),
                Shape(sim.state.pos[:, 0], 0.035, (255, 255, 255), filled=True)]

    def scripted(self, sim: Simulation, ts: TaskState) -> Tensor:
        """Head for the goal at full thrust (velocity damped), pushed off obstacles closer than 0.2."""
        state = sim.state
        agent, vel = state.pos[:, 0], state.vel[:, 0]
        near = nearest(state.pos, self.k, 0.25, observers=torch.zeros(1, dtype=torch.long, device=sim.device),
                       candidates=state.type == OBSTACLE)
        away = -(near.disp[:, 0] / near.dist[:, 0, :, None].clamp(min=1e-3) ** 2 * near.mask[:, 0, :, None]).sum(1)
        to_goal = ts["goal"] - agent
        desired = to_goal / to_goal.norm(dim=-1, keepdim=True).clamp(min=1e-3) + 0.05 * away
        return (2.0 * desired - 0.5 * vel).clamp(-1, 1).to(torch.float32)
