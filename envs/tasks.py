"""The three steering tasks: flock steering, herding and epidemic containment."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Simulation
from rdpe_torch.constants import constant
from rdpe_torch import rules as R

from .core import Task
from .observations import centroid_and_spread, density_grid, polarization, type_fractions

GRID = 4  # cells per axis of the coarse density grid in observations


def _box(sim: Simulation) -> tuple[Tensor, Tensor]:
    lo = constant(sim.scene.lower, sim.scene.dtype, sim.device)
    hi = constant(sim.scene.upper, sim.scene.dtype, sim.device)
    return lo, hi


@dataclass
class FlockSteer(Task):
    """## Description
    A flock of `num_particles` boids in a box. The agent sets, every step and per world, the
    strengths of the three boid rules; the goal is an aligned flock that does not collide.

    ## Action Space
    `Box(-1, 1, (3,), float32)`: the strengths of Separate (radius 0.05), Cohere (radius 0.15)
    and Align (radius 0.1), mapped from [-1, 1] onto [0, 3].

    ## Observation Space
    `Box(low, high, (2D + 2 + 4^D,), float32)`, bounded: centroid (D), spread (D), polarization,
    the fraction of particles in contact, and the particle density on a 4^D grid over the box
    (with `observe_positions`, also every position and velocity).

    ## Rewards
    `polarization - collision_penalty * contact_fraction` per step; polarization is
    `|mean of unit velocities|` in [0, 1], a contact is a neighbor closer than 0.02.

    ## Starting State
    Positions uniform in the box `[-0.8, 0.8]^D`, speeds uniform in [0.2, 0.6] in random directions.

    ## Episode End
    No termination; truncation after `max_episode_steps` (200).

    ## Arguments
    `num_particles` (64), `dim` (2), `max_episode_steps` (200), `collision_penalty` (1.0),
    `sim_steps` (simulation steps per action, 1), `observe_positions` (False).
    """

    collision_penalty: float = 1.0
    bounds: float = 0.8
    max_speed: float = 1.0

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (0.0, 0.0, 0.0), (3.0, 3.0, 3.0)
        self.action_names = ("Separate.strength", "Cohere.strength", "Align.strength")

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        rules = [
            R.Separate(radius=0.05, strength=1.0, name="separate"),
            R.Cohere(radius=0.15, strength=1.0, name="cohere"),
            R.Align(radius=0.1, strength=1.0, name="align"),
            R.Collide(radius=0.02, restitution=0.8),
            R.Drag(k=0.5),
            R.SpeedLimit(min=0.2, max=self.max_speed),
            R.BounceWalls(),
        ]
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=self.bounds,
                          spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)), dt=0.05, seed=seed, world_offset=world_offset, device=device,
                          neighbor_method=self.neighbor_method)

    def bind(self, sim: Simulation, extra: dict) -> None:
        extra["strength"] = torch.ones(3, sim.num_worlds, dtype=sim.scene.dtype, device=sim.device)
        for k, rule in enumerate(("separate", "cohere", "align")):
            sim.set_params(rule, strength=extra["strength"][k])

    def apply_action(self, sim: Simulation, action: Tensor, extra: dict) -> None:
        extra["strength"].copy_(action.T)

    def summary_bounds(self):
        b, d = self.bounds, self.dim
        return [(-b, b, d), (0.0, b, d), (0.0, 1.0, 2), (0.0, 1.0, GRID ** d)]

    def _contact_fraction(self, sim: Simulation) -> Tensor:
        return (sim.neighbor_count(sim.state, 0.02) > 0).to(sim.scene.dtype).mean(1)

    def summary(self, sim: Simulation, extra: dict) -> Tensor:
        state = sim.state
        mean, spread = centroid_and_spread(state)
        extra["contact"] = self._contact_fraction(sim)
        lo, hi = _box(sim)
        return torch.cat([mean, spread, polarization(state)[:, None], extra["contact"][:, None],
                          density_grid(state, lo, hi, GRID)], 1)

    def reward(self, sim: Simulation, action: Tensor, extra: dict) -> Tensor:
        return polarization(sim.state) - self.collision_penalty * extra["contact"]


@dataclass
class Herding(Task):
    """## Description
    A shepherd (a point that repels particles within 0.4) herds a loosely flocking group into a
    goal disk. The agent moves the shepherd; the flock flees it, sticks together and drifts.

    ## Action Space
    `Box(-1, 1, (D,), float32)`: the shepherd's velocity as a fraction of its top speed (1.0
    units/s); the shepherd stays inside the box.

    ## Observation Space
    `Box(low, high, (5D + 1 + 4^D,), float32)`, bounded: shepherd position (D), goal (D), flock centroid
    (D), spread (D), centroid minus shepherd (D), the fraction inside the goal, and the density
    grid (with `observe_positions`, also every position and velocity).

    ## Rewards
    `fraction_in_goal - 0.5 * |centroid - goal|` per step.

    ## Starting State
    Particles in a disk of radius 0.25 around a random point in one half of the box; the goal
    (radius 0.3) in the opposite half; the shepherd at a random point.

    ## Episode End
    Terminated when 90% of the particles are in the goal; truncated after `max_episode_steps` (300).

    ## Arguments
    `num_particles` (64), `dim` (2), `max_episode_steps` (300), `goal_radius` (0.3),
    `sim_steps` (1), `observe_positions` (False).
    """

    max_episode_steps: int = 300
    goal_radius: float = 0.3
    shepherd_speed: float = 1.0

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (-1.0,) * self.dim, (1.0,) * self.dim
        self.action_names = tuple(f"shepherd.velocity[{a}]" for a in range(self.dim))

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        rules = [
            R.RepelFrom(point=(0.0,) * self.dim, strength=3.0, radius=0.4, name="shepherd"),
            R.Cohere(radius=0.3, strength=0.3),
            R.Separate(radius=0.05, strength=1.0),
            R.Wander(strength=0.3, frequency=1.0),
            R.Drag(k=2.0),
            R.SpeedLimit(max=self.max_speed),
            R.BounceWalls(),
        ]
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0,
                          spawn=rt.Spawn(rt.Sphere(radius=0.25)), dt=0.05, seed=seed, world_offset=world_offset, device=device,
                          neighbor_method=self.neighbor_method)

    def bind(self, sim: Simulation, extra: dict) -> None:
        for key in ("goal", "shepherd"):
            extra[key] = torch.zeros(sim.num_worlds, self.dim, dtype=sim.scene.dtype, device=sim.device)
        sim.set_params("shepherd", point=extra["shepherd"])

    def on_reset(self, sim: Simulation, mask: Tensor, extra: dict) -> None:
        d = self.dim
        # per-world placements from the world's own (new) seed, so resets are reproducible per world
        state = sim.state
        u = rt.random.uniform(state.seed, torch.full_like(state.seed, -1), rt.random.stream_id("herding"), (3, d))
        side = torch.where(u[:, 0, :1] < 0.5, -1.0, 1.0)  # which half the flock starts in
        flock_at = side * (0.3 + 0.3 * u[:, 1])
        goal = -side * (0.3 + 0.3 * u[:, 2])
        shepherd = (u[:, 0] * 2 - 1) * 0.9
        shift = (flock_at - torch.zeros_like(flock_at))[:, None, :]
        pos = torch.where(mask[:, None, None], (state.pos + shift).clamp(-1, 1), state.pos)
        sim.set_state(state.replace(pos=pos))
        for key, value in (("goal", goal), ("shepherd", shepherd)):
            extra[key].copy_(torch.where(mask[:, None], value.to(sim.scene.dtype), extra[key]))

    def apply_action(self, sim: Simulation, action: Tensor, extra: dict) -> None:
        step = action * self.shepherd_speed * sim.dt * self.sim_steps
        extra["shepherd"].copy_((extra["shepherd"] + step).clamp(-1, 1))

    max_speed: float = 0.8

    def summary_bounds(self):
        d = self.dim
        return [(-1.0, 1.0, 3 * d), (0.0, 1.0, d), (-2.0, 2.0, d), (0.0, 1.0, 1), (0.0, 1.0, GRID ** d)]

    def _in_goal(self, sim: Simulation, extra: dict) -> Tensor:
        inside = (sim.state.pos - extra["goal"][:, None]).norm(dim=-1) < self.goal_radius
        return inside.to(sim.scene.dtype).mean(1)

    def summary(self, sim: Simulation, extra: dict) -> Tensor:
        state = sim.state
        mean, spread = centroid_and_spread(state)
        lo, hi = _box(sim)
        extra["in_goal"] = self._in_goal(sim, extra)
        extra["centroid"] = mean
        return torch.cat([extra["shepherd"], extra["goal"], mean, spread, mean - extra["shepherd"],
                          extra["in_goal"][:, None], density_grid(state, lo, hi, GRID)], 1)

    def reward(self, sim: Simulation, action: Tensor, extra: dict) -> Tensor:
        return extra["in_goal"] - 0.5 * (extra["centroid"] - extra["goal"]).norm(dim=-1)

    def terminated(self, sim: Simulation, extra: dict) -> Tensor:
        return extra["in_goal"] >= 0.9


@dataclass
class EpidemicContainment(Task):
    """## Description
    The `infection` scene (SIR): susceptible particles (type 0) catch the infection on contact
    with infected ones (type 1), who recover (type 2) at 0.1/s. The agent sets social
    distancing (the strength of Separate) and a speed limit, both costly.

    ## Action Space
    `Box(-1, 1, (2,), float32)`: the Separate strength (radius 0.06), mapped onto [0, 3], and
    the top speed, mapped onto [0.05, 0.5].

    ## Observation Space
    `Box(low, high, (3 + 2D + 4^D,), float32)`, bounded: the S, I, R fractions, centroid and spread of
    the infected, and the density of infected particles on a 4^D grid.

    ## Rewards
    `-infected_fraction - action_cost * (separation / 3 + (0.5 - speed) / 0.45) / 2` per step.

    ## Starting State
    Uniform positions in `[-1, 1]^D`, speeds in [0.05, 0.2]; 5% of the particles infected.

    ## Episode End
    Terminated when nobody is infected; truncated after `max_episode_steps` (300).

    ## Arguments
    `num_particles` (128), `dim` (2), `max_episode_steps` (300), `action_cost` (0.2),
    `sim_steps` (2), `observe_positions` (False).
    """

    num_particles: int = 128
    max_episode_steps: int = 300
    sim_steps: int = 2
    action_cost: float = 0.2

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (0.0, 0.05), (3.0, 0.5)
        self.action_names = ("Separate.strength", "SpeedLimit.max")

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        infected = max(1, self.num_particles // 20)
        rules = [
            R.Convert(from_type=0, to_type=1, trigger_type=1, radius=0.05, rate=3.0),
            R.Convert(from_type=1, to_type=2, rate=0.1),
            R.Separate(radius=0.06, strength=0.0, name="distancing"),
            R.Wander(strength=1.0, frequency=2.0),
            R.Drag(k=0.5),
            R.SpeedLimit(max=0.5, name="speed"),
            R.BounceWalls(),
        ]
        spawn = rt.Spawn(rt.Box(), speed=(0.05, 0.2), types=[self.num_particles - infected, infected, 0])
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0,
                          spawn=spawn, dt=0.1, seed=seed, world_offset=world_offset, device=device,
                          neighbor_method=self.neighbor_method)

    def bind(self, sim: Simulation, extra: dict) -> None:
        extra["control"] = torch.tensor([[0.0], [0.5]], dtype=sim.scene.dtype, device=sim.device).repeat(1, sim.num_worlds)
        sim.set_params("distancing", strength=extra["control"][0])
        sim.set_params("speed", max=extra["control"][1])

    def apply_action(self, sim: Simulation, action: Tensor, extra: dict) -> None:
        extra["control"].copy_(action.T)

    max_speed: float = 0.5

    def summary_bounds(self):
        d = self.dim
        return [(0.0, 1.0, 3), (-1.0, 1.0, d), (0.0, 1.0, d), (0.0, 1.0, GRID ** d)]

    def summary(self, sim: Simulation, extra: dict) -> Tensor:
        state = sim.state
        fractions = type_fractions(state, 3)
        extra["infected"] = fractions[:, 1]
        infected = state.type == 1
        weight = infected[..., None].to(state.dtype)
        count = weight.sum(1).clamp(min=1)
        mean = (state.pos * weight).sum(1) / count
        spread = ((((state.pos - mean[:, None]) ** 2) * weight).sum(1) / count).sqrt()
        lo, hi = _box(sim)
        return torch.cat([fractions, mean, spread, density_grid(state, lo, hi, GRID, where=infected)], 1)

    def reward(self, sim: Simulation, action: Tensor, extra: dict) -> Tensor:
        cost = (action[:, 0] / 3.0 + (0.5 - action[:, 1]) / 0.45) / 2
        return -extra["infected"] - self.action_cost * cost

    def terminated(self, sim: Simulation, extra: dict) -> Tensor:
        return extra["infected"] <= 0


TASKS = {"FlockSteer": FlockSteer, "Herding": Herding, "EpidemicContainment": EpidemicContainment}
