"""The pair backends: one object per simulation evaluates every declared pair term of a step.

* :class:`EdgeBackend` (``"torch-edges"``): exact edge lists from the cell table, terms
  evaluated on ``[E]`` edges. The reference, and the CPU's where the C kernel is unavailable;
  it synchronizes with the host (edge counts).
* :class:`DenseBackend` (``"torch-dense"``): padded ``[B, N, K]`` lists of a fixed capacity;
  no host synchronization, so it runs under ``torch.compile`` and in CUDA graphs. A list
  longer than the capacity is reported (``overflow``, ``needed``), never truncated silently.
* :class:`FusedBackend` (``"fused"``): one generated Triton kernel for all terms, no lists
  (CUDA, or Triton's interpreter); its gradients come from the edge backend. Terms the code
  generator cannot express go to a dense fallback, named in ``unfused``.
* :class:`CBackend` (``"c-fused"``): the same kernel generated in C for the CPU (the default
  there where it builds); unfused terms run on exact edge lists beside it.

:func:`choose_backend` picks one from the scene, once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..expr.nodes import Unsupported
from ..expr.triton import interpreting
from ..spatial.cells import CellTable
from ..spatial.cpu_loop import torch_fuses
from ..spatial.grid import Grid
from ..spatial.neighbors import NeighborCapacity, NeighborPlan, find_neighbors
from ..spatial.pairs import pair_list
from .c_kernel import c_kernel_source
from .c_program import CProgram
from .c_program import available as c_available
from .codegen import kernel_source
from .fused import FusedProgram, fused_columns, triton_available
from .terms import BoundTerm, resolve_terms
from .torch_pairs import (
    DenseLayout,
    EdgeLayout,
    PairInputs,
    evaluate_dense,
    evaluate_edges,
)


@dataclass
class PairResult:
    """One evaluation: ``sums`` per term key; ``overflow``/``needed`` from dense lists (else None)."""

    sums: dict[tuple, Any]
    overflow: Tensor | None = None
    needed: Tensor | None = None


def pair_inputs(state, channels: Sequence[str] = ()) -> PairInputs:
    chans = {name: state.channels[name] for name in channels if name in state.channels}
    return PairInputs(state.vel, state.type, chans or dict(state.channels))


def dense_geometry(nbrs, pos: Tensor, grid: Grid) -> tuple[DenseLayout, Tensor, Tensor, Tensor]:
    """``(layout, valid [B, N, K, 1], disp [B, N, K, D], dist2 [B, N, K, 1])`` of padded lists."""
    b, n, d = pos.shape
    k = nbrs.width
    index = nbrs.index.reshape(b, n, k)
    flat = pos.reshape(b * n, d)
    disp = grid.minimum_image(flat.index_select(0, nbrs.index.reshape(-1)).reshape(b, n, k, d) - pos[:, :, None, :])
    return DenseLayout(index), nbrs.mask.reshape(b, n, k, 1), disp, (disp * disp).sum(-1, keepdim=True)


def edge_geometry(table: CellTable, pos: Tensor, plan: NeighborPlan, alive: Tensor | None = None
                  ) -> tuple[EdgeLayout, Tensor, Tensor]:
    """``(layout, disp [E, D], dist2 [E, 1])``: every ordered pair within the search radius (or the
    capped lists' pairs), ``disp`` differentiable in ``pos``, ``dist2`` the search's own (for the
    radius tests, so that they agree with the search exactly).

    Without a cap the pairs come from one half list by runs of cells (:func:`pair_list`: each
    unordered pair found once, from about a third of the 3^D-cell candidates) and are mirrored.
    """
    b, n, d = pos.shape
    flat = pos.reshape(b * n, d)
    if plan.max_neighbors is not None:
        nbrs = find_neighbors(table, flat.detach(), plan.radius, NeighborCapacity(plan.max_neighbors, 1),
                              max_neighbors=plan.max_neighbors, strategy=plan.strategy, method="compact")
        row, slot = nbrs.mask.nonzero(as_tuple=True)
        col = nbrs.index[row, slot]
        disp = plan.grid.minimum_image(flat.index_select(0, col) - flat.index_select(0, row))
        dist2 = (disp.detach() * disp.detach()).sum(-1, keepdim=True)
        return EdgeLayout(row, col, (b, n)), disp, dist2
    first, second, dist2 = alive_pairs(flat.detach(), alive, plan, b, n)
    disp = plan.grid.minimum_image(flat.index_select(0, second) - flat.index_select(0, first))
    if plan.grid.half_shell_ok:  # a half list: each pair in both directions
        first, second = torch.cat([first, second]), torch.cat([second, first])
        disp, dist2 = torch.cat([disp, -disp]), torch.cat([dist2, dist2])
    return EdgeLayout(first, second, (b, n)), disp, dist2[:, None]


def alive_pairs(flat: Tensor, alive: Tensor | None, plan: NeighborPlan, b: int, n: int) -> tuple[Tensor, Tensor, Tensor]:
    """``(first, second, dist2)``: the pairs of alive particles within the search radius, as flat
    indices (a half list where the grid allows one, else every ordered pair)."""
    world = torch.arange(b, device=flat.device).repeat_interleave(n) if b > 1 else None
    keep = None
    if alive is not None:
        keep = alive.reshape(-1).nonzero().squeeze(1)
        flat = flat.index_select(0, keep)
        world = None if world is None else world.index_select(0, keep)
    pairs = pair_list(flat, plan.radius, plan.grid, world, b, half=plan.grid.half_shell_ok)
    first, second = pairs.first, pairs.second
    if keep is not None:
        first, second = keep.index_select(0, first), keep.index_select(0, second)
    return first, second, pairs.dist2


class EdgeBackend:
    """Pair terms on exact edge lists (torch; synchronizes with the host)."""

    name = "torch-edges"
    syncs = True
    unfused: tuple = ()

    def explain(self, terms: Sequence[BoundTerm], labels: Sequence[str] = ()) -> str:
        """Per term, the backend that computes it (every term here: exact edge lists (torch))."""
        head = f"backend: {self.name} ({getattr(self, 'reason', '')})"
        return "\n".join([head] + [f"  {_label(b, labels)}: exact edge lists (torch)" for b in terms])

    def evaluate(self, terms: Sequence[BoundTerm], table: CellTable, state, inputs, plan: NeighborPlan) -> PairResult:
        if not terms:
            return PairResult({})
        layout, disp, dist2 = edge_geometry(table, state.pos, plan, state.alive)
        return PairResult(evaluate_edges(resolve_terms(terms, inputs), layout, disp, dist2, pair_inputs(state),
                                         plan.radius))


class DenseBackend:
    """Pair terms on padded lists of a fixed capacity (torch; no host synchronization)."""

    name = "torch-dense"
    syncs = False
    unfused: tuple = ()

    def explain(self, terms: Sequence[BoundTerm], labels: Sequence[str] = ()) -> str:
        """Per term, the backend that computes it (every term here: padded neighbor lists (torch))."""
        head = f"backend: {self.name} ({getattr(self, 'reason', '')})"
        return "\n".join([head] + [f"  {_label(b, labels)}: padded neighbor lists (torch)" for b in terms])

    def evaluate(self, terms: Sequence[BoundTerm], table: CellTable, state, inputs, plan: NeighborPlan) -> PairResult:
        if not terms:
            return PairResult({})
        nbrs = plan.lists(table, state.pos)
        layout, valid, disp, dist2 = dense_geometry(nbrs, state.pos, plan.grid)
        sums = evaluate_dense(resolve_terms(terms, inputs), layout, valid, disp, dist2, pair_inputs(state))
        return PairResult(sums, nbrs.overflow, nbrs.needed)


class FusedBackend:
    """Pair terms in one generated kernel (no lists); gradients through the edge backend.

    Args:
        block, tile: particles per program and neighbor candidates per inner step of the kernel
            (``block="tune"``: timed once per kernel on the card, see :mod:`.tuning`).
        shape: the kernel's shape, ``"query"``, ``"cell"`` or None (chosen from the scene's
            density; see :attr:`~rdpe_torch.pairwise.fused.FusedProgram.shape`).
    """

    name = "fused"
    syncs = False
    program_type: type = FusedProgram
    rest_on_edges = False  # True: unfused terms always on exact edge lists (never padded ones)
    fused_as, rest_as = "fused", "on padded lists beside the kernel"
    trace_errors: tuple = (Unsupported,)  # what tracing a term may raise for it to run beside the kernel

    def __init__(self, dim: int, dtype: torch.dtype, block: int | str | None = None, tile: int | None = None,
                 channel_kinds: Mapping[str, str] | None = None, shape: str | None = None) -> None:
        self.dim, self.dtype = dim, dtype
        self.channel_kinds = dict(channel_kinds or {})
        self.block, self.tile, self.shape = block, tile, shape
        self.fallback = DenseBackend()
        self.exact = EdgeBackend()  # for terms outside the step, where no padded lists are allocated
        self._programs: dict[int, tuple[Any, FusedProgram | None, list, list]] = {}
        self.unfused: tuple = ()
        self.reasons: dict[tuple, str] = {}

    def split(self, terms: Sequence[BoundTerm]) -> tuple[list[BoundTerm], list[BoundTerm]]:
        """(terms the kernel computes, terms it cannot express); why, per term, in ``self.reasons``."""
        fused, rest = [], []
        for bound in terms:
            try:
                self.source([bound], "float32")  # every op must have code
            except self.trace_errors as err:
                why = str(err) or type(err).__name__
                self.reasons[bound.key] = why if isinstance(err, Unsupported) else f"tracing it raised {why!r}"
                rest.append(bound)
            else:
                fused.append(bound)
        return fused, rest

    def explain(self, terms: Sequence[BoundTerm], labels: Sequence[str] = ()) -> str:
        """Per term: fused or on lists, and why not fused; then the generated kernel's source."""
        fused, rest = self.split(terms)
        lines = [f"backend: {self.name} ({getattr(self, 'reason', '')})"]
        lines += [f"  {_label(b, labels)}: {self.fused_as}" for b in fused]
        lines += [f"  {_label(b, labels)}: {self.rest_as}, because "
                  f"{self.reasons.get(b.key, '?')}" for b in rest]
        if fused:
            lines.append("kernel source:")
            lines.append(self.source(fused, "float32" if self.dtype == torch.float32 else "float64").text)
        return "\n".join(lines)

    def source(self, terms: Sequence[BoundTerm], dtype_name: str):
        """The generated kernel's source for ``terms`` (raises ``Unsupported`` where a term has no code)."""
        return kernel_source(terms, self.dim, dtype_name, self.channel_kinds)

    def _program(self, terms: Sequence[BoundTerm]):
        """The kernel for ``terms`` (one per distinct terms tuple: the step's, Verlet's, counts)."""
        entry = self._programs.get(id(terms))
        if entry is None or entry[0] is not terms:
            fused, rest = self.split(terms)
            shape = getattr(self, "shape", None)  # a backend pickled before shapes has none
            options = {k: v for k, v in (("block", self.block), ("tile", self.tile), ("shape", shape)) if v is not None}
            program = self.build(fused, rest, options) if fused else None
            entry = (terms, program, fused, rest)
            if len(self._programs) >= 32:
                self._programs.clear()
            self._programs[id(terms)] = entry
            self.unfused = tuple(sorted(set(self.unfused) | {b.key for b in rest}))
        return entry[1], entry[3]

    def build(self, fused: list[BoundTerm], rest: list[BoundTerm], options: dict):
        """The program of ``fused`` (a subclass may move terms to ``rest`` where its build fails)."""
        return self.program_type.build(fused, self.dim, self.dtype, self.channel_kinds, **options)

    def evaluate(self, terms: Sequence[BoundTerm], table: CellTable, state, inputs, plan: NeighborPlan) -> PairResult:
        if not terms:
            return PairResult({})
        program, rest = self._program(terms)
        sums: dict[tuple, Any] = {}
        result = PairResult(sums)
        if program is not None:
            pos = state.pos
            channels = {name: state.channels[name] for name in program.plan.channels}

            def reference(swapped, pos_, vel_, channels_):
                layout, disp, dist2 = edge_geometry(table, pos_, plan, state.alive)
                chans = {**state.channels, **channels_}
                found = evaluate_edges(swapped, layout, disp, dist2, PairInputs(vel_, state.type, chans), plan.radius)
                return program.join(found, pos_.shape[0] * pos_.shape[1], pos_.dtype, pos_.device)

            columns = fused_columns(program, reference, table, pos, state.vel, state.type, channels, inputs)
            sums.update(program.split(columns, tuple(pos.shape[:2])))
        if rest:
            # padded lists where the step allocated them (its own unfused terms); exact edge lists
            # for terms outside the step (energy, diagnostics), which run uncaptured
            fallback = self.fallback if plan.capacity is not None and not self.rest_on_edges else self.exact
            other = fallback.evaluate(rest, table, state, inputs, plan)
            sums.update(other.sums)
            result.overflow, result.needed = other.overflow, other.needed
        return result


