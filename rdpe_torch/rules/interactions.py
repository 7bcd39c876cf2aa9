"""Pair interactions: collisions, softened n-body gravity, Lennard-Jones, SPH-like viscosity,
pressure and surface tension, magnetism, and the type x type interaction matrix (particle life).

Forces are per unit mass. Pair terms read the snapshot on both sides, so symmetric pair forces
(Collide, NBodyGravity, LennardJones, Magnetism, a symmetric matrix) conserve momentum.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from ..expr.ops import absolute, as_float, atan, dot, maximum, where
from ..pairwise.potentials import CutoffMode, PairPotential
from ..pairwise.terms import PairTerm, Table
from .base import NeighborRule, PotentialRule
from .checks import check_scalar, check_tensor, scalar
from .context import StepContext
from .flocking import beyond_contact, beyond_touch, fading_crowding, offset


# ----------------------------------------------------------------------------- Collide
def contact_impulse(p):
    """``-unit * max(0, (v_j - v_i) . -unit)``: the approaching part of the relative velocity."""
    away = -p.unit
    approach = dot(p.vel_j - p.vel_i, away)
    return away * maximum(approach, 0.0)


def contact_overlap(p):
    """``-unit * (R - d)``: how far the pair overlaps, pointing away from the neighbor."""
    return -p.unit * (p.radius - p.dist)


@dataclass(frozen=True, eq=False)
class Collide(NeighborRule):
    """Soft-sphere contacts between particles closer than ``radius``.

    For each approaching pair the relative normal velocity ``u`` is reflected with
    ``restitution`` (an impulse ``(1 + e) u / 2`` on each, equal masses), and overlap pushes the
    pair apart with an acceleration ``stiffness * (R - d)``. All contacts are resolved from the
    snapshot at once (rdpe applies them one after another, so its result depends on order, and
    its overlap push is a per-frame velocity kick; ``stiffness = 120`` matches it at 60 FPS).
    """

    dissipative = True

    radius: float | Tensor = scalar(0.02, "positive")
    restitution: float | Tensor = scalar(0.8, "nonnegative")
    stiffness: float | Tensor = scalar(120.0, "nonnegative")

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return (PairTerm("impulse", contact_impulse, self.radius, where=beyond_contact),
                PairTerm("overlap", contact_overlap, self.radius, where=beyond_contact))

    def apply(self, ctx: StepContext) -> None:
        sums = ctx.sums()
        ctx.vel = ctx.vel + sums["impulse"] * ((1 + ctx.scalar(self.restitution)) * 0.5)
        ctx.accelerate(sums["overlap"] * ctx.scalar(self.stiffness))


# ----------------------------------------------------------------------------- NBodyGravity
def gravity_energy(p, strength, softening):
    """``(k / eps) atan(d / eps)``: its slope ``k / (d^2 + eps^2)`` pulls toward the neighbor."""
    return (strength / softening) * atan(p.dist / softening)


def _cutoff_mode(rule, mode: str, smooth: bool) -> None:
    """``smooth=True`` (the older spelling) as ``mode="force_shift"``, with a DeprecationWarning."""
    if not smooth:
        return
    if mode not in ("shift", "force_shift"):
        raise ValueError(f"{type(rule).__name__}.smooth: smooth=True means mode='force_shift'; it contradicts "
                         f"mode={mode!r} (give mode only)")
    warnings.warn(f"{type(rule).__name__}(smooth=True) is mode='force_shift' (one cutoff mode for every potential)",
                  DeprecationWarning, stacklevel=4)
    object.__setattr__(rule, "mode", "force_shift")
    object.__setattr__(rule, "smooth", False)


@dataclass(frozen=True, eq=False)
class NBodyGravity(PotentialRule):
    """Softened gravity between particles within ``radius``: ``|a| = strength / (d^2 + softening^2)``.

    The pair potential is ``(strength / eps) atan(d / eps)``; ``mode`` is the cutoff mode
    (:mod:`rdpe_torch.pairwise.potentials`): ``"shift"`` (default, 0 at the radius),
    ``"force_shift"`` (the force ``g(d) - g(R)``, continuous at the radius) or ``"none"``.
    ``smooth=True`` is the older spelling of ``mode="force_shift"``.
    """

    strength: float | Tensor = scalar(0.001)
    softening: float | Tensor = scalar(0.01, "positive")
    radius: float | Tensor = scalar(0.2, "positive")
    mode: CutoffMode = "shift"
    smooth: bool = False

    def __post_init__(self) -> None:
        _cutoff_mode(self, self.mode, self.smooth)

    def potentials(self) -> tuple[PairPotential, ...]:
        return (PairPotential("pull", gravity_energy, self.radius,
                              {"strength": self.strength, "softening": self.softening}, mode=self.mode),)


# ----------------------------------------------------------------------------- Lennard-Jones
def lj_energy(p, epsilon, sigma):
    """``4 eps ((s/d)^12 - (s/d)^6)``."""
    s6 = (sigma / p.dist) ** 6
    return 4 * epsilon * (s6 * s6 - s6)


def lj_floor(epsilon, sigma, min_distance):
    """The overlap guard's distance, ``min_distance * sigma``."""
    return sigma * min_distance


