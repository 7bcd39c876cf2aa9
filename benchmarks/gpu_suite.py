"""The whole GPU part of the benchmark suite in one run: correctness first, then timings.

Run on a CUDA machine (the ``device`` tool): ``python benchmarks/gpu_suite.py --out $OUT``
(``--only fused gradients ...`` picks sections; ``--device cpu`` is a small dry run of the script).
Every section is guarded, so one failure does not lose the others; results go to
``gpu_suite.log`` and ``gpu_suite.json`` under ``--out`` as they come.

Correctness:

* ``kernels``: the Triton neighbor-list kernel against the padded torch lists (identical) and
  brute force (same pair sets), random, clustered and periodic; fcc lattices (42 neighbors each).
* ``fused``: every pair term of the rule catalog (``tests/rule_catalog.py``: every fusable rule
  of the library) on the fused kernel against the float64 edge reference on the CPU, 2D/3D,
  open/periodic, uniform/clustered, float32 and float64.
* ``gradients``: ``SimModule`` gradients on CUDA (fused kernel) against the CPU's, 20 steps of
  hard-cutoff boids (the README's training scene), Lennard-Jones and particle life.
* ``determinism``: repeated CUDA runs bitwise equal (boids on the fused kernel, field deposits).
* ``graphs``: every preset's step captured in a CUDA graph, replayed against eager steps.

Timings: ``full_step`` (presets, eager and graphed), ``neighbor_query`` (``radius_graph`` and the
list kernel, vesin's CUDA list in the same run when it imports), ``env_throughput``, ``profile``.
``SUITE_SWEEP=0`` leaves out ``full_step``'s kernel-shape sweep (the step times stay).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
import traceback
from functools import partial

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

def _import_envs_from_the_tree() -> None:
    """``rdpe_envs`` lives in ``envs/`` (a package-dir mapping of the install); on a machine that runs
    the working tree uninstalled, load it from there."""
    import importlib.util  # noqa: PLC0415

    if importlib.util.find_spec("rdpe_envs") is None and os.path.exists(os.path.join(ROOT, "envs", "__init__.py")):
        spec = importlib.util.spec_from_file_location("rdpe_envs", os.path.join(ROOT, "envs", "__init__.py"),
                                                      submodule_search_locations=[os.path.join(ROOT, "envs")])
        module = importlib.util.module_from_spec(spec)
        sys.modules["rdpe_envs"] = module
        try:
            spec.loader.exec_module(module)
        except ImportError:  # (gymnasium missing: the env section reports it)
            del sys.modules["rdpe_envs"]


_import_envs_from_the_tree()
import rdpe_torch as rt  # noqa: E402
from rdpe_torch.pairwise import fused as fused_module  # noqa: E402
from rdpe_torch.spatial import Grid, NeighborCapacity, SpatialHash, estimate_capacity, find_neighbors  # noqa: E402


@dataclasses.dataclass
class Config:
    device: str = "cuda"
    scale: float = 1.0  # workload sizes are multiplied by this (small on a CPU dry run)
    out: str = "benchmarks/results"
    quick: bool = False
    results: dict = dataclasses.field(default_factory=lambda: {"sections": {}})

    def sized(self, n: int) -> int:
        return max(8, int(n * self.scale))

    @property
    def gpu(self) -> bool:
        return self.device != "cpu"

    def sync(self) -> None:
        if self.gpu:
            torch.cuda.synchronize()

    def log(self, line: str) -> None:
        """Print, and append to the log at once, so that a run cut short keeps what it measured."""
        print(line, flush=True)
        with open(os.path.join(self.out, "gpu_suite.log"), "a") as f:
            f.write(line + "\n")

    def save(self) -> None:
        with open(os.path.join(self.out, "gpu_suite.json"), "w") as f:
            json.dump(self.results, f, indent=2, default=str)

    def time_ms(self, fn, repeats: int = 10, warmup: int = 2):
        """Median milliseconds of ``fn()`` (CUDA events; wall clock on the CPU) after warm-up."""
        out = None
        for _ in range(warmup):
            out = fn()
        self.sync()
        times = []
        for _ in range(repeats):
            if self.gpu:
                start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
                start.record()
                out = fn()
                end.record()
                torch.cuda.synchronize()
                times.append(start.elapsed_time(end))
            else:
                t0 = time.perf_counter()
                out = fn()
                times.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(times), out


SECTIONS = {}


def section(fn):
    SECTIONS[fn.__name__] = fn
    return fn


def run_section(cfg: Config, name: str) -> None:
    t0 = time.time()
    cfg.log(f"\n## {name}")
    try:
        cfg.results["sections"][name] = SECTIONS[name](cfg)
    except Exception as err:  # keep going: the other sections still report
        cfg.log(f"FAILED: {type(err).__name__}: {err}")
        cfg.results["sections"][name] = {"error": traceback.format_exc()}
        cfg.log(traceback.format_exc()[-3000:])
    cfg.log(f"({time.time() - t0:.0f} s)")
    cfg.save()


# ----------------------------------------------------------------------------- correctness
@section
def kernels(cfg: Config) -> dict:
    """The Triton neighbor-list kernel against padded lists and brute force; fcc exactness."""
    out = {"cases": 0, "mismatches": 0}
    gen = torch.Generator(device=cfg.device).manual_seed(1)
    method = "triton" if cfg.gpu else "padded"
    for dim in (2, 3):
        for periodic in (False, True):
            for kind in ("uniform", "clustered"):
                b, n = 3, cfg.sized(4000)
                if kind == "uniform":
                    pos = torch.rand(b, n, dim, generator=gen, device=cfg.device) * 2.0
                else:
                    centers = torch.rand(b, 20, dim, generator=gen, device=cfg.device) * 2.0
                    pick = torch.randint(0, 20, (b, n), generator=gen, device=cfg.device)
                    pos = (torch.gather(centers, 1, pick[..., None].expand(-1, -1, dim))
                           + 0.03 * torch.randn(b, n, dim, generator=gen, device=cfg.device)).clamp(0, 1.999)
                alive = torch.rand(b, n, generator=gen, device=cfg.device) > 0.05
                grid = Grid.covering(0.1, 0.0, 2.0, periodic=periodic, dim=dim)
                table = SpatialHash(grid, b, table="dense").build(pos, alive)
                cap = estimate_capacity(table, pos, 0.1)
                ref = find_neighbors(table, pos, 0.1, cap, method="padded")
                got = find_neighbors(table, pos, 0.1, cap, method=method)
                same = torch.equal(ref.index, got.index) and torch.equal(ref.mask, got.mask)
                brute = rt.brute_force_pairs(pos[0][alive[0]], 0.1, box=[2.0] * dim if periodic else None,
                                             dtype=torch.float32)
                mine = int(got.mask.reshape(b, n, -1)[0].sum())
                out["cases"] += 1
                out["mismatches"] += int(not same) + int(mine != brute.shape[1])
                cfg.log(f"lists {method} vs padded {dim}D periodic={periodic} {kind}: identical={same}; "
                        f"pairs {mine} vs brute force {brute.shape[1]}")
    for cells in ((16, 16, 32), (32, 32, 32)):
        pos, box = fcc(cfg, cells)
        grid = Grid.covering(5.0, 0.0, box, periodic=True)
        table = SpatialHash(grid, 1, table="dense").build(pos)
        nbrs = find_neighbors(table, pos, 5.0, NeighborCapacity(48, 64), method=method)
        exact = bool((nbrs.count == 42).all())
        out[f"fcc_{pos.shape[0]}_exact"] = exact
        cfg.log(f"fcc {pos.shape[0]} atoms ({method}): every atom has 42 neighbors: {exact}")
    return out


@section
def fused(cfg: Config) -> dict:
    """Every catalog term on the fused kernel against the float64 edge reference on the CPU."""
    from rdpe_torch.pairwise.check import compare_sums  # noqa: PLC0415
    from rule_catalog import CASES, catalog_scene  # noqa: PLC0415

    method = "fused" if cfg.gpu else "padded"
    worst = {"float32": 0.0, "float64": 0.0}
    failures = []
    geometries = [(2, False, "uniform"), (2, True, "clustered"), (3, False, "clustered"), (3, True, "uniform")]
    for name in CASES:
        for dim, periodic, layout in geometries:
            for dtype in ((torch.float32, torch.float64) if (dim, periodic) == (3, True) else (torch.float32,)):
                sim = catalog_scene(name, dim, periodic, layout, n=cfg.sized(3000), num_worlds=3, dtype=dtype,
                                    device=cfg.device, neighbor_method=method, seed=dim + 2 * periodic)
                unfused = sim.backend.split(sim.program.terms)[1] if method == "fused" else []
                errors = compare_sums(sim)
                key = str(dtype)[6:]
                for e in errors:
                    worst[key] = max(worst[key], e.error)
                    tol = 2e-5 if dtype == torch.float32 else 1e-10
                    # float32 may flip a pair within rounding of a radius or guard: a few particles
                    flips_ok = e.outliers <= max(2, e.particles // 1000) and e.found_mismatches <= max(2, e.particles // 1000)
                    if (e.error > tol and not (dtype == torch.float32 and flips_ok)) or e.scale == 0:
                        failures.append(f"{name} {dim}D p={periodic} {layout} {key} {e.key}: {e}")
                cfg.log(f"{name} {dim}D periodic={periodic} {layout} {key}: {len(errors)} terms, worst relative "
                        f"error {max(e.error for e in errors):.2e}, particles beyond 1e-4: "
                        f"{max(e.outliers for e in errors)} of {errors[0].particles}, unfused {len(unfused)}")
    for line in failures:
        cfg.log("FAIL " + line)
    return {"worst_relative_error": worst, "failures": failures}


@section
def gradients(cfg: Config) -> dict:
    """SimModule gradients on the device against the CPU's (relative error on the learned parameters)."""
    out = {}
    from training_scenes import SCENES, training_gradients  # noqa: PLC0415

    for scene in SCENES:
        for dtype in (torch.float32, torch.float64):
            loss_c, cpu, _ = training_gradients(scene, "cpu", dtype)
            loss_g, gpu, backend = training_gradients(scene, cfg.device, dtype)
            rel = max(float(((gpu[k] - cpu[k]).abs() / cpu[k].abs().clamp(min=1e-30)).max()) for k in cpu)
            key = f"{scene}_{str(dtype)[6:]}"
            out[key] = {"relative_gradient_error": rel, "loss_cpu": loss_c, "loss_device": loss_g, "backend": backend,
                        "grads_cpu": {k: v.tolist() for k, v in cpu.items()}, "grads_device": {k: v.tolist() for k, v in gpu.items()}}
            cfg.log(f"{scene} {str(dtype)[6:]} ({backend}): loss {loss_g:.8g} vs CPU {loss_c:.8g}; "
                    f"max relative gradient error {rel:.2e}")
    return out


