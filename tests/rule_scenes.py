"""One-off scenes with exact channel values, for the tests of rules that read and write channels."""

from __future__ import annotations

import torch

import rdpe_torch as rt
from rdpe_torch.channels import channel_spec


def channel_scene(rules, pos, vel=None, *, channels=None, values=None, types=None, alive=None, age=None, dt=0.01,
                  bounds=10.0, num_types=None, dtype=torch.float64, **kw):
    """A simulation whose first state is exactly ``pos`` (``[N, D]`` or ``[B, N, D]``), ``vel``,
    ``types``, ``alive``, ``age`` and channel ``values`` (declared in ``channels``)."""
    pos = torch.as_tensor(pos, dtype=dtype)
    if pos.dim() == 2:
        pos = pos[None]
    b, n, _ = pos.shape
    fields = {"pos": pos, "vel": torch.zeros_like(pos) if vel is None else torch.as_tensor(vel, dtype=dtype).reshape(pos.shape)}
    for name, value in (("type", types), ("alive", alive), ("age", age)):
        if value is not None:
            dt_ = {"type": torch.int64, "alive": torch.bool, "age": dtype}[name]
            fields[name] = torch.as_tensor(value, dtype=dt_).reshape(b, n)
    specs = dict(channels or {})
    for name, value in (values or {}).items():
        spec = channel_spec(name, specs[name])
        value = torch.as_tensor(value)
        fields[name] = value.reshape(spec.shape(b, n)).to(spec.dtype(dtype))
    return rt.Simulation(n, rules, num_worlds=b, dim=pos.shape[2], bounds=bounds, spawn=lambda ctx: fields, dt=dt,
                         dtype=dtype, channels=specs, num_types=num_types, **kw)


def one_step(sim):
    """Step once; return the new state."""
    sim.step()
    return sim.state
