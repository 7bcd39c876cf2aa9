"""Numerical hard cases and bad input: each asserts the exact expected behaviour."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import radius_graph, rules as R
from rdpe_torch.spatial import brute_force_pairs
from scene_helpers import delta_v, scene

gen = torch.Generator().manual_seed(99)


def edge_set(e):
    return set(map(tuple, e.t().tolist()))


# ----------------------------------------------------------------------------- coincident and dense
def test_coincident_particles_search_exactly_and_step_finitely():
    n = 2000
    pos = torch.full((n, 3), 0.25)
    assert radius_graph(pos, 0.1, half=True).shape[1] == n * (n - 1) // 2
    rules = [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15), R.Align(radius=0.1),
             R.Collide(radius=0.02), R.LennardJones(epsilon=1.0, sigma=0.02, cutoff=0.05), R.BounceWalls()]
    sim = scene(rules, torch.zeros(300, 3), dtype=torch.float32, bounds=1.0)
    for _ in range(5):
        sim.step()
    assert torch.isfinite(sim.state.pos).all() and torch.isfinite(sim.state.vel).all()


def test_gradients_are_finite_at_coincident_particles_and_exactly_at_the_cutoff():
    pos = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.1, 0.0], [0.3, 0.3]], dtype=torch.float64)
    strength = torch.tensor(1.0, dtype=torch.float64, requires_grad=True)
    rules = [R.Separate(radius=0.1, strength=strength), R.Cohere(radius=0.1, strength=strength),
             R.Align(radius=0.1, strength=strength), R.LennardJones(epsilon=strength, sigma=0.02, cutoff=0.1),
             R.Collide(radius=0.1, restitution=strength)]
    sim = scene(rules, pos, torch.ones_like(pos) * 0.1)
    start = sim.state.replace(pos=sim.state.pos.clone().requires_grad_(True))
    out = sim.advance(start)
    (out.pos.square().sum() + out.vel.square().sum()).backward()
    assert torch.isfinite(strength.grad) and torch.isfinite(start.pos.grad).all()

    # and they are the right gradients: central differences of the same loss (float64), away
    # from the coincident pair's kink (particles 2 and 3) and for the shared strength
    def loss(s: float, p: torch.Tensor) -> float:
        rules_s = [R.Separate(radius=0.1, strength=s), R.Cohere(radius=0.1, strength=s), R.Align(radius=0.1, strength=s),
                   R.LennardJones(epsilon=s, sigma=0.02, cutoff=0.1), R.Collide(radius=0.1, restitution=s)]
        sim_s = scene(rules_s, p, torch.ones_like(p) * 0.1)
        new = sim_s.advance(sim_s.state)
        return float(new.pos.square().sum() + new.vel.square().sum())

    h = 1e-6
    numeric = (loss(1.0 + h, pos) - loss(1.0 - h, pos)) / (2 * h)
    assert abs(float(strength.grad) - numeric) < 1e-5 * max(1.0, abs(numeric))
    for i, axis in ((3, 0), (3, 1)):
        up, down = pos.clone(), pos.clone()
        up[i, axis] += h
        down[i, axis] -= h
        numeric = (loss(1.0, up) - loss(1.0, down)) / (2 * h)
        assert abs(float(start.pos.grad[0, i, axis]) - numeric) < 1e-5 * max(1.0, abs(numeric))


def test_dense_cluster_is_exact():
    pos = torch.randn(3000, 3, generator=gen, dtype=torch.float64) * 0.01
    ref = brute_force_pairs(pos, 0.05)
    assert torch.equal(radius_graph(pos, 0.05, flow="target_to_source"), ref)


def test_distance_zero_is_a_neighbor_and_distance_r_is_not():
    pos = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.5, 0.0]])
    assert edge_set(radius_graph(pos, 0.5, half=True)) == {(0, 1)}
    # coincident pairs exert no direction-dependent force (no NaN, no push in a random direction)
    dv, _ = delta_v([R.Separate(radius=0.5, strength=1.0)], pos[:2])
    assert torch.equal(dv, torch.zeros_like(dv))


def test_particles_exactly_on_cell_boundaries():
    r = 0.25
    k = torch.arange(-4, 5, dtype=torch.float64)
    pos = torch.stack(torch.meshgrid(k, k, indexing="ij"), -1).reshape(-1, 2) * r  # every point on a cell corner
    pos = torch.cat([pos, pos + torch.tensor([r * (1 - 1e-12), 0.0], dtype=torch.float64)])
    assert torch.equal(radius_graph(pos, r * (1 + 1e-9), flow="target_to_source"),
                       brute_force_pairs(pos, r * (1 + 1e-9)))


def test_large_coordinates_and_tiny_cells():
    pos = 1e6 + torch.rand(800, 3, generator=gen, dtype=torch.float64) * 0.2
    assert torch.equal(radius_graph(pos, 0.02, flow="target_to_source"), brute_force_pairs(pos, 0.02))
    pos32 = (1e4 + torch.rand(800, 3, generator=gen) * 2.0)
    assert torch.equal(radius_graph(pos32, 0.2, flow="target_to_source"), brute_force_pairs(pos32, 0.2, dtype=torch.float32))
    tiny = torch.rand(3000, 3, generator=gen, dtype=torch.float64)
    got = radius_graph(tiny, 1e-3, flow="target_to_source")  # a million cells per axis: the sparse table
    assert torch.equal(got, brute_force_pairs(tiny, 1e-3))


def test_float32_and_float64_agree_over_a_short_run():
    """Stated tolerance: after 20 boids steps, float32 positions within 1e-4 of float64 ones."""
    pos = torch.rand(1, 400, 3, generator=gen, dtype=torch.float64) * 1.6 - 0.8
    vel = (torch.rand(1, 400, 3, generator=gen, dtype=torch.float64) - 0.5)
    rules = [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15), R.Align(radius=0.1, strength=2.0),
             R.Drag(k=1.0), R.SpeedLimit(min=0.2, max=1.5), R.BounceWalls()]
    a = scene(rules, pos, vel, bounds=0.8, dtype=torch.float64)
    b = scene(rules, pos.float(), vel.float(), bounds=0.8, dtype=torch.float32)
    a.run(20)
    b.run(20)
    assert (a.state.pos - b.state.pos.double()).abs().max() < 1e-4
    assert (a.state.pos - pos).norm(dim=-1).mean() > 0.05  # and the run did move them (about |v| * 20 dt)


# ----------------------------------------------------------------------------- huge velocities and stiffness
def test_wrap_walls_map_any_velocity_into_the_box():
    pos = torch.rand(200, 3, generator=gen, dtype=torch.float64) * 2 - 1
    vel = (torch.rand(200, 3, generator=gen, dtype=torch.float64) - 0.5) * 1e7
    sim = scene([R.WrapWalls()], pos, vel, bounds=1.0, dt=0.1)
    for _ in range(10):
        sim.step()
        assert (sim.state.pos >= -1).all() and (sim.state.pos < 1).all()


def test_lennard_jones_at_overlap_is_guarded_not_exploding():
    sigma, eps = 0.04, 2.0
    pos = torch.tensor([[0.0, 0.0, 0.0], [1e-6, 0.0, 0.0]], dtype=torch.float64)
    dv, _ = delta_v([R.LennardJones(epsilon=eps, sigma=sigma, cutoff=0.1)], pos)
    d = 0.5 * sigma
    force = 24 * eps / d * (2 * 2.0**12 - 2.0**6)
    assert torch.allclose(dv[0, 0], torch.tensor([-force, 0.0, 0.0], dtype=torch.float64))
    dv, _ = delta_v([R.LennardJones(epsilon=eps, sigma=sigma, cutoff=0.1, max_force=50.0)], pos)
    assert torch.allclose(dv[0, 0], torch.tensor([-50.0, 0.0, 0.0], dtype=torch.float64))


# ----------------------------------------------------------------------------- long runs (short versions)
def test_small_boids_and_lj_gas_stay_finite_for_thousands_of_steps():
    sim = rt.make("boids", 64, seed=1)
    sim.run(3000)
    assert torch.isfinite(sim.state.pos).all() and (sim.state.pos.abs() <= 0.8).all()
    gas = rt.Simulation(64, [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5), R.WrapWalls()], dim=3,
                        bounds=(0.0, 6.0), spawn=rt.Spawn(rt.Lattice(jitter=0.1), speed=(0.5, 1.0)), dt=0.004,
                        integrator="verlet", dtype=torch.float64, seed=1)
    e0 = float(gas.energy()["total"])
    gas.run(3000)
    assert abs(float(gas.energy()["total"]) - e0) / 64 < 5e-4


@pytest.mark.slow
def test_long_runs_of_a_hundred_thousand_steps():
    """10^5 steps each. Bound: with velocity Verlet and the shifted-force (smooth) Lennard-Jones,
    the per-particle energy error stays below 5e-4 epsilon (measured: at most 2.3e-4, sampled
    every 10^4 steps). With the plainly cut potential the force jumps at the cutoff and the
    energy drifts (measured: 1.9e-3 per particle after 10^5 steps)."""
    sim = rt.make("boids", 64, seed=1)
    sim.run(100_000)
    assert torch.isfinite(sim.state.pos).all() and (sim.state.pos.abs() <= 0.8).all()
    gas = rt.Simulation(64, [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5, mode="force_shift"), R.WrapWalls()], dim=3,
                        bounds=(0.0, 6.0), spawn=rt.Spawn(rt.Lattice(jitter=0.1), speed=(0.5, 1.0)), dt=0.004,
                        integrator="verlet", dtype=torch.float64, seed=1)
    e0 = float(gas.energy()["total"])
    for _ in range(10):
        gas.run(10_000)
        assert torch.isfinite(gas.state.pos).all()
        assert abs(float(gas.energy()["total"]) - e0) / 64 < 5e-4


# ----------------------------------------------------------------------------- capacities
def test_emitter_shortfall_is_reported_not_dropped():
    rules = [R.Emitter(shape="point", position=(0.0, 0.0), rate=1000.0, speed=0.1)]
    sim = rt.Simulation(50, rules, dim=2, spawn=rt.Spawn(alive=40), dt=0.1, dtype=torch.float64)
    sim.step()  # wants 100 births, only 10 dead slots
    assert int(sim.state.alive.sum()) == 50
    assert torch.allclose(sim.diagnostics["rules[0].unmet_emissions"], torch.tensor([90.0], dtype=torch.float64))
    burst = rt.Simulation(20, [R.Burst(count=30, position=(0.0, 0.0))], dim=2, spawn=rt.Spawn(alive=5))
    burst.step()
    assert float(burst.diagnostics["rules[0].unmet_emissions"][0]) == 15


def test_neighbor_capacity_overflow_reallocates_in_a_simulation():
    sim = rt.make("boids", 400, seed=2, neighbor_method="padded")
    from rdpe_torch.spatial import NeighborCapacity

    sim.search.capacity = NeighborCapacity(2, 2)
    exact = rt.make("boids", 400, seed=2, neighbor_method="padded")
    sim.run(3)
    exact.run(3)
    assert sim.search.reallocations >= 1 and torch.equal(sim.state.pos, exact.state.pos)


# ----------------------------------------------------------------------------- degenerate sizes
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("n", [0, 1, 2])
def test_tiny_scenes(dim, n):
    rules = [R.Separate(radius=0.1), R.Cohere(radius=0.2), R.Convert(from_type=0, to_type=1, trigger_type=1, radius=0.1, rate=1.0),
             R.InteractionMatrix(strength=[[0.0, 1.0, 0.5], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], radius=0.2),
             R.BounceWalls()]
    types = [n, 0, 0]  # one type used, two types with no particles
    sim = rt.Simulation(n, rules, dim=dim, spawn=rt.Spawn(types=types), dtype=torch.float64)
    start = sim.state
    sim.run(3)
    assert sim.state.pos.shape == (1, n, dim) and torch.isfinite(sim.state.pos).all()
    if n == 2:  # one pair of types 0 and 1 at 0.05: each rule's force on particle 0, by hand
        pos = torch.zeros(1, 2, dim, dtype=torch.float64)
        pos[0, 1, 0] = 0.05
        pair = rt.Simulation(2, [r for r in rules if not isinstance(r, R.Convert)], dim=dim, dtype=torch.float64,
                             spawn=lambda ctx: {"pos": pos, "type": torch.tensor([[0, 1]])}, num_types=3)
        pair.step()
        unit = torch.zeros(dim, dtype=torch.float64)
        unit[0] = 1.0
        separate = -unit * (0.1 - 0.05) / 0.1
        cohere = unit
        matrix = unit * 1.0 * (1 - 0.05 / 0.2) ** 2  # s_01 = 1, rdpe kernel
        torch.testing.assert_close(pair.state.vel[0, 0] / pair.dt, separate + cohere + matrix, rtol=1e-9, atol=1e-12)


def test_one_world_one_type_many_worlds():
    sim = rt.make("particle_life", 100, num_types=1, num_worlds=1)
    sim.run(3)
    many = rt.make("particle_life", 50, num_worlds=7)
    start = many.state
    many.run(3)
    assert many.state.pos.shape == (7, 50, 2)
    # each world of the batch is the same world stepped alone (worlds do not leak into each other)
    for w in (0, 6):
        alone = rt.make("particle_life", 50, num_worlds=1)
        alone.set_state(start.select_worlds(torch.tensor([w])))
        alone.run(3)
        torch.testing.assert_close(alone.state.pos[0], many.state.pos[w], rtol=0, atol=1e-6)
    # and the matrix acts: without it (drag, speed limit and walls only) the worlds move otherwise
    inert = rt.make("particle_life", 50, num_worlds=7)
    inert.set_params("InteractionMatrix", strength=torch.zeros(6, 6), core_strength=0.0)
    inert.set_state(start)
    inert.run(3)
    assert (inert.state.vel - many.state.vel).abs().max() > 1e-3


# ----------------------------------------------------------------------------- bad input
def test_non_finite_initial_and_user_states_are_rejected():
    def bad_spawn(ctx):
        pos = torch.zeros(1, 4, 3)
        pos[0, 2, 1] = math.inf
        return {"pos": pos}

    with pytest.raises(rt.NonFiniteStateError, match=r"in the initial state: pos at \(world 0, particle 2\)"):
        rt.Simulation(4, spawn=bad_spawn)
    sim = rt.Simulation(4)
    before = sim.state
    bad = sim.state.replace(vel=torch.full_like(sim.state.vel, math.nan))
    with pytest.raises(rt.NonFiniteStateError, match="in the given state: vel at"):
        sim.set_state(bad)
    assert sim.state is before


def test_quarantine_policy_kills_bad_particles_and_counts_them():
    def poison(ctx):
        hit = (torch.arange(ctx.scene.num_particles) == 3)[None, :, None]
        ctx.vel = torch.where(hit, math.nan, ctx.vel)

    sim = rt.Simulation(10, [R.Custom(poison), R.Gravity()], nan_policy="quarantine", spawn=rt.Spawn(speed=1.0))
    start = sim.state.pos.clone()
    sim.step()
    assert torch.isfinite(sim.state.pos).all() and torch.isfinite(sim.state.vel).all()
    assert sim.state.alive[0].tolist() == [True] * 3 + [False] + [True] * 6
    assert torch.equal(sim.state.pos[0, 3], start[0, 3])
    assert float(sim.diagnostics["quarantined"][0]) == 1
    with pytest.raises(ValueError, match="nan_policy"):
        rt.Simulation(4, nan_policy="ignore")


@pytest.mark.parametrize("make,match", [
    (lambda: rt.Simulation(5, [R.Separate(radius=0.0)]), "Separate.radius: expected a positive"),
    (lambda: rt.Simulation(5, [R.Cohere(radius=-1.0)]), "Cohere.radius"),
    (lambda: rt.Simulation(5, [R.Separate(radius=0.3)], cell_size=0.2), "cell_size"),
    (lambda: rt.Simulation(5, [R.Chase(self_type=0, target_type=7)], spawn=rt.Spawn(types=[5])), "target_type: type 7"),
    (lambda: rt.Simulation(5, [R.Drag(k=torch.ones(3))], num_worlds=2), "Drag.k: expected shape"),
    (lambda: rt.Simulation(5, [R.Drag(k=torch.ones(2, dtype=torch.float64))], num_worlds=2), "Drag.k: tensor of dtype"),
    (lambda: rt.Simulation(5, [R.AttractTo(point=(0.0, 0.0))]), "AttractTo.point: expected 3 numbers"),
    (lambda: rt.Simulation(5, [R.AttractTo(point=torch.zeros(4))]), "AttractTo.point: expected shape"),
    (lambda: rt.Simulation(5, [R.Drag(k=math.nan)]), "Drag.k: expected a finite"),
    (lambda: rt.Simulation(5, dim=1), "dim: expected 2 or 3"),
    (lambda: rt.Simulation(5, num_worlds=0), "num_worlds"),
    (lambda: rt.Simulation(-1), "num_particles"),
    (lambda: rt.Simulation(5, dtype=torch.int32), "dtype"),
    (lambda: rt.Simulation(5, spawn=rt.Spawn(speed=(2.0, 1.0))), "Spawn.speed"),
    (lambda: rt.Simulation(5, spawn=lambda ctx: {"pos": torch.zeros(1, 4, 3)}), "spawn: 'pos' must be"),
    (lambda: rt.Simulation(5, spawn=lambda ctx: {"pos": torch.zeros(1, 5, 3), "type": torch.full((1, 5), 9)}, num_types=3),
     "type ids must lie in"),
    (lambda: rt.Simulation(5, [R.InteractionMatrix(strength=[[1.0, 0.0]])]), "InteractionMatrix.strength: expected"),
])
def test_invalid_configuration_names_the_argument(make, match):
    with pytest.raises((ValueError, TypeError), match=match):
        make()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_is_deterministic_with_deterministic_algorithms():
    torch.use_deterministic_algorithms(True)
    try:
        runs = []
        for _ in range(2):
            sim = rt.make("boids", 2000, device="cuda", seed=3)
            sim.run(20)
            runs.append(sim.state.pos.cpu())
        assert torch.equal(runs[0], runs[1])
    finally:
        torch.use_deterministic_algorithms(False)
