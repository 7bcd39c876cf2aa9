"""Each rule against a hand formula or an independent dense float64 reference."""

from __future__ import annotations

import math

import pytest
import torch

from rdpe_torch import rules as R
from scene_helpers import Dense, delta_v, scene

gen = torch.Generator().manual_seed(1234)


def cloud(n=40, dim=3, side=1.0, speed=0.5):
    pos = torch.rand(n, dim, generator=gen, dtype=torch.float64) * side
    vel = (torch.rand(n, dim, generator=gen, dtype=torch.float64) - 0.5) * 2 * speed
    return pos, vel


def close(a, b, tol=1e-9):
    assert torch.allclose(a, b, atol=tol, rtol=tol), (a - b).abs().max()


# ----------------------------------------------------------------------------- per-particle
def test_gravity_drag_acceleration():
    pos, vel = cloud(10)
    dv, _ = delta_v([R.Gravity(g=2.5)], pos, vel)
    close(dv[0], torch.tensor([0.0, -2.5, 0.0], dtype=torch.float64).expand(10, 3))
    dv, sim = delta_v([R.Drag(k=3.0)], pos, vel)
    close(sim.state.vel[0], vel * math.exp(-3.0 * 0.01))
    dv, _ = delta_v([R.Acceleration(a=(1.0, 2.0, 3.0))], pos, vel)
    close(dv[0], torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64).expand(10, 3))


def test_speed_limit_clamps_and_keeps_rest():
    vel = torch.tensor([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 3.0, 4.0], [0.5, 0.0, 0.0]], dtype=torch.float64)
    _, sim = delta_v([R.SpeedLimit(min=0.2, max=1.0)], torch.zeros(4, 3), vel)
    out = sim.state.vel[0]
    close(out[0], torch.zeros(3, dtype=torch.float64))
    close(out[1], torch.tensor([0.2, 0, 0], dtype=torch.float64))
    close(out[2], torch.tensor([0, 0.6, 0.8], dtype=torch.float64))
    close(out[3], vel[3])


def test_attract_repel_point_gravity_spring():
    pos = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.3, 0.0]], dtype=torch.float64)
    dv, _ = delta_v([R.AttractTo(point=(0.0, 0.0, 0.0), strength=2.0)], pos)
    close(dv[0], torch.tensor([[-2.0, 0, 0], [0, 0, 0], [0, -2.0, 0]], dtype=torch.float64))
    dv, _ = delta_v([R.RepelFrom(point=(0.0, 0.0, 0.0), strength=2.0, radius=0.5)], pos)
    close(dv[0], torch.tensor([[0, 0, 0], [0, 0, 0], [0, 2.0 * 0.2 / 0.5, 0]], dtype=torch.float64))
    dv, _ = delta_v([R.PointGravity(point=(0.0, 0.0, 0.0), strength=2.0, softening=0.1)], pos)
    s = math.sqrt(1 + 0.01)
    close(dv[0, 0], torch.tensor([-2.0 / s**3, 0, 0], dtype=torch.float64))
    close(dv[0, 1], torch.zeros(3, dtype=torch.float64))
    vel = torch.ones(3, 3, dtype=torch.float64)
    dv, _ = delta_v([R.Spring(anchor=(0.0, 0.0, 0.0), stiffness=4.0, damping=0.5)], pos, vel)
    close(dv[0], -4.0 * pos - 0.5 * vel)


@pytest.mark.parametrize("falloff,expect", [
    ("constant", 1.0), ("linear", 1 - 0.3 / 0.5), ("inverse", 1 / 0.31), ("inverse_square", 1 / (0.09 + 1e-4)),
    ("smooth", 1 - (0.6 ** 2) * (3 - 1.2)),
])
def test_radial_falloffs(falloff, expect):
    pos = torch.tensor([[0.3, 0.0], [0.0, 0.7]], dtype=torch.float64)
    dv, _ = delta_v([R.Radial(point=(0.0, 0.0), strength=2.0, radius=0.5, falloff=falloff)], pos)
    close(dv[0, 0], torch.tensor([2.0 * expect, 0.0], dtype=torch.float64))
    close(dv[0, 1], torch.zeros(2, dtype=torch.float64))  # outside the radius