def _timed_module(cfg: Config, name: str, n: int, learn: list[str], steps: int = 20, old_backward: bool = True) -> dict:
    """ms of a SimModule forward (``steps`` steps) and of forward + backward, and the peak memory of
    each; the backward as the engine runs it (the generated adjoint kernel where it applies) and, with
    ``old_backward``, also with the edge-list recomputation the fused backward used before (issue 29)."""
    from rdpe_torch.pairwise import fused as fused_module  # noqa: PLC0415

    kw = {"device": cfg.device}
    sim = boids_scene(n, **kw) if name == "boids" else rt.make(name, n, **kw)
    module = rt.SimModule(sim, learn, per_world=True)
    ran = []
    adjoint_gradients = fused_module.adjoint_gradients

    def counted(*args, **kwargs):
        out = adjoint_gradients(*args, **kwargs)
        ran.append("adjoint" if out is not None else args[0].last_backward)
        return out

    def forward():
        with torch.no_grad():
            return module(steps=steps).pos.sum()

    def forward_backward():
        module.zero_grad(set_to_none=True)
        loss = (module(steps=steps).pos ** 2).mean()
        loss.backward()
        return loss

    row = {"scene": name, "particles": n, "steps": steps, "learn": learn, "backend": sim.backend.name}
    variants = [("forward", forward, counted), ("forward_backward", forward_backward, counted)]
    if old_backward:
        variants.append(("forward_backward_edges", forward_backward, lambda *a, **k: None))
    for key, fn, hook in variants:
        fused_module.adjoint_gradients = hook
        try:
            if cfg.gpu:
                torch.cuda.empty_cache()
                torch.cuda.reset_peak_memory_stats()
            ms, _ = cfg.time_ms(fn, repeats=3, warmup=1)
        finally:
            fused_module.adjoint_gradients = adjoint_gradients
        row[f"{key}_ms"] = ms
        row[f"{key}_peak_mib"] = torch.cuda.max_memory_allocated() / 2**20 if cfg.gpu else None
    row["ratio"] = row["forward_backward_ms"] / row["forward_ms"]
    row["backward_ran"] = sorted(set(ran))
    text = (f"SimModule {name} {n:,} x {steps} steps ({sim.backend.name}; backward: {', '.join(row['backward_ran']) or '-'}): "
            f"forward {row['forward_ms']:.1f} ms, forward+backward {row['forward_backward_ms']:.1f} ms "
            f"({row['ratio']:.1f}x); peak {row['forward_peak_mib']} / {row['forward_backward_peak_mib']} MiB")
    if old_backward:
        row["ratio_edges"] = row["forward_backward_edges_ms"] / row["forward_ms"]
        text += (f"; with the edge-list backward {row['forward_backward_edges_ms']:.1f} ms ({row['ratio_edges']:.1f}x), "
                 f"peak {row['forward_backward_edges_peak_mib']} MiB")
    cfg.log(text)
    return row