class CBackend(FusedBackend):
    """Pair terms in one generated C kernel on the CPU (:mod:`.c_program`), no lists; gradients
    through the edge backend. Terms the generator cannot express, and every term where the
    kernel failed to build (``build_failure``), run on exact edge lists beside it."""

    name = "c-fused"
    syncs = True  # a ctypes call: no torch.compile, no CUDA graph
    program_type = CProgram
    rest_on_edges = True
    fused_as, rest_as = "fused (C kernel)", "on exact edge lists beside the kernel"
    # the CPU default: a term written with torch functions (not expr.ops) runs on edges as it always did
    trace_errors = (Exception,)

    def __init__(self, dim: int, dtype: torch.dtype, channel_kinds: Mapping[str, str] | None = None) -> None:
        super().__init__(dim, dtype, channel_kinds=channel_kinds)
        self.build_failure: str | None = None

    def __getstate__(self) -> dict:
        """Pickled without its loaded kernels (ctypes functions); they are loaded again on first use."""
        return {**self.__dict__, "_programs": {}}

    def source(self, terms: Sequence[BoundTerm], dtype_name: str):
        return c_kernel_source(terms, self.dim, dtype_name, self.channel_kinds, fuse_d2=torch_fuses())

    def split(self, terms: Sequence[BoundTerm]) -> tuple[list[BoundTerm], list[BoundTerm]]:
        if self.build_failure is None:
            return super().split(terms)
        for bound in terms:
            self.reasons[bound.key] = self.build_failure
        return [], list(terms)

    def build(self, fused: list[BoundTerm], rest: list[BoundTerm], options: dict):
        try:
            return CProgram.build(fused, self.dim, self.dtype, self.channel_kinds)
        except RuntimeError as error:
            self.build_failure = str(error)
            for bound in fused:
                self.reasons[bound.key] = self.build_failure
            rest.extend(fused)
            return None


