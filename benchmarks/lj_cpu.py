"""CPU Lennard-Jones NVE against JAX-MD, one thread each, timed in one run.

Workload (the issue's): 864 atoms on an fcc lattice (6 x 6 x 6 cells of 4), density 0.8442
sigma^-3, cutoff 2.5 sigma, float64, velocity Verlet at dt 0.005, a periodic cube. Ours: a
:class:`rdpe_torch.Simulation` with ``LennardJones`` and ``WrapWalls``; its lists are rebuilt
every step (no Verlet skin). JAX-MD (if ``--jax-python`` names an interpreter with jax-md):
``energy.lennard_jones_neighbor_list`` (skin ``dr_threshold`` 0.3, its default smoothing from
r_onset 2.0 to 2.5) with ``simulate.nve``, the step and the list update in one ``jax.jit``.

The two sides alternate in blocks of ``--steps`` steps (JAX-MD in a child process driven line by
line), so the load of a shared machine falls on both alike; each figure is the median over
blocks after a warm-up block (JAX's compilation included in the warm-up).

Energy: each side's total E/N after every block; the drift is the least-squares slope of E/N
against time over the timed blocks (per tau). ``--mode force_shift`` makes our potential's force
continuous at the cutoff as JAX-MD's smoothed one is (``shift``, the default and the timing's
convention, jumps in force there, which shows as energy noise).

``--skin 0 0.3`` times ours with each Verlet skin (``Simulation(skin=...)``: the cell table kept
until an atom moved half the skin), alternating in the same blocks; for each: ms per step, how
many steps built a table, and where a step's pair work goes (one table build, one evaluation of
the LJ term on it; medians of 20).

Run: ``python benchmarks/lj_cpu.py [--jax-python /path/to/python] [--blocks 7] [--steps 50] [--mode shift]
[--skin 0 0.3]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

DENSITY, CELLS, CUTOFF, DT = 0.8442, 6, 2.5, 0.005

_JAX_CHILD = r"""
import os, sys, time
import numpy as onp
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from jax_md import energy, simulate, space
cells, density, cutoff, dt = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), float(sys.argv[4])
a = (4.0 / density) ** (1.0 / 3.0)
basis = onp.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
grid = onp.stack(onp.meshgrid(*[onp.arange(cells)] * 3, indexing="ij"), -1).reshape(-1, 1, 3)
R = jnp.asarray(((grid + basis) * a).reshape(-1, 3), dtype=jnp.float64)
box = cells * a
displacement, shift = space.periodic(box)
neighbor_fn, energy_fn = energy.lennard_jones_neighbor_list(displacement, box, r_cutoff=cutoff, dr_threshold=0.3)
init_fn, apply_fn = simulate.nve(energy_fn, shift, dt=dt)
nbrs = neighbor_fn.allocate(R)
state = init_fn(jax.random.PRNGKey(0), R, kT=0.722, neighbor=nbrs)

@jax.jit
def step(state, nbrs):
    state = apply_fn(state, neighbor=nbrs)
    return state, nbrs.update(state.position)

print("ready", R.shape[0], flush=True)
for line in sys.stdin:
    n = int(line)
    state, nbrs = step(state, nbrs)
    state.position.block_until_ready()
    t = time.perf_counter()
    for _ in range(n):
        state, nbrs = step(state, nbrs)
    state.position.block_until_ready()
    ms = (time.perf_counter() - t) / n * 1e3
    kinetic = 0.5 * float((state.momentum ** 2 / state.mass).sum()) if hasattr(state, "momentum") else \
        0.5 * float((state.velocity ** 2).sum())
    total = (float(energy_fn(state.position, neighbor=nbrs)) + kinetic) / R.shape[0]
    print(f"{ms} {bool(nbrs.did_buffer_overflow)} {total!r}", flush=True)
