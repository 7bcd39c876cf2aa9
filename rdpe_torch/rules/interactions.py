"""Pair interactions: collisions, softened n-body gravity, Lennard-Jones, SPH-like viscosity,
pressure and surface tension, magnetism, and the type x type interaction matrix (particle life).

Forces are per unit mass. Pair terms read the snapshot on both sides, so symmetric pair forces
(Collide, NBodyGravity, LennardJones, Magnetism, a symmetric matrix) conserve momentum.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from ..constants import constant
from .base import Scene, StepContext, _check_tensor, check_scalar
from .neighbor_base import NeighborRule


@dataclass(frozen=True, eq=False)
class Collide(NeighborRule):
    """Soft-sphere contacts between particles closer than ``radius``.

    For each approaching pair the relative normal velocity ``u`` is reflected with
    ``restitution`` (an impulse ``(1 + e) u / 2`` on each, equal masses), and overlap pushes the
    pair apart with an acceleration ``stiffness * (R - d)``. All contacts are resolved from the
    snapshot at once (rdpe applies them one after another, so its result depends on order, and
    its overlap push is a per-frame velocity kick; ``stiffness = 120`` matches it at 60 FPS).
    """

    radius: float | Tensor = 0.02
    restitution: float | Tensor = 0.8
    stiffness: float | Tensor = 120.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "restitution", self.restitution, scene, nonnegative=True)
        check_scalar(self, "stiffness", self.stiffness, scene, nonnegative=True)

    def fused_terms(self):
        return [("collision", self.radius)]

    def apply(self, ctx: StepContext) -> None:
        summed = ctx.fused("collision")
        if summed is not None:
            impulse, overlap = summed
            ctx.vel = ctx.vel + impulse * ((1 + ctx.scalar(self.restitution)) * 0.5)
            ctx.accelerate(overlap * ctx.scalar(self.stiffness))
            return
        p = ctx.pairs(self.radius)
        contact = p.dist > 1e-4
        if p.prefers_sparse:  # contacts are a few percent of the slots: work on the edges
            e = p.sparse(where=contact)
            away = -e.unit
            approach = ((e.neighbor(ctx.state.vel) - e.own(ctx.state.vel)) * away).sum(-1)
            impulse = away * (torch.clamp(approach, min=0.0) * (1 + e.per_edge(self.restitution)) * 0.5)[:, None]
            overlap = away * (e.per_edge(self.radius) - e.dist)[:, None]
            ctx.vel = ctx.vel + e.sum(impulse)
            ctx.accelerate(e.sum(overlap) * ctx.scalar(self.stiffness))
            return
        away = -p.unit
        approach = ((p.vel - ctx.state.vel[:, :, None, :]) * away).sum(-1)
        impulse = away * (torch.clamp(approach, min=0.0) * (1 + ctx.scalar(self.restitution)) * 0.5)[..., None]
        overlap = away * (ctx.scalar(self.radius) - p.dist)[..., None]
        ctx.vel = ctx.vel + p.sum(impulse, where=contact)
        ctx.accelerate(p.sum(overlap, where=contact) * ctx.scalar(self.stiffness))


@dataclass(frozen=True, eq=False)
class NBodyGravity(NeighborRule):
    """Softened gravity between particles within ``radius``: ``|a| = strength / (d^2 + softening^2)``.

    Conservative, with the pair potential ``(strength / eps) (atan(d / eps) - atan(R / eps))``.
    ``smooth``: shifted force ``g(d) - g(R)`` (continuous at the radius), with its potential.
    """

    strength: float | Tensor = 0.001
    softening: float | Tensor = 0.01
    radius: float | Tensor = 0.2
    smooth: bool = False
    conservative = True

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)
        check_scalar(self, "softening", self.softening, scene, positive=True)

    def acceleration(self, ctx: StepContext) -> Tensor:
        p = ctx.pairs(self.radius)
        eps = ctx.scalar(self.softening)
        k = ctx.scalar(self.strength)
        mag = k / (p.dist2 + eps * eps)
        if self.smooth:
            r = ctx.scalar(self.radius)
            mag = mag - k / (r * r + eps * eps)
        return p.radial_sum(mag)

    def potential(self, ctx: StepContext) -> Tensor:
        p = ctx.pairs(self.radius)
        eps = ctx.param(self.softening)
        k = ctx.scalar(self.strength)
        r = ctx.param(self.radius)
        pair = (k / eps) * (torch.atan(p.dist / eps) - torch.atan(r / eps))
        if self.smooth:
            pair = pair - (p.dist - r) * k / (r * r + eps * eps)
        return 0.5 * p.sum(pair).sum(1)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(self.acceleration(ctx))


@dataclass(frozen=True, eq=False)
class LennardJones(NeighborRule):
    """Lennard-Jones pairs within ``cutoff``: ``F(d) = 24 eps / d * (2 (s/d)^12 - (s/d)^6)``, positive repels.

    Guard against overlap (a documented choice, not a silent explosion): the force is evaluated
    at ``max(d, min_distance * sigma)`` (default 0.5 sigma, where F is already ~1.6e5 eps/sigma),
    and ``max_force``, if given, caps ``|F|``. The potential ``4 eps ((s/d)^12 - (s/d)^6)`` is
    shifted to 0 at the cutoff (energy bookkeeping only; the force is not shifted).
    ``smooth``: the shifted-force form ``F(d) - F(rc)``, continuous at the cutoff, with its
    potential ``U(d) - U(rc) + (d - rc) F(rc)``.
    """

    epsilon: float | Tensor = 1.0
    sigma: float | Tensor = 0.04
    cutoff: float | Tensor = 0.1
    max_force: float | None = None
    min_distance: float = 0.5
    smooth: bool = False
    conservative = True

    def neighbor_radius(self) -> float | Tensor:
        return self.cutoff

    def validate(self, scene: Scene) -> None:
        check_scalar(self, "cutoff", self.cutoff, scene, positive=True)
        check_scalar(self, "epsilon", self.epsilon, scene, nonnegative=True)
        check_scalar(self, "sigma", self.sigma, scene, positive=True)
        if self.max_force is not None and not (isinstance(self.max_force, (int, float)) and self.max_force > 0):
            raise ValueError(f"LennardJones.max_force: expected None or a positive number, got {self.max_force!r}")
        if not (isinstance(self.min_distance, (int, float)) and 0 < self.min_distance < 1):
            raise ValueError(f"LennardJones.min_distance: expected a fraction of sigma in (0, 1), got {self.min_distance!r}")

    def _lj(self, ctx: StepContext):
        p = ctx.pairs(self.cutoff)
        sigma = ctx.scalar(self.sigma)
        floor = self.min_distance * sigma
        d = torch.maximum(p.dist, floor if isinstance(floor, Tensor) else constant(float(floor), ctx.dtype, ctx.device))
        s6 = (sigma / d) ** 6
        return p, d, s6

    def _force_at_cutoff(self, ctx: StepContext):
        rc = ctx.scalar(self.cutoff)
        sc6 = (ctx.scalar(self.sigma) / rc) ** 6
        eps = ctx.scalar(self.epsilon)
        return 24 * eps / rc * (2 * sc6 * sc6 - sc6), 4 * eps * (sc6 * sc6 - sc6)

    def acceleration(self, ctx: StepContext) -> Tensor:
        p, d, s6 = self._lj(ctx)
        force = 24 * ctx.scalar(self.epsilon) / d * (2 * s6 * s6 - s6)
        if self.smooth:
            force = force - self._force_at_cutoff(ctx)[0]
        if self.max_force is not None:
            force = force.clamp(-self.max_force, self.max_force)
        return -p.radial_sum(force)

    def potential(self, ctx: StepContext) -> Tensor:
        p, d, s6 = self._lj(ctx)
        eps = ctx.scalar(self.epsilon)
        force_rc, energy_rc = self._force_at_cutoff(ctx)
        pair = 4 * eps * (s6 * s6 - s6) - energy_rc
        if self.smooth:
            pair = pair + (d - ctx.scalar(self.cutoff)) * force_rc
        return 0.5 * p.sum(pair).sum(1)

    def apply(self, ctx: StepContext) -> None:
        ctx.accelerate(self.acceleration(ctx))


@dataclass(frozen=True, eq=False)
class Viscosity(NeighborRule):
    """Relax toward the neighbors' weighted mean velocity (weights ``1 - d/R``) at rate ``strength``."""

    radius: float | Tensor = 0.1
    strength: float | Tensor = 1.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene, nonnegative=True)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        w = 1 - p.dist / ctx.scalar(self.radius)
        total = p.sum(w)
        mean = p.weighted_sum(p.vel, w) / torch.where(total > 0, total, 1.0)[..., None]
        blend = (ctx.param(self.strength) * ctx.dt).clamp(0, 1)
        ctx.vel = ctx.vel + torch.where((total > 0)[..., None], (mean - ctx.state.vel) * blend, 0.0)


