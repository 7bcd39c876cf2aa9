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
    parser.add_argument("--worlds", type=int, default=256)
    args = parser.parse_args()
    task = rdpe_envs.TASKS[args.task]()
    core = EnvCore(task, args.worlds, device="cuda", seed=0, sync_every=32)
    action = torch.zeros(args.worlds, *task.action_shape, device="cuda")
    done = torch.zeros(args.worlds, dtype=torch.bool, device="cuda")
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
    stacks = {}

    def record(message, category, filename, lineno, file=None, line=None):  # at the warning's site
        frames = [f for f in traceback.extract_stack()[:-1] if ROOT in f.filename]
        where = " <- ".join(f"{os.path.relpath(f.filename, ROOT)}:{f.lineno}" for f in frames[::-1][:4])
        sites[where] += 1
        stacks.setdefault(where, str(message)[:160])

    shown = warnings.showwarning
    warnings.showwarning = record
    torch.cuda.set_sync_debug_mode("warn")
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        for _ in range(3):
            core.step(action, restart=done)
    torch.cuda.set_sync_debug_mode(0)
    warnings.showwarning = shown
    for where, count in sites.most_common(20):
        print(f"- {count} x {where}: {stacks[where]}", flush=True)
    print(f"{sum(sites.values())} synchronizing calls in 3 steps", flush=True)
    print("## profile of one eager step", flush=True)
    from torch.profiler import ProfilerActivity, profile  # noqa: PLC0415

    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA], with_stack=False) as prof:
        core.step(action, restart=done)
        torch.cuda.synchronize()
    events = prof.key_averages()
    launches = sum(e.count for e in events if e.key in ("cudaLaunchKernel", "cuLaunchKernel", "cudaLaunchKernelExC"))
    print(f"kernel launches in one env step: {launches}", flush=True)
    print(events.table(sort_by="cpu_time_total", row_limit=25), flush=True)
    print(events.table(sort_by="cuda_time_total", row_limit=25), flush=True)


if __name__ == "__main__":
    main()