def test_radial_rejects_linear_falloff_without_radius():
    with pytest.raises(ValueError, match="Radial.radius"):
        scene([R.Radial(point=(0.0, 0.0), falloff="linear")], torch.zeros(1, 2))


def test_vortex_2d_and_3d():
    dv, _ = delta_v([R.Vortex(center=(0.0, 0.0), strength=1.5)], torch.tensor([[2.0, 0.0]]))
    close(dv[0, 0], torch.tensor([0.0, 1.5], dtype=torch.float64))
    dv, _ = delta_v([R.Vortex(center=(0.0, 0.0, 0.0), strength=1.0, axis=(0.0, 0.0, 2.0))], torch.tensor([[1.0, 0.0, 5.0]]))
    close(dv[0, 0], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64))


def test_seek_flee_arrive():
    pos = torch.tensor([[1.0, 0.0]], dtype=torch.float64)
    vel = torch.tensor([[0.0, 0.5]], dtype=torch.float64)
    dv, _ = delta_v([R.Seek(target=(0.0, 0.0), max_speed=2.0, max_force=100.0)], pos, vel)
    close(dv[0, 0], torch.tensor([-2.0, -0.5], dtype=torch.float64))
    dv, _ = delta_v([R.Seek(target=(0.0, 0.0), max_speed=2.0, max_force=1.0)], pos, vel)
    close(dv[0, 0].norm(), torch.tensor(1.0, dtype=torch.float64))
    dv, _ = delta_v([R.Flee(target=(0.0, 0.0), max_speed=2.0, max_force=100.0, panic_radius=0.5)], pos, vel)
    close(dv[0, 0], torch.zeros(2, dtype=torch.float64))  # outside the panic radius
    dv, _ = delta_v([R.Arrive(target=(0.0, 0.0), max_speed=2.0, max_force=100.0, slowing_radius=4.0)], pos, vel)
    close(dv[0, 0], torch.tensor([-0.5, -0.5], dtype=torch.float64))


def test_shockwave_pulse_oscillate_use_world_time():
    pos = torch.tensor([[0.5, 0.0]], dtype=torch.float64)
    sim = scene([R.Shockwave(origin=(0.0, 0.0), speed=1.0, width=0.2, strength=3.0)], pos)
    sim.set_state(sim.state.replace(time=torch.tensor([0.45], dtype=torch.float64)))
    v0 = sim.state.vel.clone()
    sim.step()
    close((sim.state.vel - v0)[0, 0] / sim.dt, torch.tensor([3.0 * (1 - 0.05 / 0.2), 0.0], dtype=torch.float64))
    sim = scene([R.Pulse(point=(0.0, 0.0), strength=2.0, frequency=1.0)], pos)
    sim.set_state(sim.state.replace(time=torch.tensor([0.25], dtype=torch.float64)))
    sim.step()
    close(sim.state.vel[0, 0] / sim.dt, torch.tensor([2.0, 0.0], dtype=torch.float64))
    dv, _ = delta_v([R.Oscillate(axis=(0.0, 1.0), amplitude=2.0, frequency=0.25, spatial_scale=0.0)], pos)
    close(dv[0, 0], torch.zeros(2, dtype=torch.float64))  # sin(0) at t = 0


def test_wander_is_bounded_held_and_seeded():
    pos = torch.zeros(50, 3)
    sim = scene([R.Wander(strength=2.0, frequency=1.0)], pos, dt=0.1)
    v = [sim.state.vel.clone()]
    for _ in range(12):
        sim.step()
        v.append(sim.state.vel.clone())
    dv = [(b - a) / 0.1 for a, b in zip(v[:-1], v[1:])]
    assert all(d.abs().max() <= 2.0 + 1e-9 for d in dv)
    close(dv[0], dv[5])  # the same 1-second bucket
    assert not torch.allclose(dv[0], dv[11])  # the next bucket
    assert dv[0].std() > 0.5


