"""Generating the CPU pair kernel: every pair term of a scene traced into one C function.

The CPU twin of :func:`~.codegen.kernel_source`, from the same traced graph
(:func:`~.codegen.trace_terms`) and with the same semantics: each alive particle ``q`` (in the
cell table's sorted order) visits the runs of the 3^D cells at the grid's offsets around its
cell, every candidate ``j != q`` of its world; for each it forms ``x_j - x_i`` per axis (the
minimum image of :func:`~rdpe_torch.spatial.geometry.minimum_image` on periodic axes), the
squared distance, and every term's mask and value, and reduces them into per-particle
accumulators: ``"sum"`` in candidate order, ``"nearest"`` keeping the smallest squared
distance, ties to the smallest original index (the torch backend's rule). Row ``order[q]`` of
the ``[M, C]`` output receives them; rows of dead particles stay zero. No list exists.

How the loop avoids work (none of it changes a result):

* Query-level values (own position, velocity, type and channels, the world's parameters, and
  what depends only on them) are computed once per particle.
* The *reach*: every term's mask is ``d2 < X`` and-ed with more (:func:`~.terms.term_mask`), so
  a candidate at or beyond the largest ``X`` (a per-world radius squared; for a radius table the
  square of its largest entry) passes no mask. Cells whose box lies wholly beyond the reach
  (with a relative slack of 1e-4 in float64) are skipped, as the compiled neighbor search does.
* Each run of a cell is taken in chunks: a first pass writes displacements and ``d2`` into
  buffers (a loop the compiler vectorizes), the candidates within reach (``j != q``) are
  compacted without branches, and only those are evaluated further.
* Per candidate: the radius tests first; the rest of a mask only where the radius test of a
  term that needs it holds; a value needed by one term only inside that term's ``if (mask)``;
  one needed by several where one of their masks holds.

The squared distance accumulates ``d0^2 + d1^2 [+ d2^2]`` in that order, with fused
multiply-adds after the first square where torch's ``addcmul`` uses them (the compiled neighbor
search's rule, :func:`~rdpe_torch.spatial.cpu_loop.torch_fuses`), so the radius tests agree with
the edge lists' (the reference) wherever both see the same displacement.

Calling convention: ``int64_t NAME(const int64_t *ints, void *const *ptrs)``; see
:data:`INTS` and :data:`PTRS` for the order (pointers of unused inputs may be NULL).
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from typing import Any

from ..expr.c import PAIR, PRELUDE, QUERY, CEmitter, emit_lines
from ..expr.nodes import Expr, Tracer, Unsupported, VecExpr
from ..spatial.geometry import minimum_image
from .codegen import Plan, Source, trace_terms
from .terms import BoundTerm

INTS = ("num", "rows", "num_worlds", "nx", "ny", "nz", "num_cells", "num_offsets", "px", "py", "pz", "threads")
"""The int64 arguments: alive (sorted) particles A, rows M of ``pos`` (alive or not), worlds B,
cells per axis, cells per world, cell offsets O, periodic flags, OpenMP threads."""
PTRS = ("pos", "vel", "type", "order", "cells", "world", "start", "end", "offsets", "params", "box", "out", "geometry")
"""The pointer arguments, then one per channel (``plan.channels``), then one per table
(``plan.tables``): sorted ``pos [D, M]`` (one row per axis), ``vel [M, D]`` and ``type [M]``
(int64); ``order``, ``cells [M, D]``, ``world [M]``, the dense table's ``start``/``end [B * C]``
and ``offsets [O, D]`` (int64); ``params [P, B]``, ``box [3]`` periodic lengths (1 on open
axes), ``out [M, C]``; ``geometry [10]`` (float64: the grid's origin, cell size and periodic
lengths per axis, then the table's ``margin``, for skipping cells out of reach); sorted channels ``[M]``, tables ``[T * T]``
or ``[B * T * T]`` (floats in the kernel's dtype unless said)."""

_AXES = "xyz"


def _leaf(dim: int, plan: Plan):
    """The kernel variable of a pair leaf, its level, and how it is loaded."""

    def leaf(name: str) -> tuple[str, int, str | None]:
        if name in ("d2",) or name in tuple(f"d{a}" for a in _AXES[:dim]):
            return name, PAIR, None
        for side, index, level in (("nb.", "j", PAIR), ("own.", "q", QUERY)):
            if name.startswith(side):
                what = name[len(side):]
                if what == "type":
                    return f"type{index}", level, f"type_[{index}]"
                if what.startswith("v") and what[1:] in _AXES:
                    return f"v{what[1:]}{index}", level, f"vel[{index} * {dim} + {_AXES.index(what[1:])}]"
                if what.startswith("c"):
                    return f"c{what[1:]}{index}", level, f"ch{what[1:]}[{index}]"
        if name.startswith("param."):
            k = int(name[6:])
            return f"p{k}", QUERY, f"params[{k} * num_worlds + wq]"
        raise Unsupported(f"unknown leaf {name!r}")

    return leaf


def _lookup(plan: Plan):
    def lookup(slot: int, refs: list[str], inside: bool) -> str:
        table = plan.tables[slot]
        t = table.num_types
        index = f"{refs[0]} * {t} + {refs[1]}"
        if table.per_world:
            index = f"(wq * {t} + {refs[0]}) * {t} + {refs[1]}"
        return f"tab{slot}[{index}]"

    return lookup


def _minimum_image_lines(axis: str, real: str) -> list[str]:
    """C that sets ``d{axis}`` from ``r{axis}`` and the period ``l{axis}``: the one minimum image
    where the axis wraps (computed on every axis, kept on periodic ones: the loop vectorizes)."""
    tracer = Tracer()
    d, period = tracer.leaf("raw"), tracer.leaf("length")
    lines, result = emit_lines(minimum_image(d, period), {d: f"r{axis}", period: f"l{axis}"}, real, f"mi{axis}")
    return lines + [f"const real d{axis} = p{axis} ? {result} : r{axis};"]


def _radius_bound(mask, em: CEmitter, plan: Plan) -> str | None:
    """C for a query-level ``B`` with ``mask => d2 < B``, or None where none is found: the mask of
    :func:`~.terms.term_mask` is ``d2 < X`` and-ed with more; ``X`` query-level (a number or a
    per-world radius, squared) gives ``B = X``, ``X = R * R`` with ``R`` a table lookup gives the
    square of the table's largest magnitude (``tabmax``, per world where the table is)."""
    node = _radius_test(mask)
    if node is None:
        return None
    bound = node.args[1]
    em.emit(bound)
    if em.level[bound.index] != PAIR:
        return em.ref(bound, "f")
    a, b = bound.args if bound.op == "mul" else (None, None)
    if a is b and a is not None and a.op == "lookup":
        slot = a.args[0].args[0]
        m = f"tabmax{slot}[{'wq' if plan.tables[slot].per_world else '0'}]"
        return f"({m} * {m})"
    return None


def _reached(roots) -> set[int]:
    """The indices of the nodes ``roots`` (nodes or numbers) depend on, themselves included."""
    seen: set[int] = set()
    stack = [r for r in roots if isinstance(r, Expr)]
    while stack:
        node = stack.pop()
        if node.index not in seen:
            seen.add(node.index)
            stack += [a for a in node.args if isinstance(a, Expr)]
    return seen


def _radius_test(mask) -> Any:
    """The ``d2 < X`` node that heads ``mask``'s chain of ``and`` (None: none)."""
    node = mask
    while node.op == "and":
        node = node.args[0]
    if node.op == "lt" and node.args[0].op == "leaf" and node.args[0].args[0] == "d2":
        return node
    return None


def _lazy(em: CEmitter, lines: list[tuple[str, int]], users_of, condition_of) -> list[str]:
    """Each line as a declaration and an assignment guarded by the condition of its users."""
    out = []
    for line, index in lines:
        _, ctype, assign = line.split(" ", 2)
        name = assign.split(" = ", 1)[0]
        conditions = [condition_of(k) for k in users_of(index)]
        condition = "1" if not conditions or "1" in conditions else " | ".join(dict.fromkeys(conditions))
        out += [f"{ctype} {name} = 0;", f"if ({condition}) {assign}"]
    return out


def _owners(em: CEmitter, first: int, values: list) -> tuple[list[tuple[str, int]], list[list[str]]]:
    """The pair-level lines from ``first`` on split into those several terms' values need (computed
    once a candidate passes any mask) and, per term, those only its value needs (computed only
    where its own mask holds). Each part keeps the emission order, a valid evaluation order: a
    node several terms need depends only on nodes they all need."""
    reach = [_reached(comps) for comps in values]
    shared, own = [], [[] for _ in values]
    for line, index in zip(em.inner[first:], em.inner_nodes[first:]):
        users = [k for k, seen in enumerate(reach) if index in seen]
        (own[users[0]] if len(users) == 1 else shared).append((line, index))
    return shared, own


def c_kernel_source(terms: Sequence[BoundTerm], dim: int, dtype_name: str,
                    channel_kinds: Mapping[str, str] | None = None, fuse_d2: bool = False) -> Source:
    """The C source of the kernel for ``terms`` (``dtype_name``: ``"float32"`` or ``"float64"``;
    ``fuse_d2``: accumulate the squared distance with fused multiply-adds). Raises
    :class:`~rdpe_torch.expr.nodes.Unsupported` if a term cannot be expressed."""
    if dtype_name not in ("float32", "float64"):
        raise Unsupported(f"the C kernel computes in float32 or float64, not {dtype_name}")
    real = "float" if dtype_name == "float32" else "double"
    _, plan, traced = trace_terms(terms, dim, channel_kinds)
    em = CEmitter(_leaf(dim, plan), _lookup(plan), real)
    bounds = [_radius_bound(t.mask, em, plan) for t in traced]
    masks = [em.ref(t.mask) for t in traced]
    mask_lines = len(em.inner)
    if traced and all(b is not None for b in bounds):  # candidates beyond every term's radius: skipped first
        bounds = list(dict.fromkeys(bounds))
        em.outer.append("real reach2 = " + bounds[0] + ";")
        em.outer += [f"reach2 = {'fmaxf' if real == 'float' else 'fmax'}(reach2, {b});" for b in bounds[1:]]
        reach = "(bd2[t] < reach2)"
    else:
        reach = "1"
    values = []
    for t in traced:
        comps = t.value.components if isinstance(t.value, VecExpr) else (t.value,)
        values.append((comps, [em.ref(c, "f") for c in comps]))
    comps_of = [comps for comps, _ in values]
    shared, own = _owners(em, mask_lines, comps_of)
    value_reach = [_reached(comps) for comps in comps_of]
    # a value several terms need: computed where one of their masks holds
    lazy = _lazy(em, shared, lambda i: [k for k, seen in enumerate(value_reach) if i in seen], lambda k: masks[k])
    # the masks: the radius tests (and what they need) first, the rest of a mask where a radius test
    # of a term that needs it holds (a mask is its radius test and-ed with more)
    tests = [_radius_test(t.mask) for t in traced]
    first = _reached([x for x in tests if x is not None])
    mask_reach = [_reached([t.mask]) | seen for t, seen in zip(traced, value_reach)]
    head = [(line, i) for line, i in zip(em.inner[:mask_lines], em.inner_nodes[:mask_lines]) if i in first]
    rest = [(line, i) for line, i in zip(em.inner[:mask_lines], em.inner_nodes[:mask_lines]) if i not in first]
    mask_code = [line for line, _ in head] + _lazy(
        em, rest, lambda i: [k for k, seen in enumerate(mask_reach) if i in seen],
        lambda k: "1" if tests[k] is None else em.names[tests[k].index])
    acc, update, store = [], [], []
    col = 0
    for k, (t, (comps, refs)) in enumerate(zip(traced, values)):
        width = len(comps)
        plan.columns[t.key] = (col, width, t.reduce)
        acc += [f"real a{k}_{c} = 0;" for c in range(width)]
        body = " ".join(line for line, _ in own[k])
        if t.reduce == "sum":
            adds = " ".join(f"a{k}_{c} += {r};" for c, r in enumerate(refs))
            update.append(f"if ({masks[k]}) {{ {body} {adds} }}")
        else:
            plan.reads_index = True
            acc += [f"real best{k} = (real)INFINITY;", f"int64_t besti{k} = INT64_MAX;"]
            update.append(f"if ({masks[k]} && (d2 < best{k} || (d2 == best{k} && indexj < besti{k}))) {{ {body} "
                          f"best{k} = d2; besti{k} = indexj; "
                          + " ".join(f"a{k}_{c} = {r};" for c, r in enumerate(refs)) + " }")
            store.append((col + width, f"besti{k} != INT64_MAX ? (real)1 : (real)0"))
        store += [(col + c, f"a{k}_{c}") for c in range(width)]
        col += width + (1 if t.reduce == "nearest" else 0)
    plan.num_columns = col
    any_mask = " | ".join(f"({m})" for m in dict.fromkeys(masks)) or "0"
    text = _template(dim, real, plan, em.outer, reach, mask_code, any_mask,
                     lazy, acc, update, store, fuse_d2)
    key = hashlib.sha1(text.encode()).hexdigest()[:16]
    return Source(text.replace("KERNEL_NAME", f"rdpe_pair_sums_{key}"), key, plan)


def _template(dim: int, real: str, plan: Plan, outer, reach, mask_inner, any_mask, value_inner, acc, update, store,
              fuse_d2: bool) -> str:
    axes = _AXES[:dim]
    cull = reach != "1"  # a reach is known: cells wholly beyond it are skipped
    fma = "fmaf" if real == "float" else "fma"
    geometry = []  # the first pass over a chunk of a run: displacements and d^2 into buffers (vectorizable)
    for a in axes:
        geometry.append(f"const real r{a} = pos{a}[j0 + t] - {a}q;")
        geometry += _minimum_image_lines(a, real)
    d2 = f"d{axes[0]} * d{axes[0]}"
    for a in axes[1:]:
        d2 = f"{fma}(d{a}, d{a}, {d2})" if fuse_d2 else f"{d2} + d{a} * d{a}"
    geometry.append(f"bd2[t] = {d2};")
    geometry += [f"b{a}[t] = d{a};" for a in axes]
    buffers = [f"real bd2[CHUNK]{''.join(f', b{a}[CHUNK]' for a in axes)};", "int64_t hit[CHUNK], hits = 0;"]
    # the candidates within reach, other than q, compacted without branches
    compact = f"for (int64_t t = 0; t < len; ++t) {{ hit[hits] = t; hits += {reach} & (j0 + t != q); }}"
    unpack = ["const int64_t t = hit[h];", "const real d2 = bd2[t];", "const int64_t j = j0 + t;"]
    unpack += [f"const real d{a} = b{a}[t];" for a in axes]
    index = ["const int64_t indexj = order[j];"] if plan.reads_index else []
    wrap = ["double gap2 = 0;"] if cull else []
    # the query's image nearest its table cell (positions need not be wrapped, and a table kept by a
    # Verlet skin may hold a query that has since crossed a periodic seam), for the cell test
    centre = []
    for k, a in enumerate(axes):
        n = f"n{a}"
        wrap.append(f"int64_t g{a} = cq[{k}] + off[{k}];")
        if cull:  # the distance from the query to the cell's box (unbounded where the cell reaches out)
            origin, size, period = f"geo[{k}]", f"geo[{3 + k}]", f"geo[{6 + k}]"
            centre.append(f"double c{a} = (double){a}q; "
                          f"if (p{a}) {{ const double mid = {origin} + ((double)cq[{k}] + 0.5) * {size}; "
                          f"c{a} -= {period} * floor((c{a} - mid) / {period} + 0.5); }}")
            wrap.append(f"{{ const int unbounded = p{a} && {n} <= 2; "
                        f"const double lo = unbounded || (!p{a} && g{a} <= 0) ? -INFINITY "
                        f": {origin} + (double)g{a} * {size}; "
                        f"const double hi = unbounded || (!p{a} && g{a} >= {n} - 1) ? INFINITY "
                        f": {origin} + (double)(g{a} + 1) * {size}; "
                        f"const double gap = c{a} < lo ? lo - c{a} : (c{a} > hi ? c{a} - hi : 0.0); "
                        "gap2 += gap * gap; }")
        wrap.append(f"if (p{a}) {{ g{a} %= {n}; if (g{a} < 0) g{a} += {n}; }} "
                    f"else if (g{a} < 0 || g{a} >= {n}) continue;")
    if cull:
        wrap.append("if (gap2 > cull2) continue;")
    lin = f"g{axes[-1]}"
    for a in reversed(axes[:-1]):
        lin = f"({lin}) * n{a} + g{a}"
    channels = [f"const real *restrict ch{c} = (const real *)ptrs[{len(PTRS) + c}];" for c in range(len(plan.channels))]
    tables = [f"const real *restrict tab{s} = (const real *)ptrs[{len(PTRS) + len(plan.channels) + s}];"
              for s in range(len(plan.tables))]
    for s_, table in enumerate(plan.tables):  # the largest magnitude of each table (per world where it is)
        t2 = table.num_types * table.num_types
        count = "num_worlds" if table.per_world else "1"
        tables += [f"real tabmax{s_}[{count} > 0 ? {count} : 1];",
                   (f"for (int64_t w = 0; w < {count}; ++w) {{ tabmax{s_}[w] = 0; for (int64_t k = 0; k < {t2}; ++k) "
                    f"tabmax{s_}[w] = fmax(tabmax{s_}[w], fabs(tab{s_}[w * {t2} + k])); }}"),
                   f"(void)tabmax{s_};"]
    stores = [f"out[row + {c}] = {v};" for c, v in store]
    ints = [f"const int64_t {name} = ints[{i}];" for i, name in enumerate(INTS)]
    ptrs = [
        *[f"const real *restrict pos{a} = (const real *)ptrs[0] + {k} * rows;" for k, a in enumerate(axes)],
        "const real *restrict vel = (const real *)ptrs[1];",
        "const int64_t *restrict type_ = (const int64_t *)ptrs[2];",
        "const int64_t *restrict order = (const int64_t *)ptrs[3];",
        "const int64_t *restrict cells = (const int64_t *)ptrs[4];",
        "const int64_t *restrict world = (const int64_t *)ptrs[5];",
        "const int64_t *restrict tstart = (const int64_t *)ptrs[6];",
        "const int64_t *restrict tend = (const int64_t *)ptrs[7];",
        "const int64_t *restrict offsets = (const int64_t *)ptrs[8];",
        "const real *restrict params = (const real *)ptrs[9];",
        "const real *restrict box = (const real *)ptrs[10];",
        "real *restrict out = (real *)ptrs[11];",
        "const double *restrict geo = (const double *)ptrs[12];",
        *channels, *tables,
    ]
    i1, i2, i3, i4, i5 = ("    " * n for n in (1, 2, 3, 4, 5))
    lines = [
        "/* Generated by rdpe_torch.pairwise.c_kernel: the fused pair kernel for the CPU. */",
        "#include <stdint.h>", "#include <stdlib.h>", "#include <math.h>", "",
        f"typedef {real} real;", "#define CHUNK 64", PRELUDE,
        "int64_t KERNEL_NAME(const int64_t *ints, void *const *ptrs) {",
        *[i1 + s for s in ints + ptrs],
        i1 + "const real lx = box[0], ly = box[1], lz = box[2];",
        i1 + "(void)lx; (void)ly; (void)lz; (void)nz; (void)pz; (void)vel; (void)type_; (void)params;",
        i1 + "#pragma omp parallel for schedule(dynamic, 256) num_threads((int)threads) if (threads > 1)",
        i1 + "for (int64_t q = 0; q < num; ++q) {",
        i2 + "const int64_t wq = world[q];",
        i2 + f"const int64_t *cq = cells + q * {dim};",
        *[i2 + f"const real {a}q = pos{a}[q];" for a in axes],
        *[i2 + s for s in outer + acc + centre],
        # slack far above rounding; widened by the distance a particle may have moved since the table was built
        *([i2 + "const double cullr = sqrt((double)reach2 * (1.0 + 1e-4)) + geo[9]; "
           "const double cull2 = cullr * cullr;"] if cull else []),
        i2 + "for (int64_t o = 0; o < num_offsets; ++o) {",
        i3 + f"const int64_t *off = offsets + o * {dim};",
        *[i3 + s for s in wrap],
        i3 + f"const int64_t slot = wq * num_cells + {lin};",
        i3 + "const int64_t s = tstart[slot], e = tend[slot];",
        i3 + "for (int64_t j0 = s; j0 < e; j0 += CHUNK) {",
        i4 + "const int64_t len = e - j0 < CHUNK ? e - j0 : CHUNK;",
        *[i4 + s for s in buffers],
        i4 + "for (int64_t t = 0; t < len; ++t) {",
        *[i5 + s for s in geometry],
        i4 + "}",
        i4 + compact,
        i4 + "for (int64_t h = 0; h < hits; ++h) {",
        *[i5 + s for s in unpack + mask_inner],
        i5 + f"if (!({any_mask})) continue;",
        *[i5 + s for s in index + value_inner + update],
        i4 + "}",
        i3 + "}",
        i2 + "}",
        i2 + f"const int64_t row = order[q] * {max(plan.num_columns, 1)};",
        *[i2 + s for s in stores],
        i1 + "}",
        i1 + "return 0;",
        "}",
    ]
    return "\n".join(lines) + "\n"
