"""The Nosé-Hoover chain thermostat (rdpe_torch.rules.NoseHooverChain) in a small LJ liquid.

The liquid: 108 atoms from an fcc start (3^3 cells) at rho* = 0.75 with Maxwell-Boltzmann
velocities (centre-of-mass momentum removed), linear-force-shifted LJ at 2.5 sigma, velocity
Verlet, float64, reduced units. Four worlds hold four target temperatures. ``N_f = 3 N - 3``
(the rule's default: the total momentum is zero and conserved).

Statistics: one sample of the kinetic temperature scatters by ``sqrt(2 / N_f) = 7.9 %``; its
integrated autocorrelation time under the chain at ``tau = 0.1`` is about 16 steps (0.08 time
units, measured), so the 800 production steps of the quick tests hold about 50 independent
samples per world: one standard error is about 1.1 % for a world's mean temperature and about
10 % for the kinetic-energy variance pooled over the 4 worlds. The quick tolerances are 3 to 4
of those errors; the ``slow`` test runs 10x longer for the 1 % criterion of issue 26.
"""

from __future__ import annotations

import dataclasses

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import observables as ob
from rdpe_torch import rules as R

F64 = torch.float64
TARGETS = (0.8, 1.0, 1.3, 1.7)
DENSITY = 0.75


def liquid(thermostat: R.Rule | None, start: float | tuple[float, ...], *, dt: float = 0.005, worlds: int = 4,
           seed: int = 0) -> rt.Simulation:
    """The small LJ liquid (module docstring) with ``thermostat`` (None: NVE), velocities at ``start``."""
    n, bounds = rt.crystal_box("fcc", 3, DENSITY)
    rules = [R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=2.5, mode="force_shift")]
    rules += [thermostat] if thermostat is not None else []
    rules.append(R.WrapWalls())
    return rt.Simulation(n, rules, num_worlds=worlds, bounds=bounds, dt=dt, integrator="verlet", dtype=F64, seed=seed,
                         spawn=rt.Spawn(rt.Crystal("fcc"), temperature=start))


def sample_kinetic(equilibration: int, production: int, tau: float = 0.1, **chain) -> tuple[torch.Tensor, float]:
    """``(K [production, 4], N_f)``: the chain at the 4 targets, started at 1.6 x each target
    (about half the kinetic energy goes into melting the crystal), sampled every step."""
    target = torch.tensor(TARGETS, dtype=F64)
    sim = liquid(R.NoseHooverChain(temperature=target, tau=tau, **chain), tuple(1.6 * t for t in TARGETS))
    sim.run(equilibration)
    kinetic = []
    for _ in range(production):
        sim.step()
        kinetic.append(ob.kinetic_energy(sim.state))
    return torch.stack(kinetic), float(ob.degrees_of_freedom(sim.state)[0])


@pytest.fixture(scope="module")
def production() -> tuple[torch.Tensor, float]:
    """One 1100-step run shared by the temperature and the fluctuation tests (about 15 s)."""
    return sample_kinetic(300, 800)


def test_each_world_reaches_its_target_temperature(production):
    """(a) The mean kinetic temperature ``2 <K> / N_f`` of each world is its target within 3.5 %
    (about 3 standard errors, module docstring), and the four worlds' mean ratio within 1.5 %.
    Measured: 1.0019, 0.9941, 1.0016, 1.0031."""
    kinetic, dof = production
    ratio = (2 * kinetic.mean(0) / dof) / torch.tensor(TARGETS, dtype=F64)
    assert ratio.tolist() == pytest.approx([1.0] * 4, abs=0.035)
    assert float(ratio.mean()) == pytest.approx(1.0, abs=0.015)


def test_kinetic_energy_fluctuates_canonically(production):
    """(c) ``var(K) = (N_f / 2) T^2`` in the canonical ensemble, pooled over the 4 worlds within
    30 % (3 standard errors), every world within [0.5, 1.6]. This separates a canonical
    thermostat from Berendsen-like rescaling, which reaches the targets as well but suppresses
    the fluctuation. Measured on this run: 1.06 (per world 1.23, 0.95, 1.09, 0.97); the same
    liquid under Berendsen (tau 0.1) gives 0.23 with every mean temperature within 0.2 %, and
    NVE 0.37."""
    kinetic, dof = production
    ratio = kinetic.var(0) / (dof / 2 * torch.tensor(TARGETS, dtype=F64) ** 2)
    assert float(ratio.mean()) == pytest.approx(1.0, abs=0.3), ratio.tolist()
    assert bool((ratio > 0.5).all()) and bool((ratio < 1.6).all()), ratio.tolist()


