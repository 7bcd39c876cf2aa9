"""Gymnasium / SB3 contracts the environments keep (issue 28, defects 1, 2 and 5): horizons set by
``gym.make`` and ``TimeLimit``, a world's episode a function of its seed alone, SAME_STEP's info
as Gymnasium's ``SyncVectorEnv`` gives it, and the vector env's input and lifecycle checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")
rdpe_envs = pytest.importorskip("rdpe_envs")

from gymnasium.error import ClosedEnvironmentError  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402

from rdpe_envs import EnvCore, Herding  # noqa: E402
from rdpe_envs.evaluation import run_episodes, zero_policy  # noqa: E402


def _episode_length(env, action, limit=1000):
    env.reset(seed=0)
    for n in range(1, limit + 1):
        *_, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return n, bool(truncated)
    return limit, False


# ---------------------------------------------------------------- defect 1: horizons
def test_gym_make_max_episode_steps_and_time_limit_set_the_horizon():
    """Longer and shorter than the task's 150 steps (the zero action never arrives, so only time
    ends these episodes); the spec says what the episode does."""
    zero = np.zeros(2, np.float32)
    longer = gym.make("rdpe/Navigation-v0", max_episode_steps=156, num_particles=2)
    assert longer.spec.max_episode_steps == 156 and longer.unwrapped.task.max_episode_steps == 150
    assert _episode_length(longer, zero) == (156, True)
    shorter = gym.make("rdpe/Navigation-v0", max_episode_steps=7, num_particles=2)
    assert _episode_length(shorter, zero) == (7, True)
    wrapped = gym.wrappers.TimeLimit(shorter.unwrapped, 153)
    assert _episode_length(wrapped, zero) == (153, True)
    own = rdpe_envs.ParticleEnv("Navigation", num_particles=2, max_episode_steps=9)  # an explicit horizon
    assert _episode_length(own, zero) == (9, True)


# ---------------------------------------------------------------- defect 2: seeds
def _trajectory(env, steps=12):
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, *env.single_action_space.shape)).astype(np.float32)
    out = [env.reset(seed=[7, 7, 7])[0]] if env.num_envs == 3 else []
    for a in actions:
        out.append(env.step(np.broadcast_to(a, env.action_space.shape).copy())[0])
    return np.stack(out)


def test_a_list_of_equal_seeds_gives_identical_worlds_equal_to_gym_make():
    env = rdpe_envs.ParticleVectorEnv("Herding", 3, seed=0, num_particles=12)
    traj = _trajectory(env)  # [T, 3, O]
    assert np.array_equal(traj[:, 0], traj[:, 1]) and np.array_equal(traj[:, 0], traj[:, 2])
    single = gym.make("rdpe/Herding-v1", num_particles=12)
    first, _ = single.reset(seed=7)
    assert np.array_equal(first, traj[0, 0])
    actions = np.random.default_rng(0).uniform(-1, 1, (12, 2)).astype(np.float32)
    alone = np.stack([single.step(a)[0] for a in actions])
    assert np.array_equal(alone, traj[1:, 0])
    # a seed's episode does not depend on its slot or on its neighbours
    a = EnvCore(Herding(num_particles=12), 2, seed=0).reset(seed=[1000, 1001])
    b = EnvCore(Herding(num_particles=12), 1, seed=0).reset(seed=[1001])
    assert torch.equal(a[1], b[0])


def test_evaluation_scores_do_not_depend_on_the_order_of_the_seeds():
    task = Herding(num_particles=12, max_episode_steps=25)
    seeds = list(range(1000, 1006))
    forward = run_episodes(task, zero_policy, seeds)
    backward = run_episodes(task, zero_policy, seeds[::-1])
    assert np.array_equal(forward.returns, backward.returns[::-1])
    assert len(set(forward.returns.tolist())) > 1  # the seeds differ (the test is not vacuous)


def test_sb3_vec_env_world_w_plays_the_episode_of_seed_s_plus_w():
    pytest.importorskip("stable_baselines3")
    venv = rdpe_envs.ParticleVecEnv("Navigation", 3, num_particles=6)
    venv.seed(40)
    obs = venv.reset()
    for w in range(3):
        alone, _ = gym.make("rdpe/Navigation-v0", num_particles=6).reset(seed=40 + w)
        assert np.array_equal(obs[w], alone)
    venv.close()
    with pytest.raises(RuntimeError, match="step: the environment was closed"):
        venv.step(np.zeros((3, 2), np.float32))


# ---------------------------------------------------------------- defect 5: SAME_STEP info, lists, close, DISABLED
def _assert_same(ours, theirs, where):
    assert sorted(ours) == sorted(theirs), where
    for key, value in theirs.items():
        if isinstance(value, dict):
            _assert_same(ours[key], value, f"{where}/{key}")
        elif value.dtype == object:
            assert all((x is None) == (y is None) and (x is None or np.array_equal(x, y))
                       for x, y in zip(ours[key], value)), f"{where}/{key}"
        else:
            assert np.array_equal(ours[key], value), f"{where}/{key}: {ours[key]} vs {value}"


@pytest.mark.parametrize("env_id, kwargs, steps", [("rdpe/Evasion-v0", {}, 20),  # terminations (a catch)
                                                   ("rdpe/Herding-v1", {"num_particles": 12}, 8)])  # truncations
def test_same_step_info_matches_gymnasiums_sync_vector_env(env_id, kwargs, steps):
    """Top-level info of a reset world: its reset info; final_info: the last step's, masked."""
    horizon = {"max_episode_steps": 3} if "Herding" in env_id else {}
    ours = gym.make_vec(env_id, 2, vectorization_mode="vector_entry_point", autoreset_mode="SameStep",
                        **kwargs, **horizon)
    sync = gym.make_vec(env_id, 2, vectorization_mode="sync", vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
                        **kwargs, **horizon)
    o1, i1 = ours.reset(seed=[3, 4])
    o2, i2 = sync.reset(seed=[3, 4])
    assert np.array_equal(o1, o2)
    _assert_same(i1, i2, "reset")
    ends = 0
    for k in range(steps):
        a = np.zeros((2, 2), np.float32)
        r1, r2 = ours.step(a), sync.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            assert np.array_equal(x, y), k
        _assert_same(r1[4], r2[4], f"step {k}")
        ends += int((r1[2] | r1[3]).sum())
    assert ends >= 1


