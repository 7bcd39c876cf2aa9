"""VMAS's ``sampling`` (vmas/scenarios/sampling.py, default arguments)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from rdpe_torch.constants import constant

from .lidar import cast_rays
from .physics import BodyState, WorldConfig, agent
from .task import VmasTask

_NEIGHBORS = ((1, 0), (-1, 0), (0, 1), (0, -1), (-1, -1), (1, -1), (-1, 1), (1, 1))
"""VMAS's order of the eight cells around an agent that it observes (in grid spacings)."""


@dataclass
class VmasSampling(VmasTask):
    """## Description
    VMAS's ``sampling``: ``n_agents`` agents (radius 0.025) sample an unknown density, the sum of
    ``n_gaussians`` isotropic Gaussians (variance ``cov`` 0.05) at uniform random centers in
    `[-1, 1]^2`, on a grid of 0.05 cells; a cell pays once. Walls at `+-0.975`.

    ## Action Space
    Per agent `Box(-1, 1, (2,))`: the force (N).

    ## Observation Space
    Per agent (24): position (2), velocity (2), a 12-ray LIDAR against the other agents (12,
    range 0.2, rays from 0.05 rad), and the density (divided by its maximum over the grid) in the
    eight neighboring cells, 0 where already sampled or outside `[-1, 1]^2` (8).

    ## Rewards
    Shared (`shared_rew=True`): the sum over agents, in order, of the density of the cell each
    stands on (over its maximum) unless sampled before, the cell then marked sampled (a second
    agent in the same cell gets 0).

    ## Starting State
    Agents uniform in `[-1, 1]^2` at rest; nothing sampled.

    ## Episode End
    Never terminated; truncated after `max_episode_steps`.

    `info`: `sampled` (fraction of the cells).
    """

    vmas_scenario = "sampling"
    n_agents: int = 3
    shared_rew: bool = True
    lidar_range: float = 0.2
    agent_radius: float = 0.025
    grid_spacing: float = 0.05
    n_gaussians: int = 3
    cov: float = 0.05

    xdim = 1.0
    ydim = 1.0

    @property
    def cells(self) -> int:
        return int(2 * self.xdim / self.grid_spacing)

    def bodies(self):
        return [agent(f"agent_{i}", radius=self.agent_radius) for i in range(self.n_agents)]

    def world_config(self):
        return WorldConfig(x_semidim=self.xdim - self.agent_radius, y_semidim=self.ydim - self.agent_radius)

    def obs_size(self):
        return 4 + 12 + 8

    def _density(self, locs, pos):
        """Unnormalized density ``[B, ...]`` at ``pos`` ``[B, ..., 2]``: the Gaussians' pdfs summed,
        each ``exp(log_prob)`` as torch's ``MultivariateNormal`` computes it (Cholesky factor
        ``sqrt(cov)``, Mahalanobis term, half log-determinant)."""
        scale = torch.sqrt(constant(self.cov, locs.dtype, locs.device))
        half_log_det = scale.log() + scale.log()
        total = None
        for g in range(self.n_gaussians):
            loc = locs[:, g].reshape(locs.shape[0], *([1] * (pos.dim() - 2)), 2)
            y = (pos - loc) / scale
            value = (-0.5 * (2 * math.log(2 * math.pi) + y.pow(2).sum(-1)) - half_log_det).exp()
            total = value if total is None else total + value
        return total

    def _sample(self, ts, pos, sampled):
        """VMAS's ``sample`` at ``pos`` ``[B, ..., 2]``: the density over its maximum, 0 outside
        ``[-1, 1]^2`` or in a sampled cell; returns it ``[B, ...]`` and the cells' flat indices."""
        x, y = pos.unbind(-1)
        outside = (x < -self.xdim) | (x > self.xdim) | (y < -self.ydim) | (y > self.ydim)
        semi = self.xdim - self.agent_radius, self.ydim - self.agent_radius
        pos = torch.stack([x.clamp(-semi[0], semi[0]), y.clamp(-semi[1], semi[1])], -1)
        index = pos / self.grid_spacing
        ix, iy = (index[..., 0] + self.cells / 2).to(torch.long), (index[..., 1] + self.cells / 2).to(torch.long)
        flat = ix * self.cells + iy
        max_pdf = ts["max_pdf"].reshape(-1, *([1] * (pos.dim() - 2)))
        v = self._density(ts["locs"], pos) / max_pdf
        taken = torch.gather(sampled.flatten(1), 1, flat.flatten(1)).reshape(flat.shape)
        return torch.where(taken | outside, 0.0, v), flat

    def spawn(self, uniform, num_worlds, device):
        u = uniform("start", (self.n_agents + self.n_gaussians, 2)) * 2 - 1
        agents, locs = u[:, :self.n_agents], u[:, self.n_agents:]
        points = torch.arange(-self.xdim, self.xdim, self.grid_spacing, device=device)
        grid = torch.stack(torch.meshgrid(points, points, indexing="ij"), -1).reshape(1, -1, 2)  # [1, G, 2]
        semi = self.xdim - self.agent_radius
        grid = grid.clamp(-semi, semi).expand(num_worlds, -1, 2)
        max_pdf = self._density(locs, grid).max(1).values
        zero = torch.zeros(num_worlds, self.n_agents, device=device)
        sampled = torch.zeros(num_worlds, self.cells, self.cells, dtype=torch.bool, device=device)
        return BodyState(agents, torch.zeros_like(agents), zero, zero.clone()), {
            "locs": locs, "max_pdf": max_pdf, "sampled": sampled}

    def score(self, physics, s, ts, fresh, draw):
        n = self.n_agents
        flags = ts["sampled"].flatten(1)  # [B, cells^2]
        own, cells = self._sample(ts, s.pos, ts["sampled"])  # [B, M]: the density where each stands
        paid = []
        for i in range(n):  # in order: an agent marks its cell before the next one samples
            taken = torch.gather(flags, 1, cells[:, i:i + 1])[:, 0]
            paid.append(torch.where(taken, 0.0, own[:, i]))
            flags = torch.where(fresh[:, None], flags, flags.scatter(1, cells[:, i:i + 1], True))
        own = torch.stack(paid, 1)
        reward = own.sum(1, keepdim=True).expand(-1, n) if self.shared_rew else own
        sampled = flags.reshape(ts["sampled"].shape)
        lidar = cast_rays(physics, s, range(n), range(n), 12, self.lidar_range, start=0.05)
        step = constant(_NEIGHBORS, s.pos.dtype, s.pos.device) * self.grid_spacing  # [8, 2]
        around, _ = self._sample(ts, s.pos[:, :, None] + step, sampled)  # [B, M, 8]
        obs = torch.cat([s.pos, s.vel, lidar, around], -1)
        done = torch.zeros(s.pos.shape[0], dtype=torch.bool, device=s.pos.device)
        return obs, reward, done, {**ts, "sampled": sampled}, {"sampled": sampled.flatten(1).float().mean(1)}
