"""Observables of molecular simulation, per world, on the engine's own pair terms.

Every function returns one value per world (``[B]``, or ``[B, ...]``) and reads the
simulation's own neighbor lists (:meth:`Simulation.geometry`) and the conservative rules' own
energy terms (:meth:`Rule.potential_terms`), so a new conservative pair rule gets its pressure
without code here. Units: unit masses, k_B = 1 (temperatures are energies), lengths and times
in scene units (reduced LJ units when sigma = epsilon = m = 1).

* :func:`kinetic_energy`, :func:`degrees_of_freedom`, :func:`temperature` (``T = 2 K / N_f``,
  ``N_f = D N - removed``: ``removed = D`` for a periodic system whose centre-of-mass momentum
  is removed and conserved, 0 under a Langevin thermostat);
* :func:`potential_energy` (the conservative rules' potential, ``Simulation.energy``);
* :func:`virial`, :func:`pressure`, :func:`pressure_tensor`: ``P = (N T + W / D) / V`` with
  ``W = sum_{i<j} r_ij . F_ij``, ``r_ij = x_i - x_j`` and ``F_ij`` the force on i from j, from
  the gradient of each pair's energy with respect to its displacement (exact for any pair
  potential; positive W repels). The kinetic part uses the kinetic temperature (LAMMPS's
  convention, so that its average is ``rho T`` whatever ``removed``);
* :func:`rdf` (g(r)), :func:`msd` and :func:`diffusion_coefficient`;
* :func:`lj_tail` (long-range corrections of a truncated LJ potential), :func:`lj_energy_at`,
  :func:`pair_count`.

Differentiable: :func:`kinetic_energy`, :func:`temperature`, :func:`potential_energy`,
:func:`virial`, :func:`pressure`, :func:`pressure_tensor` and :func:`msd` keep the autograd graph
of positions and velocities (``SimModule`` losses); :func:`rdf` is a histogram (no gradient).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Sequence

import torch
from torch import Tensor

from .pairwise.backends import pair_inputs
from .pairwise.terms import resolve_terms
from .pairwise.torch_pairs import DenseLayout, evaluate_dense
from .program import collect_terms
from .rules import thermostats
from .state import ParticleState

if TYPE_CHECKING:
    from .simulation import Simulation

__all__ = ["degrees_of_freedom", "diffusion_coefficient", "kinetic_energy", "lj_energy_at", "lj_tail", "msd",
           "pair_count", "potential_energy", "pressure", "pressure_tensor", "rdf", "temperature", "thermo", "virial", "volume"]


def _state(sim: "Simulation", state: ParticleState | None) -> ParticleState:
    return sim.state if state is None else state


# ----------------------------------------------------------------------------- kinetic
def kinetic_energy(state: ParticleState) -> Tensor:
    """``[B]`` kinetic energy ``sum_i v_i^2 / 2`` of the alive particles (unit masses)."""
    v2 = (state.vel * state.vel).sum(-1)
    return 0.5 * torch.where(state.alive_mask(), v2, 0.0).sum(1)


def degrees_of_freedom(state: ParticleState, removed: int | None = None) -> Tensor:
    """``[B]`` ``N_f = D * N_alive - removed`` (default ``removed = D``, the centre-of-mass momentum)."""
    if removed is not None and not (isinstance(removed, int) and not isinstance(removed, bool) and removed >= 0):
        raise ValueError(f"removed: expected None or a non-negative int, got {removed!r}")
    return thermostats.degrees_of_freedom(state.alive_mask(), state.pos.shape[-1], removed, state.pos.dtype)


def temperature(state: ParticleState, removed: int | None = None) -> Tensor:
    """``[B]`` kinetic temperature ``2 K / N_f`` (energy units; see :func:`degrees_of_freedom`)."""
    return 2 * kinetic_energy(state) / degrees_of_freedom(state, removed)


# ----------------------------------------------------------------------------- potential and virial
def potential_energy(sim: "Simulation", state: ParticleState | None = None) -> Tensor:
    """``[B]`` potential energy of the simulation's conservative rules (as ``Simulation.energy``).
    Note ``LennardJones`` shifts its energy to 0 at the cutoff: see :func:`lj_energy_at` and
    :func:`pair_count` for the truncated, unshifted value."""
    return sim.energy(_state(sim, state))["potential"]


def volume(sim: "Simulation") -> float:
    """The box volume (area in 2D)."""
    return math.prod(sim.scene.lengths)


def _pair_energy_terms(sim: "Simulation"):
    """The conservative rules' potential terms; a conservative rule without pair terms (an
    external potential) has no virial in a periodic box, so it is an error here."""
    terms = []
    for i, rule in enumerate(sim.rules):
        if not rule.conservative:
            continue
        found = collect_terms(sim.rules, potential=True, only=[i])
        if not found:
            raise ValueError(f"virial: rules[{i}] ({rule.label}) is conservative without pair energy terms "
                             f"(an external or bonded potential); its virial is not defined here")
        terms.extend(found)
    return resolve_terms(terms, sim.inputs)


def _pair_gradient(sim: "Simulation", state: ParticleState) -> tuple[Tensor, Tensor, Tensor]:
    """``(disp [B, N, K, D], dE/d disp [B, N, K, D], pair energy sum [B])`` over the full lists."""
    terms = _pair_energy_terms(sim)
    geometry = sim.geometry(state)
    if geometry is None:
        zero = state.pos.new_zeros(state.pos.shape[0])
        empty = state.pos.new_zeros(*state.pos.shape[:2], 0, state.pos.shape[2])
        return empty, empty, zero
    disp = geometry.disp
    graph = torch.is_grad_enabled() and disp.requires_grad
    if not graph:
        disp = disp.detach().requires_grad_(True)
    with torch.enable_grad():
        dist2 = (disp * disp).sum(-1, keepdim=True)
        sums = evaluate_dense(terms, DenseLayout(geometry.index), geometry.valid[..., None], disp, dist2,
                              pair_inputs(state))
        energy = sum(v.reshape(v.shape[0], -1).sum(1) for v in sums.values()) if sums else disp.new_zeros(disp.shape[0])
        (grad,) = torch.autograd.grad(energy.sum(), disp, create_graph=graph, allow_unused=True)
    if grad is None:
        grad = torch.zeros_like(disp)
    if not graph:
        disp, grad, energy = disp.detach(), grad.detach(), energy.detach()
    return disp, grad, 0.5 * energy


def _periodic(sim: "Simulation", what: str) -> None:
    if not all(sim.scene.periodic):
        raise ValueError(f"{what}: needs a box periodic on every axis (periodic={sim.scene.periodic}); walls would "
                         f"add their own virial")


def virial(sim: "Simulation", state: ParticleState | None = None) -> Tensor:
    """``[B, D, D]`` pair virial tensor ``W_ab = sum_{i<j} r_ij,a F_ij,b`` (its trace is the
    scalar virial ``W``; positive for repulsion), from the conservative rules' pair energies on
    the simulation's own neighbor lists."""
    state = _state(sim, state)
    disp, grad, _ = _pair_gradient(sim, state)
    # r_ij = -disp and F_ij = -dE/dx_i = +dE/d disp, counted twice over the full lists
    return -0.5 * torch.einsum("bnka,bnkc->bac", disp, grad)


