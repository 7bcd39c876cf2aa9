"""Discrete actions of the multi-agent front ends (VMAS's ``continuous_actions=False``)."""

from __future__ import annotations

import pytest
import torch

from rdpe_envs.discrete_actions import num_choices, to_continuous


def test_the_digits_are_vmas_s_stay_decrement_increment_with_the_first_axis_most_significant():
    expected = {0: (0, 0), 1: (0, -1), 2: (0, 1), 3: (-1, 0), 4: (-1, -1), 5: (-1, 1), 6: (1, 0), 7: (1, -1), 8: (1, 1)}
    got = to_continuous(torch.arange(9), 2)
    assert got.tolist() == [list(map(float, expected[i])) for i in range(9)]
    three = to_continuous(torch.arange(27), 3)
    assert num_choices(3) == 27 and three.shape == (27, 3)
    assert len({tuple(r) for r in three.tolist()}) == 27  # every combination once
    assert three[9 * 2 + 3 * 1 + 0].tolist() == [1.0, -1.0, 0.0]
    assert to_continuous(torch.tensor([[3.0, 8.0]]), 2).shape == (1, 2, 2)  # whole floats are accepted


@pytest.mark.parametrize("bad", [torch.tensor([9]), torch.tensor([-1]), torch.tensor([0.5]), torch.tensor([True])])
def test_choices_outside_the_range_are_refused(bad):
    with pytest.raises(ValueError, match="action"):
        to_continuous(bad, 2)


def test_torchrl_env_with_discrete_actions_passes_the_spec_check_and_steps():
    from torchrl.envs.utils import check_env_specs

    from rdpe_envs.torchrl_agents import AgentTorchRLEnv

    env = AgentTorchRLEnv("Flocking", num_envs=3, seed=0, discrete_actions=True)
    spec = env.full_action_spec["agents", "action"]
    assert spec.dtype == torch.int64 and spec.shape == (3, env.n_agents) and spec.space.n == 9
    check_env_specs(env)
    td = env.rollout(5)
    assert td["next", "agents", "reward"].shape == (3, 5, env.n_agents, 1)


def test_pettingzoo_env_with_discrete_actions_passes_the_parallel_api_test():
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test

    from rdpe_envs.pettingzoo_env import ParticleParallelEnv

    env = ParticleParallelEnv("MultiNavigation", seed=0, discrete_actions=True)
    assert env.action_space("agent_0").n == 9
    parallel_api_test(env, num_cycles=20)


def test_discrete_actions_match_vmas_navigation_step_by_step():
    """VMAS's navigation with ``continuous_actions=False`` and ours with the same choices, from
    VMAS's reset (copied into our worlds): the same observations and rewards (VMAS's tolerance of
    tests/test_vmas_like.py)."""
    vmas = pytest.importorskip("vmas")
    from test_vmas_like import OBS_ATOL, REWARD_ATOL, vmas_bodies

    from rdpe_envs.torchrl_agents import AgentTorchRLEnv
    from rdpe_envs.vmas_like import load_bodies

    torch.set_num_threads(1)
    worlds, steps = 2, 40
    env = vmas.make_env("navigation", num_envs=worlds, device="cpu", continuous_actions=False, seed=0, max_steps=None,
                        n_agents=4)
    first = torch.stack(env.reset(), 1)
    ours = AgentTorchRLEnv("VmasNavigation", num_envs=worlds, seed=0, discrete_actions=True, n_agents=4,
                           max_episode_steps=10 ** 6, vmas_batch_cull=True)
    ours.reset()
    obs0 = load_bodies(ours.core, vmas_bodies(env, ours.task))
    assert (obs0 - first).abs().max() <= OBS_ATOL
    gen = torch.Generator().manual_seed(0)
    moved = 0.0
    from tensordict import TensorDict

    for _ in range(steps):
        choice = torch.randint(0, 9, (worlds, 4), generator=gen)
        v_obs, v_rew, _, _ = env.step([choice[:, i:i + 1] for i in range(4)])
        td = ours.step(TensorDict({("agents", "action"): choice}, batch_size=[worlds]))
        o, r = td["next", "agents", "observation"], td["next", "agents", "reward"][..., 0]
        assert (torch.stack(v_obs, 1) - o).abs().max() <= OBS_ATOL
        assert (torch.stack([x.reshape(worlds) for x in v_rew], 1) - r).abs().max() <= REWARD_ATOL
        moved = max(moved, float(o[..., 2:4].abs().max()))  # velocities: the choices pushed the agents
    assert moved > 0.05
