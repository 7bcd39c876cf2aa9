"""compile_method: each instance's method compiled under its own cache; a compiled Simulation."""

import pytest
import torch
from torch._dynamo.testing import CompileCounter

from rdpe_torch.compiled import compile_method


class _Scaled:
    def __init__(self, k: float) -> None:
        self.k = torch.tensor(k)

    def apply(self, x: torch.Tensor) -> torch.Tensor:
        return torch.sin(x) * self.k + 1


def test_every_instance_is_compiled_past_the_recompile_limit():
    """Shared by instances, one code object reaches the recompile limit and runs the rest eagerly;
    with a code object per instance every one is compiled (and computes what the method does)."""
    x = torch.linspace(0, 1, 5)
    objs = [_Scaled(k) for k in (1.0, 2.0, 3.0, 4.0)]
    with torch._dynamo.config.patch(recompile_limit=2):
        torch._dynamo.reset()
        counter = CompileCounter()
        for obj in objs:
            assert torch.allclose(compile_method(obj.apply, backend=counter)(x), obj.apply(x))
        assert counter.frame_count == 4
        torch._dynamo.reset()
        shared = CompileCounter()
        for obj in objs:
            torch.compile(obj.apply, backend=shared)(x)
        assert shared.frame_count < 4  # what compile_method avoids
    torch._dynamo.reset()


def test_compile_method_wants_a_bound_method():
    with pytest.raises(TypeError, match="method: expected a bound method"):
        compile_method(lambda x: x)


def test_a_compiled_simulation_spawns_steps_and_resets_as_the_eager_one():
    """``Simulation(compile=True)``: the step program and the spawn run compiled, within rounding of
    the eager ones; a world reset with a seed starts as a new compiled simulation with that seed."""
    import rdpe_torch as rt  # noqa: PLC0415
    from rdpe_torch import rules as R  # noqa: PLC0415

    rules = [R.Gravity(g=5.0), R.Drag(k=0.5), R.BounceWalls(restitution=0.9)]
    kw = dict(num_worlds=3, dim=2, seed=4, spawn=rt.Spawn(rt.Box(), speed=1.0))
    eager, compiled = rt.Simulation(64, rules, **kw), rt.Simulation(64, rules, compile=True, **kw)
    torch.testing.assert_close(compiled.state.pos, eager.state.pos)
    for _ in range(5):
        eager.step()
        compiled.step()
    assert "step" in compiled.program._compiled and not eager.program._compiled
    assert "spawn" in compiled._compiled and not eager._compiled
    torch.testing.assert_close(compiled.state.pos, eager.state.pos, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(compiled.state.vel, eager.state.vel, rtol=1e-5, atol=1e-5)
    compiled.reset(torch.tensor([False, True, False]), seed=9)
    fresh = rt.Simulation(64, rules, compile=True, **{**kw, "seed": 9})
    assert torch.equal(compiled.state.pos[1], fresh.state.pos[1])
    assert not torch.equal(compiled.state.pos[0], fresh.state.pos[0])
    assert eager._arguments["compile"] is False and compiled._arguments["compile"] is True  # replace() keeps it


def test_compile_spawn_compiles_the_spawn_alone_and_bad_values_are_named():
    import rdpe_torch as rt  # noqa: PLC0415
    from rdpe_torch import rules as R  # noqa: PLC0415

    rules = [R.Gravity(g=5.0), R.Drag(k=0.5), R.BounceWalls(restitution=0.9)]
    kw = dict(num_worlds=2, dim=2, seed=4, spawn=rt.Spawn(rt.Box(), speed=1.0))
    sim = rt.Simulation(16, rules, compile="spawn", **kw)
    sim.step()
    assert "spawn" in sim._compiled and not sim.program._compiled
    torch.testing.assert_close(sim.state.pos, rt.Simulation(16, rules, **kw).step().pos)
    with pytest.raises(ValueError, match="compile: expected True, False or 'spawn', got 'yes'"):
        rt.Simulation(16, rules, compile="yes", **kw)
