"""The rule model: ``Rule``, ``NeighborRule`` and ``PotentialRule``.

A step runs in two stages. In the **velocity stage** every rule's :meth:`Rule.apply` runs in the
order the user gave, each reading the start-of-step snapshot (``ctx.state``) and changing the
running velocity ``ctx.vel`` (or channels). Then positions advance, ``x += v dt``. In the
**position stage** every rule's :meth:`Rule.constrain` runs, again in the given order: this is
where boundaries act, so that particles end the step inside the box. Neighbor terms always
read the snapshot, so results do not depend on particle order.

A neighbor rule states its interaction once, as pair terms (:meth:`Rule.pair_terms`, see
:mod:`rdpe_torch.pairwise.terms`); the step evaluates every term of the scene with one backend
before the velocity stage, and the rule reads the reduced values with ``ctx.sums()``. Rules
whose pair math is not expressible that way (a ``torch.nn.Module`` per pair, a user function
over padded lists) read lists with ``ctx.pairs(radius)`` instead.

Parameters may be Python numbers, tensors of shape ``[B]`` (one per world; ``[B, D]`` for
vectors) on the scene's device and in its dtype, or :class:`~rdpe_torch.params.Input` slots set
every step; tensors that require grad stay in the graph.

Sign conventions: a pair's ``disp`` is ``x_j - x_i`` (from the particle to its neighbor), so a
positive multiple of ``unit`` attracts. rdpe's ``neighbor_dir`` is the opposite vector.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from torch import Tensor

from ..pairwise.terms import PairTerm
from .checks import check_scalar, check_vector

if TYPE_CHECKING:
    from ..pairwise.potentials import PairPotential
    from ..scene import Scene
    from .context import StepContext


REGISTRY: dict[str, type["Rule"]] = {}
"""Every concrete ``Rule`` subclass defined so far, by ``module.QualifiedName`` (filled by
``Rule.__init_subclass__``; read it through :mod:`rdpe_torch.rules.registry`)."""


@dataclass(frozen=True, eq=False)
class Rule:
    """Base class of every rule. Subclasses are frozen dataclasses of their parameters.

    Override :meth:`apply` (velocity stage) and/or :meth:`constrain` (position stage). Declare
    what the rule needs: parameters with :func:`~rdpe_torch.rules.checks.scalar` /
    :func:`~rdpe_torch.rules.checks.vector` fields (checked by :meth:`validate`), neighbor
    interactions with :meth:`pair_terms`, channels with :meth:`requires`. Conservative pair
    interactions subclass :class:`PotentialRule` and declare their energy only; other conservative
    forces (external potentials) set ``conservative = True`` and implement :meth:`acceleration`
    and :meth:`potential`.
    """

    name: str | None = field(default=None, kw_only=True)

    registered: ClassVar[bool] = True
    """False for bases and helpers that are no rule of their own (``NeighborRule``, ``Nested``):
    the registry (:mod:`rdpe_torch.rules.registry`) leaves them out, and so it does classes whose
    name starts with ``_``."""
    conservative: ClassVar[bool] = False
    dissipative: ClassVar[bool] = False
    """True for rules that never add energy (drag, speed limits, inelastic contacts, walls): a
    scene of conservative and dissipative rules only has its total energy watched for blow-ups."""
    velocity_constraint: ClassVar[bool] = False
    """True for rules that bound the velocity (SpeedLimit): the Verlet integrator applies them
    again after its final half kick, so that they hold at the end of every step."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.__dict__.get("registered", True) and not cls.__name__.startswith("_"):
            REGISTRY[f"{cls.__module__}.{cls.__qualname__}"] = cls

    def pair_terms(self) -> tuple[PairTerm, ...]:
        """The rule's pair terms (evaluated at the snapshot, read with ``ctx.sums()``)."""
        return ()

    def potential_terms(self) -> tuple[PairTerm, ...]:
        """Pair terms of the potential energy (conservative pair rules; see :meth:`potential`)."""
        return ()

    def neighbor_radius(self) -> float | Tensor | None:
        """The radius of the neighbor lists this rule reads with ``ctx.pairs`` (None if it reads none)."""
        return None

    def periodic_axes(self, dim: int) -> tuple[int, ...]:
        """Axes this rule needs to wrap (``WrapWalls``); the scene is periodic on them."""
        return ()

    def declared_channels(self) -> dict[str, Any]:
        """Channels this rule declares itself (name -> :class:`~rdpe_torch.channels.Channel`): a
        scene allocates them unless its ``channels=`` names them (e.g. the looks' ``color``)."""
        return {}

    def produced_types(self) -> tuple[int, ...]:
        """Type ids this rule gives particles (a scene that infers its number of types counts them)."""
        return ()

    def requires(self) -> frozenset[str]:
        """Channels the rule reads or writes besides pos and vel (built-in or user-named)."""
        return frozenset()

    def prepare(self, scene: "Scene") -> "Rule":
        """The rule as the scene runs it (e.g. list-made tensors moved to the scene's device)."""
        return self

    def validate(self, scene: "Scene") -> None:
        """Check the declared parameters against the scene; subclasses add their own checks
        (raise errors that name the rule and parameter) and call ``super().validate(scene)``."""
        for f in dataclasses.fields(self):
            kind = f.metadata.get("param")
            if kind is None:
                continue
            value = getattr(self, f.name)
            if value is None and f.metadata.get("optional"):
                continue
            if kind == "scalar":
                check_scalar(self, f.name, value, scene, check=f.metadata.get("check", "any"))
            else:
                check_vector(self, f.name, value, scene)

    def apply(self, ctx: "StepContext") -> None:
        """Velocity stage: read ``ctx.state``, change ``ctx.vel`` or channels."""

    def constrain(self, ctx: "StepContext") -> None:
        """Position stage (after ``x += v dt``): change ``ctx.pos``, ``ctx.vel`` or channels."""

    def acceleration(self, ctx: "StepContext") -> Tensor:
        """Conservative rules: the acceleration ``[B, N, D]`` at the snapshot positions."""
        raise NotImplementedError(f"{type(self).__name__} is not a conservative force")

    def potential(self, ctx: "StepContext") -> Tensor:
        """Conservative rules: the potential energy ``[B]`` (unit masses) at the snapshot positions."""
        raise NotImplementedError(f"{type(self).__name__} is not a conservative force")

    @property
    def label(self) -> str:
        return self.name or type(self).__name__


