"""CPU env throughput with 1 vs 2 (or more) torch threads, small and large scenes, with the
machine's load average recorded before and after each point (threads only help on a quiet machine).

Each point runs in a fresh process (``OMP_NUM_THREADS`` and ``torch.set_num_threads`` both set),
times ``rdpe_envs.bench.time_flocksteer`` (single-agent env step) or ``time_agents`` (multi-agent),
and reports the median of ``--repeats`` runs.

Run: ``python benchmarks/env_threads.py [--threads 1 2] [--repeats 3] [--out benchmarks/results]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

POINTS = [("flocksteer", 1, 32), ("flocksteer", 32, 32), ("flocksteer", 256, 64), ("flocksteer", 64, 1024),
          ("agents", 64, 8)]

CHILD = """
import json, sys, torch
torch.set_num_threads({threads})
from rdpe_envs.bench import time_flocksteer, time_agents
kind, worlds, n, steps = {kind!r}, {worlds}, {n}, {steps}
row = time_flocksteer(worlds, n, "cpu", steps) if kind == "flocksteer" else time_agents("Flocking", worlds, n, "cpu", steps)
print(json.dumps(row))
"""


def measure(kind: str, worlds: int, n: int, threads: int, steps: int) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    code = CHILD.format(threads=threads, kind=kind, worlds=worlds, n=n, steps=steps)
    load = os.getloadavg()[0]
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    row = json.loads(out.stdout.strip().splitlines()[-1])
    return {**row, "threads": threads, "load_before": load, "load_after": os.getloadavg()[0]}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--out", default=None, help="write the rows as JSON here")
    args = parser.parse_args(argv)
    print(f"cores: {os.cpu_count()}, load average now: {os.getloadavg()}")
    rows = []
    print("| scene | worlds x particles | " + " | ".join(f"{t} thread(s) env-steps/s" for t in args.threads)
          + " | load (1 min) |\n|---|---|" + "---|" * (len(args.threads) + 1))
    for kind, worlds, n in POINTS:
        rates, loads = [], []
        for t in args.threads:
            runs = [measure(kind, worlds, n, t, args.steps) for _ in range(args.repeats)]
            rates.append(statistics.median(r["env_steps_per_s"] for r in runs))
            loads += [r["load_before"] for r in runs]
            rows += runs
        name = "FlockSteer" if kind == "flocksteer" else "Flocking (agents)"
        print(f"| {name} | {worlds} x {n} | " + " | ".join(f"{r:,.0f}" for r in rates)
              + f" | {min(loads):.1f}–{max(loads):.1f} |", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
