"""The whole GPU part of the benchmark suite in one run: checks, timings, a table, JSON.

Run on a CUDA machine (the `device` tool): ``python benchmarks/gpu_suite.py --out $OUT``.
Sections (each guarded, so one failure does not lose the rest):

1. correctness: the fused Triton neighbor kernel against the torch padded method (identical
   lists) on random, clustered and periodic scenes; fcc lattices (every atom must have exactly
   42 neighbors); a deterministic-mode boids run repeated bitwise.
2. neighbor query: uniform points at ~30 neighbors (10k, 100k, 1M), the fcc record workload
   (a = 4.0, cutoff 5.0, periodic: 32,768 / 131,072 / 524,288 atoms, and 512 x 8,192), ours
   (padded, triton) and torch brute force where it fits.
3. full step: boids at rdpe's bench_neighbors density (50k, and 1M in a larger box),
   particle_life and molecular_soup; eager, and the compiled fixed-capacity step.
4. environment throughput: FlockSteer env-steps/s against worlds and particles per world,
   with VMAS flocking on the same card at equal entity count (if vmas imports).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
import traceback

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import rdpe_torch as rt  # noqa: E402
from rdpe_torch.spatial import Grid, NeighborCapacity, SpatialHash, estimate_capacity, find_neighbors  # noqa: E402

RESULTS: dict = {"sections": {}}
DEVICE = "cuda"
FAST = "triton"  # the fused kernel; "padded" on a CPU dry run
SCALE = 1.0  # 0.05 on a CPU dry run


def sized(n: int) -> int:
    """A workload size, scaled down on a CPU dry run."""
    return max(1, int(n * SCALE))


def sync() -> None:
    if DEVICE != "cpu":
        torch.cuda.synchronize()


LOG_PATH: str | None = None


def log(line: str) -> None:
    """Print and append to the log file at once, so a run cut short keeps what it measured."""
    print(line, flush=True)
    if LOG_PATH:
        with open(LOG_PATH, "a") as f:
            f.write(line + "\n")


def cuda_time(fn, repeats: int = 10, warmup: int = 2) -> tuple[float, object]:
    """Median milliseconds of ``fn()`` with CUDA events (wall clock on a CPU dry run), after warm-up."""
    out = None
    for _ in range(warmup):
        out = fn()
    if DEVICE == "cpu":
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            out = fn()
            times.append((time.perf_counter() - t0) * 1e3)
        return statistics.median(times), out
    sync()
    times = []
    for _ in range(repeats):
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        out = fn()
        end.record()
        sync()
        times.append(start.elapsed_time(end))
    return statistics.median(times), out


def section(name):
    def wrap(fn):
        def run(*args, **kwargs):
            t0 = time.time()
            log(f"\n## {name}")
            try:
                RESULTS["sections"][name] = fn(*args, **kwargs)
            except Exception as err:  # keep going: the other sections still report
                log(f"FAILED: {type(err).__name__}: {err}")
                RESULTS["sections"][name] = {"error": traceback.format_exc()}
            log(f"({time.time() - t0:.0f} s)")
            if LOG_PATH:
                with open(os.path.join(os.path.dirname(LOG_PATH), "gpu_suite.json"), "w") as f:
                    json.dump(RESULTS, f, indent=2, default=str)
        return run
    return wrap


# ----------------------------------------------------------------------------- workloads
def uniform(n: int, seed: int = 0) -> tuple[torch.Tensor, float]:
    side = 10.0 * (n / 1e4) ** (1 / 3)
    gen = torch.Generator(device=DEVICE).manual_seed(seed)
    return torch.rand(n, 3, generator=gen, device=DEVICE) * side, side


def fcc(cells: tuple[int, int, int], a: float = 4.0) -> tuple[torch.Tensor, tuple[float, float, float]]:
    basis = torch.tensor([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]], device=DEVICE)
    grid = torch.stack(torch.meshgrid(*[torch.arange(c, device=DEVICE) for c in cells], indexing="ij"), -1).reshape(-1, 1, 3)
    pos = ((grid + basis) * a).reshape(-1, 3).float()
    return pos, tuple(c * a for c in cells)


def neighbor_setup(pos: torch.Tensor, radius: float, lower, upper, periodic: bool, worlds: int = 1):
    dim = pos.shape[-1]
    grid = Grid.covering(radius, lower, upper, periodic=periodic, dim=dim)
    hashing = SpatialHash(grid, worlds, table="dense")
    table = hashing.build(pos)
    cap = estimate_capacity(table, pos.cpu() if False else pos, radius) if pos.numel() < 3e6 else None
    return hashing, table, cap


def pairs_of(nbrs) -> int:
    return int(nbrs.count.sum())


# ----------------------------------------------------------------------------- 1. correctness
@section("correctness")
def correctness():
    out = {}
    gen = torch.Generator(device=DEVICE).manual_seed(1)
    mismatches = 0
    cases = 0
    for dim in (2, 3):
        for periodic in (False, True):
            for kind in ("uniform", "clustered"):
                b, n = 3, 4000
                if kind == "uniform":
                    pos = torch.rand(b, n, dim, generator=gen, device=DEVICE) * 2.0
                else:
                    centers = torch.rand(b, 20, dim, generator=gen, device=DEVICE) * 2.0
                    pick = torch.randint(0, 20, (b, n), generator=gen, device=DEVICE)
                    pos = (torch.gather(centers, 1, pick[..., None].expand(-1, -1, dim))
                           + 0.03 * torch.randn(b, n, dim, generator=gen, device=DEVICE)).clamp(0, 1.999)
                alive = torch.rand(b, n, generator=gen, device=DEVICE) > 0.05
                grid = Grid.covering(0.1, 0.0, 2.0, periodic=periodic, dim=dim)
                table = SpatialHash(grid, b, table="dense").build(pos, alive)
                cap = estimate_capacity(table, pos, 0.1)
                ref = find_neighbors(table, pos, 0.1, cap, method="padded")
                got = find_neighbors(table, pos, 0.1, cap, method=FAST)
                same = torch.equal(ref.index, got.index) and torch.equal(ref.mask, got.mask)
                cases += 1
                mismatches += 0 if same else 1
                log(f"triton vs padded {dim}D periodic={periodic} {kind}: identical={same} pairs={pairs_of(ref)}")
                # and against brute force (sets), on one world
                flat = pos[0]
                d2 = ((flat[:, None] - flat[None]) if not periodic else grid.minimum_image(flat[None] - flat[:, None])).pow(2).sum(-1)
                brute = (d2 < 0.01) & alive[0][None] & alive[0][:, None]
                brute.fill_diagonal_(False)
                rows = got.index.reshape(b, n, -1)[0] % n
                mine = torch.zeros(n, n, dtype=torch.bool, device=DEVICE)
                mine[torch.arange(n, device=DEVICE)[:, None].expand_as(rows)[got.mask.reshape(b, n, -1)[0]],
                     rows[got.mask.reshape(b, n, -1)[0]]] = True
                differ = int((mine ^ brute).sum())
                log(f"  vs brute force: {differ} differing pairs")
                mismatches += differ > 0
    out["triton_vs_padded_cases"] = cases
    out["mismatching_cases"] = mismatches
    for cells in ((16, 16, 32), (32, 32, 32)):
        pos, box = fcc(cells)
        grid = Grid.covering(5.0, 0.0, box, periodic=True)
        table = SpatialHash(grid, 1, table="dense").build(pos)
        for method in ("padded", FAST):
            nbrs = find_neighbors(table, pos, 5.0, NeighborCapacity(48, 64), method=method)
            counts = nbrs.count
            log(f"fcc {pos.shape[0]} atoms, {method}: neighbors per atom min {int(counts.min())} max {int(counts.max())} (want 42)")
            out[f"fcc_{pos.shape[0]}_{method}_exact"] = bool((counts == 42).all())
    torch.use_deterministic_algorithms(True)
    try:
        runs = []
        for _ in range(2):
            sim = rt.make("boids", sized(20000), device=DEVICE, seed=3)
            sim.run(30)
            runs.append(sim.state.pos.clone())
        out["deterministic_bitwise"] = bool(torch.equal(runs[0], runs[1]))
        log(f"boids 20k x 30 steps twice under torch.use_deterministic_algorithms(True): bitwise equal = {out['deterministic_bitwise']}")
    finally:
        torch.use_deterministic_algorithms(False)
    a = rt.make("boids", sized(20000), device=DEVICE, seed=4, neighbor_method="padded")
    b = rt.make("boids", sized(20000), device=DEVICE, seed=4, neighbor_method=FAST)
    a.run(20)
    b.run(20)
    out["boids_triton_vs_padded_max_diff"] = float((a.state.pos - b.state.pos).abs().max())
    cpu = rt.make("boids", sized(20000), seed=4)
    cpu.run(20)
    out["boids_cuda_vs_cpu_max_diff"] = float((a.state.pos.cpu() - cpu.state.pos).abs().max())
    log(f"boids 20k x 20 steps: triton vs padded max |dx| {out['boids_triton_vs_padded_max_diff']:.2e}; CUDA vs CPU {out['boids_cuda_vs_cpu_max_diff']:.2e}")
    # the fused rule sums against the torch neighbor-list path, one step from the same state
    from rdpe_torch import rules as R  # noqa: PLC0415

    def flock(dim, periodic, method):
        walls = R.WrapWalls() if periodic else R.BounceWalls()
        rules = [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15, strength=1.0),
                 R.Align(radius=0.1, strength=2.0), R.Collide(radius=0.02, restitution=0.8), walls]
        return rt.Simulation(sized(20000), rules, dim=dim, bounds=0.8 if dim == 3 else 0.3, seed=6, device=DEVICE,
                             spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)), neighbor_method=method)

    for name, n, dim in (("flock", sized(20000), 3), ("flock", sized(20000), 2)):
        for periodic in (False, True):
            ref = flock(dim, periodic, "padded")
            fused = flock(dim, periodic, FAST)
            fused.set_state(ref.state)
            if FAST != "padded":
                assert fused._fused_terms() is not None, "the fused path was not selected"
            ref.step()
            fused.step()
            dv = (ref.state.vel - fused.state.vel).abs().max()
            scale = ref.state.vel.abs().max()
            key = f"fused_vs_torch_{name}_{dim}d_periodic{periodic}_max_dv"
            out[key] = float(dv)
            log(f"fused sums vs torch path, {name} {n} {dim}D periodic={periodic}: max |dv| {float(dv):.2e} (|v| max {float(scale):.2f})")
            # the kernel's raw sums against their torch twin (the one the CPU tests run)
            if FAST != "padded":
                from rdpe_torch.spatial.sums_reference import neighbor_sums_reference  # noqa: PLC0415

                terms = fused._fused_terms()
                kernel = fused._fused_sums(ref.state, terms)
                twin = neighbor_sums_reference(ref.geometry(ref.state), ref.state.vel, terms)
                worst = max(float((x - y).abs().max()) for kind in terms
                            for x, y in zip(*[v if isinstance(v, tuple) else (v,) for v in (kernel[kind], twin[kind])]))
                out[f"kernel_vs_twin_{dim}d_periodic{periodic}_max_diff"] = worst
                log(f"  Triton sums vs their torch twin: max |diff| {worst:.2e} over {sorted(terms)}")
    # field deposits: bitwise reproducible on the GPU (fixed-point sums), close to the CPU
    runs = []
    for _ in range(2):
        sim = rt.make("slime_mold", sized(20000), device=DEVICE, seed=2)
        sim.run(20)
        runs.append(sim.state.fields["trail"].clone())
    out["slime_mold_fields_bitwise"] = bool(torch.equal(runs[0], runs[1]))
    cpu = rt.make("slime_mold", sized(20000), seed=2)
    cpu.run(1)
    gpu = rt.make("slime_mold", sized(20000), seed=2, device=DEVICE)
    gpu.run(1)
    out["slime_mold_one_step_cuda_vs_cpu_field_diff"] = float((gpu.state.fields["trail"].cpu() - cpu.state.fields["trail"]).abs().max())
    log(f"slime_mold 20k x 20 steps twice: trail field bitwise equal = {out['slime_mold_fields_bitwise']}; "
        f"one step CUDA vs CPU max |field diff| {out['slime_mold_one_step_cuda_vs_cpu_field_diff']:.2e}")
    return out


# ----------------------------------------------------------------------------- 2. neighbor query
@section("neighbor_query")
def neighbor_query(quick: bool):
    rows = []
    workloads = []
    for n in ([10_000, 100_000] if quick else [10_000, 100_000, 1_000_000]):
        pos, side = uniform(n)
        workloads.append((f"uniform {n:,}", pos, 0.9, 0.0, side, False, 1, None))
    for cells in ([(16, 16, 32), (32, 32, 32)] if quick else [(16, 16, 32), (32, 32, 32), (32, 64, 64)]):
        pos, box = fcc(cells)
        workloads.append((f"fcc {pos.shape[0]:,}", pos, 5.0, 0.0, box, True, 1, 42))
    if not quick:
        one, box = fcc((8, 16, 16))
        batched = one.repeat(512, 1)  # 512 systems x 8,192 atoms, world-major
        workloads.append(("fcc 512 x 8,192", batched, 5.0, 0.0, box, True, 512, 42))
    for name, pos, r, lo, hi, periodic, worlds, expect in workloads:
        grid = Grid.covering(r, lo, hi, periodic=periodic, dim=3)
        hashing = SpatialHash(grid, worlds, table="auto")
        world = None if worlds == 1 else torch.arange(worlds, device=DEVICE).repeat_interleave(pos.shape[0] // worlds)
        table = hashing.build(pos, world=world)
        occupancy = int((table.end - table.start).max()) if table.start is not None else 64
        k = 48 if expect else 64
        cap = NeighborCapacity(k, max(occupancy, 1))
        row = {"workload": name, "atoms": pos.shape[0]}
        for method in ("padded", FAST) if FAST != "padded" else ("padded",):
            if method == "triton" and table.start is None:
                continue

            def run():
                t = hashing.build(pos, world=world)
                return find_neighbors(t, pos, r, cap, method=method)

            try:
                ms, nbrs = cuda_time(run, repeats=10 if pos.shape[0] < 2e6 else 5)
                ok = (not bool(nbrs.overflow)) and (expect is None or bool((nbrs.count == expect).all()))
                row[method] = {"ms": ms, "pairs": pairs_of(nbrs), "exact": ok}
                log(f"{name}: {method} {ms:.2f} ms, {pairs_of(nbrs):,} pairs, overflow={bool(nbrs.overflow)}, check={ok}")
            except torch.cuda.OutOfMemoryError as err:
                row[method] = {"error": f"out of memory: {err}"}
                log(f"{name}: {method} out of memory")
                torch.cuda.empty_cache()
        if pos.shape[0] <= 131_072 and worlds == 1:
            def brute():
                total = 0
                for a in range(0, pos.shape[0], 8192):
                    d = pos[a:a + 8192, None] - pos[None]
                    if periodic:
                        d = grid.minimum_image(d)
                    total += int(((d * d).sum(-1) < r * r).sum()) - min(8192, pos.shape[0] - a)
                return total
            ms, total = cuda_time(brute, repeats=3, warmup=1)
            row["brute"] = {"ms": ms, "pairs": total}
            log(f"{name}: brute force {ms:.2f} ms, {total:,} pairs (same count: {total == row.get('triton', row['padded'])['pairs']})")
        rows.append(row)
    return rows


# ----------------------------------------------------------------------------- 3. full step
@section("full_step")
def full_step(quick: bool):
    rows = []
    cases = [("boids", 50_000, {}), ("particle_life", 100_000, {}), ("molecular_soup", 100_000, {}),
             ("slime_mold", 1_000_000, {}), ("gray_scott", 0, {})]
    if not quick:
        scale = 20 ** (1 / 3)  # 1M at the 50k density: a box 20x the volume
        cases.insert(1, ("boids", 1_000_000, {"bounds": 0.8 * scale}))
    for name, n, extra in cases:
        for method in ("padded", FAST) if FAST != "padded" else ("padded",):
            if name in ("slime_mold", "gray_scott") and method != FAST:
                continue  # no neighbor rules: one path
            kw = {"device": DEVICE, "neighbor_method": method}
            if name == "boids" and "bounds" in extra:
                from rdpe_torch import rules as R  # noqa: PLC0415

                sim = rt.Simulation(n, rt.make("boids", 10).rules, bounds=extra["bounds"],
                                    spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)), **kw)
            else:
                sim = rt.make(name, n or None, **kw)
            try:
                steps = 3 if (method == "padded" and n >= 1_000_000) else 20
                sim.run(steps, check_every=steps)  # warm-up, capacity allocated
                sync()
                t0 = time.perf_counter()
                sim.run(steps, check_every=steps)
                sync()
                ms = (time.perf_counter() - t0) / steps * 1e3
            except torch.cuda.OutOfMemoryError:
                log(f"{name} {n:,} {method}: out of memory")
                del sim
                torch.cuda.empty_cache()
                continue
            k = sim.search.capacity.neighbors if sim.search is not None and sim.search.capacity else 0
            n = sim.num_particles
            row = {"scene": name, "particles": n, "method": method, "ms_per_step": ms,
                   "particle_steps_per_s": n / ms * 1e3, "K": k, "fused_sums": sim._fused_terms() is not None}
            rows.append(row)
            log(f"{name} {n:,} {method}: {ms:.2f} ms/step, {row['particle_steps_per_s']:.3e} particle-steps/s, K={k}, "
                f"fused sums={row['fused_sums']}")
    # the compiled fixed-capacity step (boids 50k), with each neighbor method
    for method in ("padded", FAST) if FAST != "padded" else ("padded",):
        try:
            rows.append(compiled_step(method))
        except Exception as err:
            log(f"compiled step ({method}) failed: {type(err).__name__}: {str(err)[:300]}")
    return rows


@section("graphs")
def graphs():
    """The boids step at 50k and 1M captured in CUDA graphs (GPU only)."""
    rows = []
    if DEVICE == "cpu":
        log("CUDA graphs: GPU only")
        return rows
    for n in (sized(50_000), sized(1_000_000)):
        try:
            rows.append(graphed_step(n))
        except Exception as err:
            log(f"CUDA graph of the boids {n:,} step failed: {type(err).__name__}: {str(err)[:400]}")
    return rows


def boids_scene(n: int, **kw) -> "rt.Simulation":
    """The boids preset at rdpe's bench density (50k in [-0.8, 0.8]^3), in a larger box for more."""
    if n <= 50_000:
        return rt.make("boids", n, **kw)
    bounds = 0.8 * (n / 50_000) ** (1 / 3)
    return rt.Simulation(n, rt.make("boids", 10).rules, bounds=bounds, spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)), **kw)


