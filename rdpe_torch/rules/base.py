"""The rule model: ``Rule``, the per-step ``StepContext`` and the neighbor ``PairContext``.

A step runs in two stages. In the **velocity stage** every rule's :meth:`Rule.apply` runs in the
order the user gave, each reading the start-of-step snapshot (``ctx.state``) and changing the
running velocity ``ctx.vel`` (or channels). Then positions advance, ``x += v dt``. In the
**position stage** every rule's :meth:`Rule.constrain` runs, again in the given order: this is
where boundaries act, so that particles end the step inside the box. Neighbor terms always
read the snapshot, so results do not depend on particle order.

Parameters may be Python numbers or tensors of shape ``[B]`` (one per world; ``[B, D]`` for
vectors), on the scene's device and in its dtype; tensors that require grad stay in the graph.

Sign conventions: ``PairContext.disp`` is ``x_j - x_i`` (from the particle to its neighbor), so
a positive multiple of ``unit`` attracts. rdpe's ``neighbor_dir`` is the opposite vector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, ClassVar, Sequence

import torch
from torch import Tensor

from .. import random as rnd
from ..constants import constant

if TYPE_CHECKING:
    from ..spatial import Neighbors
    from ..state import ParticleState

BUILTIN_CHANNELS = ("type", "alive", "age")
EPS_DIST2 = 1e-24
"""Squared distances at or below this count as coincident (direction undefined, taken as 0)."""
SPARSE_PAIRS_ON_CPU = True
"""Small-radius rules work on edge lists on the CPU (False: the dense masked form everywhere)."""


@dataclass(frozen=True)
class Scene:
    """What rules may know about the scene they run in (fixed for a simulation)."""

    dim: int
    num_worlds: int
    num_particles: int
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    periodic: tuple[bool, ...]
    device: torch.device
    dtype: torch.dtype
    channels: dict[str, int]  # user channel -> components (0 for [B, N])
    num_types: int | None = None
    fields: dict[str, Any] = field(default_factory=dict)  # name -> rdpe_torch.fields.FieldGrid

    @property
    def lengths(self) -> tuple[float, ...]:
        return tuple(h - l for l, h in zip(self.lower, self.upper))


# ----------------------------------------------------------------------------- parameters
def _where(rule: "Rule", name: str) -> str:
    return f"{type(rule).__name__}.{name}"


def check_scalar(
    rule: "Rule", name: str, value: Any, scene: Scene, *, positive: bool = False, nonnegative: bool = False
) -> None:
    """A number, or a tensor of shape ``()``, ``[1]`` or ``[B]`` on the scene's device and dtype.

    Value constraints are checked on numbers only (checking tensors would sync with the host).
    """
    where = _where(rule, name)
    if isinstance(value, bool):
        raise TypeError(f"{where}: expected a number or a tensor, got a bool")
    if isinstance(value, (int, float)):
        if not math.isfinite(value):
            raise ValueError(f"{where}: expected a finite number, got {value}")
        if positive and not value > 0:
            raise ValueError(f"{where}: expected a positive number, got {value}")
        if nonnegative and value < 0:
            raise ValueError(f"{where}: expected a non-negative number, got {value}")
        return
    if not isinstance(value, Tensor):
        raise TypeError(f"{where}: expected a number or a tensor of shape [B], got {type(value).__name__}")
    if value.shape not in ((), (1,), (scene.num_worlds,)):
        raise ValueError(f"{where}: expected shape () or [B] = ({scene.num_worlds},), got {tuple(value.shape)}")
    _check_tensor(where, value, scene)


def check_vector(rule: "Rule", name: str, value: Any, scene: Scene) -> None:
    """D numbers, or a tensor ``[D]`` or ``[B, D]`` on the scene's device and dtype."""
    where = _where(rule, name)
    d, b = scene.dim, scene.num_worlds
    if isinstance(value, Tensor):
        if value.shape not in ((d,), (1, d), (b, d)):
            raise ValueError(f"{where}: expected shape [D] = ({d},) or [B, D] = ({b}, {d}), got {tuple(value.shape)}")
        _check_tensor(where, value, scene)
        return
    if not isinstance(value, Sequence) or len(value) != d or not all(isinstance(v, (int, float)) for v in value):
        raise ValueError(f"{where}: expected {d} numbers (one per axis) or a tensor, got {value!r}")
    if not all(math.isfinite(v) for v in value):
        raise ValueError(f"{where}: expected finite numbers, got {value!r}")