@dataclass(frozen=True, eq=False)
class LennardJones(PotentialRule):
    """Lennard-Jones pairs within ``cutoff``: ``U(d) = 4 eps ((s/d)^12 - (s/d)^6)``.

    The force ``-U'(d) = 24 eps / d (2 (s/d)^12 - (s/d)^6)`` (positive repels) is derived from
    ``U``. ``mode`` is the cutoff mode (:mod:`rdpe_torch.pairwise.potentials`): ``"shift"``
    (default: the energy is 0 at the cutoff, the force is not shifted), ``"force_shift"`` (energy
    and force continuous at the cutoff) or ``"none"`` (truncated; see
    :func:`rdpe_torch.observables.lj_tail` for the long-range corrections). ``smooth=True`` is the
    older spelling of ``mode="force_shift"``.

    Guards against overlap (each breaks energy conservation where it acts, a documented choice
    rather than a silent explosion): force and energy are evaluated at ``max(d, min_distance *
    sigma)`` (default 0.5 sigma, where the force is already ~1.6e5 eps/sigma), and
    ``max_force``, if given, caps ``|F|``.
    """

    epsilon: float | Tensor = scalar(1.0, "nonnegative")
    sigma: float | Tensor = scalar(0.04, "positive")
    cutoff: float | Tensor = scalar(0.1, "positive")
    max_force: float | None = None
    min_distance: float = 0.5
    mode: CutoffMode = "shift"
    smooth: bool = False

    def __post_init__(self) -> None:
        _cutoff_mode(self, self.mode, self.smooth)

    def validate(self, scene) -> None:
        super().validate(scene)
        if self.max_force is not None and not (isinstance(self.max_force, (int, float)) and self.max_force > 0):
            raise ValueError(f"LennardJones.max_force: expected None or a positive number, got {self.max_force!r}")
        if not (isinstance(self.min_distance, (int, float)) and 0 < self.min_distance < 1):
            raise ValueError(f"LennardJones.min_distance: expected a fraction of sigma in (0, 1), got {self.min_distance!r}")

    def potentials(self) -> tuple[PairPotential, ...]:
        return (PairPotential("push", lj_energy, self.cutoff, {"epsilon": self.epsilon, "sigma": self.sigma},
                              mode=self.mode, floor=lj_floor, guards={"min_distance": self.min_distance},
                              max_force=self.max_force),)


# ----------------------------------------------------------------------------- fluids
def fading(p):
    """``1 - d/R``: SPH-like weight, 1 at contact, 0 at the radius."""
    return 1 - p.dist / p.radius


def fading_velocity(p):
    return p.vel_j * (1 - p.dist / p.radius)


@dataclass(frozen=True, eq=False)
class Viscosity(NeighborRule):
    """Relax toward the neighbors' weighted mean velocity (weights ``1 - d/R``) at rate ``strength``."""

    dissipative = True

    radius: float | Tensor = scalar(0.1, "positive")
    strength: float | Tensor = scalar(1.0, "nonnegative")

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return PairTerm("weight", fading, self.radius), PairTerm("velocity", fading_velocity, self.radius)

    def apply(self, ctx: StepContext) -> None:
        sums = ctx.sums()
        total = sums["weight"]
        mean = sums["velocity"] / torch.where(total > 0, total, 1.0)[..., None]
        blend = (ctx.param(self.strength) * ctx.dt).clamp(0, 1)
        ctx.vel = ctx.vel + torch.where((total > 0)[..., None], (mean - ctx.state.vel) * blend, 0.0)


