"""Sharded rollouts: the worlds of one batched environment spread over ranks (torch.distributed).

Each rank steps an :class:`~rdpe_envs.core.EnvCore` over its own worlds (built with
``world_offset`` = its first global world, so every world has the seed it has in one batch),
with a policy that is a function of the global world index and the step only
(:func:`seeded_actions`). Worlds that end an episode are reset in the same step. Nothing crosses
ranks during the rollout; results are gathered (exactly) or reduced at the end.

Run as a script under torchrun (the scaling benchmark does)::

    torchrun --nproc_per_node=2 -m rdpe_envs.sharded --worlds-per-rank 64 --steps 200 --json out.json
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from rdpe_torch import random as rnd
from rdpe_torch.distributed import WorldShard, close_shard, init_shard

from .core import EnvCore, Task
from .tasks import TASKS

_POLICY_STREAM = rnd.stream_id("rdpe_envs.sharded.policy")


def seeded_actions(seeds: Tensor, step: int, action_size: int) -> Tensor:
    """Actions ``[B, A]`` in ``[-1, 1]`` that depend on each world's policy seed and the step only."""
    counter = torch.full_like(seeds, step)
    return rnd.uniform(seeds, counter, _POLICY_STREAM, (action_size,)) * 2 - 1


@dataclass
class RolloutResult:
    """Per-world results of this rank's worlds (rows in global world order) and its timing.

    Attributes:
        returns: ``[num_local]`` summed rewards of every step (across episodes).
        episodes: ``[num_local]`` episodes finished.
        final_obs: ``[num_local, O]`` the last observation.
        seconds: wall time of the timed steps (device synchronized), warm-up excluded.
        steps: the timed steps.
    """

    returns: Tensor
    episodes: Tensor
    final_obs: Tensor
    seconds: float
    steps: int


def make_env(task: Task, shard: WorldShard, seed: int = 0, sync_every: int | None = None) -> EnvCore:
    """This rank's environment: the shard's worlds of the global batch, on the shard's device."""
    return EnvCore(task, shard.num_local, shard.device, seed, sync_every=sync_every, world_offset=shard.start)


def rollout(env: EnvCore, steps: int, shard: WorldShard, policy_seed: int = 1, warmup: int = 0) -> RolloutResult:
    """Step ``env`` (this rank's worlds) ``warmup + steps`` times under :func:`seeded_actions`.

    Returns and episode counts cover every step; the timing covers the last ``steps``.
    """
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps: expected a positive int, got {steps!r}")
    seeds = rnd.derive_seeds(policy_seed, shard.num_local, env.device, shard.start)
    returns = torch.zeros(shard.num_local, dtype=torch.float64, device=env.device)
    episodes = torch.zeros(shard.num_local, dtype=torch.int64, device=env.device)
    obs = env.reset()
    sync = torch.cuda.synchronize if env.device.type == "cuda" else (lambda: None)
    t0 = time.perf_counter()
    for t in range(warmup + steps):
        if t == warmup:
            sync()
            t0 = time.perf_counter()
        obs, reward, terminated, truncated = env.step(seeded_actions(seeds, t, env.action_size))
        returns += reward.to(torch.float64)
        done = terminated | truncated
        episodes += done.to(torch.int64)
        if bool(done.any()):  # one host sync per step, as the vector env's autoreset
            obs = env.reset(done)
    sync()
    return RolloutResult(returns, episodes, obs, time.perf_counter() - t0, steps)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="FlockSteer", choices=sorted(TASKS))
    parser.add_argument("--particles", type=int, default=64)
    parser.add_argument("--worlds-per-rank", type=int, default=64)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--backend", default=None, choices=["nccl", "gloo"], help="default: NCCL on GPUs, else gloo")
    parser.add_argument("--json", default=None, help="rank 0 writes the results here")
    args = parser.parse_args(argv)
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    shard = init_shard(args.worlds_per_rank * world_size, backend=args.backend)
    task = TASKS[args.task](num_particles=args.particles)
    env = make_env(task, shard)
    result = rollout(env, args.steps, shard, warmup=args.warmup)
    seconds = shard.per_rank(torch.tensor(result.seconds, dtype=torch.float64, device=shard.device))
    total_return = shard.sum(result.returns)
    if shard.rank == 0:
        report = {
            "task": args.task, "particles": args.particles, "ranks": shard.world_size,
            "backend": torch.distributed.get_backend() if shard.distributed else None,
            "worlds_per_rank": args.worlds_per_rank, "num_worlds": shard.num_worlds, "steps": args.steps,
            "device": str(shard.device) if shard.device.type == "cpu" else torch.cuda.get_device_name(shard.device),
            "env_steps_per_s_per_rank": (args.worlds_per_rank * args.steps / seconds).tolist(),
            # every rank's steps over the slowest rank's time: the throughput of the whole job
            "env_steps_per_s": shard.num_worlds * args.steps / float(seconds.max()),
            "mean_return": float(total_return) / shard.num_worlds,
        }
        print(json.dumps(report))
        if args.json:
            with open(args.json, "w") as f:
                json.dump(report, f, indent=1)
    close_shard()


if __name__ == "__main__":
    main()
