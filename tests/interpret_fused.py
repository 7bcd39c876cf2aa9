"""The generated fused kernel under Triton's interpreter (run by ``test_backends.py`` with
``TRITON_INTERPRET=1``; also by hand: ``TRITON_INTERPRET=1 python tests/interpret_fused.py``).

Forward: every catalog scene on the fused backend (float32 and float64) against the float64 edge
reference. Gradients: a SimModule run on the fused backend against the same run on edge lists.
"""

from __future__ import annotations

import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import rdpe_torch as rt  # noqa: E402
from rdpe_torch.pairwise.check import compare_sums  # noqa: E402
from rule_catalog import CASES, catalog_scene  # noqa: E402

assert os.environ.get("TRITON_INTERPRET") == "1", "run with TRITON_INTERPRET=1"
torch.set_num_threads(1)
failures = []
results: dict[str, bool] = {}  # check name -> passed (written to $INTERPRET_RESULTS as JSON)


def record(check: str, ok: bool) -> None:
    results[check] = results.get(check, True) and bool(ok)
start = time.time()
for name in CASES:
    for dim, periodic, layout, dtype in ((2, True, "clustered", torch.float32), (3, False, "uniform", torch.float64)):
        sim = catalog_scene(name, dim, periodic, layout, n=60, dtype=dtype, neighbor_method="fused")
        assert sim.backend.name == "fused" and not sim.backend.split(sim.program.terms)[1], "every term must fuse"
        if name != CASES[0]:  # the interpreter's time grows with the tiles per query: the default shape once
            sim.backend.tile = 16
        tol = 2e-5 if dtype == torch.float32 else 1e-11
        for e in compare_sums(sim):
            ok = e.error < tol and e.found_mismatches == 0 and e.scale > 0
            print(f"{name} {dim}D periodic={periodic} {layout} {str(dtype)[6:]} {e.key}: error {e.error:.2e} "
                  f"(scale {e.scale:.2e}, found mismatches {e.found_mismatches}) {'ok' if ok else 'FAIL'}")
            record(f"forward {name}", ok)
            if not ok:
                failures.append((name, dim, e))


# the kernel's block (queries per program, tuned by timing on CUDA) changes no column bitwise
for name in CASES:
    sim = catalog_scene(name, 3, True, "clustered", n=60, dtype=torch.float32, neighbor_method="fused")
    program, _ = sim.backend._program(sim.program.terms)
    table = sim.program.hashing.build(sim.state.pos, sim.state.alive)
    channels = {c: sim.state.channels[c] for c in program.plan.channels}
    columns = []
    for block in (16, 128):
        program.block = block
        columns.append(program.launch(table, sim.state.pos, sim.state.vel, sim.state.type, channels, sim.inputs))
    ok = torch.equal(*columns) and bool(columns[0].abs().sum() > 0)
    print(f"{name}: blocks 16 and 128 give bitwise the same columns {ok} ({time.time() - start:.0f} s)")
    record(f"block invariance {name}", ok)
    if not ok:
        failures.append(("block invariance", name))


# the cell shape (one cell's queries per program, shared candidate loads) against the same reference;
# in 2D but for one scene (a 3D program visits three times the cells, and the interpreter's time with them)
for k, name in enumerate(CASES):
    dim, periodic, layout, dtype = ((2, True, "clustered", torch.float32), (2, False, "uniform", torch.float64))[k % 2]
    if name == "per_world":
        dim, periodic, layout, dtype = 3, False, "uniform", torch.float64
    sim = catalog_scene(name, dim, periodic, layout, n=60, dtype=dtype, neighbor_method="fused")
    sim.backend.shape, sim.backend.block, sim.backend.tile = "cell", 16, 16
    tol = 2e-5 if dtype == torch.float32 else 1e-11
    for e in compare_sums(sim):
        ok = e.error < tol and e.found_mismatches == 0 and e.scale > 0
        print(f"cell shape: {name} {dim}D {e.key}: error {e.error:.2e} {'ok' if ok else 'FAIL'} ({time.time() - start:.0f} s)")
        record(f"forward cell {name}", ok)
        if not ok:
            failures.append(("cell", name, e))


def gradients(method, shape=None):
    sim = catalog_scene("boids", 2, True, "clustered", n=60, dtype=torch.float64, neighbor_method=method)
    if shape is not None:
        sim.backend.shape = shape
    module = rt.SimModule(sim, ["Separate.strength", "Cohere.strength", "Collide.radius"], per_world=True)
    final = module(steps=4)
    loss = (final.pos ** 2).mean()
    loss.backward()
    paths = {entry[1].last_backward for entry in getattr(sim.backend, "_programs", {}).values() if entry[1] is not None}
    return {k: p.grad.clone() for k, p in module.params.items()}, paths


