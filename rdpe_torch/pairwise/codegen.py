"""Generating the fused kernel: every pair term of a scene traced into one Triton kernel.

:func:`trace_terms` calls each term's functions on symbolic pairs (:class:`SymPair`), which
records the same arithmetic the torch backend runs as an expression graph
(:mod:`rdpe_torch.expr`). :func:`kernel_source` turns the graph into the source of one kernel:
per block of particles (in cell order), for each of the 3^D cells around them, tiles of the
cell's particles are loaded, every term's mask and value computed in registers and reduced into
per-particle accumulators. No neighbor list exists. Query-level values (own velocity, per-world
parameters and what depends only on them) are hoisted out of the loops; equal subexpressions
of different terms are one node, computed once.

Numbers and ``[B]`` tensors among a term's ``radius``/``params`` are runtime arguments (one row
each of a ``[P, B]`` parameter table), so changing them compiles nothing; only the functions'
structure and literals are part of the kernel.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from torch import Tensor

from ..expr.nodes import Expr, Tracer, Unsupported, VecExpr
from ..expr.triton import PAIR, QUERY, TritonEmitter
from ..params import Input
from ..spatial.geometry import minimum_image_code, pair_distance, pair_unit
from .terms import BoundTerm, Table, term_mask, term_value


@dataclass
class Plan:
    """What the generated kernel reads and writes, in argument order.

    Attributes:
        params: one entry per row of the ``[P, B]`` parameter table: the number or tensor it holds.
        tables: the :class:`Table` objects, one pointer argument each.
        channels: scalar channels read (own or neighbor), one sorted column each.
        reads_vel, reads_type: whether velocities / types are loaded.
        columns: per term key, ``(first column, width, reduce)``; ``"nearest"`` adds a found flag column.
        num_columns: columns of the ``[M, C]`` output.
    """

    params: list[Any] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    channels: list[str] = field(default_factory=list)
    reads_vel: bool = False
    reads_type: bool = False
    reads_index: bool = False
    columns: dict[tuple, tuple[int, int, str]] = field(default_factory=dict)
    num_columns: int = 0


class _Slots:
    """Assigns parameter rows and table pointers, reusing one slot for one object."""

    def __init__(self, tracer: Tracer, plan: Plan) -> None:
        self.tracer, self.plan = tracer, plan
        self._params: dict[Any, Expr] = {}
        self._tables: dict[int, "SymTable"] = {}
        self._keep: list[Any] = []

    def value(self, value: Any) -> Any:
        if isinstance(value, Table):
            if id(value) not in self._tables:
                self._tables[id(value)] = SymTable(self.tracer, len(self.plan.tables), value)
                self.plan.tables.append(value)
            return self._tables[id(value)]
        if isinstance(value, (Tensor, Input)) or isinstance(value, (int, float)) and not isinstance(value, bool):
            key = id(value) if isinstance(value, (Tensor, Input)) else ("number", float(value))
            if key not in self._params:
                self._params[key] = self.tracer.leaf(f"param.{len(self.plan.params)}")
                self.plan.params.append(value)
                if isinstance(value, (Tensor, Input)):
                    self._keep.append(value)  # ids stay unique while the plan lives
            return self._params[key]
        return value  # bools, strings: structure, baked in


class SymTable:
    """A traced :class:`Table`: ``table[type_i, type_j]`` is a lookup node."""

    def __init__(self, tracer: Tracer, slot: int, table: Table) -> None:
        self.tracer, self.slot, self.table = tracer, slot, table

    def __getitem__(self, types: tuple[Expr, Expr]) -> Expr:
        ti, tj = types
        return self.tracer.node("lookup", self.slot, ti, tj)


class SymPair:
    """A traced pair (see :mod:`rdpe_torch.pairwise.terms` for the attributes)."""

    def __init__(self, tracer: Tracer, dim: int, plan: Plan, channel_kinds: Mapping[str, str] | None = None) -> None:
        self.tracer, self.dim, self.plan = tracer, dim, plan
        self.channel_kinds = channel_kinds or {}
        self.disp = VecExpr(tuple(tracer.leaf(f"d{a}") for a in "xyz"[:dim]))
        self.dist2 = tracer.leaf("d2")
        self.dist = pair_distance(self.dist2)
        self.unit = pair_unit(self.disp, self.dist2, self.dist)
        self.radius: Any = None

    @property
    def vel_i(self) -> VecExpr:
        self.plan.reads_vel = True
        return VecExpr(tuple(self.tracer.leaf(f"own.v{a}") for a in "xyz"[:self.dim]))

    @property
    def vel_j(self) -> VecExpr:
        self.plan.reads_vel = True
        return VecExpr(tuple(self.tracer.leaf(f"nb.v{a}") for a in "xyz"[:self.dim]))

    @property
    def type_i(self) -> Expr:
        self.plan.reads_type = True
        return self.tracer.leaf("own.type", "i")

    @property
    def type_j(self) -> Expr:
        self.plan.reads_type = True
        return self.tracer.leaf("nb.type", "i")

    def own(self, name: str) -> Expr:
        return self._typed(name, self.tracer.leaf(f"own.c{self._channel(name)}"))

    def other(self, name: str) -> Expr:
        return self._typed(name, self.tracer.leaf(f"nb.c{self._channel(name)}"))

    def _typed(self, name: str, column: Expr) -> Expr:
        """A channel column (loaded in the kernel's float dtype) as the channel's kind: a bool
        channel's 0/1 values become a pair bool; int channels stay exact floats."""
        return column > 0.5 if self.channel_kinds.get(name) == "bool" else column

    def _channel(self, name: str) -> int:
        if name not in self.plan.channels:
            self.plan.channels.append(name)
        return self.plan.channels.index(name)


@dataclass
class TracedTerm:
    key: tuple
    mask: Any
    value: Any
    reduce: str


def trace_terms(terms: Sequence[BoundTerm], dim: int,
                channel_kinds: Mapping[str, str] | None = None) -> tuple[Tracer, Plan, list[TracedTerm]]:
    """Trace every term (raises :class:`Unsupported` if one cannot be expressed); ``channel_kinds``
    names the kind (``"float"``, ``"int"``, ``"bool"``) of the channels terms read."""
    tracer = Tracer()
    plan = Plan()
    slots = _Slots(tracer, plan)
    traced = []
    for bound in terms:
        term = bound.term
        pair = SymPair(tracer, dim, plan, channel_kinds)
        radius = slots.value(term.radius)
        if isinstance(radius, SymTable):
            radius = radius[pair.type_i, pair.type_j]
        pair.radius = radius
        params = {k: slots.value(v) for k, v in term.params.items()}
        mask = term_mask(term, pair, params)
        value = term_value(term, pair, params)
        if not isinstance(mask, Expr) or mask.kind != "b":
            raise Unsupported(f"{bound.key}: the mask is not a pair bool")
        traced.append(TracedTerm(bound.key, mask, value, term.reduce))
    return tracer, plan, traced


# ----------------------------------------------------------------------------- emission
_GEOMETRY = {"dx", "dy", "dz", "d2"}


def pair_leaf(name: str) -> tuple[str, int]:
    """The Triton kernel variable of a pair leaf and its level (the forward and the adjoint kernel)."""
    if name in _GEOMETRY:
        return name, PAIR
    if name.startswith("nb."):
        return name[3:] + "j", PAIR
    if name.startswith("own."):
        return name[4:] + "q", QUERY
    if name.startswith("param."):
        return "p" + name[6:], QUERY
    raise Unsupported(f"unknown leaf {name!r}")


def table_lookup(plan: Plan):
    """The Triton code of a table lookup of ``plan`` (the forward and the adjoint kernel)."""
    def lookup(slot: int, refs: list[str], inside: bool) -> str:
        table = plan.tables[slot]
        t = table.num_types
        index = f"{refs[0]} * {t} + {refs[1]}"
        if table.per_world:
            w = "wq_b" if inside else "wq"
            index = f"({w} * {t} + {refs[0]}) * {t} + {refs[1]}"
        mask = "ok" if inside else "valid"
        return f"tl.load(t{slot}_ptr + ({index}), mask={mask}, other=0.0)"

    return lookup


@dataclass
class Source:
    text: str
    key: str
    plan: Plan


_INDENT = "    "


def kernel_source(terms: Sequence[BoundTerm], dim: int, dtype_name: str,
                  channel_kinds: Mapping[str, str] | None = None) -> Source:
    """The kernel's source for ``terms`` (``dtype_name``: ``"float32"`` or ``"float64"``)."""
    tracer, plan, traced = trace_terms(terms, dim, channel_kinds)
    em = TritonEmitter(pair_leaf, table_lookup(plan))
    acc_lines, update_lines, store_lines = [], [], []
    col = 0
    for k, t in enumerate(traced):
        mask = em.ref(t.mask, True)
        comps = t.value.components if isinstance(t.value, VecExpr) else (t.value,)
        refs = [em.ref(c, True) for c in comps]
        width = len(comps)
        plan.columns[t.key] = (col, width, t.reduce)
        if t.reduce == "sum":
            for c, r in enumerate(refs):
                acc, update, total = sum_lines(f"a{k}_{c}", f"ok & {mask}", r)
                acc_lines.append(acc)
                update_lines.append(update)
                store_lines.append((col + c, total))
        else:
            # the nearest pair; ties go to the neighbor of smallest (flat) index, as in the torch backend
            plan.reads_index = True
            acc_lines.append(f"best{k} = tl.full([BLOCK], float('inf'), dtype=DTYPE)")
            acc_lines.append(f"besti{k} = tl.full([BLOCK], 2147483647, dtype=tl.int64)")
            for c in range(width):
                acc_lines.append(f"a{k}_{c} = tl.zeros([BLOCK], dtype=DTYPE)")
            update_lines += [
                f"key{k} = tl.where(ok & {mask}, d2, float('inf'))",
                f"kmin{k} = tl.min(key{k}, axis=1)",
                f"idx{k} = tl.where((key{k} == kmin{k}[:, None]) & ok & {mask}, indexj, 2147483647)",
                f"imin{k} = tl.min(idx{k}, axis=1)",
                f"pick{k} = (idx{k} == imin{k}[:, None]) & (imin{k}[:, None] < 2147483647)",
                f"better{k} = (kmin{k} < best{k}) | ((kmin{k} == best{k}) & (imin{k} < besti{k}))",
                f"best{k} = tl.where(better{k}, kmin{k}, best{k})",
                f"besti{k} = tl.where(better{k}, imin{k}, besti{k})",
            ]
            for c, r in enumerate(refs):
                update_lines.append(
                    f"a{k}_{c} = tl.where(better{k}, tl.sum(tl.where(pick{k}, {r} + tl.zeros_like(d2), 0.0), axis=1), a{k}_{c})")
                store_lines.append((col + c, f"a{k}_{c}"))
            store_lines.append((col + width, f"tl.where(best{k} < float('inf'), 1.0, 0.0)"))
            width += 1
        col += width
    plan.num_columns = col
    text = _template(dim, plan, em.outer, em.broadcasts(), em.inner, acc_lines, update_lines, store_lines)
    text = text.replace("DTYPE", f"tl.{dtype_name}")
    key = hashlib.sha1(text.encode()).hexdigest()[:16]
    return Source(text.replace("KERNEL_NAME", f"pair_sums_{key}"), key, plan)


DEFER_SUMS = True
"""Sums kept per tile lane (``[BLOCK, TILE]`` accumulators, added across the lanes once, at the
end) rather than reduced across the tile at every step."""


def sum_lines(name: str, mask: str, value: str) -> tuple[str, str, str]:
    """(initialisation, update per tile, final value) of a per-query sum of ``value`` where ``mask``."""
    if DEFER_SUMS:
        return (f"{name} = tl.zeros([BLOCK, TILE], dtype=DTYPE)", f"{name} += tl.where({mask}, {value}, 0.0)",
                f"tl.sum({name}, axis=1)")
    return (f"{name} = tl.zeros([BLOCK], dtype=DTYPE)", f"{name} += tl.sum(tl.where({mask}, {value}, 0.0), axis=1)",
            name)


KERNEL_ARGS = (
    "        cx_ptr, cy_ptr, cz_ptr, world_ptr, active_ptr, order_ptr, start_ptr, end_ptr, off_ptr, chunk_ptr,",
    "        param_ptr, box_ptr, out_ptr, num, num_worlds, nx, ny, nz, num_cells,",
    "        PX: tl.constexpr, PY: tl.constexpr, PZ: tl.constexpr, DIM: tl.constexpr,",
    "        BLOCK: tl.constexpr, TILE: tl.constexpr, NUM_OFFSETS: tl.constexpr, CELL: tl.constexpr):",
)
"""The arguments after the columns, shared by the forward and the adjoint kernel. ``CELL`` picks
the kernel's shape: False, ``BLOCK`` consecutive queries per program, each loading its own
``[BLOCK, TILE]`` candidates; True, the queries of one chunk of one cell (``chunk_ptr``: first and
end per program, see :func:`~rdpe_torch.pairwise.fused.cell_chunks`), who share their cells'
runs, so a tile's ``TILE`` candidates are loaded once for all of them."""


def query_lines() -> list[str]:
    """The program's queries ``q``, ``valid``, their cells, worlds and ``live``; in the cell shape
    also the chunk's cell (``cx0``, ``cy0``, ``cz0``, ``w0``) and whether it has a live query."""
    return [
        "pid = tl.program_id(0)",
        "if CELL:",
        "    first = tl.load(chunk_ptr + 2 * pid)",
        "    q = first + tl.arange(0, BLOCK)",
        "    valid = q < tl.load(chunk_ptr + 2 * pid + 1)",
        "else:",
        "    q = pid * BLOCK + tl.arange(0, BLOCK)",
        "    valid = q < num",
        "cxq = tl.load(cx_ptr + q, mask=valid, other=0)",
        "cyq = tl.load(cy_ptr + q, mask=valid, other=0)",
        "czq = tl.load(cz_ptr + q, mask=valid, other=0)",
        "wq = tl.load(world_ptr + q, mask=valid, other=0)",
        "live = (tl.load(active_ptr + q, mask=valid, other=0) != 0) & valid",
        "if CELL:",
        "    head = tl.minimum(first, num - 1)",
        "    cx0 = tl.load(cx_ptr + head)",
        "    cy0 = tl.load(cy_ptr + head)",
        "    cz0 = tl.load(cz_ptr + head)",
        "    w0 = tl.load(world_ptr + head)",
        "    live0 = tl.sum(live.to(tl.int32), axis=0) > 0",
    ]


def run_lines() -> list[str]:
    """In the loop over offsets ``o``: the run ``s_b``, ``length_b`` of the cell at ``o`` (per query
    ``[BLOCK, 1]``, or one for the program in the cell shape) and the tile loop's head."""
    return [
        "if CELL:",
        "    s_b, length_b = cell_run(o, off_ptr, cx0, cy0, cz0, w0, live0, start_ptr, end_ptr, nx, ny, nz,",
        "                             num_cells, PX, PY, PZ, DIM)",
        "    longest = length_b",
        "else:",
        "    s, length = cell_run(o, off_ptr, cxq, cyq, czq, wq, live, start_ptr, end_ptr, nx, ny, nz, num_cells,",
        "                         PX, PY, PZ, DIM)",
        "    longest = tl.max(length)",
        "    s_b = s[:, None]",
        "    length_b = length[:, None]",
        "t0 = longest * 0",
        "while t0 < longest:  # (a while loop: Triton's interpreter cannot take a tensor range bound)",
    ]


def tile_lines() -> list[str]:
    """A tile's candidates ``j`` (``[BLOCK, TILE]``, or ``[1, TILE]`` in the cell shape), the mask of
    the loads ``okj`` and the pair mask ``ok`` (a candidate of the run, not the query itself)."""
    return [
        "t = t0 + lanes[None, :]",
        "j = s_b + t",
        "okj = t < length_b",
        "if CELL:",
        "    ok = okj & (j != q_b) & live_b",
        "else:",
        "    ok = okj & (j != q_b)",
    ]


def _template(dim, plan: Plan, outer, broadcasts, inner, acc_lines, update_lines, store_lines) -> str:
    axes = "xyz"[:dim]
    args = [f"{a}_ptr" for a in axes]
    own_loads = [f"{a}q = tl.load({a}_ptr + q, mask=valid, other=0.0)" for a in axes]
    nb_loads = []
    if plan.reads_vel:
        args += [f"v{a}_ptr" for a in axes]
        own_loads += [f"v{a}q = tl.load(v{a}_ptr + q, mask=valid, other=0.0)" for a in axes]
        nb_loads += [f"v{a}j = tl.load(v{a}_ptr + j, mask=okj, other=0.0)" for a in axes]
    if plan.reads_index:
        nb_loads.append("indexj = tl.load(order_ptr + j, mask=okj, other=0)")
    if plan.reads_type:
        args.append("type_ptr")
        own_loads.append("typeq = tl.load(type_ptr + q, mask=valid, other=0)")
        nb_loads.append("typej = tl.load(type_ptr + j, mask=okj, other=0)")
    for c in range(len(plan.channels)):
        args.append(f"c{c}_ptr")
        own_loads.append(f"c{c}q = tl.load(c{c}_ptr + q, mask=valid, other=0.0)")
        nb_loads.append(f"c{c}j = tl.load(c{c}_ptr + j, mask=okj, other=0.0)")
    args += [f"t{k}_ptr" for k in range(len(plan.tables))]
    param_loads = [f"p{k} = tl.load(param_ptr + {k} * num_worlds + wq, mask=valid, other=1.0)"
                   for k in range(len(plan.params))]
    geometry = []
    for a in axes:
        geometry.append(f"r{a} = tl.load({a}_ptr + j, mask=okj, other=0.0) - {a}q_b")
        geometry.append(f"if P{a.upper()}:")
        geometry.append(_INDENT + minimum_image_code(f"r{a}", f"l{a}", f"d{a}"))
        geometry.append("else:")
        geometry.append(_INDENT + f"d{a} = r{a}")
    geometry.append("d2 = " + " + ".join(f"d{a} * d{a}" for a in axes))
    own_b = [f"{a}q_b = {a}q[:, None]" for a in axes]
    lines = [
        "import triton",
        "import triton.language as tl",
        "from rdpe_torch.spatial.triton_neighbors import cell_run",
        "",
        "",
        "@triton.jit",
        "def KERNEL_NAME(" + ", ".join(args) + ",",
        *KERNEL_ARGS,
    ]
    body = [
        *query_lines(),
        "lx = tl.load(box_ptr + 0)  # periodic lengths in the kernel's dtype (a float argument would be float32)",
        "ly = tl.load(box_ptr + 1)",
        "lz = tl.load(box_ptr + 2)",
        *own_loads, *param_loads, *outer, *acc_lines,
        "lanes = tl.arange(0, TILE)",
        "q_b = q[:, None]",
        "wq_b = wq[:, None]",
        "live_b = live[:, None]",
        *own_b, *broadcasts,
        "for o in range(NUM_OFFSETS):",
    ]
    loop = run_lines()
    tile = [*tile_lines(), *geometry, *nb_loads, *inner, *update_lines, "t0 += TILE"]
    stores = ["row = tl.load(order_ptr + q, mask=valid, other=0).to(tl.int64) * " + str(plan.num_columns)]
    stores += [f"tl.store(out_ptr + row + {c}, {v}, mask=valid)" for c, v in store_lines]
    out = lines + [_INDENT + b for b in body] + [_INDENT * 2 + b for b in loop]
    out += [_INDENT * 3 + b for b in tile] + [_INDENT + s for s in stores]
    return "\n".join(out) + "\n"
