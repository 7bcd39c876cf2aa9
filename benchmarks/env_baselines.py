"""Baseline tables of every rdpe_envs task: random, zero, the best constant action (grid search),
the scripted policy, TorchRL PPO (MAPPO for the multi-agent tasks) and SB3 PPO (on the
centralized view for the multi-agent tasks), each evaluated on the fixed seed set
``rdpe_envs.evaluation.SEEDS`` (32 worlds, one episode each, deterministic policies).

Run (one thread; minutes per task on a CPU core)::

    OMP_NUM_THREADS=1 python benchmarks/env_baselines.py --task Herding [--frames 150000] [--skip sb3]
        [--minibatch 64]

A run that skips a trained column keeps that column's stored result.

Each task writes ``benchmarks/results/env_baselines/<task>.json``; ``--table`` prints the
markdown table of every result found (what ``benchmarks/ENV_BASELINES.md`` records).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import torch

OUT = Path(__file__).resolve().parent / "results" / "env_baselines"
COLUMNS = ["random", "zero", "best constant", "scripted", "TorchRL PPO", "SB3 PPO"]


def run(task: str, frames: int, skip: set[str], seed: int, minibatch: int | None = None) -> dict:
    import rdpe_envs  # noqa: PLC0415
    from rdpe_envs import evaluation as E  # noqa: PLC0415
    from rdpe_envs import training as T  # noqa: PLC0415

    multi = task in rdpe_envs.AGENT_TASKS
    make = (rdpe_envs.AGENT_TASKS if multi else rdpe_envs.TASKS)[task]
    rows: dict[str, dict] = {}

    def record(name, result, seconds, **extra):
        rows[name] = {"mean": result.mean, "std": result.std, "success": result.success_rate, "seconds": seconds, **extra}
        print(f"{task:20s} {name:14s} {result}  [{seconds:.0f} s]", flush=True)

    for name, policy in (("random", E.random_policy(seed)), ("zero", E.zero_policy), ("scripted", E.scripted_policy)):
        t0 = time.perf_counter()
        record(name, E.run_episodes(make(), policy), time.perf_counter() - t0)
    t0 = time.perf_counter()
    found = E.best_constant(make())
    record("best constant", found.result, time.perf_counter() - t0, action=list(found.action),
           grid_return=found.grid_return, grid_points=found.points,
           finalists=[{"action": list(c), "mean": m} for c, m in found.finalists])
    if "torchrl" not in skip:
        t0 = time.perf_counter()
        if multi:
            policy = T.train_torchrl_mappo(task, frames, seed=seed)
        else:
            policy = T.train_torchrl_ppo(task, frames, seed=seed, minibatch=minibatch or 256)
        record("TorchRL PPO", E.run_episodes(make(), policy), time.perf_counter() - t0, frames=frames,
               algorithm="MAPPO (shared parameters, centralized critic)" if multi else "PPO",
               minibatch=512 if multi else (minibatch or 256))
    if "sb3" not in skip:
        t0 = time.perf_counter()
        policy = T.train_sb3_ppo(task, frames, seed=seed)
        record("SB3 PPO", E.run_episodes(rdpe_envs.Centralized(make()) if multi else make(), policy),
               time.perf_counter() - t0, frames=frames, algorithm="PPO on the centralized view" if multi else "PPO")
    return {"task": task, "multi_agent": multi, "seeds": list(E.SEEDS), "rows": rows, "torch": torch.__version__,
            "threads": torch.get_num_threads(), "machine": platform.processor() or platform.machine()}


def table(results: list[dict]) -> str:
    head = "| task | " + " | ".join(COLUMNS) + " | trained − best constant |\n|---|" + "---|" * (len(COLUMNS) + 1) + "\n"
    lines = []
    for r in results:
        rows = r["rows"]
        cells = []
        for c in COLUMNS:
            v = rows.get(c)
            cells.append("–" if v is None else f"{v['mean']:.1f} ± {v['std']:.1f} ({100 * v['success']:.0f} %)")
        trained = [rows[c]["mean"] for c in ("TorchRL PPO", "SB3 PPO") if c in rows]
        margin = f"{max(trained) - rows['best constant']['mean']:+.1f}" if trained else "–"
        lines.append(f"| {r['task']} | " + " | ".join(cells) + f" | {margin} |")
    return head + "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", action="append", help="task name (repeatable); default: every task")
    parser.add_argument("--frames", type=int, default=150_000, help="training frames (env steps) per PPO run")
    parser.add_argument("--skip", action="append", default=[], choices=["torchrl", "sb3"],
                        help="leave a trained column out (repeatable; --skip torchrl --skip sb3: the baselines only)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--minibatch", type=int, default=None, help="TorchRL PPO minibatch (default 256)")
    parser.add_argument("--table", action="store_true", help="print the table of the stored results and stop")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.table:
        results = [json.loads(p.read_text()) for p in sorted(OUT.glob("*.json"))]
        print(table(results))
        return
    import rdpe_envs  # noqa: PLC0415

    tasks = args.task or [*rdpe_envs.TASKS, *rdpe_envs.AGENT_TASKS]
    OUT.mkdir(parents=True, exist_ok=True)
    for task in tasks:
        result = run(task, args.frames, set(args.skip), args.seed, args.minibatch)
        path = OUT / f"{task}.json"
        if path.exists():  # keep the trained columns this run skipped
            old = json.loads(path.read_text())["rows"]
            result["rows"] = {**{k: v for k, v in old.items() if k in ("TorchRL PPO", "SB3 PPO")}, **result["rows"]}
        path.write_text(json.dumps(result, indent=1))
        print(table([result]), flush=True)


if __name__ == "__main__":
    main()