def graphed_step(n: int, steps: int = 10) -> dict:
    """The boids step (fused path) captured once in a CUDA graph: one launch per step instead of
    a few hundred, the step's result copied back into the captured input inside the graph.
    Checked against the same number of eager steps of ``step_function``."""
    sim = boids_scene(n, device=DEVICE)
    sim.run(5)
    step = sim.step_function(method=FAST)
    start = sim.state.tensors()
    static = sim.state.clone()  # the graph's own input tensors
    static_t = static.tensors()
    for k, v in start.items():
        static_t[k].copy_(v)
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):
        for _ in range(2):
            step(static)
    torch.cuda.current_stream().wait_stream(side)
    for k, v in start.items():
        static_t[k].copy_(v)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        new, info = step(static)
        for k, v in new.tensors().items():
            static_t[k].copy_(v)
    for k, v in start.items():  # capture ran nothing; start both from the same state
        static_t[k].copy_(v)
    eager = sim.state
    for _ in range(steps):
        graph.replay()
        eager, _ = step(eager)
    sync()
    diff = float((static.pos - eager.pos).abs().max())
    ms, _ = cuda_time(lambda: [graph.replay() for _ in range(steps)], repeats=5)
    log(f"boids {n:,} fused step in a CUDA graph: {ms / steps:.3f} ms/step; {steps} steps vs eager max |dx| {diff:.2e}; "
        f"overflow flag {bool(info.overflow) if info.overflow is not None else None}")
    return {"scene": "boids", "particles": n, "method": "triton + CUDA graph", "ms_per_step": ms / steps,
            "particle_steps_per_s": n / (ms / steps) * 1e3, "max_dx_vs_eager": diff}


