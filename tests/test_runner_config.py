"""The runner's configuration is read-only after construction; ``replace`` rebuilds; the backend
choice is strict for ``neighbor_method="fused"`` and explained by ``Simulation.explain``."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.pairwise.terms import PairTerm

pytestmark = pytest.mark.fast


def _boids(**kw):
    return rt.Simulation(40, [R.Separate(radius=0.2), R.Cohere(radius=0.3), R.Drag(k=1.0)], dim=2, seed=1, **kw)


@pytest.mark.parametrize("name,value", [("dt", 0.1), ("nan_policy", "quarantine"), ("integrator", "verlet"),
                                        ("substeps", 2)])
def test_configuration_is_read_only_after_construction(name, value):
    sim = _boids()
    sim.step()
    with pytest.raises(AttributeError, match=f"replace\\({name}="):
        setattr(sim, name, value)


def test_replace_takes_effect_and_continues_from_the_state():
    sim = _boids(dt=0.01)
    sim.run(3)
    slower = sim.replace(dt=0.005)
    assert slower.dt == 0.005 and torch.equal(slower.state.pos, sim.state.pos)
    t0 = float(slower.state.time[0])
    slower.step()
    assert float(slower.state.time[0]) == pytest.approx(t0 + 0.005)
    quarantined = sim.replace(nan_policy="quarantine")
    assert quarantined.nan_policy == "quarantine" and torch.equal(quarantined.state.pos, sim.state.pos)
    with pytest.raises(TypeError, match="unknown arguments"):
        sim.replace(timestep=0.1)


@dataclasses.dataclass(frozen=True, eq=False)
class PowerLaw(R.Rule):
    """A pair term whose exponent is a runtime parameter: the tracer cannot fuse ``d ** k``."""

    radius: float = 0.3
    k: float = 2.0

    def pair_terms(self):
        return (PairTerm("push", lambda p, k: p.unit * p.dist ** k, self.radius, {"k": self.k}),)

    def apply(self, ctx):
        ctx.accelerate(ctx.sums()["push"])


def test_explain_names_the_backend_of_every_term():
    text = _boids().explain()
    assert "rules[0] (Separate) term 'away'" in text and "rules[1] (Cohere)" in text


def test_fused_refuses_a_term_it_cannot_fuse_and_auto_says_why(monkeypatch):
    pytest.importorskip("triton")
    monkeypatch.setenv("TRITON_INTERPRET", "1")
    from rdpe_torch.pairwise.backends import fused_supported

    if not fused_supported(torch.device("cpu"), torch.float32)[0]:
        pytest.skip("the interpreter cannot be switched on in this process")
    rules = [R.Separate(radius=0.2), PowerLaw()]
    with pytest.raises(ValueError, match=r"PowerLaw term 'push': powers"):
        rt.Simulation(40, rules, dim=2, neighbor_method="fused")
    sim = rt.Simulation(40, [R.Separate(radius=0.2)], dim=2, neighbor_method="fused")
    text = sim.explain()
    assert "term 'away': fused" in text and "kernel source" in text
