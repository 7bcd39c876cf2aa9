"""Short PPO runs used by the baselines and the examples: TorchRL PPO (single agent), TorchRL
IPPO/MAPPO (multi-agent, parameters shared by the agents; MAPPO's critic sees every agent's
observation) and Stable-Baselines3 PPO on :class:`rdpe_envs.sb3.ParticleVecEnv`.

Each returns a deterministic :data:`rdpe_envs.evaluation.Policy` (the mean action) for
:func:`rdpe_envs.evaluation.run_episodes`. CPU-sized defaults: minutes per run with one thread.
"""

from __future__ import annotations

import inspect
import time
import warnings
from typing import Callable

import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn

from .core import EnvCore
from .evaluation import Policy

with warnings.catch_warnings():  # torchrl 0.15 warns about its own weight-updater classes on import
    warnings.simplefilter("ignore", DeprecationWarning)
    from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

# torchrl 0.15 registers a policy's transforms on the collector unless told not to; 0.11 has no such argument
_COLLECTOR_KWARGS = ({"auto_register_policy_transforms": False}
                     if "auto_register_policy_transforms" in inspect.signature(Collector.__init__).parameters else {})

Log = Callable[[str], None]


def _mlp(inputs: int, outputs: int, width: int = 64) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, width), nn.Tanh(), nn.Linear(width, width), nn.Tanh(), nn.Linear(width, outputs))