@dataclass(frozen=True, eq=False)
class Pressure(NeighborRule):
    """SPH-like pressure (rdpe's law): density ``rho = sum(1 - d/R)``; above ``target_density``
    the particle is pushed along ``strength * sum(dir_away * (1 - d/R))`` scaled by ``rho - rho0``
    (neighbors beyond 1e-3)."""

    radius: float | Tensor = scalar(0.1, "positive")
    strength: float | Tensor = scalar(1.0)
    target_density: float | Tensor = scalar(1.0, "nonnegative")

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return (PairTerm("density", fading, self.radius, where=beyond_touch),
                PairTerm("toward", fading_crowding, self.radius, where=beyond_touch))

    def apply(self, ctx: StepContext) -> None:
        sums = ctx.sums()
        push = -sums["toward"] * ctx.scalar(self.strength)
        excess = (sums["density"] - ctx.scalar(self.target_density, 2)).clamp(min=0)
        ctx.accelerate(push * excess[..., None])


@dataclass(frozen=True, eq=False)
class SurfaceTension(NeighborRule):
    """Particles with fewer than ``threshold`` neighbors (a surface) are pulled toward their
    neighbors' centroid with ``strength * (threshold - count) / threshold``."""

    radius: float | Tensor = scalar(0.1, "positive")
    strength: float | Tensor = scalar(1.0)
    threshold: float | Tensor = scalar(10.0, "positive")

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return PairTerm("offset", offset, self.radius), PairTerm("count", 1.0, self.radius)

    def apply(self, ctx: StepContext) -> None:
        sums = ctx.sums()
        count = sums["count"]
        thr = ctx.scalar(self.threshold, 2)
        centroid = sums["offset"] / count.clamp(min=1)[..., None]
        norm = torch.sqrt((centroid * centroid).sum(-1))
        surface = (count > 0) & (count < thr) & (norm > 1e-3)
        unit = centroid / torch.where(surface, norm, 1.0)[..., None]
        gain = torch.where(surface, (thr - count) / thr * ctx.scalar(self.strength, 2), 0.0)
        ctx.accelerate(unit * gain[..., None])


# ----------------------------------------------------------------------------- types
def magnetic_push(p, like_sign):
    """``unit * s (1 - d/R)``, ``s = like_sign`` for like types and ``-like_sign`` for unlike."""
    same = as_float(p.type_i == p.type_j)
    return p.unit * ((2 * same - 1) * like_sign * (1 - p.dist / p.radius))


@dataclass(frozen=True, eq=False)
class Magnetism(NeighborRule):
    """Type-signed push within ``radius``: like types repel and unlike attract when ``same_repel``
    (the reverse otherwise), with ``strength * (1 - d/R)``."""

    radius: float | Tensor = scalar(0.1, "positive")
    strength: float | Tensor = scalar(1.0)
    same_repel: bool = True

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def pair_terms(self) -> tuple[PairTerm, ...]:
        sign = 1.0 if self.same_repel else -1.0
        return (PairTerm("push", magnetic_push, self.radius, {"like_sign": sign}, where=beyond_touch),)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(-ctx.sums()["push"] * ctx.scalar(self.strength))


def rdpe_matrix_force(p, strength, core, core_strength):
    """``unit * s_ij (1 - d/r_ij)^2``."""
    return p.unit * (strength[p.type_i, p.type_j] * (1 - p.dist / p.radius) ** 2)


def particle_life_force(p, strength, core, core_strength):
    """With ``x = d / r_ij``: ``core_strength (x / core - 1)`` inside the core, else
    ``s_ij (1 - |2x - 1 - core| / (1 - core))``, along ``unit``."""
    x = p.dist / p.radius
    repel = core_strength * (x / core - 1)
    attract = strength[p.type_i, p.type_j] * (1 - absolute(2 * x - 1 - core) / (1 - core))
    return p.unit * where(x < core, repel, attract)