def pressure_tensor(sim: "Simulation", state: ParticleState | None = None, removed: int | None = None) -> Tensor:
    """``[B, D, D]`` pressure tensor ``(kappa sum_i v_i,a v_i,b + W_ab) / V``, ``kappa = D N / N_f``
    (so that its trace over D is :func:`pressure`). Needs a fully periodic box."""
    _periodic(sim, "pressure_tensor")
    state = _state(sim, state)
    v = torch.where(state.alive_mask()[..., None], state.vel, 0.0)
    d = v.shape[-1]
    kappa = d * state.alive_mask().sum(1).to(v.dtype) / degrees_of_freedom(state, removed)
    kinetic = torch.einsum("bna,bnc->bac", v, v) * kappa[:, None, None]
    return (kinetic + virial(sim, state)) / volume(sim)


def pressure(sim: "Simulation", state: ParticleState | None = None, removed: int | None = None) -> Tensor:
    """``[B]`` virial pressure ``(N T + W / D) / V`` (T the kinetic temperature with ``removed``
    degrees of freedom taken out, W the trace of :func:`virial`). Needs a fully periodic box."""
    _periodic(sim, "pressure")
    state = _state(sim, state)
    d = state.pos.shape[-1]
    count = state.alive_mask().sum(1).to(state.pos.dtype)
    w = torch.diagonal(virial(sim, state), dim1=1, dim2=2).sum(-1)
    return (count * temperature(state, removed) + w / d) / volume(sim)