"""


def fcc(cells: int, density: float):
    import torch  # noqa: PLC0415

    a = (4.0 / density) ** (1.0 / 3.0)
    basis = torch.tensor([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]], dtype=torch.float64)
    grid = torch.stack(torch.meshgrid(*[torch.arange(cells, dtype=torch.float64)] * 3, indexing="ij"), -1)
    return ((grid.reshape(-1, 1, 3) + basis) * a).reshape(-1, 3), cells * a


def drift(energies: list[float], block_tau: float) -> float:
    """The least-squares slope of E/N against time (one value per block, ``block_tau`` apart)."""
    t = [k * block_tau for k in range(len(energies))]
    tm, em = sum(t) / len(t), sum(energies) / len(energies)
    den = sum((x - tm) ** 2 for x in t)
    return sum((x - tm) * (e - em) for x, e in zip(t, energies)) / den if den else float("nan")


def ours(mode: str = "shift", skin: float = 0.0):
    import torch  # noqa: PLC0415

    import rdpe_torch as rt  # noqa: PLC0415
    from rdpe_torch import rules as R  # noqa: PLC0415

    pos, side = fcc(CELLS, DENSITY)
    n = pos.shape[0]
    sim = rt.Simulation(n, [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=CUTOFF, mode=mode), R.WrapWalls()],
                        bounds=(0.0, side), dt=DT, integrator="verlet", dtype=torch.float64, seed=0, skin=skin)
    gen = torch.Generator().manual_seed(0)
    vel = torch.randn(n, 3, generator=gen, dtype=torch.float64) * 0.722 ** 0.5
    vel -= vel.mean(0)
    sim.set_state(sim.state.replace(pos=pos[None].clone(), vel=vel[None]))
    return sim


def pair_breakdown(sim, repeats: int = 20) -> dict[str, float]:
    """ms of one cell-table build (the cache of recent tables cleared first) and of one evaluation of
    the step's pair terms on a table, at the current state (medians of ``repeats``): just built
    (``pairs_ms``) and kept until an atom moved half the skin (``pairs_kept_ms``: the kernel's
    cell test widened by that much)."""
    import dataclasses  # noqa: PLC0415

    from rdpe_torch.spatial import cells  # noqa: PLC0415

    program, state = sim.program, sim.state

    def build():
        cells._recent_tables.clear()
        return program.hashing.build(state.pos, state.alive)

    def median_ms(fn) -> float:
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t) * 1e3)
        return statistics.median(times)

    table = build()
    kept = dataclasses.replace(table, margin=sim.search.skin / 2)
    terms = program.conservative_terms
    return {"hash_ms": median_ms(build),
            "pairs_ms": median_ms(lambda: sim.backend.evaluate(terms, table, state, sim.inputs, program.neighbors)),
            "pairs_kept_ms": median_ms(lambda: sim.backend.evaluate(terms, kept, state, sim.inputs, program.neighbors)),
            "grid": list(program.hashing.grid.shape)}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jax-python", default=None, help="an interpreter with jax-md 0.2.29 (default: ours only)")
    parser.add_argument("--blocks", type=int, default=7)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--out", default=None, help="write the figures as JSON here")
    parser.add_argument("--mode", default="shift", choices=("none", "shift", "force_shift"),
                        help="our LennardJones cutoff mode (force_shift is the closest to JAX-MD's smoothed LJ)")
    parser.add_argument("--edges", action="store_true",
                        help="also time ours on torch edge lists (the CPU path before the C pair kernel), alternating")
    parser.add_argument("--skin", type=float, nargs="+", default=[0.0],
                        help="Verlet skins (sigma) to time ours with, alternating (the first is the headline figure)")
    args = parser.parse_args(argv)

    import torch  # noqa: PLC0415

    from rdpe_torch.spatial import cpu_loop  # noqa: PLC0415
    from rdpe_torch.threads import set_threads  # noqa: PLC0415

    set_threads(1)
    torch.set_num_threads(1)
    skins = {skin: ours(args.mode, skin) for skin in args.skin}
    sim = skins[args.skin[0]]
    edges = None
    if args.edges:
        from rdpe_torch.pairwise import c_program  # noqa: PLC0415

        with c_program.disabled():
            edges = ours(args.mode)
    child = None
    if args.jax_python:
        env = dict(os.environ, XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
                   OMP_NUM_THREADS="1", JAX_PLATFORMS="cpu")
        child = subprocess.Popen([args.jax_python, "-c", _JAX_CHILD, str(CELLS), str(DENSITY), str(CUTOFF), str(DT)],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        print("jax-md:", child.stdout.readline().strip(), flush=True)

    jax_energy: list[float] = []
    our_energy: list[float] = []

    def block_ours(which=None) -> float:
        which = sim if which is None else which
        t = time.perf_counter()
        which.run(args.steps)
        ms = (time.perf_counter() - t) / args.steps * 1e3
        if which is sim:
            our_energy.append(total_energy() / sim.num_particles)
        return ms

    def block_jax() -> tuple[float, bool]:
        child.stdin.write(f"{args.steps}\n")
        child.stdin.flush()
        ms, overflow, energy = child.stdout.readline().split()
        jax_energy.append(float(energy))
        return float(ms), overflow == "True"

    def total_energy() -> float:
        return float(sim.energy()["total"].sum())

    energy0 = total_energy()
    block_ours()  # warm-up
    for other in list(skins.values())[1:]:
        block_ours(other)
    if edges is not None:
        block_ours(edges)
    if child:
        block_jax()
    mine, theirs, on_edges, overflowed = [], [], [], False
    by_skin: dict[float, list[float]] = {skin: [] for skin in args.skin}
    counted = {skin: (s.search.tables.builds, s.search.tables.reuses) for skin, s in skins.items()}
    for _ in range(args.blocks):
        mine.append(block_ours())
        by_skin[args.skin[0]].append(mine[-1])
        for skin, other in list(skins.items())[1:]:
            by_skin[skin].append(block_ours(other))
        if edges is not None:
            on_edges.append(block_ours(edges))
        if child:
            ms, over = block_jax()
            theirs.append(ms)
            overflowed |= over
    energy1 = total_energy()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    block_tau = args.steps * DT
    result = {"atoms": sim.num_particles, "ours_ms_per_step": statistics.median(mine), "cpu_loop": cpu_loop.status(),
              "backend": sim.backend.name, "load_1min": load, "blocks": args.blocks, "steps_per_block": args.steps,
              "energy_start": energy0, "energy_end": energy1, "mode": args.mode,
              "ours_drift_per_particle_per_tau": drift(our_energy[1:], block_tau)}
    line = (f"LJ {sim.num_particles} atoms fcc, float64, 1 thread: ours ({args.mode}, {sim.backend.name}) "
            f"{result['ours_ms_per_step']:.2f} ms/step, E/N drift {result['ours_drift_per_particle_per_tau']:+.1e}/tau")
    if edges is not None:
        result["ours_on_edges_ms_per_step"] = statistics.median(on_edges)
        line += f", ours on {edges.backend.name} {result['ours_on_edges_ms_per_step']:.2f} ms/step"
    if child:
        result["jax_md_ms_per_step"] = statistics.median(theirs)
        result["jax_md_overflow"] = overflowed
        result["ratio"] = result["ours_ms_per_step"] / result["jax_md_ms_per_step"]
        result["jax_md_drift_per_particle_per_tau"] = drift(jax_energy[1:], block_tau)
        line += (f", JAX-MD {result['jax_md_ms_per_step']:.2f} ms/step ({result['ratio']:.2f}x), E/N drift "
                 f"{result['jax_md_drift_per_particle_per_tau']:+.1e}/tau")
        child.stdin.close()
        child.wait(timeout=60)
    if len(args.skin) > 1 or args.skin[0] > 0:
        result["skins"] = {}
        for skin, other in skins.items():
            builds = other.search.tables.builds - counted[skin][0]
            reuses = other.search.tables.reuses - counted[skin][1]
            row = {"ms_per_step": statistics.median(by_skin[skin]), "tables_built": builds,
                   "tables_reused": reuses, **pair_breakdown(other)}
            result["skins"][str(skin)] = row
            built = f"{builds}/{builds + reuses} tables built" if skin > 0 else "a table every step"
            line += (f"\n  skin {skin}: {row['ms_per_step']:.2f} ms/step, {built}, cells {row['grid']}: one table "
                     f"{row['hash_ms']:.2f} ms, the LJ term on it {row['pairs_ms']:.2f} ms (kept to half the skin "
                     f"{row['pairs_kept_ms']:.2f} ms)")
    print(line + f"\n(load {load:.1f}; compiled loop: {result['cpu_loop']})")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
