"""The fused path of the rules (per-particle sums instead of neighbor lists, the CUDA fast path)
on the CPU, with the sums from the torch twin of the Triton kernel: it must give the step of
the list path. The GPU suite checks the kernel against the same twin."""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R


def _flock(dim: int, wrap: bool, per_world: bool, **kw) -> rt.Simulation:
    b = 3
    strength = torch.tensor([0.5, 1.0, 2.0], dtype=torch.float64) if per_world else 1.5
    radius = torch.tensor([0.08, 0.1, 0.12], dtype=torch.float64) if per_world else 0.1
    rules = [R.Separate(radius=0.05, strength=strength), R.Cohere(radius=0.15, strength=1.0),
             R.Align(radius=radius, strength=0.7), R.Collide(radius=0.03, restitution=0.6),
             R.WrapWalls() if wrap else R.BounceWalls()]
    return rt.Simulation(400, rules, num_worlds=b, dim=dim, bounds=0.5, dtype=torch.float64, seed=4,
                         spawn=rt.Spawn(rt.Box(), speed=(0.2, 0.8)), dt=0.02, **kw)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("wrap", [False, True], ids=["bounce", "wrap"])
@pytest.mark.parametrize("per_world", [False, True], ids=["scalar", "per-world"])
def test_fused_path_steps_like_the_list_path(dim, wrap, per_world):
    lists, fused = _flock(dim, wrap, per_world), _flock(dim, wrap, per_world)
    fused.fused_reference = True
    assert lists._fused_terms() is None and fused._fused_terms() is not None
    for _ in range(5):
        lists.step()
        fused.step()
    torch.testing.assert_close(fused.state.vel, lists.state.vel, rtol=1e-9, atol=1e-11)
    torch.testing.assert_close(fused.state.pos, lists.state.pos, rtol=1e-9, atol=1e-11)
    assert (lists.state.vel != _flock(dim, wrap, per_world).state.vel).any()  # the scene did move


def test_fused_neighbor_count_and_fallbacks():
    sim = _flock(3, False, False)
    fused = _flock(3, False, False)
    fused.fused_reference = True
    assert torch.equal(fused.neighbor_count(fused.state, 0.1), sim.neighbor_count(sim.state, 0.1))
    smooth = rt.Simulation(50, [R.Cohere(radius=0.2, smooth=True)], dim=2)
    smooth.fused_reference = True
    assert smooth._fused_terms() is None  # smooth weights have no fused form: lists
    mixed = rt.Simulation(50, [R.Separate(radius=0.1), R.Viscosity(radius=0.1)], dim=2)
    mixed.fused_reference = True
    assert mixed._fused_terms() is None  # one rule needs lists: every rule takes the lists
    capped = rt.Simulation(50, [R.Separate(radius=0.1)], dim=2, max_neighbors=8)
    capped.fused_reference = True
    assert capped._fused_terms() is None  # a cap changes the sums: never fused
