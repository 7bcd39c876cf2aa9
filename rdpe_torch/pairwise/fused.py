"""The fused backend: the generated kernel (:mod:`.codegen`), compiled once per kernel structure,
launched on the step's cell table, and differentiable through the torch backend.

The kernel writes every term of the scene into one ``[M, C]`` buffer (named columns, see
:class:`~rdpe_torch.pairwise.codegen.Plan`). :class:`FusedSums` wraps the launch in an
``autograd.Function`` whose backward runs the generated adjoint kernel (:mod:`.adjoint`: the
same traced terms, differentiated symbolically, no neighbor lists) where every term has one, and
otherwise recomputes the columns with the torch edge backend and differentiates those (the
reference): gradients are the torch backend's, on any device.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from torch import Tensor

from ..expr.nodes import Unsupported
from ..expr.triton import compile_source
from ..params import resolve
from .adjoint import AdjointSource, Wants, adjoint_source
from .codegen import Plan, Source, kernel_source
from .terms import BoundTerm, Nearest, PairTerm, Table, resolve_terms
from .tuning import tuned_block

# Kernel shape: queries per program x candidates per tile. Of eight shapes on an H100
# (2026-12-22), 32 x 4 was the fastest for boids 50k and 1M (1.11 and 10.6 ms against 1.42 and
# 14.8 at 64 x 4), within 2 % for LJ 100k and 9 % for particle life 100k.
DEFAULT_BLOCK = 32
DEFAULT_TILE = 4
# The cell shape (one cell's queries per program, candidates loaded once per tile for all of them)
# pays where cells are crowded: chosen where the particles per cell slot reach CELL_DENSITY. On an
# H100 (2026-12-22), particle life 100k (1,234 per cell) 8.76 ms at 16 x 32 against 11.6 for the
# best query shape; boids 50k (37 per cell) 2.26 ms at its best cell shape against 1.13.
CELL_BLOCK = 16
CELL_TILE = 32
CELL_DENSITY = 64.0
SHAPES = ("query", "cell")


def triton_available() -> bool:
    try:
        import triton  # noqa: F401
    except ImportError:
        return False
    return True


def compile_kernel(source: Source) -> Any:
    """The jitted kernel of ``source``."""
    return compile_source(source.text, f"pair_sums_{source.key}", f"pair_sums_{source.key}")


@dataclasses.dataclass
class FusedProgram:
    """The kernel for one set of terms, with how to feed it and read it back."""

    terms: tuple[BoundTerm, ...]
    source: Source
    kernel: Any
    dim: int
    block: int | str | None = None
    """Queries per program: None for ``DEFAULT_BLOCK``; ``"tune"`` to time :data:`.tuning.BLOCK_CHOICES`
    at the first eager CUDA launch and keep the fastest (in ``blocks``). Tuning is opt-in: on the
    card the block sets how a tile's partial sums are reduced, so a timed choice may change the last
    bits of a result from run to run, where a fixed block gives the same bits every time."""
    tile: int | None = None
    """Candidates per tile: None for ``DEFAULT_TILE`` (query shape) or ``CELL_TILE`` (cell shape)."""
    shape: str | None = None
    """``"query"`` (consecutive queries per program, each loading its own candidates), ``"cell"``
    (the queries of one cell per program, sharing each tile's loads) or None: the cell shape where
    the particles per cell slot (``M / (B * cells)``) reach :data:`CELL_DENSITY`."""
    channel_kinds: Mapping[str, str] | None = None
    use_adjoint: bool = True
    """Whether the backward runs the adjoint kernel where it applies (False: always the edge reference)."""
    last_backward: str = ""
    """How the last backward ran: ``"adjoint"`` or ``"reference: <why>"`` (for diagnostics and tests)."""
    _adjoints: dict = dataclasses.field(default_factory=dict, repr=False)
    blocks: dict = dataclasses.field(default_factory=dict)
    """The block each kernel runs at (``"forward"``, ``("adjoint", key)``) once tuned, with the timings."""

    def shape_for(self, num: int, slots: int) -> str:
        """The kernel shape for ``num`` queries over ``slots`` cell slots (worlds x cells)."""
        if self.shape is not None:
            if self.shape not in SHAPES:
                raise ValueError(f"shape: expected one of {SHAPES} or None, got {self.shape!r}")
            return self.shape
        return "cell" if num >= CELL_DENSITY * max(slots, 1) else "query"

    def tile_for(self, shape: str) -> int:
        return self.tile if self.tile is not None else (CELL_TILE if shape == "cell" else DEFAULT_TILE)

    @staticmethod
    def default_block(shape: str) -> int:
        return CELL_BLOCK if shape == "cell" else DEFAULT_BLOCK

    def block_for(self, kernel: Any, run: Callable[[int], None], device: torch.device, num: int,
                  shape: str = "query") -> int:
        """The block of ``kernel`` (``"forward"`` or an adjoint key) for ``num`` queries: the fixed one,
        the tuned one, or tuned now where ``device`` allows it."""
        if self.block != "tune":
            return self.block if self.block is not None else self.default_block(shape)
        if (kernel, shape) not in self.blocks:
            found = tuned_block((self.source.key, kernel, shape, self.tile_for(shape), device, num.bit_length()),
                                run, device)
            if found is None:
                return self.default_block(shape)
            self.blocks[kernel, shape] = found
        return self.blocks[kernel, shape][0]

    @property
    def plan(self) -> Plan:
        return self.source.plan

    @classmethod
    def build(cls, terms: Sequence[BoundTerm], dim: int, dtype: torch.dtype,
              channel_kinds: Mapping[str, str] | None = None, **kw: Any) -> FusedProgram:
        source = kernel_source(terms, dim, "float64" if dtype == torch.float64 else "float32", channel_kinds)
        return cls(tuple(terms), source, compile_kernel(source), dim, channel_kinds=channel_kinds, **kw)

    def adjoint(self, wants: Wants, dtype: torch.dtype) -> tuple[AdjointSource | None, Any]:
        """``(source, kernel)`` of the adjoint kernel computing ``wants``, or ``(None, why not)``."""
        key = (wants, dtype)
        if key not in self._adjoints:
            try:
                source = adjoint_source(self.terms, self.dim, "float64" if dtype == torch.float64 else "float32",
                                        wants, self.channel_kinds)
            except Unsupported as err:
                self._adjoints[key] = (None, str(err) or type(err).__name__)
            else:
                name = f"pair_adjoint_{source.key}"
                self._adjoints[key] = (source, compile_source(source.text, name, name))
        return self._adjoints[key]

    def grad_inputs(self, pos: Tensor, vel: Tensor, channels: dict[str, Tensor], inputs: dict | None) -> list[Tensor]:
        """The float tensors the columns depend on, in a fixed order (the autograd inputs):
        positions, velocities, the channels read, tensor parameters, table values."""
        plan = self.plan
        params = [resolve(p, inputs) for p in plan.params]
        return [pos, vel, *[channels[name] for name in plan.channels], *[p for p in params if isinstance(p, Tensor)],
                *[t.values for t in plan.tables]]

    def launch(self, table, pos: Tensor, vel: Tensor, types: Tensor | None, channels: dict[str, Tensor],
               inputs: dict | None) -> Tensor:
        """The ``[M, C]`` columns at ``pos`` (no autograd; no host synchronization)."""
        from ..spatial.triton_neighbors import kernel_inputs, sorted_columns

        plan = self.plan
        b, n, dim = pos.shape
        num = b * n
        dtype = pos.dtype
        device = pos.device
        k = kernel_inputs(table, pos)
        args: list[Any] = k.cols[:dim]
        if plan.reads_vel:
            args += sorted_columns(vel, table.order, dim)[:dim]
        if plan.reads_type:
            args.append(types.reshape(-1).index_select(0, table.order).to(torch.int32))
        for name in plan.channels:
            args.append(channels[name].reshape(-1).index_select(0, table.order).to(dtype).contiguous())
        args += [t.values.detach().to(dtype).contiguous().reshape(-1) for t in plan.tables]
        params = _param_table([resolve(p, inputs) for p in plan.params], b, dtype, device)
        out = torch.zeros(num, max(plan.num_columns, 1), dtype=dtype, device=device)
        box = _box(k.lengths, dtype, device)
        start, end, world = table.start.to(torch.int32), table.end.to(torch.int32), table.world.to(torch.int32)

        shape = self.shape_for(num, start.shape[0])
        tile = self.tile_for(shape)

        def run(block: int) -> None:
            grid, chunks = launch_grid(shape, table, num, block, start)
            self.kernel[(grid,)](
                *args, *k.cells, world, k.active, table.order, start, end, k.offsets, chunks,
                params, box, out, num, b, *k.shape, table.grid.num_cells,
                PX=k.periodic[0], PY=k.periodic[1], PZ=k.periodic[2], DIM=dim,
                BLOCK=block, TILE=tile, NUM_OFFSETS=k.offsets.shape[0], CELL=shape == "cell",
            )

        if num:
            run(self.block_for("forward", run, device, num, shape))
        return out

    def launch_adjoint(self, source: AdjointSource, kernel: Any, table, pos: Tensor, vel: Tensor,
                       types: Tensor | None, channels: dict[str, Tensor], inputs: dict | None, grad: Tensor) -> Tensor:
        """The adjoint kernel's ``[M, W]`` columns (see :class:`AdjointSource`) for upstream ``grad [M, C]``."""
        from ..spatial.triton_neighbors import kernel_inputs, sorted_columns

        plan = self.plan
        b, n, dim = pos.shape
        num = b * n
        dtype, device = pos.dtype, pos.device
        k = kernel_inputs(table, pos)
        args: list[Any] = [*k.cols[:dim], *sorted_columns(vel.detach(), table.order, dim)[:dim]]
        args.append(types.reshape(-1).index_select(0, table.order).to(torch.int32) if types is not None
                    else torch.zeros(1, dtype=torch.int32, device=device))
        for name in plan.channels:
            args.append(channels[name].detach().reshape(-1).index_select(0, table.order).to(dtype).contiguous())
        args += [t.values.detach().to(dtype).contiguous().reshape(-1) for t in plan.tables]
        g = grad.to(dtype).index_select(0, table.order).contiguous()
        params = _param_table([resolve(p, inputs) for p in plan.params], b, dtype, device)
        out = torch.zeros(num, max(source.width, 1), dtype=dtype, device=device)
        box = _box(k.lengths, dtype, device)
        start, end, world = table.start.to(torch.int32), table.end.to(torch.int32), table.world.to(torch.int32)

        shape = self.shape_for(num, start.shape[0])
        tile = self.tile_for(shape)

        def run(block: int) -> None:
            grid, chunks = launch_grid(shape, table, num, block, start)
            kernel[(grid,)](
                *args, g, g.shape[1], *k.cells, world, k.active, table.order, start, end, k.offsets, chunks,
                params, box, out, num, b, *k.shape, table.grid.num_cells,
                PX=k.periodic[0], PY=k.periodic[1], PZ=k.periodic[2], DIM=dim,
                BLOCK=block, TILE=tile, NUM_OFFSETS=k.offsets.shape[0], CELL=shape == "cell",
            )

        if num and source.width:
            run(self.block_for(("adjoint", source.key), run, device, num, shape))
        return out

    def split(self, columns: Tensor, shape: tuple[int, int]) -> dict[tuple, Any]:
        """Per term key, its result from the ``[M, C]`` columns (``[B, N]``, ``[B, N, D]`` or :class:`Nearest`)."""
        b, n = shape
        out: dict[tuple, Any] = {}
        for key, (start, width, reduce) in self.plan.columns.items():
            block = columns[:, start:start + width].reshape(b, n, width)
            value = block if width > 1 else block[..., 0]
            if reduce == "nearest":
                found = columns[:, start + width].reshape(b, n) > 0.5
                out[key] = Nearest(value, found)
            else:
                out[key] = value
        return out

    def join(self, results: dict[tuple, Any], num: int, dtype: torch.dtype, device: torch.device) -> Tensor:
        """The inverse of :meth:`split`: torch-backend results as ``[M, C]`` columns."""
        parts = []
        for key, (_, width, reduce) in self.plan.columns.items():
            value = results[key]
            if reduce == "nearest":
                found = value.found.reshape(num, 1).to(dtype)
                parts += [value.value.reshape(num, width), found]
            else:
                parts.append(value.reshape(num, width).to(dtype))
        return torch.cat(parts, 1) if parts else torch.zeros(num, 1, dtype=dtype, device=device)


def cell_chunks(start: Tensor, end: Tensor, num: int, block: int) -> Tensor:
    """``[G, 2]`` int32 (first, end) sorted positions of the cell shape's programs: each occupied
    cell slot's run ``[start, end)`` cut into chunks of at most ``block`` queries, in slot order;
    the programs beyond the last chunk get an empty range. ``G = ceil(num / block) + min(num,
    slots)`` bounds the chunks without reading their count back (no host synchronization)."""
    slots = start.shape[0]
    device = start.device
    per = (end - start + (block - 1)) // block
    last = per.cumsum(0)
    programs = -(-num // block) + min(num, slots)
    p = torch.arange(programs, device=device, dtype=last.dtype)
    slot = torch.searchsorted(last, p, right=True)
    beyond = slot >= slots
    slot = slot.clamp(max=slots - 1)
    first = start[slot] + (p - (last[slot] - per[slot])) * block
    stop = torch.minimum(first + block, end[slot])
    first = torch.where(beyond, num, first)
    stop = torch.where(beyond, num, stop)
    return torch.stack([first, stop], 1).to(torch.int32).contiguous()


def launch_grid(shape: str, table, num: int, block: int, start: Tensor) -> tuple[int, Tensor]:
    """(programs, chunk table) of a launch in ``shape`` (the query shape reads no chunk table)."""
    if shape == "cell":
        chunks = cell_chunks(table.start, table.end, num, block)
        return chunks.shape[0], chunks
    return -(-num // block), start


def _box(lengths: list[float], dtype: torch.dtype, device: torch.device) -> Tensor:
    """The periodic lengths as a ``[3]`` tensor of the kernel's dtype (cached: no copy per step)."""
    from ..constants import constant

    return constant([float(v) for v in lengths], dtype, device)


def _param_table(params: list[Any], b: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    if not params:
        return torch.zeros(1, b, dtype=dtype, device=device)
    rows = []
    for value in params:
        if isinstance(value, Tensor):
            rows.append(value.detach().to(dtype).reshape(-1).expand(b))
        else:
            rows.append(torch.full((b,), float(value), dtype=dtype, device=device))
    return torch.stack(rows).contiguous()


def substitute(terms: Sequence[BoundTerm], swap: dict[int, Tensor]) -> list[BoundTerm]:
    """``terms`` with the tensors whose ids are in ``swap`` replaced (for recomputation)."""

    def sub(value: Any) -> Any:
        if isinstance(value, Tensor) and id(value) in swap:
            return swap[id(value)]
        if isinstance(value, Table) and id(value.values) in swap:
            return Table(swap[id(value.values)])
        return value

    out = []
    for bound in terms:
        term: PairTerm = bound.term
        new = dataclasses.replace(term, radius=sub(term.radius), params={k: sub(v) for k, v in term.params.items()})
        out.append(BoundTerm(bound.key, new))
    return out


class FusedSums(torch.autograd.Function):
    """The kernel's ``[M, C]`` columns. Backward: the adjoint kernel where it applies (see
    :func:`adjoint_gradients`), else ``reference(terms, pos, vel, channels) -> [M, C]`` (the torch
    edge backend) recomputed and differentiated. Only the inputs autograd asks for get gradients."""

    @staticmethod
    def forward(ctx, program: FusedProgram, reference: Callable, table, types, named: tuple, *tensors: Tensor) -> Tensor:
        ids, inputs = named
        pos, vel = tensors[0], tensors[1]
        names = program.plan.channels
        channels = dict(zip(names, tensors[2:2 + len(names)]))
        ctx.program, ctx.reference, ctx.ids, ctx.inputs = program, reference, ids, inputs
        ctx.table, ctx.types = table, types
        ctx.save_for_backward(*tensors)
        return program.launch(table, pos, vel, types, channels, inputs)

    @staticmethod
    def backward(ctx, grad: Tensor):
        saved = ctx.saved_tensors
        program: FusedProgram = ctx.program
        needed = [i for i in range(len(saved)) if ctx.needs_input_grad[5 + i]]
        out: list[Tensor | None] = [None] * (5 + len(saved))
        if not needed:
            return tuple(out)
        found = None
        program.last_backward = "reference: use_adjoint is off"
        if program.use_adjoint:
            found = adjoint_gradients(program, ctx.table, ctx.types, ctx.inputs, saved, needed, grad)
        if found is None:
            found = dict(zip(needed, reference_gradients(program, ctx.reference, ctx.ids, ctx.inputs, saved,
                                                         needed, grad)))
        for i, g in found.items():
            out[5 + i] = g
        return tuple(out)


def reference_gradients(program: FusedProgram, reference: Callable, ids: tuple, inputs: dict | None,
                        saved: Sequence[Tensor], needed: list[int], grad: Tensor) -> tuple:
    """The gradients of ``saved[i]`` for ``i`` in ``needed``: the columns recomputed by ``reference``
    (the torch edge backend) and differentiated by autograd (None where unused)."""
    names = program.plan.channels
    with torch.enable_grad():
        copies = [t.detach().requires_grad_(i in needed) for i, t in enumerate(saved)]
        terms = substitute(resolve_terms(program.terms, inputs), dict(zip(ids, copies)))
        columns = reference(terms, copies[0], copies[1], dict(zip(names, copies[2:2 + len(names)])))
        return torch.autograd.grad(columns, [copies[i] for i in needed], grad, allow_unused=True)


def symmetric_search(grid) -> bool:
    """Whether the kernel's cell offsets make a symmetric neighbor relation (every offset's negative
    is an offset, modulo the cells of periodic axes): what the adjoint kernel's gather needs."""
    def norm(offset) -> tuple:
        return tuple(v % s if wraps else v for v, s, wraps in zip(offset, grid.shape, grid.periodic))

    offsets = [tuple(o) for o in grid.offsets("cpu").tolist()]
    normed = {norm(o) for o in offsets}
    return all(norm([-v for v in o]) in normed for o in offsets)


def adjoint_gradients(program: FusedProgram, table, types: Tensor | None, inputs: dict | None,
                      saved: Sequence[Tensor], needed: list[int], grad: Tensor) -> dict[int, Tensor] | None:
    """The gradients of ``saved[i]`` (the :meth:`FusedProgram.grad_inputs` order) for ``i`` in
    ``needed`` from the adjoint kernel, or None where it does not apply (the caller falls back)."""
    plan = program.plan
    pos, vel = saved[0], saved[1]
    b, n = pos.shape[:2]
    nc = len(plan.channels)
    resolved = [resolve(p, inputs) for p in plan.params]
    tensor_slots = [p for p, v in enumerate(resolved) if isinstance(v, Tensor)]
    nt = len(tensor_slots)
    wants = Wants(pos=0 in needed, vel=1 in needed, channels=tuple(c for c in range(nc) if 2 + c in needed),
                  params=tuple(p for k, p in enumerate(tensor_slots) if 2 + nc + k in needed),
                  tables=tuple(s for s in range(len(plan.tables)) if 2 + nc + nt + s in needed))
    if not symmetric_search(table.grid):
        program.last_backward = "reference: the cell offsets are not symmetric"
        return None
    source, kernel = program.adjoint(wants, pos.dtype)
    if source is None:
        program.last_backward = f"reference: {kernel}"
        return None
    program.last_backward = "adjoint"
    channels = dict(zip(plan.channels, saved[2:2 + nc]))
    cols = program.launch_adjoint(source, kernel, table, pos, vel, types, channels, inputs, grad)

    def block(key) -> Tensor:
        start, width = source.columns[key]
        return cols[:, start:start + width]

    found: dict[int, Tensor] = {}
    if wants.pos:
        found[0] = block("pos").reshape(pos.shape).to(pos.dtype)
    if wants.vel:
        found[1] = block("vel").reshape(vel.shape).to(vel.dtype)
    for c in wants.channels:
        found[2 + c] = block(("channel", c)).reshape(saved[2 + c].shape).to(saved[2 + c].dtype)
    for k, p in enumerate(tensor_slots):
        if p in wants.params:
            value = saved[2 + nc + k]
            per_world = block(("param", p)).reshape(b, n).sum(1)
            total = per_world.sum() if value.numel() == 1 else per_world
            found[2 + nc + k] = total.reshape(value.shape).to(value.dtype)
    for s in wants.tables:
        values = saved[2 + nc + nt + s]
        t = plan.tables[s].num_types
        kinds = types.reshape(b, n).clamp(0, t - 1)
        total = torch.zeros(b, t, t, dtype=cols.dtype, device=cols.device)
        for key in source.columns:
            if key[0] == "lookup" and key[1] == s:
                part = block(key).reshape(b, n, t)
                for a in range(t):  # per first type: a masked sum, deterministic (no scatter)
                    total[:, a] += (part * (kinds == a)[..., None]).sum(1)
        found[2 + nc + nt + s] = (total if values.dim() == 3 else total.sum(0)).reshape(values.shape).to(values.dtype)
    return found


def fused_columns(program: FusedProgram, reference: Callable, table, pos: Tensor, vel: Tensor, types: Tensor | None,
                  channels: dict[str, Tensor], inputs: dict | None) -> Tensor:
    """The columns of ``program`` at ``pos``, differentiable in every float input."""
    tensors = program.grad_inputs(pos, vel, channels, inputs)
    return FusedSums.apply(program, reference, table, types, (tuple(id(t) for t in tensors), inputs), *tensors)
