"""``Simulation``: a scene of rules stepped over B worlds at once.

One step (see :mod:`rdpe_torch.rules.base` for the two stages):

1. if any rule reads neighbors: one exact neighbor search at the largest radius of all rules
   (the spatial hash re-allocates its capacity if a list would overflow, never truncating);
2. the velocity stage, rules in the given order, reading the start-of-step snapshot;
3. ``x += v dt`` for alive particles (semi-implicit Euler), or velocity Verlet's
   kick-drift-kick for the conservative rules;
4. the position stage (boundaries, emitters), rules in the given order;
5. a check that positions and velocities are finite (on by default): a failure raises
   :class:`NonFiniteStateError` naming the channel and the first offending particles, and the
   state before the step is kept.

A scene allocates only what its rules need: no spatial hash without neighbor rules, no
``type``/``alive``/``age`` channel that no rule or spawn asks for.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Literal, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from . import random as rnd
from .constants import constant
from .rules.base import BUILTIN_CHANNELS, PairGeometry, Rule, Scene, StepContext
from .spatial import Grid, NeighborCapacity, Neighbors, NeighborSearch, find_neighbors
from .fields import Field, advance_field, field_grid, initial_values
from .spawn import Spawn, SpawnContext, Spawner
from .state import ParticleState

Integrator = Literal["euler", "verlet"]


NeighborFn = Callable[[Tensor, "Tensor | None"], Neighbors]


@dataclasses.dataclass(frozen=True)
class StepInfo:
    """What a :meth:`Simulation.step_function` step reports instead of checking.

    Attributes:
        reports: per-world ``[B]`` amounts the rules reported (see ``Simulation.diagnostics``).
        overflow: ``[]`` bool, a neighbor list or cell exceeded the capacity (None without
            neighbor rules); the step must then be redone with ``needed``.
        needed: ``[2]`` int64 capacity that would have fit (neighbors, cell).
        nonfinite: ``[]`` bool, some position or velocity is NaN or inf.
    """

    reports: dict
    overflow: "Tensor | None"
    needed: "Tensor | None"
    nonfinite: Tensor


class NonFiniteStateError(FloatingPointError):
    """A step (or a given state) produced NaN or inf positions or velocities."""


def _bounds(bounds: Any, dim: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``bounds`` as (lower, upper) per axis: a half-size B (-> [-B, B]), a pair of numbers, or a pair of sequences."""
    if isinstance(bounds, (int, float)):
        if not (math.isfinite(bounds) and bounds > 0):
            raise ValueError(f"bounds: expected a positive half-size, got {bounds}")
        return (-float(bounds),) * dim, (float(bounds),) * dim
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ValueError(f"bounds: expected a half-size or (lower, upper), got {bounds!r}") from None
    lo = (float(lo),) * dim if isinstance(lo, (int, float)) else tuple(float(v) for v in lo)
    hi = (float(hi),) * dim if isinstance(hi, (int, float)) else tuple(float(v) for v in hi)
    if len(lo) != dim or len(hi) != dim:
        raise ValueError(f"bounds: expected {dim} values per corner, got {len(lo)} and {len(hi)}")
    if not all(math.isfinite(a) and math.isfinite(b) and b > a for a, b in zip(lo, hi)):
        raise ValueError(f"bounds: expected finite lower < upper on every axis, got {lo} and {hi}")
    return lo, hi


