"""Simulation invariants: conservation, walls, seeding, resets, what a scene allocates, errors."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from scene_helpers import scene


def test_symmetric_pair_forces_conserve_momentum():
    gen = torch.Generator().manual_seed(0)
    pos = torch.rand(2, 120, 3, generator=gen, dtype=torch.float64) * 0.6
    vel = (torch.rand(2, 120, 3, generator=gen, dtype=torch.float64) - 0.5)
    types = torch.randint(0, 3, (2, 120), generator=gen)
    sym = torch.rand(3, 3, generator=gen, dtype=torch.float64) - 0.5
    rules = [
        R.Separate(radius=0.05, strength=1.0),
        R.Collide(radius=0.03, restitution=0.7),
        R.LennardJones(epsilon=0.01, sigma=0.02, cutoff=0.06),
        R.NBodyGravity(strength=1e-3, softening=0.02, radius=0.1),
        R.Magnetism(radius=0.08, strength=0.5),
        R.InteractionMatrix(strength=(sym + sym.T).tolist(), radius=0.1),
    ]
    sim = scene(rules, pos, vel, types, dt=0.005)
    p0 = sim.state.vel.sum(1)
    for _ in range(50):
        sim.step()
    assert torch.allclose(sim.state.vel.sum(1), p0, atol=1e-10)
    assert not torch.allclose(sim.state.vel, vel)  # something happened


def _lj_gas(integrator: str) -> rt.Simulation:
    rules = [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5), R.WrapWalls()]
    return rt.Simulation(64, rules, dim=3, bounds=(0.0, 6.0), spawn=rt.Spawn(rt.Lattice(jitter=0.1), speed=(0.5, 1.0)),
                         dt=0.004, integrator=integrator, dtype=torch.float64, seed=1)


def test_velocity_verlet_keeps_lennard_jones_energy_and_beats_euler():
    drift = {}
    for integrator in ("verlet", "euler"):
        sim = _lj_gas(integrator)
        e0 = float(sim.energy()["total"])
        worst = 0.0
        for k in range(1000):
            sim.step()
            if k % 25 == 0:
                worst = max(worst, abs(float(sim.energy()["total"]) - e0))
        drift[integrator] = worst / 64
    # stated bound: per-particle energy error below 5e-4 epsilon over 4 time units at dt = 0.004
    assert drift["verlet"] < 5e-4, drift
    assert drift["euler"] > 5 * drift["verlet"], drift


def test_bounce_walls_never_leave_a_particle_outside():
    sim = rt.Simulation(500, [R.Gravity(g=50.0), R.Turbulence(scale=3.0, strength=200.0), R.BounceWalls(restitution=0.9)],
                        dim=3, bounds=0.5, spawn=rt.Spawn(speed=(10.0, 100.0)), dt=0.05, seed=3)
    for _ in range(100):
        sim.step()
        assert sim.state.pos.abs().max() <= 0.5


def test_same_seed_same_trajectory_bitwise_and_other_seed_differs():
    def run(seed):
        sim = rt.make("infection", 300, num_worlds=2, seed=seed)
        return sim.trajectory(30, every=10, fields=("pos", "vel", "type"))

    a, b, c = run(7), run(7), run(8)
    for name in a:
        assert torch.equal(a[name], b[name])
    assert not torch.equal(a["pos"], c["pos"])


def test_reset_touches_only_masked_worlds_and_is_reproducible():
    sim = rt.make("boids", 200, num_worlds=3, seed=5)
    sim.run(5)
    before = sim.state.clone()
    sim.reset(torch.tensor([False, True, False]))
    for name, value in sim.state.tensors().items():
        old = before.tensors()[name]
        assert torch.equal(value[0], old[0]) and torch.equal(value[2], old[2]), name
    assert sim.state.step[1] == 0 and sim.state.time[1] == 0
    assert not torch.equal(sim.state.pos[1], before.pos[1])
    # world 1's new episode does not depend on what the other worlds did
    other = rt.make("boids", 200, num_worlds=3, seed=5)
    other.run(9)
    other.reset(torch.tensor([True, True, False]))
    assert torch.equal(other.state.pos[1], sim.state.pos[1])
    # with a seed, the reset worlds start as a fresh simulation of that seed would
    sim.reset(seed=11)
    assert torch.equal(sim.state.pos, rt.make("boids", 200, num_worlds=3, seed=11).state.pos)


def test_a_world_does_not_depend_on_the_number_of_worlds():
    one = rt.make("predator_prey", 150, num_worlds=1, seed=2)
    three = rt.make("predator_prey", 150, num_worlds=3, seed=2)
    assert torch.equal(one.state.pos[0], three.state.pos[0])
    one.run(10)
    three.run(10)
    assert torch.allclose(one.state.pos[0], three.state.pos[0], atol=1e-5)


def test_scene_allocates_only_what_it_needs():
    sim = rt.Simulation(100, [R.Gravity(), R.BounceWalls()])
    assert sim.search is None
    assert sim.state.type is None and sim.state.alive is None and sim.state.age is None
    sim = rt.Simulation(100, [R.Separate(radius=0.1), R.Cohere(radius=0.2)], dim=2)
    assert sim.search is not None and sim.search.radius == 0.2
    assert sim.search.grid.offsets().shape[0] == 9
    assert sim.state.type is None
    sim = rt.Simulation(100, [R.Age(), R.Lifetime(seconds=1.0)])
    assert sim.state.age is not None and sim.state.alive is not None and sim.state.type is None


def test_neighbor_search_runs_only_if_a_rule_reads_it(monkeypatch):
    sim = rt.Simulation(50, [R.Separate(radius=0.1), R.Cohere(radius=0.15), R.Drag()], dt=0.01)
    calls = []
    original = sim.search.hash.build
    monkeypatch.setattr(sim.search.hash, "build", lambda *a, **k: calls.append(1) or original(*a, **k))
    sim.step()
    assert len(calls) == 1  # one search per step, shared by every rule
    plain = rt.Simulation(50, [R.Gravity(), R.Drag()], dt=0.01)
    assert plain.search is None and plain.program.hashing is None  # no rule reads neighbors: no hash at all
    plain.step()


def test_set_params_per_world_changes_behaviour():
    sim = rt.Simulation(10, [R.Gravity(g=0.0)], num_worlds=2, dtype=torch.float64)
    sim.set_params("Gravity", g=torch.tensor([0.0, 10.0], dtype=torch.float64))
    sim.step()
    assert sim.state.vel[0].abs().max() == 0 and sim.state.vel[1, :, 1].max() < 0
    with pytest.raises(TypeError, match="no such parameter"):
        sim.set_params(0, strength=1.0)
    with pytest.raises(ValueError, match="Gravity.g: expected shape"):
        sim.set_params(0, g=torch.zeros(5, dtype=torch.float64))


def test_nan_from_a_custom_rule_is_reported_and_the_state_kept():
    def poison(ctx):
        vel = ctx.vel.clone()
        vel[1, 7, 0] = math.nan
        ctx.vel = vel

    sim = rt.Simulation(20, [R.Drag(), R.Custom(poison)], num_worlds=2)
    before = sim.state
    with pytest.raises(rt.NonFiniteStateError, match=r"non-finite values after step 1: vel at \(world 1, particle 7\); pos at"):
        sim.step()
    assert sim.state is before


def test_bad_configuration_errors_name_the_argument():
    with pytest.raises(ValueError, match="dim: expected 2 or 3"):
        rt.Simulation(10, dim=4)
    with pytest.raises(ValueError, match="dt: expected a positive"):
        rt.Simulation(10, dt=0.0)
    with pytest.raises(ValueError, match=r"rules\[0\] \(Separate\): Separate.radius: expected a positive"):
        rt.Simulation(10, [R.Separate(radius=-0.1)])
    with pytest.raises(ValueError, match="cell_size.*smaller than the search radius"):
        rt.Simulation(10, [R.Separate(radius=0.2)], cell_size=0.1)
    with pytest.raises(ValueError, match="Spawn.types"):
        rt.Simulation(10, spawn=rt.Spawn(types=[3, 3]))
    with pytest.raises(ValueError, match="type 5 is not below"):
        rt.Simulation(10, [R.Convert(from_type=0, to_type=5, rate=1.0)], spawn=rt.Spawn(types=[5, 5]))
    with pytest.raises(ValueError, match="bounds"):
        rt.Simulation(10, bounds=(1.0, -1.0))
    with pytest.raises(TypeError, match=r"rules\[1\]: expected a Rule"):
        rt.Simulation(10, [R.Drag(), "gravity"])
    with pytest.raises(ValueError, match="mask: expected a bool mask"):
        rt.Simulation(10, num_worlds=2).reset(torch.tensor([True]))


def test_presets_build_and_run():
    for name in rt.PRESETS:
        sim = rt.make(name, 120, num_worlds=2, seed=1)
        sim.run(3)
        assert torch.isfinite(sim.state.pos).all()
    with pytest.raises(ValueError, match="unknown 'nope'"):
        rt.make("nope")


def test_preset_builders_default_to_the_sizes_the_registry_lists():
    """``rdpe-torch list`` prints the registry's size; calling the builder directly must agree."""
    import inspect  # noqa: PLC0415

    for name, preset in rt.PRESETS.items():
        params = inspect.signature(preset.build).parameters
        assert next(iter(params.values())).default == preset.num_particles, name
        if "dim" in params:
            assert params["dim"].default == preset.dim, name


