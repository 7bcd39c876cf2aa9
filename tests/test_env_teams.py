"""Teams with their own observation spaces (``VmasTag``: adversaries 16, the good agent 14) and
agents that finish one by one (``VmasNavigation(per_agent_done=True)``), through the core and the
TorchRL and PettingZoo front ends (:mod:`rdpe_envs.agent_groups`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from rdpe_envs.agent_tasks import Centralized
from rdpe_envs.core import EnvCore
from rdpe_envs.vmas_like import VmasNavigation, VmasTag

torchrl = pytest.importorskip("torchrl")
from rdpe_envs.torchrl_agents import AgentTorchRLEnv  # noqa: E402
from torchrl.envs.utils import MarlGroupMapType, check_env_specs  # noqa: E402


def _to_goal(obs: torch.Tensor) -> torch.Tensor:
    """VmasNavigation's agents pushed toward their goals (observation entries 4:6: position minus goal)."""
    return (-3 * obs[..., 4:6]).clamp(-1, 1)


# ------------------------------------------------------------------ teams
def test_tag_reaches_torchrl_as_its_two_teams():
    torch.set_num_threads(1)
    env = AgentTorchRLEnv("VmasTag", 3, seed=0)
    assert env.group_map == {"adversary": ["adversary_0", "adversary_1", "adversary_2"], "agent": ["agent_0"]}
    check_env_specs(env)
    td = env.rollout(4)
    assert td["next", "adversary", "observation"].shape == (3, 4, 3, 16)
    assert td["next", "agent", "observation"].shape == (3, 4, 1, 14)
    assert td["next", "adversary", "reward"].shape == (3, 4, 3, 1)
    padded = env.core.obs  # [B, M, 16]: the good agent's last two entries are padding
    assert torch.equal(td["next", "agent", "observation"][:, -1], padded[:, 3:, :14])
    assert torch.equal(td["next", "adversary", "observation"][:, -1], padded[:, :3])
    assert (padded[:, 3, 14:] == 0).all()


def test_tag_groups_are_torchrl_vmas_envs():
    """The default grouping is the one torchrl's own VmasEnv makes of VMAS's simple_tag."""
    pytest.importorskip("vmas")
    from torchrl.envs import VmasEnv

    theirs = VmasEnv("simple_tag", num_envs=2, device="cpu", seed=0)
    ours = AgentTorchRLEnv("VmasTag", 2, seed=0)
    assert ours.group_map == theirs.group_map
    for group in theirs.group_map:
        assert (ours.observation_spec[group, "observation"].shape[1:]
                == theirs.observation_spec[group, "observation"].shape[1:])
    one = AgentTorchRLEnv("VmasNavigation", 2, seed=0)  # one team: one group "agents", as VmasEnv's navigation
    assert one.group_map == VmasEnv("navigation", num_envs=2, device="cpu", seed=0).group_map


def test_tag_one_group_per_agent_and_a_dict_of_groups():
    torch.set_num_threads(1)
    env = AgentTorchRLEnv("VmasTag", 2, seed=0, group_map=MarlGroupMapType.ONE_GROUP_PER_AGENT)
    check_env_specs(env)
    td = env.rollout(2)
    assert td["next", "adversary_1", "observation"].shape == (2, 2, 16)
    assert td["next", "agent_0", "observation"].shape == (2, 2, 14)
    split = AgentTorchRLEnv("VmasTag", 2, seed=0, group_map={"red": ["adversary_0", "adversary_2"],
                                                               "blue": ["adversary_1"], "green": ["agent_0"]})
    check_env_specs(split)
    with pytest.raises(ValueError, match="group_map: group 'agents' stacks agents whose observations differ"):
        AgentTorchRLEnv("VmasTag", 2, group_map=MarlGroupMapType.ALL_IN_ONE_GROUP)
    with pytest.raises(ValueError, match="group_map"):
        AgentTorchRLEnv("VmasTag", 2, group_map={"all": ["adversary_0"]})


