"""Building one-off scenes from exact tensors, and dense float64 references for neighbor rules."""

from __future__ import annotations

import torch

from rdpe_torch import Simulation


def scene(rules, pos, vel=None, types=None, *, dt=0.01, bounds=10.0, periodic=False, dtype=torch.float64, **kw):
    """A simulation whose initial state is exactly ``pos``/``vel``/``types`` ([B, N, D] / [B, N])."""
    pos = torch.as_tensor(pos, dtype=dtype)
    if pos.dim() == 2:
        pos = pos[None]
    vel = torch.zeros_like(pos) if vel is None else torch.as_tensor(vel, dtype=dtype).reshape(pos.shape)
    fields = {"pos": pos, "vel": vel}
    if types is not None:
        fields["type"] = torch.as_tensor(types, dtype=torch.int64).reshape(pos.shape[:2])
    return Simulation(pos.shape[1], rules, num_worlds=pos.shape[0], dim=pos.shape[2], bounds=bounds,
                      spawn=lambda ctx: fields, dt=dt, dtype=dtype, **kw)


def delta_v(rules, pos, vel=None, types=None, **kw):
    """(velocity change over one step divided by dt, the simulation)."""
    sim = scene(rules, pos, vel, types, **kw)
    v0 = sim.state.vel.clone()
    sim.step()
    return (sim.state.vel - v0) / sim.dt, sim


class Dense:
    """All-pairs geometry in float64 for one world: ``disp[i, j] = x_j - x_i``."""

    def __init__(self, pos, vel, radius, types=None, box=None):
        self.x = torch.as_tensor(pos, dtype=torch.float64)
        self.v = torch.as_tensor(vel, dtype=torch.float64)
        disp = self.x[None, :, :] - self.x[:, None, :]
        if box is not None:
            box = torch.as_tensor(box, dtype=torch.float64)
            disp = disp - box * torch.round(disp / box)
        self.disp = disp
        self.d = disp.norm(dim=-1)
        n = self.x.shape[0]
        self.mask = (self.d < radius) & ~torch.eye(n, dtype=torch.bool)
        safe = torch.where(self.d > 0, self.d, 1.0)
        self.unit = torch.where((self.d > 0)[..., None], disp / safe[..., None], 0.0)
        self.types = None if types is None else torch.as_tensor(types)

    def sum(self, values, where=None):
        keep = self.mask if where is None else self.mask & where
        keep = keep.reshape(*keep.shape, *([1] * (values.dim() - 2)))
        return torch.where(keep, values, 0.0).sum(1)