@dataclass(frozen=True, eq=False)
class Pressure(NeighborRule):
    """SPH-like pressure (rdpe's law): density ``rho = sum(1 - d/R)``; above ``target_density``
    the particle is pushed along ``strength * sum(dir_away * (1 - d/R))`` scaled by ``rho - rho0``."""

    radius: float | Tensor = 0.1
    strength: float | Tensor = 1.0
    target_density: float | Tensor = 1.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)
        check_scalar(self, "target_density", self.target_density, scene, nonnegative=True)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        near = p.dist > 1e-3
        w = 1 - p.dist / ctx.scalar(self.radius)
        density = p.sum(w, where=near)
        push = -p.radial_sum(w, where=near) * ctx.scalar(self.strength)
        excess = (density - ctx.scalar(self.target_density, 2)).clamp(min=0)
        ctx.accelerate(push * excess[..., None])


@dataclass(frozen=True, eq=False)
class SurfaceTension(NeighborRule):
    """Particles with fewer than ``threshold`` neighbors (a surface) are pulled toward their
    neighbors' centroid with ``strength * (threshold - count) / threshold``."""

    radius: float | Tensor = 0.1
    strength: float | Tensor = 1.0
    threshold: float | Tensor = 10.0

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)
        check_scalar(self, "threshold", self.threshold, scene, positive=True)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        count = p.count()
        thr = ctx.scalar(self.threshold, 2)
        centroid = p.weighted_sum(p.disp) / count.clamp(min=1)[..., None]
        norm = torch.sqrt((centroid * centroid).sum(-1))
        surface = (count > 0) & (count < thr) & (norm > 1e-3)
        unit = centroid / torch.where(surface, norm, 1.0)[..., None]
        gain = torch.where(surface, (thr - count) / thr * ctx.scalar(self.strength, 2), 0.0)
        ctx.accelerate(unit * gain[..., None])