def test_tag_in_pettingzoo_has_each_teams_space():
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test
    from rdpe_envs.pettingzoo_env import ParticleParallelEnv

    torch.set_num_threads(1)
    env = ParticleParallelEnv("VmasTag", seed=0)
    assert env.possible_agents == ["adversary_0", "adversary_1", "adversary_2", "agent_0"]
    assert env.observation_space("adversary_2").shape == (16,) and env.observation_space("agent_0").shape == (14,)
    parallel_api_test(env, num_cycles=20)
    obs, _ = env.reset(seed=1)
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    state = env.state()
    assert state.shape == env.state_space.shape == (3 * 16 + 14,)
    assert np.array_equal(state, np.concatenate([obs[a] for a in env.possible_agents]))


def test_one_controller_refuses_teams_of_different_lengths():
    with pytest.raises(ValueError, match="agents: VmasTag's teams observe different lengths"):
        Centralized(VmasTag())
    with pytest.raises(ValueError, match="num_adversaries"):
        VmasTag(num_adversaries=0)


# ------------------------------------------------------------------ per-agent done
def test_a_finished_agent_earns_nothing_and_stays_put():
    """Pushed to their goals, agents finish at different steps; once done an agent's reward is 0
    and its position and rotation stay bitwise where they were (at rest), while the others move
    on; the world terminates exactly when all are done."""
    torch.set_num_threads(1)
    core = EnvCore(VmasNavigation(n_agents=3, per_agent_done=True), 4, seed=1)
    obs, n = core.obs, 3
    held_steps, moving_while_others_held, ended = 0, 0, 0
    for _ in range(80):
        before = core.task_state["agent_done"].clone()
        pos, rot = core.sim.state.pos[:, :n].clone(), core.sim.state.get("rot")[:, :n].clone()
        obs, reward, terminated, _ = core.step(_to_goal(obs) + 0.1)  # a bias: they would drift off the goal
        after = core.task_state["agent_done"]
        assert (after | ~before).all()  # done stays done
        assert (reward[before] == 0).all()
        assert torch.equal(core.sim.state.pos[:, :n][before], pos[before])
        assert torch.equal(core.sim.state.get("rot")[:, :n][before], rot[before])
        assert (core.sim.state.vel[:, :n][before] == 0).all()
        assert torch.equal(obs[..., :2][before], pos[before])  # the observation goes on (its position)
        assert torch.equal(terminated, after.all(1))
        held_steps += int(before.sum())
        moving = (core.sim.state.pos[:, :n] != pos).any(-1) & ~before
        moving_while_others_held += int((moving & before.any(1, keepdim=True)).sum())
        ended += int(terminated.sum())
    assert held_steps > 20 and moving_while_others_held > 5 and ended > 0


def test_a_finished_agents_action_changes_nothing():
    """Agent 0 finished, spinning and touching agent 1: whatever agent 0's action, the step is
    bitwise the same (its force is dropped before the substeps, not only its motion undone), and
    its rotation stays put while agent 1's turns."""
    from rdpe_envs.vmas_like.task import body_state, with_body_state

    torch.set_num_threads(1)
    outcomes = []
    for push in (0.0, 1.0, -1.0):
        core = EnvCore(VmasNavigation(n_agents=2, per_agent_done=True), 1, seed=0)
        s = body_state(core.sim)
        s.pos[0, 1] = s.pos[0, 0] + torch.tensor([0.199, 0.0])  # overlapping: contact forces act
        s.ang_vel[0, :2] = torch.tensor([2.0, 2.0])
        core.sim.set_state(with_body_state(core.sim, s))
        core.task_state = {**core.task_state, "agent_done": torch.tensor([[True, False]])}
        rot = core.sim.state.get("rot").clone()
        out = core.step(torch.tensor([[[push, 0.0], [0.0, 0.0]]]))
        state = core.sim.state
        assert state.get("rot")[0, 0] == rot[0, 0] and state.get("rot")[0, 1] != rot[0, 1]
        assert (state.vel[0, 0] == 0).all() and state.get("ang_vel")[0, 0] == 0
        outcomes.append((state.pos.clone(), state.vel.clone(), *out))
    for other in outcomes[1:]:
        for x, y in zip(outcomes[0], other):
            assert torch.equal(x, y)
    assert outcomes[0][1][0, 1, 0] > 0  # agent 1 was pushed off the held agent


