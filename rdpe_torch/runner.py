"""``Runner``: stepping a scene, checking what each step reports, and redoing what failed.

A :class:`~rdpe_torch.program.StepProgram` never checks anything itself; it reports
(:class:`~rdpe_torch.step_flags.StepInfo`). The runner reads the reports in one place,
:meth:`Runner.fix`: a neighbor list or cell over capacity, or a radius beyond the search,
grows the search and asks for the step (or the block of steps) to be redone from its start, so
nothing is ever truncated. Non-finite positions or velocities raise
:class:`NonFiniteStateError` (``nan_policy="raise"``) and the state before the step is kept.

Every way of stepping goes through the same path: :meth:`Runner.step` (one checked step),
:meth:`Runner.run` (blocks of unchecked steps, eager or replayed from a CUDA graph, checked
once per block and redone step by step when a check fails, so the result is the same as
checking every step), unchecked steps whose reports wait in :attr:`Runner.deferred` (the
environments), and ``SimModule``'s differentiable rollouts (which call :meth:`fix`).

``Simulation`` (:mod:`rdpe_torch.simulation`) is a runner with a scene; this module holds the
stepping half of it.
"""

from __future__ import annotations

import dataclasses
import functools
import warnings
from typing import Callable, Literal, Sequence

import torch
from torch import Tensor

from .build import moved, radius_of
from .energy_watch import EnergyWatch
from .pairwise.backends import DenseBackend, FusedBackend
from .program import StepProgram, nonfinite
from .progress import progress_bar
from .rules.base import Rule
from .rules.context import PairGeometry
from .spatial import Grid, NeighborCapacity, NeighborSearch, estimate_capacity
from .state import ParticleState
from .step_flags import StepInfo, combine
from .threads import applied as threads_applied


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