def test_vector_env_accepts_python_lists_refuses_steps_after_close_and_finished_worlds_when_disabled():
    env = rdpe_envs.ParticleVectorEnv("Herding", 2, seed=0, num_particles=12, max_episode_steps=2,
                                      autoreset_mode="Disabled")
    env.reset(seed=1)
    by_list = env.step([[0.5, -0.5], [0, 1]])[0]
    env.reset(seed=1)
    by_array = env.step(np.array([[0.5, -0.5], [0, 1]], np.float32))[0]
    assert np.array_equal(by_list, by_array)
    with pytest.raises(ValueError, match="action: expected shape"):
        env.step([[0.0, 0.0]])
    *_, truncated, _ = env.step(np.zeros((2, 2), np.float32))
    assert truncated.all()
    with pytest.raises(RuntimeError, match=r"worlds \[0, 1\] ended"):
        env.step(np.zeros((2, 2), np.float32))
    env.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(RuntimeError, match=r"worlds \[1\] ended"):
        env.step(np.zeros((2, 2), np.float32))
    env.reset(options={"reset_mask": np.array([False, True])})
    env.step(np.zeros((2, 2), np.float32))  # both reset: steps again
    env.close()
    with pytest.raises(ClosedEnvironmentError, match="step"):
        env.step(np.zeros((2, 2), np.float32))
    with pytest.raises(ClosedEnvironmentError, match="reset"):
        env.reset()


def test_wrappers_submodule_is_reachable_after_importing_the_package(monkeypatch):
    monkeypatch.delattr(rdpe_envs, "wrappers", raising=False)  # as in a fresh interpreter
    assert rdpe_envs.wrappers.RecordEpisodeStatistics.__name__ == "RecordEpisodeStatistics"
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        rdpe_envs.nonexistent  # noqa: B018


