"""Checkpoints (``sim.save`` / ``sim.load``) and ``Simulation.to`` moving everything the runner keeps."""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.channels import Channel


def _scene(n: int = 40, **kw) -> rt.Simulation:
    """Lambdas (do not pickle), emitters, lifetimes, bonds, an int channel and an Input."""
    rules = [R.Age(), R.Lifetime(0.3), R.Gravity(g=rt.Input("g", default=1.0)), R.Bond(radius=0.2),
             R.BondSprings(stiffness=50.0, rest_length=0.1),
             R.Die(lambda c: c.state.pos[..., 1] < -0.8), R.Add("count", 1),
             R.Emitter(shape="box", lower=(-0.5, -0.5), upper=(0.5, 0.5), rate=200.0), R.BounceWalls()]
    return rt.Simulation(n, rules, num_worlds=2, dim=2, seed=3, channels={"bonds": Channel("int", 3, default=-1),
                                                                       "count": Channel("int")}, **kw)


def _same(a: rt.ParticleState, b: rt.ParticleState) -> None:
    ta, tb = a.tensors(), b.tensors()
    assert ta.keys() == tb.keys()
    for k in ta:
        assert torch.equal(ta[k], tb[k]), k


def test_a_checkpoint_resumes_bit_for_bit_and_reads_with_weights_only(tmp_path):
    sim = _scene()
    sim.set_inputs(g=2.0)
    sim.run(7)
    path = tmp_path / "ckpt.pt"
    sim.save(path)
    data = torch.load(path, weights_only=True)  # plain tensors, numbers and strings
    assert data["format"] == "rdpe_torch.checkpoint"
    sim.run(9)
    other = _scene().load(path)
    assert float(other.inputs["g"][0]) == 2.0
    other.run(9)
    _same(sim.state, other.state)
    assert sim.diagnostics.keys() == other.diagnostics.keys()
    for k in sim.diagnostics:
        assert torch.equal(sim.diagnostics[k], other.diagnostics[k]), k


def test_a_checkpoint_of_another_scene_is_refused_saying_what_differs(tmp_path):
    path = tmp_path / "ckpt.pt"
    _scene().save(path)
    with pytest.raises(ValueError, match="another scene.*num_particles: 40 in the file, 30 here"):
        _scene(30).load(path)
    with pytest.raises(ValueError, match="another scene.*dt"):
        _scene(dt=0.01).load(path)
    torch.save({"x": torch.zeros(1)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not an rdpe_torch checkpoint"):
        _scene().load(tmp_path / "other.pt")


def test_to_moves_the_diagnostics_and_the_energy_watch_on_the_cpu():
    sim = rt.Simulation(20, [R.LennardJones(sigma=0.05, cutoff=0.15), R.Drag(k=0.5)], dim=2, seed=1, integrator="verlet",
                           spawn=rt.Spawn(rt.Lattice(), speed=0.1), dt=0.005)  # a stable scene: the watch stays on
    sim.run(3)
    sim.to("cpu")
    watch = sim.energy_watch.state_dict()
    assert watch["on"] and watch["reference"] is not None and sim.energy_watch.reference[0].device.type == "cpu"
    sim.run(2)


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_to_cuda_and_back_moves_everything_and_keeps_stepping():
    """CPU -> CUDA -> CPU: the diagnostics, the energy watch and the state all move; every step
    and report after each move works (they mixed devices before)."""
    sim = _scene()
    energy = rt.Simulation(20, [R.LennardJones(sigma=0.05, cutoff=0.15), R.Drag(k=0.5)], dim=2, seed=1, integrator="verlet",
                           spawn=rt.Spawn(rt.Lattice(), speed=0.1), dt=0.005)  # a stable scene: the watch stays on
    for s in (sim, energy):
        s.run(3)
    for device in ("cuda", "cpu"):
        for s in (sim, energy):
            s.to(device)
            assert all(v.device.type == device for v in s.diagnostics.values())
            assert all(v.device.type == device for v in s.state.tensors().values())
            s.run(70)  # past the energy watch's look every 64 steps
            assert all(v.device.type == device for v in s.diagnostics.values())
        assert energy.energy_watch.active and energy.energy_watch.reference[0].device.type == device
