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

Query-level values (own position, velocity, type and channels, the world's parameters, and what
depends only on them) are computed once per particle. Inside the loop, the nodes the masks need
come first; a candidate no term accepts is skipped before any value is computed.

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

from ..expr.c import PAIR, PRELUDE, QUERY, CEmitter, emit_lines
from ..expr.nodes import Tracer, Unsupported, VecExpr
from ..spatial.geometry import minimum_image
from .codegen import Plan, Source, trace_terms
from .terms import BoundTerm

INTS = ("num", "num_worlds", "nx", "ny", "nz", "num_cells", "num_offsets", "px", "py", "pz", "threads")
"""The int64 arguments: alive (sorted) particles A, worlds B, cells per axis, cells per world,
cell offsets O, periodic flags, OpenMP threads."""
PTRS = ("pos", "vel", "type", "order", "cells", "world", "start", "end", "offsets", "params", "box", "out")
"""The pointer arguments, then one per channel (``plan.channels``), then one per table
(``plan.tables``): sorted ``pos``/``vel [M, D]`` and ``type [M]`` (int64), ``order``, ``cells
[M, D]``, ``world [M]``, the dense table's ``start``/``end [B * C]`` and ``offsets [O, D]`` (int64),
``params [P, B]``, ``box [3]`` periodic lengths, ``out [M, C]``; sorted channels ``[M]``, tables
``[T * T]`` or ``[B * T * T]`` (all floats in the kernel's dtype)."""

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
    """C that sets ``d{axis}`` from ``r{axis}`` and the period ``l{axis}``: the one minimum image."""
    tracer = Tracer()
    d, period = tracer.leaf("raw"), tracer.leaf("length")
    lines, result = emit_lines(minimum_image(d, period), {d: f"r{axis}", period: f"l{axis}"}, real, f"mi{axis}")
    return [f"real d{axis};", f"if (p{axis}) {{ " + " ".join(lines) + f" d{axis} = {result}; }} else d{axis} = r{axis};"]


def c_kernel_source(terms: Sequence[BoundTerm], dim: int, dtype_name: str,
                    channel_kinds: Mapping[str, str] | None = None, fuse_d2: bool = False) -> Source:
    """The C source of the kernel for ``terms`` (``dtype_name``: ``"float32"`` or ``"float64"``;
    ``fuse_d2``: accumulate the squared distance with fused multiply-adds). Raises
    :class:`~rdpe_torch.expr.nodes.Unsupported` if a term cannot be expressed."""
    if dtype_name not in ("float32", "float64"):
        raise Unsupported(f"the C kernel computes in float32 or float64, not {dtype_name}")
    real = "float" if dtype_name == "float32" else "double"
    tracer, plan, traced = trace_terms(terms, dim, channel_kinds)
    em = CEmitter(_leaf(dim, plan), _lookup(plan), real)
    masks = [em.ref(t.mask) for t in traced]
    mask_lines = len(em.inner)
    acc, update, store = [], [], []
    col = 0
    for k, t in enumerate(traced):
        comps = t.value.components if isinstance(t.value, VecExpr) else (t.value,)
        refs = [em.ref(c, "f") for c in comps]
        width = len(comps)
        plan.columns[t.key] = (col, width, t.reduce)
        acc += [f"real a{k}_{c} = 0;" for c in range(width)]
        if t.reduce == "sum":
            update.append(f"if ({masks[k]}) {{ " + " ".join(f"a{k}_{c} += {r};" for c, r in enumerate(refs)) + " }")
        else:
            plan.reads_index = True
            acc += [f"real best{k} = (real)INFINITY;", f"int64_t besti{k} = INT64_MAX;"]
            update.append(f"if ({masks[k]} && (d2 < best{k} || (d2 == best{k} && indexj < besti{k}))) {{ "
                          f"best{k} = d2; besti{k} = indexj; "
                          + " ".join(f"a{k}_{c} = {r};" for c, r in enumerate(refs)) + " }")
            store.append((col + width, f"besti{k} != INT64_MAX ? (real)1 : (real)0"))
        store += [(col + c, f"a{k}_{c}") for c in range(width)]
        col += width + (1 if t.reduce == "nearest" else 0)
    plan.num_columns = col
    any_mask = " | ".join(f"({m})" for m in masks) or "0"
    text = _template(dim, real, plan, em.outer, em.inner[:mask_lines], any_mask, em.inner[mask_lines:], acc,
                     update, store, fuse_d2)
    key = hashlib.sha1(text.encode()).hexdigest()[:16]
    return Source(text.replace("KERNEL_NAME", f"rdpe_pair_sums_{key}"), key, plan)


