"""The GPU suite's correctness checks as tests (``pytest -m cuda`` on the GPU machine; skipped elsewhere).

Their CPU twins run in the default suite: the backends against the float64 reference
(``test_backends.py``, ``test_rule_contract.py``), the generated kernel under Triton's
interpreter (``test_backends.py``), the graph-capture passes on the CPU (``test_env_autoreset.py``).
"""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch.pairwise.check import compare_sums
from rule_catalog import CASES, catalog_scene
from training_scenes import SCENES, training_gradients

pytestmark = pytest.mark.cuda
DEVICE = "cuda"


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("dim,periodic,layout", [(2, True, "clustered"), (3, False, "uniform"), (3, True, "clustered")])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_fused_kernel_matches_the_float64_reference(name, dim, periodic, layout, dtype):
    sim = catalog_scene(name, dim, periodic, layout, n=3000, num_worlds=3, dtype=dtype, device=DEVICE,
                        neighbor_method="fused", seed=dim + 2 * periodic)
    assert sim.backend.name == "fused" and not sim.backend.split(sim.program.terms)[1]
    for e in compare_sums(sim):
        if dtype == torch.float64:
            assert e.error < 1e-10 and e.found_mismatches == 0, e
        else:  # float32 may flip a pair within rounding of a radius: a few particles of 9,000
            few = max(2, e.particles // 1000)
            assert e.error < 2e-5 or (e.outliers <= few and e.found_mismatches <= few), e
        assert e.scale > 0, e


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("dim,periodic,layout,dtype", [(2, True, "clustered", torch.float32),
                                                       (3, False, "uniform", torch.float64)], ids=["2D-f32", "3D-f64"])
def test_the_cell_shape_matches_the_float64_reference(name, dim, periodic, layout, dtype):
    """The kernel's cell shape (one cell's queries per program), forward and adjoint, on the card."""
    from adjoint_check import adjoint_errors

    sim = catalog_scene(name, dim, periodic, layout, n=3000, num_worlds=3, dtype=dtype, device=DEVICE,
                        neighbor_method="fused", seed=dim + 2 * periodic)
    sim.backend.shape = "cell"
    for e in compare_sums(sim):
        few = max(2, e.particles // 1000)
        assert (e.error < 1e-10 and e.found_mismatches == 0) if dtype == torch.float64 else (
            e.error < 2e-5 or (e.outliers <= few and e.found_mismatches <= few)), e
        assert e.scale > 0, e
    program = next(entry[1] for entry in sim.backend._programs.values() if entry[1] is not None)
    assert program.shape == "cell"
    if dtype == torch.float64:
        errors = adjoint_errors(sim, seed=3, only_sums=name == "types")
        for key, (error, scale) in errors.items():
            assert error < 1e-10, (key, error, scale)


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_module_gradients_on_cuda_equal_the_cpus(scene, dtype, monkeypatch):
    """The fused backward on CUDA runs the generated adjoint kernel (checked) and equals the CPU's edge lists."""
    from rdpe_torch.pairwise import fused as fused_module

    ran = []
    adjoint_gradients = fused_module.adjoint_gradients

    def counted(*args, **kwargs):
        out = adjoint_gradients(*args, **kwargs)
        ran.append(out is not None or args[0].last_backward)
        return out

    monkeypatch.setattr(fused_module, "adjoint_gradients", counted)
    cpu, gpu = training_gradients(scene, "cpu", dtype)[1], training_gradients(scene, DEVICE, dtype)[1]
    assert ran and all(r is True for r in ran), ran
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    for key in cpu:
        rel = ((gpu[key] - cpu[key]).abs() / cpu[key].abs().clamp(min=1e-30)).max()
        assert float(rel) < tol, (key, float(rel))


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["f32", "f64"])
def test_adjoint_kernel_on_cuda_equals_the_edge_reference(name, dtype):
    """Positions, velocities, channels, per-world parameters and tables: the adjoint kernel's input
    gradients against autograd of the edge lists on the card (3 worlds, inactive particles). Float64:
    within 1e-10 of the edge lists. Float32: both float32 gradients against the float64 edge lists at
    the same values; the adjoint's error at most twice the float32 edge lists' own (or 1e-4), since a
    per-world parameter's gradient sums millions of pairs and either side's rounding shows."""
    from adjoint_check import adjoint_errors, rounding_errors

    def scene(kind: torch.dtype) -> rt.Simulation:
        return catalog_scene(name, 3, True, "clustered", n=3000, num_worlds=3, dtype=kind, device=DEVICE,
                             neighbor_method="fused", seed=7)

    if dtype == torch.float64:
        errors = adjoint_errors(scene(dtype), seed=3, only_sums=name == "types")
        for key, (error, scale) in errors.items():
            assert error < 1e-10, (key, error, scale)
        assert errors["pos"][1] > 0
        return
    rounding = rounding_errors(scene(dtype), scene(torch.float64), seed=3, only_sums=name == "types")
    for key, e in rounding.items():
        assert e.ok(), (key, e)
    assert rounding["pos"].scale > 0


def test_repeated_cuda_runs_are_bitwise_equal():
    torch.use_deterministic_algorithms(True)
    try:
        runs = []
        for _ in range(2):
            sim = rt.make("boids", 20000, device=DEVICE, seed=3)
            sim.run(30)
            runs.append(sim.state.pos.clone())
        assert torch.equal(runs[0], runs[1])
    finally:
        torch.use_deterministic_algorithms(False)


@pytest.mark.parametrize("name", ["boids", "particle_life", "molecular_soup", "galaxy", "infection", "slime_mold"])
def test_a_captured_step_replays_the_eager_steps(name):
    from rdpe_torch.graphs import GraphedStep

    sim = rt.make(name, 5000, device=DEVICE, seed=5)
    sim.run(3)
    start = sim.state.clone()
    eager = rt.make(name, 5000, device=DEVICE, seed=5)
    eager.run(3)
    graphed = GraphedStep(eager.program, start, eager.inputs)
    graphed.replay(10)
    sim.cuda_graphs = False
    sim.run(10)
    torch.testing.assert_close(graphed.state.pos, sim.state.pos, rtol=0, atol=0)


def test_to_moves_a_simulation_to_cuda_and_back():
    sim = rt.make("boids", 500, seed=1)
    sim.run(3)
    ref = rt.make("boids", 500, seed=1)
    ref.run(8)
    sim.to(DEVICE)
    sim.run(5, check_every=1)
    sim.energy()
    sim.to("cpu")
    assert sim.state.pos.device.type == "cpu"
    torch.testing.assert_close(sim.state.pos, ref.state.pos, rtol=1e-4, atol=1e-4)


VMAS_LIKE = ["VmasNavigation", "VmasDispersion", "VmasFlocking", "VmasTransport", "VmasWheel", "VmasBalance",
             "VmasPassage", "VmasGiveWay", "VmasSampling", "VmasDiscovery", "VmasTag"]


@pytest.mark.parametrize("task", ["FlockSteer", "Herding", "EpidemicContainment", "Flocking", *VMAS_LIKE])
def test_the_captured_env_step_equals_the_eager_one_bitwise(task):
    """The graph against its passes run eagerly (the twin), bitwise, and against the plain step:
    bitwise too, except where the pass is compiled (the VMAS-like tasks; then within float32
    rounding). (The VMAS-like tasks' CPU twin, tests/test_capture_audit.py, finds nothing
    uncapturable.)"""
    rdpe_envs = pytest.importorskip("rdpe_envs")
    from rdpe_envs.core import EnvCore
    from rdpe_envs.vmas_like import VMAS_TASKS

    from rdpe_envs.graphed import GraphedEnvStep

    cls = {**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS, **VMAS_TASKS}[task]
    spec = cls(max_episode_steps=7)
    compile_step = task in VMAS_LIKE  # their pass compiled as one function (EnvCore(compile_step=True))
    plain, twin, captured = [EnvCore(spec, 64, device=DEVICE, seed=3, cuda_graph=g, sync_every=8,
                                     compile_step=compile_step) for g in (False, False, True)]
    twin.graphed = GraphedEnvStep(twin, capture=False)  # the captured passes, run eagerly
    compiled_pass = twin.graphed.compiles
    gen = torch.Generator(device=DEVICE).manual_seed(0)
    dones = [torch.zeros(64, dtype=torch.bool, device=DEVICE)] * 3
    for t in range(40):
        action = torch.rand(64, *spec.action_shape, generator=gen, device=DEVICE) * 2 - 1
        # every fifth step without restarts: the second graph (no reset path), captured at its first use
        outs = [core.step(action, restart=None if t % 5 == 4 else d)
                for core, d in zip((plain, twin, captured), dones)]
        for x, y, z in zip(*outs):
            assert torch.equal(z, y), t  # the graph replays its passes bitwise
            if compiled_pass:  # Inductor fuses the pass's arithmetic: rounding may differ from the plain step's
                torch.testing.assert_close(z, x, rtol=1e-4, atol=1e-4)
            else:
                assert torch.equal(z, x), t
        dones = [o[2] | o[3] for o in outs]
    assert captured.graphed is not None and captured.graphed.graph is not None, "the env step was not captured"
    assert captured.graphed.plain, "the env step without restarts was not captured"
    assert captured.graphed.compiles is compiled_pass and ("pass" in captured.graphed._compiled) is compiled_pass


@pytest.mark.parametrize("task", VMAS_LIKE)
def test_the_compiled_spawn_places_as_the_eager_one(task):
    """The captured-env tests compare compiled steps with compiled steps; this holds the compiled
    spawn to the eager one (torch 2.11's Inductor once computed the spawn's first fitting candidate,
    an argmax over a flag, wrongly: other places in most worlds)."""
    pytest.importorskip("rdpe_envs")
    from rdpe_envs.core import EnvCore
    from rdpe_envs.vmas_like import VMAS_TASKS

    spec = VMAS_TASKS[task]()
    core = EnvCore(spec, 256, device=DEVICE, seed=5)
    sim, physics = core.sim, spec.physics(core.sim)
    args = (sim.state.seed, sim.num_worlds, sim.device, sim.scene.dtype)
    eager_ts, eager = spec._spawned(*args)
    compiled_ts, compiled = physics.compiled("spawn", spec._spawned)(*args)
    for name in ("pos", "vel", "rot", "ang_vel"):
        torch.testing.assert_close(getattr(compiled, name), getattr(eager, name), rtol=1e-6, atol=1e-6)
    assert eager_ts.keys() == compiled_ts.keys()


def test_the_captured_env_step_drops_non_finite_actions_as_the_eager_one():
    """Finiteness is checked in the graph: NaN and inf entries become 0 as in the eager deferred
    step (bitwise), reported once at the synchronization; the second graph's capture (its warm-up
    passes read the same action) does not report it again."""
    rdpe_envs = pytest.importorskip("rdpe_envs")
    from rdpe_envs.core import EnvCore

    spec = rdpe_envs.TASKS["Herding"](max_episode_steps=50)
    cores = [EnvCore(spec, 16, device=DEVICE, seed=1, cuda_graph=g, sync_every=4) for g in (False, True)]
    bad = torch.zeros(16, 2, device=DEVICE)
    bad[3, 0], bad[7, 1] = float("nan"), float("-inf")
    restart = torch.zeros(16, dtype=torch.bool, device=DEVICE)
    for t, (action, r) in enumerate([(bad, restart), (bad, None), (torch.zeros_like(bad), None)]):
        outs = [core.step(action, restart=r) for core in cores]
        for x, y in zip(*outs):
            assert torch.equal(x, y), t
    for core in cores:
        with pytest.raises(ValueError, match="action: expected finite values.*within the last 4"):
            core.step(torch.zeros_like(bad))
    for _ in range(9):
        outs = [core.step(torch.full_like(bad, 0.3)) for core in cores]
        assert all(torch.equal(x, y) for x, y in zip(*outs))
    assert cores[1].graphed is not None and cores[1].graphed.plain


@pytest.mark.parametrize("kwargs", [{}, {"half": True}, {"box": [1.0, 1.0, 1.0]}, {"loop": True, "sort": False},
                                    {"format": "csr", "index_dtype": torch.int32}], ids=str)
def test_radius_graph_through_the_list_kernel_equals_the_cpus(kwargs):
    """radius_graph on the card (the one-pass list kernel) against the CPU's, as edge sets: float32
    distances may round differently only for pairs within rounding of the cutoff."""
    gen = torch.Generator().manual_seed(0)
    x, batch = torch.rand(20_000, 3, generator=gen), torch.randint(0, 4, (20_000,), generator=gen)

    from rdpe_torch.spatial import triton_neighbors as lists

    def edges(device):
        out = rt.radius_graph(x.to(device), 0.05, batch.to(device), **kwargs)
        return out.to_edge_index() if isinstance(out, rt.CSRGraph) else out

    calls = []
    kernel = lists.pairs_triton
    lists.pairs_triton = lambda *a, **k: calls.append(1) or kernel(*a, **k)
    try:
        cpu, gpu = edges("cpu"), edges(DEVICE).cpu()
    finally:
        lists.pairs_triton = kernel
    assert calls == [1], "the CUDA call did not run the list kernel"
    assert gpu.dtype == kwargs.get("index_dtype", torch.int64) and cpu.shape[1] > 20_000
    if not kwargs.get("sort", True):  # both in cell order, but each device's own: compare sorted
        cpu, gpu = (e[:, torch.sort(e[1].long() * 20_000 + e[0].long()).indices] for e in (cpu, gpu))
    near = set()
    a, b = set(map(tuple, cpu.t().tolist())), set(map(tuple, gpu.t().tolist()))
    for j, i in a ^ b:
        d = (x[i] - x[j]).norm() if "box" not in kwargs else ((x[i] - x[j] + 0.5) % 1.0 - 0.5).norm()
        assert abs(float(d) - 0.05) < 1e-6, (i, j, float(d))
        near.add((j, i))
    if not near:
        assert torch.equal(cpu, gpu.to(cpu.dtype))


@pytest.mark.parametrize("sort", [True, False])
def test_radius_graph_list_paths_agree_bitwise_on_cuda(sort, monkeypatch):
    """One pass into padded rows, an overflowed row (the exact second pass) and two passes from the
    start give the same lists on the card; each call's path is checked (spied on the row copy)."""
    from rdpe_torch.spatial import triton_neighbors as lists

    gen = torch.Generator().manual_seed(1)
    x = (torch.rand(50_000, 3, generator=gen) ** 2).to(DEVICE)  # denser toward a corner: uneven rows
    copy_rows, padded = lists._copy_rows, []

    def spy(src, src_start, *args):
        padded.append(src_start is None)
        return copy_rows(src, src_start, *args)

    monkeypatch.setattr(lists, "_copy_rows", spy)

    def graph(**patches):
        for name, value in patches.items():
            monkeypatch.setattr(lists, name, value)
        padded.clear()
        out = rt.radius_graph(x, 0.04, sort=sort, format="csr")
        return out, any(padded)

    longest = int(graph()[0].degree().max())  # the first call sizes the rows of the next
    one, one_padded = graph(ONE_PASS_SLACK=(10**6, 2**40))
    overflowed, overflow_padded = graph(_row_width=lambda *a: (8, 1e12))
    two, two_padded = graph(ONE_PASS_BYTES=0)
    assert longest > 8 and one.col.shape[0] > 50_000
    assert one_padded and not overflow_padded and not two_padded
    for other in (overflowed, two):
        assert torch.equal(one.rowptr, other.rowptr) and torch.equal(one.col, other.col)


@pytest.mark.parametrize("name", ["boids", "particle_life", "molecular_soup"])
def test_a_tuned_block_runs_as_that_block_fixed(name):
    """``block="tune"`` times the kernel once on the card and keeps a block of ``BLOCK_CHOICES``; the
    steps then equal those of that block fixed, bitwise, and the gradients (the adjoint's block is
    tuned too) agree with the default block's to float32 rounding."""
    from rdpe_torch.pairwise.tuning import BLOCK_CHOICES

    learn = {"boids": ["Separate.strength", "Cohere.strength"],
             "particle_life": ["InteractionMatrix.core_strength", "Drag.k"],
             "molecular_soup": ["LennardJones.epsilon", "LennardJones.sigma"]}[name]

    def run(block):
        sim = rt.make(name, 20_000, device=DEVICE, seed=3)
        assert sim.backend.name == "fused"
        sim.backend.block = block
        sim.backend._programs.clear()  # built again at this block
        sim.run(5)
        pos = sim.state.pos.clone()
        module = rt.SimModule(sim, learn, per_world=True)
        (module(steps=3).pos ** 2).mean().backward()
        programs = [entry[1] for entry in sim.backend._programs.values() if entry[1] is not None]
        return pos, [module.params[k].grad.clone() for k in sorted(module.params)], programs

    pos, grads, programs = run("tune")
    chosen = [p.blocks[k][0] for p in programs for k in p.blocks if k[0] == "forward"]
    assert chosen and chosen[0] in BLOCK_CHOICES, "no block was tuned"
    fixed_pos, _, _ = run(chosen[0])
    assert torch.equal(pos, fixed_pos)
    _, default_grads, default_programs = run(None)
    assert any(p.last_backward == "adjoint" for p in default_programs)
    for g, d in zip(grads, default_grads):
        assert torch.allclose(g, d, rtol=1e-4, atol=1e-6 * float(d.abs().max())), (g, d)


def test_a_failed_capture_leaves_random_draws_working():
    """A capture that fails (here: a host synchronization inside it) raises, and the device's
    default generator still draws afterwards (VMAS's next environment did not, before)."""
    from rdpe_torch.graphs import capture

    def body():
        torch.rand(4, device=DEVICE)
        torch.zeros(3, device=DEVICE).nonzero()  # synchronizes: not allowed while capturing

    with pytest.raises(Exception):
        capture(body)
    assert torch.rand(4, device=DEVICE).shape == (4,)
