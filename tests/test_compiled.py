"""compile_method: each instance's method compiled under its own cache."""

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
