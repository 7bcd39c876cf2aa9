"""Full-step benchmark: ms per step and particle-steps/s of preset scenes, with a profile of
where a step's time goes (neighbor search, rules, integration).

``--skin 0 0.02 0.05`` instead times the first scene (boids) with each Verlet skin
(``Simulation(skin=...)``), interleaved in rounds: ms per step, the share of steps that built a
cell table, and one table build against one evaluation of the pair terms on it.

Run: ``python -m rdpe_torch.bench.step [--quick] [--out DIR] [--device cpu] [--skin 0 0.05]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import torch

from ..presets import make
from ..spatial import cells
from .timing import machine_description, markdown_table, time_call, time_interleaved, write_report

WORKLOADS = [
    # (preset, particles, description)
    ("boids", 50_000, "rdpe bench_neighbors density: 50k in [-0.8, 0.8]^3"),
    ("particle_life", 20_000, "6 types, 2D periodic"),
    ("molecular_soup", 20_000, "Lennard-Jones"),
]
QUICK = [("boids", 5_000, "5k in [-0.8, 0.8]^3"), ("particle_life", 3_000, "2D"), ("molecular_soup", 3_000, "LJ")]


def breakdown(sim, repeats: int = 3) -> dict[str, float]:
    """Seconds per step and where they go: ``hash`` (Morton codes, sort, cell table), ``pairs``
    (every pair term of the scene through the simulation's backend: lists and sums, or the
    fused kernel) and ``rules_and_integration`` (the rest of the step). Parts are timed
    separately (each median of ``repeats``) and differenced, so they add up to the step only
    approximately."""
    state = sim.state
    step, _ = time_call(sim.step, repeats=repeats, device=sim.device)
    sim.set_state(state)
    parts = {"step": step.median}
    program = sim.program
    if program.hashing is None:
        return parts
    hashed, _ = time_call(lambda: program.hashing.build(state.pos, state.alive), repeats=repeats, device=sim.device)
    table = program.hashing.build(state.pos, state.alive)
    pairs, _ = time_call(lambda: sim.backend.evaluate(program.terms, table, state, sim.inputs, program.neighbors),
                         repeats=repeats, device=sim.device)
    parts["hash"] = hashed.median
    parts["pairs"] = pairs.median
    parts["rules_and_integration"] = max(step.median - hashed.median - pairs.median, 0.0)
    return parts


def compare_skins(name: str, n: int, skins, device: str = "cpu", rounds: int = 5, steps: int = 10) -> list[dict]:
    """One row per skin of ``name`` with ``n`` particles: ms per step (median over ``rounds`` of
    ``steps`` steps, the skins interleaved), tables built per step, and ms of one table build
    (the cache of recent tables cleared) and of the pair terms on it, just built (``pairs``) and
    kept until a particle moved half the skin (``pairs_kept``: the kernel's cell test widened by
    that much)."""
    sims = {skin: make(name, n, device=device, skin=skin) for skin in skins}
    for sim in sims.values():
        sim.run(2)  # warm-up: allocation of the neighbor capacity
    before = {skin: (sim.search.tables.builds, sim.search.tables.reuses) for skin, sim in sims.items()}
    timings, _ = time_interleaved({skin: (lambda sim=sim: sim.run(steps)) for skin, sim in sims.items()},
                                  repeats=rounds, warmup=0, device=device)
    rows = []
    for skin, sim in sims.items():
        program, state = sim.program, sim.state

        def build(program=program, state=state):
            cells._recent_tables.clear()
            return program.hashing.build(state.pos, state.alive)

        hashed, table = time_call(build, repeats=5, device=device)

        def pairs_on(table, sim=sim, program=program, state=state):
            return time_call(lambda: sim.backend.evaluate(program.terms, table, state, sim.inputs, program.neighbors),
                             repeats=5, device=device)[0]

        pairs = pairs_on(table)
        kept = pairs_on(dataclasses.replace(table, margin=skin / 2)) if skin > 0 else pairs
        built = sim.search.tables.builds - before[skin][0]
        reused = sim.search.tables.reuses - before[skin][1]
        rows.append({"preset": name, "n": n, "skin": skin, "step": timings[skin].median / steps,
                     "built_fraction": 1.0 if skin == 0 else built / max(built + reused, 1), "hash": hashed.median,
                     "pairs": pairs.median, "pairs_kept": kept.median, "grid": list(sim.search.grid.shape), "backend": sim.backend.name})
    return rows


def run(workloads, device: str = "cpu", repeats: int = 3):
    rows = []
    for name, n, note in workloads:
        sim = make(name, n, device=device)
        sim.run(2)  # warm-up: allocation of the neighbor capacity
        parts = breakdown(sim, repeats)
        row = {"preset": name, "n": n, "note": note, **parts, "backend": sim.backend.name,
               "particle_steps_per_s": n / parts["step"]}
        rows.append(row)
        print(f"{name} n={n}: " + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in parts.items())
              + f", {row['particle_steps_per_s']:,.0f} particle-steps/s", flush=True)
    machine = machine_description(device)
    ms = lambda r, key: f"{r[key] * 1e3:.1f}" if key in r else "–"  # noqa: E731
    header = ["scene", "particles", "backend", "ms/step", "hash ms", "pair terms ms", "rules + integration ms",
              "particle-steps/s"]
    table = [[r["preset"], f"{r['n']:,}", r["backend"], ms(r, "step"), ms(r, "hash"), ms(r, "pairs"),
              ms(r, "rules_and_integration"), f"{r['particle_steps_per_s']:,.0f}"]
             for r in rows]
    where = machine.get("gpu", machine["cpu"])
    md = f"Full step, exact neighbors, float32, {where}, torch {machine['torch']}. Median of {repeats} after warm-up.\n\n"
    return machine, rows, md + markdown_table(header, table)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--skin", type=float, nargs="+", default=None,
                        help="time the first scene with each of these Verlet skins instead (interleaved)")
    args = parser.parse_args(argv)
    if args.skin is not None:
        name, n, _ = (QUICK if args.quick else WORKLOADS)[0]
        for r in compare_skins(name, n, args.skin, args.device):
            print(f"{name} n={n} skin {r['skin']}: {r['step'] * 1e3:.1f} ms/step, tables built on "
                  f"{r['built_fraction']:.0%} of steps, cells {r['grid']}: one table {r['hash'] * 1e3:.1f} ms, "
                  f"pair terms on it {r['pairs'] * 1e3:.1f} ms (kept to half the skin {r['pairs_kept'] * 1e3:.1f} ms; "
                  f"{r['backend']})", flush=True)
        return
    machine, rows, md = run(QUICK if args.quick else WORKLOADS, args.device)
    path = write_report(args.out, f"step_{args.device}", machine, rows, md)
    print(md)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
