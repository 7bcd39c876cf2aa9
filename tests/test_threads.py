"""The CPU thread policy: counts by size, explicit counts, a program's own choice kept, and what
the benchmark reports say about it."""

from __future__ import annotations

import importlib
import os

import pytest
import torch

T = importlib.import_module("rdpe_torch.threads")  # the package exports the context manager under this name


@pytest.fixture
def torch_default(monkeypatch):
    """Pretend torch's current count is its start-up default (conftest changes it)."""
    monkeypatch.setattr(T, "_TORCH_DEFAULT", torch.get_num_threads())
    saved = T.get_threads()
    yield torch.get_num_threads()
    T.set_threads(saved)


def test_auto_counts_by_size_and_an_int_is_taken_as_given(torch_default):
    T.set_threads("auto")
    assert T.count_for(1000) == 1
    assert T.count_for(100 * T.PARTICLES_PER_THREAD) == (os.cpu_count() or 1)
    T.set_threads(3)
    assert T.count_for(10) == 3
    T.set_threads(None)
    assert T.count_for(10**9) is None


def test_auto_keeps_a_count_the_program_chose(torch_default):
    T.set_threads("auto")
    other = 1 if torch_default != 1 else 2
    torch.set_num_threads(other)
    try:
        assert T.count_for(10**9) is None
        assert T.describe() == other
    finally:
        torch.set_num_threads(torch_default)


def test_applied_sets_the_count_for_the_block_and_restores_it(torch_default):
    T.set_threads(1)
    with T.applied(10):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == torch_default


def test_describe_names_what_reports_should_say(torch_default):
    T.set_threads("auto")
    assert T.describe() == "auto"
    T.set_threads(1)
    assert T.describe() == 1
    T.set_threads(None)
    assert T.describe() == torch.get_num_threads()


def test_bad_policies_are_named():
    with pytest.raises(ValueError, match="threads: expected"):
        T.set_threads(0)
    with pytest.raises(ValueError, match="threads: expected"):
        T.set_threads(True)
