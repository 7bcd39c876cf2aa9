"""Weakly compressible SPH (WCSPH), beside rdpe's ``Pressure``/``Viscosity`` (which are rdpe's
game rules, not SPH): ``FluidSPH``.

The standard formulation (Monaghan 1992, 1994; Monaghan 2005, "Smoothed particle hydrodynamics",
Rep. Prog. Phys. 68, 1703), in SI-like scene units (m, s, kg):

* kernel: the cubic spline of support ``2h``, normalised (``sigma_2 = 10 / (7 pi h^2)``,
  ``sigma_3 = 1 / (pi h^3)``): :func:`cubic_spline`;
* density by the continuity equation, ``d rho_i / dt = sum_j m (v_i - v_j) . grad_i W_ij``, kept in
  the float channel ``density`` (initialised by the scene; :func:`rdpe_torch.sph.hydrostatic_density`);
* Tait's equation of state ``P = B ((rho / rho0)^7 - 1)``, ``B = c0^2 rho0 / 7``;
* the symmetric pressure force ``a_i = -sum_j m (P_i / rho_i^2 + P_j / rho_j^2 + Pi_ij) grad_i W_ij``:
  pairwise antisymmetric, so the total momentum is conserved to rounding;
* Monaghan's artificial viscosity ``Pi_ij = -alpha c0 mu_ij / rho_bar_ij`` for approaching pairs,
  ``mu_ij = h v_ij . r_ij / (r_ij^2 + 0.01 h^2)``;
* boundary particles: particles of ``wall_type`` take part in density and pressure like fluid
  particles but never move (the dynamic boundary particles of Crespo et al. 2007, as in
  DualSPHysics);
* time step: the CFL bound ``dt <= 0.25 h / (c0 + |v|_max)`` and ``dt <= 0.25 sqrt(h / |a|_max)``
  (:func:`rdpe_torch.sph.cfl_time_step`). Symplectic Euler in (velocity, density): the velocity
  stage kicks ``v`` with the start-of-step densities; the position stage then advances the
  density with the **new** velocities (on the start-of-step neighbor lists), as positions
  advance with them. (Advancing both from the start of the step is forward Euler for the
  acoustic oscillation, which grows by ``sqrt(1 + (omega dt)^2)`` a step: it blew a column up
  in 300 steps.) Use ``integrator="euler"``.

Every particle has mass ``mass`` (kg). Put ``FluidSPH`` after ``Gravity`` (it keeps the walls at rest).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from ..channels import Channel
from ..expr.ops import dot, where
from ..pairwise.terms import PairTerm
from ..scene import Scene
from .base import NeighborRule
from .checks import scalar
from .context import StepContext


def kernel_norm(dim: int, h: float) -> float:
    """The cubic spline's normalisation ``sigma_D / h^D`` (``W(0) = norm``)."""
    return (10.0 / (7.0 * math.pi * h * h)) if dim == 2 else 1.0 / (math.pi * h ** 3)


def cubic_spline(q, norm):
    """``W(q) = norm * (1 - 1.5 q^2 + 0.75 q^3)`` for ``q < 1``, ``norm * 0.25 (2 - q)^3`` for ``1 <= q < 2``."""
    two = 2 - q
    return norm * where(q < 1, 1 - 1.5 * q * q + 0.75 * q * q * q, 0.25 * two * two * two)


def cubic_spline_slope(q, norm, h):
    """``dW/dr`` (<= 0) of :func:`cubic_spline`."""
    two = 2 - q
    return (norm / h) * where(q < 1, -3 * q + 2.25 * q * q, -0.75 * two * two)


def tait(rho, rho0, c0):
    """Tait's equation of state ``B ((rho / rho0)^7 - 1)``, ``B = c0^2 rho0 / 7``."""
    x = rho / rho0
    x2 = x * x
    return (c0 * c0 * rho0 / 7) * (x2 * x2 * x2 * x - 1)


