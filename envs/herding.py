"""Herding: move a shepherd that the flock flees, and drive the flock into a goal disk."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Input, Simulation
from rdpe_torch import rules as R

from .core import Evaluation, Shape, Task, TaskState, world_uniform
from .observations import centroid_and_spread, fraction_within
from .task_rules import PointForce, broadcast_point


@dataclass
class Herding(Task):
    """## Description
    A shepherd (a point that pushes particles away within `repel_radius`) herds a loosely
    flocking group (cohesion, separation, a random wander, drag, walls) into a goal disk. The
    agent moves the shepherd; the flock flees it. The shepherd must get behind the flock as seen
    from the goal, which a constant action cannot do for random starts.

    ## Action Space
    `Box(-1, 1, (2,), float32)`: the shepherd's velocity as a fraction of its top speed
    (`shepherd_speed`, 1.5 units/s); the shepherd stays inside the box `[-1, 1]^2`.

    ## Observation Space
    `Box(low, high, (13,), float32)`, bounded: the shepherd's position (2), the goal relative to
    the flock's centroid (2), the centroid relative to the shepherd (2), the driving point
    relative to the shepherd (2; the point `drive_offset` behind the centroid, on the far side
    from the goal), the centroid (2), the flock's spread (2) and the fraction of the flock
    inside the goal.

    ## Rewards
    Potential-based progress plus a success bonus: with `phi = in_goal_fraction - |centroid -
    goal| - 0.3 * |shepherd - driving point|`, each step pays `5 * (phi_after - phi_before) -
    0.01`, and reaching success (at least `success_fraction` of the flock inside the goal) pays
    `success_bonus` (10) and ends the episode. The return is the potential gained, minus the
    time taken, plus the bonus: finishing sooner is better, and no failed episode beats a success.

    ## Starting State
    The flock in a disk of radius 0.25 around a random point of one half of the box, the goal
    (radius `goal_radius`) in the other half, the shepherd uniform in `[-0.9, 0.9]^2`.

    ## Episode End
    Terminated on success; truncated after `max_episode_steps` (200).

    ## Arguments
    `num_particles` (32), `max_episode_steps` (200), `goal_radius` (0.35), `repel_radius`
    (0.5), `shepherd_speed` (1.5), `success_fraction` (0.9), `success_bonus` (10.0), `sim_steps` (1).

    `info`: `in_goal` (fraction), `distance` (centroid to goal), `is_success`.
    """

    num_particles: int = 32
    goal_radius: float = 0.35
    repel_radius: float = 0.5
    shepherd_speed: float = 1.5
    success_fraction: float = 0.9
    success_bonus: float = 10.0
    drive_offset: float = 0.3

    def __post_init__(self) -> None:
        self.action_low, self.action_high = (-1.0,) * self.dim, (1.0,) * self.dim
        self.action_names = tuple(f"shepherd.velocity[{a}]" for a in range(self.dim))

    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        rules = [
            PointForce(point=Input("shepherd", per_particle=self.dim), strength=3.0, radius=self.repel_radius,
                       name="shepherd"),
            R.Cohere(radius=0.3, strength=0.5),
            R.Separate(radius=0.05, strength=1.0),
            R.Wander(strength=0.2, frequency=1.0),
            R.Drag(k=2.0),
            R.SpeedLimit(max=0.8),
            R.BounceWalls(),
        ]
        return Simulation(self.num_particles, rules, num_worlds=num_worlds, dim=self.dim, bounds=1.0,
                          spawn=rt.Spawn(rt.Sphere(radius=0.25)), dt=0.05, seed=seed, world_offset=world_offset,
                          device=device, neighbor_method=self.neighbor_method)

    def observation_bounds(self):
        d = self.dim
        runs = [(-1.0, 1.0, d), (-2.0, 2.0, d), (-2.0, 2.0, d), (-3.0, 3.0, d), (-1.0, 1.0, d), (0.0, 1.0, d),
                (0.0, 1.0, 1)]
        return [lo for lo, _, n in runs for _ in range(n)], [hi for _, hi, n in runs for _ in range(n)]

    def initial(self, sim: Simulation):
        state = sim.state
        u = world_uniform(state, "Herding.start", (3, self.dim)).to(state.dtype)
        side = torch.where(u[:, 0, :1] < 0.5, -1.0, 1.0)  # which half the flock starts in
        flock_at = side * (0.3 + 0.3 * u[:, 1])
        goal = -side * (0.3 + 0.3 * u[:, 2])
        shepherd = (u[:, 0] * 2 - 1) * 0.9
        moved = state.replace(pos=(state.pos + flock_at[:, None, :]).clamp(-1, 1))
        zero = torch.zeros(sim.num_worlds, dtype=state.dtype, device=sim.device)
        return {"goal": goal, "shepherd": shepherd, "potential": zero}, moved

    def act(self, sim: Simulation, ts: TaskState, params: Tensor) -> TaskState:
        step = params * (self.shepherd_speed * sim.dt * self.sim_steps)
        shepherd = (ts["shepherd"] + step).clamp(-1, 1)
        sim.set_inputs(check=False, shepherd=broadcast_point(shepherd, sim.num_particles))
        return {**ts, "shepherd": shepherd}

    def evaluate(self, sim: Simulation, ts: TaskState, params: Tensor) -> Evaluation:
        state = sim.state
        centroid, spread = centroid_and_spread(state)
        goal, shepherd = ts["goal"], ts["shepherd"]
        in_goal = fraction_within(state, goal, self.goal_radius)
        distance = (centroid - goal).norm(dim=-1)
        drive = self.driving_point(centroid, goal)
        potential = in_goal - distance - 0.3 * (drive - shepherd).norm(dim=-1)
        success = in_goal >= self.success_fraction
        reward = 5.0 * (potential - ts["potential"]) - 0.01 + self.success_bonus * success.to(state.dtype)
        obs = torch.cat([shepherd, goal - centroid, centroid - shepherd, drive - shepherd, centroid,
                         spread.clamp(max=1.0), in_goal[:, None]], 1).to(torch.float32)
        metrics = {"in_goal": in_goal.to(torch.float32), "distance": distance.to(torch.float32)}
        return Evaluation(obs, reward.to(torch.float32), success, success, metrics, {**ts, "potential": potential})

    def driving_point(self, centroid: Tensor, goal: Tensor) -> Tensor:
        """``[B, D]``: ``drive_offset`` behind the centroid on the goal-to-centroid line."""
        away = centroid - goal
        return centroid + away / away.norm(dim=-1, keepdim=True).clamp(min=1e-6) * self.drive_offset

    def shapes(self, sim: Simulation, ts: TaskState) -> list[Shape]:
        return [Shape(ts["goal"], self.goal_radius, (80, 220, 120)),
                Shape(ts["shepherd"], self.repel_radius, (200, 80, 80)),
                Shape(ts["shepherd"], 0.04, (255, 90, 90), filled=True)]

    def scripted(self, sim: Simulation, ts: TaskState) -> Tensor:
        """Walk to a point behind the flock (as seen from the goal), going around the flock when on
        the goal side of it."""
        centroid, spread = centroid_and_spread(sim.state)
        goal, shepherd = ts["goal"], ts["shepherd"]
        away = centroid - goal
        away = away / away.norm(dim=-1, keepdim=True).clamp(min=1e-6)
        behind = centroid + away * (0.25 + spread.norm(dim=-1, keepdim=True))
        to_flock = centroid - shepherd
        # on the goal side of the flock: side-step around it instead of pushing it back
        in_front = (to_flock * away).sum(-1, keepdim=True) > 0
        side = torch.stack([-away[:, 1], away[:, 0]], -1) if self.dim == 2 else torch.zeros_like(away)
        target = torch.where(in_front & (to_flock.norm(dim=-1, keepdim=True) < 0.5),
                             shepherd + side * 0.5 + away * 0.3, behind)
        step = target - shepherd
        return (step / step.norm(dim=-1, keepdim=True).clamp(min=0.05)).clamp(-1, 1).to(torch.float32)
