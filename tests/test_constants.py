"""The constant cache: one tensor per (value, dtype, device), and none freed under a captured graph."""

import torch

from rdpe_torch import constants
from rdpe_torch.constants import constant


def test_a_constant_is_made_once_per_value_dtype_and_device():
    a = constant((1.0, 2.0), torch.float32, "cpu")
    assert constant([1.0, 2.0], torch.float32, "cpu") is a
    assert constant((1.0, 2.0), torch.float64, "cpu") is not a
    assert a.tolist() == [1.0, 2.0]


def test_a_constant_read_during_a_capture_outlives_the_caches_clearing(monkeypatch):
    monkeypatch.setattr(constants, "_CACHE", {})
    monkeypatch.setattr(constants, "_CAPTURED", {})
    monkeypatch.setattr(constants, "_LIMIT", 8)
    plain = constant(-1.0, torch.float32, "cpu")
    monkeypatch.setattr(constants, "_capturing", lambda: True)
    held = constant((0.5, 0.25), torch.float32, "cpu")  # a graph would read this address
    monkeypatch.setattr(constants, "_capturing", lambda: False)
    for v in range(3 * constants._LIMIT):  # values that change every step fill and clear the cache
        constant(float(v), torch.float32, "cpu")
    assert constant((0.5, 0.25), torch.float32, "cpu") is held
    assert constant(-1.0, torch.float32, "cpu") is not plain  # outside a capture, entries may go


def test_a_compiled_function_reading_constants_compiles_once_whatever_the_cache_holds(monkeypatch):
    monkeypatch.setattr(constants, "_CACHE", {})

    def shifted(x):
        return x + constant((1.0, 2.0), torch.float32, "cpu")

    compiled = torch.compile(shifted, backend="eager", fullgraph=True)
    x = torch.zeros(2)
    with torch._dynamo.config.patch(error_on_recompile=True):
        first = compiled(x)
        constant((1.0, 2.0), torch.float32, "cpu")  # the cache holds the entry now, then not
        assert torch.equal(compiled(x), first)
        constants._CACHE.clear()
        assert torch.equal(compiled(x), first)
        assert torch.equal(first, torch.tensor([1.0, 2.0]))
