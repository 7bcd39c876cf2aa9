"""A random agent on the batched Gymnasium vector environment, the single-world view, and the
torch-native statistics wrappers.

`gym.make_vec(..., vectorization_mode="vector_entry_point")` gives the native vector env: all
worlds are one batched simulation (not one Python object per world). Observations come back as
numpy arrays; pass array_backend="torch" to keep tensors on the device (then use
rdpe_envs.wrappers, Gymnasium's wrappers' torch-native twins). The autoreset mode is a plain
keyword: autoreset_mode="NextStep" (default), "SameStep" or "Disabled".

Run: python examples/gymnasium_random_agent.py [--smoke]
"""

import argparse

import gymnasium as gym
import numpy as np
import torch

import rdpe_envs  # noqa: F401  (registers rdpe/FlockSteer-v1, rdpe/Herding-v1, ... with spec.max_episode_steps)
from rdpe_envs import wrappers


def main(steps: int) -> None:
    torch.set_num_threads(1)
    envs = gym.make_vec("rdpe/EpidemicContainment-v1", num_envs=8, vectorization_mode="vector_entry_point")
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    obs, info = envs.reset(seed=0)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
    print(f"{steps} steps x {envs.num_envs} worlds; observation {obs.shape}; info keys {sorted(k for k in info if not k.startswith('_'))}; "
          f"{len(envs.return_queue)} episodes finished, mean return {np.mean(envs.return_queue) if envs.return_queue else float('nan'):.2f}")

    tenvs = gym.make_vec("rdpe/Navigation-v0", num_envs=8, vectorization_mode="vector_entry_point", array_backend="torch")
    tenvs = wrappers.RecordEpisodeStatistics(wrappers.NormalizeObservation(tenvs))
    obs, info = tenvs.reset(seed=0)
    obs, reward, terminated, truncated, info = tenvs.step(torch.rand(8, 2) * 2 - 1)
    print(f"torch backend: observation {type(obs).__name__} {tuple(obs.shape)} {obs.dtype}, reward {reward.dtype}")

    env = gym.make("rdpe/Herding-v1", render_mode="rgb_array")  # one world, numpy in and out
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    frame = env.render()
    print(f"single env: observation {obs.shape}, reward {reward:.3f}, in_goal {info['in_goal']:.2f}, "
          f"frame {frame.shape} {frame.dtype} (shepherd and goal drawn), horizon {env.spec.max_episode_steps}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true")
    main(10 if parser.parse_args().smoke else 400)
