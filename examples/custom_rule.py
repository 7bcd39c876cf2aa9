"""Custom rules as torch functions: a per-particle force field and a pair force.

Custom(fn) gets the step context (the snapshot state, the running velocity, dt, seeded
random numbers); NeighborCustom(fn, radius) gets the neighbors within the radius
(displacements x_j - x_i, distances, unit vectors, neighbor velocities, a mask) and returns
per-pair accelerations that the engine sums over neighbors.

Run: python examples/custom_rule.py [--smoke]
"""

import argparse

import torch

import rdpe_torch as rt
from rdpe_torch import rules as R


def swirl(ctx):
    """A rotating field around the y axis, stronger near the axis (returns an acceleration)."""
    x, z = ctx.state.pos[..., 0], ctx.state.pos[..., 2]
    r2 = x * x + z * z + 0.05
    return torch.stack([-z / r2, torch.zeros_like(x), x / r2], -1) * 0.3


def soft_springs(pairs):
    """Neighbors closer than 0.06 repel, farther ones (up to 0.12) attract: a soft lattice."""
    stretch = pairs.dist - 0.06
    return pairs.unit * (5.0 * stretch)[..., None]


def main(steps: int) -> None:
    sim = rt.Simulation(
        1500,
        [R.Custom(swirl), R.NeighborCustom(soft_springs, radius=0.12), R.Drag(k=2.0), R.BounceWalls()],
        bounds=1.0,
        spawn=rt.Spawn(rt.Sphere(radius=0.6)),
    )
    sim.run(steps)
    spread = sim.state.pos.std(dim=1).mean()
    print(f"after {steps} steps: mean spread {float(spread):.3f}, mean speed {float(sim.state.vel.norm(dim=-1).mean()):.3f}")
    assert torch.isfinite(sim.state.pos).all()


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true")
    main(5 if parser.parse_args().smoke else 300)
