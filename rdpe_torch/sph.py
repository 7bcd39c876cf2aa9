"""WCSPH scenes (2D, SI units) with :class:`~rdpe_torch.rules.sph.FluidSPH`: a hydrostatic column,
a dam break (Martin & Moyce 1952), a free blob; the CFL time step and the read-outs the checks use.

Layout: fluid particles on a square lattice of spacing ``dx`` (mass ``rho0 dx^2``), smoothing
length ``h = 1.3 dx``, boundary particles (type 1) in ``layers`` rows of the same spacing below
and beside the fluid; fluid type 0. The sound speed defaults to 10 x the largest free-fall speed
``sqrt(2 g H)``. Densities start hydrostatic (:func:`hydrostatic_density`), which keeps the start
free of a pressure wave. Semi-implicit Euler (the engine's ``"euler"``), dt from :func:`cfl_time_step`.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor

from . import rules as R
from .rules.sph import FluidSPH, tait
from .simulation import Simulation

FLUID, WALL = 0, 1

MARTIN_MOYCE = ((0.832, 1.217), (1.219, 1.474), (1.997, 2.292), (2.547, 2.995))
"""Martin & Moyce (1952), Phil. Trans. R. Soc. A 244, 312, Fig. 3, n^2 = 2, a = 2.25 in: surge front
``Z = z / a`` against ``T = t sqrt(2 g / a)`` (the points as digitised in PySPH's
``pysph/examples/db_exp_data.py``), the first ones, up to T = 2.5."""


def cfl_time_step(h: float, sound_speed: float, max_speed: float = 0.0, max_accel: float = 0.0) -> float:
    """``min(0.25 h / (c0 + v_max), 0.25 sqrt(h / a_max))`` (Monaghan 1992; s)."""
    dt = 0.25 * h / (sound_speed + max_speed)
    if max_accel > 0:
        dt = min(dt, 0.25 * math.sqrt(h / max_accel))
    return dt


def hydrostatic_density(depth: Tensor, rho0: float, sound_speed: float, g: float) -> Tensor:
    """The density whose Tait pressure is ``rho0 g depth``: ``rho0 (1 + 7 g depth / c0^2)^(1/7)``."""
    return rho0 * (1 + 7 * g * depth.clamp(min=0) / (sound_speed * sound_speed)) ** (1 / 7)


def _block(x0: float, y0: float, nx: int, ny: int, dx: float) -> Tensor:
    i, j = torch.meshgrid(torch.arange(nx, dtype=torch.float64), torch.arange(ny, dtype=torch.float64), indexing="ij")
    return torch.stack([x0 + (i.reshape(-1) + 0.5) * dx, y0 + (j.reshape(-1) + 0.5) * dx], -1)


def _tank(width: float, height: float, dx: float, layers: int) -> Tensor:
    """Boundary particles: ``layers`` rows under ``[0, width]`` and beside it up to ``height``."""
    nx, ny = round(width / dx), round(height / dx)
    bottom = _block(-layers * dx, -layers * dx, nx + 2 * layers, layers, dx)
    left = _block(-layers * dx, 0.0, layers, ny, dx)
    right = _block(width, 0.0, layers, ny, dx)
    return torch.cat([bottom, left, right])


def _scene(fluid: Tensor, walls: Tensor, *, dx: float, g: float, depth_top: float, rho0: float, c0: float,
           viscosity: float, bounds, dtype, num_worlds: int, dt: float | None, extra_rules: Sequence = (),
           hydrostatic: bool = True) -> Simulation:
    h = 1.3 * dx
    pos = torch.cat([fluid, walls])
    types = torch.cat([torch.full((len(fluid),), FLUID), torch.full((len(walls),), WALL)])
    density = hydrostatic_density(depth_top - pos[:, 1], rho0, c0, g) if g and hydrostatic else torch.full(
        (len(pos),), rho0, dtype=torch.float64)
    n = len(pos)
    b = num_worlds

    def spawn(ctx):
        return {"pos": pos.expand(b, n, 2).to(ctx.scene.dtype), "type": types.expand(b, n).clone(),
                "density": density.expand(b, n).to(ctx.scene.dtype)}

    fluid_rule = FluidSPH(smoothing=h, mass=rho0 * dx * dx, rest_density=rho0, sound_speed=c0, viscosity=viscosity,
                          wall_type=WALL if len(walls) else None)
    rules = ([R.Gravity(g=g)] if g else []) + list(extra_rules) + [fluid_rule]
    dt = cfl_time_step(h, c0, max_accel=g) if dt is None else dt
    return Simulation(n, rules, num_worlds=b, dim=2, bounds=bounds, spawn=spawn, dt=dt, integrator="euler",
                      dtype=dtype, num_types=2)


def hydrostatic_column(width: float = 0.4, height: float = 0.4, dx: float = 0.02, g: float = 9.81,
                       rho0: float = 1000.0, sound_speed: float | None = None, viscosity: float = 0.1, layers: int = 3,
                       dtype=torch.float64, num_worlds: int = 1, dt: float | None = None,
                       hydrostatic: bool = True) -> Simulation:
    """Water ``width x height`` (m) at rest in a tank of boundary particles: it should stay (or,
    with ``hydrostatic=False``, a start at uniform density, come) to rest with ``p = rho0 g depth``
    (:func:`pressure_profile`)."""
    c0 = 10 * math.sqrt(2 * g * height) if sound_speed is None else sound_speed
    fluid = _block(0.0, 0.0, round(width / dx), round(height / dx), dx)
    walls = _tank(width, 1.5 * height, dx, layers)
    bounds = ((-(layers + 2) * dx, -(layers + 2) * dx), (width + (layers + 2) * dx, 2 * height))
    return _scene(fluid, walls, dx=dx, g=g, depth_top=height, rho0=rho0, c0=c0, viscosity=viscosity, bounds=bounds,
                  dtype=dtype, num_worlds=num_worlds, dt=dt, hydrostatic=hydrostatic)


def dam_break(a: float = 0.1, dx: float = 0.005, g: float = 9.81, rho0: float = 1000.0, tank: float = 5.0,
              sound_speed: float | None = None, viscosity: float = 0.05, layers: int = 3, dtype=torch.float64,
              num_worlds: int = 1, dt: float | None = None) -> Simulation:
    """Martin & Moyce's collapse: a water column of width ``a`` and height ``2 a`` (n^2 = 2) at the
    left wall of a tank ``tank * a`` long; the surge front (:func:`front`) against :data:`MARTIN_MOYCE`."""
    height = 2 * a
    c0 = 10 * math.sqrt(2 * g * height) if sound_speed is None else sound_speed
    fluid = _block(0.0, 0.0, round(a / dx), round(height / dx), dx)
    walls = _tank(tank * a, 1.5 * height, dx, layers)
    bounds = ((-(layers + 2) * dx, -(layers + 2) * dx), (tank * a + (layers + 2) * dx, 3 * height))
    return _scene(fluid, walls, dx=dx, g=g, depth_top=height, rho0=rho0, c0=c0, viscosity=viscosity, bounds=bounds,
                  dtype=dtype, num_worlds=num_worlds, dt=dt)


def free_blob(radius: float = 0.1, dx: float = 0.01, rho0: float = 1000.0, sound_speed: float = 10.0,
              speed: float = 0.5, dtype=torch.float64, seed: int = 0) -> Simulation:
    """A disk of fluid, no gravity, no walls, random velocities of RMS ``speed``: its total
    momentum must stay where it started (to rounding)."""
    n_side = round(2 * radius / dx)
    grid = _block(-radius, -radius, n_side, n_side, dx)
    fluid = grid[(grid * grid).sum(-1) < radius * radius]
    gen = torch.Generator().manual_seed(seed)
    vel = torch.randn(fluid.shape, generator=gen, dtype=torch.float64) * speed / math.sqrt(2)
    sim = _scene(fluid, fluid[:0], dx=dx, g=0.0, depth_top=0.0, rho0=rho0, c0=sound_speed, viscosity=0.1,
                 bounds=((-4 * radius, -4 * radius), (4 * radius, 4 * radius)), dtype=dtype, num_worlds=1, dt=None)
    sim.set_state(sim.state.replace(vel=vel[None].to(dtype)))
    return sim


# ----------------------------------------------------------------------------- read-outs
def _fluid_rule(sim: Simulation) -> FluidSPH:
    return next(r for r in sim.rules if isinstance(r, FluidSPH))


def fluid_mask(sim: Simulation) -> Tensor:
    """``[B, N]`` True for fluid particles."""
    return sim.state.type == FLUID


def max_speed(sim: Simulation) -> Tensor:
    """``[B]`` the largest fluid speed."""
    speed = sim.state.vel.norm(dim=-1)
    return torch.where(fluid_mask(sim), speed, 0.0).amax(1)


def momentum(sim: Simulation) -> Tensor:
    """``[B, D]`` total momentum ``sum m v`` of the fluid (kg m / s)."""
    rule = _fluid_rule(sim)
    return rule.mass * torch.where(fluid_mask(sim)[..., None], sim.state.vel, 0.0).sum(1)


def pressure_profile(sim: Simulation, height: float, bins: int = 10) -> tuple[Tensor, Tensor, Tensor]:
    """World 0's fluid pressure (Tait, from the density channel) against depth below ``height``:
    ``(depth [bins], mean pressure [bins], rho0 g depth [bins])`` over depth bins."""
    rule = _fluid_rule(sim)
    g = next((r.g for r in sim.rules if isinstance(r, R.Gravity)), 0.0)
    fluid = fluid_mask(sim)[0]
    depth = height - sim.state.pos[0, fluid, 1]
    press = tait(sim.state.channels[rule.channel][0, fluid], rule.rest_density, rule.sound_speed)
    edges = torch.linspace(0, height, bins + 1, dtype=depth.dtype)
    index = torch.bucketize(depth, edges[1:-1])
    count = torch.bincount(index, minlength=bins).clamp(min=1).to(depth.dtype)
    mean_p = torch.zeros(bins, dtype=depth.dtype).index_add(0, index, press) / count
    mean_d = torch.zeros(bins, dtype=depth.dtype).index_add(0, index, depth) / count
    return mean_d, mean_p, rule.rest_density * g * mean_d


def front(sim: Simulation) -> Tensor:
    """``[B]`` the surge front: the largest x of a fluid particle (m)."""
    x = sim.state.pos[..., 0]
    return torch.where(fluid_mask(sim), x, -math.inf).amax(1)


def martin_moyce(sim: Simulation, a: float, g: float = 9.81) -> list[dict]:
    """Run a :func:`dam_break` scene through :data:`MARTIN_MOYCE`'s times and compare the surge
    front: per point ``T``, the reference ``Z``, the engine's ``Z = front / a`` (world 0) and the
    relative difference."""
    out = []
    scale = math.sqrt(2 * g / a)
    for t_ref, z_ref in MARTIN_MOYCE:
        steps = max(round((t_ref / scale - float(sim.time[0])) / sim.dt), 0)
        sim.run(steps)
        t = float(sim.time[0]) * scale
        z = float(front(sim)[0]) / a
        out.append({"T": t, "Z_reference": z_ref, "Z": z, "relative_difference": z / z_ref - 1})
    return out
