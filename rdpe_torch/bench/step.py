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
    """Seconds per step spent in the neighbor search and in the rest (rules and integration)."""
    sync = (lambda: torch.cuda.synchronize()) if sim.device.type == "cuda" else (lambda: None)
    search = 0.0
    if sim.search is not None:
        t, _ = time_call(lambda: sim.geometry(sim.state), repeats=repeats, device=sim.device)
        search = t.median
    sync()
    total, _ = time_call(sim.step, repeats=repeats, device=sim.device)
    return {"step": total.median, "search": search, "rules_and_integration": max(total.median - search, 0.0)}


def run(workloads, device: str = "cpu", repeats: int = 3):
    rows = []
    for name, n, note in workloads:
        sim = make(name, n, device=device)
        sim.run(2)  # warm-up: allocation of the neighbor capacity
        parts = breakdown(sim, repeats)
        k = sim.search.capacity.neighbors if sim.search is not None and sim.search.capacity else 0
        row = {"preset": name, "n": n, "note": note, **parts, "neighbor_width": k,
               "particle_steps_per_s": n / parts["step"]}
        rows.append(row)
        print(f"{name} n={n}: {parts['step'] * 1e3:.1f} ms/step (search {parts['search'] * 1e3:.1f} ms), "
              f"{row['particle_steps_per_s']:,.0f} particle-steps/s", flush=True)
    machine = machine_description(device)
    header = ["scene", "particles", "ms/step", "search ms", "rules + integration ms", "K", "particle-steps/s"]
    table = [[r["preset"], f"{r['n']:,}", f"{r['step'] * 1e3:.1f}", f"{r['search'] * 1e3:.1f}",
              f"{r['rules_and_integration'] * 1e3:.1f}", r["neighbor_width"], f"{r['particle_steps_per_s']:,.0f}"]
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
