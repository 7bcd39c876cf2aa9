"""ParticleState: validation, conversions, world selection, pytree."""

from __future__ import annotations

import pytest
import torch
import torch.utils._pytree as pytree

from rdpe_torch import ParticleState


def make_state(b=3, n=5, d=3, **kw):
    pos = torch.rand(b, n, d)
    return ParticleState(pos, torch.zeros_like(pos), **kw)


def test_defaults_and_shape_properties():
    s = make_state(type=torch.zeros(3, 5, dtype=torch.int64), channels={"energy": torch.ones(3, 5)})
    assert (s.num_worlds, s.num_particles, s.dim) == (3, 5, 3)
    assert s.time.dtype == torch.float64 and s.step.dtype == torch.int64
    assert s.seed.tolist() == [0, 1, 2]
    assert s.alive is None and s.alive_mask().all()


@pytest.mark.parametrize("kw,match", [
    ({"pos": torch.rand(3, 5, 4)}, "pos: expected a float tensor"),
    ({"pos": torch.zeros(3, 5, 3, dtype=torch.int64)}, "pos: expected a float tensor"),
    ({"vel": torch.rand(3, 4, 3)}, "vel: expected a tensor of shape"),
    ({"vel": torch.rand(3, 5, 3, dtype=torch.float64)}, "vel: expected"),
    ({"type": torch.zeros(3, 5, dtype=torch.int32)}, "type: expected an int64"),
    ({"alive": torch.ones(3, 5)}, "alive: expected a bool"),
    ({"age": torch.zeros(3, 4)}, "age: expected"),
    ({"channels": {"energy": torch.zeros(2, 5)}}, r"channels\['energy'\]"),
    ({"channels": {"type": torch.zeros(3, 5)}}, "built-in field name"),
    ({"time": torch.zeros(3)}, "time: expected a torch.float64"),
])
def test_validation_names_the_field(kw, match):
    pos = kw.pop("pos", torch.rand(3, 5, 3))
    vel = kw.pop("vel", torch.zeros_like(pos) if pos.is_floating_point() else torch.zeros(3, 5, 3))
    with pytest.raises(ValueError, match=match):
        ParticleState(pos, vel, **kw)


def test_to_clone_select_where_numpy():
    s = make_state(alive=torch.ones(3, 5, dtype=torch.bool), channels={"c": torch.rand(3, 5, 2)})
    d = s.to(dtype=torch.float64)
    assert d.pos.dtype == torch.float64 and d.channels["c"].dtype == torch.float64 and d.alive.dtype == torch.bool
    c = s.clone()
    assert c.pos is not s.pos and torch.equal(c.pos, s.pos)
    sub = s.select_worlds(torch.tensor([True, False, True]))
    assert sub.num_worlds == 2 and torch.equal(sub.pos[1], s.pos[2]) and sub.seed.tolist() == [0, 2]
    other = make_state(alive=torch.zeros(3, 5, dtype=torch.bool), channels={"c": torch.zeros(3, 5, 2)})
    mixed = s.where(torch.tensor([False, True, False]), other)
    assert torch.equal(mixed.pos[1], other.pos[1]) and torch.equal(mixed.pos[0], s.pos[0])
    assert not mixed.alive[1].any() and mixed.alive[0].all()
    arrays = s.numpy()
    assert arrays["pos"].shape == (3, 5, 3) and arrays["channels.c"].shape == (3, 5, 2)


def test_pytree_roundtrip_and_tree_map():
    s = make_state(type=torch.zeros(3, 5, dtype=torch.int64), channels={"b": torch.rand(3, 5), "a": torch.rand(3, 5)})
    leaves, spec = pytree.tree_flatten(s)
    back = pytree.tree_unflatten(leaves, spec)
    assert isinstance(back, ParticleState) and torch.equal(back.channels["a"], s.channels["a"])
    doubled = pytree.tree_map(lambda t: t * 2 if t.is_floating_point() else t, s)
    assert torch.equal(doubled.pos, s.pos * 2)
    shapes = pytree.tree_map(lambda t: t.shape, s)  # non-tensor leaves must not trip validation
    assert shapes.pos == (3, 5, 3)


def test_torch_func_vmap_sees_through_the_state():
    s = make_state()

    def per_world(state: ParticleState) -> torch.Tensor:  # one world: pos [N, D], step []
        return state.pos.sum() + state.step

    out = torch.func.vmap(per_world)(s)
    assert torch.allclose(out, s.pos.sum((1, 2)))