def test_curl_flow_is_divergence_free():
    for dim in (2, 3):
        pos = torch.rand(200, dim, generator=gen, dtype=torch.float64) * 3
        h = 1e-5
        div = torch.zeros(200, dtype=torch.float64)
        for axis in range(dim):
            e = torch.zeros(dim, dtype=torch.float64)
            e[axis] = h
            plus, _ = delta_v([R.Curl(scale=1.3, strength=1.0)], pos + e)
            minus, _ = delta_v([R.Curl(scale=1.3, strength=1.0)], pos - e)
            div += (plus[0, :, axis] - minus[0, :, axis]) / (2 * h)
        flow, _ = delta_v([R.Curl(scale=1.3, strength=1.0)], pos)
        assert flow.abs().mean() > 0.1
        assert div.abs().max() < 1e-6


def test_turbulence_is_smooth_and_finite():
    pos = torch.rand(100, 3, generator=gen, dtype=torch.float64)
    a, _ = delta_v([R.Turbulence(scale=2.0, strength=1.0)], pos)
    b, _ = delta_v([R.Turbulence(scale=2.0, strength=1.0)], pos + 1e-6)
    assert torch.isfinite(a).all() and a.abs().max() < 2.0 and a.std() > 0.05
    assert (a - b).abs().max() < 1e-4


def test_friction_buoyancy_respawn():
    pos = torch.tensor([[0.0, 0.01, 0.0], [0.0, 0.5, 0.0]], dtype=torch.float64)
    vel = torch.tensor([[1.0, -2.0, 1.0], [1.0, 0.0, 0.0]], dtype=torch.float64)
    _, sim = delta_v([R.Friction(ground_y=0.0, strength=10.0, threshold=0.05)], pos, vel)
    rate = 10.0 * (1 - 0.01 / 0.05)
    close(sim.state.vel[0, 0, 0], torch.tensor(math.exp(-rate * 0.01), dtype=torch.float64))
    assert sim.state.pos[0, 0, 1] == 0.0 and sim.state.vel[0, 0, 1] == 0.0  # put back on the ground
    close(sim.state.vel[0, 1], vel[1])
    dv, _ = delta_v([R.Buoyancy(surface_y=1.0, density=2.0)], pos[1:], torch.zeros(1, 3))
    close(dv[0, 0], torch.tensor([0.0, 0.5 * 2.0 * 10.0, 0.0], dtype=torch.float64) * math.exp(-0.5 * 0.01))
    _, sim = delta_v([R.RespawnBelow(threshold_y=0.2, spawn_y=0.9)], pos, vel, bounds=1.0)
    assert sim.state.pos[0, 0, 1] == 0.9 and (sim.state.vel[0, 0] == 0).all()
    assert sim.state.pos[0, 0].abs().max() <= 1.0


# ----------------------------------------------------------------------------- boundaries
def test_bounce_walls_fold_any_overshoot_inside():
    pos = torch.tensor([[0.9, 0.0], [0.0, -0.95]], dtype=torch.float64)
    vel = torch.tensor([[1000.0, 0.0], [0.0, -5.0]], dtype=torch.float64)
    sim = scene([R.BounceWalls(restitution=0.5)], pos, vel, bounds=1.0, dt=0.1)
    sim.step()
    x = sim.state.pos[0]
    assert (x.abs() <= 1.0).all()
    # particle 1: -0.95 - 0.5 = -1.45 -> one reflection at -1 -> -0.55, v_y -> +2.5
    close(x[1, 1], torch.tensor(-0.55, dtype=torch.float64))
    close(sim.state.vel[0, 1, 1], torch.tensor(2.5, dtype=torch.float64))
    # particle 0 travelled 100 units: 100.9 - (-1) = 101.9 = 50 * 2L + 1.9 -> even reflections... folded to 0.1
    close(x[0, 0], torch.tensor(-1.0 + (101.9 % 4.0 if 101.9 % 4.0 <= 2 else 4 - 101.9 % 4.0), dtype=torch.float64), 1e-9)


def test_wrap_walls_wrap_into_box_and_make_search_periodic():
    pos = torch.tensor([[0.99, 0.0], [-0.99, 0.0]], dtype=torch.float64)
    vel = torch.tensor([[1.0, 0.0], [0.0, 0.0]], dtype=torch.float64)
    sim = scene([R.WrapWalls(), R.Separate(radius=0.1, strength=1.0)], pos, vel, bounds=1.0, dt=0.1)
    assert sim.search.grid.periodic == (True, True)
    sim.step()
    assert (sim.state.pos[0, :, 0] >= -1).all() and (sim.state.pos[0, :, 0] < 1).all()
    # 0.02 apart across the seam: separation pushes each away from the other, through the seam
    push = 1.0 * (0.1 - 0.02) / 0.1 * 0.1
    close(sim.state.vel[0, :, 0], torch.tensor([1.0 - push, push], dtype=torch.float64))
    close(sim.state.pos[0, 0, 0], torch.tensor(0.99 + 0.1 * (1.0 - push) - 2.0, dtype=torch.float64))


