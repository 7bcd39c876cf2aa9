"""Recover boid rule weights from an observed trajectory by gradient descent.

A flock is simulated with known Separate/Cohere/Align strengths; a second flock with wrong
strengths is wrapped in a SimModule whose strengths are nn.Parameters; from observed states,
short windows of steps are predicted and the position error is minimized with Adam.
(Cohere and Align use their smooth variants, whose forces fade in and out continuously, so
the loss is differentiable in the parameters.)

Run: python examples/fit_boid_weights.py [--smoke]
"""

import argparse

import torch

import rdpe_torch as rt
from rdpe_torch import rules as R

TRUE = {"Separate.strength": 1.5, "Cohere.strength": 0.8, "Align.strength": 1.2}


def flock(strengths: dict) -> rt.Simulation:
    return rt.Simulation(
        120,
        [R.Separate(radius=0.1, strength=strengths["Separate.strength"]),
         R.Cohere(radius=0.25, strength=strengths["Cohere.strength"], smooth=True),
         R.Align(radius=0.2, strength=strengths["Align.strength"], smooth=True),
         R.BounceWalls()],
        dim=2, bounds=0.5, spawn=rt.Spawn(speed=(0.1, 0.3)), dt=0.05, dtype=torch.float64, seed=3,
    )


def main(iterations: int) -> None:
    observed = flock(TRUE).trajectory(40, fields=("pos", "vel"))
    sim = flock({k: 1.0 for k in TRUE})
    module = rt.SimModule(sim, list(TRUE))
    opt = torch.optim.Adam(module.parameters(), lr=0.05)
    window, starts = 5, range(0, 35, 5)
    for it in range(iterations):
        opt.zero_grad()
        loss = 0.0
        for t0 in starts:
            start = sim.state.replace(pos=observed["pos"][t0], vel=observed["vel"][t0], step=sim.state.step + t0)
            pred = module(start, steps=window)
            loss = loss + (pred.pos - observed["pos"][t0 + window]).square().mean()
        loss.backward()
        opt.step()
        if it % 20 == 0 or it == iterations - 1:
            print(f"iteration {it:3d}  loss {loss.item():.3e}")
    print(f"{'parameter':<20} {'true':>6} {'recovered':>10}")
    for key, value in TRUE.items():
        print(f"{key:<20} {value:>6.3f} {module.params[key.replace('.', '__')].item():>10.3f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true")
    main(3 if parser.parse_args().smoke else 150)
