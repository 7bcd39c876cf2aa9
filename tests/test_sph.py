"""Weakly compressible SPH (rdpe_torch.rules.sph.FluidSPH, rdpe_torch.sph scenes)."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import sph
from rdpe_torch.rules.sph import cubic_spline, cubic_spline_slope, kernel_norm, tait

F64 = torch.float64


@pytest.mark.parametrize("dim", [2, 3])
def test_kernel_is_normalised_and_its_slope_is_its_derivative(dim):
    h = 0.7
    r = torch.linspace(0, 2 * h, 200_001, dtype=F64)
    w = cubic_spline(r / h, kernel_norm(dim, h))
    shell = 2 * math.pi * r if dim == 2 else 4 * math.pi * r * r
    assert float(torch.trapezoid(w * shell, r)) == pytest.approx(1.0, abs=1e-8)
    assert float(w[-1]) == pytest.approx(0.0, abs=1e-12)
    mid = r[1:-1]
    numeric = (w[2:] - w[:-2]) / (r[2] - r[0])
    assert torch.allclose(cubic_spline_slope(mid / h, kernel_norm(dim, h), h), numeric, atol=1e-5)


def test_tait_pressure():
    assert float(tait(torch.tensor(1000.0, dtype=F64), 1000.0, 20.0)) == 0.0
    # small compressions: p ~ c0^2 (rho - rho0)
    assert float(tait(torch.tensor(1001.0, dtype=F64), 1000.0, 20.0)) == pytest.approx(400.0, rel=5e-3)


def test_free_blob_conserves_momentum_to_rounding():
    sim = sph.free_blob()
    start = sph.momentum(sim).clone()
    scale = float(sim.rules[-1].mass * sim.state.vel.norm(dim=-1).sum())
    sim.run(60)
    assert float((sph.momentum(sim) - start).abs().max()) < 1e-13 * scale
    assert float(sph.max_speed(sim)) < 1.5  # started at RMS 0.5: no blow-up


@pytest.mark.parametrize("dx, steps", [(0.04, 150), pytest.param(0.02, 3000, marks=pytest.mark.slow)])
def test_hydrostatic_column_stays_at_rest_with_rho_g_h(dx, steps):
    sim = sph.hydrostatic_column(dx=dx)
    c0 = sim.rules[-1].sound_speed
    sim.run(steps)
    assert float(sph.max_speed(sim)) < 0.01 * c0
    depth, press, expected = sph.pressure_profile(sim, 0.4, bins=5)
    assert torch.allclose(press[1:], expected[1:], rtol=0.05)  # the top bin holds the surface's noise


@pytest.mark.slow
def test_column_from_uniform_density_settles_to_rho_g_h():
    """From a uniform density the pressure approaches rho g h slowly (85-89 % of it after 1.5 s,
    the deficit shrinking by about 0.65 every 0.25 s), with v_max below 0.1 % of c0 from 0.25 s on."""
    sim = sph.hydrostatic_column(hydrostatic=False)
    c0 = sim.rules[-1].sound_speed
    sim.run(round(3.0 / sim.dt))
    assert float(sph.max_speed(sim)) < 0.01 * c0
    depth, press, expected = sph.pressure_profile(sim, 0.4, bins=8)
    assert torch.allclose(press[1:], expected[1:], rtol=0.05)


@pytest.mark.slow
def test_dam_break_front_follows_martin_and_moyce():
    sim = sph.dam_break()
    rows = sph.martin_moyce(sim, 0.1)
    assert all(abs(r["relative_difference"]) < 0.10 for r in rows), rows


def test_fluid_sph_checks_its_arguments():
    with pytest.raises(ValueError, match="FluidSPH.sound_speed"):
        rt.Simulation(10, [rt.rules.FluidSPH(sound_speed=0.0)], dim=2)
    with pytest.raises(ValueError, match="FluidSPH.mass"):
        rt.Simulation(10, [rt.rules.FluidSPH(mass=-1.0)], dim=2)


def test_continuity_density_follows_the_summation_density():
    """In a moving blob the density the continuity equation carries changes as the summation
    density sum_j m W_ij does (interior particles; the surface lacks neighbors for the sum)."""
    def summation(sim):
        rule = sim.rules[-1]
        p, h = sim.state.pos[0], rule.smoothing
        r = (p[:, None] - p[None]).norm(dim=-1)
        w = cubic_spline(r / h, kernel_norm(2, h))
        return rule.mass * torch.where(r < 2 * h, w, 0.0).sum(1)

    sim = sph.free_blob(speed=0.5)
    s0, c0 = summation(sim), sim.state.channels["density"][0].clone()
    sim.run(30)
    inner = sim.state.pos[0].norm(dim=-1) < 0.06
    ds = (summation(sim) - s0)[inner]
    dc = (sim.state.channels["density"][0] - c0)[inner]
    assert float(ds.abs().mean()) > 5.0  # the densities did change (by about 1.5 %)
    assert float((dc * ds).sum() / (ds * ds).sum()) == pytest.approx(1.0, abs=0.05)
    assert float((dc - ds).norm() / ds.norm()) < 0.15
