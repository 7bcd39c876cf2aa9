"""TorchRL's multi-process collector over batched particle environments: one worker process per
device, each holding one ParticleTorchRLEnv of B worlds (a disjoint shard of the global batch,
through ``world_offset``), all driven by one policy.

Run: python examples/torchrl_multi_collector.py [--smoke] [--worlds-per-env 256] [--batches 10]

On a machine with G GPUs the workers' environments live on cuda:0 .. cuda:G-1; on a CPU-only
machine two workers share the CPU (one thread each).
"""

from __future__ import annotations

import argparse
import functools
import time
import warnings

import torch
from tensordict.nn import TensorDictModule
from torch import nn

with warnings.catch_warnings():  # torchrl 0.15 warns about its own weight-updater classes on import
    warnings.simplefilter("ignore", DeprecationWarning)
    from torchrl.collectors import MultiSyncCollector

from rdpe_envs.torchrl_env import ParticleTorchRLEnv


def make_env(worker: int, device: str, worlds: int, particles: int) -> ParticleTorchRLEnv:
    """Worker ``worker``'s environment: global worlds ``[worker * worlds, (worker + 1) * worlds)``."""
    torch.set_num_threads(1)
    return ParticleTorchRLEnv("FlockSteer", num_envs=worlds, device=device, seed=0, world_offset=worker * worlds,
                              num_particles=particles)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--worlds-per-env", type=int, default=256)
    parser.add_argument("--particles", type=int, default=64)
    parser.add_argument("--frames-per-env", type=int, default=16, help="env steps of each world per batch")
    parser.add_argument("--batches", type=int, default=10)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    if args.smoke:
        args.worlds_per_env, args.frames_per_env, args.batches = 4, 4, 2

    devices = [f"cuda:{i}" for i in range(torch.cuda.device_count())] or ["cpu", "cpu"]
    makers = [functools.partial(make_env, i, d, args.worlds_per_env, args.particles) for i, d in enumerate(devices)]
    probe = makers[0]()
    obs_size, act_size = probe.observation_spec["observation"].shape[-1], probe.action_spec.shape[-1]
    probe.close()
    torch.manual_seed(0)  # the policy's initial weights only; the environments use their own seeds
    policy = TensorDictModule(nn.Sequential(nn.Linear(obs_size, 64), nn.Tanh(), nn.Linear(64, act_size), nn.Tanh()),
                              in_keys=["observation"], out_keys=["action"])

    frames_per_batch = len(devices) * args.worlds_per_env * args.frames_per_env
    collector = MultiSyncCollector(makers, policy, frames_per_batch=frames_per_batch,
                                   total_frames=frames_per_batch * args.batches, env_device=devices,
                                   policy_device=devices, storing_device="cpu", cat_results="stack")
    t0, frames = None, 0
    for i, batch in enumerate(collector):
        if i == 0:  # the first batch includes the workers' start-up
            t0 = time.perf_counter()
            continue
        frames += batch.numel()
        reward = batch["next", "reward"].mean().item()
        print(f"batch {i}: {tuple(batch.shape)} frames, mean reward {reward:.4f}")
    collector.shutdown()
    if frames:
        rate = frames / (time.perf_counter() - t0)
        print(f"{len(devices)} workers on {sorted(set(devices))}: {rate:,.0f} env-steps/s after the first batch")


if __name__ == "__main__":
    main()
