"""What a rule sees and changes during one step: ``StepContext`` and ``StepChanges``.

A :class:`StepContext` is one rule's read-only view of the step: the scene, the start-of-step
snapshot, ``dt``, the step's inputs, the rule's reduced pair terms (``ctx.sums()``), its own
random streams and report names. Everything a rule changes goes into the step's
:class:`StepChanges` (``ctx.changes``): the running velocity and position (``ctx.vel`` and
``ctx.pos`` read and write it), channel edits, field increments and reports. Nothing else is
mutable, so what a rule reads and what it writes are always apart.

:class:`PairContext` is the padded-list view of neighbors, for rules whose pair math is not a
declared term (``LearnedPairForce``, ``NeighborCustom``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Mapping

import torch
from torch import Tensor

from .. import random as rnd
from ..constants import constant
from ..params import resolve
from ..spatial.geometry import EPS_DIST2, pair_distance, pair_unit
from .checks import world_view

if TYPE_CHECKING:
    from ..scene import Scene
    from ..state import ParticleState


class StepChanges:
    """The running values of one step that rules change, in rule order."""

    __slots__ = ("vel", "pos", "edits", "field_increments", "reports", "died", "born")

    def __init__(self, vel: Tensor, pos: Tensor) -> None:
        self.vel = vel
        self.pos = pos
        self.edits: dict[str, Tensor] = {}
        self.field_increments: dict[str, Tensor] = {}
        self.reports: dict[str, Tensor] = {}
        self.died: Tensor | None = None  # [B, N] slots that died in this step (see rules.slots)
        self.born: Tensor | None = None  # [B, N] slots revived in this step

    def copy(self) -> "StepChanges":
        out = StepChanges(self.vel, self.pos)
        out.died, out.born = self.died, self.born
        out.edits = dict(self.edits)
        out.field_increments = self.field_increments  # shared: grids cannot be masked per particle afterwards
        out.reports = self.reports
        return out


class Lazy:
    """A value computed on first use and then kept (e.g. the step's neighbor lists)."""

    __slots__ = ("_make", "_value", "_done")

    def __init__(self, make: Callable[[], Any] | None) -> None:
        self._make, self._value, self._done = make, None, make is None

    def get(self) -> Any:
        if not self._done:
            self._value, self._done = self._make(), True
        return self._value


@dataclass(frozen=True)
class PairGeometry:
    """The step's neighbor lists, as ``[B, N, K]`` views of the snapshot."""

    index: Tensor  # [B, N, K] flat neighbor indices into B * N
    valid: Tensor  # [B, N, K] bool
    disp: Tensor  # [B, N, K, D] x_j - x_i, minimum image
    dist2: Tensor  # [B, N, K]


_FIELDS = ("scene", "state", "dt", "changes", "path", "inputs", "sums_by_path", "geometry_source",
           "particle_mask", "other_type")


class StepContext:
    """One rule's view of a step (read-only; changes go to ``changes``).

    Attributes:
        scene: static scene information. state: the start-of-step snapshot. dt: the step in seconds.
        changes: the step's :class:`StepChanges`; ``vel`` and ``pos`` are its running values.
        path: where the rule sits, ``(index,)`` in the simulation's rules.
        inputs: the step's :class:`~rdpe_torch.params.Input` values.
        particle_mask: set under ``Typed``: the particles the rule acts for (field writers honor it).
        other_type: set under ``Typed``: list-reading rules count only neighbors of this type.
    """

    __slots__ = _FIELDS

    def __init__(self, scene: "Scene", state: "ParticleState", dt: float, changes: StepChanges, *,
                 path: tuple[int, ...] = (0,), inputs: Mapping[str, Tensor] | None = None,
                 sums_by_path: Mapping[tuple, dict] | None = None, geometry_source: Lazy | None = None,
                 particle_mask: Tensor | None = None, other_type: int | None = None) -> None:
        values = (scene, state, dt, changes, path, inputs or {}, sums_by_path or {}, geometry_source or Lazy(None),
                  particle_mask, other_type)
        for name, value in zip(_FIELDS, values):
            object.__setattr__(self, name, value)

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("vel", "pos"):
            setattr(self.changes, name, value)
            return
        raise AttributeError(f"StepContext is read-only ({name!r}); rules change ctx.vel, ctx.pos, or use ctx.set")

    def derived(self, **changes: Any) -> "StepContext":
        """A context like this one with some attributes replaced."""
        kw = {name: getattr(self, name) for name in _FIELDS}
        kw.update(changes)
        return StepContext(kw.pop("scene"), kw.pop("state"), kw.pop("dt"), kw.pop("changes"), **kw)

    # ------------------------------------------------------------------ running values
    @property
    def vel(self) -> Tensor:
        """The running velocity ``[B, N, D]``; rules update it in order."""
        return self.changes.vel

    @property
    def pos(self) -> Tensor:
        """The running position; it changes only in the position stage."""
        return self.changes.pos

    @property
    def rule_index(self) -> int:
        return self.path[0]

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
        """A scalar parameter (number, ``[B]`` tensor or Input) broadcastable to ``[B, N, ...]`` (``ndim`` dims)."""
        return world_view(resolve(value, self.inputs), ndim)

    def param(self, value: Any, ndim: int = 3) -> Tensor:
        """Like :meth:`scalar`, but always a tensor (0-dim for numbers)."""
        value = resolve(value, self.inputs)
        if isinstance(value, Tensor):
            return world_view(value, ndim)
        return constant(value, self.dtype, self.device)

    def vector(self, value: Any) -> Tensor:
        """A vector parameter as a ``[B or 1, 1, D]`` tensor."""
        value = resolve(value, self.inputs)
        if not isinstance(value, Tensor):
            value = constant(value, self.dtype, self.device)
        if value.dim() == 1:
            return value.view(1, 1, -1)
        return value.view(value.shape[0], 1, -1)

    # ------------------------------------------------------------------ channels
    def value(self, name: str) -> Tensor:
        """The current value of a channel: this step's edit if any, else the snapshot's (an
        ``"inbox"`` channel, rewritten every step, reads as zeros until a rule writes it)."""
        if name in self.changes.edits:
            return self.changes.edits[name]
        value = self.state.get(name)
        if value is None:
            raise KeyError(f"the scene has no channel {name!r}")
        spec = self.scene.channels.get(name)
        if spec is not None and spec.role == "inbox":
            return torch.zeros_like(value)
        return value

    def set(self, name: str, value: Tensor) -> None:
        """Change a channel (type, alive, age or a user channel) for the rest of the step.

        ``alive`` changes go through :func:`rdpe_torch.rules.slots.change_alive` (deaths and
        revivals); float values written into an int channel are truncated toward zero, and a
        non-finite one or one outside the channel's range is an error naming the rule and channel."""
        current = self.value(name)
        if value.shape != current.shape:
            raise ValueError(f"{name}: expected shape {tuple(current.shape)}, got {tuple(value.shape)}")
        if name == "alive":
            from .slots import change_alive  # noqa: PLC0415

            change_alive(self, value)
            return
        self.changes.edits[name] = stored(self, name, value, current.dtype)

    def alive(self) -> Tensor:
        """``[B, N]`` current alive mask (all True without an alive channel)."""
        if "alive" in self.changes.edits:
            return self.changes.edits["alive"]
        return self.state.alive_mask()

    def report(self, name: str, value: Tensor) -> None:
        """Add a per-world amount ``[B]`` to the diagnostic ``rules[i].name`` (e.g. emissions a
        full pool could not take); the simulation accumulates reports in ``Simulation.diagnostics``."""
        key = f"rules[{self.rule_index}].{name}"
        reports = self.changes.reports
        reports[key] = reports[key] + value if key in reports else value

    def accelerate(self, acceleration: Tensor) -> None:
        """``vel += acceleration * dt``."""
        self.changes.vel = self.changes.vel + acceleration * self.dt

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
        increments = self.changes.field_increments
        return value + increments[name] if name in increments else value

    def add_to_field(self, name: str, increment: Tensor) -> None:
        """Add ``increment [B, C, *resolution]`` to the field (applied at the end of the step)."""
        self.field_grid(name)
        increments = self.changes.field_increments
        increments[name] = increments[name] + increment if name in increments else increment

    def acting(self) -> Tensor:
        """``[B, N]`` particles a field-writing rule acts for: alive, and of the Typed type if any."""
        alive = self.alive()
        return alive if self.particle_mask is None else alive & self.particle_mask

    # ------------------------------------------------------------------ randomness
    def uniform(self, *shape: int, stream: int = 0) -> Tensor:
        """``[B, *shape]`` uniform numbers in [0, 1), reproducible per (world seed, step, rule, stream)."""
        return rnd.uniform(self.state.seed, self.state.step, self.stream(stream), shape, self.dtype)

    def normal(self, *shape: int, stream: int = 0) -> Tensor:
        """``[B, *shape]`` standard normal numbers (see :meth:`uniform`)."""
        return rnd.normal(self.state.seed, self.state.step, self.stream(stream), shape, self.dtype)

    def stream(self, stream: int = 0) -> int:
        """The id of this rule's random stream ``stream`` (a nested rule's path mixed in)."""
        key = self.rule_index
        for part in self.path[1:]:
            key = rnd.mix32_int(key * 0x9E3779B1 + part + 1)
        return rnd.mix32_int(key * 0x10001 + stream + 0x3C6EF372)

    # ------------------------------------------------------------------ neighbors
    def sums(self) -> dict[str, Any]:
        """This rule's reduced pair terms by name (see :meth:`Rule.pair_terms`)."""
        found = self.sums_by_path.get(self.path)
        if found is None:
            raise RuntimeError("this step evaluated no pair terms for the rule (pair_terms() returned none)")
        return found

    @property
    def geometry(self) -> PairGeometry | None:
        """The step's neighbor lists as ``[B, N, K]`` views (built on first use)."""
        return self.geometry_source.get()

    def pairs(self, radius: float | Tensor) -> "PairContext":
        """The neighbors within ``radius`` (masked from the step's lists)."""
        geometry = self.geometry
        if geometry is None:
            raise RuntimeError("this step has no neighbor lists: the rule did not declare a neighbor_radius")
        return PairContext(self, geometry, radius)

    # ------------------------------------------------------------------ restriction (Typed)
    def restricted(self, particle_mask: Tensor, other_type: int | None = None) -> "StepContext":
        """A child context with its own copy of the running values; merge it back with :meth:`merge`."""
        mask = particle_mask if self.particle_mask is None else self.particle_mask & particle_mask
        return self.derived(changes=self.changes.copy(), particle_mask=mask,
                            other_type=other_type if other_type is not None else self.other_type)

    def merge(self, child: "StepContext", mask: Tensor) -> None:
        """Take the child's changes where ``mask [B, N]`` is True."""
        m3 = mask[..., None]
        mine, theirs = self.changes, child.changes
        mine.vel = torch.where(m3, theirs.vel, mine.vel)
        mine.pos = torch.where(m3, theirs.pos, mine.pos)
        for name, value in theirs.edits.items():
            if mine.edits.get(name) is value:
                continue
            before = self.value(name)
            m = mask.reshape(*mask.shape, *([1] * (value.dim() - 2)))
            mine.edits[name] = torch.where(m, value, before)
        from .slots import merge_life  # noqa: PLC0415

        merge_life(self, child, mask)


INT_LIMITS = {torch.int32: (-(2 ** 31), 2 ** 31 - 1), torch.int64: (-(2 ** 63), 2 ** 63 - 1)}


def _capturing(value: Tensor) -> bool:
    """Whether ``value``'s CUDA stream is being captured into a graph (no host sync possible there)."""
    return value.is_cuda and torch.cuda.is_current_stream_capturing()


def stored(ctx: StepContext, name: str, value: Tensor, dtype: torch.dtype) -> Tensor:
    """``value`` converted to a channel's ``dtype``: into an int channel, floats truncate toward
    zero and integers keep every bit; a non-finite value, or one outside the int dtype's range, is
    a ``ValueError`` naming the rule (``rules[i]``) and the channel (one host sync; not checked
    while a CUDA graph is being captured, where no sync can happen)."""
    if value.dtype == dtype or dtype not in INT_LIMITS or value.dtype == torch.bool or _capturing(value):
        return value.to(dtype)
    low, high = INT_LIMITS[dtype]
    if value.is_floating_point():
        wide = value.to(torch.float64)
        bad = ~torch.isfinite(wide) | (wide < low) | (wide >= high + 1.0)
    else:
        wide = value.to(torch.int64)
        bad = (wide < low) | (wide > high) if dtype == torch.int32 else None
    if bad is not None and value.numel() and bool(bad.any()):
        inner = f" (inner rule {'.'.join(str(p) for p in ctx.path[1:])})" if len(ctx.path) > 1 else ""
        example = value[bad][0].item()
        raise ValueError(f"rules[{ctx.path[0]}]{inner}: writes {example!r} into the int channel {name!r} ({dtype}); an int channel "
                         f"takes finite values in [{low}, {high}]")
    return wide.to(dtype)


class PairContext:
    """Neighbors of every particle within one rule's radius (masked views of the step's lists).

    Attributes:
        mask: ``[B, N, K]`` bool, True for neighbors within the radius (and the type filter).
        disp: ``[B, N, K, D]`` ``x_j - x_i`` (minimum image on periodic axes).
        dist2: ``[B, N, K]`` squared distances.
    """

    def __init__(self, ctx: StepContext, geometry: PairGeometry, radius: float | Tensor) -> None:
        self.ctx = ctx
        self.geometry = geometry
        r = world_view(resolve(radius, ctx.inputs), 3)
        self.radius = r
        self.mask = geometry.valid & (geometry.dist2 < r * r)
        if ctx.other_type is not None:
            self.mask = self.mask & (self.gather(ctx.state.type) == ctx.other_type)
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
            self._unit = pair_unit(self.disp, self.dist2[..., None], self.dist[..., None])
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

    def count(self, where: Tensor | None = None) -> Tensor:
        """``[B, N]`` number of neighbors (within the radius, and ``where``), in the scene dtype."""
        keep = self.mask if where is None else self.mask & where
        return keep.sum(2).to(self.ctx.dtype)

    def radial_sum(self, magnitude: Tensor, where: Tensor | None = None) -> Tensor:
        """``sum_k magnitude_k * unit_k`` over neighbors where ``mask`` (and ``where``) hold:
        ``[B, N, K]`` -> ``[B, N, D]`` (coincident pairs contribute 0)."""
        apart = self.dist2 > EPS_DIST2
        keep = self.mask & apart if where is None else self.mask & apart & where
        w = torch.where(keep, magnitude / torch.where(apart, self.dist, 1.0), 0.0)
        return torch.einsum("bnk,bnkd->bnd", w.to(self.disp.dtype), self.disp)
