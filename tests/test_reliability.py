"""Silent wrong results and unclear failures found by attacking the engine (issue 15), each
pinned by a test that failed before its fix."""

from __future__ import annotations

import re
import warnings

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch import random as rnd


# ----------------------------------------------------------------------------- radii that grow
def test_a_learned_radius_is_searched_from_its_initial_value():
    sim = rt.Simulation(400, [R.Separate(radius=0.05, strength=3.0)], seed=4)
    module = rt.SimModule(sim, {"Separate.radius": 0.2})
    fresh = rt.Simulation(400, [R.Separate(radius=0.2, strength=3.0)], seed=4)
    torch.testing.assert_close(module(steps=1).pos, fresh.step().pos, rtol=0, atol=1e-6)
    assert sim.search.radius >= 0.2


def test_a_learned_radius_that_grows_during_training_widens_the_search():
    sim = rt.Simulation(300, [R.Separate(radius=0.05, strength=3.0)], seed=4, dtype=torch.float64)
    module = rt.SimModule(sim, {"Separate.radius": 0.05})
    module(steps=1)
    with torch.no_grad():
        module.params["Separate__radius"].fill_(0.2)  # as an optimizer step would
    fresh = rt.Simulation(300, [R.Separate(radius=0.2, strength=3.0)], seed=4, dtype=torch.float64)
    torch.testing.assert_close(module(steps=1).pos, fresh.step().pos, rtol=0, atol=1e-12)


def test_a_radius_tensor_grown_in_place_is_followed_by_the_search():
    radius = torch.tensor([0.05])
    grown = rt.Simulation(400, [R.Separate(radius=radius, strength=3.0)], seed=4)
    radius.fill_(0.2)
    grown.step()
    fresh = rt.Simulation(400, [R.Separate(radius=0.2, strength=3.0)], seed=4)
    fresh.step()
    assert torch.equal(grown.state.pos, fresh.state.pos)
    assert grown.search.radius >= 0.2


# ----------------------------------------------------------------------------- Verlet and velocity bounds
def test_verlet_keeps_speed_limits():
    sim = rt.make("molecular_soup", 1500, integrator="verlet", seed=0)
    sim.run(10)
    assert float(sim.state.vel.norm(dim=-1).max()) <= 2.0 * (1 + 1e-5)


# ----------------------------------------------------------------------------- gradients
def test_exploding_gradients_raise_naming_the_parameter_and_step():
    sim = rt.Simulation(125, [R.LennardJones(epsilon=2.0, sigma=0.04, cutoff=0.1), R.BounceWalls()], bounds=0.3,
                        spawn=rt.Spawn(rt.Lattice(jitter=0.3), speed=(0.0, 0.3)), seed=0, integrator="verlet")
    module = rt.SimModule(sim, ["LennardJones.epsilon"])
    final = module(steps=20)
    assert bool(torch.isfinite(final.pos).all())  # the forward pass is finite...
    with pytest.raises(rt.NonFiniteGradientError, match=r"LennardJones\.epsilon.*at step \d+ of 20"):
        final.pos.square().mean().backward()  # ...its gradient is not


def test_finite_gradients_pass_the_watch():
    sim = rt.make("boids", 200, seed=1, dtype=torch.float64)
    module = rt.SimModule(sim, ["Separate.strength"])
    module(steps=5).pos.square().mean().backward()
    assert torch.isfinite(module.params["Separate__strength"].grad)


# ----------------------------------------------------------------------------- parameter and seed checks
@pytest.mark.parametrize("rule,where", [
    (lambda: R.Separate(radius=torch.tensor([-0.1, 0.1])), "Separate.radius"),
    (lambda: R.Drag(k=torch.tensor([-50.0, 1.0])), "Drag.k"),
    (lambda: R.Separate(strength=torch.tensor([1.0, float("nan")])), "Separate.strength"),
    (lambda: R.Collide(restitution=torch.tensor([0.5, -1.0])), "Collide.restitution"),
])
def test_tensor_parameters_are_checked_for_their_values(rule, where):
    with pytest.raises(ValueError, match=re.escape(where)):
        rt.Simulation(10, [rule()], num_worlds=2)
    sim = rt.Simulation(10, [R.Separate(), R.Drag(), R.Collide()], num_worlds=2)
    name, field = where.split(".")
    with pytest.raises(ValueError, match=re.escape(where)):
        sim.set_params(name, **{field: getattr(rule(), field)})


