"""Multi-agent PPO (MAPPO: shared actor, centralized critic) with TorchRL on a per-particle
multi-agent task: every particle is an agent with its own local observation (its k nearest
neighbors from the hash, padded with a mask) and its own acceleration.

Keys follow TorchRL's multi-agent convention: ("agents", "observation") [B, M, O],
("agents", "action") [B, M, 2], ("agents", "reward") [B, M, 1]; done flags at the root.

Run: OMP_NUM_THREADS=1 python examples/torchrl_mappo.py [--task Flocking|MultiNavigation|Dispersion]
     [--frames 150000] [--ippo] [--smoke]
"""

from __future__ import annotations

import argparse

import torch

from rdpe_envs import AGENT_TASKS
from rdpe_envs import evaluation as E
from rdpe_envs.training import train_torchrl_mappo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="MultiNavigation", choices=sorted(AGENT_TASKS))
    parser.add_argument("--frames", type=int, default=150_000)
    parser.add_argument("--ippo", action="store_true", help="independent critics (IPPO) instead of MAPPO's")
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    frames, seeds = (2048, E.SEEDS[:4]) if args.smoke else (args.frames, E.SEEDS)
    policy = train_torchrl_mappo(args.task, frames, num_envs=8 if args.smoke else 32, centralized_critic=not args.ippo)
    task = AGENT_TASKS[args.task]
    print(f"{args.task}, {len(seeds)} evaluation episodes (team return ± std, success rate):")
    for name, p in (("random", E.random_policy(0)), ("zero", E.zero_policy), ("scripted", E.scripted_policy),
                    ("IPPO" if args.ippo else "MAPPO", policy)):
        print(f"  {name:12s} {E.run_episodes(task(), p, seeds)}")


if __name__ == "__main__":
    main()
