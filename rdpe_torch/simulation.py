"""``Simulation``: the runner of a scene stepped over B worlds at once.

A simulation owns the state, the neighbor capacity and the diagnostics, and steps the scene
with a :class:`~rdpe_torch.program.StepProgram`, the pure step built from its rules. The runner
checks what the program reports: a neighbor list or cell over capacity, or a radius beyond the
search, re-allocates and redoes the step (never truncating); a non-finite position or velocity
raises :class:`NonFiniteStateError` naming the channel and the first offending particles, and
the state before the step is kept. :meth:`run` batches these checks (one host synchronization
per block of steps on GPUs) and redoes a block step by step when one fails, so its result is the
same as checking every step.

A scene allocates only what its rules need: no spatial hash without neighbor rules, no
``type``/``alive``/``age`` channel that no rule or spawn asks for.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import warnings
from typing import Any, Callable, Literal, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from . import random as rnd
from .channels import channel_spec, channel_values
from .fields import Field, field_grid, initial_values
from .pairwise.backends import DenseBackend, FusedBackend, choose_backend
from .pairwise.terms import radius_bound
from .params import Input
from .program import BUILTIN_CHANNELS, StepInfo, StepProgram, nonfinite
from .progress import progress_bar
from .rules.base import Rule
from .rules.context import PairGeometry
from .rules.slots import check_partners, mark_roles
from .scene import Scene, parse_bounds, parse_periodic, resolve_device
from .spatial import Grid, NeighborCapacity, NeighborSearch, estimate_capacity
from .spawn import Spawn, SpawnContext, Spawner
from .state import ParticleState
from .threads import applied as threads_applied

Integrator = Literal["euler", "verlet"]

__all__ = ["NonFiniteStateError", "Simulation", "StepInfo", "ensure_finite", "resolve_device"]


class NonFiniteStateError(FloatingPointError):
    """A step (or a given state) produced NaN or inf positions or velocities."""


def ensure_finite(state: ParticleState, when: str) -> None:
    """Raise :class:`NonFiniteStateError` naming each bad channel and its first (world, particle) pairs."""
    if not bool(nonfinite(state)):
        return
    found = []
    for name in ("vel", "pos"):
        bad = ~torch.isfinite(getattr(state, name)).all(-1)
        if bool(bad.any()):
            listed = ", ".join(f"(world {w}, particle {n})" for w, n in bad.nonzero()[:5].tolist())
            found.append(f"{name} at {listed}")
    raise NonFiniteStateError(f"non-finite values {when}: {'; '.join(found)}; the state before it is kept")


def _threaded(method):
    """Run a stepping method with the thread count of :mod:`rdpe_torch.threads` for the scene's size."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with threads_applied(self.num_worlds * self.num_particles, self.device):
            return method(self, *args, **kwargs)

    return wrapper


def _moved(value: Any, device: torch.device) -> Any:
    """``value`` with every tensor inside it (rules, dataclasses, tuples, lists, dicts) on ``device``."""
    if isinstance(value, Tensor):
        return value.to(device)
    if dataclasses.is_dataclass(value) and not isinstance(value, type) and not isinstance(value, Input):
        changes = {}
        for f in dataclasses.fields(value):
            if not f.init:
                continue
            old = getattr(value, f.name)
            new = _moved(old, device)
            if new is not old:
                changes[f.name] = new
        return dataclasses.replace(value, **changes) if changes else value
    if isinstance(value, (tuple, list)):
        items = [_moved(v, device) for v in value]
        return type(value)(items) if any(a is not b for a, b in zip(items, value)) else value
    if isinstance(value, dict):
        items = {k: _moved(v, device) for k, v in value.items()}
        return items if any(items[k] is not value[k] for k in value) else value
    return value


def _move_rule(rule: Rule, device: torch.device) -> Rule:
    return _moved(rule, device)


