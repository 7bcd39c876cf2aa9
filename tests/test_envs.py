"""Gymnasium, SB3 and TorchRL front ends: checkers, seeding, specs, info, rendering, pickling,
action validation, empty worlds."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")
import rdpe_envs  # noqa: E402  (registers the ids)
from gymnasium.utils.env_checker import check_env  # noqa: E402
from rdpe_envs.core import EnvCore  # noqa: E402

TASKS = list(rdpe_envs.TASKS)
AGENTS = list(rdpe_envs.AGENT_TASKS)
IDS = [rdpe_envs.gym_id(n) for n in TASKS] + [f"rdpe/{n}-v0" for n in AGENTS]


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers_pass_and_spec_has_the_horizon(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    sb3_check_env(gym.make(env_id))
    assert env.spec.max_episode_steps == env.unwrapped.task.max_episode_steps
    frame = env.unwrapped.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("name", TASKS + AGENTS)
def test_torchrl_check_env_specs_and_bounded_observation_spec(name):
    from torchrl.data import Bounded
    from torchrl.envs.utils import check_env_specs

    env = rdpe_envs.ParticleTorchRLEnv(name, 3, seed=0)
    check_env_specs(env)
    spec = env.observation_spec["observation"]
    space = gym.make(rdpe_envs.gym_id(name) if name in TASKS else f"rdpe/{name}-v0").observation_space
    assert isinstance(spec, Bounded)
    assert np.allclose(spec.space.low[0].numpy(), space.low) and np.allclose(spec.space.high[0].numpy(), space.high)
    td = env.rollout(4)
    assert td.batch_size == (3, 4) and "is_success" in td["next", "info"].keys()


def test_torchrl_env_renders_through_pixel_render_transform():
    from torchrl.envs import TransformedEnv
    from torchrl.record import PixelRenderTransform

    env = TransformedEnv(rdpe_envs.ParticleTorchRLEnv("Herding", 1, seed=0), PixelRenderTransform())
    td = env.rollout(2)
    assert td["pixels"].shape == (1, 2, 256, 256, 3) and td["pixels"].dtype == torch.uint8


def test_registered_ids_work_with_time_aware_observation_and_make_vec_kwargs():
    env = gym.wrappers.TimeAwareObservation(gym.make("rdpe/Herding-v1"))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (env.unwrapped.observation_space.shape[0] + 1,)
    venv = gym.make_vec("rdpe/FlockSteer-v1", num_envs=5, vectorization_mode="vector_entry_point", num_particles=16,
                        autoreset_mode="same_step")
    assert isinstance(venv.unwrapped, rdpe_envs.ParticleVectorEnv) and venv.num_envs == 5
    assert venv.unwrapped.autoreset_mode == gym.vector.AutoresetMode.SAME_STEP
    obs, info = venv.reset(seed=0)
    assert venv.observation_space.contains(obs) and "is_success" in info and info["_is_success"].all()
    obs, reward, term, trunc, info = venv.step(venv.action_space.sample())
    assert reward.shape == (5,) and term.dtype == np.bool_ and venv.observation_space.contains(obs)
    assert set(info) >= {"waypoints", "_waypoints", "polarization", "is_success"}


def test_unseeded_envs_draw_fresh_entropy_and_seeded_ones_repeat():
    a, b = rdpe_envs.ParticleVectorEnv("Herding", 2, num_particles=12), rdpe_envs.ParticleVectorEnv("Herding", 2, num_particles=12)
    assert not np.array_equal(a.reset()[0], b.reset()[0])
    sync = gym.make_vec("rdpe/Herding-v1", num_envs=2, vectorization_mode="sync")
    obs, _ = sync.reset()
    assert not np.array_equal(obs[0], obs[1])  # no identical copies
    assert np.array_equal(a.reset(seed=4)[0], b.reset(seed=4)[0])


def test_reset_accepts_a_list_of_seeds():
    env = rdpe_envs.ParticleVectorEnv("Navigation", 3, num_particles=6)
    by_int, _ = env.reset(seed=5)
    by_list, _ = env.reset(seed=[5, 5, 5])
    assert (by_list == by_int[0]).all()  # each listed world plays seed 5's episode alone (world 0 of seed 5)
    mixed, _ = env.reset(seed=[5, 9, None])
    assert np.array_equal(mixed[0], by_int[0]) and not np.array_equal(mixed[1], by_int[1])
    other, _ = rdpe_envs.ParticleVectorEnv("Navigation", 3, num_particles=6).reset(seed=9)
    assert np.array_equal(mixed[1], other[0])
    with pytest.raises(ValueError, match="seed: expected an int, None or 3 seeds"):
        env.reset(seed=[1, 2])


def _act(name, core, value):
    return torch.full((core.num_worlds, *core.task.action_shape), value)


@pytest.mark.parametrize("name", TASKS + AGENTS)
def test_actions_still_reach_the_simulation_after_a_pickle_round_trip(name):
    """-1 and +1 give different observations after pickling (Gymnasium and TorchRL)."""
    if name in TASKS:
        env = gym.make(rdpe_envs.gym_id(name))
    else:
        env = gym.make(f"rdpe/{name}-v0")
    env.reset(seed=0)
    a, b = pickle.loads(pickle.dumps(env)), pickle.loads(pickle.dumps(env))
    shape = env.action_space.shape
    for _ in range(6):
        oa = a.step(np.full(shape, -1, np.float32))[0]
        ob = b.step(np.full(shape, 1, np.float32))[0]
    assert not np.array_equal(oa, ob), name
    from tensordict import TensorDict

    trl = rdpe_envs.ParticleTorchRLEnv(name, 1, seed=0)
    trl.reset()
    outs = []
    for value in (-1.0, 1.0):
        env2 = pickle.loads(pickle.dumps(trl))
        for _ in range(6):
            td = env2.step(TensorDict(action=torch.full((1, env2.task.action_size), value), batch_size=[1]))
        outs.append(td["next", "observation"])
    assert not torch.equal(outs[0], outs[1]), name


def test_async_vector_env_with_spawn_passes_actions_to_envs_built_in_the_parent():
    """Two spawned workers hold copies of one env built here; -1 to one and +1 to the other must
    give different observations (before the fix both copies ignored their actions)."""
    base = gym.make("rdpe/FlockSteer-v1", num_particles=12)
    venv = gym.vector.AsyncVectorEnv([lambda: base] * 2, context="spawn")
    obs, _ = venv.reset(seed=[0, 0])
    assert np.array_equal(obs[0], obs[1])
    action = np.stack([np.full(5, -1.0, np.float32), np.full(5, 1.0, np.float32)])
    for _ in range(5):
        obs = venv.step(action)[0]
    venv.close()
    assert not np.array_equal(obs[0], obs[1])


@pytest.mark.parametrize("name", TASKS + AGENTS)
def test_non_finite_actions_raise_an_error_naming_the_action(name):
    core = EnvCore({**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS}[name](), 2, seed=0)
    for bad in (float("nan"), float("inf")):
        action = _act(name, core, 0.0)
        action.view(-1)[1] = bad
        with pytest.raises(ValueError, match=r"action: expected finite values.*worlds \[0\]"):
            core.step(action)
    obs, reward, *_ = core.step(_act(name, core, 0.0))  # the env is still usable
    assert torch.isfinite(obs).all() and torch.isfinite(reward).all()


def test_deferred_checks_report_a_non_finite_action_at_the_next_synchronization():
    core = EnvCore(rdpe_envs.Herding(num_particles=12), 2, seed=0, sync_every=3)
    action = torch.zeros(2, 2)
    action[1, 0] = float("nan")
    core.step(action)  # no host sync here: replaced by 0, remembered
    assert torch.isfinite(core.task_state["shepherd"]).all()
    core.step(torch.zeros(2, 2))
    with pytest.raises(ValueError, match="action: expected finite values.*within the last 3"):
        core.step(torch.zeros(2, 2))


@pytest.mark.parametrize("name", TASKS)
def test_empty_worlds_give_defined_observations_and_rewards(name):
    cls = rdpe_envs.TASKS[name]
    if name in ("Navigation", "Evasion"):  # the agent is a particle: it needs one
        with pytest.raises(ValueError, match="num_particles: .* needs at least 1"):
            EnvCore(cls(num_particles=0), 1)
        return
    env = rdpe_envs.ParticleVectorEnv(name, 2, seed=0, num_particles=0)
    obs, info = env.reset(seed=0)
    assert np.isfinite(obs).all() and env.single_observation_space.contains(obs[0])
    for _ in range(3):
        obs, reward, term, trunc, info = env.step(env.action_space.sample())
        assert np.isfinite(obs).all() and np.isfinite(reward).all()
        assert all(np.isfinite(np.asarray(v, dtype=float)).all() for k, v in info.items())


@pytest.mark.parametrize("name", TASKS + AGENTS)
def test_render_draws_the_task_objects(name):
    core = EnvCore({**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS}[name](), 2, seed=0)
    frames = core.render(size=128)
    assert frames.shape == (2, 128, 128, 3) and frames.dtype == torch.uint8
    shapes = core.task.shapes(core.sim, core.task_state)
    if name == "EpidemicContainment":  # nothing but people: the types' colors tell the story
        assert shapes == []
        return
    assert shapes
    colors = {s.color for s in shapes}
    for color in colors:
        assert (frames == torch.tensor(color, dtype=torch.uint8)).all(-1).any(), (name, color)
    one = core.render([1], size=128)
    assert torch.equal(one[0], frames[1])


@pytest.mark.parametrize("name", TASKS + AGENTS)
def test_info_reports_task_metrics_and_success(name):
    core = EnvCore({**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS}[name](), 2, seed=0)
    core.step(_act(name, core, 0.0))
    assert core.info["is_success"].dtype == torch.bool and len(core.info) >= 3
    assert all(v.shape == (2,) for v in core.info.values())


@pytest.mark.slow
@pytest.mark.parametrize("name", TASKS)
def test_scripted_policy_beats_the_zero_action(name):
    """The tasks need a policy: the hand-written one clearly beats doing nothing (8 seeds)."""
    from rdpe_envs import evaluation as E

    task = rdpe_envs.TASKS[name]()
    seeds = E.SEEDS[:8]
    scripted, zero = E.run_episodes(task, E.scripted_policy, seeds), E.run_episodes(task, E.zero_policy, seeds)
    assert scripted.mean > zero.mean + 0.5 * abs(zero.mean) + 5, (name, scripted, zero)


def test_observations_stay_inside_their_bounds_under_random_actions():
    for name in TASKS + AGENTS:
        task = {**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS}[name]()
        core = EnvCore(task, 2, seed=1)
        low, high = (torch.tensor(v) for v in task.observation_bounds())
        gen = torch.Generator().manual_seed(0)
        for _ in range(8):
            obs, *_ = core.step(torch.rand(2, *task.action_shape, generator=gen) * 2 - 1)
            assert ((obs >= low) & (obs <= high)).all(), name


def test_action_validation_errors():
    env = rdpe_envs.ParticleVectorEnv("EpidemicContainment", 2, num_particles=20)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action: expected shape \(2, 2\)"):
        env.step(np.zeros((2, 3), np.float32))
    with pytest.raises(TypeError, match="action: expected a float"):
        env.step(np.zeros((2, 2), np.int64))
    with pytest.raises(TypeError, match="action: expected a numpy array, torch tensor or list"):
        env.step("0 0")  # lists are accepted (tests/test_env_contracts.py)
    single = rdpe_envs.ParticleEnv("FlockSteer", num_particles=10)
    single.reset(seed=0)
    with pytest.raises(ValueError, match="action: expected shape"):
        single.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="num_particles: expected an int >= 0"):
        rdpe_envs.ParticleVectorEnv("Herding", 1, num_particles=-5)
    with pytest.raises(ValueError, match="task: unknown"):
        rdpe_envs.ParticleVectorEnv("Nope", 1)


def test_torch_backend_keeps_tensors_and_actions_map_onto_rule_inputs():
    env = rdpe_envs.ParticleVectorEnv("FlockSteer", 2, seed=0, num_particles=16, array_backend="torch")
    obs, info = env.reset(seed=0)
    assert isinstance(obs, torch.Tensor) and obs.dtype == torch.float32 and isinstance(info["is_success"], torch.Tensor)
    action = torch.tensor([[-1.0, 0.0, 1.0, 0.5, -0.5], [1.0, 1.0, -1.0, 0.0, 0.0]])
    obs, reward, term, trunc, _ = env.step(action)
    assert isinstance(reward, torch.Tensor) and isinstance(term, torch.Tensor)
    inputs = env.core.sim.inputs
    assert inputs["separate.strength"].tolist() == [0.0, 3.0]
    assert inputs["cohere.strength"].tolist() == [1.5, 3.0]
    assert inputs["align.strength"].tolist() == [3.0, 0.0]
    assert inputs["push"][0, :, 0].eq(1.0).all() and inputs["push"][0, :, 1].eq(-1.0).all()


def test_vector_render_returns_one_frame_per_world():
    env = rdpe_envs.ParticleVectorEnv("Herding", 3, num_particles=16, render_mode="rgb_array")
    env.reset(seed=0)
    frames = env.render()
    assert isinstance(frames, tuple) and len(frames) == 3 and frames[0].shape == (256, 256, 3)


def test_torchrl_partial_reset_honors_the_mask():
    from tensordict import TensorDict

    env = rdpe_envs.ParticleTorchRLEnv("FlockSteer", 3, seed=0, num_particles=16)
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set("action", torch.zeros(3, 5)))["next"]
    before = env.core.sim.state.clone()
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, batch_size=[3]))
    after = env.core.sim.state
    assert not torch.equal(after.pos[0], before.pos[0])
    assert torch.equal(after.pos[1:], before.pos[1:])


def test_deferred_checks_report_an_overflow_instead_of_hiding_it():
    from rdpe_torch.spatial import NeighborCapacity

    core = EnvCore(rdpe_envs.FlockSteer(num_particles=64, neighbor_method="padded"), 2, sync_every=4)
    core.reset(seed=0)
    core.sim.search.capacity = NeighborCapacity(1, 1)  # far too small: the next steps overflow
    with pytest.warns(RuntimeWarning, match="neighbor lists overflowed within the last 4 environment steps"):
        for _ in range(4):
            core.step(torch.zeros(2, 5))
    assert core.overflowed_steps == 4 and core.sim.search.capacity.neighbors > 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(4):
            core.step(torch.zeros(2, 5))  # grown: no more overflow


def test_a_sync_free_step_makes_no_host_synchronization(monkeypatch):
    """With deferred checks and padded lists (what accelerators run), the vector step, its
    NEXT_STEP autoreset and SAME_STEP's reset never read a tensor on the host."""
    from gymnasium.vector import AutoresetMode

    env = rdpe_envs.ParticleVectorEnv("Herding", 3, seed=0, num_particles=12, max_episode_steps=2,
                                      array_backend="torch", sync_every=1000, neighbor_method="padded")
    env.reset(seed=0)
    env.step(torch.zeros(3, 2))  # allocate the lists
    env.core.sync_free = True  # take every accelerator path on the CPU

    def refuse(*args, **kwargs):
        raise AssertionError("host synchronization in the step")

    for name in ("__bool__", "item", "tolist", "cpu", "numpy", "__int__", "__float__", "nonzero"):
        monkeypatch.setattr(torch.Tensor, name, refuse)
    for mode in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
        env.autoreset_mode = mode
        for _ in range(3):
            env.step(torch.zeros(3, 2))
