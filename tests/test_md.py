"""MD-ready starts, thermostats and observables (rdpe_torch.spawn.Crystal, rules.thermostats, observables)."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import observables as ob
from rdpe_torch import rules as R

F64 = torch.float64


def _min_image_distances(pos: torch.Tensor, lengths) -> torch.Tensor:
    box = torch.tensor(lengths, dtype=pos.dtype)
    d = pos[:, None] - pos[None]
    d = d - box * torch.round(d / box)
    return d.norm(dim=-1) + torch.eye(pos.shape[0], dtype=pos.dtype) * 1e9


# ----------------------------------------------------------------------------- starts
@pytest.mark.parametrize("kind, cells, coordination, nn_factor", [
    ("fcc", 3, 12, 1 / math.sqrt(2)), ("bcc", 3, 8, math.sqrt(3) / 2), ("hcp", (3, 2, 2), 12, 1.0),
    ("sc", 4, 6, 1.0), ("hex", (4, 2), 6, 1.0), ("square", 4, 4, 1.0)])
def test_crystal_is_the_lattice_at_the_density(kind, cells, coordination, nn_factor):
    density = 0.8
    n, bounds = rt.crystal_box(kind, cells, density)
    dim = len(bounds[0])
    sim = rt.Simulation(n, [], dim=dim, bounds=bounds, spawn=rt.Spawn(rt.Crystal(kind, density=density)), dtype=F64)
    lengths = sim.scene.lengths
    assert n / math.prod(lengths) == pytest.approx(density, rel=1e-12)
    pos = sim.state.pos[0]
    assert bool(((pos >= torch.tensor(bounds[0])) & (pos < torch.tensor(bounds[1]))).all())
    r = _min_image_distances(pos, lengths)
    nearest = r.min(1).values
    a = (len(rt.spawn.CRYSTALS[kind][1]) / (density * math.prod(rt.spawn.CRYSTALS[kind][0]))) ** (1 / dim)
    assert nearest.min() == pytest.approx(nn_factor * a, rel=1e-9)
    assert nearest.max() == pytest.approx(nn_factor * a, rel=1e-9)  # a perfect, periodic crystal: no defect at the faces
    shell = (r < nearest.min() * 1.001).sum(1)
    assert bool((shell == coordination).all())


def test_crystal_rejects_counts_that_are_not_whole_cells():
    with pytest.raises(ValueError, match=r"num_particles: 400 .*valid counts .*256, 500"):
        rt.Simulation(400, [], bounds=(0, 8), spawn=rt.Spawn(rt.Crystal("fcc")))
    with pytest.raises(ValueError, match="Crystal.density"):
        rt.Simulation(500, [], bounds=(0, 8), spawn=rt.Spawn(rt.Crystal("fcc", density=0.5)))
    with pytest.raises(ValueError, match="Crystal.kind"):
        rt.Simulation(108, [], bounds=(0, 8), spawn=rt.Spawn(rt.Crystal("hex")))
    with pytest.raises(ValueError, match="crystal_box.cells"):
        rt.crystal_box("fcc", 0, 1.0)


def test_maxwell_boltzmann_start_has_no_drift_and_the_exact_temperature():
    n, bounds = rt.crystal_box("fcc", 3, 0.7)
    temps = [0.5, 1.0, 2.0]
    sim = rt.Simulation(n, [], num_worlds=3, bounds=bounds, dtype=F64,
                        spawn=rt.Spawn(rt.Crystal("fcc"), temperature=temps))
    v = sim.state.vel
    assert float(v.sum(1).abs().max()) < 1e-12
    assert ob.temperature(sim.state).tolist() == pytest.approx(temps, rel=1e-12)
    assert not torch.allclose(v[0] / math.sqrt(0.5), v[1])  # worlds draw their own velocities
    # Maxwell-Boltzmann, not a uniform speed: the velocity components' kurtosis is a normal's 3
    comp = (v[2] / math.sqrt(2.0)).reshape(-1)
    assert float((comp ** 4).mean() / (comp ** 2).mean() ** 2) == pytest.approx(3.0, abs=0.5)
    with pytest.raises(ValueError, match="Spawn.temperature"):
        rt.Simulation(n, [], num_worlds=2, bounds=bounds, spawn=rt.Spawn(rt.Crystal("fcc"), temperature=[1.0]))
    with pytest.raises(ValueError, match="Spawn.temperature: give either"):
        rt.Spawn(temperature=1.0, speed=1.0).check(10)


# ----------------------------------------------------------------------------- observables
def _lj_sim(smooth: bool, worlds: int = 2):
    n, bounds = rt.crystal_box("fcc", 3, 0.75)
    rules = [R.LennardJones(sigma=1.0, cutoff=2.5, mode="force_shift" if smooth else "shift"), R.WrapWalls()]
    sim = rt.Simulation(n, rules, num_worlds=worlds, bounds=bounds, dtype=F64, integrator="verlet", dt=0.005,
                        spawn=rt.Spawn(rt.Crystal("fcc", jitter=0.08), temperature=1.0))
    return sim


def _brute_force(sim, smooth: bool):
    """All-pairs minimum-image LJ: pair energy (as the engine shifts it), virial tensor, pair count."""
    st, rc = sim.state, 2.5
    box = torch.tensor(sim.scene.lengths, dtype=F64)
    d = st.pos[:, :, None] - st.pos[:, None]  # x_i - x_j = r_ij
    d = d - box * torch.round(d / box)
    r = d.norm(dim=-1)
    n = st.pos.shape[1]
    m = (r < rc) & ~torch.eye(n, dtype=torch.bool)
    rr = torch.where(m, r, torch.ones_like(r))
    s6 = rr ** -6
    force = 24 / rr * (2 * s6 * s6 - s6)  # -dU/dr
    fc = 24 / rc * (2 * rc ** -12 - rc ** -6)
    u = 4 * (s6 * s6 - s6) - 4 * (rc ** -12 - rc ** -6)
    if smooth:
        force, u = force - fc, u + (rr - rc) * fc
    fvec = (force / rr)[..., None] * d  # force on i from j
    w = 0.5 * torch.einsum("bija,bijc->bac", torch.where(m[..., None], d, 0.0), fvec)
    return 0.5 * torch.where(m, u, 0.0).sum((1, 2)), w, m.sum((1, 2)).to(F64) / 2


@pytest.mark.parametrize("smooth", [False, True])
def test_virial_pressure_and_energy_match_all_pairs(smooth):
    sim = _lj_sim(smooth)
    sim.run(2)
    energy, w, pairs = _brute_force(sim, smooth)
    assert torch.allclose(ob.virial(sim), w, rtol=1e-10, atol=1e-9)
    assert torch.allclose(ob.potential_energy(sim), energy, rtol=1e-12)
    assert torch.allclose(ob.pair_count(sim, 2.5), pairs)
    vol = math.prod(sim.scene.lengths)
    st = sim.state
    expected = (st.pos.shape[1] * ob.temperature(st) + torch.diagonal(w, dim1=1, dim2=2).sum(-1) / 3) / vol
    assert torch.allclose(ob.pressure(sim), expected, rtol=1e-10)
    tensor = ob.pressure_tensor(sim)
    assert torch.allclose(torch.diagonal(tensor, dim1=1, dim2=2).sum(-1) / 3, expected, rtol=1e-10)
    assert torch.allclose(tensor, tensor.transpose(1, 2), atol=1e-12)
    thermo = ob.thermo(sim)
    assert torch.allclose(thermo["pressure"], expected, rtol=1e-10)
    assert torch.allclose(thermo["potential"], energy, rtol=1e-12)


def test_pressure_is_differentiable_in_positions():
    sim = _lj_sim(False, worlds=1)
    pos = sim.state.pos.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(ob.pressure(sim, sim.state.replace(pos=pos)).sum(), pos)
    k, a, h = 7, 1, 1e-6
    shifted = []
    for sign in (1, -1):
        p = sim.state.pos.clone()
        p[0, k, a] += sign * h
        shifted.append(float(ob.pressure(sim, sim.state.replace(pos=p))))
    assert float(grad[0, k, a]) == pytest.approx((shifted[0] - shifted[1]) / (2 * h), rel=1e-5)


def test_pressure_needs_a_periodic_box_and_pair_potentials():
    sim = rt.Simulation(10, [R.LennardJones(sigma=0.1, cutoff=0.25)], bounds=1.0, dtype=F64)
    with pytest.raises(ValueError, match="periodic"):
        ob.pressure(sim)
    sim = rt.Simulation(10, [R.Spring(anchor=[0.0, 0.0, 0.0]), R.WrapWalls()], bounds=1.0, dtype=F64)
    with pytest.raises(ValueError, match=r"rules\[0\] \(Spring\)"):
        ob.virial(sim)


def test_lj_tail_matches_quadrature_and_the_published_values():
    # the values of shared/reference/trials/physics.md for rho 0.776, rc 3
    tail = ob.lj_tail(0.776, 3.0)
    assert tail["energy"] == pytest.approx(-0.2407, abs=1e-4)
    assert tail["pressure"] == pytest.approx(-0.3733, abs=1e-4)
    r = torch.linspace(2.2, 400.0, 2_000_001, dtype=F64)
    u = 4 * (r ** -12 - r ** -6)
    du = 4 * (-12 * r ** -13 + 6 * r ** -7)
    rho = 0.6
    for dim, shell in ((3, 4 * math.pi * r ** 2), (2, 2 * math.pi * r)):
        tail = ob.lj_tail(rho, 2.2, dim=dim)
        energy = 0.5 * rho * torch.trapezoid(u * shell, r)
        press = -rho * rho / (2 * dim) * torch.trapezoid(r * du * shell, r)
        assert tail["energy"] == pytest.approx(float(energy), rel=1e-6)
        assert tail["pressure"] == pytest.approx(float(press), rel=1e-6)


def test_rdf_of_an_ideal_gas_is_one_and_of_a_crystal_peaks_at_the_neighbor_distance():
    sim = rt.Simulation(3000, [R.LennardJones(sigma=0.1, cutoff=1.0, epsilon=0.0), R.WrapWalls()],
                        bounds=(0.0, 10.0), dtype=F64)
    r, g = ob.rdf(sim, bins=10)
    assert g.shape == (1, 10)
    assert float((g[:, 3:] - 1).abs().max()) < 0.1
    with pytest.raises(ValueError, match="r_max"):
        ob.rdf(sim, r_max=2.0)
    n, bounds = rt.crystal_box("fcc", 3, 1.0)
    sim = rt.Simulation(n, [R.LennardJones(sigma=1.0, cutoff=1.5), R.WrapWalls()], bounds=bounds, dtype=F64,
                        spawn=rt.Spawn(rt.Crystal("fcc")))
    r, g = ob.rdf(sim, bins=150)
    a = (4 / 1.0) ** (1 / 3)
    assert float(r[int(g[0].argmax())]) == pytest.approx(a / math.sqrt(2), abs=0.01)


def test_msd_unwraps_periodic_motion():
    sim = rt.Simulation(3, [R.WrapWalls()], bounds=(0.0, 1.0), dt=0.1, dtype=F64,
                        spawn=lambda ctx: {"pos": torch.full((1, 3, 3), 0.5, dtype=F64),
                                           "vel": torch.tensor([[[0.7, 0, 0], [0, -0.3, 0], [0.2, 0.2, 0.2]]], dtype=F64)})
    frames = sim.trajectory(40)["pos"]
    assert float(frames.max()) < 1.0  # wrapped
    t = torch.arange(41, dtype=F64) * 0.1
    expected = (0.49 + 0.09 + 0.12) * t ** 2 / 3
    values = ob.msd(frames, sim.scene.lengths, sim.scene.periodic, remove_drift=False)
    assert torch.allclose(values[:, 0], expected, atol=1e-9)
    assert float(ob.msd(frames, sim.scene.lengths, sim.scene.periodic)[-1, 0]) < float(values[-1, 0])


# ----------------------------------------------------------------------------- thermostats
TARGETS = [0.5, 0.9, 1.3, 2.0]


@pytest.mark.parametrize("rule, removed", [(R.Langevin(friction=50.0), 0), (R.VelocityRescale(tau=0.01), None)])
def test_thermostats_reach_per_world_targets(rule, removed):
    """Free particles (the thermostat alone): the mean kinetic temperature of each of 4 worlds is
    its own target within 1 % (strong coupling, so that the 200 samples are nearly independent:
    one standard error is about 0.2 %)."""
    import dataclasses

    target = torch.tensor(TARGETS, dtype=F64)
    rules = [dataclasses.replace(rule, temperature=target), R.WrapWalls()]
    sim = rt.Simulation(1000, rules, num_worlds=4, bounds=(0.0, 10.0), dtype=F64, dt=0.01, integrator="verlet",
                        spawn=rt.Spawn(rt.Box(), temperature=0.1))
    sim.run(20)
    temps = []
    for _ in range(200):
        sim.step()
        temps.append(ob.temperature(sim.state, removed))
    mean = torch.stack(temps).mean(0)
    assert (mean / target).tolist() == pytest.approx([1.0] * 4, abs=0.01)


def test_langevin_is_baoab_exact_positions_of_a_harmonic_oscillator():
    """BAOAB samples a harmonic oscillator's positions exactly at any stable dt (Leimkuhler &
    Matthews 2013): <x^2> = T / k per axis at omega dt = 1, where other splittings are off by tens of %."""
    target = torch.tensor(TARGETS, dtype=F64)
    for integrator in ("verlet", "euler"):
        rules = [R.Spring(anchor=[0.0, 0.0, 0.0], stiffness=1.0), R.Langevin(temperature=target, friction=1.0)]
        sim = rt.Simulation(1000, rules, num_worlds=4, bounds=5.0, dtype=F64, dt=1.0, integrator=integrator,
                            spawn=rt.Spawn(rt.Gaussian(std=0.5, center=[0.0, 0.0, 0.0])))
        sim.run(20)
        x2 = []
        for _ in range(100):
            sim.step()
            x2.append((sim.state.pos ** 2).mean((1, 2)))
        ratio = torch.stack(x2).mean(0) / target
        assert ratio.tolist() == pytest.approx([1.0] * 4, abs=0.02), integrator


def test_thermostats_are_seeded_per_world():
    def run(worlds, seed):
        rules = [R.Langevin(temperature=1.0), R.VelocityRescale(temperature=1.0), R.WrapWalls()]
        sim = rt.Simulation(50, rules, num_worlds=worlds, bounds=2.0, dtype=F64, seed=seed,
                            spawn=rt.Spawn(temperature=0.5), integrator="verlet", dt=0.01)
        sim.run(5)
        return sim.state.pos

    a, b = run(2, 3), run(3, 3)
    assert torch.equal(a, b[:2])  # a world's noise does not depend on how many worlds run
    assert not torch.equal(a[0], a[1])
    assert not torch.equal(a, run(2, 4)[:2])
    with pytest.raises(ValueError, match="Langevin.friction"):
        rt.Simulation(5, [R.Langevin(friction=0.0)])
    with pytest.raises(ValueError, match="VelocityRescale.removed"):
        rt.Simulation(5, [R.VelocityRescale(removed=-1)])


# ----------------------------------------------------------------------------- validation and speed against error
def test_validation_machinery_on_a_small_state_point():
    """A tiny run of the validation command's point 3 (NIST LFS, T 1.5, rho 0.5): loose bounds,
    it guards the conventions (energy, pressure, temperature, error bars), not the physics."""
    from rdpe_torch.bench import validate as V

    settings = V.Settings(cells={"nist_lammps_lfs2.5": 3}, worlds=1, melt_steps=0, equilibration_steps=30,
                          production_steps=40, sample_every=10, drift_steps=0, blocks=2, melt_temperature=1.5)
    out = V.validate(settings, points=[V.POINTS[2]], drift=False, progress=False)
    p = out["points"][0]
    assert p["num_particles"] == 108
    assert p["energy_per_particle"]["value"] == pytest.approx(-2.41, abs=0.3)  # 70 steps from fcc: not equilibrated
    assert p["pressure"]["value"] == pytest.approx(0.86, abs=0.6)
    assert p["kinetic_temperature"]["value"] == pytest.approx(1.5, rel=0.25)
    assert p["energy_per_particle"]["error"] > 0
    md = V.markdown(out)
    assert "T* 1.5, ρ* 0.5" in md


def test_validation_conventions_of_the_truncated_point():
    """Point 1 runs the truncated potential (mode "none"): U adds the tail to the engine's
    energy, p the tail; the same state under mode "shift" is lower by n_pairs U(rc)."""
    from rdpe_torch.bench import validate as V

    point = V.POINTS[0]
    assert point.mode == "none"
    sim = V.make_point(point, 4, 1, V.QUICK)
    got = V.measure(sim, point)
    n = sim.num_particles
    thermo = ob.thermo(sim, removed=0)
    tail = ob.lj_tail(0.776, 3.0)
    assert float(got["energy"]) == pytest.approx(float(thermo["potential"] / n + tail["energy"]), rel=1e-12)
    assert float(got["pressure"]) == pytest.approx(float(thermo["pressure"] + tail["pressure"]), rel=1e-12)
    shifted = sim.replace(rules=[R.LennardJones(epsilon=1.0, sigma=1.0, cutoff=3.0, mode="shift"), R.WrapWalls()])
    pairs = ob.pair_count(sim, 3.0)
    assert float(shifted.energy()["potential"] + pairs * ob.lj_energy_at(3.0)) == pytest.approx(
        float(thermo["potential"]), rel=1e-12)


def test_block_error_of_independent_samples():
    from rdpe_torch.bench.validate import block_error

    gen = torch.Generator().manual_seed(0)
    x = torch.randn(4000, 4, generator=gen, dtype=F64)
    mean, err = block_error(x, 10)
    assert err == pytest.approx(1 / math.sqrt(16000), rel=0.35)
    assert abs(mean) < 4 * err


def test_speed_error_sees_the_integrators_order():
    """float64 Euler at large dt errs (it is not 'exact'), and the trajectory error against the
    converged reference falls as dt^1 (Euler) and dt^2 (Verlet), within 20 %."""
    from rdpe_torch.bench import speed_error as se

    start = se.lj_start(2, cutoff=1.6, steps=60)
    dts, horizon, ref_dt = (0.004, 0.008, 0.016), 0.08, 0.001
    ref = se.lj_liquid(start, F64, dt=ref_dt, integrator="verlet")
    ref.run(round(horizon / ref_dt))
    for integrator, order in (("euler", 1.0), ("verlet", 2.0)):
        errors = [se.lj_trajectory_error(lambda: se.lj_liquid(start, F64, dt=dt, integrator=integrator), ref, horizon)
                  for dt in dts]
        assert min(errors) > 1e-7
        assert se.convergence_order(dts, errors) == pytest.approx(order, rel=0.2), (integrator, errors)
    sim = se.lj_liquid(start, torch.float32, dt=0.004)
    assert 0 < se.force_error(sim, se.lj_liquid(start, F64, dt=0.004)) < 1e-5


def test_verlet_evaluates_the_conservative_terms_once_per_step():
    """The velocity stage skips the conservative rules (the kicks carry their force), so their pair
    terms are evaluated only at the drifted positions: one evaluation per step, not two."""
    sim = rt.Simulation(100, [R.LennardJones(sigma=0.03, cutoff=0.08), R.Viscosity(radius=0.1), R.WrapWalls()], dim=2,
                        bounds=0.35, integrator="verlet", dt=2e-4, dtype=torch.float64, seed=1)
    sim.run(1)
    seen = []
    evaluate = sim.backend.evaluate

    def counting(terms, *args, **kwargs):
        seen.append(sorted(b.key[1] for b in terms))
        return evaluate(terms, *args, **kwargs)

    sim.backend.evaluate = counting
    sim.run(2)
    lj = [keys for keys in seen if "push" in keys]
    assert len(lj) == 2 and all("push" not in keys for keys in seen if keys not in lj), seen
