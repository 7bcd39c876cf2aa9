"""Fields: deposit/sample/consume, diffusion against the analytic spreading, decay, stability,
Gray-Scott patterns and a float64 reference, the field rules, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import fields as F
from rdpe_torch import rules as R

gen = torch.Generator().manual_seed(5)


def grid2d(n=32, periodic=False, components=1, diffusion=0.0, decay=0.0, method="explicit", lower=(0.0, 0.0),
           upper=(1.0, 1.0), **kw):
    spec = F.Field("f", n, components=components, diffusion=diffusion, decay=decay,
                   boundary="periodic" if periodic else "zero_flux", method=method, **kw)
    return F.field_grid(spec, 2, lower, upper, (periodic, periodic))


@pytest.mark.parametrize("periodic", [False, True])
def test_nearest_deposit_then_sample_returns_what_was_deposited(periodic):
    g = grid2d(16, periodic)
    cells = torch.randperm(256, generator=gen)[:40]
    centers = torch.stack([(cells // 16 + 0.5) / 16, (cells % 16 + 0.5) / 16], -1)[None].double()
    amount = torch.rand(1, 40, generator=gen, dtype=torch.float64)
    field = F.deposit(g, centers, amount, "nearest")
    assert torch.equal(F.sample(g, field, centers, "nearest")[..., 0], amount)
    assert torch.allclose(field.sum(), amount.sum(), rtol=0, atol=1e-12)


@pytest.mark.parametrize("periodic", [False, True])
def test_linear_deposit_conserves_mass_and_sampling_is_unbiased(periodic):
    g = grid2d(32, periodic)
    pos = torch.rand(2, 500, 2, generator=gen, dtype=torch.float64)
    amount = torch.rand(2, 500, generator=gen, dtype=torch.float64)
    field = F.deposit(g, pos, amount, "linear")
    assert torch.allclose(field.sum((1, 2, 3)), amount.sum(1), atol=1e-12)
    # a linear field is reproduced exactly between cell centers (no half-cell bias)
    x = (torch.arange(32, dtype=torch.float64) + 0.5) / 32
    ramp = (3.0 * x[:, None] + 2.0 * x[None, :])[None, None]
    inner = 1 / 32 + torch.rand(1, 200, 2, generator=gen, dtype=torch.float64) * (1 - 2 / 32)
    got = F.sample(g, ramp, inner)[..., 0]
    assert torch.allclose(got, 3.0 * inner[..., 0] + 2.0 * inner[..., 1], atol=1e-12)


def test_analytic_gradient_matches_finite_differences():
    g = grid2d(24, periodic=True)
    field = torch.rand(1, 2, 24, 24, generator=gen, dtype=torch.float64)
    pos = torch.rand(1, 100, 2, generator=gen, dtype=torch.float64)
    grad = F.gradient(g, field, pos)
    h = 1e-7
    for axis in range(2):
        e = torch.zeros(2, dtype=torch.float64)
        e[axis] = h
        fd = (F.sample(g, field, pos + e) - F.sample(g, field, pos - e)) / (2 * h)
        assert torch.allclose(grad[..., axis], fd, atol=1e-5)


def test_consume_never_takes_more_than_is_there():
    g = grid2d(8)
    field = torch.zeros(1, 1, 8, 8, dtype=torch.float64)
    field[0, 0, 3, 3] = 2.0
    pos = torch.full((1, 50, 2), (3.5 / 8), dtype=torch.float64)  # 50 particles in cell (3, 3)
    taken, removed = F.consume(g, field, pos, torch.full((1, 50), 0.1, dtype=torch.float64))
    assert torch.allclose(taken.sum(), torch.tensor(2.0, dtype=torch.float64))  # 5.0 asked, 2.0 there
    assert torch.allclose(taken, torch.full_like(taken, 0.04))  # an equal share each
    assert (field - removed).min() >= 0 and torch.allclose((field - removed).sum(), torch.tensor(0.0, dtype=torch.float64))


def test_diffusion_conserves_mass_and_spreads_like_the_analytic_gaussian():
    n, d, t = 64, 1e-3, 2.0
    g = grid2d(n, periodic=False, diffusion=d)
    field = torch.zeros(1, 1, n, n, dtype=torch.float64)
    field[0, 0, n // 2, n // 2] = 1.0  # a point source at (0.5078, 0.5078)
    dt = 0.1
    for _ in range(int(t / dt)):
        field = F.advance_field(g, field, dt)
    assert abs(float(field.sum()) - 1.0) < 1e-12  # zero-flux walls conserve mass
    x = (torch.arange(n, dtype=torch.float64) + 0.5) / n
    marginal = field[0, 0].sum(1)
    mean = float((marginal * x).sum())
    var = float((marginal * (x - mean) ** 2).sum())
    assert abs(var - 2 * d * t) / (2 * d * t) < 1e-3  # the discrete heat equation spreads as 2 D t
    gauss = torch.exp(-((x - mean) ** 2) / (4 * d * t))
    gauss = gauss / gauss.sum()
    assert float((marginal - gauss).abs().sum()) < 0.01  # stated error: L1 of the profile below 1%


def test_spectral_diffusion_matches_explicit_and_is_stable_at_large_dt():
    g_exp = grid2d(32, periodic=True, diffusion=5e-4)
    g_spec = grid2d(32, periodic=True, diffusion=5e-4, method="spectral")
    field = torch.rand(1, 1, 32, 32, generator=gen, dtype=torch.float64)
    a = field
    for _ in range(200):  # explicit, in small steps: converges to the exact (semi-discrete) solution
        a = F.advance_field(g_exp, a, 0.05 / 200)
    b = F.advance_field(g_spec, field, 0.05)  # one exact step
    assert torch.allclose(a, b, atol=1e-4)
    big = F.advance_field(g_spec, field, 5000.0)  # slowest mode: exp(-D (2 pi)^2 t) ~ 1e-43
    assert torch.allclose(big, field.mean().expand_as(big), atol=1e-6) and abs(float(big.sum() - field.sum())) < 1e-9


def test_decay_matches_exp_minus_k_t():
    g = grid2d(8, decay=0.7)
    field = torch.ones(1, 1, 8, 8, dtype=torch.float64)
    for _ in range(30):
        field = F.advance_field(g, field, 0.1)
    assert torch.allclose(field, torch.full_like(field, math.exp(-0.7 * 3.0)), rtol=1e-12)


def test_stability_check_fires_where_it_must():
    spec = F.Field("f", 64, diffusion=1.0, max_substeps=8)
    with pytest.raises(ValueError, match="sub-steps for a stable explicit diffusion"):
        rt.Simulation(0, [], dim=2, fields=[spec], dt=0.1)
    grid = F.field_grid(F.Field("f", 64, diffusion=1e-4), 2, (0.0, 0.0), (1.0, 1.0), (False, False))
    assert grid.substeps(0.01) == 1 and grid.substeps(1.0) > 1
    with pytest.raises(ValueError, match="spectral.*periodic"):
        rt.Simulation(0, [], dim=2, fields=[F.Field("f", 16, diffusion=1e-3, method="spectral", boundary="zero_flux")])


def _labyrinth_start(shape):
    g = torch.Generator().manual_seed(0)
    v = torch.zeros(shape, dtype=torch.float64)
    v[0] = 1.0
    for _ in range(6):
        i, j = torch.randint(2, shape[1] - 6, (2,), generator=g).tolist()
        v[0, i:i + 4, j:j + 4] = 0.5
        v[1, i:i + 4, j:j + 4] = 0.25
    return v + 0.01 * torch.rand(shape, generator=g, dtype=torch.float64)


def test_gray_scott_forms_a_labyrinth_with_the_expected_wavelength():
    field = F.Field("gs", 64, components=2, diffusion=(2e-5, 1e-5), reaction=F.gray_scott(0.04, 0.06),
                    initial=_labyrinth_start, boundary="periodic")
    sim = rt.Simulation(0, [], dim=2, bounds=(0.0, 1.25), fields=[field], dt=1.0)
    sim.run(5000)
    v = sim.state.fields["gs"][0, 1].double()
    assert v.std() > 0.05  # a pattern, not the uniform state
    power = torch.fft.rfft2(v - v.mean()).abs() ** 2
    power[0, 0] = 0
    ky = torch.fft.fftfreq(64, d=1.25 / 64)
    kx = torch.fft.rfftfreq(64, d=1.25 / 64)
    k = torch.sqrt(ky[:, None] ** 2 + kx[None, :] ** 2).flatten()[power.flatten().argmax()]
    wavelength = 1 / float(k)
    assert 0.09 < wavelength < 0.2, wavelength  # Pearson's stripes: about 0.14 units at these D


def test_gray_scott_solver_agrees_with_a_float64_numpy_reference():
    field = F.Field("gs", 32, components=2, diffusion=(2e-5, 1e-5), reaction=F.gray_scott(0.035, 0.065),
                    initial=_labyrinth_start, boundary="periodic")
    sim = rt.Simulation(0, [], dim=2, bounds=(0.0, 0.625), fields=[field], dt=1.0, dtype=torch.float32)
    u, v = (x.numpy() for x in _labyrinth_start((2, 32, 32)))
    dx = 0.625 / 32
    steps = sim.scene.fields["gs"].substeps(1.0)

    def lap(a):
        return (np.roll(a, 1, 0) + np.roll(a, -1, 0) + np.roll(a, 1, 1) + np.roll(a, -1, 1) - 4 * a) / dx ** 2

    for _ in range(10):
        for _ in range(steps):
            uvv = u * v * v
            u, v = (u + (2e-5 * lap(u) - uvv + 0.035 * (1 - u)) / steps,
                    v + (1e-5 * lap(v) + uvv - (0.035 + 0.065) * v) / steps)
        sim.step()
    got = sim.state.fields["gs"][0].double().numpy()
    assert np.abs(got[0] - u).max() < 1e-5 and np.abs(got[1] - v).max() < 1e-5


def test_field_rules_in_a_simulation():
    spec = rt.Field("food", 16, diffusion=0.0)
    rules = [R.Sense(field="food", channel="smell"), R.Consume(field="food", rate=1.0, channel="eaten"),
             R.Gradient(field="food", strength=1.0), R.Deposit(field="food", amount=0.0)]
    def start(shape):
        x = (torch.arange(16, dtype=torch.float64) + 0.5) / 16 * 2 - 1
        return x[None, :, None].expand(1, 16, 16).clone() + 1.0  # grows with x

    spec = rt.Field("food", 16, initial=start)
    sim = rt.Simulation(3, rules, dim=2, fields=[spec], channels={"smell": 0, "eaten": 0}, dtype=torch.float64,
                        spawn=lambda ctx: {"pos": torch.tensor([[[0.0, 0.0], [0.5, 0.0], [-0.5, 0.3]]], dtype=torch.float64)})
    before = sim.state.fields["food"].sum()
    sim.step()
    smell = sim.state.channels["smell"][0]
    assert smell[1] > smell[0] > smell[2]  # more food toward +x
    assert (sim.state.vel[0, :, 0] > 0).all()  # chemotaxis up the gradient
    eaten = sim.state.channels["eaten"][0]
    assert torch.allclose(eaten, torch.full_like(eaten, sim.dt))
    assert torch.allclose(before - sim.state.fields["food"].sum(), eaten.sum())
    with pytest.raises(ValueError, match="no field 'nope'"):
        rt.Simulation(3, [R.Deposit(field="nope")], dim=2, fields=[spec])


def test_physarum_turns_toward_the_trail():
    trail = rt.Field("trail", 64, initial=lambda shape: torch.zeros(shape))
    rules = [R.Physarum(field="trail", speed=1.0, sensor_angle=math.pi / 4, sensor_distance=0.1,
                        rotation_angle=math.pi / 4)]
    sim = rt.Simulation(1, rules, dim=2, fields=[trail], dtype=torch.float64,
                        spawn=lambda ctx: {"pos": torch.zeros(1, 1, 2, dtype=torch.float64),
                                           "vel": torch.tensor([[[1.0, 0.0]]], dtype=torch.float64)})
    field = sim.state.fields["trail"].clone()
    left = torch.tensor([0.1 * math.cos(math.pi / 4), 0.1 * math.sin(math.pi / 4)])
    cell = ((left + 1) / 2 * 64).long()
    field[0, 0, cell[0], cell[1]] = 10.0  # a trail at the left sensor
    sim.set_state(sim.state.replace(fields={"trail": field}))
    sim.step()
    heading = sim.state.vel[0, 0]
    assert heading[1] > 0 and torch.allclose(heading.norm(), torch.tensor(1.0, dtype=torch.float64))


def _fireflies(n: int, coupling: float, phases: torch.Tensor, threshold: float = 0.0):
    light = rt.Field("light", 8, decay=0.0)
    rules = [R.Sync(field="light", frequency=1.0, emit_amount=0.5, coupling=coupling,
                    detection_threshold=threshold, fired="fired")]
    return rt.Simulation(n, rules, dim=2, fields=[light], channels={"phase": 0, "fired": 0}, dtype=torch.float64,
                         dt=0.01, spawn=lambda ctx: {"pos": torch.zeros(1, n, 2, dtype=torch.float64),
                                                     "vel": torch.zeros(1, n, 2, dtype=torch.float64),
                                                     "phase": phases[None].to(torch.float64)})


def test_sync_oscillators_fire_at_their_frequency_and_emit_into_the_field():
    phases = torch.tensor([0.1, 1.0, 3.0, 6.0])  # none a multiple of one step from firing
    sim = _fireflies(4, coupling=0.0, phases=phases)
    fires = torch.zeros(4, dtype=torch.float64)
    for _ in range(300):  # 3 s at 1 Hz
        sim.step()
        fires += sim.state.channels["fired"][0]
    assert torch.equal(fires, torch.full((4,), 3.0, dtype=torch.float64))
    expected = torch.remainder(phases.double() + 2 * math.pi * 3.0, 2 * math.pi)
    assert torch.allclose(sim.state.channels["phase"][0], expected, atol=1e-9)
    assert torch.allclose(sim.state.fields["light"].sum(), torch.tensor(0.5 * 12, dtype=torch.float64))


def test_sync_coupling_advances_phases_only_above_the_threshold():
    phases = torch.tensor([1.0, 2.0])
    free = _fireflies(2, coupling=0.0, phases=phases)
    coupled = _fireflies(2, coupling=2.0, phases=phases)
    blind = _fireflies(2, coupling=2.0, phases=phases, threshold=100.0)
    for sim in (free, coupled, blind):
        sim.set_state(sim.state.replace(fields={"light": torch.full_like(sim.state.fields["light"], 0.3)}))
        sim.step()
    dtheta_free = free.state.channels["phase"][0] - phases
    dtheta = coupled.state.channels["phase"][0] - phases
    # rdpe's order: the coupling reads the phase after the natural advance
    extra = 2 * math.pi * 0.01 * 2.0 * torch.sin((phases.double() + dtheta_free) / 2) * 0.3
    assert torch.allclose(dtheta - dtheta_free, extra, atol=1e-12)
    assert torch.equal(blind.state.channels["phase"], free.state.channels["phase"])
    with pytest.raises(ValueError, match="channel 'phase'"):
        rt.Simulation(2, [R.Sync(field="light")], dim=2, fields=[rt.Field("light", 8)])


def test_deposits_are_bitwise_deterministic_and_fields_reset_by_world():
    def run():
        sim = rt.make("pheromone_trails", 300, num_worlds=2, seed=9)
        sim.run(20)
        return sim
    a, b = run(), run()
    assert torch.equal(a.state.fields["pheromone"], b.state.fields["pheromone"])
    before = a.state.fields["pheromone"].clone()
    a.reset(torch.tensor([True, False]))
    assert torch.equal(a.state.fields["pheromone"][1], before[1])
    assert float(a.state.fields["pheromone"][0].abs().sum()) == 0.0


def test_renderer_draws_the_field_under_the_particles():
    sim = rt.make("gray_scott")
    from rdpe_torch.render import Renderer

    image = Renderer.for_scene(sim, size=(64, 64), field_component=0)(sim.state)[0]
    assert image.shape == (64, 64, 3)
    # u is 1 everywhere but the central square: the middle pixel differs from a corner pixel
    assert not torch.equal(image[32, 32], image[4, 4])


@pytest.mark.parametrize("name", ["slime_mold", "pheromone_trails", "gray_scott", "reaction_particles"])
def test_field_presets_run(name):
    sim = rt.make(name, None if name == "gray_scott" else 200)
    sim.run(5)
    for value in sim.state.fields.values():
        assert torch.isfinite(value).all()


def test_fixed_point_segment_sums_are_order_independent_exact_and_differentiable():
    gen = torch.Generator().manual_seed(5)
    index = torch.randint(0, 7, (2, 500), generator=gen)
    values = torch.rand(2, 500, generator=gen, dtype=torch.float64, requires_grad=True)
    reference = torch.zeros(2, 7, dtype=torch.float64).index_put_((torch.arange(2)[:, None].expand(2, 500), index),
                                                                 values.detach(), accumulate=True)
    fixed = F.segment_sums(index, values, 7, fixed_point=True)
    assert torch.allclose(fixed, reference, atol=500 * 2.0**-32, rtol=0)
    order = torch.randperm(500, generator=gen)
    shuffled = F.segment_sums(index[:, order], values[:, order], 7, fixed_point=True)
    assert torch.equal(fixed, shuffled)  # bitwise, whatever the order of addition
    (fixed * torch.arange(7.0, dtype=torch.float64)).sum().backward()
    assert torch.equal(values.grad, index.to(torch.float64))  # d out[j] / d value = 1 at its cell
    # a world whose amounts could overflow the int64 accumulator falls back to the float sum
    huge = torch.full((1, 4), 2.0**30, dtype=torch.float64)
    assert float(F.segment_sums(torch.zeros(1, 4, dtype=torch.long), huge, 1, fixed_point=True)) == 2.0**32
