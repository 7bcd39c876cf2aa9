"""``Simulation``: a scene of B worlds and the runner that steps it.

A simulation is built from its rules and constructor arguments (:mod:`rdpe_torch.build`: the
scene, bound rules, input slots and the spawned state), owns the state, the neighbor search and
the diagnostics, and steps with :class:`~rdpe_torch.runner.Runner` (checks, re-allocation,
redo, CUDA graphs). A scene allocates only what its rules need: no spatial hash without
neighbor rules, no ``type``/``alive``/``age`` channel that no rule or spawn asks for.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from . import build
from . import random as rnd
from .compiled import compiled_once
from .fields import Field
from .pairwise.backends import choose_backend
from .params import Input
from .rules.base import Rule
from .rules.slots import check_partners
from .runner import NonFiniteStateError, Runner, ensure_finite
from .scene import resolve_device
from .spatial.skin import check_skin
from .spawn import Spawn, Spawner
from .state import ParticleState
from .step_flags import StepInfo

Integrator = Literal["euler", "verlet"]

__all__ = ["NonFiniteStateError", "Simulation", "StepInfo", "ensure_finite", "resolve_device"]

_CONSTRUCTOR = ("num_particles", "num_worlds", "dim", "bounds", "periodic", "spawn", "dt", "substeps", "integrator",
                "seed", "world_offset", "dtype", "channels", "num_types", "cell_size", "max_neighbors",
                "neighbor_strategy", "neighbor_method", "check_finite", "nan_policy", "fields", "cuda_graphs", "skin",
                "compile")


class Simulation(Runner):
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
        skin: a Verlet skin (scene units, >= 0; 0: a cell table every step): cells serve the radius
            plus the skin, and eager steps reuse the table until a particle moved half the skin (one
            host sync a step; :mod:`rdpe_torch.spatial.skin`; counts in ``search.tables``).
        compile: run every step program and the spawn through ``torch.compile`` (static shapes,
            compiled on first use and when a program is rebuilt): on GPUs many small operations
            become a few fused kernels (a backend that syncs or calls C runs between graphs). Equal
            to the eager step within rounding; off by default (a compiler, a cold compile of seconds).
            ``"spawn"``: the spawn alone (where a backend already fuses the step: a reset's draws).

    Attributes:
        state: the current :class:`ParticleState`.
        inputs: the current value ``[B]`` of each :class:`~rdpe_torch.params.Input` of the rules.
        backend: the pair backend (``backend.name``, ``backend.reason``).
        search: the neighbor search (grid, radius, capacity, re-allocations), None without neighbor rules.
        diagnostics: per-world ``[B]`` running totals that rules and the step report instead of
            dropping anything silently (e.g. ``"rules[3].unmet_emissions"``, ``"quarantined"``).
        compile: the argument; set later, it applies from the next spawn or program built.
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
        skin: float = 0.0,
        compile: bool | Literal["spawn"] = False,
    ) -> None:
        build.check_arguments(num_particles, num_worlds, world_offset, dim, dt, substeps, integrator, nan_policy, dtype,
                              seed, compile)
        device = resolve_device(device)
        built = build.build_scene(num_particles, rules, num_worlds=num_worlds, dim=dim, bounds=bounds, periodic=periodic,
                                  spawn=spawn, dt=float(dt) / substeps, device=device, dtype=dtype, channels=channels,
                                  num_types=num_types, fields=fields, nan_policy=nan_policy)
        self.scene, self.rules, self.needs = built
        self.spawn = spawn
        self._config = {"dt": float(dt), "substeps": substeps, "integrator": integrator, "nan_policy": nan_policy}
        self._arguments = {k: v for k, v in locals().items() if k in _CONSTRUCTOR}
        self._arguments.update(rules=list(rules), device=device)  # the rules as given, not as bound
        self.check_finite, self.cuda_graphs, self.world_offset = check_finite, cuda_graphs, world_offset
        self.cell_size, self.max_neighbors, self.neighbor_strategy = cell_size, max_neighbors, neighbor_strategy
        self.neighbor_method, self.skin = neighbor_method, check_skin(skin)
        self.compile, self._compiled = compile, {}
        self._input_specs, self.inputs = build.input_slots(self.rules, self.scene)
        self.search = self._make_search()
        self._choose_backend()
        self._start_runner()
        self.state = self._spawn(rnd.derive_seeds(seed, num_worlds, device, world_offset))
        self.check_fusion()
        self.scene = build.infer_types(self.scene, self.state, self.rules)
        if check_finite:
            ensure_finite(self.state, "in the initial state")

    # ------------------------------------------------------------------ setup
    def bind_rule(self, rule: Rule, where: str) -> Rule:
        """``rule`` prepared for this scene and validated; errors name it as ``where`` (e.g. ``rules[2]``)."""
        return build.bind_rule(rule, self.scene, where)

    @staticmethod
    def radius_of(rules: Sequence[Rule]) -> float | None:
        """The largest neighbor radius of ``rules`` (None if none reads neighbors; syncs for tensors)."""
        return build.radius_of(rules)

    def _spawn(self, seeds: Tensor) -> ParticleState:
        return compiled_once(self._compiled, "spawn", self._spawned, bool(self.compile))(seeds)

    def _spawned(self, seeds: Tensor) -> ParticleState:
        return build.spawn_state(self.scene, self.spawn, self.needs, self.rules, seeds)

    def _choose_backend(self) -> None:
        dense = self.search is None or self.search.hash.uses_dense(self.num_worlds * self.num_particles)
        self.backend, self._list_method = choose_backend(self.neighbor_method, self.device, self.scene.dtype,
                                                         self.scene.dim, dense, self.max_neighbors is not None,
                                                         self.scene.channel_kinds)

    def set_box(self, bounds: Any, *, scale_positions: bool = True) -> None:
        """Move every world's box to ``bounds`` (as the constructor's ``bounds``; barostats call this).

        With ``scale_positions`` each particle keeps its fractional coordinates in the box (the
        affine map of the old box onto the new one); velocities are not changed. The neighbor
        search, the backend and the step program are rebuilt (a captured CUDA graph is dropped);
        the rules are validated against the new box, and a scene with grid fields is refused.
        """
        scene, pos = build.reboxed(self.scene, self.rules, self.state.pos, bounds, scale_positions)
        old = self.scene
        self.scene = scene
        try:
            search = self._make_search()
        except ValueError as err:  # the new box cannot serve the search radius: nothing changes
            self.scene = old
            raise ValueError(f"bounds: {err}") from None
        dense = self.search is None or self.search.hash.uses_dense(self.num_worlds * self.num_particles)
        self.state, self.search = self.state.replace(pos=pos), search
        self._arguments["bounds"] = (scene.lower, scene.upper)  # what replace() rebuilds
        if search is not None and search.hash.uses_dense(self.num_worlds * self.num_particles) != dense:
            self._choose_backend()  # the table kind changed: the backend is chosen again
        self._program, self._graph, self._carry = None, None, None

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

    # ------------------------------------------------------------------ control
    def reset(self, mask: Any = None, seed: int | None = None, world_seeds: Tensor | None = None) -> ParticleState:
        """Start the worlds in ``mask`` (bool ``[B]``; all if None) afresh; the others are untouched.

        Without ``seed`` each reset world moves on to the next seed of its own chain, so its new
        episode depends only on its own history; with ``seed`` the reset worlds take the seeds a
        new simulation with that seed would give them. ``world_seeds`` (int64 ``[B]``, as
        ``state.seed`` holds them, e.g. from :func:`rdpe_torch.random.derive_seeds`) gives each
        reset world its own seed instead, whatever its slot; not with ``seed``.
        """
        mask = build.world_mask(mask, self.num_worlds, self.device)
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
        self.invalidate_tables()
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
        self.invalidate_tables()

    def rule_index(self, rule: int | str | Rule) -> int:
        """The position of a rule given by index, name (or class name if unique), or object."""
        return build.find_rule(self.rules, rule)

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
        for slot in build.inputs_of(new):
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
            self.inputs[name] = build.input_value(spec, name, value, self.scene, check)

    def to(self, device: torch.device | str) -> "Simulation":
        """Move the state, the rules' tensors, the inputs and the neighbor search to ``device`` (in place)."""
        device = resolve_device(device)
        before = self.state
        self.scene = dataclasses.replace(self.scene, device=device)
        self.rules = [build.moved(r, device) for r in self.rules]
        self.inputs = {k: v.to(device) for k, v in self.inputs.items()}
        self.state = self.state.to(device)
        self._choose_backend()
        self.search = self._make_search()
        self._program = None
        self._moved_runner_state(device, before)
        return self

    @property
    def input_specs(self) -> dict[str, Input]:
        """The declared :class:`~rdpe_torch.params.Input` of every input slot, by name (a copy)."""
        return dict(self._input_specs)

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

    def __repr__(self) -> str:
        rules = ", ".join(r.label for r in self.rules)
        return (f"Simulation(B={self.num_worlds}, N={self.num_particles}, D={self.scene.dim}, dt={self.dt}, "
                f"{self.integrator}, {self.device}, backend={self.backend.name}, rules=[{rules}])")
