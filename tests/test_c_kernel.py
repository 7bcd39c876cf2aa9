"""The generated CPU pair kernel (``c-fused``, the CPU default) against the exact reference:
every catalog term forward against float64 edge lists, ties, dead and coincident particles,
gradients equal to the edge backend's, the fallbacks (unexpressible terms, a failed build, the
switches) and the disk cache. Deliberate breakages of the generated code must fail here
(``tests/mutants.py`` lists them; :func:`test_broken_kernels_are_caught` runs three inline)."""

from __future__ import annotations

import pytest
import torch
from rule_catalog import CASES, catalog_scene

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.expr import c_compile
from rdpe_torch.pairwise import c_kernel, c_program
from rdpe_torch.pairwise.check import compare_sums
from rdpe_torch.pairwise.codegen import Source

needs_cc = pytest.mark.skipif(c_compile.compiler() is None, reason="no C compiler on this machine")
pytestmark = needs_cc

LAYOUTS = [(2, True, "clustered"), (3, False, "uniform"), (3, True, "clustered"), (2, False, "uniform")]


def _assert_matches(sim, state=None, dtype=torch.float64, context="", every_term_seen=True):
    tol = 1e-11 if dtype == torch.float64 else 2e-5
    errors = compare_sums(sim, state)
    assert errors
    if every_term_seen:
        assert all(e.scale > 0 for e in errors), [(e.key, e.scale) for e in errors]
    for e in errors:
        assert e.error < tol and e.found_mismatches == 0, (context, e)


def _c_scene(name, dim, periodic, layout, dtype, **kw):
    sim = catalog_scene(name, dim, periodic, layout, dtype=dtype, **kw)
    assert sim.backend.name == "c-fused", sim.backend.reason
    fused, rest = sim.backend.split(sim.program.terms)
    assert fused and not rest, {k: sim.backend.reasons[k] for k in (b.key for b in rest)}  # the catalog all fuses
    return sim


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("dim,periodic,layout", LAYOUTS)
@pytest.mark.parametrize("name", CASES)
def test_every_catalog_term_matches_the_float64_edge_reference(name, dim, periodic, layout, dtype):
    sim = _c_scene(name, dim, periodic, layout, dtype)
    _assert_matches(sim, dtype=dtype, context=(name, dim, periodic, layout))
    sim.run(3)  # and after a few steps of its own dynamics
    _assert_matches(sim, dtype=dtype, context=(name, dim, periodic, layout, "after 3 steps"), every_term_seen=False)


@pytest.mark.fast
@pytest.mark.parametrize("name", ["boids", "types", "messages"])
def test_catalog_subset_matches_the_reference(name):
    _assert_matches(_c_scene(name, 2, True, "clustered", torch.float64))
    _assert_matches(_c_scene(name, 3, False, "uniform", torch.float32), dtype=torch.float32)


@pytest.mark.fast
@pytest.mark.parametrize("name", ["boids", "types", "molecular"])
def test_coincident_and_dead_particles(name):
    """A third of the particles sit exactly on another (d = 0 pairs), a fifth are dead (neither
    queried nor anyone's neighbor)."""
    sim = _c_scene(name, 2, True, "clustered", torch.float64, n=150)
    pos = sim.state.pos.clone()
    pos[:, 1::3] = pos[:, 0::3][:, : pos[:, 1::3].shape[1]]
    alive = torch.rand(pos.shape[:2], generator=torch.Generator().manual_seed(1)) > 0.2
    state = sim.state.replace(pos=pos, alive=alive)
    _assert_matches(sim, state)
    table = sim.program.hashing.build(state.pos, state.alive)
    sums = sim.backend.evaluate(sim.program.terms, table, state, sim.inputs, sim.program.neighbors).sums
    for key, value in sums.items():
        value = value.value if hasattr(value, "found") else value
        dead = value[~alive]
        assert torch.all(dead == 0), key  # dead rows stay zero


@pytest.mark.fast
def test_nearest_ties_go_to_the_smallest_index():
    xs = torch.arange(6, dtype=torch.float64) * 0.1 - 0.25
    grid = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    types = (torch.arange(36) % 2).reshape(1, -1)

    def step(method, dtype):
        sim = rt.Simulation(36, [R.Chase(self_type=0, target_type=1, radius=0.15, strength=1.0)], dim=2, bounds=1.0,
                            spawn=lambda ctx: {"pos": grid[None].to(dtype), "type": types}, dtype=dtype,
                            neighbor_method=method, dt=0.1)
        assert (sim.backend.name == "c-fused") == (method == "auto")
        sim.step()
        return sim.state.vel

    for dtype in (torch.float64, torch.float32):
        edges, kernel = step("compact", dtype), step("auto", dtype)
        assert torch.equal(kernel, edges), dtype
        assert bool((edges[0, types[0] == 0].norm(dim=-1) > 0).all())