def test_per_agent_done_changes_nothing_before_an_agent_finishes():
    """Until the first agent finishes, the option's run is bitwise the default's."""
    torch.set_num_threads(1)
    plain, option = (EnvCore(VmasNavigation(n_agents=3, per_agent_done=flag), 2, seed=2) for flag in (False, True))
    assert "agent_done" not in plain.task_state
    gen = torch.Generator().manual_seed(0)
    steps = 0
    for _ in range(40):
        action = (torch.rand(2, 3, 2, generator=gen) * 2 - 1) * 0.5 + _to_goal(plain.obs)
        a, b = plain.step(action), option.step(action)
        if option.task_state["agent_done"].any():
            break
        for x, y in zip(a, b):
            assert torch.equal(x, y)
        steps += 1
    assert steps > 3


def test_per_agent_done_in_torchrl_has_group_flags():
    torch.set_num_threads(1)
    env = AgentTorchRLEnv("VmasNavigation", 3, seed=1, n_agents=3, per_agent_done=True, max_episode_steps=40)
    assert set(env.done_keys) == {"done", "terminated", "truncated", ("agents", "done"), ("agents", "terminated"),
                                  ("agents", "truncated")}
    check_env_specs(env)
    plain = AgentTorchRLEnv("VmasNavigation", 3, seed=1, n_agents=3)
    assert set(plain.done_keys) == {"done", "terminated", "truncated"}  # the default: the team's flags only

    from tensordict.nn import TensorDictModule

    policy = TensorDictModule(_to_goal, in_keys=[("agents", "observation")], out_keys=[("agents", "action")])
    td = env.rollout(120, policy, break_when_any_done=False)  # torchrl resets the worlds that ended
    nxt = td["next"]
    agents = nxt["agents", "terminated"][..., 0]
    assert torch.equal(nxt["terminated"][..., 0], agents.all(-1))
    assert torch.equal(nxt["agents", "done"], nxt["agents", "terminated"] | nxt["agents", "truncated"])
    assert not (nxt["agents", "terminated"] & nxt["agents", "truncated"]).any()
    assert (nxt["agents", "truncated"][..., 0] <= nxt["truncated"]).all()
    assert agents.any() and not agents.all() and nxt["done"].any()  # some finished alone, some worlds ended
    assert (nxt["agents", "reward"][td["agents", "done"]] == 0).all()  # finished on the step before: nothing
    # a world restarted by torchrl starts with no agent done
    ended = nxt["done"][:, :-1, 0]
    assert not td["agents", "done"][:, 1:][ended].any()


def test_per_agent_done_in_pettingzoo_drops_finished_agents():
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test
    from rdpe_envs.pettingzoo_env import ParticleParallelEnv

    torch.set_num_threads(1)
    parallel_api_test(ParticleParallelEnv("VmasNavigation", seed=0, n_agents=3, per_agent_done=True), num_cycles=50)
    env = ParticleParallelEnv("VmasNavigation", seed=0, n_agents=3, per_agent_done=True)
    obs, _ = env.reset(seed=3)
    left = []
    while env.agents:
        acting = list(env.agents)
        obs, rewards, terms, truncs, _ = env.step({a: _to_goal(torch.as_tensor(obs[a])).numpy() for a in acting})
        assert set(rewards) == set(terms) == set(acting)
        assert env.agents == [a for a in acting if not (terms[a] or truncs[a])]
        left += [a for a in acting if terms[a]]
    assert len(left) == 3 and len(set(left)) == 3


def test_a_reset_of_groups_alone_restarts_only_worlds_whose_agents_all_ask():
    """Without a root ``_reset``, the groups' ``_reset`` entries decide: a world restarts only where
    every agent asks (one finished agent does not end its team's episode)."""
    from tensordict import TensorDict

    torch.set_num_threads(1)
    env = AgentTorchRLEnv("VmasNavigation", 2, seed=1, n_agents=3, per_agent_done=True)
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set(("agents", "action"), torch.zeros(2, 3, 2)))["next"]
    before = env.core.obs.clone()
    asked = torch.tensor([[True, False, False], [True, True, True]])[..., None]
    env.reset(TensorDict({("agents", "_reset"): asked}, batch_size=[2]))
    assert torch.equal(env.core.obs[0], before[0])
    assert not torch.equal(env.core.obs[1], before[1])