@section
def gradient_timing(cfg: Config) -> list:
    """SimModule forward against forward + backward on the device (issue 29: the backward's cost)."""
    rows = []
    for name, n, learn in (("boids", 50_000, ["Separate.strength", "Cohere.strength", "Align.strength"]),
                           ("molecular_soup", 100_000, ["LennardJones.epsilon", "LennardJones.sigma"]),
                           ("particle_life", 100_000, ["InteractionMatrix.core_strength", "Drag.k"])):
        try:
            rows.append(_timed_module(cfg, name, cfg.sized(n), learn))
        except Exception as err:
            cfg.log(f"SimModule {name}: {type(err).__name__}: {str(err)[:300]}")
    return rows


@section
def determinism(cfg: Config) -> dict:
    out = {}
    torch.use_deterministic_algorithms(True)
    try:
        runs = []
        for _ in range(2):
            sim = rt.make("boids", cfg.sized(20000), device=cfg.device, seed=3)
            sim.run(30)
            runs.append(sim.state.pos.clone())
        out["boids_bitwise"] = bool(torch.equal(runs[0], runs[1]))
    finally:
        torch.use_deterministic_algorithms(False)
    runs = []
    for _ in range(2):
        sim = rt.make("slime_mold", cfg.sized(20000), device=cfg.device, seed=2)
        sim.run(20)
        runs.append(sim.state.fields["trail"].clone())
    out["slime_mold_fields_bitwise"] = bool(torch.equal(runs[0], runs[1]))
    cfg.log(f"boids 20k x 30 steps twice (deterministic algorithms): bitwise {out['boids_bitwise']}; "
            f"slime mold fields twice: bitwise {out['slime_mold_fields_bitwise']}")
    return out