def test_every_bit_of_a_seed_counts_and_bad_seeds_are_named():
    pos = lambda seed: rt.make("boids", 50, seed=seed).state.pos  # noqa: E731
    assert not torch.equal(pos(2**32), pos(0))
    assert not torch.equal(pos(2**64), pos(0)) and not torch.equal(pos(2**70), pos(2**64))
    assert torch.equal(pos(12345), pos(12345))
    with pytest.raises(TypeError, match="seed: expected a non-negative int, got float 1.5"):
        rt.make("boids", 10, seed=1.5)
    with pytest.raises(ValueError, match="seed: expected a non-negative int, got -1"):
        rt.make("boids", 10, seed=-1)


# ----------------------------------------------------------------------------- blow-ups
def test_an_energy_blow_up_of_a_conservative_scene_warns():
    sim = rt.Simulation(200, [R.LennardJones(epsilon=2.0, sigma=0.04, cutoff=0.1), R.BounceWalls()], bounds=0.15,
                        spawn=rt.Spawn(rt.Box()), seed=0, dt=0.01)
    with pytest.warns(RuntimeWarning, match="total energy of world 0 grew"):
        sim.run(100)


def test_stable_scenes_do_not_warn():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rt.make("galaxy", 300).run(130)
        rt.make("molecular_soup", 300, integrator="verlet").run(130)


# ----------------------------------------------------------------------------- dtypes
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_half_precision_is_refused_up_front_naming_the_dtype(dtype):
    with pytest.raises(ValueError, match=re.escape(f"dtype: {dtype} is not supported")):
        rt.Simulation(10, [R.Gravity()], dtype=dtype)


@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_random_numbers_in_half_precision_are_finite_and_in_range(dtype):
    seed = rnd.derive_seeds(0, 2)
    u = rnd.uniform(seed, torch.zeros_like(seed), 3, (4000,), dtype)
    z = rnd.normal(seed, torch.zeros_like(seed), 3, (4000,), dtype)
    assert u.dtype == dtype and bool((u >= 0).all() & (u <= 1).all())
    assert bool(torch.isfinite(z).all()) and 0.8 < float(z.float().std()) < 1.2


# ----------------------------------------------------------------------------- unclear failures
def test_spawned_type_ids_beyond_a_rule_are_a_clear_error():
    spawn = lambda ctx: {"pos": torch.rand(1, 10, 2), "type": torch.full((1, 10), 7)}  # noqa: E731
    with pytest.raises(ValueError, match=r"spawn: type ids reach 7, but rules\[0\] \(InteractionMatrix\)"):
        rt.Simulation(10, [R.InteractionMatrix(strength=[[1.0, 0.0], [0.0, 1.0]])], dim=2, spawn=spawn)


def test_unknown_trajectory_fields_are_named():
    with pytest.raises(ValueError, match="fields: the state has no field 'temperature'"):
        rt.make("boids", 10).trajectory(3, fields=("pos", "temperature"))


def test_presets_take_a_dt_and_name_too_small_sizes():
    assert rt.make("slime_mold", 100, dt=0.01).dt == 0.01
    with pytest.raises(ValueError, match="n: the infection scene starts 10 infected particles"):
        rt.make("infection", 5)
    with pytest.raises(ValueError, match="n: the predator_prey scene has 20 predators"):
        rt.make("predator_prey", 5)


def test_radius_graph_arguments_are_checked_at_the_boundary():
    x = torch.rand(100, 3)
    with pytest.raises(ValueError, match="chunk_size: expected a positive int"):
        rt.radius_graph(x, 0.2, chunk_size=0)
    with pytest.raises(ValueError, match="r: expected a positive finite number, got True"):
        rt.radius_graph(x, True)
    with pytest.raises(ValueError, match="num_workers"):
        rt.radius_graph(x, 0.2, num_workers=0)
    far = torch.rand(2000, 3, dtype=torch.float64) * 1e6  # 4e6 cells along x: no Morton key needed here
    assert rt.radius_graph(far, 1.0).shape == (2, 0)


def test_a_generous_cap_costs_memory_by_the_true_degree():
    from rdpe_torch.spatial import Grid, NeighborCapacity, SpatialHash, find_neighbors

    x = torch.rand(3000, 3)
    grid = Grid.around(x, 0.1)
    table = SpatialHash(grid).build(x)
    capped = find_neighbors(table, x, 0.1, NeighborCapacity(0, 1), max_neighbors=10**6, method="compact")
    assert capped.width == int(capped.count.max()) < 100  # not a [3000, 10**6] list
    exact = rt.radius_graph(x, 0.1)
    assert torch.equal(rt.radius_graph(x, 0.1, max_num_neighbors=10**6), exact)


@pytest.mark.parametrize("name", ["VmasTag.agents", "", "é-ß", "流れ", "emoji 🦀"])
def test_a_stream_id_is_fnv1a_of_the_utf8_name(name):
    h = 0x811C9DC5
    for byte in name.encode():
        h = ((h ^ byte) * 0x01000193) & 0xFFFFFFFF
    assert rnd.stream_id(name) == h