def threaded(method):
    """Run a stepping method with the thread count of :mod:`rdpe_torch.threads` for the scene's size."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with threads_applied(self.num_worlds * self.num_particles, self.device):
            return method(self, *args, **kwargs)

    return wrapper


class Runner:
    """The stepping half of :class:`~rdpe_torch.simulation.Simulation` (see the module docstring).

    A subclass provides the scene (``scene``, ``rules``, ``state``, ``inputs``, ``search``,
    ``backend``, ``dt``, ``substeps``, ``integrator``, ``nan_policy``, ``check_finite``) and
    calls :meth:`_start_runner` once its rules are bound.
    """

    def _start_runner(self) -> None:
        self._program: StepProgram | None = None
        self._program_key: tuple = ()
        self._carry: tuple[ParticleState, Tensor] | None = None
        self.deferred: list[StepInfo] = []
        """Step reports not yet checked (unchecked steps, graph replays); :meth:`resolve_deferred`
        checks them. A front end that runs steps itself (the env's graphed step) appends here."""
        self._graph = None
        self.energy_watch = EnergyWatch(self.rules)
        self.diagnostics: dict[str, Tensor] = {}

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
                              nan_policy=self.nan_policy if self.check_finite else None,
                              compile=getattr(self, "compile", False) is True)
        if plan is not None and plan.capacity is None and _needs_lists(program):
            table = search.hash.build(self.state.pos, self.state.alive)
            program.neighbors = dataclasses.replace(plan, capacity=search.allocate(table, self.state.pos))
        return program

    @property
    def program(self) -> StepProgram:
        """The current step program (rebuilt when the rules, the search or the capacity change)."""
        key = (tuple(id(r) for r in self.rules), self.search.plan(self._list_method) if self.search else None)
        if self._program is None or key != self._program_key:
            self._program = self.build_program()
            key = (tuple(id(r) for r in self.rules), self.search.plan(self._list_method) if self.search else None)
            self._program_key = key
        search = self.search
        # eager steps only: build_program's programs (sync-free, compiled, functional) build every step
        self._program.tables = search.tables if search is not None and search.skin > 0 else None
        return self._program

    # ------------------------------------------------------------------ the neighbor search
    @property
    def search_radius(self) -> float | None:
        """The largest neighbor radius of all rules (None if no rule reads neighbors)."""
        return radius_of(self.rules)

    def _make_search(self, radius: float | None = None) -> NeighborSearch | None:
        radius = self.search_radius if radius is None else radius
        if radius is None:
            return None
        scene = self.scene
        skin = getattr(self, "skin", 0.0)
        try:
            grid = Grid.covering(radius + skin, scene.lower, scene.upper, periodic=scene.periodic,
                                 cell_size=self.cell_size)
        except ValueError as err:
            if not skin:
                raise
            raise ValueError(f"skin: the grid cannot serve the search radius {radius} plus the skin {skin}: {err}") \
                from None
        old = getattr(self, "search", None)
        search = NeighborSearch(grid, radius, scene.num_worlds, max_neighbors=self.max_neighbors,
                                strategy=self.neighbor_strategy, skin=skin)
        if old is not None:
            search.slack, search.reallocations = old.slack, old.reallocations
            search.tables.builds, search.tables.reuses = old.tables.builds, old.tables.reuses
            search.capacity = old.capacity if old.radius == radius else None
        return search

    def invalidate_tables(self) -> None:
        """Drop the cell table a Verlet skin keeps (a new state or a reset: the next step builds one)."""
        if self.search is not None:
            self.search.tables.invalidate()

    def cover(self, rules: Sequence[Rule] | None = None) -> None:
        """Make the search radius cover every radius of ``rules`` (default: the simulation's),
        however they were set (tensors grown in place, learned radii); one host sync."""
        radius = radius_of(self.rules if rules is None else rules)
        if radius is not None and (self.search is None or radius > self.search.radius):
            self.search = self._make_search(radius)

    # ------------------------------------------------------------------ the one check
    def fix(self, info: StepInfo | None, *, state: ParticleState | None = None,
            rules: Sequence[Rule] | None = None) -> str | None:
        """What a step's report asks to be redone, after growing what it needs (one host sync):
        ``"radius"`` (a radius of ``rules``, default the simulation's, outgrew the search, which
        now covers it), ``"capacity"`` (a list or cell overflowed; the capacity now fits it and
        ``state``, default the current one), or None. Non-finite values are not its business:
        each caller applies its ``nan_policy``."""
        if info is None:
            return None
        if info.radius is not None and self.search is not None and float(info.radius) > self.search.radius:
            self.cover(rules)
            return "radius"
        if info.overflow is not None and bool(info.overflow):
            # a padded search that overflowed a cell saw only part of the candidates: its
            # ``needed`` is a lower bound, so the exact count of the state is taken too
            state = self.state if state is None else state
            table = self.search.hash.build(state.pos, state.alive)
            exact = estimate_capacity(table, state.pos, self.search.radius, slack=1.0)
            seen = info.needed.tolist()
            self.search.grow((max(seen[0], exact.neighbors), max(seen[1], exact.cell)))
            return "capacity"
        return None

    def _raises(self) -> bool:
        return self.check_finite and self.nan_policy == "raise"

    def _failed(self, info: StepInfo | None) -> bool:
        """Whether a (combined) report sends its steps back: :meth:`fix` asked for a redo, or a
        non-finite value under ``nan_policy="raise"`` (redone step by step, the step that made it raises)."""
        if self.fix(info) is not None:
            return True
        return info is not None and self._raises() and bool(info.nonfinite)

    # ------------------------------------------------------------------ stepping
    def _accel_for(self, state: ParticleState) -> Tensor | None:
        carry = self._carry
        return carry[1] if carry is not None and carry[0] is state else None

    def _commit(self, new: ParticleState, info: StepInfo) -> None:
        self.state = new
        self._carry = (new, info.accel) if info.accel is not None else None
        for name, value in info.reports.items():
            self.diagnostics[name] = self.diagnostics[name] + value if name in self.diagnostics else value

    @threaded
    def advance(self, state: ParticleState, *, check: bool = True) -> ParticleState:
        """The state one step (``substeps`` sub-steps) after ``state``; changes nothing on
        ``self`` but the neighbor capacity. With ``check=False`` nothing is verified."""
        while True:
            new, info = self.program(state, self.inputs)
            if not check or self.fix(info, state=state) is None:
                return new

    @threaded
    def step(self, *, check: bool = True) -> ParticleState:
        """Advance every world by ``dt``; returns the new state (also ``self.state``).

        Checked (default): neighbor lists are complete and positions and velocities finite (if
        ``check_finite``), at the cost of host synchronizations; :meth:`run` batches them. With
        ``check=False`` nothing synchronizes: the step's report is kept until
        :meth:`resolve_deferred` (what the environments do on GPUs).
        """
        if check:
            self.energy_watch.start(self.energy)
        while True:
            new, info = self.program(self.state, self.inputs, self._accel_for(self.state))
            if not check:
                self.deferred.append(info)
                break
            if self.fix(info) is None:
                break
        if check and self._raises():
            ensure_finite(new, f"after step {int(self.state.step.max()) + 1}")
        self._commit(new, info)
        if check:
            self.energy_watch.observe(1, self.energy, self.dt)
        return new

    def resolve_deferred(self) -> tuple[bool, bool]:
        """With unchecked steps: whether a neighbor list overflowed (or a radius outgrew the
        search) and whether a position or velocity became non-finite since the last call (one
        host synchronization). On overflow the capacity has been grown; the steps in between
        used incomplete lists, so callers that cannot redo them must report it."""
        infos, self.deferred = self.deferred, []
        info = combine(infos)
        overflowed = self.fix(info) is not None
        bad = bool(info.nonfinite) if info is not None and self._raises() else False
        return overflowed, bad

    @threaded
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

    def _run_block(self, block: int) -> None:
        """``block`` unchecked steps (replayed from a CUDA graph where one applies), checked once;
        on failure the block is redone step by step from its start, checked."""
        self.energy_watch.start(self.energy)
        graph, carry = self._graphed(), self._carry
        if graph is not None:
            graph.load(self.state, self.inputs, self._accel_for(self.state))
            graph.replay(block)
            info = graph.info()
            new = graph.state
        else:
            new, infos = self.state, []
            for _ in range(block):
                new, step_info = self.program(new, self.inputs, self._accel_for(new))
                self._carry = (new, step_info.accel) if step_info.accel is not None else None
                infos.append(step_info)
            info = combine(infos)
        if self._failed(info):
            self._carry = carry
            for _ in range(block):
                self.step()
            return
        self._commit(new.clone() if graph is not None else new, info)
        self.energy_watch.observe(block, self.energy, self.dt)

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

    @threaded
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

    @property
    def carried_acceleration(self) -> Tensor | None:
        """Velocity Verlet's acceleration at the current positions (None: recomputed at the next step)."""
        return self._accel_for(self.state)

    @carried_acceleration.setter
    def carried_acceleration(self, accel: Tensor | None) -> None:
        self._carry = None if accel is None else (self.state, accel)

    def _moved_runner_state(self, device: torch.device, before: ParticleState) -> None:
        """``to()``'s part for what the runner keeps between steps: the diagnostics, the energy
        watch, Verlet's carried acceleration, the unchecked steps' reports (a captured CUDA graph
        is dropped)."""
        self.diagnostics = {k: v.to(device) for k, v in self.diagnostics.items()}
        self.energy_watch.to(device)
        carry = self._carry
        self._carry = (self.state, carry[1].to(device)) if carry is not None and carry[0] is before else None
        self.deferred = [moved(info, device) for info in self.deferred]
        self._graph = None

    # ------------------------------------------------------------------ read-back
    @threaded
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

    # ------------------------------------------------------------------ the backend
    def check_fusion(self) -> None:
        """``neighbor_method="fused"`` (or ``"triton"``) raises if a pair term cannot be fused; ``"auto"``
        warns once when a term falls back to lists on a fused backend."""
        if not isinstance(self.backend, FusedBackend) or not self.program.terms:
            return
        _, rest = self.backend.split(self.program.terms)
        if not rest:
            return
        why = "; ".join(f"{self.rules[b.key[0][0]].label} term {b.key[1]!r}: {self.backend.reasons.get(b.key, '?')}"
                        for b in rest)
        if self.backend.rest_on_edges:  # the CPU kernel: the rest run on the CPU's usual edge lists
            return
        if self.neighbor_method in ("fused", "triton"):
            raise ValueError(f"neighbor_method: {self.neighbor_method!r}, but these pair terms cannot be fused: {why} "
                             f"(use neighbor_method='auto' to run them on lists beside the kernel)")
        warnings.warn(f"pair terms run on padded lists beside the fused kernel: {why}", RuntimeWarning, stacklevel=3)

    def explain(self) -> str:
        """Which backend computes each pair term of the step, and why; the generated kernel's source."""
        return self.backend.explain(self.program.terms, [r.label for r in self.rules])


def _needs_lists(program: StepProgram) -> bool:
    backend = program.backend
    if program.reads_lists or isinstance(backend, DenseBackend):
        return True
    if isinstance(backend, FusedBackend) and not backend.rest_on_edges:
        return bool(backend.split(program.terms)[1]) or bool(backend.split(program.conservative_terms)[1])
    return False


__all__ = ["NonFiniteStateError", "Runner", "ensure_finite", "threaded"]