@pytest.mark.slow
def test_each_world_reaches_its_target_within_one_percent_slow():
    """(a) at issue 26's tolerance: 8000 production steps (about 500 independent samples per
    world, one standard error about 0.35 %), every world within 1 %; var(K) within 10 %.
    Measured (470 s on a loaded core): 1.0010, 0.9959, 1.0006, 0.9981 (block errors 0.14 to
    0.38 %); var(K) ratio 0.99."""
    kinetic, dof = sample_kinetic(300, 8000)
    target = torch.tensor(TARGETS, dtype=F64)
    ratio = (2 * kinetic.mean(0) / dof) / target
    assert ratio.tolist() == pytest.approx([1.0] * 4, abs=0.01)
    fluctuation = kinetic.var(0) / (dof / 2 * target ** 2)
    assert float(fluctuation.mean()) == pytest.approx(1.0, abs=0.1), fluctuation.tolist()


def test_extended_energy_is_conserved():
    """(b) ``H' = K + U + chain_energy`` stays constant while the chain removes heat.

    Two worlds start at twice their targets (1.0 and 1.7) and run 400 steps at dt = 0.002: the
    chain removes 0.5 to 1.1 energy units per particle. Velocity Verlet conserves only a shadow
    energy, so ``H'`` fluctuates at O(dt^2); the chain's propagator adds errors of order
    ``(dt / tau)^2`` times the chain's own (small) energy, so the bound is the NVE run's own
    deviation from the same start at the same dt: ``max |H'(t) - H'(0)| / N`` at most 1.5 x the
    NVE ``max |E(t) - E(0)| / N`` (measured: 2.9e-4 and 5.3e-4, NVE 3.5e-4 and 8.7e-4; both
    fall 4x when dt halves; H' ends 4e-5 and 2e-5 per particle from its start), and under
    0.2 % of the heat the chain moved (0.38 and 1.10 per particle)."""
    target = torch.tensor([1.0, 1.7], dtype=F64)
    start = (2.0, 3.4)
    sim = liquid(R.NoseHooverChain(temperature=target, tau=0.2), start, dt=0.002, worlds=2)
    nve = liquid(None, start, dt=0.002, worlds=2)
    n = sim.num_particles
    rule = sim.rules[1]

    def extended() -> torch.Tensor:
        return sim.energy()["total"] + rule.chain_energy(sim.state, sim.inputs)

    h0, e0, nve0 = extended(), sim.energy()["total"], nve.energy()["total"]
    deviation = torch.zeros(2, dtype=F64)
    nve_deviation = torch.zeros(2, dtype=F64)
    for _ in range(400):
        sim.step()
        nve.step()
        deviation = torch.maximum(deviation, (extended() - h0).abs() / n)
        nve_deviation = torch.maximum(nve_deviation, (nve.energy()["total"] - nve0).abs() / n)
    heat = (e0 - sim.energy()["total"]) / n
    assert bool((heat > 0.3).all()), heat.tolist()  # the chain did work
    assert bool((deviation <= 1.5 * nve_deviation).all()), (deviation.tolist(), nve_deviation.tolist())
    assert bool((deviation < 2e-3 * heat).all()), (deviation.tolist(), heat.tolist())


