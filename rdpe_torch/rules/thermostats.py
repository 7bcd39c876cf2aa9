"""Thermostats: ``Langevin`` (BAOAB), ``VelocityRescale`` (Bussi's stochastic velocity rescaling,
CSVR) and ``NoseHooverChain`` (deterministic, Martyna-Klein-Tuckerman chains).

Units: temperatures are ``k_B T`` in energy units (k_B = 1, reduced LJ units when sigma =
epsilon = m = 1); masses are 1 unless a ``mass`` channel is named (then the Langevin noise of
particle i scales as ``1 / sqrt(m_i)``, matching :class:`~rdpe_torch.rules.mass.Mass`). Every
parameter may be a number or a ``[B]`` tensor: one target temperature per world.

**Where in the step they act (the splitting).** All three act in the position stage (after ``x += v
dt``), on the running velocity ``v`` of the step, and move positions back by the half drift they
change: ``x <- x + (v' - v) dt / 2``. With ``integrator="verlet"`` the step is then exactly

    B(dt/2) A(dt/2) O(dt) A(dt/2) B(dt/2)

(``B`` a kick of the conservative forces, ``A`` a drift, ``O`` the thermostat over the whole
step): BAOAB (Leimkuhler & Matthews 2013) for ``Langevin``, second order, with configurational
averages correct to O(dt^2) and superconvergent in the high-friction limit; the same symmetric
splitting for ``VelocityRescale`` and ``NoseHooverChain``. With ``integrator="euler"`` the step is ``B(dt) A(dt/2) O A(dt/2)``:
concatenated steps are BAOAB's, so positions are BAOAB's, and the velocities at the end of a
step are half a kick ahead of BAOAB's. Put a thermostat **before** the boundary rules
(``WrapWalls``), so that the wrap sees the corrected positions. Non-conservative rules (drag,
noise) act in the velocity stage as usual.

``NoseHooverChain`` is deterministic and carries its chain (``xi_j``, ``v_xi_j``) from step to
step in a declared float channel (see its docstring).

Random numbers come from the rule's own counter-based streams (``ctx.normal``): reproducible
per world seed and step, independent of the number of worlds.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..channels import Channel
from ..params import resolve
from ..scene import Scene
from ..state import ParticleState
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


def degrees_of_freedom(alive: Tensor, dim: int, removed: int | None, dtype: torch.dtype) -> Tensor:
    """``[B]`` ``N_f = D * N_alive - removed`` (at least 1; ``removed`` None means D, the
    centre-of-mass momentum) from the ``[B, N]`` alive mask: the one count of the thermostats and
    of :func:`rdpe_torch.observables.degrees_of_freedom`."""
    removed = dim if removed is None else removed
    return (alive.sum(1) * dim - removed).clamp(min=1).to(dtype)


def _check_removed(rule: Rule, scene: Scene) -> None:
    removed = rule.removed  # type: ignore[attr-defined]
    if removed is not None and not (isinstance(removed, int) and not isinstance(removed, bool)
                                    and 0 <= removed < scene.dim * max(scene.num_particles, 1)):
        raise ValueError(f"{type(rule).__name__}.removed: expected None or an int in [0, D N), got {removed!r}")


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
        _check_removed(self, scene)

    def constrain(self, ctx: StepContext) -> None:
        b, n, d = ctx.vel.shape
        alive = ctx.alive()
        dof = degrees_of_freedom(alive, d, self.removed, ctx.dtype)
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



_YOSHIDA: dict[int, tuple[float, ...]] = {
    1: (1.0,),
    3: (1 / (2 - 2 ** (1 / 3)), 1 - 2 / (2 - 2 ** (1 / 3)), 1 / (2 - 2 ** (1 / 3))),
    5: (*(1 / (4 - 4 ** (1 / 3)),) * 2, 1 - 4 / (4 - 4 ** (1 / 3)), *(1 / (4 - 4 ** (1 / 3)),) * 2),
    7: (0.784513610477560, 0.235573213359357, -1.17767998417887, 1.31518632068391,
        -1.17767998417887, 0.235573213359357, 0.784513610477560),
}
"""Suzuki-Yoshida weights of the chain propagator by their number (1: no factorization; 3 and
5: fourth order; 7: Yoshida's sixth order), as in Martyna, Tuckerman, Tobias & Klein (1996)."""


def _int_at_least(rule: Rule, name: str, value: object, low: int) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
        raise ValueError(f"{type(rule).__name__}.{name}: expected an int >= {low}, got {value!r}")


@dataclass(frozen=True, eq=False)
class NoseHooverChain(Rule):
    """A Nosé-Hoover chain thermostat (Martyna, Klein & Tuckerman, J. Chem. Phys. 97, 2635, 1992),
    one chain of ``M = chain`` thermostats per world: deterministic NVT with canonical sampling
    (for an ergodic system; the chain cures single Nosé-Hoover's non-ergodicity in stiff cases).

    Equations of motion (unit masses, ``K = sum_i v_i^2 / 2`` over the alive particles, ``N_f``
    degrees of freedom, ``T`` the target ``k_B T``)::

        dv_i/dt     = F_i - v_xi_1 v_i
        dxi_j/dt    = v_xi_j
        dv_xi_j/dt  = G_j - v_xi_j v_xi_{j+1}   (j < M)
        dv_xi_M/dt  = G_M
        G_1 = (2 K - N_f T) / Q_1,   G_j = (Q_{j-1} v_xi_{j-1}^2 - T) / Q_j   (j > 1)

    with masses ``Q_1 = N_f T tau^2`` and ``Q_j = T tau^2`` (j > 1): ``tau`` is the coupling time
    (time units; LAMMPS's ``Tdamp``, same masses), and near equilibrium the thermostat oscillates
    at an angular frequency of about ``sqrt(2) / tau``. Sign convention: a positive
    ``v_xi_1`` is friction (it removes kinetic energy), a negative one heats. They conserve the
    extended energy (:meth:`chain_energy` gives the part beyond ``K + U``)::

        H' = K + U + sum_j Q_j v_xi_j^2 / 2 + N_f T xi_1 + T sum_{j>1} xi_j

    **Integration.** The chain propagator ``exp(iL_NHC h)`` is Martyna, Tuckerman, Tobias &
    Klein's (Mol. Phys. 87, 1117, 1996): ``loops`` sub-steps each factorized with ``yoshida``
    Suzuki-Yoshida weights; a factor of length ``s`` is the symmetric sequence: the chain's
    forces act for ``s / 2`` from the top of the chain down (``v_xi_M += G_M s / 2``; then each
    ``v_xi_j`` kicked by ``G_j s / 2`` between two scalings by ``exp(-v_xi_{j+1} s / 4)``), all
    particle velocities are scaled by ``exp(-v_xi_1 s)`` (and ``K`` by its square), ``xi_j +=
    v_xi_j s``, and the chain's forces act again for ``s / 2`` from the bottom up. The rule
    applies it over the whole step in the middle of the drift, like the module's other
    thermostats (positions moved by ``(v' - v) dt / 2``), so with ``integrator="verlet"`` a step
    is the symmetric Trotter splitting

        B(dt/2) A(dt/2) NHC(dt) A(dt/2) B(dt/2)

    (``B`` a kick, ``A`` a drift): time-reversible and second order; ``H'`` fluctuates at O(dt^2)
    (in an LJ liquid no more than velocity Verlet's NVE energy at the same dt;
    ``tests/test_nose_hoover.py``). This is the "middle" placement of the
    chain (as for BAOAB); MTK's own placement, ``NHC(dt/2) B A B NHC(dt/2)``, is a different
    splitting of the same equations with the same order (the step has no stage before its first
    kick). Deterministic: no random numbers, so runs are identical for any seed.

    **State.** ``xi`` and ``v_xi`` (``2 M`` values per world: ``xi_1..xi_M`` then
    ``v_xi_1..v_xi_M``) live in the float channel ``channel`` of ``2 M`` components that the rule
    declares (default 0: the chain at rest), replicated on every particle slot of a world and read
    from slot 0 of the start-of-step state. They are saved and restored with the state
    (checkpoints, ``Simulation.state``). Put the rule after emitters (a revived slot 0 would read
    the channel's default).

    Args:
        temperature: target ``k_B T`` (energy units), a number, ``[B]`` tensor or Input.
        tau: the thermostat period (time units), a number, ``[B]`` tensor or Input; 0.1 ... 1 in
            reduced LJ units (LAMMPS suggests 100 dt). Small tau couples strongly (the chain rings
            fast: keep ``tau`` well above ``dt``, or raise ``loops``).
        chain: M, the number of thermostats in the chain (>= 1; 1 is plain Nosé-Hoover).
        loops: sub-steps ``n_c`` of the chain propagator per step (>= 1).
        yoshida: the number of Suzuki-Yoshida weights, 1, 3, 5 or 7 (1: none).
        removed: degrees of freedom not in ``K``: ``N_f = D * N_alive - removed``. The default D
            is for a periodic box with pair forces only, whose total momentum is zero and
            conserved (``Spawn(temperature=...)`` removes it; the thermostat scales every velocity
            by one factor, so a zero momentum stays zero); use 0 with walls or external forces.
        channel: the float channel that holds the chain (declared by the rule).

    Unit masses. Differentiable in the velocities, positions and parameters.
    """

    temperature: float | Tensor = scalar(1.0, "positive")
    tau: float | Tensor = scalar(0.5, "positive")
    chain: int = 3
    loops: int = 1
    yoshida: int = 1
    removed: int | None = None
    channel: str = "nhc"

    def declared_channels(self) -> dict[str, Channel]:
        _int_at_least(self, "chain", self.chain, 1)  # before validate: the channel's width depends on it
        return {self.channel: Channel("float", 2 * self.chain, 0.0)}

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _int_at_least(self, "chain", self.chain, 1)
        _int_at_least(self, "loops", self.loops, 1)
        if self.yoshida not in _YOSHIDA or isinstance(self.yoshida, bool):
            raise ValueError(f"NoseHooverChain.yoshida: expected one of {sorted(_YOSHIDA)}, got {self.yoshida!r}")
        _check_removed(self, scene)
        check_channel(self, "channel", self.channel, scene, kinds=("float",), components=(2 * self.chain,),
                      builtin=False)

    # ------------------------------------------------------------------ helpers
    def _masses(self, dof: Tensor, kt: Tensor, tau: Tensor) -> list[Tensor]:
        """The chain masses ``[Q_1 = N_f T tau^2, Q_j = T tau^2]``, each ``[B]``."""
        base = kt * tau * tau
        return [dof * base] + [base] * (self.chain - 1)

    def chain_energy(self, state: ParticleState, inputs: dict[str, Tensor] | None = None) -> Tensor:
        """``[B]`` the chain's part of the conserved energy, ``sum_j Q_j v_xi_j^2 / 2 + N_f T xi_1 +
        T sum_{j>1} xi_j`` (energy units), at ``state`` with this rule's parameters (pass the bound
        rule, ``sim.rules[i]``, and ``sim.inputs`` for Input parameters). ``K + U +
        chain_energy`` is conserved by the dynamics."""
        b, _, d = state.pos.shape
        dtype, device = state.pos.dtype, state.pos.device
        kt = torch.as_tensor(resolve(self.temperature, inputs), dtype=dtype, device=device).expand(b)
        tau = torch.as_tensor(resolve(self.tau, inputs), dtype=dtype, device=device).expand(b)
        dof = degrees_of_freedom(state.alive_mask(), d, self.removed, dtype)
        values = state.channels[self.channel][:, 0, :]
        m = self.chain
        q = self._masses(dof, kt, tau)
        energy = sum(0.5 * q[j] * values[:, m + j] ** 2 for j in range(m))
        return energy + dof * kt * values[:, 0] + kt * values[:, 1:m].sum(1)

    def _chain_half(self, v: list[Tensor], q: list[Tensor], kinetic: Tensor, dof: Tensor, kt: Tensor,
                    h: Tensor | float, down: bool) -> list[Tensor]:
        """The chain's velocities after their forces act for ``h`` (top down, or bottom up)."""
        m = self.chain
        v = list(v)

        def force(j: int) -> Tensor:
            if j == 0:
                return (2 * kinetic - dof * kt) / q[0]
            return (q[j - 1] * v[j - 1] * v[j - 1] - kt) / q[j]

        order = range(m - 1, -1, -1) if down else range(m)
        for j in order:
            if j == m - 1:
                v[j] = v[j] + h * force(j)
            else:
                a = torch.exp(-(h / 2) * v[j + 1])
                v[j] = v[j] * a * a + h * force(j) * a
        return v

    def propagate(self, kinetic: Tensor, dof: Tensor, kt: Tensor, tau: Tensor, xi: list[Tensor],
                  v: list[Tensor], h: Tensor | float) -> tuple[Tensor, list[Tensor], list[Tensor]]:
        """``exp(iL_NHC h)``: ``(scale [B], xi, v_xi)`` after time ``h`` from kinetic energy
        ``kinetic [B]``; particle velocities are to be multiplied by ``scale``."""
        q = self._masses(dof, kt, tau)
        scale = torch.ones_like(kinetic)
        for _ in range(self.loops):
            for w in _YOSHIDA[self.yoshida]:
                s = w * h / self.loops
                v = self._chain_half(v, q, kinetic, dof, kt, s / 2, down=True)
                factor = torch.exp(-s * v[0])
                scale = scale * factor
                kinetic = kinetic * factor * factor
                xi = [x + s * u for x, u in zip(xi, v)]
                v = self._chain_half(v, q, kinetic, dof, kt, s / 2, down=False)
        return scale, xi, v

    def constrain(self, ctx: StepContext) -> None:
        b, n, d = ctx.vel.shape
        if n == 0:
            return
        m = self.chain
        alive = ctx.alive()
        dof = degrees_of_freedom(alive, d, self.removed, ctx.dtype)
        kt = ctx.param(self.temperature, 1).expand(b)
        tau = ctx.param(self.tau, 1).expand(b)
        values = ctx.state.channels[self.channel][:, 0, :].to(ctx.dtype)  # [B, 2M]
        xi = [values[:, j] for j in range(m)]
        v_xi = [values[:, m + j] for j in range(m)]
        v = torch.where(alive[..., None], ctx.vel, 0.0)
        kinetic = 0.5 * (v * v).sum((1, 2))
        scale, xi, v_xi = self.propagate(kinetic, dof, kt, tau, xi, v_xi, ctx.dt)
        _half_drift_back(ctx, ctx.vel * scale[:, None, None], alive)
        chain = torch.stack(xi + v_xi, 1)
        ctx.set(self.channel, chain[:, None, :].expand(b, n, 2 * m).contiguous())
