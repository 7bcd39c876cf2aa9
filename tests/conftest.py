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
