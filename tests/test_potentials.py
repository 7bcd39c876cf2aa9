"""Energy-first pair potentials: dual numbers against autograd, the three cutoff modes, the
guards, and a potential written by a user (F = -grad U for every library rule is the rule
contract's: tests/test_rule_contract.py)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.expr import ops
from rdpe_torch.expr.dual import Dual
from rdpe_torch.pairwise.potentials import PairPotential, RadialPair
from rdpe_torch.rules.base import PotentialRule
from rdpe_torch.rules.checks import scalar

pytestmark = pytest.mark.fast

FUNCTIONS = {
    "power": lambda d, k: k * (1.3 / d) ** 6 - (0.7 / d) ** 3,
    "sqrt_exp": lambda d, k: ops.sqrt(d * d + k) * ops.exp(-d),
    "log_atan": lambda d, k: ops.log(d + k) + ops.atan(d / k) - 1.0 / (d + 1.0),
    "trig_tanh": lambda d, k: ops.sin(k * d) * ops.cos(d) + ops.tanh(d - k),
    "abs": lambda d, k: ops.absolute(d - 1.0) * k,
    "branches": lambda d, k: ops.where(d < 1.0, d * d * k, 2.0 - d) + ops.maximum(d, 0.8) - ops.minimum(k, d),
    "clamp_div": lambda d, k: ops.clamp(k / d, -2.0, 3.0) + 1.0 / (1.0 + d) - d / k,
}


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_dual_numbers_give_the_derivative_and_stay_differentiable(name):
    fn = FUNCTIONS[name]
    gen = torch.Generator().manual_seed(3)
    d = (0.3 + 2.0 * torch.rand(200, 1, generator=gen, dtype=torch.float64)).requires_grad_(True)
    k = torch.tensor(0.9, dtype=torch.float64, requires_grad=True)
    value = fn(d, k)
    (slope_autograd,) = torch.autograd.grad(value.sum(), d, create_graph=True)
    dual = fn(Dual(d, 1.0), k)
    assert isinstance(dual, Dual)
    torch.testing.assert_close(dual.value, value, rtol=1e-14, atol=1e-14)
    torch.testing.assert_close(dual.slope, slope_autograd, rtol=1e-12, atol=1e-12)
    # gradient through the derivative (what learning a potential's parameters differentiates)
    (by_dual,) = torch.autograd.grad(dual.slope.sum(), k, retain_graph=True)
    (by_autograd,) = torch.autograd.grad(slope_autograd.sum(), k)
    torch.testing.assert_close(by_dual, by_autograd, rtol=1e-12, atol=1e-12)


def _pair_energy(rule, d: float, dtype=torch.float64):
    """Energy and force (positive repels) of one pair at distance ``d`` in a 2-particle world (unit masses)."""
    pos = torch.tensor([[[0.0, 0.0], [d, 0.0]]], dtype=dtype)
    sim = rt.Simulation(2, [rule], dim=2, bounds=10.0, dtype=dtype, spawn=lambda ctx: {"pos": pos})
    energy = sim.energy()["potential"]
    accel = sim.program.conservative_acceleration(sim.state, sim.inputs, [])
    return float(energy[0]), float(accel[0, 1, 0])  # particle 1 sits at +d: a push is +x


SIGMA, RC = 1.0, 2.5


def _lj(d):
    return 4 * ((SIGMA / d) ** 12 - (SIGMA / d) ** 6)


def _lj_force(d):
    return 24 / d * (2 * (SIGMA / d) ** 12 - (SIGMA / d) ** 6)


@pytest.mark.parametrize("d", [0.95, 1.12, 1.6, 2.4])
def test_the_three_cutoff_modes_of_lennard_jones(d):
    none = _pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, mode="none"), d)
    shift = _pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, mode="shift"), d)
    fs = _pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, mode="force_shift"), d)
    assert none[0] == pytest.approx(_lj(d), rel=1e-12)
    assert none[1] == pytest.approx(_lj_force(d), rel=1e-12)
    assert shift[0] == pytest.approx(_lj(d) - _lj(RC), rel=1e-12)
    assert shift[1] == pytest.approx(_lj_force(d), rel=1e-12)
    assert fs[0] == pytest.approx(_lj(d) - _lj(RC) + (d - RC) * _lj_force(RC), rel=1e-12)
    assert fs[1] == pytest.approx(_lj_force(d) - _lj_force(RC), rel=1e-12)


@pytest.mark.parametrize("mode", ["none", "shift", "force_shift"])
def test_force_is_minus_the_slope_of_the_energy_in_every_mode(mode):
    rule = R.NBodyGravity(strength=0.3, softening=0.2, radius=2.0, mode=mode)
    h = 1e-6
    for d in (0.1, 0.7, 1.9):
        up, down = _pair_energy(rule, d + h)[0], _pair_energy(rule, d - h)[0]
        assert _pair_energy(rule, d)[1] == pytest.approx(-(up - down) / (2 * h), rel=1e-7)  # F = -dU/dd


def test_cutoff_continuity_is_what_each_mode_promises():
    below = RC * (1 - 1e-9)
    assert abs(_pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, mode="none"), below)[0]) == pytest.approx(
        abs(_lj(RC)), rel=1e-6)
    assert abs(_pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, mode="shift"), below)[0]) < 1e-9
    energy, force = _pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, mode="force_shift"), below)
    assert abs(energy) < 1e-12 and abs(force) < 1e-9


def test_guards_hold_the_force_below_the_floor_and_cap_it():
    floor = 0.5 * SIGMA
    at_floor = _pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, min_distance=0.5), floor)
    inside = _pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, min_distance=0.5), 0.2)
    assert inside == pytest.approx(at_floor, rel=1e-12)
    assert at_floor[1] == pytest.approx(_lj_force(floor), rel=1e-12)
    capped = _pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, max_force=10.0), 0.9)
    assert capped[1] == pytest.approx(10.0, rel=1e-12)
    assert capped[0] == pytest.approx(_lj(0.9) - _lj(RC), rel=1e-12)  # the energy is not capped


def test_smooth_is_the_older_spelling_of_force_shift():
    with pytest.warns(DeprecationWarning, match="force_shift"):
        old = R.LennardJones(sigma=SIGMA, cutoff=RC, smooth=True)
    assert old.mode == "force_shift" and not old.smooth
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert _pair_energy(old, 1.3) == _pair_energy(R.LennardJones(sigma=SIGMA, cutoff=RC, mode="force_shift"), 1.3)
    with pytest.raises(ValueError, match="smooth"):
        R.NBodyGravity(smooth=True, mode="none")
    with pytest.raises(ValueError, match="mode"):
        PairPotential("u", lambda p: p.dist, 1.0, mode="xplor")  # type: ignore[arg-type]


def test_an_energy_that_reads_more_than_the_distance_is_refused():
    pair = RadialPair(object(), Dual(torch.ones(1), 1.0))
    with pytest.raises(AttributeError, match="function of the distance"):
        pair.disp


@dataclass(frozen=True, eq=False)
class Morse(PotentialRule):
    """A user's potential: ``D (1 - exp(-a (d - r0)))^2``, declared once."""

    depth: float = scalar(1.0)
    width: float = scalar(3.0, "positive")
    rest: float = scalar(0.5, "positive")
    radius: float = scalar(0.9, "positive")

    def potentials(self):
        def energy(p, depth, width, rest):
            x = 1.0 - ops.exp(-width * (p.dist - rest))
            return depth * x * x

        return (PairPotential("morse", energy, self.radius, {"depth": self.depth, "width": self.width,
                                                             "rest": self.rest}, mode="force_shift"),)


def test_a_users_potential_is_conservative_and_conserves_energy():
    sim = rt.Simulation(27, [Morse(), R.WrapWalls()], dim=3, bounds=1.0, dtype=torch.float64, integrator="verlet",
                        dt=0.002, spawn=rt.Spawn(rt.Lattice(), speed=0.2), seed=2)
    state = sim.state
    pos = state.pos.detach().clone().requires_grad_(True)
    (gradient,) = torch.autograd.grad(sim.program.energy(state.replace(pos=pos), sim.inputs)["potential"].sum(), pos)
    accel = sim.program.conservative_acceleration(state, sim.inputs, [])
    torch.testing.assert_close(accel, -gradient, rtol=1e-9, atol=1e-11)
    start = sim.energy()["total"]
    sim.run(200)
    drift = float((sim.energy()["total"] - start).abs().max() / sim.energy()["kinetic"].abs().max())
    assert drift < 1e-4