def compiled_step(method: str) -> dict:
    """The fixed-capacity boids 50k step under ``torch.compile(fullgraph=True)``."""
    sim = rt.make("boids", 50_000, device=DEVICE, neighbor_method=method)
    sim.run(5)
    step = torch.compile(sim.step_function(method=method), fullgraph=True, dynamic=False)
    state = sim.state
    t0 = time.time()
    state, _ = step(state)
    sync()
    compile_s = time.time() - t0

    def many():
        s = state
        for _ in range(10):
            s, _ = step(s)
        return s

    ms, _ = cuda_time(many, repeats=5)
    log(f"boids 50k compiled step ({method}): {ms / 10:.2f} ms/step (compile {compile_s:.0f} s)")
    return {"scene": "boids", "particles": 50_000, "method": f"{method} + torch.compile", "ms_per_step": ms / 10,
            "compile_s": compile_s}


# ----------------------------------------------------------------------------- profile
@section("profile")
def profile():
    """Where the time of a boids 50k step and of a FlockSteer 4096 x 64 env step goes."""
    import rdpe_envs  # noqa: PLC0415
    from rdpe_envs.core import EnvCore  # noqa: PLC0415
    from torch.profiler import ProfilerActivity  # noqa: PLC0415
    from torch.profiler import profile as torch_profile  # noqa: PLC0415

    out = {}
    sim = rt.make("boids", sized(50_000), device=DEVICE)
    sim.run(10, check_every=10)
    table = sim.search.hash.build(sim.state.pos, sim.state.alive)
    out["boids_hash_build_ms"], _ = cuda_time(lambda: sim.search.hash.build(sim.state.pos, sim.state.alive))
    terms = sim._fused_terms()
    if terms:
        out["boids_fused_sums_ms"], _ = cuda_time(lambda: sim._fused_sums(sim.state, terms))
    out["boids_step_ms"], _ = cuda_time(lambda: sim.run(10, check_every=10), repeats=5)
    out["boids_step_ms"] /= 10
    log(f"boids 50k: hash build {out['boids_hash_build_ms']:.3f} ms, fused sums {out.get('boids_fused_sums_ms', float('nan')):.3f} ms, "
        f"whole step {out['boids_step_ms']:.3f} ms (table {'dense' if table.start is not None else 'sparse'})")
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if DEVICE != "cpu" else [])
    with torch_profile(activities=activities) as prof:
        sim.run(10, check_every=10)
        sync()
    key = "cuda_time_total" if DEVICE != "cpu" else "cpu_time_total"
    text = prof.key_averages().table(sort_by=key, row_limit=25)
    log("boids 50k, 10 steps, top ops:\n" + text)
    core = EnvCore(rdpe_envs.FlockSteer(num_particles=64), sized(4096), device=DEVICE)
    core.reset(seed=0)
    action = torch.zeros(sized(4096), 3, device=DEVICE)
    for _ in range(40):
        core.step(action)
    sync()
    with torch_profile(activities=activities) as prof:
        for _ in range(10):
            core.step(action)
        sync()
    text = prof.key_averages().table(sort_by=key, row_limit=30)
    log("FlockSteer 4096 x 64, 10 env steps, top ops:\n" + text)
    kernels = sum(1 for e in prof.events() if e.device_type == torch.autograd.DeviceType.CUDA) if DEVICE != "cpu" else 0
    out["env_kernels_per_step"] = kernels / 10
    log(f"FlockSteer: {kernels / 10:.0f} device kernels per env step")
    # can the env step be captured in a CUDA graph (no host syncs inside)?
    if DEVICE != "cpu":
        try:
            core = EnvCore(rdpe_envs.FlockSteer(num_particles=64), sized(4096), device=DEVICE, sync_every=10**9)
            core.reset(seed=0)
            for _ in range(5):
                core.step(action)
            stream = torch.cuda.Stream()
            stream.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(stream):
                for _ in range(3):
                    core.step(action)
            torch.cuda.current_stream().wait_stream(stream)
            graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(graph):
                core.step(action)
            ms, _ = cuda_time(lambda: graph.replay(), repeats=20)
            out["env_graph_ms"] = ms
            log(f"FlockSteer 4096 x 64 in a CUDA graph: {ms:.3f} ms per env step = {4096 / ms * 1e3:,.0f} env-steps/s")
        except Exception as err:
            log(f"CUDA graph capture of the env step failed: {type(err).__name__}: {str(err)[:400]}")
    return out


