"""Thermostats: ``Langevin`` (BAOAB) and ``VelocityRescale`` (Bussi's stochastic velocity rescaling, CSVR).

Units: temperatures are ``k_B T`` in energy units (k_B = 1, reduced LJ units when sigma =
epsilon = m = 1); masses are 1 unless a ``mass`` channel is named (then the Langevin noise of
particle i scales as ``1 / sqrt(m_i)``, matching :class:`~rdpe_torch.rules.mass.Mass`). Every
parameter may be a number or a ``[B]`` tensor: one target temperature per world.

**Where in the step they act (the splitting).** Both act in the position stage (after ``x += v
dt``), on the running velocity ``v`` of the step, and move positions back by the half drift they
change: ``x <- x + (v' - v) dt / 2``. With ``integrator="verlet"`` the step is then exactly

    B(dt/2) A(dt/2) O(dt) A(dt/2) B(dt/2)

(``B`` a kick of the conservative forces, ``A`` a drift, ``O`` the thermostat): BAOAB
(Leimkuhler & Matthews 2013) for ``Langevin``, second order, with configurational averages
correct to O(dt^2) and superconvergent in the high-friction limit; the same symmetric splitting
for ``VelocityRescale``. With ``integrator="euler"`` the step is ``B(dt) A(dt/2) O A(dt/2)``:
concatenated steps are BAOAB's, so positions are BAOAB's, and the velocities at the end of a
step are half a kick ahead of BAOAB's. Put a thermostat **before** the boundary rules
(``WrapWalls``), so that the wrap sees the corrected positions. Non-conservative rules (drag,
noise) act in the velocity stage as usual.

Random numbers come from the rule's own counter-based streams (``ctx.normal``): reproducible
per world seed and step, independent of the number of worlds.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..scene import Scene
from .actions import check_channel, read_float
from .base import Rule
from .checks import scalar
from .context import StepContext


def _half_drift_back(ctx: StepContext, new_vel: Tensor, moving: Tensor) -> None:
    """Set the velocity to ``new_vel`` where ``moving``, moving positions by ``(v' - v) dt / 2``."""
    new_vel = torch.where(moving[..., None], new_vel, ctx.vel)
    ctx.pos = ctx.pos + (new_vel - ctx.vel) * (ctx.dt / 2)
    ctx.vel = new_vel


@dataclass(frozen=True, eq=False)
class Langevin(Rule):
    """Langevin dynamics ``dv = F dt - friction v dt + sqrt(2 friction T / m) dW``, BAOAB splitting
    (see the module docstring): the O step ``v' = c v + sqrt((1 - c^2) T / m) xi``, ``c =
    exp(-friction dt)``, ``xi`` standard normal per component, applied mid-drift.

    Args:
        temperature: target ``k_B T`` (energy units), a number or ``[B]``.
        friction: the collision rate gamma (1 / time units), a number or ``[B]``; 1 / gamma is the
            velocity relaxation time.
        mass: optional float channel of particle masses (default: unit masses).

    The O step does not conserve the centre-of-mass momentum: in equilibrium it carries
    ``D T / 2`` of kinetic energy, so the kinetic temperature counts all ``D N`` degrees of freedom
    (:func:`rdpe_torch.observables.temperature` with ``removed=0``). Differentiable in the
    velocities and the parameters (the noise is a constant of the step).
    """

    temperature: float | Tensor = scalar(1.0, "nonnegative")
    friction: float | Tensor = scalar(1.0, "positive")
    mass: str | None = None

    def requires(self) -> frozenset[str]:
        return frozenset() if self.mass is None else frozenset({self.mass})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if self.mass is not None:
            check_channel(self, "mass", self.mass, scene, kinds=("float",), components=(0,))

    def constrain(self, ctx: StepContext) -> None:
        c = torch.exp(-ctx.param(self.friction) * ctx.dt)
        spread = torch.sqrt((1 - c * c) * ctx.param(self.temperature))
        if self.mass is not None:
            spread = spread / torch.sqrt(read_float(ctx, self.mass).clamp(min=0.001))[..., None]
        noise = ctx.normal(ctx.scene.num_particles, ctx.scene.dim)
        _half_drift_back(ctx, c * ctx.vel + spread * noise, ctx.alive())


@dataclass(frozen=True, eq=False)
class VelocityRescale(Rule):
    """Bussi, Donadio & Parrinello's canonical stochastic velocity rescaling (J. Chem. Phys. 126,
    014101, 2007), per world: the kinetic energy ``K`` follows ``dK = (K_t - K) dt / tau + 2
    sqrt(K K_t / N_f) dW / sqrt(tau)``, integrated exactly over the step,

        K' = c K + (1 - c) K_t (R_1^2 + S) / N_f + 2 R_1 sqrt(c (1 - c) K K_t / N_f),

    ``c = exp(-dt / tau)``, ``K_t = N_f T / 2``, ``R_1`` standard normal and ``S`` a sum of
    ``N_f - 1`` squared standard normals; every velocity is scaled by ``sqrt(K' / K)``, mid-drift
    (see the module docstring). It samples the canonical ensemble and keeps a zero
    centre-of-mass momentum zero.

    Args:
        temperature: target ``k_B T`` (energy units), a number or ``[B]``.
        tau: the relaxation time (time units), a number or ``[B]``.
        removed: degrees of freedom not in ``K``: ``N_f = D * N_alive - removed`` (default D:
            the centre-of-mass momentum of a periodic system with pair forces, removed at the start
            by ``Spawn(temperature=...)``).

    Unit masses (``K = sum v^2 / 2``).
    """

    temperature: float | Tensor = scalar(1.0, "nonnegative")
    tau: float | Tensor = scalar(0.1, "positive")
    removed: int | None = None

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if self.removed is not None and not (isinstance(self.removed, int) and not isinstance(self.removed, bool)
                                             and 0 <= self.removed < scene.dim * max(scene.num_particles, 1)):
            raise ValueError(f"VelocityRescale.removed: expected None or an int in [0, D N), got {self.removed!r}")

    def constrain(self, ctx: StepContext) -> None:
        b, n, d = ctx.vel.shape
        alive = ctx.alive()
        removed = d if self.removed is None else self.removed
        dof = (alive.sum(1) * d - removed).clamp(min=1).to(ctx.dtype)  # [B]
        v = torch.where(alive[..., None], ctx.vel, 0.0)
        kinetic = 0.5 * (v * v).sum((1, 2))
        target = 0.5 * dof * ctx.param(self.temperature, 1)
        c = torch.exp(-ctx.dt / ctx.param(self.tau, 1))
        normals = ctx.normal(n * d)  # [B, N D]: R_1 and the N_f - 1 normals of S
        r1 = normals[:, 0]
        index = torch.arange(n * d, device=ctx.device)
        chi = torch.where((index[None] >= 1) & (index[None] < dof[:, None]), normals * normals, 0.0).sum(1)
        new = (c * kinetic + (1 - c) * target * (r1 * r1 + chi) / dof
               + 2 * r1 * torch.sqrt((c * (1 - c) * kinetic * target / dof).clamp(min=0)))
        scale = torch.where(kinetic > 0, torch.sqrt((new / kinetic.clamp(min=1e-300)).clamp(min=0)), 1.0)
        _half_drift_back(ctx, ctx.vel * scale[:, None, None], alive)