@dataclass(frozen=True, eq=False)
class Magnetism(NeighborRule):
    """Type-signed push within ``radius``: like types repel and unlike attract when ``same_repel``
    (the reverse otherwise), with ``strength * (1 - d/R)``."""

    radius: float | Tensor = 0.1
    strength: float | Tensor = 1.0
    same_repel: bool = True

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_scalar(self, "strength", self.strength, scene)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        types = ctx.state.type
        same = p.gather(types) == types[..., None]
        sign = (2.0 * same.to(ctx.dtype) - 1.0) * (1.0 if self.same_repel else -1.0)
        w = sign * (1 - p.dist / ctx.scalar(self.radius))
        ctx.accelerate(-p.radial_sum(w, where=p.dist > 1e-3) * ctx.scalar(self.strength))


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
    core_strength: float | Tensor = 1.0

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

    def prepare(self, scene: Scene) -> "InteractionMatrix":
        changes = {name: getattr(self, name).to(device=scene.device, dtype=scene.dtype) for name in self._converted}
        return dataclasses.replace(self, **changes) if changes else self

    @property
    def num_types(self) -> int:
        return self.strength.shape[-1]

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def neighbor_radius(self) -> float | Tensor:
        return self.radius if not isinstance(self.radius, Tensor) or self.radius.dim() < 2 else self.radius.max()

    def validate(self, scene: Scene) -> None:
        s = self.strength
        t = s.shape[-1]
        if s.dim() not in (2, 3) or s.shape[-2] != t or (s.dim() == 3 and s.shape[0] != scene.num_worlds):
            raise ValueError(f"InteractionMatrix.strength: expected [T, T] or [B, T, T], got {tuple(s.shape)}")
        _check_tensor("InteractionMatrix.strength", s, scene)
        if isinstance(self.radius, Tensor) and self.radius.dim() == 2:
            if self.radius.shape != (t, t):
                raise ValueError(f"InteractionMatrix.radius: expected a number or [T, T] = ({t}, {t}), got {tuple(self.radius.shape)}")
            _check_tensor("InteractionMatrix.radius", self.radius, scene)
        else:
            check_scalar(self, "radius", self.radius, scene, positive=True)
        if self.kernel not in ("rdpe", "particle_life"):
            raise ValueError(f"InteractionMatrix.kernel: expected 'rdpe' or 'particle_life', got {self.kernel!r}")
        if not 0 < self.core < 1:
            raise ValueError(f"InteractionMatrix.core: expected a fraction in (0, 1), got {self.core}")
        if scene.num_types is not None and scene.num_types > t:
            raise ValueError(f"InteractionMatrix.strength: {t} types, but the scene has type ids up to {scene.num_types - 1}")

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.neighbor_radius())
        types = ctx.state.type
        t = self.num_types
        pair_type = types[..., None] * t + p.gather(types)  # [B, N, K]
        strength = self.strength
        if strength.dim() == 3:
            flat = strength.reshape(strength.shape[0], 1, t * t).expand(-1, types.shape[1], -1)
            s = torch.gather(flat, 2, pair_type)
        else:
            s = strength.reshape(-1).index_select(0, pair_type.reshape(-1)).reshape(pair_type.shape)
        if isinstance(self.radius, Tensor) and self.radius.dim() == 2:
            r = self.radius.reshape(-1).index_select(0, pair_type.reshape(-1)).reshape(pair_type.shape)
        else:
            r = ctx.scalar(self.radius)
        x = p.dist / r
        within = (x < 1) & (p.dist > 1e-3)
        if self.kernel == "rdpe":
            mag = s * (1 - x) ** 2
        else:
            beta = self.core
            repel = ctx.scalar(self.core_strength) * (x / beta - 1)
            mag = torch.where(x < beta, repel, s * (1 - (2 * x - 1 - beta).abs() / (1 - beta)))
        ctx.accelerate(p.radial_sum(mag, where=within))