@pytest.mark.fast
def test_particle_life_tables_and_per_world_parameters():
    sim = rt.make("particle_life", 400, num_worlds=3, dtype=torch.float64, seed=2)
    assert sim.backend.name == "c-fused"
    sim.run(2)
    _assert_matches(sim)


def _gradients(method: str, name: str, steps: int):
    """test_backends' gradient scene (a SimModule run from a lattice or the blobs) over ``steps`` steps."""
    from test_backends import _lattice

    dt = 2e-4 if name == "molecular" else 1.0 / 60.0
    sim = catalog_scene(name, 2, True, "clustered", dtype=torch.float64, neighbor_method=method, dt=dt)
    assert (sim.backend.name == "c-fused") == (method == "auto")
    if name == "molecular":
        sim.state = sim.state.replace(pos=_lattice(sim), vel=torch.zeros_like(sim.state.vel))
    learn = {"boids": ["Separate.strength", "Cohere.strength", "Collide.radius"],
             "molecular": ["0.epsilon", "0.sigma", "2.strength"],
             "types": ["Magnetism.strength", "1.core_strength", "Chase.strength"]}[name]
    module = rt.SimModule(sim, learn, per_world=True)
    start = sim.state.replace(pos=sim.state.pos.clone().requires_grad_(True))
    final = module(start, steps=steps)
    loss = (final.pos ** 2).mean() + (final.vel ** 2).mean()
    loss.backward()
    return loss.detach(), {k: p.grad.clone() for k, p in module.params.items()}, start.pos.grad.clone()


@pytest.mark.parametrize("name", ["boids", "molecular", "types"])
@pytest.mark.parametrize("steps", [1, 6])
def test_gradients_equal_the_edge_backend(name, steps):
    """One step: the backward is the edge backend's own (recomputed through its lists at the same
    inputs), so gradients agree to float64 rounding. Six steps: the two forwards differ at
    rounding level (another summation order), which the dynamics amplify a little."""
    rtol, atol = (1e-12, 1e-15) if steps == 1 else (1e-9, 1e-13)
    loss_e, grads_e, pos_e = _gradients("compact", name, steps)
    loss_c, grads_c, pos_c = _gradients("auto", name, steps)
    torch.testing.assert_close(loss_c, loss_e, rtol=1e-12, atol=0)
    for key in grads_e:
        assert 0 < grads_e[key].abs().max() < 1e6, key
        torch.testing.assert_close(grads_c[key], grads_e[key], rtol=rtol, atol=atol)
    torch.testing.assert_close(pos_c, pos_e, rtol=rtol, atol=atol)


