"""VMAS's ``give_way`` (vmas/scenarios/give_way.py, default arguments: sphere agents, one
passage, the velocity controller on, no delay, no observation noise)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rdpe_torch.constants import constant

from .physics import LINE, BodyState, WorldConfig, agent, landmark
from .task import VmasTask, body_state


@dataclass
class VmasGiveWay(VmasTask):
    """## Description
    VMAS's ``give_way``: two agents (radius 0.16) at the two ends of a corridor (length 5, width
    0.4) must swap places; there is room to pass only in a small alcove above the middle, so one
    must give way. Each action is a desired velocity, turned into a force by VMAS's PID velocity
    controller (gain 2, integral time 6, derivative time 0.002; forces clamped to 1.1 per
    component); linear friction 0.1, no drag, 5 substeps of 0.01 s, contact force 500, velocities
    clamped to 0.5 per component.

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the desired velocity in units of `v_range` (0.5 units/s); its
    norm is clamped to 0.5 and one below 0.08 counts as 0.

    ## Observation Space
    Per agent (4): position (2), velocity (2).

    ## Rewards
    Shared: the decrease this step of the sum of the two agents' distances to their goals
    (`pos_shaping_factor` 1), plus `final_reward` (0.01) while both are within 0.08 of their goals.

    ## Starting State
    Blue (agent 0) at `(-2, 0)`, green at `(2, 0)`, each moved by up to 0.02 per axis; goals at
    `(+-2.29, 0)`, across; at rest, the controllers reset.

    ## Episode End
    Never terminated (VMAS's `done_on_completion=False`); truncated after `max_episode_steps`.

    `info`: `distance` (mean to goal), `goal_reached`.
    """

    vmas_scenario = "give_way"
    n_agents: int = 2
    v_range: float = 0.5
    a_range: float = 1.0
    linear_friction: float = 0.1
    pos_shaping_factor: float = 1.0
    final_reward: float = 0.01
    min_input_norm: float = 0.08

    agent_radius = 0.16
    scenario_length = 5.0
    passage_length = 0.4
    passage_width = 0.48
    spawn_pos_noise = 0.02
    gains = (2.0, 6.0, 0.002)  # VMAS's controller: gain, integral time, derivative time

    def __post_init__(self) -> None:
        if self.n_agents != 2:
            raise ValueError(f"n_agents: VMAS's give_way has 2 agents, got {self.n_agents}")
        super().__post_init__()
        self.action_names = ("desired_velocity[0]", "desired_velocity[1]")

    def bodies(self):
        f_range = self.a_range + self.linear_friction
        agents = [agent(f"agent_{i}", radius=self.agent_radius, rotatable=False, linear_friction=self.linear_friction,
                        u_range=self.v_range, f_range=f_range, v_range=self.v_range) for i in range(2)]
        ceiling = self.scenario_length / 2 - self.passage_length / 2
        walls = ([landmark(f"goal_{i}", radius=self.agent_radius / 2, collide=False) for i in range(2)]
                 + [landmark(f"wall {i}", LINE, length=self.passage_length) for i in range(2)]
                 + [landmark(f"ceil 1 {i}", LINE, length=ceiling) for i in range(2)]
                 + [landmark(f"ceil 2 {i}", LINE, length=self.passage_length if i == 2 else self.passage_width)
                    for i in range(3)]
                 + [landmark("floor", LINE, length=self.scenario_length)])
        return agents + walls

    def world_config(self):
        return WorldConfig(dt=0.05, substeps=5, drag=0.0, collision_force=500.0, linear_friction=self.linear_friction)

    def obs_size(self):
        return 4

    def spawn(self, uniform, num_worlds, device):
        half, pl, pw = self.scenario_length / 2, self.passage_length, self.passage_width
        start = half - 0.5
        noise = (uniform("noise", (2, 2)) * 2 - 1) * self.spawn_pos_noise
        agents = constant([[-start, 0.0], [start, 0.0]], torch.get_default_dtype(), device) + noise
        goal = half - (self.agent_radius + 0.05)
        ceiling = (half - pl / 2) / 2 - half
        fixed = constant([[goal, 0.0], [-goal, 0.0], [-half, 0.0], [half, 0.0], [-ceiling, pl / 2], [ceiling, pl / 2],
                          [-pl / 2, pl / 2 + pw / 2], [pl / 2, pl / 2 + pw / 2], [0.0, pl / 2 + pw], [0.0, -pl / 2]],
                         torch.get_default_dtype(), device)
        pos = torch.cat([agents, fixed.expand(num_worlds, -1, -1)], 1)
        upright = constant([4, 5, 8, 9], torch.long, device)  # the end walls and the alcove's sides
        rot = torch.zeros(pos.shape[:2], device=device).index_fill_(1, upright, torch.pi / 2)
        zero = torch.zeros(num_worlds, 2, 2, device=device)
        return BodyState(pos, torch.zeros_like(pos), rot, torch.zeros_like(rot)), {"accum": zero, "prev": zero.clone()}

    def act(self, sim, ts, params):
        """VMAS's ``process_action``: the desired velocity through the PID velocity controller."""
        gain, integral, derivative = self.gains
        dt = self.world_config().dt
        u = params.to(sim.scene.dtype)
        norm = u.norm(dim=-1, keepdim=True)
        # (the unused branch divides by 1, not by a zero norm: no NaN gradient through torch.where)
        u = torch.where(norm > self.v_range, (u / torch.where(norm > self.v_range, norm, 1.0)) * self.v_range, u)
        u = torch.where(u.norm(dim=-1, keepdim=True) < self.min_input_norm, 0.0, u)
        idle = u.norm(dim=-1, keepdim=True) < 1e-3
        accum, prev = torch.where(idle, 0.0, ts["accum"]), torch.where(idle, 0.0, ts["prev"])
        err = u - body_state(sim).vel[:, :2]
        cutoff = 0.5 * (self.a_range + self.linear_friction) * integral / (dt * gain)
        accum = (accum + dt * err).clamp(-cutoff, cutoff)
        force = gain * (err + (1.0 / integral) * accum + derivative * (err - prev) / dt)
        force = force * 1.0  # the agents' mass
        full = torch.zeros(sim.num_worlds, self.num_particles, 2, dtype=force.dtype, device=force.device)
        sim.set_inputs(check=False, force=full.index_copy(1, self.physics(sim).agent_index, force))
        return {**ts, "accum": accum, "prev": err}

    def score(self, physics, s, ts, fresh, draw):
        agents, goals = s.pos[:, :2], s.pos[:, 2:4]
        distance = (agents - goals).norm(dim=-1)  # [B, 2]
        shaping = distance * self.pos_shaping_factor
        gain = ts.get("shaping", shaping) - shaping
        reached = (distance < self.agent_radius / 2).all(1)
        team = gain[:, 0] + gain[:, 1] + torch.where(reached, self.final_reward, 0.0)
        obs = torch.cat([agents, s.vel[:, :2]], -1)
        done = torch.zeros_like(reached)
        return obs, team[:, None].expand(-1, 2), done, {**ts, "shaping": shaping}, {
            "distance": distance.mean(1), "goal_reached": reached.float()}