def _label(bound: BoundTerm, labels: Sequence[str]) -> str:
    """``rules[i] (Label) term 'name'`` of a bound term."""
    i = bound.key[0][0]
    rule = f"rules[{i}] ({labels[i]})" if 0 <= i < len(labels) else f"rules{list(bound.key[0])}"
    return f"{rule} term {bound.key[1]!r}"


def fused_supported(device: torch.device, dtype: torch.dtype) -> tuple[bool, str]:
    """Whether the fused kernel can run here, and if not, why."""
    if not triton_available():
        return False, "Triton is not installed"
    if device.type != "cuda" and not interpreting():
        return False, "the fused kernel needs CUDA (or TRITON_INTERPRET=1)"
    if dtype not in (torch.float32, torch.float64):
        return False, f"the fused kernel computes in float32 or float64, not {dtype}"
    return True, ""


def choose_backend(method: str, device: torch.device, dtype: torch.dtype, dim: int, dense_table: bool,
                   capped: bool, channel_kinds: Mapping[str, str] | None = None) -> tuple[Any, str]:
    """The backend for ``method`` (``"auto"``, ``"compact"``, ``"padded"``, ``"triton"``, ``"fused"``)
    and the dense list method it uses, with why (``backend.reason``); ``channel_kinds``: the
    scene's channel kinds by name (the fused kernel reads bool channels as bools)."""
    fused_ok, why = fused_supported(device, dtype)
    if not dense_table:
        fused_ok, why = False, "the cell table is sparse (a region much larger than the particles)"
    if capped:
        fused_ok, why = False, "a neighbor cap (max_neighbors) selects lists, which the fused kernel has none of"
    if method in ("triton", "fused"):
        if not fused_ok:
            raise ValueError(f"neighbor_method: {method!r} needs the fused kernel, but {why}")
        backend = FusedBackend(dim, dtype, channel_kinds=channel_kinds)
        backend.reason = f"neighbor_method={method!r}"
        return backend, "triton" if device.type == "cuda" else "padded"
    if method == "auto":
        if device.type == "cuda" and fused_ok:
            backend = FusedBackend(dim, dtype, channel_kinds=channel_kinds)
            backend.reason = "CUDA with Triton: one fused kernel"
            return backend, "triton" if dtype == torch.float32 else "padded"
        if device.type == "cpu":
            c_ok, c_why = c_available()
            if dtype not in (torch.float32, torch.float64):
                c_ok, c_why = False, f"the C kernel computes in float32 or float64, not {dtype}"
            if not dense_table:
                c_ok, c_why = False, "the cell table is sparse (a region much larger than the particles)"
            if capped:
                c_ok, c_why = False, "a neighbor cap (max_neighbors) selects lists, which the C kernel has none of"
            if c_ok:
                backend = CBackend(dim, dtype, channel_kinds=channel_kinds)
                backend.reason = "CPU: one generated C kernel"
                return backend, "compact"
            backend = EdgeBackend()
            backend.reason = f"CPU: exact edge lists ({c_why})"
            return backend, "compact"
        backend = DenseBackend()
        backend.reason = f"padded lists ({why})"
        return backend, "padded"
    if method == "compact":
        backend = EdgeBackend()
        backend.reason = "neighbor_method='compact'"
        return backend, "compact"
    if method == "padded":
        backend = DenseBackend()
        backend.reason = "neighbor_method='padded'"
        return backend, "padded"
    raise ValueError(f"neighbor_method: expected 'auto', 'compact', 'padded', 'triton' or 'fused', got {method!r}")
