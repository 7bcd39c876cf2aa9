"""A scene from rules, stepped and read back: particles flock in a box.

Run: python examples/standalone_scene.py [--smoke]
"""

import argparse

import torch

import rdpe_torch as rt
from rdpe_torch import rules as R


def main(steps: int) -> None:
    sim = rt.Simulation(
        num_particles=2000,
        rules=[
            R.Separate(radius=0.05, strength=3.0),
            R.Cohere(radius=0.15, strength=1.0),
            R.Align(radius=0.1, strength=2.0),
            R.Drag(k=1.0),
            R.SpeedLimit(min=0.2, max=1.5),
            R.BounceWalls(),
        ],
        num_worlds=2,
        bounds=0.8,
        spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)),
        seed=0,
    )
    sim.run(steps)
    state = sim.state
    heading = state.vel / state.vel.norm(dim=-1, keepdim=True)
    polarization = heading.mean(1).norm(dim=-1)  # 1 = all aligned, ~0 = random
    print(f"after {steps} steps: polarization per world {polarization.tolist()}")
    print(f"positions {tuple(state.pos.shape)} as numpy: {sim.numpy()['pos'].shape}")
    assert torch.isfinite(state.pos).all()


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true", help="a few steps only")
    args = parser.parse_args()
    main(5 if args.smoke else 300)
