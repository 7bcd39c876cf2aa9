"""SimModule: gradients (gradcheck in float64), hard cases, long horizons, recovery, compile."""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from scene_helpers import scene

gen = torch.Generator().manual_seed(7)


def tiny(n=6, dim=2):
    pos = torch.rand(1, n, dim, generator=gen, dtype=torch.float64) * 0.3 + 0.1
    vel = (torch.rand(1, n, dim, generator=gen, dtype=torch.float64) - 0.5) * 0.4
    return pos, vel


# Gradcheck of every differentiable rule lives in the rule contract (tests/test_rule_contract.py):
# each rule's example names its learnable parameters.


def test_gradients_finite_on_hard_cases():
    n = 40
    pos = torch.zeros(1, n, 2, dtype=torch.float64)
    pos[0, n // 2:] = 0.1  # half coincident at 0, half exactly at the cutoff distance 0.1 from them
    sim = scene([R.Separate(radius=0.1, strength=1.0), R.Cohere(radius=0.1, strength=1.0), R.Align(radius=0.1),
                 R.LennardJones(epsilon=0.01, sigma=0.02, cutoff=0.1), R.Collide(radius=0.1)], pos,
                torch.zeros_like(pos), bounds=1.0)
    module = rt.SimModule(sim, ["Separate.strength", "Cohere.strength", "LennardJones.epsilon"])
    start = sim.state.replace(pos=pos.clone().requires_grad_(True))
    out = module(start, steps=3)
    (out.pos.square().sum() + out.vel.square().sum()).backward()
    assert torch.isfinite(start.pos.grad).all()
    assert all(torch.isfinite(p.grad).all() for p in module.parameters())


def test_detach_and_checkpoint_keep_the_forward_and_checkpoint_keeps_the_gradient():
    pos, vel = tiny(20)
    sim = scene([R.Separate(radius=0.2, strength=1.0), R.Cohere(radius=0.3, smooth=True), R.Drag(k=0.5),
                 R.BounceWalls()], pos, vel, bounds=1.0, dt=0.02)
    results = {}
    for name, kw in [("full", {}), ("checkpoint", {"checkpoint_every": 3}), ("detach", {"detach_every": 4})]:
        module = rt.SimModule(sim, ["Separate.strength", "Cohere.strength"], **kw)
        out, traj = module(steps=10, trajectory=True, every=2)
        out.pos.square().sum().backward()
        results[name] = (out.pos.detach(), traj["pos"].detach(), [p.grad.clone() for p in module.parameters()])
    full, ckpt, det = results["full"], results["checkpoint"], results["detach"]
    assert torch.equal(full[0], ckpt[0]) and torch.equal(full[0], det[0])
    assert full[1].shape == (6, 1, 20, 2) and torch.equal(full[1], ckpt[1])
    for a, b in zip(full[2], ckpt[2]):
        assert torch.allclose(a, b, atol=1e-12)
    assert any(not torch.allclose(a, b) for a, b in zip(full[2], det[2]))  # truncated: a different gradient


def test_overflow_inside_forward_grows_capacity_and_redoes_the_pass():
    sim = rt.make("boids", 300, seed=1, dtype=torch.float64, neighbor_method="padded")  # capped [N, K] lists
    assert sim.backend.name == "torch-dense"
    module = rt.SimModule(sim, ["Separate.strength"])
    from rdpe_torch.spatial import NeighborCapacity

    module._capacity = NeighborCapacity(2, 2)
    out = module(steps=3)
    reference = rt.make("boids", 300, seed=1, dtype=torch.float64)
    reference.run(3)
    assert module._capacity.neighbors > 2
    assert torch.allclose(out.pos, reference.state.pos, atol=1e-12)


def test_per_world_parameters_and_bad_keys():
    sim = rt.Simulation(10, [R.Gravity(g=1.0)], num_worlds=3, dtype=torch.float64)
    module = rt.SimModule(sim, {"Gravity.g": torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)}, per_world=True)
    assert module.params["Gravity__g"].shape == (3,)
    out = module(steps=1)
    assert torch.allclose(out.vel[:, 0, 1] / sim.dt, -torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="no parameter 'strength'"):
        rt.SimModule(sim, ["Gravity.strength"])
    with pytest.raises(ValueError, match="'Rule.parameter'"):
        rt.SimModule(sim, ["gravity"])


def test_short_parameter_recovery_converges():
    """Recover Separate/Cohere/Align strengths from observed short windows (seeded, quick)."""
    true = {"Separate.strength": 1.5, "Cohere.strength": 0.8, "Align.strength": 1.2}

    def flock(values):
        return rt.Simulation(80, [R.Separate(radius=0.1, strength=values["Separate.strength"]),
                                  R.Cohere(radius=0.25, strength=values["Cohere.strength"], smooth=True),
                                  R.Align(radius=0.2, strength=values["Align.strength"], smooth=True),
                                  R.BounceWalls()],
                             dim=2, bounds=0.5, spawn=rt.Spawn(speed=(0.1, 0.3)), dt=0.05, dtype=torch.float64, seed=3)

    observed = flock(true)
    frames = observed.trajectory(20, fields=("pos", "vel"))
    sim = flock({k: 1.0 for k in true})
    module = rt.SimModule(sim, list(true))
    opt = torch.optim.Adam(module.parameters(), lr=0.05)
    for _ in range(80):
        opt.zero_grad()
        loss = 0.0
        for t0 in (0, 10):
            start = sim.state.replace(pos=frames["pos"][t0], vel=frames["vel"][t0], step=sim.state.step + t0)
            out = module(start, steps=5)
            loss = loss + (out.pos - frames["pos"][t0 + 5]).square().mean()
        loss.backward()
        opt.step()
    got = {k: module.params[k.replace(".", "__")].item() for k in true}
    assert all(abs(got[k] - v) < 0.1 * v for k, v in true.items()), got


def test_compiled_step_matches_eager_fullgraph():
    """fullgraph=True: the fixed-capacity step has no graph break (about 30 s of compilation on CPU)."""
    sim = rt.Simulation(200, [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15), R.Align(radius=0.1),
                              R.Drag(k=1.0), R.SpeedLimit(min=0.2, max=1.5), R.BounceWalls()],
                        bounds=0.8, spawn=rt.Spawn(speed=(0.2, 0.6)), seed=0)
    eager = rt.SimModule(sim, ["Cohere.strength"])
    compiled = rt.SimModule(sim, ["Cohere.strength"], compile=True)
    a, b = eager(steps=3), compiled(steps=3)
    assert torch.allclose(a.pos, b.pos, atol=1e-6)
