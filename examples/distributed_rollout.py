"""Shard the worlds of a batched environment over processes: one rank per GPU (NCCL) or per CPU
core (gloo), each stepping only its own worlds, with collectives for the statistics.

Run:
    torchrun --nproc_per_node=N examples/distributed_rollout.py [--worlds 1024] [--steps 200] [--check]
    python examples/distributed_rollout.py --smoke          # one process, same code

Every world has the seed it would have in one big batch (``world_offset``), so the sharded run
reproduces the single-process run world by world; ``--check`` verifies that on rank 0.
"""

from __future__ import annotations

import argparse

import torch

from rdpe_envs import FlockSteer
from rdpe_envs.sharded import make_env, rollout
from rdpe_torch.distributed import WorldShard, close_shard, init_shard


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds", type=int, default=1024, help="worlds in all, over every rank")
    parser.add_argument("--particles", type=int, default=64)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--check", action="store_true", help="rank 0 re-runs every world alone and compares")
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    if args.smoke:
        args.worlds, args.steps, args.check = 8, 20, True

    shard = init_shard(args.worlds)  # reads torchrun's RANK / WORLD_SIZE / LOCAL_RANK
    task = FlockSteer(num_particles=args.particles, max_episode_steps=100)
    env = make_env(task, shard)  # worlds [shard.start, shard.stop) of the global batch, on shard.device
    result = rollout(env, args.steps, shard, warmup=5)

    # what crosses worlds goes through collectives; the per-world rows stay where they are
    mean_return = shard.mean(result.returns)
    episodes = shard.sum(result.episodes)
    seconds = shard.per_rank(torch.tensor(result.seconds, dtype=torch.float64, device=shard.device))
    returns = shard.gather(result.returns)  # [worlds], in global world order, on every rank

    if shard.rank == 0:
        rate = args.worlds * args.steps / float(seconds.max())
        print(f"{shard.world_size} rank(s) on {shard.device.type}, {args.worlds} worlds x {args.particles} particles: "
              f"{rate:,.0f} env-steps/s; mean return {float(mean_return):.4f} over {int(episodes)} finished episodes; "
              f"best world {int(returns.argmax())} ({float(returns.max()):.4f})")
        if args.check:
            alone = WorldShard(args.worlds, 0, 1, shard.device, 0, args.worlds)
            reference = rollout(make_env(task, alone), args.steps, alone, warmup=5)
            same = torch.equal(reference.returns, returns)
            print(f"single-process rollout of all {args.worlds} worlds equals the sharded one world by world: {same}")
            if not same:
                raise SystemExit(1)
    close_shard()


if __name__ == "__main__":
    main()