def _check_tensor(where: str, value: Tensor, scene: Scene) -> None:
    if value.device != scene.device:
        raise ValueError(f"{where}: tensor on {value.device}, but the scene is on {scene.device}")
    if value.dtype != scene.dtype:
        raise ValueError(f"{where}: tensor of dtype {value.dtype}, but the scene uses {scene.dtype}")


def world_view(value: Any, ndim: int) -> Any:
    """A per-world parameter shaped to broadcast against ``[B, ...]`` tensors of ``ndim`` dims."""
    if not isinstance(value, Tensor) or value.dim() == 0:
        return value
    return value.reshape(value.shape[0], *([1] * (ndim - 1)))


# ----------------------------------------------------------------------------- rules
@dataclass(frozen=True, eq=False)
class Rule:
    """Base class of every rule. Subclasses are frozen dataclasses of their parameters.

    Override :meth:`apply` (velocity stage) and/or :meth:`constrain` (position stage).
    Declare what the rule needs by overriding :meth:`neighbor_radius`, :meth:`requires` and,
    for conservative forces, set ``conservative = True`` and implement :meth:`acceleration`
    and :meth:`potential`.
    """

    name: str | None = field(default=None, kw_only=True)

    conservative: ClassVar[bool] = False

    def neighbor_radius(self) -> float | Tensor | None:
        """The radius of the neighbors this rule reads, or None if it reads none."""
        return None

    def fused_terms(self) -> list[tuple[str, Any]]:
        """The neighbor sums this rule can be computed from (kinds of
        :mod:`rdpe_torch.spatial.triton_sums`, each with its radius), or ``[]`` if it needs the
        neighbor lists. When every neighbor rule of a CUDA scene has terms, no list is built."""
        return []

    def requires(self) -> frozenset[str]:
        """Channels the rule reads or writes besides pos and vel (built-in or user-named)."""
        return frozenset()

    def prepare(self, scene: Scene) -> "Rule":
        """The rule as the scene runs it (e.g. list-made tensors moved to the scene's device)."""
        return self

    def validate(self, scene: Scene) -> None:
        """Check parameters against the scene; raise errors that name the rule and parameter."""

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


def pair_distance(dist2: Tensor) -> Tensor:
    """Distances from squared distances, 0 for coincident pairs, with finite gradients everywhere
    (the double ``where``: the square root never sees a zero)."""
    apart = dist2 > EPS_DIST2
    return torch.where(apart, torch.sqrt(torch.where(apart, dist2, 1.0)), 0.0)


def pair_unit(disp: Tensor, dist2: Tensor, dist: Tensor) -> Tensor:
    """Unit vectors ``disp / dist`` (``[..., D]``), 0 for coincident pairs."""
    apart = dist2 > EPS_DIST2
    return torch.where(apart[..., None], disp / torch.where(apart, dist, 1.0)[..., None], 0.0)


@dataclass(frozen=True)
class PairGeometry:
    """The step's one neighbor set, as ``[B, N, K]`` views of the snapshot."""

    index: Tensor  # [B, N, K] flat neighbor indices into B * N
    valid: Tensor  # [B, N, K] bool
    disp: Tensor  # [B, N, K, D] x_j - x_i, minimum image
    dist2: Tensor  # [B, N, K]