def _ppo_loop(env, actor, value, loss_fn, frames_per_batch: int, total_frames: int, epochs: int, minibatch: int,
              lr: float, log: Log, prepare=None) -> None:
    collector = Collector(env, actor, frames_per_batch=frames_per_batch, total_frames=total_frames, **_COLLECTOR_KWARGS)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(),
                          batch_size=minibatch)
    optim = torch.optim.Adam(loss_fn.parameters(), lr=lr)
    iterations = max(1, total_frames // frames_per_batch)
    start = time.perf_counter()
    for i, data in enumerate(collector):
        if prepare is not None:
            prepare(data)
        with torch.no_grad():
            loss_fn.value_estimator(data, params=loss_fn.critic_network_params, target_params=loss_fn.target_critic_network_params)
        buffer.extend(data.reshape(-1))
        for _ in range(epochs):
            for _ in range(max(1, frames_per_batch // minibatch)):
                loss = loss_fn(buffer.sample())
                total = loss["loss_objective"] + loss["loss_critic"] + loss["loss_entropy"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(loss_fn.parameters(), 1.0)
                optim.step()
        for group in optim.param_groups:  # linear learning-rate decay
            group["lr"] = lr * (1 - (i + 1) / iterations)
        collector.update_policy_weights_()
        if i % 10 == 0 or i == iterations - 1:
            rewards = [v for k, v in data["next"].items(include_nested=True, leaves_only=True)
                       if (k[-1] if isinstance(k, tuple) else k) == "reward"]
            log(f"iteration {i:3d}/{iterations}  mean reward per step {rewards[0].mean().item():+.4f}  "
                f"{time.perf_counter() - start:.0f} s")
    collector.shutdown()


def train_torchrl_ppo(task: str, frames: int = 150_000, num_envs: int = 32, seed: int = 0, lr: float = 3e-4,
                      minibatch: int = 256, log: Log = print, **task_kwargs) -> Policy:
    """PPO (clip 0.2, GAE 0.99/0.95, 10 epochs, minibatches of ``minibatch``, tanh-Normal actor)
    with TorchRL on :class:`rdpe_envs.ParticleTorchRLEnv`."""
    from .torchrl_env import ParticleTorchRLEnv  # noqa: PLC0415

    torch.manual_seed(seed)
    env = ParticleTorchRLEnv(task, num_envs, seed=seed, **task_kwargs)
    obs, act = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    body = nn.Sequential(_mlp(obs, 2 * act), NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(body, in_keys=["observation"], out_keys=["loc", "scale"]),
                               in_keys=["loc", "scale"], spec=env.action_spec, distribution_class=TanhNormal,
                               distribution_kwargs={"low": -1.0, "high": 1.0}, return_log_prob=True)
    value = ValueOperator(_mlp(obs, 1), in_keys=["observation"])
    loss_fn = ClipPPOLoss(actor_network=actor, critic_network=value, clip_epsilon=0.2, entropy_bonus=True,
                          entropy_coeff=1e-3, critic_coeff=0.5, loss_critic_type="smooth_l1")
    loss_fn.make_value_estimator(gamma=0.99, lmbda=0.95)
    _ppo_loop(env, actor, value, loss_fn, num_envs * 64, frames, 10, minibatch, lr, log)

    def policy(core: EnvCore, observation: torch.Tensor) -> torch.Tensor:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return actor(TensorDict(observation=observation, batch_size=observation.shape[:1]))["action"]

    return policy


def train_torchrl_mappo(task: str, frames: int = 150_000, num_envs: int = 32, seed: int = 0, lr: float = 3e-4,
                        centralized_critic: bool = True, log: Log = print, **task_kwargs) -> Policy:
    """MAPPO (``centralized_critic=True``) or IPPO with TorchRL on
    :class:`rdpe_envs.AgentTorchRLEnv`: one actor and one critic shared by all agents
    (``MultiAgentMLP``); the team's done flags are expanded to the agents for GAE."""
    from .torchrl_agents import AgentTorchRLEnv  # noqa: PLC0415

    torch.manual_seed(seed)
    env = AgentTorchRLEnv(task, num_envs, seed=seed, **task_kwargs)
    m = env.task.num_agents
    obs = env.observation_spec["agents", "observation"].shape[-1]
    act = env.action_spec["agents", "action"].shape[-1]
    policy_net = nn.Sequential(
        MultiAgentMLP(n_agent_inputs=obs, n_agent_outputs=2 * act, n_agents=m, centralized=False, share_params=True,
                      depth=2, num_cells=64, activation_class=nn.Tanh),
        NormalParamExtractor())
    actor = ProbabilisticActor(
        TensorDictModule(policy_net, in_keys=[("agents", "observation")], out_keys=[("agents", "loc"), ("agents", "scale")]),
        in_keys=[("agents", "loc"), ("agents", "scale")], out_keys=[("agents", "action")],
        spec=env.action_spec["agents", "action"], distribution_class=TanhNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0}, return_log_prob=True, log_prob_key=("agents", "sample_log_prob"))
    critic_net = MultiAgentMLP(n_agent_inputs=obs, n_agent_outputs=1, n_agents=m, centralized=centralized_critic,
                               share_params=True, depth=2, num_cells=64, activation_class=nn.Tanh)
    value = TensorDictModule(critic_net, in_keys=[("agents", "observation")], out_keys=[("agents", "state_value")])
    loss_fn = ClipPPOLoss(actor_network=actor, critic_network=value, clip_epsilon=0.2, entropy_bonus=True,
                          entropy_coeff=1e-3, critic_coeff=0.5, loss_critic_type="smooth_l1", normalize_advantage=False)
    loss_fn.set_keys(reward=("agents", "reward"), action=("agents", "action"), value=("agents", "state_value"),
                     done=("agents", "done"), terminated=("agents", "terminated"),
                     sample_log_prob=("agents", "sample_log_prob"))
    loss_fn.make_value_estimator(gamma=0.99, lmbda=0.95)

    def expand_done(data):
        shape = data.get(("next", "agents", "reward")).shape
        for key in ("done", "terminated"):
            data.set(("next", "agents", key), data.get(("next", key)).unsqueeze(-1).expand(shape))

    _ppo_loop(env, actor, value, loss_fn, num_envs * 64, frames, 10, 512, lr, log, prepare=expand_done)

    def policy(core: EnvCore, observation: torch.Tensor) -> torch.Tensor:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            td = TensorDict({"agents": TensorDict(observation=observation, batch_size=observation.shape[:2])},
                            batch_size=observation.shape[:1])
            return actor(td)["agents", "action"]

    return policy


def train_sb3_ppo(task: str, steps: int = 150_000, num_envs: int = 16, seed: int = 0, n_steps: int = 256,
                  log: Log = print, **task_kwargs) -> Policy:
    """Stable-Baselines3 ``PPO("MlpPolicy")`` with its default hyperparameters except the rollout
    (``num_envs`` worlds x ``n_steps``) on :class:`rdpe_envs.sb3.ParticleVecEnv`, no other glue."""
    from stable_baselines3 import PPO  # noqa: PLC0415

    from .sb3 import ParticleVecEnv  # noqa: PLC0415

    venv = ParticleVecEnv(task, num_envs, seed=seed, **task_kwargs)
    model = PPO("MlpPolicy", venv, n_steps=n_steps, seed=seed, verbose=0, device="cpu")
    start = time.perf_counter()
    model.learn(steps)
    log(f"SB3 PPO: {steps} steps in {time.perf_counter() - start:.0f} s")

    def policy(core: EnvCore, observation: torch.Tensor) -> torch.Tensor:
        action, _ = model.predict(observation.cpu().numpy(), deterministic=True)
        return torch.as_tensor(action, dtype=torch.float32).reshape(core.num_worlds, -1)

    return policy