from rdpe_torch.spatial import Grid, SpatialHash, estimate_capacity, find_neighbors  # noqa: E402
from rdpe_torch.spatial import triton_neighbors as lists_module  # noqa: E402

DEFAULT_LIST_BLOCK = lists_module.LIST_BLOCK
for dim in (2, 3):
    for periodic in (False, True):
        # the interpreter's time grows with the programs launched: one at the default shape, then wide blocks
        lists_module.LIST_BLOCK = DEFAULT_LIST_BLOCK if (dim, periodic) == (2, False) else 512
        gen = torch.Generator().manual_seed(dim + periodic)
        pos = torch.rand(2, 150, dim, generator=gen) * 0.6
        alive = torch.rand(2, 150, generator=gen) > 0.1
        grid = Grid.covering(0.1, 0.0, 0.6, periodic=periodic, dim=dim)
        table = SpatialHash(grid, 2, table="dense").build(pos, alive)
        cap = estimate_capacity(table, pos, 0.1)
        ref = find_neighbors(table, pos, 0.1, cap, method="padded")
        got = find_neighbors(table, pos, 0.1, cap, method="triton")
        same = torch.equal(ref.index, got.index) and torch.equal(ref.mask, got.mask) and int(ref.count.sum()) > 0
        print(f"list kernel {dim}D periodic={periodic}: identical to the padded lists {same} ({time.time() - start:.0f} s)")
        record(f"lists {dim}D periodic={periodic}", same)
        if not same:
            failures.append(("lists", dim, periodic))

from rdpe_torch import rules as R  # noqa: E402

xs = torch.arange(6, dtype=torch.float64) * 0.1 - 0.25
lattice = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(1, -1, 2)
checker = (torch.arange(36) % 2).reshape(1, -1)
tied = {}
for method in ("fused", "compact"):
    sim = rt.Simulation(36, [R.Chase(self_type=0, target_type=1, radius=0.15)], dim=2, bounds=1.0, dt=0.1,
                        spawn=lambda ctx: {"pos": lattice, "type": checker}, dtype=torch.float64, neighbor_method=method)
    tied[method] = sim.step().vel
tie_error = float((tied["fused"] - tied["compact"]).abs().max())
print(f"nearest with ties on a lattice: fused vs edges max |dv| {tie_error:.1e} ({time.time() - start:.0f} s)")
record("nearest ties", tie_error <= 1e-12)
if tie_error > 1e-12:
    failures.append(("ties", tie_error))

# a term outside the step that the kernel cannot express (galaxy's gravitational energy) runs on
# exact edge lists: the step allocated no padded lists
energies = {}
for method in ("fused", "compact"):
    sim = rt.make("galaxy", 150, seed=5, neighbor_method=method, dtype=torch.float64)
    sim.run(2)
    energies[method] = sim.energy()["potential"]
energy_error = float((energies["fused"] - energies["compact"]).abs().max())
print(f"galaxy energy with an unfused term: fused vs edges max |dE| {energy_error:.1e} ({time.time() - start:.0f} s)")
record("unfused energy", energy_error < 1e-12 and float(energies["compact"].abs().min()) > 0)
if not (energy_error < 1e-12 and float(energies["compact"].abs().min()) > 0):
    failures.append(("unfused energy", energy_error))

# radius_graph through the list kernel against the run-based pair lists
import importlib  # noqa: E402

rg_module = importlib.import_module("rdpe_torch.spatial.radius_graph")

points = torch.rand(400, 3, generator=torch.Generator().manual_seed(5))
batch = torch.randint(0, 3, (400,), generator=torch.Generator().manual_seed(6))


def in_order(edges):
    return edges[:, torch.sort(edges[0] * 1000 + edges[1]).indices]


cases = ({}, {"half": True}, {"box": [1.0, 1.0, 1.0]}, {"half": True, "box": [1.0, 1.0, 1.0]}, {"loop": True},
         {"sort": False}, {"row_limit": 8})