def resolve_device(device: torch.device | str) -> torch.device:
    """``device`` as a checked ``torch.device``; a bare ``"cuda"`` becomes ``cuda:<current>``, as tensors report it."""
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device: not a torch device: {device!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: CUDA was asked for, but this torch has no usable CUDA device")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(f"device: {device} does not exist ({torch.cuda.device_count()} CUDA devices)")
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", torch.cuda.current_device())  # tensors report an index: compare like with like
    return device


def _move_rule(rule: Rule, device: torch.device) -> Rule:
    changes = {}
    for f in dataclasses.fields(rule):
        value = getattr(rule, f.name)
        if isinstance(value, Tensor):
            changes[f.name] = value.to(device)
        elif isinstance(value, Rule):
            changes[f.name] = _move_rule(value, device)
    return dataclasses.replace(rule, **changes) if changes else rule


def ensure_finite(state: ParticleState, when: str) -> None:
    """Raise :class:`NonFiniteStateError` naming each bad channel and its first (world, particle) pairs."""
    bad_any = ~(torch.isfinite(state.pos).all() & torch.isfinite(state.vel).all())
    if not bool(bad_any):
        return
    found = []
    for name in ("vel", "pos"):
        bad = ~torch.isfinite(getattr(state, name)).all(-1)
        if bool(bad.any()):
            listed = ", ".join(f"(world {w}, particle {n})" for w, n in bad.nonzero()[:5].tolist())
            found.append(f"{name} at {listed}")
    raise NonFiniteStateError(f"non-finite values {when}: {'; '.join(found)}; the state before it is kept")


class Simulation:
    """Particles of B worlds stepped by a list of rules.

    Args:
        num_particles: N, particles per world (a fixed pool; dead slots stay allocated).
        rules: the rules, applied in this order (see the module docstring for the two stages).
        num_worlds: B, worlds stepped together.
        dim: 2 or 3.
        bounds: the box: a half-size ``b`` (``[-b, b]`` on every axis, rdpe's ``with_bounds``),
            ``(lower, upper)`` numbers, or per-axis sequences. Walls and spawns use it; a
            :class:`WrapWalls` rule makes its axes periodic.
        spawn: a :class:`Spawn` or a callable ``SpawnContext -> {"pos": ..., "vel": ..., ...}``.
        dt: seconds per step. substeps: sub-steps per step (each ``dt / substeps``).
        integrator: ``"euler"`` (semi-implicit, rdpe's) or ``"verlet"`` (velocity Verlet for the
            conservative rules, the others applied in the first half kick).
        seed: the base seed; world w's seed derives from it.
        world_offset: the global index of this batch's first world, for a shard of a larger
            batch (see :mod:`rdpe_torch.distributed`): world i here is world
            ``world_offset + i`` there, with the same seed and hence the same trajectory.
        device, dtype: where and in what precision the state lives.
        channels: user float channels, name -> components (0 for ``[B, N]``, C for ``[B, N, C]``).
        num_types: the number of particle types, if not implied by ``spawn.types``.
        cell_size: the spatial hash's cell (default: the largest neighbor radius; smaller is an error).
        max_neighbors, neighbor_strategy: an optional neighbor cap (``"first"`` = rdpe's
            candidate order, ``"nearest"``); default exact.
        neighbor_method: ``"auto"``, ``"compact"``, ``"padded"`` or ``"triton"`` (see
            :func:`find_neighbors`). On CUDA, ``"auto"`` and ``"triton"`` also let scenes whose
            neighbor rules all have fused forms (Separate, Cohere, Align, Collide) take their
            sums from one fused kernel without neighbor lists; ``"padded"`` keeps the torch path.
        check_finite: check positions and velocities after every step (see ``nan_policy``).
        fields: grid fields of the scene (:class:`rdpe_torch.fields.Field`); none by default.
        nan_policy: what a non-finite position or velocity does. ``"raise"``: the step raises
            :class:`NonFiniteStateError` naming the channel and the first bad particles, and the
            state before it is kept. ``"quarantine"``: the bad particles are killed (``alive``
            cleared, position and velocity restored to their start-of-step values) and counted
            in ``diagnostics["quarantined"]``; the step goes on, with no host synchronization.

    Attributes:
        state: the current :class:`ParticleState`.
        deferred: when True, :meth:`step` synchronizes with the host for nothing: neighbor
            overflows and non-finite values are only recorded on the device until
            :meth:`resolve_deferred` (used by the environments on GPUs; ``run`` batches checks
            itself and redoes blocks, so it needs no such mode).
        fused_reference: when True, the step takes the fused path (rules read per-particle sums
            instead of neighbor lists) on any device, with the sums from the torch twin of the
            CUDA kernel; for tests and checks, not for speed.
        diagnostics: per-world ``[B]`` running totals that rules and the step report instead of
            dropping anything silently (e.g. ``"rules[3].unmet_emissions"``, ``"quarantined"``).
    """

    def __init__(
        self,
        num_particles: int,
        rules: Sequence[Rule] = (),
        *,
        num_worlds: int = 1,
        dim: int = 3,
        bounds: Any = 1.0,
        spawn: Spawner = Spawn(),
        dt: float = 1.0 / 60.0,
        substeps: int = 1,
        integrator: Integrator = "euler",
        seed: int = 0,
        world_offset: int = 0,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        channels: Mapping[str, int] | None = None,
        num_types: int | None = None,
        cell_size: float | None = None,
        max_neighbors: int | None = None,
        neighbor_strategy: Literal["first", "nearest"] = "nearest",
        neighbor_method: Literal["auto", "compact", "padded", "triton"] = "auto",
        check_finite: bool = True,
        nan_policy: Literal["raise", "quarantine"] = "raise",
        fields: Sequence[Field] = (),
    ) -> None:
        if not (isinstance(num_particles, int) and num_particles >= 0):
            raise ValueError(f"num_particles: expected a non-negative int, got {num_particles!r}")
        if not (isinstance(num_worlds, int) and num_worlds >= 1):
            raise ValueError(f"num_worlds: expected a positive int, got {num_worlds!r}")
        if not (isinstance(world_offset, int) and world_offset >= 0):
            raise ValueError(f"world_offset: expected a non-negative int, got {world_offset!r}")
        if dim not in (2, 3):
            raise ValueError(f"dim: expected 2 or 3, got {dim!r}")
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: expected a positive number of seconds, got {dt!r}")
        if not (isinstance(substeps, int) and substeps >= 1):
            raise ValueError(f"substeps: expected a positive int, got {substeps!r}")
        if integrator not in ("euler", "verlet"):
            raise ValueError(f"integrator: expected 'euler' or 'verlet', got {integrator!r}")
        if nan_policy not in ("raise", "quarantine"):
            raise ValueError(f"nan_policy: expected 'raise' or 'quarantine', got {nan_policy!r}")
        if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
            raise ValueError(f"dtype: expected a floating-point torch dtype, got {dtype}")
        device = resolve_device(device)
        rules = list(rules)
        for i, rule in enumerate(rules):
            if not isinstance(rule, Rule):
                raise TypeError(f"rules[{i}]: expected a Rule, got {type(rule).__name__}")
        if isinstance(spawn, Spawn):
            spawn.check(num_particles)
            if num_types is None:
                num_types = spawn.num_types
        elif not callable(spawn):
            raise TypeError(f"spawn: expected a Spawn or a callable, got {type(spawn).__name__}")
        channels = dict(channels or {})
        for name, comps in channels.items():
            if name in BUILTIN_CHANNELS or not isinstance(comps, int) or comps < 0:
                raise ValueError(f"channels[{name!r}]: expected a new name and a component count >= 0")

        lower, upper = _bounds(bounds, dim)
        periodic = [False] * dim
        from .rules.boundaries import WrapWalls  # noqa: PLC0415 (rules import the scene type)

        for rule in rules:
            if isinstance(rule, WrapWalls):
                for axis in rule.axes if rule.axes is not None else range(dim):
                    if 0 <= axis < dim:
                        periodic[axis] = True
        grids = {}
        for spec in fields:
            grid = field_grid(spec, dim, lower, upper, periodic)
            if spec.name in grids:
                raise ValueError(f"fields: two fields are named {spec.name!r}")
            grid.substeps(float(dt) / substeps)  # the stability check, at construction
            grids[spec.name] = grid
        self.scene = Scene(dim, num_worlds, num_particles, lower, upper, tuple(periodic),
                           torch.device(device), dtype, channels, num_types, grids)
        self.rules = [self._bind(rule, f"rules[{i}]") for i, rule in enumerate(rules)]
        self.needs = frozenset().union(*(r.requires() for r in self.rules)) if self.rules else frozenset()
        if nan_policy == "quarantine":
            self.needs = self.needs | {"alive"}
        for name in self.needs - set(BUILTIN_CHANNELS):
            if name not in channels:
                raise ValueError(f"channels: a rule needs the channel {name!r}; declare it, e.g. channels={{{name!r}: 0}}")
        self.spawn = spawn
        self.dt = float(dt)
        self.substeps = substeps
        self.integrator = integrator
        self.check_finite = check_finite
        self.nan_policy = nan_policy
        self.diagnostics: dict[str, Tensor] = {}
        self.cell_size = cell_size
        self.max_neighbors = max_neighbors
        self.neighbor_strategy = neighbor_strategy
        self.neighbor_method = neighbor_method
        self.search = self._make_search()
        self._accel_cache: tuple[Tensor, Tensor] | None = None
        self.deferred = False
        self.fused_reference = False
        self._pending_nonfinite: Tensor | None = None
        self.world_offset = world_offset
        self.state = self._spawn(rnd.derive_seeds(seed, num_worlds, self.scene.device, world_offset))
        if check_finite:
            ensure_finite(self.state, "in the initial state")

    # ------------------------------------------------------------------ setup
    def _bind(self, rule: Rule, where: str) -> Rule:
        rule = rule.prepare(self.scene)
        try:
            rule.validate(self.scene)
        except (ValueError, TypeError) as err:
            raise type(err)(f"{where} ({rule.label}): {err}") from None
        return rule

    @property
    def search_radius(self) -> float | None:
        """The largest neighbor radius of all rules (None if no rule reads neighbors)."""
        radii = [r.neighbor_radius() for r in self.rules]
        radii = [float(r.max()) if isinstance(r, Tensor) else float(r) for r in radii if r is not None]
        return max(radii) if radii else None

    def _make_search(self) -> NeighborSearch | None:
        radius = self.search_radius
        if radius is None:
            return None
        scene = self.scene
        grid = Grid.covering(radius, scene.lower, scene.upper, periodic=scene.periodic, cell_size=self.cell_size)
        return NeighborSearch(grid, radius, scene.num_worlds, max_neighbors=self.max_neighbors,
                              strategy=self.neighbor_strategy, method=self.neighbor_method)

    def _spawn(self, seeds: Tensor) -> ParticleState:
        scene = self.scene
        b, n, d = scene.num_worlds, scene.num_particles, scene.dim
        fields = dict(self.spawn(SpawnContext(scene, seeds)))
        unknown = set(fields) - {"pos", "vel", "type", "alive", "age"} - set(scene.channels)
        if unknown:
            raise ValueError(f"spawn: returned unknown fields {sorted(unknown)}")
        pos = fields.get("pos")
        if not isinstance(pos, Tensor) or pos.shape != (b, n, d):
            raise ValueError(f"spawn: 'pos' must be a tensor of shape {(b, n, d)}, got {getattr(pos, 'shape', pos)}")
        pos = pos.to(device=scene.device, dtype=scene.dtype)
        vel = fields.get("vel")
        vel = torch.zeros_like(pos) if vel is None else vel.to(device=scene.device, dtype=scene.dtype)
        needs = self.needs | {k for k in ("type", "alive", "age") if k in fields}
        kw: dict[str, Any] = {}
        if "type" in needs:
            t = fields.get("type")
            kw["type"] = torch.zeros(b, n, dtype=torch.int64, device=scene.device) if t is None else t.to(scene.device, torch.int64)
        if "alive" in needs:
            a = fields.get("alive")
            kw["alive"] = torch.ones(b, n, dtype=torch.bool, device=scene.device) if a is None else a.to(scene.device, torch.bool)
        if "age" in needs:
            a = fields.get("age")
            kw["age"] = torch.zeros(b, n, dtype=scene.dtype, device=scene.device) if a is None else a.to(scene.device, scene.dtype)
        chans = {}
        for name, comps in scene.channels.items():
            value = fields.get(name)
            shape = (b, n) if comps == 0 else (b, n, comps)
            chans[name] = torch.zeros(shape, dtype=scene.dtype, device=scene.device) if value is None else value.to(scene.device, scene.dtype)
        grids = {name: initial_values(grid, b, scene.dtype, scene.device) for name, grid in scene.fields.items()}
        state = ParticleState(pos, vel, channels=chans, fields=grids, seed=seeds.to(scene.device), **kw)
        if state.type is not None and scene.num_types is not None and n and b:
            top = int(state.type.max())
            if int(state.type.min()) < 0 or top >= scene.num_types:
                raise ValueError(f"spawn: type ids must lie in [0, {scene.num_types}), got up to {top}")
        return state

    # ------------------------------------------------------------------ properties
    @property
    def num_worlds(self) -> int:
        return self.scene.num_worlds

    @property
    def num_particles(self) -> int:
        return self.scene.num_particles

    @property
    def device(self) -> torch.device:
        return self.scene.device

    @property
    def time(self) -> Tensor:
        """``[B]`` simulated seconds per world."""
        return self.state.time

    # ------------------------------------------------------------------ the step
    # The stepping core is pure: it takes the rules and a neighbor function, returns the new
    # state and the step's reports, and changes nothing on ``self``. ``step``/``run`` (checked,
    # re-allocating) and ``step_function`` (fixed capacity, compilable) are built on it.
    def _default_neighbors(self, check: bool) -> NeighborFn:
        check = check and not self.deferred
        return lambda pos, alive: self.search(pos, alive, check=check)

    def geometry(self, state: ParticleState, neighbors: NeighborFn | None = None) -> PairGeometry | None:
        """The step's neighbor set as ``[B, N, K]`` views (None for scenes without neighbor rules)."""
        if self.search is None:
            return None
        neighbors = neighbors or self._default_neighbors(check=True)
        b, n, d = state.pos.shape
        nbrs = neighbors(state.pos, state.alive)
        flat = state.pos.reshape(b * n, d)
        k = nbrs.width
        neighbor_pos = flat.index_select(0, nbrs.index.reshape(-1)).reshape(b * n, k, d)
        disp = self.search.grid.minimum_image(neighbor_pos - flat[:, None, :]).reshape(b, n, k, d)
        return PairGeometry(nbrs.index.reshape(b, n, k), nbrs.mask.reshape(b, n, k), disp, (disp * disp).sum(-1))

    def _context(self, state: ParticleState, dt: float, neighbors: NeighborFn) -> StepContext:
        """A step context whose neighbor set is searched only if a rule asks for it (or, on CUDA
        scenes whose neighbor rules all fuse, whose neighbor sums come from one fused kernel)."""
        terms = self._fused_terms()
        fused = (lambda: self._fused_sums(state, terms)) if terms else None
        return StepContext(self.scene, state, dt, lambda: self.geometry(state, neighbors), fused)

    def _fused_terms(self) -> dict[str, Any] | None:
        """``{kind: radius}`` when the fused CUDA kernel can serve every neighbor rule, else None.

        With ``fused_reference`` set, the fused path runs anywhere, its sums computed by the
        torch twin of the kernel (:mod:`rdpe_torch.spatial.sums_reference`): how the tests on
        the CPU check the rules' fused formulas.
        """
        if self.search is None or self.search.max_neighbors is not None:
            return None
        if not self.fused_reference:
            if self.device.type != "cuda" or self.scene.dtype != torch.float32:
                return None
            if self.neighbor_method not in ("auto", "triton"):
                return None
            from .spatial import triton_neighbors  # noqa: PLC0415

            if not triton_neighbors.available(self.device):
                return None
        terms: dict[str, Any] = {}
        for rule in self.rules:
            if rule.neighbor_radius() is None:
                continue
            fused = rule.fused_terms()
            if not fused:
                return None
            for kind, radius in fused:
                if kind in terms:
                    return None
                terms[kind] = radius
        return terms

    def _fused_sums(self, state: ParticleState, terms: dict[str, Any]) -> dict | None:
        if self.fused_reference:
            from .spatial.sums_reference import neighbor_sums_reference  # noqa: PLC0415

            return neighbor_sums_reference(self.geometry(state, self._default_neighbors(check=True)), state.vel, terms)
        from .spatial.triton_sums import neighbor_sums  # noqa: PLC0415

        table = self.search.hash.build(state.pos, state.alive)
        if table.start is None:
            return None  # sparse table: the rules fall back to neighbor lists
        # cached constants: no host-to-device copy per step (and none inside a CUDA-graph capture)
        radii = {k: r.to(torch.float32) if isinstance(r, Tensor) else constant(float(r), torch.float32, self.device)
                 for k, r in terms.items()}
        return neighbor_sums(table, state.pos, state.vel, radii)

    def neighbor_count(self, state: ParticleState, radius: float) -> Tensor:
        """``[B, N]`` neighbors within ``radius`` (at most the search radius) of each particle."""
        if self.search is None:
            raise ValueError("neighbor_count: the scene has no neighbor rules (no search radius)")
        if radius > self.search.radius:
            raise ValueError(f"radius: {radius} exceeds the scene's search radius {self.search.radius}")
        if self._fused_terms() is not None:
            sums = self._fused_sums(state, {"count": radius})
            if sums is not None:
                return sums["count"]
        geometry = self.geometry(state, self._default_neighbors(check=True))
        return (geometry.valid & (geometry.dist2 < radius * radius)).sum(-1).to(self.scene.dtype)

    @staticmethod
    def _conservative_acceleration(ctx: StepContext, rules: Sequence[Rule]) -> Tensor:
        accel = torch.zeros_like(ctx.state.pos)
        for i, rule in enumerate(rules):
            if rule.conservative:
                ctx.rule_index = i
                accel = accel + rule.acceleration(ctx)
        return accel

    def _finish(self, state: ParticleState, ctx: StepContext, dt: float) -> ParticleState:
        changes: dict[str, Any] = {"pos": ctx.pos, "vel": ctx.vel, "time": state.time + dt, "step": state.step + 1}
        if self.scene.fields:
            grids = {}
            for name, grid in self.scene.fields.items():
                value = state.fields[name]
                if name in ctx.field_increments:
                    value = value + ctx.field_increments[name]
                grids[name] = advance_field(grid, value, dt)
            changes["fields"] = grids
        chans = dict(state.channels)
        for name, value in ctx.edits.items():
            if name in BUILTIN_CHANNELS:
                changes[name] = value
            else:
                chans[name] = value
        changes["channels"] = chans
        return state.replace(**changes)

    def _drift(self, state: ParticleState, ctx: StepContext, dt: float, rules: Sequence[Rule],
               skip_conservative: bool) -> ParticleState:
        for i, rule in enumerate(rules):
            if not (skip_conservative and rule.conservative):
                ctx.rule_index = i
                rule.apply(ctx)
        moving = state.alive_mask()[..., None]
        ctx.vel = torch.where(moving, ctx.vel, state.vel)
        ctx.pos = torch.where(moving, state.pos + ctx.vel * dt, state.pos)
        for i, rule in enumerate(rules):
            ctx.rule_index = i
            rule.constrain(ctx)
        if self.check_finite and self.nan_policy == "quarantine":
            bad = ~(torch.isfinite(ctx.pos).all(-1) & torch.isfinite(ctx.vel).all(-1))
            ctx.pos = torch.where(bad[..., None], state.pos, ctx.pos)
            ctx.vel = torch.where(bad[..., None], state.vel, ctx.vel)
            ctx.set("alive", ctx.alive() & ~bad)
            ctx.reports["quarantined"] = bad.sum(1).to(self.scene.dtype)
        return self._finish(state, ctx, dt)

    def _substep(self, state: ParticleState, dt: float, rules: Sequence[Rule], neighbors: NeighborFn,
                 accel: Tensor | None) -> tuple[ParticleState, dict[str, Tensor], Tensor | None]:
        """One sub-step; ``accel`` is the conservative acceleration at ``state`` if known (Verlet)."""
        ctx = self._context(state, dt, neighbors)
        if self.integrator == "euler" or not any(r.conservative for r in rules):
            return self._drift(state, ctx, dt, rules, skip_conservative=False), ctx.reports, None
        if accel is None:
            accel = self._conservative_acceleration(ctx, rules)
        ctx.vel = state.vel + accel * (dt / 2)
        mid = self._drift(state, ctx, dt, rules, skip_conservative=True)
        accel = self._conservative_acceleration(self._context(mid, dt, neighbors), rules)
        vel = torch.where(mid.alive_mask()[..., None], mid.vel + accel * (dt / 2), mid.vel)
        return mid.replace(vel=vel), ctx.reports, accel

    def _advance(self, state: ParticleState, rules: Sequence[Rule], neighbors: NeighborFn,
                 accel: Tensor | None = None) -> tuple[ParticleState, dict[str, Tensor], Tensor | None]:
        reports: dict[str, Tensor] = {}
        for _ in range(self.substeps):
            state, step_reports, accel = self._substep(state, self.dt / self.substeps, rules, neighbors, accel)
            for name, value in step_reports.items():
                reports[name] = reports[name] + value if name in reports else value
        return state, reports, accel

    def advance(self, state: ParticleState, *, check: bool = True) -> ParticleState:
        """The state one step (``substeps`` sub-steps) after ``state``; changes nothing on ``self``
        but the neighbor capacity.

        With ``check=False`` nothing synchronizes with the host: a neighbor-list overflow is only
        recorded (``self.search.pending_overflow``) and the result must then be redone.
        """
        return self._advance(state, self.rules, self._default_neighbors(check))[0]

    def _advance_cached(self, state: ParticleState, check: bool) -> tuple[ParticleState, dict[str, Tensor]]:
        """Advance, reusing Verlet's last conservative acceleration when ``state`` is the last result."""
        cached = self._accel_cache
        accel = cached[1] if cached is not None and cached[0] is state.pos else None
        new, reports, accel = self._advance(state, self.rules, self._default_neighbors(check), accel)
        self._accel_cache = None if accel is None else (new.pos, accel)
        return new, reports

    def step_function(self, capacity: NeighborCapacity | None = None, method: Literal["padded", "triton"] = "padded"
                      ) -> Callable[[ParticleState], tuple[ParticleState, StepInfo]]:
        """A pure, synchronization-free step ``state -> (new_state, info)`` for ``torch.compile``,
        CUDA graphs or a training loop.

        Neighbor lists use the padded method (or the fused ``"triton"`` kernel on CUDA) with a
        fixed ``capacity`` (default: the current one, allocated from ``self.state`` if there is none). Nothing is checked inside: ``info``
        carries ``overflow`` (a neighbor list or a cell did not fit: the result is incomplete
        and must be redone with the larger ``needed`` capacity), ``nonfinite`` and the step's
        ``reports``. The rules are those of the simulation when this is called.
        """
        rules = list(self.rules)
        search = self.search
        if search is not None:
            if capacity is None:
                if search.capacity is None:
                    search(self.state.pos, self.state.alive)
                capacity = search.capacity
            search.hash.build(self.state.pos, self.state.alive)  # fills the hash's caches before tracing
            hashing, radius = search.hash, search.radius
            cap, strategy = search.max_neighbors, search.strategy

        def step(state: ParticleState) -> tuple[ParticleState, StepInfo]:
            found: list[Neighbors] = []

            def neighbors(pos: Tensor, alive: Tensor | None) -> Neighbors:
                table = hashing.build(pos, alive)
                nbrs = find_neighbors(table, pos, radius, capacity, max_neighbors=cap, strategy=strategy, method=method)
                found.append(nbrs)
                return nbrs

            new, reports, _ = self._advance(state, rules, neighbors)
            overflow = needed = None
            for nbrs in found:
                overflow = nbrs.overflow if overflow is None else overflow | nbrs.overflow
                needed = nbrs.needed if needed is None else torch.maximum(needed, nbrs.needed)
            nonfinite = ~(torch.isfinite(new.pos).all() & torch.isfinite(new.vel).all())
            return new, StepInfo(reports, overflow, needed, nonfinite)

        return step

    def step(self) -> ParticleState:
        """Advance every world by ``dt``; returns the new state (also ``self.state``).

        Checked: neighbor lists are complete, and positions and velocities are finite (if
        ``check_finite``), at the cost of host synchronizations. :meth:`run` batches them.
        """
        new, reports = self._advance_cached(self.state, check=True)
        if self.deferred:
            if self.check_finite and self.nan_policy == "raise":
                bad = ~(torch.isfinite(new.pos).all() & torch.isfinite(new.vel).all())
                self._pending_nonfinite = bad if self._pending_nonfinite is None else self._pending_nonfinite | bad
        elif self.check_finite and self.nan_policy == "raise":
            ensure_finite(new, f"after step {int(self.state.step.max()) + 1}")
        self.state = new
        self._commit_reports([reports])
        return new

    def resolve_deferred(self) -> tuple[bool, bool]:
        """With ``deferred`` checks: whether a neighbor list overflowed and whether a position or
        velocity became non-finite since the last call (one host synchronization). On overflow
        the capacity has been grown; the steps in between used incomplete lists, so callers that
        cannot redo them must report it (the environments warn and flag it in ``info``)."""
        overflowed = self.search.resolve_pending() if self.search is not None else False
        nonfinite = self._pending_nonfinite is not None and bool(self._pending_nonfinite)
        self._pending_nonfinite = None
        return overflowed, nonfinite

    def _commit_reports(self, reports: list[dict[str, Tensor]]) -> None:
        for step_reports in reports:
            for name, value in step_reports.items():
                self.diagnostics[name] = self.diagnostics[name] + value if name in self.diagnostics else value

    def run(
        self,
        steps: int,
        *,
        progress: bool = False,
        callback: Callable[[int, ParticleState], None] | None = None,
        check_every: int | None = None,
    ) -> ParticleState:
        """Take ``steps`` steps; returns the final state.

        Args:
            progress: show a tqdm bar (if tqdm is installed).
            callback: ``callback(i, state)`` after each step (forces ``check_every=1``).
            check_every: steps between host synchronizations (default 1 on the CPU, 16
                elsewhere). Steps in between run unchecked; at each check a neighbor overflow
                or a non-finite value sends the block back to its first state, to be redone
                step by step with checks (deterministic, so the result is the same as checking
                every step).
        """
        if not (isinstance(steps, int) and steps >= 0):
            raise ValueError(f"steps: expected a non-negative int, got {steps!r}")
        if check_every is None:
            check_every = 1 if self.device.type == "cpu" else 16
        if callback is not None:
            check_every = 1
        if not (isinstance(check_every, int) and check_every >= 1):
            raise ValueError(f"check_every: expected a positive int, got {check_every!r}")
        bar = None
        if progress:
            try:
                from tqdm.auto import tqdm  # noqa: PLC0415 (optional: the viz extra)

                bar = tqdm(total=steps, unit="step")
            except ImportError:
                pass
        done = 0
        while done < steps:
            block = min(check_every, steps - done)
            if block == 1:
                self.step()
                if callback is not None:
                    callback(done, self.state)
            else:
                self._run_block(block)
            done += block
            if bar is not None:
                bar.update(block)
        if bar is not None:
            bar.close()
        return self.state

    def _run_block(self, block: int) -> None:
        start = state = self.state
        reports = []
        for _ in range(block):
            state, step_reports = self._advance_cached(state, check=False)
            reports.append(step_reports)
        overflowed = self.search.resolve_pending() if self.search is not None else False
        finite = (not self.check_finite or self.nan_policy == "quarantine"
                  or bool(torch.isfinite(state.pos).all() & torch.isfinite(state.vel).all()))
        if overflowed or not finite:
            self.state = start
            self._accel_cache = None
            for _ in range(block):
                self.step()
        else:
            self.state = state
            self._commit_reports(reports)

    def trajectory(self, steps: int, every: int = 1, fields: Sequence[str] = ("pos",)) -> dict[str, Tensor]:
        """Run ``steps`` steps, recording ``fields`` every ``every`` steps (the start included): ``[T, B, N, ...]``."""
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every: expected a positive int, got {every!r}")
        frames = {name: [self.state.get(name)] for name in fields}
        for i in range(steps):
            self.step()
            if (i + 1) % every == 0:
                for name in fields:
                    frames[name].append(self.state.get(name))
        return {name: torch.stack(values) for name, values in frames.items()}

    # ------------------------------------------------------------------ control
    def _world_mask(self, mask: Any) -> Tensor:
        b = self.num_worlds
        if mask is None:
            return torch.ones(b, dtype=torch.bool, device=self.device)
        mask = torch.as_tensor(np.asarray(mask) if not isinstance(mask, Tensor) else mask, device=self.device)
        if mask.dtype != torch.bool or mask.shape != (b,):
            raise ValueError(f"mask: expected a bool mask of shape ({b},), got {mask.dtype} {tuple(mask.shape)}")
        return mask

    def reset(self, mask: Any = None, seed: int | None = None) -> ParticleState:
        """Start the worlds in ``mask`` (bool ``[B]``; all if None) afresh; the others are untouched.

        Without ``seed`` each reset world moves on to the next seed of its own chain, so its new
        episode depends only on its own history; with ``seed`` the reset worlds take the seeds a
        new simulation with that seed would give them.
        """
        mask = self._world_mask(mask)
        old = self.state.seed
        fresh = rnd.next_seeds(old) if seed is None else rnd.derive_seeds(seed, self.num_worlds, self.device, self.world_offset)
        seeds = torch.where(mask, fresh, old)
        self.state = self.state.where(mask, self._spawn(seeds))
        self._accel_cache = None
        return self.state

    def set_state(self, state: ParticleState) -> None:
        """Replace the state (same worlds, particles, dimension, dtype, device and channels)."""
        if not isinstance(state, ParticleState):
            raise TypeError(f"state: expected a ParticleState, got {type(state).__name__}")
        mine = {k: (tuple(v.shape), v.dtype, v.device) for k, v in self.state.tensors().items()}
        theirs = {k: (tuple(v.shape), v.dtype, v.device) for k, v in state.tensors().items()}
        if mine != theirs:
            diff = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
            raise ValueError(f"state: fields {diff} differ from the scene's (shape, dtype, device)")
        if self.check_finite:
            ensure_finite(state, "in the given state")
        self.state = state
        self._accel_cache = None

    def rule_index(self, rule: int | str | Rule) -> int:
        """The position of a rule given by index, name (or class name if unique), or object."""
        if isinstance(rule, int):
            if not 0 <= rule < len(self.rules):
                raise IndexError(f"rule: index {rule} out of range for {len(self.rules)} rules")
            return rule
        if isinstance(rule, Rule):
            for i, r in enumerate(self.rules):
                if r is rule:
                    return i
            raise ValueError(f"rule: {rule.label} is not one of this simulation's rules")
        hits = [i for i, r in enumerate(self.rules) if r.name == rule] or [
            i for i, r in enumerate(self.rules) if type(r).__name__ == rule]
        if len(hits) != 1:
            raise ValueError(f"rule: {rule!r} matches {len(hits)} rules; use an index or give rules names")
        return hits[0]

    def set_params(self, rule: int | str | Rule, **params: Any) -> Rule:
        """Change parameters of one rule (numbers or ``[B]`` tensors for per-world values)."""
        i = self.rule_index(rule)
        old = self.rules[i]
        try:
            new = dataclasses.replace(old, **params)
        except TypeError as err:
            raise TypeError(f"set_params: {old.label} has no such parameter ({err})") from None
        new = self._bind(new, f"rules[{i}]")
        self.rules[i] = new
        radius = self.search_radius
        if radius is not None and (self.search is None or radius > self.search.radius):
            self.search = self._make_search()
        self._accel_cache = None
        return new

    def to(self, device: torch.device | str) -> "Simulation":
        """Move the state, the rules' tensors and the neighbor search to ``device`` (in place)."""
        device = resolve_device(device)
        self.scene = dataclasses.replace(self.scene, device=device)
        self.rules = [_move_rule(r, device) for r in self.rules]
        self.state = self.state.to(device)
        self.search = self._make_search()
        self._accel_cache = None
        return self

    # ------------------------------------------------------------------ read-back
    def numpy(self) -> dict[str, np.ndarray]:
        """The state as numpy arrays (copied to the CPU)."""
        return self.state.numpy()

    def energy(self, state: ParticleState | None = None) -> dict[str, Tensor]:
        """Kinetic, potential (of the conservative rules) and total energy per world ``[B]`` (unit masses)."""
        state = self.state if state is None else state
        alive = state.alive_mask()
        kinetic = 0.5 * torch.where(alive, (state.vel * state.vel).sum(-1), 0.0).sum(1)
        ctx = self._context(state, self.dt, self._default_neighbors(check=True))
        potential = torch.zeros_like(kinetic)
        for i, rule in enumerate(self.rules):
            if rule.conservative:
                ctx.rule_index = i
                potential = potential + rule.potential(ctx)
        return {"kinetic": kinetic, "potential": potential, "total": kinetic + potential}

    def __repr__(self) -> str:
        rules = ", ".join(r.label for r in self.rules)
        return (f"Simulation(B={self.num_worlds}, N={self.num_particles}, D={self.scene.dim}, dt={self.dt}, "
                f"{self.integrator}, {self.device}, rules=[{rules}])")
