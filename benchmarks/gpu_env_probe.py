"""Why an environment step is not captured in a CUDA graph, and where its eager step synchronizes.

``python benchmarks/gpu_env_probe.py --out DIR`` on the GPU machine: builds FlockSteer's EnvCore with
``cuda_graph=True`` and prints the capture's full traceback; then steps eagerly under
``torch.cuda.set_sync_debug_mode("warn")`` and prints each synchronizing call's stack (once per site),
and a profile of one eager env step (kernel launches per step).
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import traceback
import warnings

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
from gpu_suite import _import_envs_from_the_tree  # noqa: E402

_import_envs_from_the_tree()
import rdpe_envs  # noqa: E402
from rdpe_envs.core import EnvCore  # noqa: E402
from rdpe_envs.graphed import GraphedEnvStep  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=".")
    parser.add_argument("--task", default="FlockSteer")
    args = parser.parse_args()
    task = rdpe_envs.TASKS[args.task]()
    core = EnvCore(task, 256, device="cuda", seed=0, sync_every=32)
    action = torch.zeros(256, *task.action_shape, device="cuda")
    done = torch.zeros(256, dtype=torch.bool, device="cuda")
    for _ in range(3):
        core.step(action, restart=done)
    print("## capture", flush=True)
    try:
        GraphedEnvStep(core)
        print("captured", flush=True)
    except Exception:
        traceback.print_exc()
    print("## synchronizing calls of the eager step", flush=True)
    sites = collections.Counter()
    torch.cuda.set_sync_debug_mode("warn")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            core.step(action, restart=done)
    torch.cuda.set_sync_debug_mode(0)
    for w in caught:
        stack = "".join(traceback.format_stack(limit=12))
        sites[str(w.message)[:120]] += 1
    for w in caught[:12]:
        print("-", w.category.__name__, str(w.message)[:200], w.filename, w.lineno, flush=True)
    print(f"{len(caught)} warnings in 3 steps; by message: {dict(sites)}", flush=True)
    print("## profile of one eager step", flush=True)
    from torch.profiler import ProfilerActivity, profile  # noqa: PLC0415

    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA], with_stack=False) as prof:
        core.step(action, restart=done)
        torch.cuda.synchronize()
    events = prof.key_averages()
    launches = sum(e.count for e in events if e.key in ("cudaLaunchKernel", "cuLaunchKernel", "cudaLaunchKernelExC"))
    print(f"kernel launches in one env step: {launches}", flush=True)
    print(events.table(sort_by="cpu_time_total", row_limit=25), flush=True)


if __name__ == "__main__":
    main()
