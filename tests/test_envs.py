"""Gymnasium and TorchRL environments: checkers, autoreset modes, masks, seeding, validation."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")
import rdpe_envs  # noqa: E402  (registers the ids)
from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402

TASKS = list(rdpe_envs.TASKS)


@pytest.mark.parametrize("name", TASKS)
def test_check_env_passes_without_warnings(name):
    env = gym.make(f"rdpe/{name}-v0", render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    frame = env.unwrapped.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("name", TASKS)
def test_check_env_specs_passes(name):
    from torchrl.envs.utils import check_env_specs

    env = rdpe_envs.ParticleTorchRLEnv(name, 3)
    check_env_specs(env)
    td = env.rollout(4)
    assert td.batch_size == (3, 4)


def test_make_vec_uses_the_native_vector_env_and_spaces_are_batched():
    venv = gym.make_vec("rdpe/FlockSteer-v0", num_envs=5, vectorization_mode="vector_entry_point", num_particles=32)
    assert isinstance(venv.unwrapped, rdpe_envs.ParticleVectorEnv) and venv.num_envs == 5
    assert venv.observation_space.shape == (5, venv.single_observation_space.shape[0])
    obs, _ = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    obs, reward, term, trunc, _ = venv.step(venv.action_space.sample())
    assert reward.shape == (5,) and term.dtype == np.bool_ and venv.observation_space.contains(obs)


def _force_done(mode, steps=3):
    return rdpe_envs.ParticleVectorEnv("FlockSteer", 3, num_particles=16, max_episode_steps=steps, autoreset_mode=mode)


def test_next_step_autoreset():
    env = _force_done(AutoresetMode.NEXT_STEP)
    env.reset(seed=1)
    zero = np.zeros((3, 3), np.float32)
    for _ in range(2):
        env.step(zero)
    obs, reward, term, trunc, _ = env.step(zero)
    assert trunc.all()
    obs2, reward2, term2, trunc2, _ = env.step(zero)
    assert (reward2 == 0).all() and not trunc2.any() and not term2.any()
    fresh = _force_done(AutoresetMode.NEXT_STEP)
    fresh.reset(seed=1)
    fresh.core.reset()  # the same worlds' next episode, seeded by their own chains
    assert np.allclose(obs2, fresh.core.observe().numpy())


def test_same_step_autoreset_reports_final_observations():
    env = _force_done(AutoresetMode.SAME_STEP)
    env.reset(seed=2)
    zero = np.zeros((3, 3), np.float32)
    for _ in range(2):
        env.step(zero)
    obs, reward, term, trunc, info = env.step(zero)
    assert trunc.all() and info["_final_obs"].all()
    assert all(f.shape == obs[0].shape for f in info["final_obs"])
    assert not np.allclose(info["final_obs"][0], obs[0])  # obs is already the new episode's
    assert env.core.episode_step.tolist() == [0, 0, 0]


def test_disabled_autoreset_and_reset_mask_touch_only_masked_worlds():
    env = _force_done(AutoresetMode.DISABLED)
    env.reset(seed=3)
    zero = np.zeros((3, 3), np.float32)
    for _ in range(3):
        env.step(zero)
    before = env.core.sim.state.clone()
    obs, _ = env.reset(options={"reset_mask": np.array([False, True, False])})
    after = env.core.sim.state
    assert torch.equal(after.pos[0], before.pos[0]) and torch.equal(after.pos[2], before.pos[2])
    assert not torch.equal(after.pos[1], before.pos[1])
    assert env.core.episode_step.tolist() == [3, 0, 3]
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.array([1, 0, 1])})


def test_same_seed_same_episode_and_a_world_resets_reproducibly():
    def rollout(seed):
        env = rdpe_envs.ParticleVectorEnv("Herding", 2, num_particles=24)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(0)
        for _ in range(5):
            out.append(env.step(rng.uniform(-1, 1, (2, 2)).astype(np.float32))[0])
        return np.stack(out)

    assert np.array_equal(rollout(4), rollout(4))
    assert not np.array_equal(rollout(4), rollout(5))


def test_action_validation_errors():
    env = rdpe_envs.ParticleVectorEnv("EpidemicContainment", 2, num_particles=20)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action: expected shape \(2, 2\)"):
        env.step(np.zeros((2, 3), np.float32))
    with pytest.raises(TypeError, match="action: expected a float"):
        env.step(np.zeros((2, 2), np.int64))
    with pytest.raises(TypeError, match="action: expected a numpy array or torch tensor"):
        env.step([[0.0, 0.0], [0.0, 0.0]])
    single = rdpe_envs.ParticleEnv("FlockSteer", num_particles=10)
    single.reset(seed=0)
    with pytest.raises(ValueError, match="action: expected shape"):
        single.step(np.zeros(2, np.float32))


def test_torch_backend_keeps_tensors_and_actions_map_onto_rule_parameters():
    env = rdpe_envs.ParticleVectorEnv("FlockSteer", 2, num_particles=16, array_backend="torch")
    obs, _ = env.reset(seed=0)
    assert isinstance(obs, torch.Tensor) and obs.dtype == torch.float32
    action = torch.tensor([[-1.0, 0.0, 1.0], [1.0, 1.0, -1.0]])
    obs, reward, term, trunc, _ = env.step(action)
    assert isinstance(reward, torch.Tensor) and isinstance(term, torch.Tensor)
    rules = {r.name: r for r in env.core.sim.rules if r.name}
    assert rules["separate"].strength.tolist() == [0.0, 3.0]
    assert rules["cohere"].strength.tolist() == [1.5, 3.0]
    assert rules["align"].strength.tolist() == [3.0, 0.0]


def test_vector_render_returns_one_frame_per_world():
    env = rdpe_envs.ParticleVectorEnv("Herding", 3, num_particles=16, render_mode="rgb_array")
    env.reset(seed=0)
    frames = env.render()
    assert isinstance(frames, tuple) and len(frames) == 3 and frames[0].shape == (256, 256, 3)


def test_torchrl_partial_reset_honors_the_mask():
    from tensordict import TensorDict

    env = rdpe_envs.ParticleTorchRLEnv("FlockSteer", 3, num_particles=16)
    td = env.reset()
    for _ in range(3):
        td = env.step(td.set("action", torch.zeros(3, 3)))["next"]
    before = env.core.sim.state.clone()
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False], [False]])}, batch_size=[3]))
    after = env.core.sim.state
    assert not torch.equal(after.pos[0], before.pos[0])
    assert torch.equal(after.pos[1:], before.pos[1:])


def test_collector_batch_and_one_ppo_loss_step():
    import examples_path  # noqa: F401  (puts examples/ on sys.path)
    from torchrl_ppo import Collector, ClipPPOLoss, GAE, make_agent, make_env

    env = make_env(4, 0, 20)
    actor, value = make_agent(env)
    collector = Collector(env, actor, frames_per_batch=64, total_frames=64, auto_register_policy_transforms=False)
    data = next(iter(collector))
    assert data.batch_size == (4, 16)
    GAE(gamma=0.99, lmbda=0.95, value_network=value)(data)
    loss = ClipPPOLoss(actor_network=actor, critic_network=value)(data.reshape(-1))
    total = loss["loss_objective"] + loss["loss_critic"] + loss["loss_entropy"]
    total.backward()
    assert torch.isfinite(total)
    collector.shutdown()


@pytest.mark.slow
def test_ppo_learns_to_beat_a_random_policy():
    import examples_path  # noqa: F401
    from torchrl_ppo import train

    learned, random = train(20, num_envs=16, horizon=100, seed=0)
    assert learned > random + 5.0, (learned, random)


def test_deferred_checks_report_an_overflow_instead_of_hiding_it():
    from rdpe_envs.core import EnvCore
    from rdpe_torch.spatial import NeighborCapacity

    core = EnvCore(rdpe_envs.FlockSteer(num_particles=64, neighbor_method="padded"), 2, sync_every=4)
    core.reset(seed=0)
    core.sim.search.capacity = NeighborCapacity(1, 1)  # far too small: the next steps overflow
    with pytest.warns(RuntimeWarning, match="neighbor lists overflowed within the last 4 environment steps"):
        for _ in range(4):
            core.step(torch.zeros(2, 3))
    assert core.overflowed_steps == 4 and core.sim.search.capacity.neighbors > 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(4):
            core.step(torch.zeros(2, 3))  # grown: no more overflow
