import os

import torch
from hypothesis import HealthCheck, settings

# Two cores on CI: keep torch from oversubscribing them (RDPE_TEST_THREADS sets another count,
# e.g. 1 for tests/mutants.py).
torch.set_num_threads(int(os.environ.get("RDPE_TEST_THREADS", min(2, os.cpu_count() or 1))))

# Fresh random examples on every run (a fixed seed would replay the same 40 inputs forever);
# a failure prints the reproducing example and its seed.
settings.register_profile(
    "ci",
    max_examples=40,
    deadline=None,
    derandomize=False,
    database=None,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile("thorough", max_examples=400, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


# ----------------------------------------------------------------------------- test tiers
# fast: the quick tier (python -m pytest -m fast, under a minute on 2 cores); files listed here are
# fast as a whole, other files mark single tests with @pytest.mark.fast. cuda: skipped without a
# CUDA device (run on the GPU machine: python -m pytest -m cuda). None of the default suite's
# assertions depends on the CPU model (Intel and AMD pick different vector kernels; floats are
# bitwise reproducible on one machine and build only).
FAST_FILES = {"test_state.py", "test_threads.py", "test_rules_looks.py", "test_rules_signals.py",
              "test_rules_events.py", "test_rules_divergences.py", "test_rules_lifecycles.py"}


def pytest_collection_modifyitems(config, items):
    import pytest

    cuda = torch.cuda.is_available()
    for item in items:
        if item.get_closest_marker("cuda") and not cuda:
            item.add_marker(pytest.mark.skip(reason="needs a CUDA device (run on the GPU machine: pytest -m cuda)"))
        heavy = any(item.get_closest_marker(m) for m in ("slow", "interpreter", "cuda"))
        if item.path.name in FAST_FILES and not heavy:
            item.add_marker(pytest.mark.fast)


def pytest_collection_finish(session):
    """The Triton-interpreter runs of the selected tests start in the background (after ``-k`` and
    ``-m`` have deselected), and the tests that read them go last, so the rest overlaps them."""
    import interpreter_runs  # noqa: PLC0415

    items = session.items
    reads = [item for item in items
             if item.get_closest_marker("interpreter") and item.path.name in interpreter_runs.SCRIPTS]
    if reads and interpreter_runs.available() and not session.config.option.collectonly:
        chosen = set(reads)
        items[:] = [item for item in items if item not in chosen] + reads
        interpreter_runs.start(list(dict.fromkeys(interpreter_runs.SCRIPTS[item.path.name] for item in reads)))


def pytest_sessionfinish(session, exitstatus):
    import interpreter_runs  # noqa: PLC0415

    interpreter_runs.stop()