PRESET_SIZES = {"boids": 50_000, "particle_life": 100_000, "infection": 20_000, "molecular_soup": 100_000,
                "galaxy": 20_000, "predator_prey": 20_000, "bouncing": 20_000, "slime_mold": 200_000,
                "pheromone_trails": 20_000, "gray_scott": 0, "reaction_particles": 5_000}


@section
def graphs(cfg: Config) -> dict:
    """Every preset's step captured in a CUDA graph and replayed against eager steps."""
    from rdpe_torch.graphs import GraphedStep  # noqa: PLC0415

    out = {}
    if not cfg.gpu:
        cfg.log("CUDA graphs: GPU only")
        return out
    for name in rt.PRESETS:
        n = min(PRESET_SIZES.get(name, 10_000), 20_000) if name != "gray_scott" else None
        try:
            sim = rt.make(name, cfg.sized(n) if n else None, device=cfg.device, seed=5)
            sim.run(3)
            graphed = GraphedStep(sim.program, sim.state, sim.inputs)
            graphed.replay(10)
            eager = sim.state
            for _ in range(10):
                eager, _ = sim.program(eager, sim.inputs)
            cfg.sync()
            diff = float((graphed.state.pos - eager.pos).abs().max()) if eager.pos.numel() else 0.0
            out[name] = {"captured": True, "max_dx_vs_eager": diff, "overflow": bool(graphed.flags.overflow)}
            cfg.log(f"{name}: captured; 10 replays vs 10 eager steps max |dx| {diff:.2e}, overflow {bool(graphed.flags.overflow)}")
        except Exception as err:
            out[name] = {"captured": False, "error": f"{type(err).__name__}: {str(err)[:300]}"}
            cfg.log(f"{name}: capture FAILED: {type(err).__name__}: {str(err)[:300]}")
    return out


# ----------------------------------------------------------------------------- timings
def boids_scene(n: int, **kw) -> "rt.Simulation":
    """The boids preset at rdpe's bench density (50k in [-0.8, 0.8]^3), in a larger box for more."""
    if n <= 50_000:
        return rt.make("boids", n, **kw)
    bounds = 0.8 * (n / 50_000) ** (1 / 3)
    return rt.Simulation(n, rt.make("boids", 10).rules, bounds=bounds, spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)), **kw)


def step_times(cfg: Config, sim, steps: int = 20) -> dict:
    """ms per step of ``sim``: the default ``run`` path (CUDA graphs, one check per block of 16),
    the same with graphs off (eager launches), and bare graph replays (no checks at all)."""
    from rdpe_torch.graphs import GraphedStep  # noqa: PLC0415

    def per_step(graphs: bool) -> float:
        sim.cuda_graphs = graphs
        sim.run(steps)  # warm-up: capacity, kernels, the graph capture
        cfg.sync()
        t0 = time.perf_counter()
        sim.run(steps)
        cfg.sync()
        return (time.perf_counter() - t0) / steps * 1e3

    row = {"run_ms": per_step(True)}
    if cfg.gpu:
        row["eager_ms"] = per_step(False)
        sim.cuda_graphs = True
        try:
            graphed = GraphedStep(sim.program, sim.state, sim.inputs)
            ms, _ = cfg.time_ms(lambda: graphed.replay(steps), repeats=5, warmup=1)
            row["graph_ms"] = ms / steps
            row["graph_overflow"] = bool(graphed.flags.overflow)
        except Exception as err:
            row["graph_error"] = f"{type(err).__name__}: {str(err)[:200]}"
    return row


