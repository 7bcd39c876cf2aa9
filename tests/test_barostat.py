"""Moving the box (``Simulation.set_box``) and the barostat that does it (``rdpe_torch.barostat``)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import observables as ob
from rdpe_torch import rules as R
from rdpe_torch.barostat import StochasticCellRescaling
from rdpe_torch.bench.validate import POINTS, QUICK, make_point
from rdpe_torch.spatial import brute_force_pairs


def _liquid(n: int = 300, seed: int = 0) -> rt.Simulation:
    return rt.Simulation(n, [R.LennardJones(sigma=0.05, cutoff=0.12), R.WrapWalls()], dim=3, bounds=0.5, seed=seed,
                         dtype=torch.float64, integrator="verlet", dt=1e-3)


@pytest.mark.fast
def test_set_box_keeps_fractional_coordinates_and_the_search_finds_every_pair():
    sim = _liquid()
    before = sim.state.pos.clone()
    sim.set_box(([-0.4, -0.45, -0.5], [0.4, 0.45, 0.5]))
    assert sim.scene.lower == (-0.4, -0.45, -0.5) and sim.scene.upper == (0.4, 0.45, 0.5)
    frac_before = (before - (-0.5)) / 1.0
    frac_after = (sim.state.pos - torch.tensor([-0.4, -0.45, -0.5], dtype=torch.float64)) / torch.tensor(
        [0.8, 0.9, 1.0], dtype=torch.float64)
    assert torch.allclose(frac_before, frac_after, atol=1e-14)
    # the rebuilt search against brute force in the new (periodic) box: every pair within the cutoff
    pairs = brute_force_pairs(sim.state.pos[0], 0.12, box=[0.8, 0.9, 1.0])
    assert pairs.shape[1] > 100
    assert float(ob.pair_count(sim, 0.12)[0]) == pairs.shape[1] / 2
    sim.run(5)  # the program was rebuilt for the new box
    assert bool(((sim.state.pos >= torch.tensor(sim.scene.lower, dtype=torch.float64))
                 & (sim.state.pos < torch.tensor(sim.scene.upper, dtype=torch.float64))).all())


@pytest.mark.fast
def test_set_box_without_scaling_moves_no_particle_and_refuses_what_it_cannot_serve():
    sim = _liquid()
    before = sim.state.pos.clone()
    sim.set_box(0.6, scale_positions=False)
    assert torch.equal(sim.state.pos, before)
    with pytest.raises(ValueError, match="bounds"):
        sim.set_box(0.1)  # a period of 0.2 cannot hold a cutoff of 0.12 exactly
    assert sim.scene.upper == (0.6,) * 3 and torch.equal(sim.state.pos, before)  # nothing changed
    copy = sim.replace(dt=5e-4)  # a replaced simulation keeps the moved box
    assert copy.scene.lower == (-0.6,) * 3 and copy.scene.upper == (0.6,) * 3
    with pytest.raises(ValueError, match="bounds"):
        sim.set_box((1.0, -1.0))
    fields = rt.Simulation(10, [R.Drag(k=1.0)], dim=2, fields=[rt.Field("heat", resolution=8)])
    with pytest.raises(ValueError, match="grid fields"):
        fields.set_box(2.0)


@pytest.mark.fast
def test_the_strain_expands_an_over_pressured_box_and_its_noise_has_the_stated_variance():
    berendsen = StochasticCellRescaling(pressure=1.0, temperature=1.0, tau=0.5, compressibility=0.2, noise=False)
    assert berendsen.strain(pressure=2.0, volume=100.0, block=0.05) == pytest.approx(0.2 / 0.5 * 1.0 * 0.05)
    assert berendsen.strain(pressure=0.5, volume=100.0, block=0.05) < 0
    scr = StochasticCellRescaling(pressure=1.0, temperature=1.5, tau=0.5, compressibility=0.2, seed=4)
    draws = torch.tensor([scr.strain(1.0, 1.0, 0.05) for _ in range(4000)], dtype=torch.float64)
    spread = math.sqrt(2 * 1.5 * 0.2 * 0.05 / (1.0 * 0.5))
    assert float(draws.mean()) == pytest.approx(0.0, abs=4 * spread / math.sqrt(4000))  # no drift at P = P0
    assert float(draws.std()) == pytest.approx(spread, rel=0.05)
    again = StochasticCellRescaling(pressure=1.0, temperature=1.5, tau=0.5, compressibility=0.2, seed=4)
    assert [again.strain(1.0, 1.0, 0.05) for _ in range(5)] == draws[:5].tolist()


@pytest.mark.fast
def test_the_strain_samples_the_isobaric_volume_distribution_of_an_ideal_gas():
    """N ideal-gas particles at P = N kT / V: stochastic cell rescaling's stationary volume
    distribution is V^N exp(-P0 V / kT), whose mean is (N + 1) kT / P0 (a kT / V term in the
    ln V update, or a Berendsen-like missing noise, moves it by 20 % or more)."""
    n, kt, p0, h = 4, 1.0, 1.0, 0.01
    scr = StochasticCellRescaling(pressure=p0, temperature=kt, tau=0.5, compressibility=1.0, seed=7, max_strain=10.0)
    volume, total, count = 5.0, 0.0, 0
    for k in range(60000):
        volume *= math.exp(scr.strain(n * kt / volume, volume, h))
        if k >= 2000:
            total, count = total + volume, count + 1
    assert total / count == pytest.approx((n + 1) * kt / p0, rel=0.06)


@pytest.mark.fast
@pytest.mark.parametrize("kwargs, match", [({"tau": 0.0}, "tau"), ({"temperature": -1.0}, "temperature"),
                                           ({"every": 0}, "every"), ({"pressure": math.nan}, "pressure")])
def test_bad_settings_are_refused_by_name(kwargs, match):
    base = {"pressure": 1.0, "temperature": 1.0}
    with pytest.raises(ValueError, match=match):
        StochasticCellRescaling(**{**base, **kwargs})


@pytest.mark.fast
def test_an_open_box_is_refused():
    sim = rt.Simulation(20, [R.LennardJones(sigma=0.05, cutoff=0.12)], dim=3, bounds=0.5)
    with pytest.raises(ValueError, match="periodic"):
        StochasticCellRescaling(pressure=1.0, temperature=1.0).step(sim)


def test_berendsen_brings_a_dilute_lj_liquid_to_the_reference_density():
    """Thol et al.'s cut-and-shifted 2.5 sigma point (T* 1, p* 0.9897 at rho* 0.75): from rho* 0.70,
    108 atoms under Langevin and Berendsen reach rho* 0.75 (the mean of the second half; 108 atoms
    fluctuate by about 2 %, so the bound here is 4 %; the validation command holds 500 atoms to 1 %)."""
    point = POINTS[1]
    sim = make_point(dataclasses.replace(point, density=0.70), 3, 1, QUICK, seed=1)
    sim.set_params("thermostat", temperature=1.0, friction=5.0)
    sim.run(60)
    sim.set_params("thermostat", friction=1.0)
    baro = StochasticCellRescaling(pressure=point.pressure, temperature=1.0, tau=0.2, every=10, noise=False)
    records = baro.run(sim, 800)
    tail = [r["density"] for r in records[len(records) // 2:]]
    assert sum(tail) / len(tail) == pytest.approx(point.density, rel=0.04)
    assert records[0]["density"] > 0.70 + 1e-3  # it compressed the dilute start
