"""Weak scaling of sharded environments: env-steps/s against ranks at fixed worlds per rank.

Each point launches ``torchrun --nproc_per_node=N -m rdpe_envs.sharded`` (one process per GPU
with NCCL, or one per CPU core with gloo and one thread each), times a seeded rollout after a
warm-up on every rank, and takes the job's throughput as all ranks' env-steps over the slowest
rank's time; the median of ``--repeats`` launches is reported with the efficiency
``rate(N) / (N * rate(1))``.

Run: ``python -m rdpe_envs.scaling [--device cpu|cuda] [--ranks 1 2] [--worlds-per-rank 64]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import torch

from rdpe_torch.bench.timing import machine_description, markdown_table, write_report


def _launch(ranks: int, device: str, args) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={ranks}",
               "-m", "rdpe_envs.sharded", "--task", args.task, "--particles", str(args.particles),
               "--worlds-per-rank", str(args.worlds_per_rank), "--steps", str(args.steps),
               "--warmup", str(args.warmup), "--backend", "nccl" if device == "cuda" else "gloo", "--json", str(out)]
        env = dict(os.environ, OMP_NUM_THREADS="1" if device == "cpu" else os.environ.get("OMP_NUM_THREADS", "4"),
                   NCCL_NVLS_ENABLE="0")
        done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout)
        if done.returncode != 0:
            raise RuntimeError(f"torchrun with {ranks} ranks failed:\n{done.stderr[-3000:]}")
        return json.loads(out.read_text())


def run(args) -> list[dict]:
    rows = []
    for ranks in args.ranks:
        reports = [_launch(ranks, args.device, args) for _ in range(args.repeats)]
        rate = statistics.median(r["env_steps_per_s"] for r in reports)
        row = {"ranks": ranks, "worlds_per_rank": args.worlds_per_rank, "num_worlds": ranks * args.worlds_per_rank,
               "particles": args.particles, "env_steps_per_s": rate,
               "runs": [r["env_steps_per_s"] for r in reports], "backend": reports[0]["backend"],
               "device": reports[0]["device"]}
        rows.append(row)
        print(f"{ranks} rank(s) x {args.worlds_per_rank} worlds: {rate:,.0f} env-steps/s", flush=True)
    base = rows[0]["env_steps_per_s"] / rows[0]["ranks"]
    for row in rows:
        row["efficiency"] = row["env_steps_per_s"] / (row["ranks"] * base)
    return rows


def _markdown(machine, rows, args) -> str:
    where = machine.get("gpu", machine["cpu"])
    per = "GPU" if args.device == "cuda" else "CPU core (1 thread)"
    table = [[r["ranks"], f"{r['num_worlds']:,}", f"{r['env_steps_per_s']:,.0f}", f"{r['efficiency']:.2f}"] for r in rows]
    return (f"Weak scaling, {args.task} with {args.particles} particles per world, {args.worlds_per_rank} worlds per rank, "
            f"one rank per {per}, {rows[0]['backend']}, {where}, torch {machine['torch']}; median of {args.repeats} launches.\n\n"
            + markdown_table(["ranks", "worlds", "env-steps/s", "efficiency"], table))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--ranks", type=int, nargs="*", default=None,
                        help="default: 1, 2, 4, ... up to the GPUs (cuda) or CPU cores (cpu)")
    parser.add_argument("--task", default="FlockSteer")
    parser.add_argument("--particles", type=int, default=64)
    parser.add_argument("--worlds-per-rank", type=int, default=64)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--timeout", type=int, default=600)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    if args.quick:
        args.worlds_per_rank, args.steps, args.repeats = 8, 10, 1
    if args.ranks is None:
        most = torch.cuda.device_count() if args.device == "cuda" else (os.cpu_count() or 1)
        args.ranks = [n for n in (1, 2, 4, 8, 16) if n <= max(1, most)]
    rows = run(args)
    machine = machine_description(args.device)
    md = _markdown(machine, rows, args)
    path = write_report(args.out, f"scaling_{args.device}", machine, rows, md)
    print(md)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