def tuned_blocks(sim) -> dict:
    """The blocks the fused backend's kernels tuned themselves to (``FusedProgram.blocks``), with their ms."""
    out = {}
    for _, program, _, _ in getattr(sim.backend, "_programs", {}).values():
        for kernel, (block, times) in getattr(program, "blocks", {}).items():
            out[str(kernel)] = {"block": block, "ms": {str(b): round(t, 4) for b, t in times.items()}}
    return out


def tile_sweep(cfg: Config, sim, configs=(("query", 32, 4), ("query", 64, 4), ("query", 16, 4), ("query", 32, 8),
                                          ("cell", 32, 32), ("cell", 64, 32), ("cell", 32, 64), ("cell", 16, 32),
                                          ("cell", 64, 16), ("cell", 128, 16), ("cell", 16, 16))) -> dict:
    """ms of the fused pair terms of ``sim`` for kernel shapes (shape, block, tile), and the largest
    difference of each shape's columns from the default's (relative to the column's largest value);
    the backend's own shape is put back afterwards (the step timings are of the default path)."""
    backend, program = sim.backend, sim.program
    if backend.name != "fused":
        return {}
    table = program.hashing.build(sim.state.pos, sim.state.alive)
    default = backend.block, backend.tile, backend.shape
    reference = backend.evaluate(program.terms, table, sim.state, sim.inputs, program.neighbors).sums
    out, diffs = {}, {}
    from rdpe_torch.pairwise import codegen  # noqa: PLC0415

    deferred = codegen.DEFER_SUMS
    runs = [(c, deferred) for c in configs] + [(c, not deferred) for c in (("query", 32, 4), ("cell", 16, 32))]
    for (shape, block, tile), defer in runs:
        backend.block, backend.tile, backend.shape = block, tile, shape
        backend._programs.clear()
        codegen.DEFER_SUMS = defer
        try:
            ms, got = cfg.time_ms(lambda: backend.evaluate(program.terms, table, sim.state, sim.inputs,
                                                           program.neighbors), repeats=5, warmup=2)
        finally:
            codegen.DEFER_SUMS = deferred
        name = f"{shape} {block}x{tile}" + ("" if defer == deferred else f" (DEFER_SUMS={defer})")
        out[name] = ms
        worst = 0.0
        for key, value in reference.items():
            if isinstance(value, torch.Tensor) and value.is_floating_point() and value.numel():
                scale = float(value.abs().max()) or 1.0
                worst = max(worst, float((got.sums[key] - value).abs().max()) / scale)
        diffs[name] = worst
    best = min(out, key=out.get)
    backend.block, backend.tile, backend.shape = default
    backend._programs.clear()
    cfg.log(f"  kernel shapes (shape block x tile -> ms): {', '.join(f'{k} {v:.3f}' for k, v in out.items())}; "
            f"best {best}; largest relative column difference from the default {max(diffs.values()):.1e}")
    return {"ms": out, "difference": diffs}