def thermo(sim: "Simulation", state: ParticleState | None = None, removed: int | None = None) -> dict[str, Tensor]:
    """The usual thermodynamic readout in one pass over the lists, each ``[B]``: ``kinetic``,
    ``temperature``, ``potential`` (the conservative rules' pair energy, as
    :func:`potential_energy` for pair rules), ``virial`` (trace of :func:`virial`) and
    ``pressure`` (as :func:`pressure`; needs a fully periodic box)."""
    _periodic(sim, "thermo")
    state = _state(sim, state)
    disp, grad, energy = _pair_gradient(sim, state)
    w = -0.5 * (disp * grad).sum((1, 2, 3))
    temp = temperature(state, removed)
    count = state.alive_mask().sum(1).to(state.pos.dtype)
    d = state.pos.shape[-1]
    return {"kinetic": kinetic_energy(state), "temperature": temp, "potential": energy, "virial": w,
            "pressure": (count * temp + w / d) / volume(sim)}


def pair_count(sim: "Simulation", radius: float, state: ParticleState | None = None) -> Tensor:
    """``[B]`` number of pairs (i < j) closer than ``radius`` (at most the search radius)."""
    return sim.neighbor_count(_state(sim, state), radius).sum(1) / 2


# ----------------------------------------------------------------------------- structure and transport
def rdf(sim: "Simulation", state: ParticleState | None = None, r_max: float | None = None, bins: int = 100
        ) -> tuple[Tensor, Tensor]:
    """The radial distribution function g(r) per world from the simulation's neighbor lists.

    Returns ``(r [bins], g [B, bins])``: bin centres and ``g = n(r) / (N rho V_shell(r))``,
    ``n(r)`` the pairs in the shell counted from both ends, ``rho = N / V`` (N alive). ``r_max``
    is at most the search radius (default that radius). Average ``g`` over states for a smooth
    curve. A histogram: no gradient.
    """
    state = _state(sim, state)
    if sim.search is None:
        raise ValueError("rdf: the scene has no neighbor rules (no lists to count pairs in)")
    r_max = sim.search.radius if r_max is None else float(r_max)
    if not 0 < r_max <= sim.search.radius + 1e-12:
        raise ValueError(f"r_max: expected a radius in (0, {sim.search.radius}] (the search radius), got {r_max}")
    if not (isinstance(bins, int) and bins >= 1):
        raise ValueError(f"bins: expected a positive int, got {bins!r}")
    geometry = sim.geometry(state)
    dist = geometry.dist2.detach().double().sqrt()
    b = dist.shape[0]
    index = torch.floor(dist / r_max * bins).long()
    keep = geometry.valid & (index < bins) & (dist > 0)
    world = torch.arange(b, device=dist.device).reshape(b, 1, 1).expand_as(index)
    counts = torch.zeros(b * bins, dtype=torch.float64, device=dist.device)
    counts.index_add_(0, (world * bins + index)[keep], torch.ones_like(dist)[keep])
    counts = counts.reshape(b, bins)
    edges = torch.linspace(0, r_max, bins + 1, dtype=torch.float64, device=dist.device)
    d = state.pos.shape[-1]
    shell = (math.pi * 4 / 3 if d == 3 else math.pi) * (edges[1:] ** d - edges[:-1] ** d)
    n = state.alive_mask().sum(1).to(torch.float64)
    rho = n / volume(sim)
    g = counts / (n * rho)[:, None].clamp(min=1e-300) / shell
    return 0.5 * (edges[1:] + edges[:-1]), g