# ----------------------------------------------------------------------------- neighbor rules
def test_separate_cohere_align_flock_avoid_match_dense_reference():
    pos, vel = cloud(60, 3, side=0.5)
    r = 0.15
    ref = Dense(pos, vel, r)
    w = (r - ref.d) / r
    sep = -ref.sum(ref.unit * w[..., None], ref.d > 1e-4)
    dv, _ = delta_v([R.Separate(radius=r, strength=2.0)], pos, vel)
    close(dv[0], 2.0 * sep)
    count = ref.mask.sum(1, keepdim=True).double()
    centroid = ref.sum(ref.disp) / count.clamp(min=1)
    toward = centroid / centroid.norm(dim=-1, keepdim=True).clamp(min=1e-300)
    toward = torch.where((count > 0) & (centroid.norm(dim=-1, keepdim=True) > 1e-6), toward, 0.0)
    dv, _ = delta_v([R.Cohere(radius=r, strength=1.5)], pos, vel)
    close(dv[0], 1.5 * toward)
    mean_v = ref.sum(ref.v[None].expand(60, 60, 3)) / count.clamp(min=1)
    align = torch.where(count > 0, mean_v - vel, 0.0)
    dv, _ = delta_v([R.Align(radius=r, strength=0.7)], pos, vel)
    close(dv[0], 0.7 * align)
    dv, _ = delta_v([R.Flock(radius=r, separation=2.0, cohesion=1.5, alignment=0.7)], pos, vel)
    close(dv[0], 2.0 * sep + 1.5 * toward + 0.7 * align)
    near = ref.d > 1e-3
    away = -ref.sum(ref.unit * (1 - ref.d / r)[..., None], near)
    c = (ref.mask & near).sum(1, keepdim=True).double()
    mean_away = away / c.clamp(min=1)
    unit = mean_away / mean_away.norm(dim=-1, keepdim=True).clamp(min=1e-300)
    unit = torch.where((c > 0) & (mean_away.norm(dim=-1, keepdim=True) > 1e-3), unit, 0.0)
    dv, _ = delta_v([R.Avoid(radius=r, strength=1.2)], pos, vel)
    close(dv[0], 1.2 * unit)


def test_two_cohere_rules_keep_their_own_accumulators():
    pos = torch.tensor([[0.0, 0.0], [0.05, 0.0], [0.0, 0.3]], dtype=torch.float64)
    one, _ = delta_v([R.Cohere(radius=0.1, strength=1.0)], pos)
    both, _ = delta_v([R.Cohere(radius=0.1, strength=1.0), R.Cohere(radius=0.4, strength=1.0)], pos)
    far, _ = delta_v([R.Cohere(radius=0.4, strength=1.0)], pos)
    close(both, one + far)


def test_collide_lennard_jones_nbody_match_dense_reference():
    pos, vel = cloud(50, 3, side=0.3)
    r = 0.06
    ref = Dense(pos, vel, r)
    away = -ref.unit
    approach = ((ref.v[None, :, :] - ref.v[:, None, :]) * away).sum(-1)
    contact = ref.d > 1e-4
    impulse = ref.sum(away * (approach.clamp(min=0) * (1 + 0.8) * 0.5)[..., None], contact)
    overlap = ref.sum(away * (r - ref.d)[..., None], contact)
    dt = 0.01
    _, sim = delta_v([R.Collide(radius=r, restitution=0.8, stiffness=50.0)], pos, vel, dt=dt)
    close(sim.state.vel[0], vel + impulse + 50.0 * overlap * dt)

    eps, sigma, rc = 0.5, 0.03, 0.08
    ref = Dense(pos, vel, rc)
    d = ref.d.clamp(min=0.5 * sigma)
    s6 = (sigma / d) ** 6
    force = 24 * eps / d * (2 * s6 * s6 - s6)
    dv, _ = delta_v([R.LennardJones(epsilon=eps, sigma=sigma, cutoff=rc)], pos, vel)
    close(dv[0], -ref.sum(ref.unit * force[..., None]), 1e-7)

    ref = Dense(pos, vel, 0.1)
    mag = 0.01 / (ref.d ** 2 + 0.02 ** 2)
    dv, _ = delta_v([R.NBodyGravity(strength=0.01, softening=0.02, radius=0.1)], pos, vel)
    close(dv[0], ref.sum(ref.unit * mag[..., None]))