@section
def full_step(cfg: Config) -> list:
    rows = []
    cases = [("boids", 50_000), ("boids", 1_000_000), ("particle_life", 100_000), ("molecular_soup", 100_000),
             ("slime_mold", 1_000_000), ("gray_scott", 0)]
    if cfg.quick:
        cases = cases[:1] + cases[2:4]
    for name, n in cases:
        for method in ("auto", "padded") if name in ("boids", "molecular_soup") and n <= 100_000 else ("auto",):
            try:
                kw = {"device": cfg.device, "neighbor_method": method}
                sim = boids_scene(cfg.sized(n), **kw) if name == "boids" else rt.make(name, cfg.sized(n) if n else None, **kw)
                sim.run(2)
                row = {"scene": name, "particles": sim.num_particles, "backend": sim.backend.name,
                       **step_times(cfg, sim, 10 if n >= 1_000_000 else 20)}
                row["tuned_blocks"] = tuned_blocks(sim)
                sweep = name in ("boids", "particle_life", "molecular_soup") and os.environ.get("SUITE_SWEEP", "1") != "0"
                row["kernel_shapes"] = tile_sweep(cfg, sim) if sweep else {}
                if sim.backend.name == "fused" and name in ("boids", "particle_life", "molecular_soup"):
                    table = sim.program.hashing.build(sim.state.pos, sim.state.alive)
                    chosen = fused_module.FusedProgram((), None, None, sim.state.pos.shape[-1]).shape_for(
                        table.num_particles, table.start.shape[0])
                    sim.backend.shape = "query" if chosen == "cell" else "cell"
                    sim.backend._programs.clear()
                    row["default_shape"] = chosen
                    row["other_shape"] = {"shape": sim.backend.shape, **step_times(cfg, sim, 10 if n >= 1_000_000 else 20)}
                    cfg.log(f"  default shape {chosen}; the {sim.backend.shape} shape: run "
                            f"{row['other_shape']['run_ms']:.3f} ms/step")
                    sim.backend.shape = None
                    sim.backend._programs.clear()
                if sim.search is not None and sim.search.capacity is not None:
                    row["K"] = sim.search.capacity.neighbors
            except torch.cuda.OutOfMemoryError:
                row = {"scene": name, "particles": n, "backend": method, "error": "out of memory"}
                torch.cuda.empty_cache()
            except Exception as err:  # e.g. the generated kernel failed to compile: keep the other rows
                row = {"scene": name, "particles": n, "backend": method, "error": f"{type(err).__name__}: {str(err)[:500]}"}
                cfg.log(traceback.format_exc()[-2000:])
            rows.append(row)
            cfg.log(f"{name} {row['particles']:,} [{row['backend']}]: run {row.get('run_ms', float('nan')):.3f} ms/step "
                    f"(eager {row.get('eager_ms', float('nan')):.3f}, bare graph {row.get('graph_ms', float('nan')):.3f}) "
                    f"{row.get('graph_error', '')} tuned {row.get('tuned_blocks', {})}")
    return rows


def fcc(cfg: Config, cells, a: float = 4.0):
    basis = torch.tensor([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]], device=cfg.device)
    grid = torch.stack(torch.meshgrid(*[torch.arange(c, device=cfg.device) for c in cells], indexing="ij"), -1).reshape(-1, 1, 3)
    return ((grid + basis) * a).reshape(-1, 3).float(), tuple(c * a for c in cells)


def list_shapes(cfg: Config, points, cutoff, side, configs=((64, 8), (32, 16), (128, 4), (64, 16), (128, 8))) -> dict:
    """ms of ``radius_graph`` (unsorted) for a few (block, tile) shapes of the list kernel; keeps the best."""
    from rdpe_torch.spatial import triton_neighbors as lists  # noqa: PLC0415

    out = {}
    for block, tile in configs:
        lists.LIST_BLOCK, lists.LIST_TILE = block, tile
        out[f"{block}x{tile}"], _ = cfg.time_ms(lambda: rt.radius_graph(points, cutoff, box=[side] * 3, sort=False), repeats=5)
    best = min(out, key=out.get)
    lists.LIST_BLOCK, lists.LIST_TILE = (int(v) for v in best.split("x"))
    cfg.log(f"  list kernel shapes (block x tile -> ms): {', '.join(f'{k} {v:.3f}' for k, v in out.items())}; best {best}")
    return out


