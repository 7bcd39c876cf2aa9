"""FlockSteer's captured env step with the simulation's spawn compiled (the CUDA default with
Triton) against the eager spawn, in one process, interleaved: the graph with restarts runs a
reset's draws every step.

``python benchmarks/flocksteer_spawn.py --worlds 4096 --particles 64`` on the GPU machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

import torch

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
from gpu_suite import _import_envs_from_the_tree  # noqa: E402

_import_envs_from_the_tree()
import rdpe_envs.core as core_module  # noqa: E402
from rdpe_envs.bench import time_flocksteer  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=4096)
    parser.add_argument("--particles", type=int, default=64)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", default="cuda")
    args = parser.parse_args()
    print(torch.cuda.get_device_name() if args.device == "cuda" else args.device, torch.__version__, flush=True)
    found = core_module.triton_available
    rates: dict[str, list[float]] = {"compiled spawn": [], "eager spawn": []}
    for _ in range(args.repeats):
        for label in rates:
            core_module.triton_available = found if label == "compiled spawn" else (lambda: False)
            row = time_flocksteer(args.worlds, args.particles, args.device, steps=64, warmup=40, cuda_graph=True,
                                  sync_every=32)
            rates[label].append(row["env_steps_per_s"])
            print(f"{label}: {row['env_steps_per_s']:,.0f} env-steps/s ({row['ms_per_step']:.3f} ms/step, "
                  f"graph {row['cuda_graph']})", flush=True)
    core_module.triton_available = found
    for label, values in rates.items():
        print(f"median {label} {args.worlds} x {args.particles}: {statistics.median(values):,.0f} env-steps/s")


if __name__ == "__main__":
    main()