def test_viscosity_pressure_surface_tension_magnetism_match_dense_reference():
    pos, vel = cloud(50, 2, side=0.4)
    types = torch.randint(0, 2, (50,), generator=gen)
    r, dt = 0.12, 0.01
    ref = Dense(pos, vel, r)
    w = 1 - ref.d / r
    total = ref.sum(w)
    mean = ref.sum(ref.v[None].expand(50, 50, 2) * w[..., None]) / torch.where(total > 0, total, 1.0)[:, None]
    _, sim = delta_v([R.Viscosity(radius=r, strength=3.0)], pos, vel, dt=dt)
    close(sim.state.vel[0], vel + torch.where((total > 0)[:, None], (mean - vel) * 3.0 * dt, 0.0))

    near = ref.d > 1e-3
    density = ref.sum(w, near)
    push = -ref.sum(ref.unit * w[..., None], near) * 2.0
    dv, _ = delta_v([R.Pressure(radius=r, strength=2.0, target_density=1.0)], pos, vel)
    close(dv[0], push * (density - 1.0).clamp(min=0)[:, None])

    count = ref.mask.sum(1).double()
    centroid = ref.sum(ref.disp) / count.clamp(min=1)[:, None]
    norm = centroid.norm(dim=-1)
    surface = (count > 0) & (count < 4) & (norm > 1e-3)
    expect = torch.where(surface[:, None], centroid / norm.clamp(min=1e-300)[:, None] * ((4 - count) / 4 * 1.5)[:, None], 0.0)
    dv, _ = delta_v([R.SurfaceTension(radius=r, strength=1.5, threshold=4.0)], pos, vel)
    close(dv[0], expect)

    same = types[None, :] == types[:, None]
    sign = torch.where(same, 1.0, -1.0).double()
    expect = -ref.sum(ref.unit * (sign * (1 - ref.d / r))[..., None], near)
    dv, _ = delta_v([R.Magnetism(radius=r, strength=1.0)], pos, vel, types)
    close(dv[0], expect)


@pytest.mark.parametrize("kernel", ["rdpe", "particle_life"])
def test_interaction_matrix_positive_strength_attracts(kernel):
    pos = torch.tensor([[0.0, 0.0], [0.1, 0.0]], dtype=torch.float64)
    matrix = [[0.0, 1.0], [-1.0, 0.0]]  # 0 is drawn to 1, 1 flees 0
    dv, _ = delta_v([R.InteractionMatrix(strength=matrix, radius=0.2, kernel=kernel, core=0.1)], pos, types=[0, 1])
    x = 0.5
    mag = (1 - x) ** 2 if kernel == "rdpe" else 1 - abs(2 * x - 1 - 0.1) / 0.9
    close(dv[0, 0], torch.tensor([mag, 0.0], dtype=torch.float64))
    close(dv[0, 1], torch.tensor([mag, 0.0], dtype=torch.float64))  # -1 toward particle 0 = +x


def test_interaction_matrix_per_world_and_core_repulsion():
    pos = torch.tensor([[[0.0, 0.0], [0.1, 0.0]]] * 2, dtype=torch.float64)
    strength = torch.tensor([[[0.0, 1.0], [1.0, 0.0]], [[0.0, -1.0], [-1.0, 0.0]]], dtype=torch.float64)
    dv, _ = delta_v([R.InteractionMatrix(strength=strength, radius=0.2)], pos, types=[[0, 1], [0, 1]])
    assert dv[0, 0, 0] > 0 and dv[1, 0, 0] < 0
    dv, _ = delta_v([R.InteractionMatrix(strength=[[1.0]], radius=1.0, kernel="particle_life", core=0.3)],
                    pos[:1], types=[[0, 0]])
    assert dv[0, 0, 0] < 0  # inside the core: repelled even though the strength attracts


