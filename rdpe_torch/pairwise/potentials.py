"""``PairPotential``: a conservative pair interaction declared once, as its energy ``U(d)``.

The force is derived, never written a second time: the energy function is called on a dual
number ``Dual(d, 1)`` (:mod:`rdpe_torch.expr.dual`), which gives ``U(d)`` and ``U'(d)`` in one
pass on torch tensors and on traced expressions alike, so the torch backend and the generated
kernel both run the derivative of the one definition. The acceleration of particle i from
neighbor j is ``U'(d) * unit`` (``unit`` points from i toward j: a rising energy attracts),
which is ``-dU/dx_i`` for unit masses.

A potential has one **cutoff mode** (HOOMD's ``mode``), the same for every potential:

* ``"none"``: ``U(d)`` as given, truncated at the radius (the energy jumps there by ``U(rc)``);
* ``"shift"``: ``U(d) - U(rc)``, 0 at the radius; the force is unchanged (jumps by ``U'(rc)``);
* ``"force_shift"``: ``U(d) - U(rc) - (d - rc) U'(rc)``, force ``U'(d) - U'(rc)``: energy and
  force both continuous at the radius (the "shifted-force" or "smooth" form).

Two **guards** are not part of the potential and break energy conservation where they act,
which is why they are stated apart from it: ``floor`` (the force and energy are evaluated at
``max(d, floor)``, so a pair closer than the floor feels the force at the floor and the energy
is not its integral) and ``max_force`` (``|U'|`` capped).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Mapping

from ..expr.dual import Dual
from ..expr.ops import clamp, maximum
from .terms import PairTerm

CutoffMode = Literal["none", "shift", "force_shift"]
CUTOFF_MODES = ("none", "shift", "force_shift")

_GUARD = "guard:"


class RadialPair:
    """The pair as a radial energy function sees it: the distance (a dual number: its value and
    the derivative along it), the radius, the types and scalar channels of both particles."""

    __slots__ = ("_pair", "dist")

    def __init__(self, pair: Any, dist: Any) -> None:
        self._pair, self.dist = pair, dist

    @property
    def dist2(self) -> Any:
        return self.dist * self.dist

    @property
    def radius(self) -> Any:
        return self._pair.radius

    @property
    def type_i(self) -> Any:
        return self._pair.type_i

    @property
    def type_j(self) -> Any:
        return self._pair.type_j

    def own(self, name: str) -> Any:
        return self._pair.own(name)

    def other(self, name: str) -> Any:
        return self._pair.other(name)

    def __getattr__(self, name: str) -> Any:
        raise AttributeError(f"a pair potential's energy is a function of the distance (p.dist, p.dist2), the "
                             f"radius, types and channels; it cannot read p.{name}")


@dataclass(frozen=True, eq=False)
class PairPotential:
    """A conservative pair interaction: ``energy(p, **params)`` is ``U`` of ``p.dist``.

    Attributes:
        name: the key of the derived force and energy terms (unique within the rule).
        energy: ``fn(p, **params)``, the pair energy (energy units; a pair counts once in the
            total, which halves the sum over both orders). ``p`` is a :class:`RadialPair`.
        radius: the cutoff ``rc``: a number, a ``[B]`` tensor or a :class:`~rdpe_torch.pairwise.terms.Table`.
        params: keyword arguments of ``energy`` (numbers, ``[B]`` tensors, Inputs, Tables).
        mode: the cutoff mode (see the module docstring).
        floor: optional guard ``fn(**params, **guards)``, a distance below which force and energy
            are held at their value at the floor (breaks conservation closer than it).
        guards: extra numbers or tensors the floor reads.
        max_force: optional guard, ``|U'|`` capped at this value (breaks conservation where it binds).
    """

    name: str
    energy: Callable[..., Any]
    radius: Any
    params: Mapping[str, Any] = field(default_factory=dict)
    mode: CutoffMode = "shift"
    floor: Callable[..., Any] | None = None
    guards: Mapping[str, Any] = field(default_factory=dict)
    max_force: Any = None

    def __post_init__(self) -> None:
        if self.mode not in CUTOFF_MODES:
            raise ValueError(f"PairPotential.mode: expected one of {CUTOFF_MODES}, got {self.mode!r}")
        if not callable(self.energy):
            raise TypeError(f"PairPotential.energy: expected a function of the pair, got {type(self.energy).__name__}")

    # ------------------------------------------------------------------ the derived terms
    def _term_params(self) -> dict[str, Any]:
        out = dict(self.params)
        out.update({_GUARD + k: v for k, v in self.guards.items()})
        if self.max_force is not None:
            out[_GUARD + "max_force"] = self.max_force
        return out

    def force_term(self) -> PairTerm:
        """The pair term ``U'(d) * unit`` (after the mode and the guards): the acceleration of i."""
        return PairTerm(self.name, self._force, self.radius, self._term_params())

    def energy_term(self) -> PairTerm:
        """The pair term of the energy after the mode (a pair scalar; each pair appears twice)."""
        return PairTerm(self.name, self._energy, self.radius, self._term_params())

    # ------------------------------------------------------------------ evaluation
    def _split(self, params: Mapping[str, Any]) -> tuple[dict, dict]:
        energy = {k: v for k, v in params.items() if not k.startswith(_GUARD)}
        guards = {k[len(_GUARD):]: v for k, v in params.items() if k.startswith(_GUARD)}
        return energy, guards

    def _distance(self, p: Any, energy: Mapping[str, Any], guards: Mapping[str, Any]) -> Any:
        if self.floor is None:
            return p.dist
        floor_guards = {k: v for k, v in guards.items() if k != "max_force"}
        return maximum(p.dist, self.floor(**energy, **floor_guards))

    def value_and_slope(self, p: Any, dist: Any, energy: Mapping[str, Any]) -> tuple[Any, Any]:
        """``(U(dist), U'(dist))`` of the raw potential (no mode, no guard)."""
        return Dual.parts(self.energy(RadialPair(p, Dual(dist, 1.0)), **energy))

    def _force(self, p: Any, **params: Any) -> Any:
        energy, guards = self._split(params)
        _, slope = self.value_and_slope(p, self._distance(p, energy, guards), energy)
        if self.mode == "force_shift":
            slope = slope - self.value_and_slope(p, p.radius, energy)[1]
        if "max_force" in guards:
            cap = guards["max_force"]
            slope = clamp(slope, -cap, cap)
        return p.unit * slope

    def _energy(self, p: Any, **params: Any) -> Any:
        energy, guards = self._split(params)
        d = self._distance(p, energy, guards)
        u = self.energy(RadialPair(p, d), **energy)
        if self.mode == "none":
            return u
        u_rc, slope_rc = self.value_and_slope(p, p.radius, energy)
        u = u - u_rc
        if self.mode == "force_shift":
            u = u - (d - p.radius) * slope_rc
        return u