@section
def neighbor_query(cfg: Config) -> list:
    """``radius_graph`` as a user calls it, beside vesin's CUDA neighbor list on the same points."""
    rows = []
    gen = torch.Generator(device=cfg.device).manual_seed(0)
    workloads = []
    for n in (100_000, 1_000_000) if not cfg.quick else (100_000,):
        n = cfg.sized(n)
        side = 10.0 * (n / 1e4) ** (1 / 3)
        workloads.append((f"uniform {n:,} periodic", torch.rand(n, 3, generator=gen, device=cfg.device) * side, 0.9, side))
    pos, box = fcc(cfg, (32, 64, 64) if not cfg.quick else (16, 16, 32))
    workloads.append((f"fcc {pos.shape[0]:,}", pos, 5.0, box))
    try:
        import vesin.torch as vesin_torch  # noqa: PLC0415
    except ImportError:
        vesin_torch = None
        cfg.log("vesin: not importable here (carry its wheel): ours only")
    list_shapes(cfg, *workloads[0][1:])
    for name, points, cutoff, side in workloads:
        box = [side] * 3 if not isinstance(side, tuple) else list(side)
        row = {"workload": name, "points": points.shape[0]}
        for half in (False, True):
            ms, edges = cfg.time_ms(lambda: rt.radius_graph(points, cutoff, box=box, half=half), repeats=5)
            row[f"ours_{'half' if half else 'full'}_ms"] = ms
            row[f"ours_{'half' if half else 'full'}_pairs"] = edges.shape[1]
            ms_u, _ = cfg.time_ms(lambda: rt.radius_graph(points, cutoff, box=box, half=half, sort=False), repeats=5)
            row[f"ours_{'half' if half else 'full'}_unsorted_ms"] = ms_u
            ms_c, _ = cfg.time_ms(lambda: rt.radius_graph(points, cutoff, box=box, half=half, sort=False, format="csr",
                                                          index_dtype=torch.int32), repeats=5)
            row[f"ours_{'half' if half else 'full'}_csr_int32_ms"] = ms_c
            if vesin_torch is not None:
                nl = vesin_torch.NeighborList(cutoff=cutoff, full_list=not half)
                cell = torch.diag(torch.tensor(box, dtype=points.dtype, device=cfg.device))
                ms_v, res = cfg.time_ms(lambda: nl.compute(points, cell, periodic=True, quantities="ij"), repeats=5)
                row[f"vesin_{'half' if half else 'full'}_ms"] = ms_v
                row[f"vesin_{'half' if half else 'full'}_pairs"] = res[0].shape[0]
        rows.append(row)
        cfg.log(json.dumps(row))
    if not cfg.quick:  # batched: 512 fcc systems of 8,192 atoms, one call
        one, box = fcc(cfg, (8, 16, 16))
        batched = one.repeat(512, 1)
        batch = torch.arange(512, device=cfg.device).repeat_interleave(one.shape[0])
        ms, edges = cfg.time_ms(lambda: rt.radius_graph(batched, 5.0, batch, box=list(box), sort=False), repeats=5)
        ms_half, half = cfg.time_ms(lambda: rt.radius_graph(batched, 5.0, batch, box=list(box), half=True, sort=False), repeats=5)
        ms_csr, csr = cfg.time_ms(lambda: rt.radius_graph(batched, 5.0, batch, box=list(box), sort=False, format="csr",
                                                          index_dtype=torch.int32), repeats=5)
        row = {"workload": "fcc 512 x 8,192 batched", "points": batched.shape[0], "ours_full_unsorted_ms": ms,
               "pairs": edges.shape[1], "exact_42": edges.shape[1] == 42 * batched.shape[0], "ours_half_unsorted_ms": ms_half,
               "ours_full_csr_int32_ms": ms_csr, "csr_exact_42": bool((csr.degree() == 42).all())}
        rows.append(row)
        cfg.log(json.dumps(row))
    return rows


def _graphed_env_check(cfg: Config, name: str, worlds: int = 64, steps: int = 40) -> dict:
    """The captured env step against the eager one on the same device: bitwise, resets inside."""
    import rdpe_envs  # noqa: PLC0415
    from rdpe_envs.core import EnvCore  # noqa: PLC0415

    cls = {**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS}[name]
    task = cls(max_episode_steps=7)
    cores = [EnvCore(task, worlds, device=cfg.device, seed=3, cuda_graph=g, sync_every=8) for g in (False, True)]
    gen = torch.Generator(device=cfg.device).manual_seed(0)
    dones = [torch.zeros(worlds, dtype=torch.bool, device=cfg.device)] * 2
    worst, ended = 0.0, 0
    for t in range(steps):
        action = torch.rand(worlds, *task.action_shape, generator=gen, device=cfg.device) * 2 - 1
        outs = [core.step(action, restart=d) for core, d in zip(cores, dones)]
        for x, y in zip(*outs):
            worst = max(worst, float((x.float() - y.float()).abs().max()))
        dones = [o[2] | o[3] for o in outs]
        ended += int(dones[0].sum())
    pos = float((cores[0].sim.state.pos - cores[1].sim.state.pos).abs().max())
    row = {"task": name, "captured": cores[1].graphed is not None and cores[1].graphed.graph is not None,
           "max_output_diff": worst, "max_pos_diff": pos, "episodes_ended": ended}
    cfg.log(f"graphed env step {name}: captured {row['captured']}, max |diff| outputs {worst:.1e}, positions {pos:.1e}, "
            f"{ended} episodes ended")
    return row


