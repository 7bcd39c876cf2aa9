"""The divergences from rdpe that were aligned with it (docs/rules.md, "The audit's 13"), each
against rdpe's formula from ``rules.rs``: Curl's scale, the noise amplitude, Spring's damping,
Friction below the ground, Chase/Evade's near guard, Sync's order, BounceWalls from outside."""

from __future__ import annotations

import math

import torch

import rdpe_torch as rt
from rdpe_torch import random as rnd
from rdpe_torch import rules as R
from rdpe_torch.rules.noise import NOISE_GAIN
from scene_helpers import delta_v

F64 = torch.float64


def test_u1_curl_magnitude_does_not_grow_with_scale():
    pos = (torch.rand(4000, 3, generator=torch.Generator().manual_seed(1), dtype=F64) - 0.5) * 2
    means = []
    for scale in (0.5, 2.0, 8.0):
        dv, _ = delta_v([R.Curl(scale=scale, strength=1.0)], pos)
        means.append(dv.norm(dim=-1).mean().item())
    assert max(means) / min(means) < 1.3, means  # rdpe: 3.40, 3.37, 3.33 at these scales
    assert all(abs(m - 3.39) / 3.39 < 0.15 for m in means), means


def test_u2_noise_amplitude_matches_rdpe_simplex():
    q = torch.rand(1, 200000, 3, generator=torch.Generator().manual_seed(2), dtype=F64) * 40
    std = (rnd.gradient_noise(q, torch.tensor([7])) * NOISE_GAIN[3]).std().item()
    assert abs(std - 0.372) < 0.01  # rdpe's noise3: 0.372
    pos = (torch.rand(4000, 3, generator=torch.Generator().manual_seed(3), dtype=F64) - 0.5)
    dv, _ = delta_v([R.Turbulence(scale=1.0, strength=1.0)], pos)
    assert abs(dv.norm(dim=-1).mean().item() - 0.61) < 0.08  # rdpe's Turbulence mean |a| about 0.61


def test_u3_spring_damping_reads_the_running_velocity():
    pos = torch.tensor([[0.5, 0.0, 0.0]], dtype=F64)
    vel = torch.tensor([[0.2, 0.0, 0.0]], dtype=F64)
    dt = 0.01
    _, sim = delta_v([R.Acceleration(a=(10.0, 0.0, 0.0)), R.Spring(anchor=(0.0, 0.0, 0.0), stiffness=2.0, damping=5.0)],
                     pos, vel, dt=dt)
    v1 = 0.2 + 10.0 * dt  # rdpe: p.velocity after Acceleration, then -p.velocity * damping
    expected = v1 + (2.0 * (0.0 - 0.5) - 5.0 * v1) * dt
    assert abs(sim.state.vel[0, 0, 0].item() - expected) < 1e-15


def test_u4_friction_grows_below_the_ground():
    pos = torch.tensor([[0.0, -0.15, 0.0], [0.0, 0.05, 0.0]], dtype=F64)
    vel = torch.tensor([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], dtype=F64)
    dt = 1 / 60
    _, sim = delta_v([R.Friction(ground_y=0.0, strength=3.0, threshold=0.1)], pos, vel, dt=dt)
    for i, h in enumerate((-0.15, 0.05)):
        rate = 3.0 * (1 - h / 0.1)  # rdpe's factor, above 1 below the ground
        assert abs(sim.state.vel[0, i, 0].item() - math.exp(-rate * dt)) < 1e-12


def test_u6_chase_and_evade_ignore_a_nearest_target_within_1e_3():
    pos = torch.tensor([[0.0, 0.0], [0.0005, 0.0], [0.1, 0.0]], dtype=F64)
    dv, _ = delta_v([R.Chase(self_type=0, target_type=1, radius=0.3, strength=2.0)], pos, types=[0, 1, 1])
    assert dv[0, 0].abs().max() == 0  # rdpe: the nearest target is at 5e-4 <= 1e-3: no steering
    pos[1, 0] = 0.002
    dv, _ = delta_v([R.Chase(self_type=0, target_type=1, radius=0.3, strength=2.0)], pos, types=[0, 1, 1])
    assert torch.allclose(dv[0, 0], torch.tensor([2.0, 0.0], dtype=F64))


def test_u7_sync_couples_after_the_natural_advance():
    phase = torch.tensor([1.0, 4.0], dtype=F64)
    field = rt.Field("light", 8)
    rules = [R.Sync(field="light", frequency=1.0, coupling=2.0, detection_threshold=0.1, emit_amount=0.0)]
    sim = rt.Simulation(2, rules, dim=2, fields=[field], channels={"phase": 0}, dtype=F64, dt=0.01,
                        spawn=lambda c: {"pos": torch.zeros(1, 2, 2, dtype=F64), "phase": phase[None]})
    sim.set_state(sim.state.replace(fields={"light": torch.full_like(sim.state.fields["light"], 0.3)}))
    sim.step()
    tau = 2 * math.pi
    advanced = phase + 1.0 * 0.01 * tau
    expected = advanced + 2.0 * torch.sin(advanced * 0.5) * 0.3 * 0.01 * tau  # rules.rs 4960-4970
    torch.testing.assert_close(sim.state.channels["phase"][0], expected, rtol=0, atol=1e-12)


def test_u8_bounce_walls_from_outside_goes_onto_the_wall_moving_inward():
    pos = torch.tensor([[1.02, 0.0], [0.5, 0.0], [0.9, 0.0]], dtype=F64)
    vel = torch.tensor([[-0.5, 0.0], [0.1, 0.0], [12.0, 0.0]], dtype=F64)
    _, sim = delta_v([R.BounceWalls()], pos, vel, bounds=1.0, dt=1 / 60)
    assert sim.state.pos[0, 0, 0].item() == 1.0 and sim.state.vel[0, 0, 0].item() == -0.5  # rdpe keeps -|v|
    assert sim.state.pos[0, 1, 0].item() == 0.5 + 0.1 / 60  # inside: untouched, bit for bit
    assert abs(sim.state.pos[0, 2, 0].item() - 0.9) < 1e-12 and sim.state.vel[0, 2, 0].item() == -12.0  # folded back
