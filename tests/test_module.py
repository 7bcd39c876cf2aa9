"""SimModule: gradients (gradcheck in float64), hard cases, long horizons, recovery, compile."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import rdpe_torch as rt
from rdpe_torch import rules as R
from scene_helpers import scene

gen = torch.Generator().manual_seed(7)


def tiny(n=6, dim=2):
    pos = torch.rand(1, n, dim, generator=gen, dtype=torch.float64) * 0.3 + 0.1
    vel = (torch.rand(1, n, dim, generator=gen, dtype=torch.float64) - 0.5) * 0.4
    return pos, vel


class PairMLP(nn.Module):
    def __init__(self, width):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, 8), nn.Tanh(), nn.Linear(8, 1))

    def forward(self, x):
        return self.net(x)


P = (0.2, 0.25)
DIFFERENTIABLE = [
    ("Gravity.g", lambda: R.Gravity(g=1.0)),
    ("Drag.k", lambda: R.Drag(k=1.0)),
    ("Acceleration.a", lambda: R.Acceleration(a=(0.5, -0.2))),
    ("SpeedLimit.max", lambda: R.SpeedLimit(min=0.0, max=10.0)),
    ("AttractTo.strength", lambda: R.AttractTo(point=P, strength=1.0)),
    ("RepelFrom.strength", lambda: R.RepelFrom(point=P, strength=1.0, radius=2.0)),
    ("PointGravity.strength", lambda: R.PointGravity(point=P, strength=0.1, softening=0.1)),
    ("Spring.stiffness", lambda: R.Spring(anchor=P, stiffness=2.0, damping=0.3)),
    ("Radial.strength", lambda: R.Radial(point=P, strength=0.5, radius=2.0, falloff="smooth")),
    ("Vortex.strength", lambda: R.Vortex(center=P, strength=0.5)),
    ("Orbit.strength", lambda: R.Orbit(center=P, strength=0.5)),
    ("Pulse.strength", lambda: R.Pulse(point=P, strength=0.5, frequency=1.0)),
    ("Oscillate.amplitude", lambda: R.Oscillate(axis=(1.0, 0.0), amplitude=0.5, frequency=1.0, spatial_scale=1.0)),
    ("Seek.max_speed", lambda: R.Seek(target=P, max_speed=0.5, max_force=100.0)),
    ("Arrive.max_speed", lambda: R.Arrive(target=P, max_speed=0.5, max_force=100.0, slowing_radius=2.0)),
    ("Wander.strength", lambda: R.Wander(strength=0.5, frequency=1.0)),
    ("Turbulence.strength", lambda: R.Turbulence(scale=2.0, strength=0.5)),
    ("Curl.strength", lambda: R.Curl(scale=2.0, strength=0.5)),
    ("Separate.strength", lambda: R.Separate(radius=0.3, strength=1.0)),
    ("Cohere.strength", lambda: R.Cohere(radius=0.3, strength=1.0, smooth=True)),
    ("Align.strength", lambda: R.Align(radius=0.3, strength=1.0, smooth=True)),
    ("Flock.cohesion", lambda: R.Flock(radius=0.3, separation=1.0, cohesion=1.0, alignment=1.0, smooth=True)),
    ("Avoid.strength", lambda: R.Avoid(radius=0.3, strength=1.0)),
    ("Collide.stiffness", lambda: R.Collide(radius=0.1, restitution=0.5, stiffness=10.0)),
    ("NBodyGravity.strength", lambda: R.NBodyGravity(strength=0.01, softening=0.05, radius=0.3, smooth=True)),
    ("LennardJones.epsilon", lambda: R.LennardJones(epsilon=0.01, sigma=0.02, cutoff=0.3, smooth=True)),
    ("Viscosity.strength", lambda: R.Viscosity(radius=0.3, strength=1.0)),
    ("Pressure.strength", lambda: R.Pressure(radius=0.3, strength=1.0, target_density=0.5)),
    ("Magnetism.strength", lambda: R.Magnetism(radius=0.3, strength=1.0)),
    ("InteractionMatrix.strength", lambda: R.InteractionMatrix(strength=[[0.5, -0.3], [0.2, 0.1]], radius=0.3)),
    ("LearnedPairForce", lambda: R.LearnedPairForce(PairMLP(R.pair_feature_size(2, 2)).double(), radius=0.3, num_types=2)),
]


@pytest.mark.parametrize("key,make", DIFFERENTIABLE, ids=[k for k, _ in DIFFERENTIABLE])
@pytest.mark.parametrize("integrator", ["euler", "verlet"])
def test_gradcheck_every_differentiable_rule(key, make, integrator):
    pos, vel = tiny()
    rule = make()
    learn = [] if "." not in key else [key]
    sim = scene([rule, R.BounceWalls()], pos, vel, types=[[0, 1, 0, 1, 1, 0]], bounds=1.0, dt=0.05, integrator=integrator)
    module = rt.SimModule(sim, learn)
    names = [name for name, _ in module.named_parameters()]

    def flat(p0, v0, *theta):
        start = sim.state.replace(pos=p0, vel=v0)
        out = torch.func.functional_call(module, dict(zip(names, theta)), (start,), {"steps": 2})
        return torch.cat([out.pos.reshape(-1), out.vel.reshape(-1)])

    inputs = (pos.clone().requires_grad_(True), vel.clone().requires_grad_(True))
    theta = tuple(p.detach().clone().requires_grad_(True) for p in module.parameters())
    assert torch.autograd.gradcheck(flat, inputs + theta, eps=1e-6, atol=1e-6, rtol=1e-4)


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
