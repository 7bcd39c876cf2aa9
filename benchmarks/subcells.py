"""Experiment: do cells of r/2 (5^D offsets) pay against cells of r (3^D)?

Fewer candidates per query (the searched volume falls from 27 r^3 to 15.6 r^3 in 3D, 9 r^2 to
6.25 r^2 in 2D) against more cell runs to visit (125 or 25 instead of 27 or 9). The engine's grid
has no option for it: this script patches :class:`rdpe_torch.spatial.Grid` for a second simulation
of the same scene (covering with half the cell, offsets -2..2 per axis, twice the served radius;
every kernel reads the offsets from the grid), steps both, interleaved, and prints ms per step and
the largest position difference after the same steps (rounding only: the sums' order changes).

    python benchmarks/subcells.py --device cpu --scenes particle_life:20000 boids:20000 --threads 1

Until 2026-12-22 the patch was made on the class, so the plain simulation was searched 5^D cells of r
too (the kernels read the offsets at every step): its figures (CPU: particle life 20k 462 vs 458
ms/step, boids 20k 93 vs 168; H100: 28.5 vs 8.0 and 2.9 vs 1.2) compared two ways of searching 5^D
cells, not r against r/2. Now only the grids built after the patch are searched two cells out.
"""

from __future__ import annotations

import argparse
import itertools
import time

import torch

import rdpe_torch as rt
from rdpe_torch.constants import constant
from rdpe_torch.spatial import grid as grid_module


def patch_half_cells() -> None:
    """From now on grids are built with half cells and searched two cells out (see the docstring)."""
    cls = grid_module.Grid
    covering, max_radius = cls.covering.__func__, cls.max_radius.fget

    whole_offsets = cls.offsets

    def half_covering(klass, radius, lower, upper, *, periodic=False, cell_size=None, dim=None):
        grid = covering(klass, radius / 2, lower, upper, periodic=periodic,
                        cell_size=None if cell_size is None else cell_size / 2, dim=dim)
        object.__setattr__(grid, "_half", True)  # only the grids built from now on are searched two cells out
        return grid

    def offsets(self, device=None):
        if not getattr(self, "_half", False):
            return whole_offsets(self, device)
        rows = [tuple(reversed(c)) for c in itertools.product(*[range(-2, 3)] * self.dim)]
        return constant(rows, torch.int64, device)

    cls.covering = classmethod(half_covering)
    cls.offsets = offsets
    cls.max_radius = property(lambda self: (2 if getattr(self, "_half", False) else 1) * max_radius(self))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scenes", nargs="+", default=["particle_life:20000", "boids:20000"])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rt.set_threads(args.threads)
    specs = [(s.split(":")[0], int(s.split(":")[1])) for s in args.scenes]
    plain = [rt.make(name, n, seed=1, device=args.device) for name, n in specs]
    patch_half_cells()
    halved = [rt.make(name, n, seed=1, device=args.device) for name, n in specs]

    def timed(sim) -> float:
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        sim.run(args.steps)
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()
        return (time.perf_counter() - t) / args.steps * 1e3

    for (name, n), a, b in zip(specs, plain, halved):
        a.run(args.steps), b.run(args.steps)  # warm-up: kernels, capacities
        ta, tb = [], []
        for _ in range(args.repeats):
            ta.append(timed(a))
            tb.append(timed(b))
        diff = float((a.state.pos - b.state.pos).abs().max())
        print(f"{name} {n:,} on {args.device} ({a.backend.name}; cells {a.program.hashing.grid.shape} vs "
              f"{b.program.hashing.grid.shape}): cells of r {sorted(ta)[len(ta) // 2]:.3f} ms/step, cells of r/2 "
              f"{sorted(tb)[len(tb) // 2]:.3f} ms/step; max |dpos| {diff:.1e} after the same steps", flush=True)


if __name__ == "__main__":
    main()