# ----------------------------------------------------------------------------- 4. environments
@section("env_throughput")
def env_throughput(quick: bool):
    from rdpe_torch.bench.envs import time_flocksteer, time_vmas  # noqa: PLC0415

    rows = []
    grid = [(1, 64), (64, 64), (1024, 64), (4096, 64), (16384, 64), (4096, 256), (256, 1024)]
    if quick:
        grid = [(64, 64), (4096, 64)]
    for worlds, particles in grid:
        row = time_flocksteer(worlds, particles, DEVICE, steps=64, warmup=40)
        rows.append(row)
        log(f"FlockSteer {worlds} envs x {particles}: {row['env_steps_per_s']:,.0f} env-steps/s ({row['ms_per_step']:.2f} ms/step)")
    try:
        for worlds, particles in [(g, p) for g, p in grid if p <= 64 and 64 <= g <= 4096]:
            row = time_vmas(worlds, particles, DEVICE, steps=20, warmup=3)
            rows.append(row)
            log(f"VMAS flocking {worlds} envs x {particles} agents: {row['env_steps_per_s']:,.0f} env-steps/s")
    except Exception as err:
        log(f"VMAS: {type(err).__name__}: {err}")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=os.environ.get("OUT", "benchmarks/results"))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", nargs="*", default=None)
    parser.add_argument("--device", default="cuda", help="cpu: a dry run of the script on small sizes")
    args = parser.parse_args()
    global DEVICE, FAST
    DEVICE = args.device
    FAST = "triton" if DEVICE != "cpu" else "padded"
    global SCALE
    SCALE = 1.0 if DEVICE != "cpu" else 0.05
    os.makedirs(args.out, exist_ok=True)
    global LOG_PATH
    LOG_PATH = os.path.join(args.out, "gpu_suite.log")
    open(LOG_PATH, "w").close()
    RESULTS["gpu"] = torch.cuda.get_device_name(0) if DEVICE != "cpu" else "cpu (dry run)"
    RESULTS["torch"] = torch.__version__
    try:
        import triton  # noqa: PLC0415

        RESULTS["triton"] = triton.__version__
    except ImportError:
        RESULTS["triton"] = None
    log(f"# GPU suite on {RESULTS['gpu']}, torch {RESULTS['torch']}, triton {RESULTS['triton']}")
    chosen = args.only or ["correctness", "neighbor_query", "full_step", "graphs", "profile", "env_throughput"]
    sections = {"correctness": correctness, "neighbor_query": lambda: neighbor_query(args.quick),
                "full_step": lambda: full_step(args.quick), "graphs": graphs, "profile": profile,
                "env_throughput": lambda: env_throughput(args.quick)}
    for name in chosen:  # in the order asked for
        sections[name]()
    with open(os.path.join(args.out, "gpu_suite.json"), "w") as f:
        json.dump(RESULTS, f, indent=2, default=str)


if __name__ == "__main__":
    main()