@dataclass(frozen=True, eq=False)
class NeighborRule(Rule):
    """A rule that interacts with the neighbors within ``self.radius`` (scene units; a number or
    a ``[B]`` tensor). Subclasses declare the ``radius`` field where it reads best in their signature."""

    registered: ClassVar[bool] = False

    def neighbor_radius(self) -> float | Tensor | None:
        return None if self.pair_terms() else self.radius  # type: ignore[attr-defined]


@dataclass(frozen=True, eq=False)
class PotentialRule(NeighborRule):
    """A conservative neighbor rule stated as pair potentials (:meth:`potentials`, see
    :mod:`rdpe_torch.pairwise.potentials`): its force terms, energy terms, acceleration and
    potential all derive from the one energy declaration, so F = -grad U holds by construction."""

    registered: ClassVar[bool] = False
    conservative: ClassVar[bool] = True

    def potentials(self) -> tuple["PairPotential", ...]:
        """The rule's pair potentials (each gives one force term and one energy term of its name)."""
        raise NotImplementedError(f"{type(self).__name__} declares no potentials")

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return tuple(p.force_term() for p in self.potentials())

    def potential_terms(self) -> tuple[PairTerm, ...]:
        return tuple(p.energy_term() for p in self.potentials())

    def neighbor_radius(self) -> None:
        return None

    def acceleration(self, ctx: "StepContext") -> Tensor:
        sums = ctx.sums()
        names = [p.name for p in self.potentials()]
        total = sums[names[0]]
        for name in names[1:]:
            total = total + sums[name]
        return total

    def potential(self, ctx: "StepContext") -> Tensor:
        sums = ctx.sums()
        return 0.5 * sum(sums[p.name].sum(1) for p in self.potentials())

    def apply(self, ctx: "StepContext") -> None:
        ctx.accelerate(self.acceleration(ctx))
