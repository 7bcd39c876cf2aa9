"""The ecosystem's wrappers and clients: Gymnasium's vector wrappers (numpy), the torch-native
ones (same names and semantics), SB3's VecEnv with PPO, TorchRL collectors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

gym = pytest.importorskip("gymnasium")
import rdpe_envs  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402
from rdpe_envs import wrappers as W  # noqa: E402


def _env(backend, mode=AutoresetMode.NEXT_STEP, steps=4):
    return rdpe_envs.ParticleVectorEnv("Herding", 3, seed=0, num_particles=12, max_episode_steps=steps,
                                       array_backend=backend, autoreset_mode=mode)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_torch_wrappers_match_gymnasiums_on_the_same_rollout(mode):
    from gymnasium.wrappers import vector as GV

    ours = W.RecordEpisodeStatistics(W.NormalizeReward(W.ClipAction(_env("torch", mode))))
    theirs = GV.RecordEpisodeStatistics(GV.NormalizeReward(GV.ClipAction(_env("numpy", mode))))
    ours.reset(seed=0)
    theirs.reset(seed=0)
    gen = np.random.default_rng(0)
    episodes = 0
    for _ in range(11):
        a = gen.uniform(-2, 2, (3, 2)).astype(np.float32)
        o1, r1, t1, u1, i1 = ours.step(torch.as_tensor(a))
        o2, r2, t2, u2, i2 = theirs.step(a)
        assert np.array_equal(o1.numpy(), o2)
        assert np.allclose(r1.numpy(), r2, rtol=1e-5, atol=1e-6)
        assert ("episode" in i1) == ("episode" in i2)
        if "episode" in i2:
            episodes += int(i2["_episode"].sum())
            assert np.array_equal(i1["_episode"].numpy(), i2["_episode"])
            assert np.allclose(i1["episode"]["r"].numpy(), i2["episode"]["r"]) and np.array_equal(
                i1["episode"]["l"].numpy(), i2["episode"]["l"])
    assert episodes >= 6 and list(ours.return_queue) == pytest.approx(list(theirs.return_queue))


def test_torch_normalize_observation_matches_gymnasiums():
    from gymnasium.wrappers import vector as GV

    ours, theirs = W.NormalizeObservation(_env("torch")), GV.NormalizeObservation(_env("numpy"))
    o1, _ = ours.reset(seed=0)
    o2, _ = theirs.reset(seed=0)
    assert np.allclose(o1.numpy(), o2, atol=1e-5)
    for _ in range(6):
        o1 = ours.step(torch.zeros(3, 2))[0]
        o2 = theirs.step(np.zeros((3, 2), np.float32))[0]
        assert isinstance(o1, torch.Tensor) and np.allclose(o1.numpy(), o2, atol=1e-4)
    with pytest.raises(ValueError, match="NEXT_STEP"):
        W.NormalizeObservation(_env("torch", AutoresetMode.SAME_STEP))


def test_gymnasium_wrappers_work_on_the_numpy_backend():
    from gymnasium.wrappers import vector as GV

    env = GV.RecordEpisodeStatistics(GV.NormalizeObservation(GV.ClipAction(_env("numpy"))))
    env.reset(seed=0)
    for _ in range(9):
        env.step(np.full((3, 2), 5.0, np.float32))
    assert len(env.return_queue) == 6


def test_sb3_ppo_trains_on_the_vec_env_with_no_glue():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecEnv

    venv = rdpe_envs.ParticleVecEnv("Navigation", 4, seed=0, max_episode_steps=10)
    assert isinstance(venv, VecEnv)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, verbose=0, device="cpu")
    model.learn(128)
    obs = venv.reset()
    venv.step_async(np.zeros((4, 2), np.float32))
    for _ in range(10):
        obs, reward, done, infos = venv.step(np.zeros((4, 2), np.float32))
    assert done.all() and all("terminal_observation" in i and i["TimeLimit.truncated"] for i in infos)
    assert all("is_success" in i and "distance" in i for i in infos)
    assert not np.array_equal(obs, np.stack([i["terminal_observation"] for i in infos]))  # already reset
    venv.seed(7)
    a = venv.reset()
    venv.seed(7)
    assert np.array_equal(a, venv.reset())
    assert venv.get_images()[0].shape == (256, 256, 3)


def test_torchrl_collector_runs_a_multi_agent_env():
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        from torchrl.collectors import Collector

    env = rdpe_envs.AgentTorchRLEnv("Dispersion", 4, seed=0, max_episode_steps=8)
    collector = Collector(env, None, frames_per_batch=64, total_frames=64)
    data = next(iter(collector))
    assert data.batch_size == (4, 16) and data["next", "done"].sum() == 8  # steps 8 and 16 of each world
    collector.shutdown()
