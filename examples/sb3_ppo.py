"""Stable-Baselines3 PPO on a batched particle task, through rdpe_envs.sb3.ParticleVecEnv (an SB3
VecEnv over one batched simulation: no per-world Python env, no glue code).

Run: OMP_NUM_THREADS=1 python examples/sb3_ppo.py [--task Navigation] [--steps 150000] [--smoke]
"""

from __future__ import annotations

import argparse

import torch
from stable_baselines3 import PPO

from rdpe_envs import TASKS
from rdpe_envs.sb3 import ParticleVecEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="Navigation", choices=sorted(TASKS))
    parser.add_argument("--steps", type=int, default=150_000)
    parser.add_argument("--smoke", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    venv = ParticleVecEnv(args.task, 4 if args.smoke else 16, seed=0)
    model = PPO("MlpPolicy", venv, n_steps=64 if args.smoke else 256, verbose=0 if args.smoke else 1, device="cpu")
    model.learn(512 if args.smoke else args.steps)
    obs = venv.reset()
    returns, successes, episodes = 0.0, 0, 0
    for _ in range(venv.task.max_episode_steps):
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, done, infos = venv.step(action)
        returns += float(reward.sum())
        for info, d in zip(infos, done):
            if d:
                episodes += 1
                successes += bool(info["is_success"])
    print(f"{args.task}: {episodes} episodes ended, success {successes}/{episodes}, "
          f"reward per world {returns / venv.num_envs:.2f} over {venv.task.max_episode_steps} steps")


if __name__ == "__main__":
    main()
