"""Full-step benchmark: ms per step and particle-steps/s of preset scenes, with a profile of
where a step's time goes (neighbor search, rules, integration).

Run: ``python -m rdpe_torch.bench.step [--quick] [--out DIR] [--device cpu]``.
"""

from __future__ import annotations

import argparse
import time

import torch

from ..presets import make
from .timing import machine_description, markdown_table, time_call, write_report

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
    args = parser.parse_args(argv)
    machine, rows, md = run(QUICK if args.quick else WORKLOADS, args.device)
    path = write_report(args.out, f"step_{args.device}", machine, rows, md)
    print(md)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