def _reference_trajectory(x: torch.Tensor, v: torch.Tensor, chain: torch.Tensor, *, stiffness: float, kt: float,
                          tau: float, dof: float, time: float, dt: float) -> tuple[torch.Tensor, ...]:
    """Classical RK4 of the Nosé-Hoover chain equations (the rule's docstring), written out
    independently, for particles in the harmonic well ``U = stiffness |x|^2 / 2``."""
    m = chain.shape[0] // 2
    q = torch.tensor([dof * kt * tau ** 2] + [kt * tau ** 2] * (m - 1), dtype=F64)

    def rates(x, v, xi, vxi):
        kinetic = 0.5 * (v * v).sum()
        force = torch.empty_like(vxi)
        force[0] = (2 * kinetic - dof * kt) / q[0]
        force[1:] = (q[:-1] * vxi[:-1] ** 2 - kt) / q[1:]
        force[:-1] = force[:-1] - vxi[:-1] * vxi[1:]
        return v, -stiffness * x - vxi[0] * v, vxi, force

    y = (x, v, chain[:m].clone(), chain[m:].clone())
    for _ in range(round(time / dt)):
        k1 = rates(*y)
        k2 = rates(*(a + dt / 2 * b for a, b in zip(y, k1)))
        k3 = rates(*(a + dt / 2 * b for a, b in zip(y, k2)))
        k4 = rates(*(a + dt * b for a, b in zip(y, k3)))
        y = tuple(a + dt / 6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
    return y


@pytest.mark.parametrize("chain, yoshida", [(3, 1), (4, 3), (1, 1)])
def test_trajectory_matches_an_independent_integration_of_the_equations(chain, yoshida):
    """Eight particles in a harmonic well, the chain started off rest: the rule's positions,
    velocities and chain after 0.5 time units at dt = 1e-3 match an RK4 integration of the
    equations of motion at dt = 2.5e-4 within 2e-5 (measured: 1e-7 to 1.1e-5, falling 4x when dt
    halves, the splitting's O(dt^2); a wrong sign, mass or coupling is off by 1e-2 or more)."""
    n, kt, tau, stiffness = 8, 1.0, 0.5, 4.0
    x0 = torch.linspace(-1, 1, n * 3, dtype=F64).reshape(n, 3).roll(5)
    v0 = torch.cos(torch.arange(n * 3, dtype=F64)).reshape(n, 3) * 1.5
    c0 = torch.tensor([0.1 * (j + 1) for j in range(chain)] + [0.3, -0.2, 0.5, -0.1][:chain], dtype=F64)

    def spawn(ctx):
        return {"pos": x0[None].clone(), "vel": v0[None].clone(), "nhc": c0.expand(1, n, 2 * chain).clone()}

    rules = [R.Spring(anchor=[0.0, 0.0, 0.0], stiffness=stiffness),
             R.NoseHooverChain(temperature=kt, tau=tau, chain=chain, yoshida=yoshida, removed=0)]
    sim = rt.Simulation(n, rules, bounds=4.0, dt=1e-3, integrator="verlet", dtype=F64, spawn=spawn)
    sim.run(500)
    x, v, xi, vxi = _reference_trajectory(x0, v0, c0, stiffness=stiffness, kt=kt, tau=tau, dof=3.0 * n, time=0.5,
                                          dt=2.5e-4)
    state = sim.state.channels["nhc"][0, 0]
    torch.testing.assert_close(sim.state.pos[0], x, rtol=0, atol=2e-5)
    torch.testing.assert_close(sim.state.vel[0], v, rtol=0, atol=2e-5)
    torch.testing.assert_close(state, torch.cat([xi, vxi]), rtol=0, atol=2e-5)
    assert float((vxi - c0[chain:]).abs().max()) > 0.05  # the chain did move


def test_chain_state_is_carried_deterministic_and_momentum_stays_zero():
    """The chain lives in its channel (``xi_1..xi_M, v_xi_1..v_xi_M``, the same on every slot);
    runs are deterministic (the seed changes nothing but the start); a world does not depend on
    how many worlds run beside it; the zero total momentum stays zero; a split run equals one run."""
    rule = R.NoseHooverChain(temperature=torch.tensor([1.0, 1.5], dtype=F64), tau=0.2, chain=4)
    sim = liquid(rule, (1.0, 1.5), worlds=2)
    sim.run(20)
    chain = sim.state.channels["nhc"]
    assert chain.shape == (2, sim.num_particles, 8)
    assert torch.equal(chain, chain[:, :1].expand_as(chain))
    assert bool((chain[:, 0, 4:] != 0).all())  # every element's v_xi moved
    assert float(sim.state.vel.sum(1).abs().max()) < 1e-10
    again = liquid(rule, (1.0, 1.5), worlds=2)
    again.run(10)
    again.run(10)
    assert torch.equal(again.state.pos, sim.state.pos) and torch.equal(again.state.channels["nhc"], chain)
    alone = liquid(dataclasses.replace(rule, temperature=1.0), 1.0, worlds=1)
    alone.run(20)
    torch.testing.assert_close(alone.state.pos[0], sim.state.pos[0], rtol=0, atol=1e-12)


def test_plain_nose_hoover_and_yoshida_orders_conserve_the_extended_energy():
    """M = 1 (plain Nosé-Hoover) and the Suzuki-Yoshida factorizations (3, 5, 7 weights, 2
    loops) integrate the same equations: ``H'`` stays within 2e-3 per particle over 100 steps
    from an equilibrium-ish start, and the higher orders agree with the default to O(dt^2)."""
    target = 1.2
    ends = {}
    for chain, loops, yoshida in ((1, 1, 1), (3, 1, 1), (3, 2, 3), (3, 1, 5), (3, 1, 7)):
        sim = liquid(R.NoseHooverChain(temperature=target, tau=0.2, chain=chain, loops=loops, yoshida=yoshida),
                     2.0, dt=0.002, worlds=1)
        rule = sim.rules[1]
        h0 = sim.energy()["total"] + rule.chain_energy(sim.state)
        sim.run(100)
        h1 = sim.energy()["total"] + rule.chain_energy(sim.state)
        assert float((h1 - h0).abs()[0]) / sim.num_particles < 2e-3, (chain, loops, yoshida)
        ends[(chain, loops, yoshida)] = ob.temperature(sim.state)
    for key in ((3, 2, 3), (3, 1, 5), (3, 1, 7)):
        assert float(ends[key][0]) == pytest.approx(float(ends[(3, 1, 1)][0]), rel=1e-3)


def test_parameter_errors_name_the_argument():
    with pytest.raises(ValueError, match="NoseHooverChain.chain"):
        rt.Simulation(5, [R.NoseHooverChain(chain=0)])
    with pytest.raises(ValueError, match="NoseHooverChain.loops"):
        rt.Simulation(5, [R.NoseHooverChain(loops=0)])
    with pytest.raises(ValueError, match="NoseHooverChain.yoshida"):
        rt.Simulation(5, [R.NoseHooverChain(yoshida=2)])
    with pytest.raises(ValueError, match="NoseHooverChain.tau"):
        rt.Simulation(5, [R.NoseHooverChain(tau=0.0)])
    with pytest.raises(ValueError, match="NoseHooverChain.temperature"):
        rt.Simulation(5, [R.NoseHooverChain(temperature=-1.0)])
    with pytest.raises(ValueError, match="NoseHooverChain.removed"):
        rt.Simulation(5, [R.NoseHooverChain(removed=-1)])
    with pytest.raises(ValueError, match="NoseHooverChain.channel"):
        rt.Simulation(5, [R.NoseHooverChain()], channels={"nhc": 2})


def test_validation_runs_with_the_chain():
    """``python -m rdpe_torch.bench.validate --thermostat nhc``'s machinery on a tiny point 3
    (as tests/test_md.py's Langevin check: loose bounds, 70 steps from fcc)."""
    from rdpe_torch.bench import validate as V

    settings = V.Settings(cells={"nist_lammps_lfs2.5": 3}, worlds=1, melt_steps=0, equilibration_steps=30,
                          production_steps=40, sample_every=10, drift_steps=0, blocks=2, melt_temperature=1.5,
                          thermostat="nhc")
    out = V.validate(settings, points=[V.POINTS[2]], drift=False, progress=False)
    p = out["points"][0]
    assert p["thermostat"] == "nhc" and p["num_particles"] == 108
    assert p["energy_per_particle"]["value"] == pytest.approx(-2.41, abs=0.3)
    assert p["kinetic_temperature"]["value"] == pytest.approx(1.5, rel=0.25)
    with pytest.raises(ValueError, match="Settings.thermostat"):
        V.make_point(V.POINTS[2], 3, 1, dataclasses.replace(settings, thermostat="berendsen"))