for kwargs in cases:
    lists_module.LIST_BLOCK = DEFAULT_LIST_BLOCK if not kwargs else 512
    kwargs = dict(kwargs)
    row_limit = kwargs.pop("row_limit", lists_module.SORT_ROWS_LIMIT)
    saved_limit, lists_module.SORT_ROWS_LIMIT = lists_module.SORT_ROWS_LIMIT, row_limit  # 8: the global-sort path
    try:
        through_kernel = rt.radius_graph(points, 0.15, batch, **kwargs)
    finally:
        lists_module.SORT_ROWS_LIMIT = saved_limit
    if kwargs.get("sort") is False:
        through_kernel = in_order(through_kernel)
    saved = rg_module._kernel_applies
    rg_module._kernel_applies = lambda *a: False
    try:
        reference = rt.radius_graph(points, 0.15, batch, **kwargs)
        if kwargs.get("sort") is False:
            reference = in_order(reference)
    finally:
        rg_module._kernel_applies = saved
    same = torch.equal(through_kernel, reference) and reference.shape[1] > 0
    print(f"radius_graph through the list kernel {kwargs} row limit {row_limit}: identical {same} ({reference.shape[1]} edges, {time.time() - start:.0f} s)")
    record(f"radius_graph {sorted(kwargs)} limit={row_limit}", same)
    if not same:
        failures.append(("radius_graph", kwargs))

# the CSR form and int32 indices, and the list's paths against each other: one pass into padded rows,
# a row overflowing the padded width (exact counts, then the second pass), two passes from the start
lists_module.LIST_BLOCK = 512


def same_graph(a, b) -> bool:
    return all(torch.equal(p, q) for p, q in zip(a, b)) if isinstance(a, tuple) else torch.equal(a, b)


def through(kwargs, width=None, one_pass_bytes=None):
    """radius_graph by the list kernel, and whether its rows came from the padded one-pass buffer."""
    saved = lists_module._row_width, lists_module.ONE_PASS_BYTES, lists_module._copy_rows
    padded = []
    if width is not None:
        lists_module._row_width = lambda *a: (width, 1e12)
    if one_pass_bytes is not None:
        lists_module.ONE_PASS_BYTES = one_pass_bytes

    def spy(src, src_start, *args):
        padded.append(src_start is None)
        return saved[2](src, src_start, *args)

    lists_module._copy_rows = spy
    try:
        return rt.radius_graph(points, 0.15, batch, **kwargs), any(padded)
    finally:
        lists_module._row_width, lists_module.ONE_PASS_BYTES, lists_module._copy_rows = saved


for kwargs in ({"format": "csr"}, {"format": "csr", "half": True, "index_dtype": torch.int32, "loop": True},
               {"index_dtype": torch.int32}):
    saved = rg_module._kernel_applies
    rg_module._kernel_applies = lambda *a: False
    try:
        reference = rt.radius_graph(points, 0.15, batch, **kwargs)
    finally:
        rg_module._kernel_applies = saved
    (one, one_padded), (overflowed, overflow_padded) = through(kwargs, width=64), through(kwargs, width=2)
    ok = (same_graph(one, reference) and same_graph(overflowed, reference) and len(reference[-1]) > 0
          and one_padded and not overflow_padded)
    print(f"radius_graph {kwargs} one pass / overflowed rows vs reference: identical {ok} ({time.time() - start:.0f} s)")
    record(f"radius_graph paths {sorted(kwargs)}", ok)
    if not ok:
        failures.append(("radius_graph paths", kwargs))
unsorted = {"sort": False, "format": "csr"}
(one, one_padded), (two, two_padded) = through(unsorted, width=64), through(unsorted, one_pass_bytes=0)
ok = same_graph(one, two) and one_padded and not two_padded
print(f"radius_graph unsorted: one pass identical to two passes {ok} ({time.time() - start:.0f} s)")
record("radius_graph unsorted one pass = two passes", ok)
if not ok:
    failures.append(("radius_graph unsorted paths",))

lists_module.LIST_BLOCK = DEFAULT_LIST_BLOCK
edges, _ = gradients("compact")
for shape in ("query", "cell"):
    fused, paths = gradients("fused", shape)
    for key in edges:
        rel = float(((fused[key] - edges[key]).abs() / edges[key].abs().clamp(min=1e-30)).max())
        ok = rel < 1e-8 and bool(edges[key].abs().min() > 0) and paths == {"adjoint"}
        print(f"gradient {key} ({shape} shape, backward {sorted(paths)}): fused {fused[key].tolist()} edges "
              f"{edges[key].tolist()} relative {rel:.1e} {'ok' if ok else 'FAIL'}")
        record(f"gradient {key}" + (" cell" if shape == "cell" else ""), ok)
        if not ok:
            failures.append(("gradient", shape, key, rel))
print(f"{time.time() - start:.0f} s")
if os.environ.get("INTERPRET_RESULTS"):
    import json  # noqa: E402

    with open(os.environ["INTERPRET_RESULTS"], "w") as f:
        json.dump(results, f)
if failures:
    print("FAILURES:", failures)
    sys.exit(1)
print("all checks passed")
