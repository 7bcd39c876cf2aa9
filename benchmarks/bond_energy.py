"""Energy drift of the undamped springs (BondSprings, ChainSprings, RadialSprings) with velocity
Verlet against semi-implicit Euler, as for Lennard-Jones in the speed/error benchmark.

Scenes: a rope (a chain of 40, rest 0.04, k = 2000), a cloth (10 x 10 with diagonals, k = 1500,
``max_stretch`` 1.3) and a soft wheel (hub + 32, k = 300 / 600, the hub reacting), no gravity or
damping, float64, started from the rest layout jittered by 0.1 of the bond length with random
velocities. The drift is ``max_t |E(t) - E(0)| / E(0)`` sampled every 100 steps.

    python benchmarks/bond_energy.py --steps 10000 --out benchmarks/results
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch

import rdpe_torch as rt
from rdpe_torch import rules as R


def _scene(name: str, integrator: str, dt: float) -> rt.Simulation:
    gen = torch.Generator().manual_seed(0)
    if name == "rope":
        n, rest = 40, 0.04
        x = torch.stack([torch.arange(n, dtype=torch.float64) * rest - 0.8, torch.zeros(n, dtype=torch.float64)], -1)
        rules = [R.ChainSprings(stiffness=2000.0, rest_length=rest, max_stretch=1.5)]
        extra, chans = {}, {}
    elif name == "cloth":
        rows = cols = 10
        n, rest = rows * cols, 0.1
        r, c = torch.arange(n) // cols, torch.arange(n) % cols
        x = torch.stack([c.double() * rest - 0.45, r.double() * rest - 0.45], -1)
        bonds = R.grid_bonds(rows, cols, diagonal=True)
        extra = {"bonds": bonds[None], "rest": R.bond_lengths(x, bonds)[None]}
        chans = {"bonds": rt.Channel("int", 8, default=-1), "rest": 8}
        rules = [R.BondSprings(stiffness=1500.0, rest="rest", max_stretch=1.3)]
    else:
        ring, radius = 32, 0.3
        n = ring + 1
        angle = torch.arange(ring, dtype=torch.float64) * 2 * math.pi / ring
        x = torch.cat([torch.zeros(1, 2, dtype=torch.float64), torch.stack([torch.cos(angle), torch.sin(angle)], -1) * radius])
        rest = 2 * radius * math.sin(math.pi / ring)
        rules = [R.RadialSprings(hub_stiffness=300.0, ring_stiffness=600.0, hub_length=radius, ring_length=rest,
                                 hub_reaction=True)]
        extra, chans = {}, {}
    x = x + torch.randn(x.shape, generator=gen, dtype=torch.float64) * 0.004
    v = torch.randn(x.shape, generator=gen, dtype=torch.float64) * 0.05
    fields = {"pos": x[None], "vel": v[None], **extra}
    return rt.Simulation(x.shape[0], rules, dim=2, bounds=5.0, spawn=lambda ctx: fields, dt=dt, dtype=torch.float64,
                         integrator=integrator, channels=chans)


def measure(name: str, integrator: str, steps: int, dt: float) -> dict:
    sim = _scene(name, integrator, dt)
    e0 = float(sim.energy()["total"])
    worst = 0.0
    start = time.perf_counter()
    for _ in range(steps // 100):
        sim.run(100)
        worst = max(worst, abs(float(sim.energy()["total"]) - e0))
    seconds = time.perf_counter() - start
    return {"scene": name, "integrator": integrator, "steps": steps, "dt": dt, "energy": e0,
            "relative_drift": worst / e0, "seconds": seconds}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10000)
    parser.add_argument("--dt", type=float, default=1 / 240)
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = [measure(s, i, args.steps, args.dt) for s in ("rope", "cloth", "soft_body") for i in ("verlet", "euler")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bond_energy.json").write_text(json.dumps(rows, indent=2))
    lines = ["| scene | integrator | steps | dt | max relative energy error |", "|---|---|---|---|---|"]
    lines += [f"| {r['scene']} | {r['integrator']} | {r['steps']} | {r['dt']:.5f} | {r['relative_drift']:.1e} |" for r in rows]
    (out / "bond_energy.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
