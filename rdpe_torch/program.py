"""``StepProgram``: one step of a scene as a pure function ``(state, inputs) -> (state, info)``.

A program is built from an immutable description (the scene, the bound rules, the integrator,
the pair backend and the neighbor plan) and changes nothing when called: no host
synchronization on GPU backends, so it can be compiled or captured in a CUDA graph. What a
runner must check comes back in :class:`StepInfo` (list overflow, a radius beyond the search,
non-finite values). The flow of one (sub)step:

1. if the scene has neighbor rules: the cell table of the snapshot, then every declared pair
   term of every rule in one backend call (lists for list-reading rules on first use);
2. the velocity stage: rules in the given order, reading the snapshot and the reduced terms;
3. ``x += v dt`` for alive particles (semi-implicit Euler), or velocity Verlet's
   kick-drift-kick for the conservative rules;
4. the position stage (boundaries, emitters), rules in the given order;
5. quarantine of non-finite particles (``nan_policy="quarantine"``), reports, fields.
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import torch
from torch import Tensor

from .compiled import compiled_once
from .fields import advance_field
from .pairwise.terms import BoundTerm, PairTerm, radius_tensor_bound
from .params import Input
from .rules.base import Rule
from .rules.context import Lazy, PairGeometry, StepChanges, StepContext
from .scene import Scene
from .spatial.cells import SpatialHash
from .spatial.neighbors import NeighborPlan
from .spatial.skin import SkinTables
from .state import ParticleState
from .step_flags import StepInfo

BUILTIN_CHANNELS = ("type", "alive", "age")


def nonfinite(state: ParticleState) -> Tensor:
    """``[]`` bool: whether any position or velocity is NaN or inf (the one finiteness check)."""
    return ~(torch.isfinite(state.pos).all() & torch.isfinite(state.vel).all())


def collect_terms(rules: Sequence[Rule], potential: bool = False, only: Sequence[int] | None = None
                  ) -> tuple[BoundTerm, ...]:
    """Every pair term of ``rules`` (or their potential terms), keyed ``((rule index,), name)``."""
    out = []
    for i, rule in enumerate(rules):
        if only is not None and i not in only:
            continue
        for term in (rule.potential_terms() if potential else rule.pair_terms()):
            if isinstance(term.radius, Input):
                raise ValueError(f"rules[{i}] ({rule.label}): a radius cannot be an Input (use set_params)")
            out.append(BoundTerm(((i,), term.name), term))
    return tuple(out)


def by_rule(sums: Mapping[tuple, Any]) -> dict[tuple, dict[str, Any]]:
    """``{(path, name): value}`` grouped as ``{path: {name: value}}``."""
    out: dict[tuple, dict[str, Any]] = {}
    for (path, name), value in sums.items():
        out.setdefault(path, {})[name] = value
    return out


class StepProgram:
    """A pure step of one scene (see the module docstring).

    Args:
        scene: the scene. rules: the bound rules. dt: seconds per step. substeps: sub-steps.
        integrator: ``"euler"`` or ``"verlet"``.
        backend: the pair backend (:mod:`rdpe_torch.pairwise.backends`).
        neighbors: the neighbor plan (None for scenes without neighbor rules).
        hashing: the spatial hash matching ``neighbors.grid``.
        nan_policy: ``"raise"`` (report ``nonfinite``), ``"quarantine"`` (kill bad particles)
            or ``None`` (no check).
        compile: run each call through ``torch.compile`` (static shapes; compiled on the first
            call, for this program alone: :func:`rdpe_torch.compiled.compile_method`). Fused
            kernels instead of one per operation; equal to the eager call within rounding.
    """

    def __init__(self, scene: Scene, rules: Sequence[Rule], *, dt: float, substeps: int, integrator: str,
                 backend: Any, neighbors: NeighborPlan | None, hashing: SpatialHash | None,
                 nan_policy: str | None, compile: bool = False) -> None:
        self.scene, self.rules, self.dt, self.substeps = scene, tuple(rules), dt, substeps
        self.integrator, self.backend, self.neighbors, self.hashing = integrator, backend, neighbors, hashing
        self.nan_policy, self.compile = nan_policy, bool(compile)
        self._compiled: dict[str, Any] = {}
        self.terms = collect_terms(self.rules)
        conservative = [i for i, r in enumerate(self.rules) if r.conservative]
        self.conservative = tuple(conservative)
        self.conservative_terms = collect_terms(self.rules, only=conservative)
        self.verlet = integrator == "verlet" and bool(conservative)
        # Verlet's velocity stage skips the conservative rules (their force is the kicks'): their terms
        # are evaluated once per substep, at the drifted positions, not also at the start
        others = [i for i in range(len(self.rules)) if i not in conservative]
        self.velocity_terms = collect_terms(self.rules, only=others) if self.verlet else self.terms
        self.constraints = tuple(i for i, r in enumerate(self.rules) if r.velocity_constraint)
        self.reads_lists = any(r.neighbor_radius() is not None for r in self.rules)
        self._radii = [t.term.radius for t in self.terms] + [
            r.neighbor_radius() for r in self.rules if r.neighbor_radius() is not None]
        self._count_terms: dict[Any, tuple[BoundTerm, ...]] = {}
        self.tables: SkinTables | None = None
        """Where the step's cell tables come from when set (a runner's eager steps with a Verlet
        skin: reused while no particle moved half the skin); None: built at every call."""

    # ------------------------------------------------------------------ the step
    def __call__(self, state: ParticleState, inputs: Mapping[str, Tensor] | None = None,
                 accel: Tensor | None = None) -> tuple[ParticleState, StepInfo]:
        return compiled_once(self._compiled, "step", self._run, self.compile)(state, inputs, accel)

    def _run(self, state: ParticleState, inputs: Mapping[str, Tensor] | None,
             accel: Tensor | None) -> tuple[ParticleState, StepInfo]:
        found: list = []
        reports: dict[str, Tensor] = {}
        dt = self.dt / self.substeps
        for _ in range(self.substeps):
            state, accel, step_reports = self._substep(state, dt, inputs, accel, found)
            for name, value in step_reports.items():
                reports[name] = reports[name] + value if name in reports else value
        overflow = needed = None
        for flag, need in found:
            overflow = flag if overflow is None else overflow | flag
            needed = need if needed is None else torch.maximum(needed, need)
        return state, StepInfo(reports, overflow, needed, nonfinite(state), self.radius_needed(), accel)

    def radius_needed(self) -> Tensor | None:
        """The largest tensor radius of the rules as a ``[]`` tensor (None if every radius is a number)."""
        bounds = [radius_tensor_bound(r, self.scene.dtype, self.scene.device) for r in self._radii]
        bounds = [b for b in bounds if b is not None]
        return torch.stack(bounds).amax() if bounds else None

    def _substep(self, state: ParticleState, dt: float, inputs, accel: Tensor | None, found: list):
        if not self.verlet:
            ctx = self.context(state, dt, inputs, self.terms, found)
            return self._drift(ctx, skip_conservative=False), None, ctx.changes.reports
        if accel is None:
            accel = self.conservative_acceleration(state, inputs, found)
        ctx = self.context(state, dt, inputs, self.velocity_terms, found, vel=state.vel + accel * (dt / 2))
        mid = self._drift(ctx, skip_conservative=True)
        accel = self.conservative_acceleration(mid, inputs, found)
        vel = torch.where(mid.alive_mask()[..., None], mid.vel + accel * (dt / 2), mid.vel)
        if self.constraints:  # velocity bounds hold at the end of the step, after the last kick
            end = self.context(mid, dt, inputs, (), found, vel=vel)
            for i in self.constraints:
                self.rules[i].apply(end.derived(path=(i,)))
            vel = end.vel
        return mid.replace(vel=vel), accel, ctx.changes.reports

    def context(self, state: ParticleState, dt: float, inputs, terms: Sequence[BoundTerm], found: list,
                vel: Tensor | None = None) -> StepContext:
        """The step's base context at ``state``: ``terms`` evaluated, lists on first use."""
        sums: dict = {}
        geometry = Lazy(None)
        if self.hashing is not None and (terms or self.reads_lists):
            tables = self.tables
            table = self.hashing.build(state.pos, state.alive) if tables is None else tables.table(state.pos,
                                                                                                   state.alive)
            if terms:
                result = self.backend.evaluate(terms, table, state, inputs, self.neighbors)
                sums = by_rule(result.sums)
                if result.overflow is not None:
                    found.append((result.overflow, result.needed))
            if self.reads_lists:
                geometry = Lazy(lambda: self.geometry(table, state, found))
        changes = StepChanges(state.vel if vel is None else vel, state.pos)
        return StepContext(self.scene, state, dt, changes, inputs=inputs, sums_by_path=sums, geometry_source=geometry)

    def geometry(self, table, state: ParticleState, found: list | None = None) -> PairGeometry:
        """The neighbor lists at the search radius as ``[B, N, K]`` views of ``state``."""
        b, n, d = state.pos.shape
        nbrs = self.neighbors.lists(table, state.pos)
        if found is not None:
            found.append((nbrs.overflow, nbrs.needed))
        k = nbrs.width
        flat = state.pos.reshape(b * n, d)
        neighbor_pos = flat.index_select(0, nbrs.index.reshape(-1)).reshape(b * n, k, d)
        disp = self.neighbors.grid.minimum_image(neighbor_pos - flat[:, None, :]).reshape(b, n, k, d)
        return PairGeometry(nbrs.index.reshape(b, n, k), nbrs.mask.reshape(b, n, k), disp, (disp * disp).sum(-1))

    def conservative_acceleration(self, state: ParticleState, inputs, found: list) -> Tensor:
        ctx = self.context(state, self.dt / self.substeps, inputs, self.conservative_terms, found)
        accel = torch.zeros_like(state.pos)
        for i in self.conservative:
            accel = accel + self.rules[i].acceleration(ctx.derived(path=(i,)))
        return accel

    def _drift(self, ctx: StepContext, skip_conservative: bool) -> ParticleState:
        state, dt = ctx.state, ctx.dt
        for i, rule in enumerate(self.rules):
            if not (skip_conservative and rule.conservative):
                rule.apply(ctx.derived(path=(i,)))
        changes = ctx.changes
        moving = state.alive_mask()[..., None]
        changes.vel = torch.where(moving, changes.vel, state.vel)
        changes.pos = torch.where(moving, state.pos + changes.vel * dt, state.pos)
        for i, rule in enumerate(self.rules):
            rule.constrain(ctx.derived(path=(i,)))
        if self.nan_policy == "quarantine":
            bad = ~(torch.isfinite(changes.pos).all(-1) & torch.isfinite(changes.vel).all(-1))
            changes.pos = torch.where(bad[..., None], state.pos, changes.pos)
            changes.vel = torch.where(bad[..., None], state.vel, changes.vel)
            ctx.set("alive", ctx.alive() & ~bad)
            changes.reports["quarantined"] = bad.sum(1).to(self.scene.dtype)
        return self._finish(state, changes, dt)

    def _finish(self, state: ParticleState, changes: StepChanges, dt: float) -> ParticleState:
        new: dict[str, Any] = {"pos": changes.pos, "vel": changes.vel, "time": state.time + dt, "step": state.step + 1}
        if self.scene.fields:
            grids = {}
            for name, grid in self.scene.fields.items():
                value = state.fields[name]
                if name in changes.field_increments:
                    value = value + changes.field_increments[name]
                grids[name] = advance_field(grid, value, dt)
            new["fields"] = grids
        chans = dict(state.channels)
        for name, value in changes.edits.items():
            if name in BUILTIN_CHANNELS:
                new[name] = value
            else:
                chans[name] = value
        new["channels"] = chans
        return state.replace(**new)

    # ------------------------------------------------------------------ read-back
    def energy(self, state: ParticleState, inputs=None) -> dict[str, Tensor]:
        """Kinetic, potential (of the conservative rules) and total energy per world ``[B]`` (unit masses)."""
        alive = state.alive_mask()
        kinetic = 0.5 * torch.where(alive, (state.vel * state.vel).sum(-1), 0.0).sum(1)
        terms = collect_terms(self.rules, potential=True, only=self.conservative)
        ctx = self.context(state, self.dt, inputs, terms, [])
        potential = torch.zeros_like(kinetic)
        for i in self.conservative:
            potential = potential + self.rules[i].potential(ctx.derived(path=(i,)))
        return {"kinetic": kinetic, "potential": potential, "total": kinetic + potential}

    def count_neighbors(self, state: ParticleState, radius: Any) -> Tensor:
        """``[B, N]`` neighbors within ``radius`` of each particle."""
        key = id(radius) if isinstance(radius, Tensor) else float(radius)
        terms = self._count_terms.get(key)
        if terms is None:
            terms = self._count_terms[key] = (BoundTerm(((-1,), "count"), PairTerm("count", 1.0, radius)),)
        table = self.hashing.build(state.pos, state.alive)
        return self.backend.evaluate(terms, table, state, None, self.neighbors).sums[terms[0].key]


