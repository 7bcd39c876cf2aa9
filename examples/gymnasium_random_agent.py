"""A random agent on the batched Gymnasium vector environment, and the single-world view.

`gym.make_vec(..., vectorization_mode="vector_entry_point")` gives the native vector env:
all worlds are one batched simulation (not one Python object per world). Observations come
back as numpy arrays; pass array_backend="torch" to keep tensors on the device.

Run: python examples/gymnasium_random_agent.py [--smoke]
"""

import argparse

import gymnasium as gym
import numpy as np

import rdpe_envs  # noqa: F401  (registers rdpe/FlockSteer-v0, rdpe/Herding-v0, rdpe/EpidemicContainment-v0)


def main(steps: int) -> None:
    envs = gym.make_vec("rdpe/EpidemicContainment-v0", num_envs=8, vectorization_mode="vector_entry_point")
    obs, info = envs.reset(seed=0)
    returns = np.zeros(envs.num_envs)
    finished = []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
        returns += reward
        for i in np.flatnonzero(terminated | truncated):  # NEXT_STEP autoreset: they restart on the next step
            finished.append(returns[i])
            returns[i] = 0
    print(f"{steps} steps x {envs.num_envs} worlds; observation {obs.shape}; "
          f"{len(finished)} episodes finished, mean return {np.mean(finished) if finished else float('nan'):.2f}")

    env = gym.make("rdpe/Herding-v0", render_mode="rgb_array")  # one world, numpy in and out
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    frame = env.render()
    print(f"single env: observation {obs.shape}, reward {reward:.3f}, frame {frame.shape} {frame.dtype}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true")
    main(10 if parser.parse_args().smoke else 400)