class PairContext:
    """Neighbors of every particle within one rule's radius (masked views of the pair geometry).

    Attributes:
        mask: ``[B, N, K]`` bool, True for neighbors within the radius (and the type filter).
        disp: ``[B, N, K, D]`` ``x_j - x_i`` (minimum image on periodic axes).
        dist2: ``[B, N, K]`` squared distances.
    """

    def __init__(self, ctx: "StepContext", geometry: PairGeometry, radius: float | Tensor) -> None:
        self.ctx = ctx
        self.geometry = geometry
        r = world_view(radius, 3)
        self.radius = r
        self.mask = geometry.valid & (geometry.dist2 < r * r)
        if ctx.other_type is not None:
            self.mask = self.mask & (self.gather(ctx.value("type")) == ctx.other_type)
        self.disp = geometry.disp
        self.dist2 = geometry.dist2
        self._dist: Tensor | None = None
        self._unit: Tensor | None = None

    @property
    def dist(self) -> Tensor:
        """``[B, N, K]`` distances, 0 for coincident pairs, with finite gradients everywhere."""
        if self._dist is None:
            self._dist = pair_distance(self.dist2)
        return self._dist

    @property
    def unit(self) -> Tensor:
        """``[B, N, K, D]`` unit vectors from the particle to each neighbor (0 if coincident)."""
        if self._unit is None:
            self._unit = pair_unit(self.disp, self.dist2, self.dist)
        return self._unit

    def gather(self, values: Tensor) -> Tensor:
        """Neighbor values ``[B, N, K, ...]`` of a per-particle tensor ``[B, N, ...]``."""
        b, n = values.shape[:2]
        index = self.geometry.index
        flat = values.reshape(b * n, *values.shape[2:]).index_select(0, index.reshape(-1))
        return flat.reshape(*index.shape, *values.shape[2:])

    @property
    def vel(self) -> Tensor:
        """``[B, N, K, D]`` neighbor velocities at the start of the step."""
        return self.gather(self.ctx.state.vel)

    def sum(self, values: Tensor, where: Tensor | None = None) -> Tensor:
        """Sum over neighbors of ``values [B, N, K, ...]`` where ``mask`` (and ``where``) hold."""
        keep = self.mask if where is None else self.mask & where
        keep = keep.reshape(*keep.shape, *([1] * (values.dim() - keep.dim())))
        return torch.where(keep, values, 0.0).sum(2)

    def weighted_sum(self, values: Tensor, weight: Tensor | None = None, where: Tensor | None = None) -> Tensor:
        """``sum_k weight_k * values_k`` over neighbors where ``mask`` (and ``where``) hold:
        ``[B, N, K, D]`` -> ``[B, N, D]``, one contraction (no masked copy of ``values``).

        ``values`` must be finite everywhere (masked-out entries are multiplied by 0, not
        replaced); ``disp`` and ``vel`` are. ``weight`` (``[B, N, K]``, default 1) may be anything
        where masked out.
        """
        keep = self.mask if where is None else self.mask & where
        w = keep.to(values.dtype) if weight is None else torch.where(keep, weight, 0.0).to(values.dtype)
        return torch.einsum("bnk,bnkd->bnd", w, values)

    def radial_sum(self, magnitude: Tensor, where: Tensor | None = None) -> Tensor:
        """``sum_k magnitude_k * unit_k`` over neighbors where ``mask`` (and ``where``) hold,
        ``unit`` pointing from the particle to the neighbor (coincident pairs contribute 0):
        ``[B, N, K]`` -> ``[B, N, D]``, without forming the ``[B, N, K, D]`` unit vectors."""
        apart = self.dist2 > EPS_DIST2
        keep = self.mask & apart if where is None else self.mask & apart & where
        w = torch.where(keep, magnitude / torch.where(apart, self.dist, 1.0), 0.0)
        return torch.einsum("bnk,bnkd->bnd", w.to(self.disp.dtype), self.disp)

    @property
    def prefers_sparse(self) -> bool:
        """Whether small-radius rules should use :meth:`sparse` here: on the CPU, where listing
        the edges costs one cheap host sync, and not while ``torch.compile`` traces (edge lists
        have data-dependent sizes; on GPUs the dense or fused forms avoid the sync)."""
        return SPARSE_PAIRS_ON_CPU and self.ctx.device.type == "cpu" and not torch.compiler.is_compiling()

    def sparse(self, where: Tensor | None = None) -> "SparsePairs":
        """The pairs where ``mask`` (and ``where``) hold as a flat edge list (one host sync)."""
        return SparsePairs(self, where)

    def count(self, where: Tensor | None = None) -> Tensor:
        """``[B, N]`` number of neighbors (within the radius, and ``where``), in the scene dtype."""
        keep = self.mask if where is None else self.mask & where
        return keep.sum(2).to(self.ctx.dtype)