def msd(frames: Tensor, lengths: Sequence[float] | None = None, periodic: Sequence[bool] | None = None,
        remove_drift: bool = True) -> Tensor:
    """``[T, B]`` mean squared displacement from the first frame of ``frames [T, B, N, D]``.

    Periodic axes (``periodic``, lengths ``lengths``; e.g. ``sim.scene.periodic`` and
    ``sim.scene.lengths``) are unwrapped by taking each frame-to-frame step to its minimum image,
    so frames must be close enough that no particle moves half a box between two of them.
    ``remove_drift`` subtracts each world's centre-of-mass displacement (a Langevin system's
    centre of mass diffuses).
    """
    if frames.dim() != 4:
        raise ValueError(f"frames: expected [T, B, N, D], got shape {tuple(frames.shape)}")
    steps = frames[1:] - frames[:-1]
    if periodic is not None and any(periodic):
        if lengths is None or len(lengths) != frames.shape[-1]:
            raise ValueError("lengths: the box lengths per axis are needed to unwrap periodic axes")
        box = torch.tensor([length if wraps else math.inf for length, wraps in zip(lengths, periodic)],
                           dtype=frames.dtype, device=frames.device)
        steps = torch.where(torch.isfinite(box), steps - box * torch.round(steps / torch.where(
            torch.isfinite(box), box, 1.0)), steps)
    moved = torch.cat([torch.zeros_like(frames[:1]), steps.cumsum(0)])
    if remove_drift:
        moved = moved - moved.mean(2, keepdim=True)
    return (moved * moved).sum(-1).mean(-1)


def diffusion_coefficient(values: Tensor, frame_dt: float, dim: int, start: float = 0.5) -> Tensor:
    """``[B]`` Einstein diffusion coefficient ``slope / (2 D)`` of a least-squares line through
    ``msd`` values ``[T, B]`` (frames ``frame_dt`` apart) from the fraction ``start`` of the run on."""
    t = torch.arange(values.shape[0], dtype=values.dtype, device=values.device) * frame_dt
    first = int(start * (values.shape[0] - 1))
    t, y = t[first:], values[first:]
    tc = t - t.mean()
    slope = (tc[:, None] * (y - y.mean(0))).sum(0) / (tc * tc).sum()
    return slope / (2 * dim)


# ----------------------------------------------------------------------------- Lennard-Jones helpers
def lj_energy_at(r: float, epsilon: float = 1.0, sigma: float = 1.0) -> float:
    """The full LJ pair energy ``4 eps ((s/r)^12 - (s/r)^6)``: at the cutoff it is the shift
    ``LennardJones`` subtracts, so ``U_truncated = U_engine + pair_count(rc) * lj_energy_at(rc)``."""
    s6 = (sigma / r) ** 6
    return 4 * epsilon * (s6 * s6 - s6)


def lj_tail(density: float | Tensor, cutoff: float, epsilon: float = 1.0, sigma: float = 1.0, dim: int = 3
            ) -> dict[str, float | Tensor]:
    """Standard long-range corrections of an LJ potential truncated at ``cutoff`` (g(r) = 1 beyond it).

    Returns ``{"energy": U_tail / N, "pressure": P_tail}``. 3D: ``U/N = (8/3) pi rho eps s^3
    ((1/3)(s/rc)^9 - (s/rc)^3)``, ``P = (16/3) pi rho^2 eps s^3 ((2/3)(s/rc)^9 - (s/rc)^3)``;
    2D: ``U/N = pi rho eps s^2 ((2/5)(s/rc)^10 - (s/rc)^4)``, ``P = 2 pi rho^2 eps s^2 ((6/5)(s/rc)^10
    - (3/2)(s/rc)^4)``. They apply to the truncated, unshifted potential (add them to
    :func:`lj_energy_at`-corrected energies and to the virial pressure); a shifted-force potential
    has no standard tail.
    """
    if dim not in (2, 3):
        raise ValueError(f"dim: expected 2 or 3, got {dim!r}")
    if not (cutoff > 0 and sigma > 0):
        raise ValueError(f"cutoff, sigma: expected positive numbers, got {cutoff} and {sigma}")
    x = sigma / cutoff
    rho = density
    if dim == 3:
        energy = (8 / 3) * math.pi * rho * epsilon * sigma ** 3 * (x ** 9 / 3 - x ** 3)
        press = (16 / 3) * math.pi * rho * rho * epsilon * sigma ** 3 * (2 * x ** 9 / 3 - x ** 3)
    else:
        energy = math.pi * rho * epsilon * sigma ** 2 * (0.4 * x ** 10 - x ** 4)
        press = 2 * math.pi * rho * rho * epsilon * sigma ** 2 * (1.2 * x ** 10 - 1.5 * x ** 4)
    return {"energy": energy, "pressure": press}
