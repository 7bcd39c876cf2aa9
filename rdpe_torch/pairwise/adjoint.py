"""The adjoint of the fused kernel: gradients of the pair sums, generated from the same traced terms.

For upstream gradients ``G [M, C]`` of the forward's columns (:mod:`.codegen`), the pair function
``phi(i, j) = sum_terms [mask(i, j)] sum_c G[i, c] value_c(i, j)`` is differentiated symbolically
(:func:`rdpe_torch.expr.adjoint.gradients`). With ``disp = x_j - x_i`` (minimum image, whose
derivative is the identity) particle ``k`` receives::

    dL/dx_k = sum_j  -dphi(k, j)/d disp  +  dphi(j, k)/d disp'      (disp' = x_k - x_j = -disp)
    dL/dv_k = sum_j   dphi(k, j)/d v_own +  dphi(j, k)/d v_nb        (channels alike)

where ``d/d disp`` includes the chain through ``dist2`` (the value's ``dist2`` is ``disp . disp``
on the torch path; the masks use the search's distances and carry no gradient). The second half
evaluates each pair with its roles swapped and ``G`` read from the neighbor, so the kernel is a
pure gather over the same 3^D-cell candidates as the forward: no atomics, deterministic. That
needs a symmetric neighbor relation, which the dense cell search with radius masks is (its
offsets are symmetric, also on periodic axes of one or two cells). Per-world tensor parameters
and ``[T, T]`` tables get per-particle partial sums (the direct half only: each ordered pair is
one particle's), reduced with torch afterwards.

:func:`adjoint_source` raises :class:`~rdpe_torch.expr.nodes.Unsupported` for what it does not
cover (``"nearest"`` terms, table lookups not indexed by the particle's own type first, more
than :data:`MAX_TABLE_TYPES` types); the caller then differentiates the edge reference instead.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..expr.adjoint import add, gradients, mul, neg, select, substitute
from ..expr.nodes import Expr, Unsupported, VecExpr
from ..expr.triton import QUERY, TritonEmitter
from ..spatial.geometry import minimum_image_code
from .codegen import (KERNEL_ARGS, Plan, pair_leaf, query_lines, run_lines, sum_lines, table_lookup, tile_lines,
                      trace_terms)
from .terms import BoundTerm, Table

MAX_TABLE_TYPES = 16
"""Tables of more types than this take the edge reference (one accumulator per type per lookup)."""

_INDENT = "    "


@dataclass(frozen=True)
class Wants:
    """Which input gradients the kernel computes: positions, velocities, the channels (indices into
    ``Plan.channels``), tensor parameters (indices into ``Plan.params``), tables (into ``Plan.tables``)."""

    pos: bool = True
    vel: bool = False
    channels: tuple[int, ...] = ()
    params: tuple[int, ...] = ()
    tables: tuple[int, ...] = ()


@dataclass
class AdjointSource:
    """The adjoint kernel's source and its ``[M, W]`` output layout.

    Attributes:
        plan: the forward's plan (the same tracing: arguments in the same order).
        columns: per output, ``(first column, width)``: ``"pos"``, ``"vel"`` (D each),
            ``("channel", c)``, ``("param", p)`` (1 each), ``("lookup", slot, n)``
            (``T`` columns: the partials of ``table[type_i, b]`` for ``b < T``).
        width: W.
    """

    text: str
    key: str
    plan: Plan
    columns: dict[Any, tuple[int, int]] = field(default_factory=dict)
    width: int = 0


def adjoint_source(terms: Sequence[BoundTerm], dim: int, dtype_name: str, wants: Wants,
                   channel_kinds: Mapping[str, str] | None = None) -> AdjointSource:
    """The adjoint kernel of ``terms`` for the gradients ``wants`` names (see the module's doc)."""
    tracer, plan, traced = trace_terms(terms, dim, channel_kinds)
    axes = "xyz"[:dim]
    leaf = tracer.leaf
    disp = [leaf(f"d{a}") for a in axes]
    d2 = leaf("d2")
    vel = [(leaf(f"own.v{a}"), leaf(f"nb.v{a}")) for a in axes]
    chans = [(leaf(f"own.c{c}"), leaf(f"nb.c{c}")) for c in range(len(plan.channels))]
    params = [leaf(f"param.{p}") for p in range(len(plan.params))]
    lookups = [n for n in tracer.nodes if n.op == "lookup" and n.args[0].args[0] in wants.tables]
    for node in lookups:
        table: Table = plan.tables[node.args[0].args[0]]
        first = node.args[1]
        if not (first.op == "leaf" and first.args[0] == "own.type"):
            raise Unsupported("a table looked up by other than the particle's own type first")
        if table.num_types > MAX_TABLE_TYPES:
            raise Unsupported(f"a table of {table.num_types} types (the adjoint kernel takes up to {MAX_TABLE_TYPES})")
    wrt = [*disp, d2, *(v for pair in vel for v in pair), *(c for pair in chans for c in pair), *params, *lookups]
    numbers = {f"param.{p}" for p, v in enumerate(plan.params) if isinstance(v, (int, float))}
    number_leaf = numbers.__contains__

    totals: list[Any] = [0.0] * len(wrt)
    col = 0
    own_g, nb_g = {}, {}
    for t in traced:
        comps = t.value.components if isinstance(t.value, VecExpr) else (t.value,)
        if t.reduce != "sum":
            raise Unsupported(f"{t.key}: a {t.reduce!r} reduction (its adjoint is not generated)")
        phi: Any = 0.0
        for c, comp in enumerate(comps):
            if isinstance(comp, Expr) and comp.kind == "f":
                own_g[col + c], nb_g[col + c] = leaf(f"own.g{col + c}"), leaf(f"nb.g{col + c}")
                phi = add(phi, mul(own_g[col + c], comp))
        col += len(comps)
        for k, g in enumerate(gradients(phi, wrt, number_leaf)):
            totals[k] = add(totals[k], select(t.mask, g, 0.0))
    grad = dict(zip((w.index for w in wrt), totals))

    swap: dict[int, Any] = {d.index: tracer.node("neg", d) for d in disp}
    pairs = [*vel, *chans, (leaf("own.type", "i"), leaf("nb.type", "i")), *((own_g[c], nb_g[c]) for c in own_g)]
    for own, nb in pairs:
        swap[own.index], swap[nb.index] = nb, own

    outputs: list[tuple[Any, list[Any]]] = []  # (key, per column expression)
    if wants.pos:
        by_disp = [add(grad[d.index], mul(mul(2.0, d), grad[d2.index])) for d in disp]
        outputs.append(("pos", [add(neg(g), substitute(g, swap)) for g in by_disp]))
    if wants.vel:
        outputs.append(("vel", [add(grad[o.index], substitute(grad[n.index], swap)) for o, n in vel]))
    for c in wants.channels:
        o, n = chans[c]
        outputs.append((("channel", c), [add(grad[o.index], substitute(grad[n.index], swap))]))
    for p in wants.params:
        outputs.append((("param", p), [grad[params[p].index]]))

    em = TritonEmitter(pair_leaf, table_lookup(plan))
    acc, update, store = [], [], []
    columns: dict[Any, tuple[int, int]] = {}
    width = 0

    def accumulate(expr: Any, test: str = "ok") -> None:
        nonlocal width
        if isinstance(expr, (int, float)) and expr == 0:
            store.append(f"tl.store(out_ptr + row + {width}, tl.zeros([BLOCK], dtype=DTYPE), mask=valid)")
        else:
            init, step, total = sum_lines(f"a{width}", test, em.ref(expr, True))
            acc.append(init)
            update.append(step)
            store.append(f"tl.store(out_ptr + row + {width}, {total}, mask=valid)")
        width += 1

    for key, exprs in outputs:
        columns[key] = (width, len(exprs))
        for e in exprs:
            accumulate(e)
    for n, node in enumerate(lookups):
        slot = node.args[0].args[0]
        types = plan.tables[slot].num_types
        columns[("lookup", slot, n)] = (width, types)
        g = grad[node.index]
        second = em.ref(node.args[2], True) if not (isinstance(g, (int, float)) and g == 0) else "0"
        for b in range(types):
            accumulate(g, f"ok & ({second} == {b})")
    used = {node.args[0] for node in tracer.nodes if node.op == "leaf" and node.index in em.names}
    text = _template(dim, plan, used, em, acc, update, store, width).replace("DTYPE", f"tl.{dtype_name}")
    key = hashlib.sha1(text.encode()).hexdigest()[:16]
    return AdjointSource(text.replace("KERNEL_NAME", f"pair_adjoint_{key}"), key, plan, columns, width)


def _template(dim: int, plan: Plan, used: set[str], em: TritonEmitter, acc, update, store, width: int) -> str:
    axes = "xyz"[:dim]
    args = [f"{a}_ptr" for a in axes] + [f"v{a}_ptr" for a in axes] + ["type_ptr"]
    args += [f"c{c}_ptr" for c in range(len(plan.channels))] + [f"t{k}_ptr" for k in range(len(plan.tables))]
    own, nb = [f"{a}q = tl.load({a}_ptr + q, mask=valid, other=0.0)" for a in axes], []
    for name in sorted(used):
        var, level = pair_leaf(name)
        if not name.startswith(("own.", "nb.")):
            continue
        field_ = name.split(".", 1)[1]
        index, mask = ("q", "valid") if level == QUERY else ("j", "okj")
        if field_.startswith("g"):
            load = f"tl.load(g_ptr + {index}.to(tl.int64) * num_g + {field_[1:]}, mask={mask}, other=0.0)"
        elif field_ == "type":
            load = f"tl.load(type_ptr + {index}, mask={mask}, other=0)"
        else:
            load = f"tl.load({field_}_ptr + {index}, mask={mask}, other=0.0)"
        (own if level == QUERY else nb).append(f"{var} = {load}")
    params = [f"p{k} = tl.load(param_ptr + {k} * num_worlds + wq, mask=valid, other=1.0)"
              for k in range(len(plan.params))]
    geometry = []
    for a in axes:
        geometry += [f"r{a} = tl.load({a}_ptr + j, mask=okj, other=0.0) - {a}q_b", f"if P{a.upper()}:",
                     _INDENT + minimum_image_code(f"r{a}", f"l{a}", f"d{a}"), "else:", _INDENT + f"d{a} = r{a}"]
    geometry.append("d2 = " + " + ".join(f"d{a} * d{a}" for a in axes))
    head = [
        "import triton", "import triton.language as tl", "from rdpe_torch.spatial.triton_neighbors import cell_run",
        "", "", "@triton.jit",
        "def KERNEL_NAME(" + ", ".join(args) + ", g_ptr, num_g,",
        *KERNEL_ARGS,
    ]
    body = [
        *query_lines(),
        "lx = tl.load(box_ptr + 0)", "ly = tl.load(box_ptr + 1)", "lz = tl.load(box_ptr + 2)",
        *own, *params, *em.outer, *acc,
        "lanes = tl.arange(0, TILE)", "q_b = q[:, None]", "wq_b = wq[:, None]", "live_b = live[:, None]",
        *[f"{a}q_b = {a}q[:, None]" for a in axes], *em.broadcasts(),
        "for o in range(NUM_OFFSETS):",
    ]
    loop = run_lines()
    tile = [*tile_lines(), *geometry, *nb, *em.inner, *update, "t0 += TILE"]
    stores = [f"row = tl.load(order_ptr + q, mask=valid, other=0).to(tl.int64) * {max(width, 1)}", *store]
    out = head + [_INDENT + b for b in body] + [_INDENT * 2 + b for b in loop]
    out += [_INDENT * 3 + b for b in tile] + [_INDENT + s for s in stores]
    return "\n".join(out) + "\n"