class SparsePairs:
    """The pairs of a :class:`PairContext` where its mask (and ``where``) hold, as E flat edges.

    For rules whose radius is much smaller than the step's search radius (contacts,
    separation): they touch a few percent of the ``[B, N, K]`` slots, so listing the edges once
    and working on ``[E]`` tensors beats masked ``[B, N, K, D]`` arithmetic. Sums scatter with
    ``index_add`` in edge order (deterministic on the CPU, where rules use this form).

    Attributes:
        row, col: ``[E]`` flat particle indices (into B * N) of each edge's particle and neighbor.
        world: ``[E]`` the world of each edge.
        disp: ``[E, D]`` ``x_col - x_row`` (minimum image). dist2: ``[E]``.
    """

    def __init__(self, pairs: PairContext, where: Tensor | None = None) -> None:
        keep = pairs.mask if where is None else pairs.mask & where
        b, n, k = keep.shape
        rows, slots = keep.reshape(b * n, k).nonzero(as_tuple=True)
        g = pairs.geometry
        self.shape = (b, n)
        self.row = rows
        self.col = g.index.reshape(b * n, k)[rows, slots]
        self.world = torch.div(rows, n, rounding_mode="floor")
        self.disp = g.disp.reshape(b * n, k, g.disp.shape[-1])[rows, slots]
        self.dist2 = g.dist2.reshape(b * n, k)[rows, slots]
        self.dist = pair_distance(self.dist2)
        self.unit = pair_unit(self.disp, self.dist2, self.dist)

    def per_edge(self, value: Any) -> Any:
        """A number, or a per-world parameter (``[B]`` or world-shaped) as ``[E]``."""
        if not isinstance(value, Tensor) or value.numel() == 1:
            return value
        return value.reshape(value.shape[0], -1)[:, 0].index_select(0, self.world)

    def own(self, values: Tensor) -> Tensor:
        """The particle's values ``[E, ...]`` of a per-particle tensor ``[B, N, ...]``."""
        return values.reshape(-1, *values.shape[2:]).index_select(0, self.row)

    def neighbor(self, values: Tensor) -> Tensor:
        """The neighbor's values ``[E, ...]`` of a per-particle tensor ``[B, N, ...]``."""
        return values.reshape(-1, *values.shape[2:]).index_select(0, self.col)

    def sum(self, values: Tensor) -> Tensor:
        """Per-particle sums ``[B, N, ...]`` of per-edge values ``[E, ...]``."""
        b, n = self.shape
        out = values.new_zeros((b * n, *values.shape[1:]))
        return out.index_add(0, self.row, values).reshape(b, n, *values.shape[1:])


