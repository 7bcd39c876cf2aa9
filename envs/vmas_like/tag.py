"""VMAS's ``simple_tag`` (vmas/scenarios/mpe/simple_tag.py): two teams with their own observations
and rewards, the heterogeneous-groups case of this package's multi-agent front ends."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch

from .physics import BodyState, WorldConfig, agent, landmark
from .task import VmasTask


@dataclass
class VmasTag(VmasTask):
    """## Description
    VMAS's ``simple_tag``: ``num_adversaries`` adversaries (radius 0.075, top speed 1.0, force
    scale 3) chase ``num_good_agents`` good agents (radius 0.05, top speed 1.3, force scale 4)
    among ``num_landmarks`` fixed obstacles (radius 0.2), in the box ``[-bound, bound]^2``.
    Physics: VMAS's (10 substeps of 0.01 s, drag 0.25, contact force 500).

    ## Groups
    ``"adversary"`` (agents ``adversary_0`` ...) and ``"agent"`` (``agent_0`` ...), the groups
    torchrl's ``VmasEnv`` makes of VMAS's names; adversaries come first on the agent axis.

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force before the force scale (N).

    ## Observation Space
    Both teams: own velocity (2, `observe_vel`), own position (2, `observe_pos`), every landmark
    relative to it (2 each), then the other agents in agent order (adversaries first) relative to
    it (2 each; its own team's only with `observe_same_team`), then the velocities (2 each) of the
    other good agents. Adversary 16, good agent 14 for the defaults (3 adversaries, 1 good agent,
    2 landmarks); the good agents' observations are padded with zeros on the agent axis.

    ## Rewards
    An adversary gets +10 for each good agent it touches (center distance below the sum of radii);
    shared by the adversaries (`adversaries_share_rew`, their sum). A good agent gets -10 for each
    adversary touching it (not shared unless `agents_share_rew`). Optional shaping:
    `shape_agent_rew` (+0.1 times the distance to each adversary), `shape_adversary_rew` (-0.1
    times the distance to the nearest good agent).

    ## Starting State
    Agents uniform in `[-bound, bound]^2`, landmarks in `[-(bound - 0.1), bound - 0.1]^2`, at rest.

    ## Episode End
    Never terminated; truncated after `max_episode_steps`.

    `info`: `tags` (the number of adversary-good agent contacts), `chase_distance` (mean distance
    from each good agent to its nearest adversary).
    """

    vmas_scenario = "simple_tag"
    n_agents: int = field(default=4, init=False, repr=False)  # num_adversaries + num_good_agents
    num_good_agents: int = 1
    num_adversaries: int = 3
    num_landmarks: int = 2
    shape_agent_rew: bool = False
    shape_adversary_rew: bool = False
    agents_share_rew: bool = False
    adversaries_share_rew: bool = True
    observe_same_team: bool = True
    observe_pos: bool = True
    observe_vel: bool = True
    bound: float = 1.0
    adversary_radius: float = 0.075

    def __post_init__(self) -> None:
        for name in ("num_good_agents", "num_adversaries", "num_landmarks"):
            value = getattr(self, name)
            low = 0 if name == "num_landmarks" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: expected an int >= {low}, got {value!r}")
        self.n_agents = self.num_adversaries + self.num_good_agents
        super().__post_init__()

    def bodies(self):
        adversaries = [agent(f"adversary_{i}", radius=self.adversary_radius, u_multiplier=3.0, max_speed=1.0)
                       for i in range(self.num_adversaries)]
        good = [agent(f"agent_{i}", radius=0.05, u_multiplier=4.0, max_speed=1.3) for i in range(self.num_good_agents)]
        marks = [landmark(f"landmark {i}", radius=0.2) for i in range(self.num_landmarks)]
        return adversaries + good + marks

    def world_config(self):
        return WorldConfig(substeps=10, collision_force=500.0, x_semidim=self.bound, y_semidim=self.bound)

    def groups(self):
        na = self.num_adversaries
        return {"adversary": list(range(na)), "agent": list(range(na, self.n_agents))}

    def group_obs_sizes(self):
        na, ng, own = self.num_adversaries, self.num_good_agents, 2 * (self.observe_vel + self.observe_pos)
        same = self.observe_same_team
        base = own + 2 * self.num_landmarks
        return {"adversary": base + 2 * (na - 1) * same + 4 * ng,
                "agent": base + 2 * na + 4 * (ng - 1) * same}

    def obs_size(self):
        return max(self.group_obs_sizes().values())

    def spawn(self, uniform, num_worlds, device):
        m, b = self.n_agents, self.bound
        agents = (uniform("agents", (m, 2)) * 2 - 1) * b
        marks = (uniform("landmarks", (self.num_landmarks, 2)) * 2 - 1) * (b - 0.1)
        pos = torch.cat([agents, marks], 1).to(torch.float32)
        zero = torch.zeros(num_worlds, pos.shape[1], device=device)
        return BodyState(pos, torch.zeros_like(pos), zero, zero.clone()), {}

    def score(self, physics, s, ts, fresh, draw):
        na, m = self.num_adversaries, self.n_agents
        pos, vel = s.pos[:, :m], s.vel[:, :m]
        adv, good = pos[:, :na], pos[:, na:]
        gap = (adv[:, :, None] - good[:, None]).norm(dim=-1)  # [B, Na, Ng]
        reach = physics.radius[:na, None] + physics.radius[None, na:m]
        caught = (gap < reach).to(pos.dtype)
        adv_rew = 10 * caught.sum(2)
        if self.shape_adversary_rew:
            adv_rew = adv_rew - 0.1 * gap.min(2).values
        good_rew = -10 * caught.sum(1)
        if self.shape_agent_rew:
            good_rew = good_rew + 0.1 * gap.sum(1)
        if self.adversaries_share_rew:
            adv_rew = adv_rew.sum(1, keepdim=True).expand(-1, na)
        if self.agents_share_rew:
            good_rew = good_rew.sum(1, keepdim=True).expand(-1, m - na)
        reward = torch.cat([adv_rew, good_rew], 1)
        obs = torch.zeros(s.pos.shape[0], m, self.obs_size(), dtype=pos.dtype, device=pos.device)
        for i in range(m):
            row = self._observe(i, pos, vel, s.pos[:, m:])
            obs[:, i, :row.shape[-1]] = row
        never = torch.zeros(s.pos.shape[0], dtype=torch.bool, device=pos.device)
        metrics = {"tags": caught.sum((1, 2)), "chase_distance": gap.min(1).values.mean(1)}
        return obs, reward, never, ts, metrics

    def _observe(self, i: int, pos, vel, marks):
        """Agent ``i``'s observation ``[B, O_g]`` (VMAS's ``observation``: the entries in its order)."""
        na = self.num_adversaries
        me_adv = i < na
        own = ([vel[:, i]] if self.observe_vel else []) + ([pos[:, i]] if self.observe_pos else [])
        parts = own + [marks[:, k] - pos[:, i] for k in range(marks.shape[1])]
        others, others_vel = [], []
        for j in range(pos.shape[1]):
            if j == i:
                continue
            other_adv = j < na
            if other_adv == me_adv and not self.observe_same_team:
                continue
            others.append(pos[:, j] - pos[:, i])
            if not other_adv:  # good agents' velocities are seen by both teams
                others_vel.append(vel[:, j])
        return torch.cat(parts + others + others_vel, -1)
