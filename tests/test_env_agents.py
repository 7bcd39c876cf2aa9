"""Multi-agent tasks: local neighborhoods, the TorchRL multi-agent env (both group maps), the
PettingZoo ParallelEnv, the centralized view."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("torchrl")
import rdpe_envs  # noqa: E402
from rdpe_envs.core import EnvCore  # noqa: E402
from rdpe_envs.neighborhoods import nearest, neighborhood_search  # noqa: E402

AGENTS = list(rdpe_envs.AGENT_TASKS)


def test_dense_and_hash_neighborhoods_agree_with_a_brute_force_reference():
    gen = torch.Generator().manual_seed(0)
    pos = torch.rand(3, 60, 2, generator=gen) * 2 - 1
    alive = torch.rand(3, 60, generator=gen) > 0.1
    k, radius = 5, 0.35
    dense = nearest(pos, k, radius, alive=alive)
    search = neighborhood_search((-1.0, -1.0), (1.0, 1.0), radius, k, 3)
    hashed = nearest(pos, k, radius, alive=alive, method="hash", search=search)
    for b in range(3):
        for i in range(60):
            d = (pos[b] - pos[b, i]).norm(dim=-1)
            ok = alive[b] & (d < radius) & (torch.arange(60) != i) & alive[b, i]
            want = sorted(d[ok].tolist())[:k]
            for nb in (dense, hashed):
                got = nb.dist[b, i][nb.mask[b, i]].tolist()
                assert np.allclose(got, want, atol=1e-6), (b, i, got, want)
    assert torch.equal(dense.mask, hashed.mask)
    assert torch.allclose(dense.disp, hashed.disp)
    vel = torch.rand(3, 60, 2, generator=gen)
    g = dense.gather(vel)
    assert torch.equal(g[dense.mask], vel[torch.arange(3)[:, None, None].expand_as(dense.index)[dense.mask],
                                           dense.index[dense.mask]])
    assert (g[~dense.mask] == 0).all()


def test_neighborhood_pads_when_fewer_particles_than_slots():
    nb = nearest(torch.zeros(2, 3, 2) + torch.tensor([[0.0, 0.0], [0.1, 0.0], [0.0, 0.2]]), 6, 1.0)
    assert nb.mask.shape == (2, 3, 6) and nb.mask.sum(-1).tolist() == [[2, 2, 2]] * 2
    assert torch.allclose(nb.dist[0, 0, :2], torch.tensor([0.1, 0.2]))


@pytest.mark.parametrize("name", AGENTS)
def test_agent_torchrl_env_specs_pass_for_both_group_maps(name):
    from torchrl.envs.utils import MarlGroupMapType, check_env_specs

    env = rdpe_envs.AgentTorchRLEnv(name, 2, seed=0)
    check_env_specs(env)
    m = env.task.num_agents
    td = env.rollout(3)
    assert td["agents", "observation"].shape == (2, 3, m, env.task.observation_size)
    assert td["next", "agents", "reward"].shape == (2, 3, m, 1) and td["next", "done"].shape == (2, 3, 1)
    assert env.group_map == {"agents": [f"agent_{i}" for i in range(m)]}
    per = rdpe_envs.AgentTorchRLEnv(name, 2, seed=0, group_map=MarlGroupMapType.ONE_GROUP_PER_AGENT)
    check_env_specs(per)
    td2 = per.rollout(3)
    # the same worlds, the same zero-free random actions replayed: one group per agent holds agent i's rows
    assert td2["agent_0", "observation"].shape == (2, 3, env.task.observation_size)
    assert torch.equal(td2[f"agent_{m - 1}", "observation"][:, 0], td["agents", "observation"][:, 0, m - 1])


@pytest.mark.parametrize("name", AGENTS)
def test_per_agent_actions_move_only_their_agent(name):
    core = EnvCore(rdpe_envs.AGENT_TASKS[name](), 1, seed=0)
    core.reset(seed=0)
    m = core.task.num_agents
    action = torch.zeros(1, m, 2)
    base = core.sim.state.clone()
    core.step(action)
    still = core.sim.state.pos.clone()
    core.sim.set_state(base)
    action[0, 0] = torch.tensor([1.0, 1.0])
    core.step(action)
    moved = core.sim.state.pos
    assert not torch.equal(moved[0, 0], still[0, 0])
    far = [i for i in range(1, m) if (base.pos[0, i] - base.pos[0, 0]).norm() > 0.3]  # out of any interaction
    assert all(torch.equal(moved[0, i], still[0, i]) for i in far)


@pytest.mark.parametrize("name", AGENTS)
def test_pettingzoo_parallel_api(name):
    from pettingzoo.test import parallel_api_test

    env = rdpe_envs.ParticleParallelEnv(name, seed=0, render_mode="rgb_array")
    parallel_api_test(env, num_cycles=30)
    obs, info = env.reset(seed=1)
    assert set(obs) == set(env.possible_agents) and env.render().shape == (256, 256, 3)
    assert env.state().shape == (len(env.possible_agents) * env.task.observation_size,)


def test_centralized_view_matches_the_agents_mean_reward():
    task = rdpe_envs.MultiNavigation()
    agents, central = EnvCore(task, 2, seed=3), EnvCore(rdpe_envs.Centralized(rdpe_envs.MultiNavigation()), 2, seed=3)
    gen = torch.Generator().manual_seed(1)
    for _ in range(5):
        a = torch.rand(2, task.num_agents, 2, generator=gen) * 2 - 1
        o1, r1, *_ = agents.step(a)
        o2, r2, *_ = central.step(a.reshape(2, -1))
        assert torch.equal(o1.reshape(2, -1), o2) and torch.allclose(r1.mean(1), r2)
