"""``PairTerm``: how a neighbor rule states its interaction, once.

A term is an element-wise function of one pair (particle i, neighbor j within ``radius``) and a
reduction over i's neighbors::

    def away(p, radius):                      # p: the pair; p.disp = x_j - x_i, p.dist, p.unit, ...
        return where(p.dist > 1e-4, p.unit * ((radius - p.dist) / radius), 0.0)

    PairTerm("away", away, radius=self.radius, params={"radius": self.radius})

The pair offers ``disp`` (vector ``x_j - x_i``, minimum image), ``dist2``, ``dist`` (0 for
coincident pairs), ``unit`` (from i toward j, 0 if coincident), ``radius`` (the term's),
``vel_i``/``vel_j`` (start-of-step velocities), ``type_i``/``type_j`` and ``own(name)`` /
``other(name)`` (scalar channels of i and j). The function may use Python's arithmetic and
comparison operators, numbers, and the functions of :mod:`rdpe_torch.expr.ops`; its ``params``
arrive as keyword arguments: numbers, ``[B]`` tensors (one value per world) or :class:`Table`
(a ``[T, T]`` or ``[B, T, T]`` lookup by the pair's types, ``table[p.type_i, p.type_j]``).

Every backend derives from this declaration: the torch backend evaluates it on neighbor lists
(the reference, and the gradient path), the fused backend traces it into one generated kernel
with every other term of the scene. See ``docs/architecture.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Literal, Mapping, NamedTuple, Sequence

import torch
from torch import Tensor

from ..params import Input, resolve

Reduce = Literal["sum", "nearest"]


@dataclass(frozen=True, eq=False)
class Table:
    """A pair parameter looked up by the pair's types: ``values [T, T]`` (or ``[B, T, T]``, per world)."""

    values: Tensor

    @property
    def num_types(self) -> int:
        return self.values.shape[-1]

    @property
    def per_world(self) -> bool:
        return self.values.dim() == 3


class Nearest(NamedTuple):
    """A ``"nearest"`` reduction: the value of the nearest pair that passes (0 where none), and whether one did."""

    value: Tensor
    found: Tensor


@dataclass(frozen=True, eq=False)
class PairTerm:
    """One reduced pair quantity of a neighbor rule.

    Attributes:
        name: the key under which the rule reads the result (unique within the rule).
        value: ``fn(pair, **params)`` giving a pair scalar or vector, or a number (a constant
            per pair: with ``"sum"``, ``1.0`` counts the neighbors).
        radius: pairs with ``dist2 < radius**2`` take part: a number, a ``[B]`` tensor or a :class:`Table`.
        params: keyword arguments of ``value`` and ``where``.
        where: optional ``fn(pair, **params)`` giving a pair bool; only pairs where it holds take part.
        reduce: ``"sum"`` over the pairs, or ``"nearest"`` (the value of the pair with the
            smallest distance, the first in neighbor order on ties; see :class:`Nearest`).
        own_type, neighbor_type: only particles / neighbors of these types (set by ``Typed``).
    """

    name: str
    value: Callable[..., Any] | float
    radius: Any
    params: Mapping[str, Any] = field(default_factory=dict)
    where: Callable[..., Any] | None = None
    reduce: Reduce = "sum"
    own_type: int | None = None
    neighbor_type: int | None = None

    def __post_init__(self) -> None:
        if self.reduce not in ("sum", "nearest"):
            raise ValueError(f"PairTerm.reduce: expected 'sum' or 'nearest', got {self.reduce!r}")
        if not (callable(self.value) or isinstance(self.value, (int, float))):
            raise TypeError(f"PairTerm.value: expected a function or a number, got {type(self.value).__name__}")

    def restricted(self, own_type: int | None, neighbor_type: int | None) -> "PairTerm":
        """This term for particles of ``own_type`` and neighbors of ``neighbor_type`` (None: any)."""
        return replace(
            self,
            own_type=own_type if own_type is not None else self.own_type,
            neighbor_type=neighbor_type if neighbor_type is not None else self.neighbor_type,
        )

    @property
    def types_read(self) -> bool:
        return self.own_type is not None or self.neighbor_type is not None or isinstance(self.radius, Table) or any(
            isinstance(v, Table) for v in self.params.values())


def term_mask(term: "PairTerm", pair: Any, params: Mapping[str, Any], dist2: Any = None, where: bool = True) -> Any:
    """Where a pair takes part in ``term``: ``dist2 < radius**2`` (``dist2`` defaults to the
    pair's own), of the term's types, and (if ``where``) its ``where``. One definition for every
    backend: the pair may be torch tensors or traced expressions."""
    radius = pair.radius
    keep = (pair.dist2 if dist2 is None else dist2) < radius * radius
    if term.own_type is not None:
        keep = keep & (pair.type_i == term.own_type)
    if term.neighbor_type is not None:
        keep = keep & (pair.type_j == term.neighbor_type)
    if where and term.where is not None:
        keep = keep & term.where(pair, **params)
    return keep


def term_value(term: "PairTerm", pair: Any, params: Mapping[str, Any]) -> Any:
    """The term's value for a pair (a number for constant terms)."""
    return term.value(pair, **params) if callable(term.value) else float(term.value)


@dataclass(frozen=True, eq=False)
class BoundTerm:
    """A term of one rule of a scene: ``key`` is ``(rule path, term name)``."""

    key: tuple
    term: PairTerm


def radius_bound(radius: Any) -> float:
    """The largest distance a radius parameter reaches (host value; syncs for tensors)."""
    if isinstance(radius, Table):
        radius = radius.values
    if isinstance(radius, Tensor):
        return float(radius.detach().max()) if radius.numel() else 0.0
    return float(radius)


def radius_tensor_bound(radius: Any, dtype: torch.dtype, device: torch.device) -> Tensor | None:
    """The largest distance of a tensor radius as a ``[]`` device tensor (no host sync); None for numbers."""
    if isinstance(radius, Table):
        radius = radius.values
    if isinstance(radius, Tensor):
        return radius.detach().amax().to(dtype) if radius.numel() else None
    return None


def check_finite_radius(value: float, where: str) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{where}: expected a positive finite radius, got {value}")


def resolve_terms(terms: Sequence[BoundTerm], inputs: Mapping[str, Tensor] | None) -> list[BoundTerm]:
    """``terms`` with every :class:`~rdpe_torch.params.Input` replaced by its current tensor."""
    out = []
    for bound in terms:
        term = bound.term
        if any(isinstance(v, Input) for v in (term.radius, *term.params.values())):
            term = replace(term, radius=resolve(term.radius, inputs),
                           params={k: resolve(v, inputs) for k, v in term.params.items()})
            bound = BoundTerm(bound.key, term)
        out.append(bound)
    return out
