"""The scenes whose SimModule gradients are compared across devices (tests/test_cuda.py, the GPU suite)."""

from __future__ import annotations

import torch

import rdpe_torch as rt
from rdpe_torch import rules as R

SCENES = ("boids", "lennard_jones", "particle_life")


def training_gradients(scene: str, device: str, dtype: torch.dtype) -> tuple[float, dict, str]:
    """(loss, {param: float64 gradient on the CPU}, backend name) of 20 steps of ``scene`` with
    learned per-world parameters, the loss the mean squared final position."""
    if scene == "boids":  # the README's training scene: 400 boids x 2 worlds
        sim = rt.Simulation(400, [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15),
                                  R.Align(radius=0.1, strength=2.0), R.Drag(k=1.0), R.SpeedLimit(min=0.2, max=1.5),
                                  R.BounceWalls()],
                            num_worlds=2, bounds=0.8 * (400 / 5000) ** (1 / 3), spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.6)),
                            seed=0, device=device, dtype=dtype)
        learn = ["Separate.strength", "Cohere.strength", "Align.strength"]
    elif scene == "lennard_jones":
        sim = rt.make("molecular_soup", 500, num_worlds=2, seed=1, device=device, dtype=dtype, dt=0.002)
        learn = ["LennardJones.epsilon", "LennardJones.sigma"]
    elif scene == "particle_life":
        sim = rt.make("particle_life", 600, num_worlds=2, seed=2, device=device, dtype=dtype)
        learn = ["InteractionMatrix.core_strength", "Drag.k"]
    else:
        raise KeyError(scene)
    module = rt.SimModule(sim, learn, per_world=True)
    loss = (module(steps=20).pos ** 2).mean()
    loss.backward()
    return float(loss), {k: p.grad.detach().cpu().to(torch.float64) for k, p in module.params.items()}, sim.backend.name