class StepContext:
    """What rules see and change during one step.

    Attributes:
        state: the start-of-step snapshot (read-only).
        vel: the running velocity ``[B, N, D]``; rules update it in order.
        pos: the running position; it changes only in the position stage.
        dt: the step in seconds.
        scene: static scene information.
    """

    def __init__(
        self,
        scene: Scene,
        state: "ParticleState",
        dt: float,
        geometry: PairGeometry | Callable[[], PairGeometry | None] | None,
        fused: Callable[[], dict | None] | None = None,
    ) -> None:
        self.scene = scene
        self.state = state
        self.dt = dt
        self.vel = state.vel
        self.pos = state.pos
        self._geometry = [geometry]  # built on first use if a callable; the list is shared with children
        self._fused = [fused]
        self.edits: dict[str, Tensor] = {}
        self.reports: dict[str, Tensor] = {}  # shared with children (Typed)
        self.field_increments: dict[str, Tensor] = {}  # shared with children: grids cannot be masked afterwards
        self.particle_mask: Tensor | None = None  # set by Typed: rules writing to fields honor it
        self.other_type: Any = None
        self.rule_index = 0

    # ------------------------------------------------------------------ scene facts
    @property
    def device(self) -> torch.device:
        return self.scene.device

    @property
    def dtype(self) -> torch.dtype:
        return self.scene.dtype

    @property
    def time(self) -> Tensor:
        """``[B]`` float64 simulated time at the start of the step."""
        return self.state.time

    def world_time(self, ndim: int = 3) -> Tensor:
        """Start-of-step time in the scene dtype, shaped ``[B, 1, ...]`` for broadcasting."""
        return self.state.time.to(self.dtype).reshape(-1, *([1] * (ndim - 1)))

    # ------------------------------------------------------------------ parameters
    def scalar(self, value: Any, ndim: int = 3) -> Any:
        """A scalar parameter broadcastable to ``[B, N, ...]`` (``ndim`` dims)."""
        return world_view(value, ndim)

    def param(self, value: Any, ndim: int = 3) -> Tensor:
        """Like :meth:`scalar`, but always a tensor (0-dim for numbers)."""
        if isinstance(value, Tensor):
            return world_view(value, ndim)
        return constant(value, self.dtype, self.device)

    def vector(self, value: Any) -> Tensor:
        """A vector parameter as a ``[B or 1, 1, D]`` tensor."""
        if not isinstance(value, Tensor):
            value = constant(value, self.dtype, self.device)
        if value.dim() == 1:
            return value.view(1, 1, -1)
        return value.view(value.shape[0], 1, -1)

    # ------------------------------------------------------------------ channels
    def value(self, name: str) -> Tensor:
        """The current value of a channel: this step's edit if any, else the snapshot's."""
        if name in self.edits:
            return self.edits[name]
        value = self.state.get(name)
        if value is None:
            raise KeyError(f"the scene has no channel {name!r}")
        return value

    def set(self, name: str, value: Tensor) -> None:
        """Change a channel (type, alive, age or a user channel) for the rest of the step."""
        current = self.value(name)
        if value.shape != current.shape:
            raise ValueError(f"{name}: expected shape {tuple(current.shape)}, got {tuple(value.shape)}")
        self.edits[name] = value.to(current.dtype)

    def alive(self) -> Tensor:
        """``[B, N]`` current alive mask (all True without an alive channel)."""
        if "alive" in self.edits:
            return self.edits["alive"]
        return self.state.alive_mask()

    def report(self, name: str, value: Tensor) -> None:
        """Add a per-world amount ``[B]`` to the diagnostic ``name`` (e.g. emissions a full pool
        could not take); the simulation accumulates reports in ``Simulation.diagnostics``."""
        key = f"rules[{self.rule_index}].{name}"
        self.reports[key] = self.reports[key] + value if key in self.reports else value

    def accelerate(self, acceleration: Tensor) -> None:
        """``vel += acceleration * dt``."""
        self.vel = self.vel + acceleration * self.dt

    # ------------------------------------------------------------------ fields
    def field_grid(self, name: str):
        """The :class:`~rdpe_torch.fields.FieldGrid` of the scene's field ``name``."""
        grid = self.scene.fields.get(name)
        if grid is None:
            raise KeyError(f"the scene has no field {name!r} (fields: {sorted(self.scene.fields)})")
        return grid

    def field(self, name: str) -> Tensor:
        """The field's values at the start of the step, ``[B, C, *resolution]``."""
        self.field_grid(name)
        return self.state.fields[name]

    def field_now(self, name: str) -> Tensor:
        """The field as changed so far in this step (start of step plus deposits and consumption)."""
        value = self.field(name)
        return value + self.field_increments[name] if name in self.field_increments else value

    def add_to_field(self, name: str, increment: Tensor) -> None:
        """Add ``increment [B, C, *resolution]`` to the field (applied at the end of the step)."""
        self.field_grid(name)
        self.field_increments[name] = self.field_increments[name] + increment if name in self.field_increments else increment

    def acting(self) -> Tensor:
        """``[B, N]`` particles a field-writing rule acts for: alive, and of the Typed type if any."""
        alive = self.alive()
        return alive if self.particle_mask is None else alive & self.particle_mask

    # ------------------------------------------------------------------ randomness
    def uniform(self, *shape: int, stream: int = 0) -> Tensor:
        """``[B, *shape]`` uniform numbers in [0, 1), reproducible per (world seed, step, rule, stream)."""
        return rnd.uniform(self.state.seed, self.state.step, self._stream(stream), shape, self.dtype)

    def normal(self, *shape: int, stream: int = 0) -> Tensor:
        """``[B, *shape]`` standard normal numbers (see :meth:`uniform`)."""
        return rnd.normal(self.state.seed, self.state.step, self._stream(stream), shape, self.dtype)

    def _stream(self, stream: int) -> int:
        return rnd.mix32_int(self.rule_index * 0x10001 + stream + 0x3C6EF372)

    # ------------------------------------------------------------------ neighbors
    @property
    def geometry(self) -> PairGeometry | None:
        """The step's one neighbor set (searched on first use, shared by every rule)."""
        if self._geometry[0] is not None and not isinstance(self._geometry[0], PairGeometry):
            self._geometry[0] = self._geometry[0]()  # built on first use
        return self._geometry[0]

    def fused(self, kind: str):
        """The fused neighbor sum ``kind`` of this step (see :meth:`Rule.fused_terms`), or None
        when the step uses neighbor lists (CPU, or a scene whose rules cannot all be fused)."""
        provider = self._fused[0]
        if provider is None or self.other_type is not None:
            return None
        if not isinstance(provider, dict):  # computed on first use (isinstance: traceable by dynamo)
            self._fused[0] = provider = provider() or {}
        return provider.get(kind)

    def pairs(self, radius: float | Tensor) -> PairContext:
        """The neighbors within ``radius`` (masked from the step's one neighbor set)."""
        geometry = self.geometry
        if geometry is None:
            raise RuntimeError("this step has no neighbor set: the rule did not declare a neighbor_radius")
        return PairContext(self, geometry, radius)

    # ------------------------------------------------------------------ restriction (Typed)
    def restricted(self, other_type: Any = None) -> "StepContext":
        """A child context that shares this one's running values; merge it back with :meth:`merge`."""
        child = StepContext.__new__(StepContext)
        child.__dict__.update(self.__dict__)
        child.edits = dict(self.edits)
        if other_type is not None:
            child.other_type = other_type
        return child

    def merge(self, child: "StepContext", mask: Tensor) -> None:
        """Take the child's changes where ``mask [B, N]`` is True."""
        m3 = mask[..., None]
        self.vel = torch.where(m3, child.vel, self.vel)
        self.pos = torch.where(m3, child.pos, self.pos)
        for name, value in child.edits.items():
            if self.edits.get(name) is value:
                continue
            before = self.value(name)
            m = mask.reshape(*mask.shape, *([1] * (value.dim() - 2)))
            self.edits[name] = torch.where(m, value, before)