def sph_acceleration(p, mass, h, norm, rho0, c0, alpha):
    """The pair's ``m (P_i / rho_i^2 + P_j / rho_j^2 + Pi_ij) dW/dr`` along the unit vector to j (the
    sum over j is the particle's acceleration; it pushes i away from j when compressed)."""
    rho_i, rho_j = p.own("density"), p.other("density")
    pressure = tait(rho_i, rho0, c0) / (rho_i * rho_i) + tait(rho_j, rho0, c0) / (rho_j * rho_j)
    # v_ij . r_ij with r_ij = x_i - x_j = -disp
    vr = dot(p.vel_j - p.vel_i, p.disp)
    mu = h * vr / (p.dist2 + 0.01 * h * h)
    viscous = where(vr < 0, -alpha * c0 * mu / (0.5 * (rho_i + rho_j)), 0.0)
    slope = cubic_spline_slope(p.dist / h, norm, h)
    return p.unit * (mass * (pressure + viscous) * slope)


def sph_density(p, mass, h, norm):
    """The pair's ``m W_ij`` (summation density, for diagnostics)."""
    return mass * cubic_spline(p.dist / h, norm)


@dataclass(frozen=True, eq=False)
class FluidSPH(NeighborRule):
    """Weakly compressible SPH (see the module docstring for the equations).

    Args:
        smoothing: h (scene units); the support, and the neighbor radius, is 2h.
        mass: particle mass (kg), e.g. ``rho0 * dx^D`` for a lattice of spacing dx.
        rest_density: rho0 (kg / m^D).
        sound_speed: c0 (m/s), about 10 x the largest flow speed (density errors ~1 %).
        viscosity: Monaghan's alpha (dimensionless, 0.01 ... 0.1).
        wall_type: the type id of boundary particles (they never move), or None.
        channel: the float channel holding the density.
    """

    smoothing: float = 0.013
    mass: float | Tensor = scalar(0.1, "positive")
    rest_density: float = 1000.0
    sound_speed: float = 20.0
    viscosity: float = 0.1
    wall_type: int | None = None
    channel: str = "density"
    dim: int = 0  # set from the scene by prepare()

    def declared_channels(self) -> dict:
        return {self.channel: Channel("float", 0, self.rest_density)}

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel} | ({"type"} if self.wall_type is not None else set()))

    def prepare(self, scene: Scene) -> "FluidSPH":
        return self if self.dim == scene.dim else dataclasses.replace(self, dim=scene.dim)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        for name in ("smoothing", "rest_density", "sound_speed"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"FluidSPH.{name}: expected a positive number, got {value!r}")
        if not (isinstance(self.viscosity, (int, float)) and self.viscosity >= 0):
            raise ValueError(f"FluidSPH.viscosity: expected a non-negative number, got {self.viscosity!r}")
        if self.wall_type is not None and not (isinstance(self.wall_type, int) and self.wall_type >= 0):
            raise ValueError(f"FluidSPH.wall_type: expected None or a type id, got {self.wall_type!r}")

    @property
    def radius(self) -> float:
        return 2.0 * self.smoothing

    def _params(self) -> dict:
        return {"mass": self.mass, "h": float(self.smoothing), "norm": kernel_norm(self.dim or 3, self.smoothing)}

    def neighbor_radius(self) -> float:
        return self.radius  # the continuity equation reads the lists with the new velocities

    def pair_terms(self) -> tuple[PairTerm, ...]:
        flow = dict(self._params(), rho0=float(self.rest_density), c0=float(self.sound_speed),
                    alpha=float(self.viscosity))
        return (PairTerm("accel", sph_acceleration, self.radius, flow),)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(ctx.sums()["accel"])
        if self.wall_type is not None:
            wall = ctx.value("type") == self.wall_type
            ctx.vel = torch.where(wall[..., None], torch.zeros_like(ctx.vel), ctx.vel)

    def constrain(self, ctx: StepContext) -> None:
        """``rho += dt sum_j m (v_i - v_j) . grad_i W_ij`` with this step's new velocities."""
        pairs = ctx.pairs(self.radius)
        params = self._params()
        slope = cubic_spline_slope(pairs.dist / params["h"], params["norm"], params["h"])
        rel = ((pairs.gather(ctx.vel) - ctx.vel[:, :, None, :]) * pairs.unit).sum(-1)
        rate = pairs.sum(slope * rel) * ctx.scalar(self.mass, 2)
        density = ctx.value(self.channel)
        ctx.set(self.channel, torch.where(ctx.alive(), density + ctx.dt * rate, density))

    def pressure(self, density: Tensor) -> Tensor:
        """Tait's pressure (Pa) of ``density``."""
        return tait(density, self.rest_density, self.sound_speed)
