"""FlockSteer: steer a boid flock through a sequence of waypoints (rule strengths and a push)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Input, Simulation
from rdpe_torch import rules as R

from .core import Evaluation, Shape, Task, TaskState, world_uniform
from .observations import centroid_and_spread, mean_velocity, polarization

STRENGTHS = ("separate.strength", "cohere.strength", "align.strength")


@dataclass
class FlockSteer(Task):
    """## Description
    A flock of `num_particles` boids (Separate, Cohere, Align, soft collisions, drag, a speed
    limit, walls) in the box `[-1, 1]^2`. The agent sets, every step and per world, the strengths
    of the three boid rules and a push (an acceleration applied to every boid); it must bring the
    flock's centroid to a waypoint, and when it arrives a new waypoint appears. Waypoints are
    random, so the push must depend on where the flock and the waypoint are.

    ## Action Space
    `Box(-1, 1, (5,), float32)`: the strengths of Separate (radius 0.05), Cohere (0.15) and Align
    (0.1), each mapped from [-1, 1] onto [0, 3], and the push, mapped onto [-2, 2] per axis
    (units/s^2; the boids' top speed is 1 unit/s).

    ## Observation Space
    `Box(low, high, (10,), float32)`, bounded: the waypoint relative to the centroid (2), the
    centroid (2), the mean velocity (2), the spread (standard deviation of positions, 2), the
    polarization (|mean unit velocity| in [0, 1]) and the fraction of boids in contact (closer
    than 0.02).

    ## Rewards
    Per step: `5 * (d_before - d_after)` (progress of the centroid toward the waypoint, units),
    `+ 1` when the waypoint is reached (centroid within `waypoint_radius`), `- contact_penalty *
    contact_fraction`. A reached waypoint is replaced at once, so success keeps paying.

    ## Starting State
    Boids uniform in the box, speeds in [0.2, 0.6] in random directions; the first waypoint
    uniform in `[-0.7, 0.7]^2`.

    ## Episode End
    No termination; truncation after `max_episode_steps` (200). `info["is_success"]`: at least
    3 waypoints reached in the episode.

    ## Arguments
    `num_particles` (32), `max_episode_steps` (200), `waypoint_radius` (0.2), `contact_penalty`
    (1.0), `sim_steps` (1).

    `info`: `waypoints` (reached this episode), `distance` (centroid to waypoint),
    `polarization`, `contact_fraction`, `is_success`.
    """

    num_particles: int = 32
    waypoint_radius: float = 0.2
    contact_penalty: float = 1.0
    push: float = 2.0
    success_waypoints: int = 3

    def __post_init__(self) -> None:
        self.action_low = (0.0, 0.0, 0.0) + (-self.push,) * self.dim
        self.action_high = (3.0, 3.0, 3.0) + (self.push,) * self.dim
        self.action_names = STRENGTHS + tuple(f"push[{a}]" for a in range(self.dim))

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        rules = [
            R.Separate(radius=0.05, strength=Input(STRENGTHS[0], 1.0), name="separate"),
            R.Cohere(radius=0.15, strength=Input(STRENGTHS[1], 1.0), name="cohere"),
            R.Align(radius=0.1, strength=Input(STRENGTHS[2], 1.0), name="align"),
            R.Thrust(input=Input("push", per_particle=self.dim), name="push"),
            R.Collide(radius=0.02, restitution=0.8),
            R.Drag(k=0.5),
            R.SpeedLimit(min=0.2, max=1.0),
            R.BounceWalls(),
        ]
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0,
                          spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)), dt=0.05, seed=seed, world_offset=world_offset,
                          device=device, neighbor_method=self.neighbor_method)

    def observation_bounds(self):
        d = self.dim
        runs = [(-2.0, 2.0, d), (-1.0, 1.0, d), (-1.0, 1.0, d), (0.0, 1.0, d), (0.0, 1.0, 2)]
        return [lo for lo, _, n in runs for _ in range(n)], [hi for _, hi, n in runs for _ in range(n)]

    def _waypoint(self, sim: Simulation, k: Tensor | int) -> Tensor:
        return (world_uniform(sim.state, "FlockSteer.waypoint", (self.dim,), k) * 2 - 1) * 0.7

    def initial(self, sim: Simulation):
        b = sim.num_worlds
        ts = {"waypoint": self._waypoint(sim, 0).to(sim.scene.dtype),
              "reached": torch.zeros(b, dtype=torch.int64, device=sim.device),
              "distance": torch.zeros(b, dtype=sim.scene.dtype, device=sim.device)}
        return ts, None

    def act(self, sim: Simulation, ts: TaskState, params: Tensor) -> TaskState:
        sim.set_inputs(check=False, **{name: params[:, k] for k, name in enumerate(STRENGTHS)})
        push = params[:, 3:]
        sim.set_inputs(check=False, push=push[:, None, :].expand(sim.num_worlds, sim.num_particles, self.dim))
        return ts

    def evaluate(self, sim: Simulation, ts: TaskState, params: Tensor) -> Evaluation:
        state = sim.state
        centroid, spread = centroid_and_spread(state)
        pol = polarization(state)
        contact = (sim.neighbor_count(state, 0.02) > 0) & state.alive_mask()
        contact = contact.to(state.dtype).sum(1) / max(state.num_particles, 1)
        waypoint = ts["waypoint"]
        distance = (centroid - waypoint).norm(dim=-1)
        hit = distance < self.waypoint_radius
        reached = ts["reached"] + hit.to(torch.int64)
        waypoint = torch.where(hit[:, None], self._waypoint(sim, reached).to(waypoint.dtype), waypoint)
        after = (centroid - waypoint).norm(dim=-1)
        reward = 5.0 * (ts["distance"] - distance) + hit.to(state.dtype) - self.contact_penalty * contact
        obs = torch.cat([waypoint - centroid, centroid, mean_velocity(state), spread.clamp(max=1.0),
                         pol[:, None], contact[:, None]], 1).to(torch.float32)
        metrics = {"waypoints": reached.to(torch.float32), "distance": after.to(torch.float32),
                   "polarization": pol.to(torch.float32), "contact_fraction": contact.to(torch.float32)}
        new = {"waypoint": waypoint, "reached": reached, "distance": after}
        return Evaluation(obs, reward.to(torch.float32), torch.zeros_like(hit), reached >= self.success_waypoints,
                          metrics, new)

    def shapes(self, sim: Simulation, ts: TaskState) -> list[Shape]:
        centroid, _ = centroid_and_spread(sim.state)
        return [Shape(ts["waypoint"], self.waypoint_radius, (80, 220, 120)),
                Shape(centroid, 0.03, (255, 255, 255), filled=True)]

    def scripted(self, sim: Simulation, ts: TaskState) -> Tensor:
        """Separate 2, no cohesion, full alignment; push toward the waypoint, damped by the flock's velocity."""
        centroid, _ = centroid_and_spread(sim.state)
        push = 4.0 * (ts["waypoint"] - centroid) - 1.5 * mean_velocity(sim.state)
        strengths = torch.tensor([2.0, 0.0, 3.0], device=sim.device).expand(sim.num_worlds, 3) / 1.5 - 1
        return torch.cat([strengths, (push / self.push).clamp(-1, 1).to(torch.float32)], 1)
