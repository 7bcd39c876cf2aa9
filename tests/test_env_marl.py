"""Multi-agent ecosystem conventions: TorchRL's MAPPO tutorial (``tutorials/sphinx-tutorials/
multiagent_ppo.py``, written for ``VmasEnv``) with :class:`AgentTorchRLEnv` in place of ``VmasEnv``,
the constructor being the only change, and PettingZoo's ``state_space``."""

from __future__ import annotations

import numpy as np
import pytest
import torch

torchrl = pytest.importorskip("torchrl")
rdpe_envs = pytest.importorskip("rdpe_envs")


def _vmas_env(num_envs: int, max_steps: int, device, n_agents: int):
    from torchrl.envs.libs.vmas import VmasEnv

    # the tutorial's constructor, as it stands there
    return VmasEnv(scenario="navigation", num_envs=num_envs, continuous_actions=True, max_steps=max_steps,
                   device=device, n_agents=n_agents)


def _agent_env(num_envs: int, max_steps: int, device, n_agents: int):
    # the one change: this constructor in place of the tutorial's VmasEnv(...)
    return rdpe_envs.AgentTorchRLEnv("MultiNavigation", num_envs=num_envs, max_episode_steps=max_steps,
                                     device=device, num_particles=n_agents, seed=0)


@pytest.mark.parametrize("constructor", ["AgentTorchRLEnv", "VmasEnv"])
def test_torchrl_mappo_tutorial_runs_with_agent_env_in_place_of_vmas_env(constructor):
    """The tutorial's lines after its constructor, shortened to two iterations, run the same for
    ``VmasEnv`` (where vmas is installed: the reference) and ``AgentTorchRLEnv``. Four lines of the
    tutorial fail on the installed TorchRL for ``VmasEnv`` too, and use TorchRL's current names
    here: ``env.action_spec`` is the whole ``Composite`` for a nested action key (its
    ``shape[-1]`` is the batch size), so ``env.full_action_spec[env.action_key]``;
    ``TanhNormal``'s ``min``/``max`` are ``low``/``high``; ``ClipPPOLoss``'s ``entropy_coef`` is
    ``entropy_coeff``; ``SyncDataCollector`` is ``Collector`` from torchrl 0.15. The tutorial's
    ``env.unbatched_action_spec`` (gone from ``VmasEnv`` in torchrl 0.15) is checked on
    ``AgentTorchRLEnv`` alone."""
    if constructor == "VmasEnv":
        pytest.importorskip("vmas", reason="vmas (the bench extra) is not installed: no VmasEnv to compare with")
    from tensordict.nn import TensorDictModule
    from tensordict.nn.distributions import NormalParamExtractor
    try:
        from torchrl.collectors import SyncDataCollector
    except ImportError:  # torchrl >= 0.15 names it Collector
        from torchrl.collectors import Collector as SyncDataCollector
    from torchrl.data.replay_buffers import ReplayBuffer
    from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
    from torchrl.data.replay_buffers.storages import LazyTensorStorage
    from torchrl.envs import RewardSum, TransformedEnv
    from torchrl.envs.utils import check_env_specs
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
    from torchrl.objectives import ClipPPOLoss, ValueEstimators

    torch.manual_seed(0)
    device = vmas_device = torch.device("cpu")
    # the tutorial's hyperparameters, scaled down to two iterations
    frames_per_batch, n_iters = 80, 2
    total_frames = frames_per_batch * n_iters
    num_epochs, minibatch_size, lr, max_grad_norm = 1, 40, 3e-4, 1.0
    clip_epsilon, gamma, lmbda, entropy_eps = 0.2, 0.99, 0.9, 1e-4
    max_steps = 20
    num_vmas_envs = frames_per_batch // max_steps
    n_agents = 3

    env = {"VmasEnv": _vmas_env, "AgentTorchRLEnv": _agent_env}[constructor](num_vmas_envs, max_steps, vmas_device,
                                                                            n_agents)

    # what the tutorial prints and reads about the env
    assert env.n_agents == n_agents and env.group_map == {"agents": ["agent_0", "agent_1", "agent_2"]}
    assert (env.action_keys, env.reward_keys) == ([("agents", "action")], [("agents", "reward")])
    assert {"done", "terminated"} <= set(env.done_keys)  # shared flags at the root (+ "truncated" here)
    assert (env.action_key, env.reward_key) == (("agents", "action"), ("agents", "reward"))
    assert env.full_action_spec[env.action_key].shape == (num_vmas_envs, n_agents, 2)
    assert env.full_reward_spec[env.reward_key].shape == (num_vmas_envs, n_agents, 1)
    assert env.full_done_spec["done"].shape == (num_vmas_envs, 1)
    assert env.observation_spec["agents", "observation"].shape[:2] == (num_vmas_envs, n_agents)
    if constructor == "AgentTorchRLEnv":  # the tutorial's older name and TorchRL's current one agree
        assert env.agent_names == ["agent_0", "agent_1", "agent_2"]
        assert env.unbatched_action_spec == env.full_action_spec_unbatched
    env = TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[("agents", "episode_reward")]))
    check_env_specs(env)
    rollout = env.rollout(5)
    assert rollout.batch_size == (num_vmas_envs, 5)
    assert rollout["agents"].batch_size == (num_vmas_envs, 5, n_agents)

    policy_net = torch.nn.Sequential(
        MultiAgentMLP(n_agent_inputs=env.observation_spec["agents", "observation"].shape[-1],
                      n_agent_outputs=2 * env.full_action_spec[env.action_key].shape[-1], n_agents=env.n_agents,
                      centralised=False, share_params=True, device=device, depth=2, num_cells=64,
                      activation_class=torch.nn.Tanh),
        NormalParamExtractor(),
    )
    policy_module = TensorDictModule(policy_net, in_keys=[("agents", "observation")],
                                     out_keys=[("agents", "loc"), ("agents", "scale")])
    policy = ProbabilisticActor(
        module=policy_module, spec=env.full_action_spec_unbatched, in_keys=[("agents", "loc"), ("agents", "scale")],
        out_keys=[env.action_key], distribution_class=TanhNormal,
        distribution_kwargs={"low": env.full_action_spec_unbatched[env.action_key].space.low,
                             "high": env.full_action_spec_unbatched[env.action_key].space.high},
        return_log_prob=True, log_prob_key=("agents", "sample_log_prob"),
    )
    critic_net = MultiAgentMLP(n_agent_inputs=env.observation_spec["agents", "observation"].shape[-1],
                               n_agent_outputs=1, n_agents=env.n_agents, centralised=True, share_params=True,
                               device=device, depth=2, num_cells=64, activation_class=torch.nn.Tanh)
    critic = TensorDictModule(module=critic_net, in_keys=[("agents", "observation")],
                              out_keys=[("agents", "state_value")])
    policy(env.reset())
    critic(env.reset())

    collector = SyncDataCollector(env, policy, device=vmas_device, storing_device=device,
                                  frames_per_batch=frames_per_batch, total_frames=total_frames)
    replay_buffer = ReplayBuffer(storage=LazyTensorStorage(frames_per_batch, device=device),
                                 sampler=SamplerWithoutReplacement(), batch_size=minibatch_size)
    loss_module = ClipPPOLoss(actor_network=policy, critic_network=critic, clip_epsilon=clip_epsilon,
                              entropy_coeff=entropy_eps, normalize_advantage=False)
    loss_module.set_keys(reward=env.reward_key, action=env.action_key, sample_log_prob=("agents", "sample_log_prob"),
                         value=("agents", "state_value"), done=("agents", "done"), terminated=("agents", "terminated"))
    loss_module.make_value_estimator(ValueEstimators.GAE, gamma=gamma, lmbda=lmbda)
    GAE = loss_module.value_estimator  # noqa: N806
    optim = torch.optim.Adam(loss_module.parameters(), lr)

    before = [p.detach().clone() for p in loss_module.parameters()]
    episode_reward_mean_list = []
    for tensordict_data in collector:
        shape = tensordict_data.get_item_shape(("next", env.reward_key))
        tensordict_data.set(("next", "agents", "done"),
                            tensordict_data.get(("next", "done")).unsqueeze(-1).expand(shape))
        tensordict_data.set(("next", "agents", "terminated"),
                            tensordict_data.get(("next", "terminated")).unsqueeze(-1).expand(shape))
        with torch.no_grad():
            GAE(tensordict_data, params=loss_module.critic_network_params,
                target_params=loss_module.target_critic_network_params)
        replay_buffer.extend(tensordict_data.reshape(-1))
        for _ in range(num_epochs):
            for _ in range(frames_per_batch // minibatch_size):
                loss_vals = loss_module(replay_buffer.sample())
                loss_value = loss_vals["loss_objective"] + loss_vals["loss_critic"] + loss_vals["loss_entropy"]
                loss_value.backward()
                torch.nn.utils.clip_grad_norm_(loss_module.parameters(), max_grad_norm)
                optim.step()
                optim.zero_grad()
        collector.update_policy_weights_()
        done = tensordict_data.get(("next", "agents", "done"))
        episode_reward_mean_list.append(tensordict_data.get(("next", "agents", "episode_reward"))[done].mean().item())
    collector.shutdown()
    assert len(episode_reward_mean_list) == n_iters and all(np.isfinite(episode_reward_mean_list))
    assert any(not torch.equal(a, b) for a, b in zip(before, loss_module.parameters()))  # it trained


def test_pettingzoo_state_space_holds_the_state():
    env = rdpe_envs.ParticleParallelEnv("Dispersion", seed=0)
    env.reset(seed=1)
    space = env.state_space
    assert space.shape == (env.task.num_agents * env.task.observation_size,) and space.dtype == np.float32
    for _ in range(3):
        assert space.contains(env.state())
        env.step({a: env.action_space(a).sample() for a in env.agents})


def test_benchmarl_task_without_benchmarl_names_the_marl_extra(monkeypatch):
    import importlib
    import sys

    for name in ["benchmarl", *(m for m in sys.modules if m.startswith("benchmarl."))]:
        monkeypatch.setitem(sys.modules, name, None)  # as if BenchMARL were not installed
    monkeypatch.delitem(sys.modules, "rdpe_envs.benchmarl_task", raising=False)
    with pytest.raises(ImportError, match=r"needs BenchMARL: pip install .*'\.\[marl\]'.*torchrl<0\.12"):
        importlib.import_module("rdpe_envs.benchmarl_task")
