"""Fixed-size observation summaries of B worlds of particles (torch, batched, no host sync)."""

from __future__ import annotations

import torch
from torch import Tensor

from rdpe_torch import ParticleState


def polarization(state: ParticleState) -> Tensor:
    """``[B]`` order parameter ``|mean_i v_i / |v_i||`` in [0, 1] over alive particles (1: all aligned)."""
    speed = state.vel.norm(dim=-1, keepdim=True)
    heading = torch.where(speed > 1e-8, state.vel / speed.clamp(min=1e-8), 0.0)
    alive = state.alive_mask()[..., None].to(state.dtype)
    count = alive.sum(1).clamp(min=1)
    return ((heading * alive).sum(1) / count).norm(dim=-1)


def centroid_and_spread(state: ParticleState) -> tuple[Tensor, Tensor]:
    """``[B, D]`` mean position and ``[B, D]`` standard deviation over alive particles."""
    alive = state.alive_mask()[..., None].to(state.dtype)
    count = alive.sum(1).clamp(min=1)
    mean = (state.pos * alive).sum(1) / count
    var = (((state.pos - mean[:, None]) ** 2) * alive).sum(1) / count
    return mean, var.clamp(min=0).sqrt()


def density_grid(state: ParticleState, lower: Tensor, upper: Tensor, cells: int, where: Tensor | None = None) -> Tensor:
    """``[B, cells^D]`` fraction of the (selected) particles in each cell of a coarse grid over the box."""
    b, n, d = state.pos.shape
    u = ((state.pos - lower) / (upper - lower) * cells).floor().long().clamp(0, cells - 1)
    index = torch.zeros(b, n, dtype=torch.long, device=state.device)
    for axis in range(d):
        index = index * cells + u[..., axis]
    weight = state.alive_mask().to(state.dtype)
    if where is not None:
        weight = weight * where.to(state.dtype)
    grid = torch.zeros(b, cells ** d, dtype=state.dtype, device=state.device)
    grid.scatter_add_(1, index, weight)  # CPU: deterministic; CUDA: integer-valued counts, exact in float32
    return grid / max(n, 1)


def type_fractions(state: ParticleState, num_types: int) -> Tensor:
    """``[B, T]`` fraction of particles of each type (alive ones)."""
    onehot = torch.nn.functional.one_hot(state.type, num_types).to(state.dtype)
    alive = state.alive_mask()[..., None].to(state.dtype)
    return (onehot * alive).sum(1) / max(state.num_particles, 1)


def masked_mean(values: Tensor, weight: Tensor) -> Tensor:
    """``[B, C]`` mean of ``values`` ``[B, N, C]`` over particles weighted by ``weight`` ``[B, N]``
    (0 where the weights sum to 0: empty worlds give 0, not NaN)."""
    w = weight.to(values.dtype)[..., None]
    return (values * w).sum(1) / w.sum(1).clamp(min=1e-12)


def mean_velocity(state: ParticleState) -> Tensor:
    """``[B, D]`` mean velocity over alive particles (0 in empty worlds)."""
    return masked_mean(state.vel, state.alive_mask())


def temperature(state: ParticleState) -> Tensor:
    """``[B]`` mean squared speed over alive particles, ``<|v|^2>`` (unit masses, (units/s)^2)."""
    return masked_mean((state.vel * state.vel).sum(-1, keepdim=True), state.alive_mask())[:, 0]


def fraction_within(state: ParticleState, center: Tensor, radius: float | Tensor) -> Tensor:
    """``[B]`` fraction of all N particles (alive ones count) within ``radius`` of ``center`` ``[B, D]``
    (0 in empty worlds)."""
    inside = ((state.pos - center[:, None]) ** 2).sum(-1) < torch.as_tensor(radius) ** 2
    return (inside & state.alive_mask()).to(state.dtype).sum(1) / max(state.num_particles, 1)