def _template(dim: int, real: str, plan: Plan, outer, mask_inner, any_mask, value_inner, acc, update, store,
              fuse_d2: bool) -> str:
    axes = _AXES[:dim]
    fma = "fmaf" if real == "float" else "fma"
    geometry = []
    for a in axes:
        geometry.append(f"const real r{a} = pos[j * {dim} + {_AXES.index(a)}] - {a}q;")
        geometry += _minimum_image_lines(a, real)
    d2 = f"d{axes[0]} * d{axes[0]}"
    for a in axes[1:]:
        d2 = f"{fma}(d{a}, d{a}, {d2})" if fuse_d2 else f"{d2} + d{a} * d{a}"
    geometry.append(f"const real d2 = {d2};")
    index = ["const int64_t indexj = order[j];"] if plan.reads_index else []
    wrap = []
    for k, a in enumerate(axes):
        n = f"n{a}"
        wrap.append(f"int64_t g{a} = cq[{k}] + off[{k}];")
        wrap.append(f"if (p{a}) {{ g{a} %= {n}; if (g{a} < 0) g{a} += {n}; }} else if (g{a} < 0 || g{a} >= {n}) continue;")
    lin = f"g{axes[-1]}"
    for a in reversed(axes[:-1]):
        lin = f"({lin}) * n{a} + g{a}"
    channels = [f"const real *restrict ch{c} = (const real *)ptrs[{len(PTRS) + c}];" for c in range(len(plan.channels))]
    tables = [f"const real *restrict tab{s} = (const real *)ptrs[{len(PTRS) + len(plan.channels) + s}];"
              for s in range(len(plan.tables))]
    stores = [f"out[row + {c}] = {v};" for c, v in store]
    ints = [f"const int64_t {name} = ints[{i}];" for i, name in enumerate(INTS)]
    ptrs = [
        "const real *restrict pos = (const real *)ptrs[0];",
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
        *channels, *tables,
    ]
    i1, i2, i3, i4 = ("    " * n for n in (1, 2, 3, 4))
    lines = [
        "/* Generated by rdpe_torch.pairwise.c_kernel: the fused pair kernel for the CPU. */",
        "#include <stdint.h>", "#include <stdlib.h>", "#include <math.h>", "",
        f"typedef {real} real;", PRELUDE,
        "int64_t KERNEL_NAME(const int64_t *ints, void *const *ptrs) {",
        *[i1 + s for s in ints + ptrs],
        i1 + "const real lx = box[0], ly = box[1], lz = box[2];",
        i1 + "(void)lx; (void)ly; (void)lz; (void)nz; (void)pz; (void)vel; (void)type_; (void)params;",
        i1 + "#pragma omp parallel for schedule(dynamic, 256) num_threads((int)threads) if (threads > 1)",
        i1 + "for (int64_t q = 0; q < num; ++q) {",
        i2 + "const int64_t wq = world[q];",
        i2 + f"const int64_t *cq = cells + q * {dim};",
        *[i2 + f"const real {a}q = pos[q * {dim} + {k}];" for k, a in enumerate(axes)],
        *[i2 + s for s in outer + acc],
        i2 + "for (int64_t o = 0; o < num_offsets; ++o) {",
        i3 + f"const int64_t *off = offsets + o * {dim};",
        *[i3 + s for s in wrap],
        i3 + f"const int64_t slot = wq * num_cells + {lin};",
        i3 + "const int64_t s = tstart[slot], e = tend[slot];",
        i3 + "for (int64_t j = s; j < e; ++j) {",
        i4 + "if (j == q) continue;",
        *[i4 + s for s in geometry + mask_inner],
        i4 + f"if (!({any_mask})) continue;",
        *[i4 + s for s in index + value_inner + update],
        i3 + "}",
        i2 + "}",
        i2 + f"const int64_t row = order[q] * {max(plan.num_columns, 1)};",
        *[i2 + s for s in stores],
        i1 + "}",
        i1 + "return 0;",
        "}",
    ]
    return "\n".join(lines) + "\n"
