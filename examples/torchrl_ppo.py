"""Train PPO (TorchRL) on flock steering and compare the learned policy with a random one.

The environment is rdpe_envs.ParticleTorchRLEnv("FlockSteer"): B worlds of 64 boids in one
batched simulation; the action sets the Separate/Cohere/Align strengths of each world every
step; the reward is flock polarization minus a collision penalty.

Run: python examples/torchrl_ppo.py [--smoke] [--iterations N]
"""

from __future__ import annotations

import argparse
import warnings

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn

with warnings.catch_warnings():  # torchrl 0.15 warns about its own weight-updater classes on import
    warnings.simplefilter("ignore", DeprecationWarning)
    from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from rdpe_envs.torchrl_env import ParticleTorchRLEnv


def make_env(num_envs: int, seed: int, horizon: int) -> ParticleTorchRLEnv:
    return ParticleTorchRLEnv("FlockSteer", num_envs, seed=seed, max_episode_steps=horizon)


def make_agent(env: ParticleTorchRLEnv):
    obs, act = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    body = nn.Sequential(nn.Linear(obs, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, 2 * act),
                         NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(body, in_keys=["observation"], out_keys=["loc", "scale"]),
                               in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=TanhNormal,
                               distribution_kwargs={"low": -1.0, "high": 1.0}, return_log_prob=True)
    value = ValueOperator(nn.Sequential(nn.Linear(obs, 64), nn.Tanh(), nn.Linear(64, 1)), in_keys=["observation"])
    return actor, value


def episode_return(env: ParticleTorchRLEnv, policy=None, steps: int = 100) -> float:
    """Mean over worlds of the return of one episode (a policy, or uniform random actions)."""
    env.set_seed(1234)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(steps, policy=policy, break_when_any_done=False)
    return td["next", "reward"].sum(1).mean().item()


def train(iterations: int, num_envs: int = 16, horizon: int = 100, seed: int = 0) -> tuple[float, float]:
    torch.manual_seed(seed)
    env = make_env(num_envs, seed, horizon)
    actor, value = make_agent(env)
    frames = num_envs * 64
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames * iterations,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames), sampler=SamplerWithoutReplacement(), batch_size=256)
    advantage = GAE(gamma=0.98, lmbda=0.95, value_network=value, average_gae=True)
    loss_fn = ClipPPOLoss(actor_network=actor, critic_network=value, clip_epsilon=0.2, entropy_bonus=True,
                          entropy_coeff=1e-3, critic_coeff=1.0, loss_critic_type="smooth_l1")
    optim = torch.optim.Adam(loss_fn.parameters(), lr=3e-3)
    for i, data in enumerate(collector):
        with torch.no_grad():
            advantage(data)
        buffer.extend(data.reshape(-1))
        for _ in range(4):
            for _ in range(frames // 256):
                loss = loss_fn(buffer.sample())
                total = loss["loss_objective"] + loss["loss_critic"] + loss["loss_entropy"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss_fn.parameters(), 1.0)
                optim.step()
        collector.update_policy_weights_()
        reward = data["next", "reward"].mean().item()
        print(f"iteration {i:3d}  mean reward per step {reward:+.3f}", flush=True)
    collector.shutdown()
    test_env = make_env(8, seed + 1, horizon)
    random_return = episode_return(test_env)
    learned_return = episode_return(test_env, actor)
    return learned_return, random_return


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--smoke", action="store_true")
    parser.add_argument("--iterations", type=int, default=20)
    args = parser.parse_args()
    learned, random = train(1 if args.smoke else args.iterations, num_envs=4 if args.smoke else 16,
                            horizon=20 if args.smoke else 100)
    print(f"episode return over 100 steps: learned policy {learned:.2f}, random policy {random:.2f}")


if __name__ == "__main__":
    main()