def _inputs_of(value: Any) -> list[Input]:
    """Every ``Input`` inside a rule: its fields, nested rules, dataclasses, tuples, lists, dicts."""
    if isinstance(value, Input):
        return [value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return [found for f in dataclasses.fields(value) for found in _inputs_of(getattr(value, f.name))]
    if isinstance(value, (tuple, list)):
        return [found for v in value for found in _inputs_of(v)]
    if isinstance(value, dict):
        return [found for v in value.values() for found in _inputs_of(v)]
    return []


def _check_arguments(num_particles, num_worlds, world_offset, dim, dt, substeps, integrator, nan_policy, dtype,
                     seed) -> None:
    def count(name, value, low):
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
            raise ValueError(f"{name}: expected an int >= {low}, got {value!r}")

    count("num_particles", num_particles, 0)
    count("num_worlds", num_worlds, 1)
    count("world_offset", world_offset, 0)
    count("substeps", substeps, 1)
    if dim not in (2, 3):
        raise ValueError(f"dim: expected 2 or 3, got {dim!r}")
    if not (isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a positive number of seconds, got {dt!r}")
    if integrator not in ("euler", "verlet"):
        raise ValueError(f"integrator: expected 'euler' or 'verlet', got {integrator!r}")
    if nan_policy not in ("raise", "quarantine"):
        raise ValueError(f"nan_policy: expected 'raise' or 'quarantine', got {nan_policy!r}")
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise ValueError(f"dtype: expected a floating-point torch dtype, got {dtype}")
    if dtype in (torch.float16, torch.bfloat16):
        raise ValueError(f"dtype: {dtype} is not supported for the particle state: half precision cannot hold "
                         f"positions, squared distances and their small guards (1e-4) accurately; use torch.float32 "
                         f"(or float64)")
    rnd.check_seed(seed)


_CONSTRUCTOR = ("num_particles", "num_worlds", "dim", "bounds", "periodic", "spawn", "dt", "substeps", "integrator",
                "seed", "world_offset", "dtype", "channels", "num_types", "cell_size", "max_neighbors",
                "neighbor_strategy", "neighbor_method", "check_finite", "nan_policy", "fields", "cuda_graphs")


class Simulation:
    """Particles of B worlds stepped by a list of rules.

    Args:
        num_particles: N, particles per world (a fixed pool; dead slots stay allocated).
        rules: the rules, applied in this order (see :mod:`rdpe_torch.program` for the stages).
        num_worlds: B, worlds stepped together.
        dim: 2 or 3.
        bounds: the box: a half-size ``b`` (``[-b, b]`` on every axis, rdpe's ``with_bounds``),
            ``(lower, upper)`` numbers, or per-axis sequences. Walls and spawns use it.
        periodic: which axes wrap: None (the axes the rules declare: a :class:`WrapWalls`
            rule wraps its axes), a bool for all axes, or one bool per axis.
        spawn: a :class:`Spawn` or a callable ``SpawnContext -> {"pos": ..., "vel": ..., ...}``.
        dt: seconds per step. substeps: sub-steps per step (each ``dt / substeps``).
        integrator: ``"euler"`` (semi-implicit, rdpe's) or ``"verlet"`` (velocity Verlet for the
            conservative rules, the others applied in the first half kick; velocity bounds such
            as SpeedLimit act again after the final kick).
        seed: the base seed, a non-negative int (every bit counts); world w's seed derives from it.
        world_offset: the global index of this batch's first world, for a shard of a larger
            batch (see :mod:`rdpe_torch.distributed`): world i here is world
            ``world_offset + i`` there, with the same seed and hence the same trajectory.
        device, dtype: where and in what precision the state lives.
        channels: user channels by name: a component count for a float channel (0 for ``[B, N]``, C
            for ``[B, N, C]``), or a :class:`~rdpe_torch.channels.Channel` (float, int or bool, a default).
        num_types: the number of particle types, if not implied by ``spawn.types``.
        cell_size: the spatial hash's cell (default: the largest neighbor radius; smaller is an error).
        max_neighbors, neighbor_strategy: an optional neighbor cap (``"first"`` = rdpe's
            candidate order, ``"nearest"``); default exact.
        neighbor_method: how pair terms are evaluated (one backend, chosen here; see
            ``Simulation.backend``): ``"auto"`` (exact edge lists on the CPU, the fused kernel
            on CUDA with Triton, padded lists elsewhere), ``"compact"`` (edge lists),
            ``"padded"`` (padded lists, no host synchronization), ``"triton"``/``"fused"``
            (the fused kernel).
        check_finite: check positions and velocities after every step (see ``nan_policy``).
        fields: grid fields of the scene (:class:`rdpe_torch.fields.Field`); none by default.
        nan_policy: what a non-finite position or velocity does. ``"raise"``: the step raises
            :class:`NonFiniteStateError` naming the channel and the first bad particles, and the
            state before it is kept. ``"quarantine"``: the bad particles are killed (``alive``
            cleared, position and velocity restored to their start-of-step values) and counted
            in ``diagnostics["quarantined"]``; the step goes on, with no host synchronization.
        cuda_graphs: on CUDA with a backend that never synchronizes (the fused kernel, padded
            lists), :meth:`run` replays the step as one CUDA graph per step, checking once per
            block (a failed capture warns and steps eagerly).

    Attributes:
        state: the current :class:`ParticleState`.
        inputs: the current value ``[B]`` of each :class:`~rdpe_torch.params.Input` of the rules.
        backend: the pair backend (``backend.name``, ``backend.reason``).
        search: the neighbor search (grid, radius, capacity, re-allocations), None without neighbor rules.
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
        periodic: bool | Sequence[bool] | None = None,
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
        neighbor_method: str = "auto",
        check_finite: bool = True,
        nan_policy: Literal["raise", "quarantine"] = "raise",
        fields: Sequence[Field] = (),
        cuda_graphs: bool = True,
    ) -> None:
        _check_arguments(num_particles, num_worlds, world_offset, dim, dt, substeps, integrator, nan_policy, dtype, seed)
        device = resolve_device(device)
        rules = list(rules)
        for i, rule in enumerate(rules):
            if not isinstance(rule, Rule):
                raise TypeError(f"rules[{i}]: expected a Rule, got {type(rule).__name__}")
        num_types = self._check_spawn(spawn, num_particles, num_types)
        channels = {name: channel_spec(name, spec) for name, spec in (channels or {}).items()}
        for name in channels:
            if name in BUILTIN_CHANNELS or name in ("pos", "vel") or not isinstance(name, str):
                raise ValueError(f"channels[{name!r}]: expected a new name (not a built-in field)")
        channels = mark_roles({**self._declared_channels(rules), **channels}, rules)  # bond lists, inboxes
        lower, upper = parse_bounds(bounds, dim)
        declared = {a for rule in rules for a in rule.periodic_axes(dim)}
        wraps = parse_periodic(periodic, dim, declared)
        grids = self._field_grids(fields, dim, lower, upper, wraps, float(dt) / substeps)
        self.scene = Scene(dim, num_worlds, num_particles, lower, upper, wraps, device, dtype, channels, num_types, grids)
        self.rules = [self.bind_rule(rule, f"rules[{i}]") for i, rule in enumerate(rules)]
        self.needs = frozenset().union(*(r.requires() for r in self.rules)) if self.rules else frozenset()
        if nan_policy == "quarantine":
            self.needs = self.needs | {"alive"}
        for name in self.needs - set(BUILTIN_CHANNELS):
            if name not in channels:
                raise ValueError(f"channels: a rule needs the channel {name!r}; declare it, e.g. channels={{{name!r}: 0}}")
        self.spawn = spawn
        self._config = {"dt": float(dt), "substeps": substeps, "integrator": integrator, "nan_policy": nan_policy}
        self._arguments = {k: v for k, v in locals().items() if k in _CONSTRUCTOR}
        self._arguments.update(rules=list(rules), device=device)  # the rules as given, not as bound
        self.check_finite = check_finite
        self.diagnostics: dict[str, Tensor] = {}
        self.cell_size, self.max_neighbors, self.neighbor_strategy = cell_size, max_neighbors, neighbor_strategy
        self.neighbor_method = neighbor_method
        self.inputs: dict[str, Tensor] = {}
        self._input_specs: dict[str, Input] = {}
        for rule in self.rules:
            for slot in _inputs_of(rule):
                known = self._input_specs.setdefault(slot.name, slot)
                if known.per_particle != slot.per_particle:
                    raise ValueError(f"inputs: {slot.name!r} is declared with two shapes ({known} and {slot})")
                self.inputs.setdefault(slot.name, torch.full(slot.shape(num_worlds, num_particles), float(slot.default),
                                                             dtype=dtype, device=device))
        self.search = self._make_search()
        dense = self.search is None or self.search.hash.uses_dense(num_worlds * num_particles)
        self.backend, self._list_method = choose_backend(neighbor_method, device, dtype, dim, dense, max_neighbors is not None,
                                                         self.scene.channel_kinds)
        self._program: StepProgram | None = None
        self._program_key: tuple = ()
        self._carry: tuple[ParticleState, Tensor] | None = None
        self.deferred: list[StepInfo] = []
        """Step flags not yet checked (deferred checks, graph replays); :meth:`resolve_deferred` checks
        them. A front end that runs steps itself (the env's graphed step) appends its flags here."""
        self.cuda_graphs = cuda_graphs
        self._graph = None
        self._energy: Any = None  # the energy watch: None (not started), False (off), or [start, scale, steps]
        self.world_offset = world_offset
        self.state = self._spawn(rnd.derive_seeds(seed, num_worlds, device, world_offset))
        self._check_fusion()
        self._infer_types()
        if check_finite:
            ensure_finite(self.state, "in the initial state")

    # ------------------------------------------------------------------ setup
    @staticmethod
    def _check_spawn(spawn: Any, num_particles: int, num_types: int | None) -> int | None:
        if isinstance(spawn, Spawn):
            spawn.check(num_particles)
            return spawn.num_types if num_types is None else num_types
        if not callable(spawn):
            raise TypeError(f"spawn: expected a Spawn or a callable, got {type(spawn).__name__}")
        return num_types

    @staticmethod
    def _declared_channels(rules: Sequence[Rule]) -> dict:
        """The channels rules declare themselves (:meth:`Rule.declared_channels`); two different
        declarations of one name are an error."""
        found: dict = {}
        for i, rule in enumerate(rules):
            for name, spec in rule.declared_channels().items():
                spec = channel_spec(name, spec)
                if name in found and found[name] != spec:
                    raise ValueError(f"rules[{i}] ({rule.label}): declares the channel {name!r} as {spec}, another "
                                     f"rule as {found[name]}; declare it once with channels={{{name!r}: ...}}")
                found[name] = spec
        return found

    @staticmethod
    def _field_grids(fields: Sequence[Field], dim: int, lower, upper, periodic, dt: float) -> dict:
        grids = {}
        for spec in fields:
            grid = field_grid(spec, dim, lower, upper, periodic)
            if spec.name in grids:
                raise ValueError(f"fields: two fields are named {spec.name!r}")
            grid.substeps(dt)  # the stability check, at construction
            grids[spec.name] = grid
        return grids

    def bind_rule(self, rule: Rule, where: str) -> Rule:
        """``rule`` prepared for this scene and validated; errors name it as ``where`` (e.g. ``rules[2]``)."""
        rule = rule.prepare(self.scene)
        try:
            rule.validate(self.scene)
        except (ValueError, TypeError) as err:
            raise type(err)(f"{where} ({rule.label}): {err}") from None
        return rule

    @staticmethod
    def radius_of(rules: Sequence[Rule]) -> float | None:
        """The largest neighbor radius of ``rules`` (None if none reads neighbors; syncs for tensors)."""
        radii = []
        for rule in rules:
            for radius in [t.radius for t in rule.pair_terms()] + [rule.neighbor_radius()]:
                if isinstance(radius, Input):
                    raise ValueError(f"{rule.label}: a neighbor radius cannot be an Input (the search radius is fixed "
                                     f"when the scene is built); give a number or a [B] tensor and change it with "
                                     f"set_params")
                if radius is not None:
                    radii.append(radius_bound(radius))
        return max(radii) if radii else None

    @property
    def search_radius(self) -> float | None:
        """The largest neighbor radius of all rules (None if no rule reads neighbors)."""
        return self.radius_of(self.rules)

    def _make_search(self, radius: float | None = None) -> NeighborSearch | None:
        radius = self.search_radius if radius is None else radius
        if radius is None:
            return None
        scene = self.scene
        grid = Grid.covering(radius, scene.lower, scene.upper, periodic=scene.periodic, cell_size=self.cell_size)
        old = getattr(self, "search", None)
        search = NeighborSearch(grid, radius, scene.num_worlds, max_neighbors=self.max_neighbors,
                                strategy=self.neighbor_strategy)
        if old is not None:
            search.slack, search.reallocations = old.slack, old.reallocations
            search.capacity = old.capacity if old.radius == radius else None
        return search

    def cover(self, rules: Sequence[Rule] | None = None) -> None:
        """Make the search radius cover every radius of ``rules`` (default: the simulation's),
        however they were set (tensors grown in place, learned radii); one host sync."""
        radius = self.radius_of(self.rules if rules is None else rules)
        if radius is not None and (self.search is None or radius > self.search.radius):
            self.search = self._make_search(radius)

    def _spawn(self, seeds: Tensor) -> ParticleState:
        scene = self.scene
        b, n, d = scene.num_worlds, scene.num_particles, scene.dim
        fields = dict(self.spawn(SpawnContext(scene, seeds)))
        unknown = set(fields) - set(BUILTIN_CHANNELS) - {"pos", "vel"} - set(scene.channels)
        if unknown:
            raise ValueError(f"spawn: returned unknown fields {sorted(unknown)}")
        pos = fields.get("pos")
        if not isinstance(pos, Tensor) or pos.shape != (b, n, d):
            raise ValueError(f"spawn: 'pos' must be a tensor of shape {(b, n, d)}, got {getattr(pos, 'shape', pos)}")
        pos = pos.to(device=scene.device, dtype=scene.dtype)
        vel = fields.get("vel")
        vel = torch.zeros_like(pos) if vel is None else vel.to(device=scene.device, dtype=scene.dtype)
        needs = self.needs | {k for k in BUILTIN_CHANNELS if k in fields}
        defaults = {"type": (torch.int64, 0), "alive": (torch.bool, True), "age": (scene.dtype, 0)}
        kw: dict[str, Any] = {}
        for name in BUILTIN_CHANNELS:
            if name in needs:
                dtype, fill = defaults[name]
                value = fields.get(name)
                kw[name] = torch.full((b, n), fill, dtype=dtype, device=scene.device) if value is None else value.to(scene.device, dtype)
        chans = {}
        for name, spec in scene.channels.items():
            value, dtype, shape = fields.get(name), spec.dtype(scene.dtype), spec.shape(b, n)
            if value is None:
                chans[name] = torch.full(shape, spec.default, dtype=dtype, device=scene.device)
            elif not isinstance(value, Tensor) or tuple(value.shape) != shape:
                raise ValueError(f"spawn: channel {name!r} must be a tensor of shape {shape}, got {getattr(value, 'shape', value)}")
            else:
                chans[name] = channel_values(f"spawn: channel {name!r}", value.to(scene.device), dtype)
        grids = {name: initial_values(grid, b, scene.dtype, scene.device) for name, grid in scene.fields.items()}
        state = ParticleState(pos, vel, channels=chans, fields=grids, seed=seeds.to(scene.device), **kw)
        check_partners(scene, state, self.rules, "spawn")
        capturing = state.type is not None and state.type.is_cuda and torch.cuda.is_current_stream_capturing()
        if state.type is not None and scene.num_types is not None and n and b and not capturing:  # checked eagerly
            low, top = int(state.type.min()), int(state.type.max())
            if low < 0 or top >= scene.num_types:
                raise ValueError(f"spawn: type ids must lie in [0, {scene.num_types}), got {low} to {top}")
        return state

    def _infer_types(self) -> None:
        """With no ``num_types`` given, take it from the spawned type ids and the ids rules give
        particles (``Convert.to_type``), and check the rules against it (a 2 x 2 interaction
        matrix cannot serve type 7)."""
        types = self.state.type
        if self.scene.num_types is not None or types is None or types.numel() == 0:
            return
        low = int(types.min())
        if low < 0:
            raise ValueError(f"spawn: type ids must be non-negative, got {low}")
        produced = [t for rule in self.rules for t in rule.produced_types()]
        self.scene = dataclasses.replace(self.scene, num_types=max([int(types.max())] + produced) + 1)
        for i, rule in enumerate(self.rules):
            try:
                rule.validate(self.scene)
            except (ValueError, TypeError) as err:
                raise type(err)(f"spawn: type ids reach {self.scene.num_types - 1}, but rules[{i}] ({rule.label}): "
                                f"{err}") from None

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

    # ------------------------------------------------------------------ programs
    def build_program(self, rules: Sequence[Rule] | None = None, *, capacity: NeighborCapacity | None = None,
                      sync_free: bool = False, method: str | None = None) -> StepProgram:
        """A :class:`StepProgram` of ``rules`` (default: the simulation's) with the current search.

        ``sync_free``: a backend that never synchronizes with the host (padded lists, or the fused
        kernel), for ``torch.compile``, CUDA graphs and training loops. ``capacity`` fixes the list
        widths (default: the current ones, allocated from the current state if there are none).
        """
        rules = self.rules if rules is None else list(rules)
        backend, list_method = self.backend, self._list_method
        if sync_free and backend.syncs:
            backend, list_method = DenseBackend(), "padded"
        if method is not None:
            list_method = method
        search = self.search
        plan = None if search is None else search.plan(list_method)
        if plan is not None and capacity is not None:
            plan = dataclasses.replace(plan, capacity=capacity)
        program = StepProgram(self.scene, rules, dt=self.dt, substeps=self.substeps, integrator=self.integrator,
                              backend=backend, neighbors=plan, hashing=None if search is None else search.hash,
                              nan_policy=self._checks())
        if plan is not None and plan.capacity is None and self._needs_lists(program):
            table = search.hash.build(self.state.pos, self.state.alive)
            program.neighbors = dataclasses.replace(plan, capacity=search.allocate(table, self.state.pos))
        return program

    def _checks(self) -> str | None:
        return self.nan_policy if self.check_finite else None

    @staticmethod
    def _needs_lists(program: StepProgram) -> bool:
        backend = program.backend
        if program.reads_lists or isinstance(backend, DenseBackend):
            return True
        if isinstance(backend, FusedBackend):
            return bool(backend.split(program.terms)[1]) or bool(backend.split(program.conservative_terms)[1])
        return False

    @property
    def program(self) -> StepProgram:
        """The current step program (rebuilt when the rules, the search or the capacity change)."""
        key = (tuple(id(r) for r in self.rules), self.search.plan(self._list_method) if self.search else None)
        if self._program is None or key != self._program_key:
            self._program = self.build_program()
            key = (tuple(id(r) for r in self.rules), self.search.plan(self._list_method) if self.search else None)
            self._program_key = key
        return self._program

    # ------------------------------------------------------------------ stepping
    def _accel_for(self, state: ParticleState) -> Tensor | None:
        carry = self._carry
        return carry[1] if carry is not None and carry[0] is state else None

    def _attempt(self, state: ParticleState) -> tuple[ParticleState, StepInfo]:
        """One step from ``state`` with the current program (unchecked)."""
        new, info = self.program(state, self.inputs, self._accel_for(state))
        return new, info

    def _problem(self, info: StepInfo) -> str | None:
        """What a step's report asks the runner to redo (one host sync), after fixing it."""
        if info.radius is not None and self.search is not None and float(info.radius) > self.search.radius:
            self.cover()
            return "radius"
        if info.overflow is not None and bool(info.overflow):
            # a padded search that overflowed a cell saw only part of the candidates: its
            # ``needed`` is a lower bound, so the exact count of the current state is taken too
            table = self.search.hash.build(self.state.pos, self.state.alive)
            exact = estimate_capacity(table, self.state.pos, self.search.radius, slack=1.0)
            seen = info.needed.tolist()
            self.search.grow((max(seen[0], exact.neighbors), max(seen[1], exact.cell)))
            return "capacity"
        return None

    @_threaded
    def advance(self, state: ParticleState, *, check: bool = True) -> ParticleState:
        """The state one step (``substeps`` sub-steps) after ``state``; changes nothing on
        ``self`` but the neighbor capacity. With ``check=False`` nothing is verified."""
        while True:
            new, info = self.program(state, self.inputs)
            if not check or self._problem(info) is None:
                return new

    @_threaded
    def step(self, *, check: bool = True) -> ParticleState:
        """Advance every world by ``dt``; returns the new state (also ``self.state``).

        Checked (default): neighbor lists are complete and positions and velocities finite (if
        ``check_finite``), at the cost of host synchronizations; :meth:`run` batches them. With
        ``check=False`` nothing synchronizes: the step's flags are kept until
        :meth:`resolve_deferred` (what the environments do on GPUs).
        """
        if check:
            self._start_energy_watch()
        while True:
            new, info = self._attempt(self.state)
            if not check:
                self.deferred.append(info)
                break
            if self._problem(info) is None:
                break
        if check and self.check_finite and self.nan_policy == "raise":
            ensure_finite(new, f"after step {int(self.state.step.max()) + 1}")
        self._commit(new, info)
        if check:
            self._watch_energy(1)
        return new

    ENERGY_EVERY = 64
    """Steps between two looks at the total energy of a conservative scene (see :meth:`_watch_energy`)."""

    def _watch_energy(self, steps: int) -> None:
        """In a scene of conservative and dissipative rules only, the total energy cannot grow:
        warn once if it grows by orders of magnitude (an unstable dt, overlapping starts), which
        no finiteness check catches. One energy evaluation every :attr:`ENERGY_EVERY` steps."""
        if not self._energy:
            return
        self._energy[2] += steps
        if self._energy[2] < self.ENERGY_EVERY:
            return
        self._energy[2] = 0
        start, scale, _ = self._energy
        now = self.energy()["total"]
        grown = now - start > 100 * scale
        if bool(grown.any()):
            w = int(grown.nonzero()[0, 0])
            warnings.warn(f"the total energy of world {w} grew from {float(start[w]):.3g} to {float(now[w]):.3g} in a "
                          f"scene of conservative and dissipative rules only (it cannot grow): the integration is "
                          f"unstable; use a smaller dt (now {self.dt}), substeps, a guard (LennardJones.max_force) "
                          f"or integrator='verlet'", RuntimeWarning, stacklevel=3)
            self._energy = False

    def _start_energy_watch(self) -> None:
        """The reference energy of :meth:`_watch_energy`, taken before the first checked step."""
        if self._energy is not None:
            return
        rules = self.rules
        if not rules or not any(r.conservative for r in rules) or not all(r.conservative or r.dissipative for r in rules):
            self._energy = False
            return
        energy = self.energy()
        self._energy = [energy["total"], (energy["total"].abs() + energy["kinetic"]).clamp(min=1e-12), 0]

    def _commit(self, new: ParticleState, info: StepInfo) -> None:
        self.state = new
        self._carry = (new, info.accel) if info.accel is not None else None
        for name, value in info.reports.items():
            self.diagnostics[name] = self.diagnostics[name] + value if name in self.diagnostics else value

    def resolve_deferred(self) -> tuple[bool, bool]:
        """With unchecked steps: whether a neighbor list overflowed (or a radius outgrew the
        search) and whether a position or velocity became non-finite since the last call (one
        host synchronization). On overflow the capacity has been grown; the steps in between
        used incomplete lists, so callers that cannot redo them must report it."""
        infos, self.deferred = self.deferred, []
        overflowed = False
        for info in infos:
            overflowed = (self._problem(info) is not None) or overflowed
        bad = bool(torch.stack([i.nonfinite for i in infos]).any()) if infos and self._raises() else False
        return overflowed, bad

    def _raises(self) -> bool:
        return self.check_finite and self.nan_policy == "raise"

    @_threaded
    def run(self, steps: int, *, progress: bool = False, callback: Callable[[int, ParticleState], None] | None = None,
            check_every: int | None = None) -> ParticleState:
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
        if not (isinstance(steps, int) and not isinstance(steps, bool) and steps >= 0):
            raise ValueError(f"steps: expected a non-negative int, got {steps!r}")
        if check_every is None:
            check_every = 1 if self.device.type == "cpu" else 16
        if callback is not None:
            check_every = 1
        if not (isinstance(check_every, int) and check_every >= 1):
            raise ValueError(f"check_every: expected a positive int, got {check_every!r}")
        bar = progress_bar(steps, progress)
        done = 0
        try:
            while done < steps:
                block = min(check_every, steps - done)
                if block == 1:
                    self.step()
                    if callback is not None:
                        callback(done, self.state)
                else:
                    self._run_block(block)
                done += block
                bar.update(block)
        finally:
            bar.close()
        return self.state

    def _graphed(self):
        """The current program captured in a CUDA graph, or None where graphs do not apply
        (the CPU, a backend that synchronizes, ``cuda_graphs=False``, or a failed capture)."""
        if not (self.cuda_graphs and self.device.type == "cuda" and not self.backend.syncs):
            return None
        program = self.program
        if self._graph is None or self._graph.program is not program:
            from .graphs import GraphedStep  # noqa: PLC0415

            try:
                self._graph = GraphedStep(program, self.state, self.inputs, self._accel_for(self.state))
            except Exception as err:  # a host synchronization inside the step: step eagerly from now on
                warnings.warn(f"CUDA graph capture of the step failed ({type(err).__name__}: {err}); stepping eagerly",
                              RuntimeWarning, stacklevel=3)
                self.cuda_graphs, self._graph = False, None
        return self._graph

    def _run_graphed(self, graph, block: int) -> bool:
        """``block`` steps as graph replays; False (nothing changed) if a check failed."""
        graph.load(self.state, self.inputs, self._accel_for(self.state))
        graph.replay(block)
        flags = [graph.overflow] + ([graph.nonfinite] if self._raises() else [])
        failed = bool(torch.stack(flags).any())
        if self.search is not None and not failed and self.program.radius_needed() is not None:
            failed = float(graph.radius) > self.search.radius
        if failed:
            return False
        self.state = graph.state.clone()
        self._carry = (self.state, graph.accel.clone()) if graph.accel is not None else None
        for name, value in graph.reports.items():
            self.diagnostics[name] = self.diagnostics[name] + value.clone() if name in self.diagnostics else value.clone()
        return True

    def _run_block(self, block: int) -> None:
        self._start_energy_watch()
        graph = self._graphed()
        if graph is not None:
            if not self._run_graphed(graph, block):
                for _ in range(block):  # redo step by step, checked (re-allocating where needed)
                    self.step()
            else:
                self._watch_energy(block)
            return
        start, carry = self.state, self._carry
        state, infos = start, []
        for _ in range(block):
            new, info = self._attempt(state)
            self._carry = (new, info.accel) if info.accel is not None else None
            state = new
            infos.append(info)
        flags = [i.overflow for i in infos if i.overflow is not None]
        flags += [i.nonfinite for i in infos] if self._raises() else []
        radii = [i.radius for i in infos if i.radius is not None]
        failed = bool(torch.stack(flags).any()) if flags else False
        if radii and self.search is not None:
            failed = failed or float(torch.stack(radii).amax()) > self.search.radius
        if failed:
            self.state, self._carry = start, carry
            for _ in range(block):
                self.step()
            return
        self.state = state
        for info in infos:
            for name, value in info.reports.items():
                self.diagnostics[name] = self.diagnostics[name] + value if name in self.diagnostics else value
        self._watch_energy(block)

    @_threaded
    def trajectory(self, steps: int, every: int = 1, fields: Sequence[str] = ("pos",)) -> dict[str, Tensor]:
        """Run ``steps`` steps, recording ``fields`` every ``every`` steps (the start included): ``[T, B, N, ...]``."""
        if not (isinstance(every, int) and every >= 1):
            raise ValueError(f"every: expected a positive int, got {every!r}")
        for name in fields:
            if self.state.get(name) is None:
                raise ValueError(f"fields: the state has no field {name!r} (it has {sorted(self.state.tensors())})")
        frames = {name: [self.state.get(name)] for name in fields}
        for i in range(steps):
            self.step()
            if (i + 1) % every == 0:
                for name in fields:
                    frames[name].append(self.state.get(name))
        return {name: torch.stack(values) for name, values in frames.items()}

    def step_function(self, capacity: NeighborCapacity | None = None, method: Literal["padded", "triton"] = "padded"
                      ) -> Callable[[ParticleState], tuple[ParticleState, StepInfo]]:
        """A pure, synchronization-free step ``state -> (new_state, info)`` for ``torch.compile``,
        CUDA graphs or a training loop.

        Pair terms use the fused kernel (CUDA) or padded lists (elsewhere, built with ``method``)
        with a fixed ``capacity`` (default: the current one, allocated from ``self.state`` if
        there is none). Nothing is checked inside: ``info`` carries ``overflow`` (a list or a
        cell did not fit: redo with the larger ``needed``), ``radius``, ``nonfinite`` and the
        step's ``reports``. The rules are those of the simulation when this is called.
        """
        program = self.build_program(capacity=capacity, sync_free=True, method=method)
        inputs = self.inputs

        def step(state: ParticleState) -> tuple[ParticleState, StepInfo]:
            return program(state, inputs)

        step.program = program  # type: ignore[attr-defined]
        return step

    # ------------------------------------------------------------------ control
    def _world_mask(self, mask: Any) -> Tensor:
        b = self.num_worlds
        if mask is None:
            return torch.ones(b, dtype=torch.bool, device=self.device)
        mask = torch.as_tensor(np.asarray(mask) if not isinstance(mask, Tensor) else mask, device=self.device)
        if mask.dtype != torch.bool or mask.shape != (b,):
            raise ValueError(f"mask: expected a bool mask of shape ({b},), got {mask.dtype} {tuple(mask.shape)}")
        return mask

    def reset(self, mask: Any = None, seed: int | None = None, world_seeds: Tensor | None = None) -> ParticleState:
        """Start the worlds in ``mask`` (bool ``[B]``; all if None) afresh; the others are untouched.

        Without ``seed`` each reset world moves on to the next seed of its own chain, so its new
        episode depends only on its own history; with ``seed`` the reset worlds take the seeds a
        new simulation with that seed would give them. ``world_seeds`` (int64 ``[B]``, as
        ``state.seed`` holds them, e.g. from :func:`rdpe_torch.random.derive_seeds`) gives each
        reset world its own seed instead, whatever its slot; not with ``seed``.
        """
        mask = self._world_mask(mask)
        old = self.state.seed
        if seed is not None:
            rnd.check_seed(seed)
        if world_seeds is not None:
            if seed is not None:
                raise ValueError("world_seeds: pass either seed or world_seeds, not both")
            if not isinstance(world_seeds, Tensor) or world_seeds.dtype != torch.int64 or world_seeds.shape != old.shape:
                raise ValueError(f"world_seeds: expected an int64 tensor of shape {tuple(old.shape)}, got "
                                 f"{getattr(world_seeds, 'dtype', type(world_seeds).__name__)} "
                                 f"{tuple(getattr(world_seeds, 'shape', ()))}")
            fresh = world_seeds.to(old.device)
        else:
            fresh = rnd.next_seeds(old) if seed is None else rnd.derive_seeds(seed, self.num_worlds, self.device, self.world_offset)
        seeds = torch.where(mask, fresh, old)
        self.state = self.state.where(mask, self._spawn(seeds))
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
        check_partners(self.scene, state, self.rules, "set_state")
        self.state = state

    def rule_index(self, rule: int | str | Rule) -> int:
        """The position of a rule given by index, name (or class name if unique), or object."""
        if isinstance(rule, int) and not isinstance(rule, bool):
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

    def set_params(self, rule: int | str | Rule, /, **params: Any) -> Rule:
        """Change parameters of one rule (numbers or ``[B]`` tensors for per-world values; checked
        like at construction). A larger radius grows the neighbor search. ``rule`` is
        positional-only, so a nested rule's field named ``rule`` (``Typed``) can be set too."""
        i = self.rule_index(rule)
        old = self.rules[i]
        try:
            new = dataclasses.replace(old, **params)
        except TypeError as err:
            raise TypeError(f"set_params: {old.label} has no such parameter ({err})") from None
        for slot in _inputs_of(new):
            if slot.name not in self.inputs:
                raise ValueError(f"set_params: {slot!r} is a new input; inputs are fixed at construction")
        self.rules[i] = self.bind_rule(new, f"rules[{i}]")
        self.cover()
        return self.rules[i]

    def set_inputs(self, *, check: bool = True, **values: Any) -> None:
        """Set the current value of inputs by name: a number or a tensor of the input's shape
        (``[B]``, or ``[B, N(, C)]`` per particle), checked for shape, device and (with ``check``,
        one host sync) finiteness. The next steps read them (no rule is rebuilt)."""
        for name, value in values.items():
            spec = self._input_specs.get(name)
            if spec is None:
                raise KeyError(f"set_inputs: no input named {name!r} (inputs: {sorted(self.inputs)})")
            shape = spec.shape(self.num_worlds, self.num_particles)
            if isinstance(value, (int, float)) and not isinstance(value, bool):
                value = torch.full(shape, float(value), dtype=self.scene.dtype, device=self.device)
            elif not isinstance(value, Tensor) or tuple(value.shape) != shape:
                raise ValueError(f"set_inputs: {name} expected a number or a tensor of shape {shape}, got "
                                 f"{tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__}")
            elif value.device != self.device:
                raise ValueError(f"set_inputs: {name} is on {value.device}, the simulation on {self.device}")
            if check and not bool(torch.isfinite(value).all()):
                raise ValueError(f"set_inputs: {name} holds non-finite values")
            self.inputs[name] = value.to(self.scene.dtype)

    def to(self, device: torch.device | str) -> "Simulation":
        """Move the state, the rules' tensors, the inputs and the neighbor search to ``device`` (in place)."""
        device = resolve_device(device)
        before = self.state
        self.scene = dataclasses.replace(self.scene, device=device)
        self.rules = [_move_rule(r, device) for r in self.rules]
        self.inputs = {k: v.to(device) for k, v in self.inputs.items()}
        self.state = self.state.to(device)
        dense = self.search is None or self.search.hash.uses_dense(self.num_worlds * self.num_particles)
        self.backend, self._list_method = choose_backend(self.neighbor_method, device, self.scene.dtype, self.scene.dim,
                                                         dense, self.max_neighbors is not None, self.scene.channel_kinds)
        self.search = self._make_search()
        self._program = None
        self._moved_runner_state(device, before)
        return self

    @property
    def input_specs(self) -> dict[str, Input]:
        """The declared :class:`~rdpe_torch.params.Input` of every input slot, by name (a copy)."""
        return dict(self._input_specs)

    @property
    def carried_acceleration(self) -> Tensor | None:
        """Velocity Verlet's acceleration at the current positions (None: recomputed at the next step)."""
        carry = self._carry
        return carry[1] if carry is not None and carry[0] is self.state else None

    @carried_acceleration.setter
    def carried_acceleration(self, accel: Tensor | None) -> None:
        self._carry = None if accel is None else (self.state, accel)

    # ------------------------------------------------------------------ configuration
    @property
    def dt(self) -> float:
        """The time step (s); read-only: ``sim.replace(dt=...)`` gives a simulation with another."""
        return self._config["dt"]

    @property
    def substeps(self) -> int:
        return self._config["substeps"]

    @property
    def integrator(self) -> str:
        return self._config["integrator"]

    @property
    def nan_policy(self) -> str:
        return self._config["nan_policy"]

    def __setattr__(self, name: str, value: Any) -> None:
        if name in ("dt", "substeps", "integrator", "nan_policy"):
            raise AttributeError(f"Simulation.{name} is fixed when the step program is built (setting it would be "
                                 f"ignored); use sim = sim.replace({name}=...)")
        super().__setattr__(name, value)

    def replace(self, **changes: Any) -> "Simulation":
        """A new simulation with some constructor arguments changed (``dt``, ``integrator``,
        ``nan_policy``, ...), continuing from this one's state, inputs and diagnostics."""
        unknown = sorted(set(changes) - set(_CONSTRUCTOR) - {"rules", "device"})
        if unknown:
            raise TypeError(f"replace: unknown arguments {unknown} (known: {sorted(_CONSTRUCTOR)})")
        new = Simulation(**{**self._arguments, **changes})
        if new.num_worlds == self.num_worlds and new.num_particles == self.num_particles:
            state = self.state.to(new.device)
            try:
                new.set_state(state)
            except ValueError:  # the change allocates other channels (nan_policy="quarantine": alive)
                kept = {k: getattr(state, k) for k in ("pos", "vel", "time", "step") if k != "pos" or
                        state.pos.dtype == new.state.pos.dtype}
                new.set_state(new.state.replace(**kept))
            new.inputs.update({k: v.to(new.device) for k, v in self.inputs.items() if k in new.inputs})
        return new

    def _check_fusion(self) -> None:
        """``neighbor_method="fused"`` (or ``"triton"``) raises if a pair term cannot be fused; ``"auto"``
        warns once when a term falls back to lists on a fused backend."""
        if not isinstance(self.backend, FusedBackend) or not self.program.terms:
            return
        _, rest = self.backend.split(self.program.terms)
        if not rest:
            return
        why = "; ".join(f"{self.rules[b.key[0][0]].label} term {b.key[1]!r}: {self.backend.reasons.get(b.key, '?')}"
                        for b in rest)
        if self.neighbor_method in ("fused", "triton"):
            raise ValueError(f"neighbor_method: {self.neighbor_method!r}, but these pair terms cannot be fused: {why} "
                             f"(use neighbor_method='auto' to run them on lists beside the kernel)")
        warnings.warn(f"pair terms run on padded lists beside the fused kernel: {why}", RuntimeWarning, stacklevel=3)

    def explain(self) -> str:
        """Which backend computes each pair term of the step, and why; the generated kernel's source."""
        return self.backend.explain(self.program.terms, [r.label for r in self.rules])

    def _moved_runner_state(self, device: torch.device, before: ParticleState) -> None:
        """``to()``'s part for what the runner keeps between steps: the diagnostics, the
        energy-watch reference, Verlet's carried acceleration, the unchecked steps' flags (a
        captured CUDA graph is dropped)."""
        self.diagnostics = {k: v.to(device) for k, v in self.diagnostics.items()}
        if self._energy:
            self._energy = [self._energy[0].to(device), self._energy[1].to(device), self._energy[2]]
        carry = self._carry
        self._carry = (self.state, carry[1].to(device)) if carry is not None and carry[0] is before else None
        self.deferred = [_moved(info, device) for info in self.deferred]
        self._graph = None

    def save(self, path: Any) -> None:
        """Write a checkpoint of this simulation's state to ``path`` (see :mod:`rdpe_torch.checkpoint`)."""
        from .checkpoint import save  # noqa: PLC0415

        save(self, path)

    def load(self, path: Any) -> "Simulation":
        """Resume from a checkpoint written by :meth:`save` for this scene (see :mod:`rdpe_torch.checkpoint`)."""
        from .checkpoint import load  # noqa: PLC0415

        return load(self, path)

    # ------------------------------------------------------------------ read-back
    def numpy(self) -> dict[str, np.ndarray]:
        """The state as numpy arrays (copied to the CPU)."""
        return self.state.numpy()

    @_threaded
    def energy(self, state: ParticleState | None = None) -> dict[str, Tensor]:
        """Kinetic, potential (of the conservative rules) and total energy per world ``[B]`` (unit masses)."""
        return self.program.energy(self.state if state is None else state, self.inputs)

    def neighbor_count(self, state: ParticleState, radius: float) -> Tensor:
        """``[B, N]`` neighbors within ``radius`` (at most the search radius) of each particle."""
        if self.search is None:
            raise ValueError("neighbor_count: the scene has no neighbor rules (no search radius)")
        if radius > self.search.radius:
            raise ValueError(f"radius: {radius} exceeds the scene's search radius {self.search.radius}")
        return self.program.count_neighbors(state, radius)

    def geometry(self, state: ParticleState | None = None) -> PairGeometry | None:
        """The step's neighbor lists as ``[B, N, K]`` views (None for scenes without neighbor rules)."""
        if self.search is None:
            return None
        state = self.state if state is None else state
        table = self.search.hash.build(state.pos, state.alive)
        self.search.allocate(table, state.pos)
        while True:
            found: list = []
            geometry = self.build_program().geometry(table, state, found)
            if not bool(found[0][0]):
                return geometry
            self.search.grow(found[0][1])

    def __repr__(self) -> str:
        rules = ", ".join(r.label for r in self.rules)
        return (f"Simulation(B={self.num_worlds}, N={self.num_particles}, D={self.scene.dim}, dt={self.dt}, "
                f"{self.integrator}, {self.device}, backend={self.backend.name}, rules=[{rules}])")