def test_chase_evade_pick_the_nearest_target():
    pos = torch.tensor([[0.0, 0.0], [0.2, 0.0], [0.0, -0.1], [0.5, 0.5]], dtype=torch.float64)
    types = [0, 1, 1, 1]
    dv, _ = delta_v([R.Chase(self_type=0, target_type=1, radius=0.3, strength=2.0)], pos, types=types)
    close(dv[0, 0], torch.tensor([0.0, -2.0], dtype=torch.float64))
    close(dv[0, 1:], torch.zeros(3, 2, dtype=torch.float64))
    dv, _ = delta_v([R.Evade(self_type=1, threat_type=0, radius=0.3, strength=1.0)], pos, types=types)
    close(dv[0, 1], torch.tensor([1.0, 0.0], dtype=torch.float64))
    close(dv[0, 3], torch.zeros(2, dtype=torch.float64))


def test_typed_restricts_any_rule():
    pos = torch.zeros(4, 2)
    vel = torch.ones(4, 2)
    _, sim = delta_v([R.Typed(R.Drag(k=100.0), self_type=1)], pos, vel, types=[0, 1, 0, 1])
    v = sim.state.vel[0]
    close(v[0], torch.ones(2, dtype=torch.float64))
    assert (v[1] < 0.5).all()
    pos = torch.tensor([[0.0, 0.0], [0.05, 0.0], [-0.05, 0.0]], dtype=torch.float64)
    dv, _ = delta_v([R.Typed(R.Separate(radius=0.1, strength=1.0), self_type=0, other_type=1)], pos, types=[0, 1, 2])
    close(dv[0, 0], torch.tensor([-0.5, 0.0], dtype=torch.float64))  # only the type-1 neighbor counts
    close(dv[0, 1:], torch.zeros(2, 2, dtype=torch.float64))


def test_convert_by_contact_and_spontaneous():
    pos = torch.tensor([[0.0, 0.0], [0.01, 0.0], [1.0, 1.0]], dtype=torch.float64)
    _, sim = delta_v([R.Convert(from_type=0, to_type=1, trigger_type=1, radius=0.05, probability=1.0)],
                     pos, types=[0, 1, 0])
    assert sim.state.type[0].tolist() == [1, 1, 0]
    n = 4000
    sim = scene([R.Convert(from_type=0, to_type=2, rate=5.0)], torch.zeros(n, 2), types=[0] * n, dt=0.02)
    sim.step()
    frac = (sim.state.type == 2).double().mean()
    expected = 1 - math.exp(-5.0 * 0.02)
    assert abs(frac - expected) < 4 * math.sqrt(expected * (1 - expected) / n)
    with pytest.raises(ValueError, match="exactly one of rate"):
        scene([R.Convert(from_type=0, to_type=1)], torch.zeros(2, 2), types=[0, 0])


def test_age_lifetime_emitter_burst():
    n = 1000
    spawn_pos = torch.zeros(1, n, 3, dtype=torch.float64)
    rules = [R.Age(), R.Lifetime(seconds=0.5), R.Emitter(shape="point", position=(0.0, 0.0, 0.0), rate=500.0, speed=1.0)]
    sim = scene(rules, spawn_pos, dt=0.01)
    alive0 = sim.state.alive.clone()
    sim.set_state(sim.state.replace(alive=torch.arange(n)[None] < 100))
    for _ in range(10):
        sim.step()
    alive = sim.state.alive[0]
    born = int(alive[100:].sum())
    # 10 steps x 500/s x 0.01 s = 50 expected births
    assert 25 <= born <= 80, born
    assert alive0.all()
    speeds = sim.state.vel[0][alive & (torch.arange(n) >= 100)].norm(dim=-1)
    assert torch.allclose(speeds, torch.ones_like(speeds))
    for _ in range(50):
        sim.step()
    assert (sim.state.age[0][sim.state.alive[0]] <= 0.5 + 1e-9).all()

    burst = scene([R.Burst(count=30, position=(0.0, 0.0), speed=2.0)], torch.zeros(100, 2), dt=0.01)
    burst.set_state(burst.state.replace(alive=torch.zeros(1, 100, dtype=torch.bool)))
    burst.step()
    assert burst.state.alive[0].tolist() == [True] * 30 + [False] * 70
    burst.step()
    assert int(burst.state.alive.sum()) == 30  # fires once