@section
def env_throughput(cfg: Config) -> dict:
    """Correctness of the captured env step first, then FlockSteer env-steps/s (eager and captured,
    random actions, resets inside) beside VMAS's flocking, then the multi-agent tasks beside VMAS."""
    from rdpe_envs.bench import AGENT_GRID, compare_agents, time_flocksteer, time_vmas  # noqa: PLC0415

    out: dict = {"graphed_check": [], "flocksteer": [], "agents": []}
    for name in ("FlockSteer", "Herding", "EpidemicContainment", "Flocking"):
        try:
            out["graphed_check"].append(_graphed_env_check(cfg, name))
        except Exception as err:
            cfg.log(f"graphed env step {name}: {type(err).__name__}: {str(err)[:300]}")
    grid = [(64, 64), (4096, 64)] if cfg.quick else [(1, 64), (64, 64), (1024, 64), (4096, 64), (16384, 64), (256, 1024)]
    for worlds, particles in grid:
        for graph in (False, True):
            row = time_flocksteer(worlds, particles, cfg.device, steps=64, warmup=40, cuda_graph=graph, sync_every=32)
            out["flocksteer"].append(row)
            cfg.log(f"FlockSteer {worlds} x {particles} ({'graphed' if row['cuda_graph'] else 'eager'}): "
                    f"{row['env_steps_per_s']:,.0f} env-steps/s ({row['ms_per_step']:.2f} ms/step)")
    try:
        for worlds, particles in [(g, p) for g, p in grid if p <= 64 and 64 <= g <= 4096]:
            row = time_vmas(worlds, particles, cfg.device, steps=20, warmup=3)
            out["flocksteer"].append(row)
            cfg.log(f"VMAS flocking {worlds} x {particles}: {row['env_steps_per_s']:,.0f} env-steps/s")
    except Exception as err:
        cfg.log(f"VMAS: {type(err).__name__}: {err}")
    agent_grid = [(64, 8), (4096, 8)] if cfg.quick else [(g, a) for g, a in AGENT_GRID if g > 1]
    out["agents"] = compare_agents(agent_grid, cfg.device, steps=32, tasks=("Flocking", "MultiNavigation"))
    for row in out["agents"]:
        cfg.log(f"{row['env']} {row['num_envs']} x {row['agents']}: {row['agent_steps_per_s']:,.0f} agent-steps/s")
    return out


@section
def profile(cfg: Config) -> dict:
    """Where boids 50k and 1M and particle life 100k steps spend their time (the run path, then eager)."""
    from torch.profiler import ProfilerActivity  # noqa: PLC0415
    from torch.profiler import profile as torch_profile  # noqa: PLC0415

    out = {}
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cfg.gpu else [])
    for name, n in (("boids", 50_000), ("boids", 1_000_000), ("particle_life", 100_000)):
        sim = (boids_scene if name == "boids" else partial(rt.make, name))(cfg.sized(n), device=cfg.device)
        sim.run(10, check_every=10)
        name = f"{name}_{n // 1000}k"
        program = sim.program
        table = program.hashing.build(sim.state.pos, sim.state.alive)
        out[f"{name}_hash_ms"], _ = cfg.time_ms(lambda: program.hashing.build(sim.state.pos, sim.state.alive))
        out[f"{name}_pairs_ms"], _ = cfg.time_ms(
            lambda: sim.backend.evaluate(program.terms, table, sim.state, sim.inputs, program.neighbors))
        cfg.log(f"{name} {n:,}: hash {out[f'{name}_hash_ms']:.3f} ms, pair terms ({sim.backend.name}) {out[f'{name}_pairs_ms']:.3f} ms")
        for graphs in (True, False):
            sim.cuda_graphs = graphs
            sim.run(5, check_every=5)
            with torch_profile(activities=activities) as prof:
                sim.run(5, check_every=5)
                cfg.sync()
            key = "cuda_time_total" if cfg.gpu else "cpu_time_total"
            cfg.log(f"{name}, 5 steps, {'CUDA graphs' if graphs else 'eager'}:")
            cfg.log(prof.key_averages().table(sort_by=key, row_limit=15))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.environ.get("OUT", "benchmarks/results"))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", nargs="*", default=None)
    parser.add_argument("--device", default="cuda", help="cpu: a small dry run of the script")
    args = parser.parse_args()
    cfg = Config(device=args.device, scale=1.0 if args.device != "cpu" else 0.02, out=args.out, quick=args.quick)
    os.makedirs(cfg.out, exist_ok=True)
    open(os.path.join(cfg.out, "gpu_suite.log"), "w").close()
    cfg.results["gpu"] = torch.cuda.get_device_name(0) if cfg.gpu else "cpu (dry run)"
    cfg.results["torch"] = torch.__version__
    try:
        import triton  # noqa: PLC0415

        cfg.results["triton"] = triton.__version__
    except ImportError:
        cfg.results["triton"] = None
    cfg.log(f"# GPU suite on {cfg.results['gpu']}, torch {cfg.results['torch']}, triton {cfg.results['triton']}")
    order = ["fused", "gradients", "full_step", "graphs", "neighbor_query", "kernels", "determinism", "env_throughput",
             "profile"]
    for name in args.only or order:
        run_section(cfg, name)
    cfg.save()


if __name__ == "__main__":
    main()