def test_substeps_match_smaller_dt():
    a = rt.Simulation(30, [R.Gravity(), R.Drag(k=2.0)], dt=0.02, substeps=4, dtype=torch.float64, seed=1,
                      spawn=rt.Spawn(speed=1.0))
    b = rt.Simulation(30, [R.Gravity(), R.Drag(k=2.0)], dt=0.005, dtype=torch.float64, seed=1, spawn=rt.Spawn(speed=1.0))
    a.run(5)
    b.run(20)
    assert torch.allclose(a.state.pos, b.state.pos) and torch.allclose(a.state.time, b.state.time)


def test_blocked_run_equals_checked_steps_even_through_overflow():
    a = rt.make("boids", 300, seed=4, neighbor_method="padded")
    b = rt.make("boids", 300, seed=4, neighbor_method="padded")
    # b starts with capacity for almost nothing: the first block must overflow and be redone
    from rdpe_torch.spatial import NeighborCapacity

    b.search.capacity = NeighborCapacity(1, 1)
    b.search.reallocations = 0
    for _ in range(12):
        a.step()
    b.run(12, check_every=5)
    assert b.search.reallocations >= 1
    assert torch.equal(a.state.pos, b.state.pos) and torch.equal(a.state.vel, b.state.vel)


def test_blocked_run_reports_the_exact_step_of_a_nan():
    def poison(ctx):
        bad = (ctx.state.step == 7)[:, None, None] & (torch.arange(ctx.scene.num_particles) == 3)[None, :, None]
        ctx.vel = torch.where(bad, math.inf, ctx.vel)

    sim = rt.Simulation(10, [R.Custom(poison)])
    with pytest.raises(rt.NonFiniteStateError, match="after step 8: vel at \\(world 0, particle 3\\)"):
        sim.run(20, check_every=6)
    assert int(sim.state.step[0]) == 7  # the state before the bad step