@dataclass(frozen=True, eq=False)
class InteractionMatrix(NeighborRule):
    """Type x type forces (particle life). Positive strength attracts, as rdpe documents (its code
    repels for positive strength).

    Args:
        strength: ``[T, T]`` (or ``[B, T, T]`` per world) strength of type i toward type j,
            a tensor or nested lists.
        radius: the interaction radius, a number or a ``[T, T]`` tensor.
        kernel: ``"rdpe"``: ``a = sum(dir_j * s_ij (1 - d/r_ij)^2)``. ``"particle_life"``: with
            ``x = d / r_ij``, a universal repulsive core ``core_strength * (x / core - 1)`` for
            ``x < core`` and ``s_ij (1 - |2x - 1 - core| / (1 - core))`` beyond.
        core, core_strength: the particle-life core (fraction of r, and its strength).
    """

    strength: Tensor | list = None  # type: ignore[assignment]
    radius: float | Tensor = 0.1
    kernel: Literal["rdpe", "particle_life"] = "rdpe"
    core: float = 0.3
    core_strength: float | Tensor = scalar(1.0)

    def __post_init__(self) -> None:
        if self.strength is None:
            raise ValueError("InteractionMatrix.strength: required, a [T, T] matrix")
        # nested lists become tensors that follow the scene (see prepare); user tensors must match it
        converted = []
        if not isinstance(self.strength, Tensor):
            object.__setattr__(self, "strength", torch.tensor(self.strength, dtype=torch.float64))
            converted.append("strength")
        if isinstance(self.radius, (list, tuple)):
            object.__setattr__(self, "radius", torch.tensor(self.radius, dtype=torch.float64))
            converted.append("radius")
        object.__setattr__(self, "_converted", tuple(converted))

    def prepare(self, scene) -> "InteractionMatrix":
        changes = {name: getattr(self, name).to(device=scene.device, dtype=scene.dtype) for name in self._converted}
        return dataclasses.replace(self, **changes) if changes else self

    @property
    def num_types(self) -> int:
        return self.strength.shape[-1]

    @property
    def matrix_radius(self) -> bool:
        return isinstance(self.radius, Tensor) and self.radius.dim() == 2

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def neighbor_radius(self) -> None:
        return None

    def validate(self, scene) -> None:
        super().validate(scene)
        s = self.strength
        t = s.shape[-1]
        if s.dim() not in (2, 3) or s.shape[-2] != t or (s.dim() == 3 and s.shape[0] != scene.num_worlds):
            raise ValueError(f"InteractionMatrix.strength: expected [T, T] or [B, T, T], got {tuple(s.shape)}")
        check_tensor("InteractionMatrix.strength", s, scene)
        if self.matrix_radius:
            if self.radius.shape != (t, t):
                raise ValueError(f"InteractionMatrix.radius: expected a number or [T, T] = ({t}, {t}), got {tuple(self.radius.shape)}")
            check_tensor("InteractionMatrix.radius", self.radius, scene)
            if not bool((self.radius > 0).all()):
                raise ValueError("InteractionMatrix.radius: expected positive radii")
        else:
            check_scalar(self, "radius", self.radius, scene, positive=True)
        if self.kernel not in ("rdpe", "particle_life"):
            raise ValueError(f"InteractionMatrix.kernel: expected 'rdpe' or 'particle_life', got {self.kernel!r}")
        if not 0 < self.core < 1:
            raise ValueError(f"InteractionMatrix.core: expected a fraction in (0, 1), got {self.core}")
        if scene.num_types is not None and scene.num_types > t:
            raise ValueError(f"InteractionMatrix.strength: {t} types, but the scene has type ids up to {scene.num_types - 1}")

    def pair_terms(self) -> tuple[PairTerm, ...]:
        radius = Table(self.radius) if self.matrix_radius else self.radius
        force = rdpe_matrix_force if self.kernel == "rdpe" else particle_life_force
        params = {"strength": Table(self.strength), "core": self.core, "core_strength": self.core_strength}
        return (PairTerm("force", force, radius, params, where=beyond_touch),)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(ctx.sums()["force"])
