"""Train PPO (TorchRL) on a single-agent task and compare it with the random, zero, best-constant
and scripted baselines on the fixed evaluation seeds.

The environment is ``rdpe_envs.ParticleTorchRLEnv(task)``: B worlds in one batched simulation.
Default task: Herding (move a shepherd that the flock flees; drive the flock into the goal).

Run: OMP_NUM_THREADS=1 python examples/torchrl_ppo.py [--task Herding] [--frames 150000] [--smoke]
(one thread: on a small CPU more threads only add contention; see docs/environments.md)
"""

from __future__ import annotations

import argparse

import torch

from rdpe_envs import TASKS
from rdpe_envs import evaluation as E
from rdpe_envs.training import train_torchrl_ppo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="Herding", choices=sorted(TASKS))
    parser.add_argument("--frames", type=int, default=150_000)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    frames, seeds = (2048, E.SEEDS[:4]) if args.smoke else (args.frames, E.SEEDS)
    policy = train_torchrl_ppo(args.task, frames, num_envs=8 if args.smoke else 32)
    task = TASKS[args.task]
    print(f"{args.task}, {len(seeds)} evaluation episodes (return ± std, success rate):")
    for name, p in (("random", E.random_policy(0)), ("zero", E.zero_policy), ("scripted", E.scripted_policy),
                    ("TorchRL PPO", policy)):
        print(f"  {name:12s} {E.run_episodes(task(), p, seeds)}")


if __name__ == "__main__":
    main()