@pytest.mark.fast
def test_a_term_the_generator_cannot_express_runs_on_edges_beside_the_kernel():
    def make(method):
        rules = [R.Separate(radius=0.08), R.Send("inbox", lambda p: p.dist ** 1.5, radius=0.1, component=0),
                 R.WrapWalls()]
        return rt.Simulation(150, rules, dim=2, bounds=0.35, channels={"inbox": 2}, dtype=torch.float64, seed=0,
                             neighbor_method=method)

    sim, ref = make("auto"), make("compact")
    assert sim.backend.name == "c-fused"
    fused, rest = sim.backend.split(sim.program.terms)
    assert len(fused) == 1 and len(rest) == 1
    text = sim.explain()
    assert "on exact edge lists beside the kernel, because powers other than small non-negative ints" in text
    sim.run(3)
    ref.run(3)
    assert float(ref.state.channels["inbox"].abs().max()) > 0
    torch.testing.assert_close(sim.state.channels["inbox"], ref.state.channels["inbox"], rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(sim.state.pos, ref.state.pos, rtol=1e-12, atol=1e-14)


def _sim(method="auto", **kw):
    return catalog_scene("boids", 2, True, "clustered", dtype=torch.float64, neighbor_method=method, **kw)


@pytest.mark.fast
def test_switches_select_the_edge_backend_and_say_why(monkeypatch):
    with c_program.disabled():
        sim = _sim()
    assert sim.backend.name == "torch-edges" and "disabled()" in sim.backend.reason
    monkeypatch.setenv("RDPE_TORCH_C_KERNEL", "0")
    sim = _sim()
    assert sim.backend.name == "torch-edges" and "RDPE_TORCH_C_KERNEL" in sim.backend.reason
    monkeypatch.delenv("RDPE_TORCH_C_KERNEL")
    capped = catalog_scene("boids", 2, True, "uniform", dtype=torch.float64)
    assert capped.backend.name == "c-fused" and "C kernel" in capped.explain()


@pytest.mark.fast
def test_a_failed_build_falls_back_to_edges_with_the_reason(monkeypatch, tmp_path):
    monkeypatch.setattr(c_program, "_libraries", {})
    monkeypatch.setenv("RDPE_TORCH_CACHE", str(tmp_path))
    (tmp_path / "false-cc").write_text("#!/bin/sh\necho broken >&2\nexit 1\n")
    (tmp_path / "false-cc").chmod(0o755)
    monkeypatch.setenv("CC", str(tmp_path / "false-cc"))
    sim = _sim()
    assert sim.backend.name == "c-fused"
    with c_program.disabled():
        ref = _sim()
    sim.run(3)
    ref.run(3)
    assert sim.backend.build_failure and "broken" in sim.backend.build_failure
    assert "on exact edge lists beside the kernel, because the C pair kernel failed to build" in sim.explain()
    assert torch.equal(sim.state.pos, ref.state.pos)  # every term on the edge lists: the old CPU path exactly


@pytest.mark.fast
def test_the_kernel_is_cached_on_disk(monkeypatch, tmp_path):
    monkeypatch.setattr(c_program, "_libraries", {})
    monkeypatch.setenv("RDPE_TORCH_CACHE", str(tmp_path))
    monkeypatch.setattr(c_program, "build_seconds", None)
    _sim().run(1)
    assert c_program.build_seconds is not None and list(tmp_path.glob("pair_sums_*.so"))
    monkeypatch.setattr(c_program, "_libraries", {})
    _sim().run(1)
    assert c_program.build_seconds is None  # loaded from the cache, not rebuilt


BREAKAGES = {
    "j != q dropped": ("& (j0 + t != q)", "& 1"),
    "minimum image sign flipped": ("d{axis} = {result};", "d{axis} = -{result};"),
    "an offset dropped": ("o < num_offsets", "o < num_offsets - 1"),
}


@pytest.mark.fast
@pytest.mark.parametrize("what", list(BREAKAGES))
def test_broken_kernels_are_caught(monkeypatch, what):
    """Each breakage of the generated source makes the forward check fail."""
    old, new = BREAKAGES[what]
    if "{axis}" in old:
        original = c_kernel._minimum_image_lines

        def broken_lines(axis, real):
            lines = original(axis, real)
            return [line.replace(f"p{axis} ? mi", f"p{axis} ? -mi") for line in lines]

        monkeypatch.setattr(c_kernel, "_minimum_image_lines", broken_lines)
        make_source = c_kernel.c_kernel_source
    else:
        def make_source(*args, **kw):
            source = c_kernel.c_kernel_source(*args, **kw)
            if old not in source.text:
                raise ValueError(f"the breakage {what!r} no longer applies to the generated source")
            text = source.text.replace(old, new).replace(source.key, source.key[:-4] + "beef")
            return Source(text, source.key[:-4] + "beef", source.plan)

    monkeypatch.setattr(c_program, "c_kernel_source", make_source)
    monkeypatch.setattr(c_program, "_libraries", {})
    sim = _sim()
    with pytest.raises(AssertionError):
        _assert_matches(sim)
    assert sim.backend.build_failure is None  # the broken kernel ran (not the edge fallback)


def _ops_cases():
    from rdpe_torch.expr import ops

    exact = {
        "add": lambda x, y, i: x + y, "sub": lambda x, y, i: x - y, "mul": lambda x, y, i: x * y,
        "div": lambda x, y, i: x / y, "neg": lambda x, y, i: -x, "abs": lambda x, y, i: ops.absolute(x),
        "typed constants": lambda x, y, i: x * 0.1 + 0.3, "power": lambda x, y, i: x ** 3,
        "where lt": lambda x, y, i: ops.where(x < y, x, y),
        "and/gt": lambda x, y, i: ops.where((x > 0) & (y > 0), 1.0, 2.0),
        "not/or/ge/eq": lambda x, y, i: ops.where(~(x >= y) | (x == y), x, 0.0),
        "ne/le": lambda x, y, i: ops.where((x != y) & (x <= 1.0), y, x),
        "max": lambda x, y, i: ops.maximum(x, y), "min": lambda x, y, i: ops.minimum(x, y),
        "max number": lambda x, y, i: ops.maximum(x, 0.5), "clamp": lambda x, y, i: ops.clamp(x, -1.0, 1.0),
        "floor": lambda x, y, i: ops.floor(x * 3.0),
        "int arithmetic": lambda x, y, i: ops.as_float(i * 2 + 1 > 4),
        "int where": lambda x, y, i: ops.where(i == 1, x, y),
        "int true division": lambda x, y, i: i / 2 + x, "int max/abs": lambda x, y, i: ops.where(
            ops.maximum(ops.absolute(i - 2), 1) == 2, x, y),
    }
    approx = {"sqrt": lambda x, y, i: ops.sqrt(ops.absolute(x)), "exp": lambda x, y, i: ops.exp(x),
              "log": lambda x, y, i: ops.log(ops.absolute(x) + 1e-3),
              "sin": lambda x, y, i: ops.sin(x), "cos": lambda x, y, i: ops.cos(x),
              "tanh": lambda x, y, i: ops.tanh(x), "atan": lambda x, y, i: ops.atan(x)}
    return exact, approx


@pytest.mark.fast
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_every_op_of_the_c_emitter_matches_torch(dtype, tmp_path, monkeypatch):
    """Each op emitted as C against the same function on torch tensors: bitwise for arithmetic,
    comparisons, where, max/min (with torch's NaN propagation), floor and the integer ops; within
    a few ulps for sqrt and the transcendental functions (libm against torch's vectorized ones)."""
    import ctypes

    from rdpe_torch.expr.c import PAIR, PRELUDE, CEmitter
    from rdpe_torch.expr.nodes import Tracer

    monkeypatch.setenv("RDPE_TORCH_CACHE", str(tmp_path))
    exact, approx = _ops_cases()
    cases = {**exact, **approx}
    real = "float" if dtype == torch.float32 else "double"
    tracer = Tracer()
    leaves = {"x": tracer.leaf("x"), "y": tracer.leaf("y"), "i": tracer.leaf("i", "i")}
    loads = {"x": "xs[t]", "y": "ys[t]", "i": "is[t]"}
    em = CEmitter(lambda name: (f"v{name}", PAIR, loads[name]), real=real)
    outs = [em.ref(fn(leaves["x"], leaves["y"], leaves["i"]), "f") for fn in cases.values()]
    body = " ".join(em.inner) + " " + " ".join(f"out[{k} * n + t] = {r};" for k, r in enumerate(outs))
    source = (f"#include <stdint.h>\n#include <stdlib.h>\n#include <math.h>\ntypedef {real} real;\n{PRELUDE}\n"
              f"void run(int64_t n, const real *xs, const real *ys, const int64_t *is, real *out) "
              f"{{ for (int64_t t = 0; t < n; ++t) {{ {body} }} }}\n")
    library, _ = c_compile.build_library(source, "ops_test")
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(400, generator=gen, dtype=torch.float64) * 2
    y = torch.randn(400, generator=gen, dtype=torch.float64) * 2
    special = torch.tensor([float("nan"), 0.0, -0.0, float("inf"), -float("inf"), 1.0, 0.5, -1.5, float("nan"), 2.0])
    x[:10], y[:10] = special, special.flip(0)
    y[10:20] = x[10:20]  # ties
    x, y = x.to(dtype), y.to(dtype)
    i = torch.randint(0, 4, (400,), generator=gen)
    out = torch.zeros(len(cases), 400, dtype=dtype)
    library.run(ctypes.c_int64(400), ctypes.c_void_p(x.data_ptr()), ctypes.c_void_p(y.data_ptr()),
                ctypes.c_void_p(i.data_ptr()), ctypes.c_void_p(out.data_ptr()))
    for k, (name, fn) in enumerate(cases.items()):
        expected = torch.as_tensor(fn(x, y, i)).to(dtype).expand(400)
        if name in exact:
            assert torch.equal(out[k].isnan(), expected.isnan()), name
            ok = out[k].isnan() | (out[k] == expected)
            assert bool(ok.all()), (name, x[~ok][:4], y[~ok][:4], out[k][~ok][:4], expected[~ok][:4])
        else:
            torch.testing.assert_close(out[k], expected, rtol=4 * torch.finfo(dtype).eps, atol=0, equal_nan=True,
                                       msg=name)


@pytest.mark.fast
@pytest.mark.parametrize("per_world", [False, True])
def test_a_radius_table_alone_bounds_the_reach(per_world):
    """The only term's radius is a table: the candidates skipped first are those beyond the
    table's largest radius (per world where the table is)."""
    from rdpe_torch.pairwise.backends import EdgeBackend
    from rdpe_torch.pairwise.terms import BoundTerm, PairTerm, Table

    radii = torch.tensor([[0.1, 0.12, 0.08], [0.12, 0.06, 0.09], [0.08, 0.09, 0.11]], dtype=torch.float64)
    if per_world:
        radii = torch.stack([radii * 0.5, radii])  # world 0's reach is half world 1's
    sim = rt.Simulation(150, [R.Magnetism(radius=0.12), R.WrapWalls()], num_worlds=2, dim=2, bounds=0.35, num_types=3,
                        dtype=torch.float64, seed=3)
    assert sim.backend.name == "c-fused"
    table_radius = Table(radii)
    terms = [BoundTerm(((0,), "count"), PairTerm("count", 1.0, radius=table_radius)),
             BoundTerm(((0,), "near"), PairTerm("near", lambda p: p.disp * p.dist, radius=table_radius))]
    state, plan = sim.state, sim.program.neighbors
    table = sim.program.hashing.build(state.pos, state.alive)
    got = sim.backend.evaluate(terms, table, state, None, plan).sums
    ref = EdgeBackend().evaluate(terms, table, state, None, plan).sums
    assert not sim.backend.split(terms)[1]
    for key in ref:
        assert float(ref[key].abs().max()) > 0, key
        torch.testing.assert_close(got[key], ref[key], rtol=1e-12, atol=1e-14)


@pytest.mark.fast
def test_torch_only_terms_run_on_edges_and_the_backend_pickles():
    import pickle

    def make(method):
        rules = [R.Separate(radius=0.08),
                 R.Send("inbox", lambda p: p.dist * 2.0, radius=0.1, component=0,
                        where=lambda p: torch.ones_like(p.dist, dtype=torch.bool)),  # torch, not expr.ops
                 R.WrapWalls()]
        return rt.Simulation(150, rules, dim=2, bounds=0.35, channels={"inbox": 2}, dtype=torch.float64, seed=0,
                             neighbor_method=method)

    sim, ref = make("auto"), make("compact")
    fused, rest = sim.backend.split(sim.program.terms)
    assert len(fused) == 1 and len(rest) == 1 and "tracing it raised" in sim.backend.reasons[rest[0].key]
    sim.run(3)
    ref.run(3)
    torch.testing.assert_close(sim.state.channels["inbox"], ref.state.channels["inbox"], rtol=1e-12, atol=1e-14)
    preset = rt.make("boids", 300, seed=1)
    preset.run(1)
    copy = pickle.loads(pickle.dumps(preset))  # the loaded kernels stay behind, loaded again on first use
    preset.run(2)
    copy.run(2)
    assert copy.backend.name == "c-fused" and torch.equal(copy.state.pos, preset.state.pos)


@pytest.mark.fast
def test_threads_give_the_same_sums():
    """Each particle's sums run in one thread in candidate order: any thread count, the same bits."""
    sim = catalog_scene("types", 3, True, "clustered", dtype=torch.float32, n=300)
    state, program = sim.state, sim.program
    table = program.hashing.build(state.pos, state.alive)
    before = torch.get_num_threads()
    out = []
    try:
        for threads in (1, 2, 3):
            torch.set_num_threads(threads)
            out.append(sim.backend.evaluate(program.terms, table, state, sim.inputs, program.neighbors).sums)
    finally:
        torch.set_num_threads(before)
    for other in out[1:]:
        for key, value in out[0].items():
            a = value.value if hasattr(value, "found") else value
            b = other[key].value if hasattr(other[key], "found") else other[key]
            assert torch.equal(a, b), key


@pytest.mark.fast
@pytest.mark.parametrize("dim", [2, 3])
def test_positions_outside_the_period_and_the_walls(dim):
    """Periodic positions shifted by whole periods (not wrapped), and open-axis positions beyond
    the grid (clamped into its edge cells): the cells skipped as out of reach stay the right ones."""
    sim = _c_scene("boids", dim, True, "uniform", torch.float64)
    side = 2 * (0.35 if dim == 2 else 0.22)
    shift = torch.randint(-2, 3, sim.state.pos.shape, generator=torch.Generator().manual_seed(4)).to(torch.float64)
    _assert_matches(sim, sim.state.replace(pos=sim.state.pos + shift * side))
    walls = _c_scene("boids", dim, False, "uniform", torch.float64)
    pos = walls.state.pos.clone()
    pos[:, :10, 0] += side * 0.6  # out through the upper wall on x, into the last cells
    _assert_matches(walls, walls.state.replace(pos=pos))