# ---------------------------------------------------------------- defect 4: baselines that mean something
def test_best_constant_compares_points_on_common_worlds_and_never_loses_to_zero():
    from rdpe_envs import TemperatureControl
    from rdpe_envs.evaluation import best_constant, constant_policy

    task = TemperatureControl(num_particles=8, max_episode_steps=6)
    seeds = [1000, 1001, 1002]
    found = best_constant(task, levels=(-1.0, 0.0, 1.0), worlds_per_point=2, seeds=seeds, finalists=2)
    assert found.points == 9 and len(found.finalists) in (2, 3)
    assert (0.0, 0.0) in [c for c, _ in found.finalists]  # zero is always a finalist
    zero = run_episodes(task, zero_policy, seeds).mean
    assert found.result.mean >= zero and found.result.mean == max(m for _, m in found.finalists)
    # the grid's worlds are common: a point's grid return is its return on the grid seeds 700000, 700001
    again = run_episodes(task, constant_policy(found.action), [700_000, 700_001]).mean
    assert found.grid_return == pytest.approx(again, abs=1e-9)


def test_epidemic_success_is_the_mean_cost_of_the_steps_taken():
    """``info["mean_cost"]`` is minus the mean reward of the episode's steps (the evaluation after a
    reset is not a step), and ``is_success`` is ``mean_cost <= success_cost``."""
    from rdpe_envs import EpidemicContainment

    task = EpidemicContainment(num_particles=30, success_cost=0.6)
    core = EnvCore(task, 2, seed=0)
    core.reset(seed=[3, 4])
    total = torch.zeros(2, dtype=torch.float64)
    action = torch.tensor([[-1.0, 1.0], [0.0, 0.0]])  # no restriction (cost: infections only), and cost >= 0.5
    for t in range(1, 5):
        _, reward, _, _ = core.step(action)
        total += reward.double()
        torch.testing.assert_close(core.info["mean_cost"].double(), -total / t, rtol=0, atol=1e-5)
        assert torch.equal(core.info["is_success"], core.info["mean_cost"] <= 0.6)
    core.step(action, restart=torch.tensor([True, False]))  # a restarted world starts counting afresh
    assert core.info["mean_cost"][0] == 0 and core.info["is_success"][0]


@pytest.mark.slow
def test_epidemic_success_separates_the_scripted_policy_from_zero():
    from rdpe_envs import EpidemicContainment
    from rdpe_envs.evaluation import scripted_policy

    def mixed(core, obs):  # worlds 0-5: zero; 6-11: scripted
        action = scripted_policy(core, obs)
        action[:6] = 0
        return action

    result = run_episodes(EpidemicContainment(), mixed, list(range(1000, 1006)) * 2)
    assert result.success[:6].mean() == 0.0 and result.success[6:].mean() >= 0.5


def test_simulation_reset_world_seeds_gives_each_world_its_seed_and_checks_the_argument():
    from rdpe_torch import random as rnd

    core = EnvCore(Herding(num_particles=6), 3, seed=0)
    sim = core.sim
    seeds = torch.cat([rnd.derive_seeds(9, 1), rnd.derive_seeds(9, 1), rnd.derive_seeds(4, 1)])
    sim.reset(torch.tensor([True, True, False]), world_seeds=seeds)
    assert torch.equal(sim.state.seed[:2], seeds[:2]) and not torch.equal(sim.state.seed[2], seeds[2])
    assert torch.equal(sim.state.pos[0], sim.state.pos[1])
    with pytest.raises(ValueError, match="world_seeds: expected an int64 tensor of shape"):
        sim.reset(world_seeds=seeds[:2])
    with pytest.raises(ValueError, match="world_seeds: pass either seed or world_seeds"):
        sim.reset(seed=1, world_seeds=seeds)


def test_disabled_mode_check_is_deferred_to_the_next_synchronization_on_accelerators():
    """Sync-free (as on a GPU; forced here on the CPU): no host read per step, the error comes
    at the step that synchronizes."""
    env = rdpe_envs.ParticleVectorEnv("Herding", 2, seed=0, num_particles=12, max_episode_steps=2,
                                      autoreset_mode="Disabled", sync_every=4)
    env.core.sync_free = True
    env.reset(seed=1)
    zero = np.zeros((2, 2), np.float32)
    env.step(zero)
    assert env.step(zero)[3].all()  # truncated: both worlds ended
    env.step(zero)  # a finished world stepped: noted, not yet raised (no host read)
    with pytest.raises(RuntimeError, match="stepped again without a reset"):
        env.step(zero)  # the 4th step synchronizes
