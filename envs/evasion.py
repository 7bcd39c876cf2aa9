"""Evasion: keep one fast particle away from a pack of slower chasers."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Input, Simulation
from rdpe_torch import rules as R
from rdpe_torch.constants import constant

from .core import Evaluation, Shape, Task, TaskState
from .neighborhoods import nearest

PREY, CHASER = 0, 1


@dataclass
class Evasion(Task):
    """## Description
    The agent steers a prey particle (type 0) in the box `[-1, 1]^2`; `num_particles - 1`
    chasers (type 1) accelerate toward it (Chase, within `chase_radius`) and otherwise wander.
    The prey is faster but the walls corner it: running in one direction gets it caught, so the
    escape must depend on where the chasers are.

    ## Action Space
    `Box(-1, 1, (2,), float32)`: the prey's acceleration, mapped onto [-4, 4] units/s^2 per axis
    (prey top speed 1.2 units/s, chasers 0.8 units/s).

    ## Observation Space
    `Box(low, high, (4 + 5k,), float32)` (24 for k = 4), bounded: the prey's position (2) and
    velocity (2), and for each of the k nearest chasers within `sense_radius` its relative
    position (2), relative velocity (2) and a mask flag.

    ## Rewards
    `+0.1` per step alive, `-catch_penalty` (10) when a chaser comes within `catch_radius`
    (0.05), which ends the episode. Surviving the whole episode is the success.

    ## Starting State
    The prey at the center, chasers uniform in the box outside a disk of radius 0.4 around it.

    ## Episode End
    Terminated when caught; truncated after `max_episode_steps` (200). `info["is_success"]`:
    not caught (so far).

    ## Arguments
    `num_particles` (5: the prey and 4 chasers), `max_episode_steps` (200), `k` (4),
    `sense_radius` (2.0), `catch_radius` (0.05), `chase_radius` (1.0), `catch_penalty` (10.0).

    `info`: `nearest_chaser` (distance), `caught`, `is_success`.
    """

    num_particles: int = 5
    max_episode_steps: int = 200
    k: int = 4
    sense_radius: float = 2.0
    catch_radius: float = 0.05
    chase_radius: float = 1.0
    catch_penalty: float = 10.0
    thrust: float = 4.0

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (-self.thrust,) * self.dim, (self.thrust,) * self.dim
        self.action_names = tuple(f"prey.acceleration[{a}]" for a in range(self.dim))

    def check(self) -> None:
        super().check()
        if self.num_particles < 1:
            raise ValueError(f"num_particles: Evasion needs at least 1 (the prey), got {self.num_particles}")

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        chasers = self.num_particles - 1
        rules = [
            R.Thrust(input=Input("thrust", per_particle=self.dim), name="thrust"),
            R.Chase(self_type=CHASER, target_type=PREY, radius=self.chase_radius, strength=3.0),
            R.Typed(rule=R.Wander(strength=1.0, frequency=1.0), self_type=CHASER),
            R.Typed(rule=R.Separate(radius=0.15, strength=2.0), self_type=CHASER, other_type=CHASER),
            R.Drag(k=1.0),
            R.Typed(rule=R.SpeedLimit(max=0.8), self_type=CHASER),
            R.Typed(rule=R.SpeedLimit(max=1.2), self_type=PREY),
            R.BounceWalls(),
        ]
        spawn = rt.Spawn(rt.Box(), types=[1, chasers])
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0, spawn=spawn,
                          dt=0.05, seed=seed, world_offset=world_offset, device=device, num_types=2,
                          neighbor_method=self.neighbor_method)

    def observation_bounds(self):
        d, k = self.dim, self.k
        r = min(self.sense_radius, 2.0 * d ** 0.5)
        low = [-1.0] * d + [-1.2] * d + ([-r] * d + [-2.0] * d + [0.0]) * k
        high = [1.0] * d + [1.2] * d + ([r] * d + [2.0] * d + [1.0]) * k
        return low, high

    def initial(self, sim: Simulation):
        state = sim.state
        pos = state.pos.clone()
        pos[:, 0] = 0.0
        # push chasers out of the 0.4 disk around the prey, along their direction from it
        r = pos[:, 1:].norm(dim=-1, keepdim=True)
        unit = pos[:, 1:] / r.clamp(min=1e-6)
        pos[:, 1:] = torch.where(r < 0.4, unit * (0.4 + r), pos[:, 1:]).clamp(-1, 1)
        vel = state.vel.clone()
        vel[:, 0] = 0.0
        return {"alive_steps": torch.zeros(sim.num_worlds, dtype=state.dtype, device=sim.device)}, \
            state.replace(pos=pos, vel=vel)

    def act(self, sim: Simulation, ts: TaskState, params: Tensor) -> TaskState:
        thrust = torch.zeros(sim.num_worlds, sim.num_particles, self.dim, dtype=params.dtype, device=sim.device)
        thrust[:, 0] = params
        sim.set_inputs(check=False, thrust=thrust)
        return ts

    def _near(self, sim: Simulation):
        state = sim.state
        return nearest(state.pos, self.k, self.sense_radius, observers=torch.zeros(1, dtype=torch.long, device=sim.device),
                       candidates=state.type == CHASER)

    def evaluate(self, sim: Simulation, ts: TaskState, params: Tensor) -> Evaluation:
        state = sim.state
        dtype = state.dtype
        near = self._near(sim)
        vel = state.vel[:, 0]
        rel_vel = near.gather(state.vel)[:, 0] - torch.where(near.mask[:, 0, :, None], vel[:, None], 0.0)
        closest = torch.where(near.mask[:, 0, 0], near.dist[:, 0, 0], torch.full_like(near.dist[:, 0, 0], 9.0))
        caught = closest < self.catch_radius
        reward = 0.1 - (0.1 + self.catch_penalty) * caught.to(dtype)
        per = torch.cat([near.disp[:, 0], rel_vel, near.mask[:, 0, :, None].to(dtype)], -1)
        obs = torch.cat([state.pos[:, 0], vel, per.reshape(sim.num_worlds, -1)], 1)
        low, high = (constant(tuple(v), dtype, sim.device) for v in self.observation_bounds())
        obs = torch.maximum(torch.minimum(obs, high), low).to(torch.float32)
        alive_steps = ts["alive_steps"] + (~caught).to(dtype)
        metrics = {"nearest_chaser": closest.clamp(max=9.0).float(), "caught": caught.float()}
        return Evaluation(obs, reward.float(), caught, ~caught, metrics, {"alive_steps": alive_steps})

    def shapes(self, sim: Simulation, ts: TaskState) -> list[Shape]:
        return [Shape(sim.state.pos[:, 0], 0.04, (255, 255, 255), filled=True),
                Shape(sim.state.pos[:, 0], self.catch_radius + 0.02, (255, 90, 90))]

    def scripted(self, sim: Simulation, ts: TaskState) -> Tensor:
        """Flee the chasers (inverse-square weighted), pulled back toward the center away from walls."""
        state = sim.state
        near = self._near(sim)
        w = near.mask[:, 0, :, None] / near.dist[:, 0, :, None].clamp(min=0.05) ** 2
        flee = -(near.disp[:, 0] * w).sum(1)
        flee = flee / flee.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        center = -state.pos[:, 0] * 1.5 * (state.pos[:, 0].abs().max(-1, keepdim=True).values > 0.6)
        return (flee + center).clamp(-1, 1).to(torch.float32)
