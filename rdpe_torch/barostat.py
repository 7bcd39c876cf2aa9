"""Barostats: constant pressure (NPT) by rescaling a periodic box between blocks of steps.

A scene's box is part of its immutable :class:`~rdpe_torch.scene.Scene` (the hash, the minimum
image and the wrap all read it), so a barostat is not a rule inside the step: it runs a block of
``every`` steps, reads the virial pressure (:func:`rdpe_torch.observables.pressure`), and moves
the box with :meth:`Simulation.set_box`, scaling positions with it. Pair it with a thermostat
rule (``Langevin``, ``VelocityRescale``, ``NoseHooverChain``) for NPT.

:class:`StochasticCellRescaling` is Bernetti and Bussi's isotropic stochastic cell rescaling
(J. Chem. Phys. 153, 114107 (2020), eq. 5 and 6): with ``eps = ln V``, over a block of length
``h = every * dt``::

    d eps = -(kappa / tau) (P0 - P) h + sqrt(2 kT kappa h / (V tau)) xi,   xi ~ N(0, 1)

(the ``kT / V`` of the equation for ``V`` itself, ``dV = -(kappa V / tau)(P0 - P - kT / V) dt +
sqrt(2 kT kappa V / tau) dW``, cancels against Ito's correction in ``eps = ln V``); P is the
instantaneous pressure, kinetic part included. Positions are scaled by ``exp(d eps / D)`` and
velocities by ``exp(-d eps / D)``. It samples the isothermal-isobaric ensemble (an ideal gas of
N particles: ``<V> = (N + 1) kT / P0``, tested); with ``noise=False`` it is Berendsen's weak
coupling (velocities kept), which reaches the right mean density but suppresses the volume
fluctuations.

All worlds share one box (a scene has one), so the worlds are replicas of one state point: the
pressure is their mean and ``V`` their total volume, which is stochastic cell rescaling of the
union of the B worlds; one world's volume then fluctuates 1/B as much as an N-particle NPT
system's (take ``num_worlds=1`` for a compressibility from volume fluctuations). Units: the
scene's (LJ reduced units in the tests: pressure in epsilon / sigma^3, ``tau`` in
sigma sqrt(m / epsilon), ``kappa`` in sigma^3 / epsilon), k_B = 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch

from . import observables

if TYPE_CHECKING:
    from .simulation import Simulation


@dataclass
class StochasticCellRescaling:
    """Isotropic NPT by stochastic cell rescaling (``noise=False``: Berendsen's barostat).

    Args:
        pressure: target pressure P0.
        temperature: the thermostat's target temperature (the noise and ``kT / V`` terms).
        tau: coupling time (scene time units); at least a few blocks.
        compressibility: the isothermal compressibility kappa used for the coupling strength
            (only the rate of approach depends on it; the LJ liquid near rho 0.75, T 1 has about 0.2).
        every: steps per block (the box moves once per block).
        noise: the stochastic term (stochastic cell rescaling); False: Berendsen.
        seed: the noise's seed (its own ``torch.Generator``; the run is reproducible).
        max_strain: the largest change of ``ln V`` in one block (a guard against a far-off start;
            a block that hits it is counted in ``clamped``).
        removed: degrees of freedom taken out of the kinetic temperature in the pressure
            (:func:`rdpe_torch.observables.pressure`): 0 (the raw kinetic energy) under
            ``Langevin``, whose centre-of-mass momentum is not conserved; D (3) under a thermostat
            that conserves it (``VelocityRescale``, ``NoseHooverChain``).
    """

    pressure: float
    temperature: float
    tau: float = 1.0
    compressibility: float = 0.2
    every: int = 10
    noise: bool = True
    seed: int = 0
    max_strain: float = 0.1
    removed: int = 0
    clamped: int = field(default=0, init=False)
    _generator: torch.Generator | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        for name in ("pressure", "temperature", "tau", "compressibility", "max_strain"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"{name}: expected a finite number, got {value!r}")
        for name in ("temperature", "tau", "compressibility", "max_strain"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected a positive number, got {getattr(self, name)}")
        if not (isinstance(self.every, int) and self.every >= 1):
            raise ValueError(f"every: expected a positive int, got {self.every!r}")
        if not (isinstance(self.removed, int) and self.removed >= 0):
            raise ValueError(f"removed: expected a non-negative int, got {self.removed!r}")

    def _normal(self) -> float:
        if self._generator is None:
            self._generator = torch.Generator().manual_seed(self.seed)
        return float(torch.randn((), generator=self._generator, dtype=torch.float64))

    def strain(self, pressure: float, volume: float, block: float) -> float:
        """The change of ``ln V`` over one block of length ``block`` at the measured ``pressure``
        (the replicas' mean) and total ``volume``; positive expands the box."""
        kappa, tau, kt = self.compressibility, self.tau, self.temperature
        drift = -(kappa / tau) * (self.pressure - pressure) * block
        if not self.noise:
            return drift
        return drift + math.sqrt(2.0 * kt * kappa * block / (volume * tau)) * self._normal()

    def check(self, sim: "Simulation") -> None:
        """Raise a ``ValueError`` if ``sim`` cannot be barostatted (an open axis, grid fields)."""
        if not all(sim.scene.periodic):
            raise ValueError(f"sim: a barostat needs a fully periodic box, got periodic {sim.scene.periodic}")
        if sim.scene.fields:
            raise ValueError("sim: a barostat cannot move the box of a scene with grid fields")

    def step(self, sim: "Simulation") -> dict[str, float]:
        """One block: ``every`` steps, then the box moves. Returns the block's ``pressure`` (the
        replicas' mean, before the move), ``volume`` (of one box, after) and ``density``."""
        self.check(sim)
        sim.run(self.every)
        state = sim.state
        p = float(observables.pressure(sim, removed=self.removed).mean())
        d = sim.scene.dim
        v = observables.volume(sim)
        eps = self.strain(p, v * sim.num_worlds, self.every * sim.dt)
        if abs(eps) > self.max_strain:
            eps = math.copysign(self.max_strain, eps)
            self.clamped += 1
        scale = math.exp(eps / d)
        centre = [(lo + hi) / 2 for lo, hi in zip(sim.scene.lower, sim.scene.upper)]
        half = [scale * (hi - lo) / 2 for lo, hi in zip(sim.scene.lower, sim.scene.upper)]
        sim.set_box(([c - h for c, h in zip(centre, half)], [c + h for c, h in zip(centre, half)]))
        if self.noise:
            sim.state = sim.state.replace(vel=state.vel / scale)
        v = observables.volume(sim)
        count = float(sim.state.alive_mask().sum()) / sim.num_worlds
        return {"pressure": p, "volume": v, "density": count / v}

    def run(self, sim: "Simulation", steps: int) -> list[dict[str, float]]:
        """``steps`` steps (whole blocks, rounded up) under the barostat; the blocks' records."""
        return [self.step(sim) for _ in range(-(-int(steps) // self.every))]