def test_custom_and_neighbor_custom():
    pos = torch.tensor([[0.0, 0.0], [0.05, 0.0]], dtype=torch.float64)
    dv, _ = delta_v([R.Custom(lambda ctx: -ctx.state.pos)], pos)
    close(dv[0], -pos)
    dv, _ = delta_v([R.NeighborCustom(lambda p: p.unit * 2.0, radius=0.1)], pos)
    close(dv[0], torch.tensor([[2.0, 0.0], [-2.0, 0.0]], dtype=torch.float64))

    def energize(ctx):
        ctx.set("energy", ctx.value("energy") + 1.0)

    sim = scene([R.Custom(energize, channels=("energy",))], pos, channels={"energy": 0})
    sim.run(3)
    assert (sim.state.channels["energy"] == 3.0).all()
    with pytest.raises(ValueError, match="channel 'energy'"):
        scene([R.Custom(energize, channels=("energy",))], pos)


def test_rules_run_in_the_given_order():
    pos = torch.zeros(1, 1, 2)
    vel = torch.tensor([[[3.0, 4.0]]])
    _, a = delta_v([R.Acceleration(a=(100.0, 0.0)), R.SpeedLimit(max=1.0)], pos, vel)
    _, b = delta_v([R.SpeedLimit(max=1.0), R.Acceleration(a=(100.0, 0.0))], pos, vel)
    assert a.state.vel.norm() <= 1.0 + 1e-9 < b.state.vel.norm()


def test_per_world_parameters():
    pos = torch.zeros(3, 2, 2)
    g = torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)
    dv, _ = delta_v([R.Gravity(g=g)], pos)
    close(dv[..., 1], -g[:, None].expand(3, 2))
    with pytest.raises(ValueError, match=r"Gravity.g: expected shape \(\) or \[B\]"):
        scene([R.Gravity(g=torch.ones(2, dtype=torch.float64))], pos)
    with pytest.raises(ValueError, match="Gravity.g: tensor of dtype"):
        scene([R.Gravity(g=torch.ones(3))], pos)


def test_parameter_gradients_flow():
    pos, vel = cloud(30, 2, side=0.3)
    strength = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    sim = scene([R.Separate(radius=0.1, strength=strength), R.Gravity(g=strength)], pos, vel)
    new = sim.advance(sim.state)
    new.pos.sum().backward()
    assert strength.grad is not None and torch.isfinite(strength.grad) and strength.grad != 0


@pytest.mark.parametrize("method", ["compact", "padded"], ids=["edge-lists", "dense"])
def test_small_radius_rules_edge_lists_match_the_dense_form(method):
    """Collide and Separate on the torch backend's edge lists (the CPU's) and its padded lists
    (sync-free, GPUs and compiled steps): both forms against the dense float64 reference."""
    pos, vel = cloud(70, 3, side=0.3)
    r = 0.06
    ref = Dense(pos, vel, r)
    away = -ref.unit
    approach = ((ref.v[None, :, :] - ref.v[:, None, :]) * away).sum(-1)
    contact = ref.d > 1e-4
    impulse = ref.sum(away * (approach.clamp(min=0) * (1 + 0.5) * 0.5)[..., None], contact)
    overlap = ref.sum(away * (r - ref.d)[..., None], contact)
    _, sim = delta_v([R.Collide(radius=r, restitution=0.5, stiffness=80.0)], pos, vel, dt=0.01, neighbor_method=method)
    assert sim.backend.name == {"compact": "torch-edges", "padded": "torch-dense"}[method]
    close(sim.state.vel[0], vel + impulse + 80.0 * overlap * 0.01)
    sep = -ref.sum(ref.unit * ((r - ref.d) / r)[..., None], ref.d > 1e-4)
    dv, _ = delta_v([R.Separate(radius=r, strength=2.0)], pos, vel, neighbor_method=method)
    close(dv[0], 2.0 * sep)
