"""NEXT_STEP autoreset against a manual reset, bitwise, for every task, through truncation and
termination; exact episode lengths; SAME_STEP and DISABLED."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

pytest.importorskip("gymnasium")
import rdpe_envs  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402
from rdpe_envs.core import EnvCore  # noqa: E402

SMALL = {"FlockSteer": dict(num_particles=12), "Herding": dict(num_particles=12),
         "EpidemicContainment": dict(num_particles=20), "Navigation": dict(num_particles=8),
         "TemperatureControl": dict(num_particles=12), "Evasion": dict(num_particles=4),
         "Flocking": dict(num_particles=5), "MultiNavigation": dict(num_particles=3), "Dispersion": dict(num_particles=3)}
ALL = [*rdpe_envs.TASKS, *rdpe_envs.AGENT_TASKS]


def _make(name, **kw):
    cls = {**rdpe_envs.TASKS, **rdpe_envs.AGENT_TASKS}[name]
    return cls(**{**SMALL[name], **kw})


def with_termination(task):
    """The same task, but terminating (not truncating) on the (2 + seed % 3)-th evaluation of an
    episode: a termination at different steps in different worlds, a function of the world only."""
    base = type(task)

    class Terminating(base):
        def initial(self, sim):
            ts, state = base.initial(self, sim)
            return {**ts, "_count": torch.zeros(sim.num_worlds, dtype=torch.int64, device=sim.device)}, state

        def evaluate(self, sim, ts, params):
            count = ts["_count"] + 1
            ev = base.evaluate(self, sim, {k: v for k, v in ts.items() if k != "_count"}, params)
            ends = count == 3 + (sim.state.seed % 3)
            return ev._replace(terminated=ev.terminated | ends, state={**ev.state, "_count": count})

    fields = {f.name: getattr(task, f.name) for f in dataclasses.fields(task) if f.init}
    return Terminating(**fields)


def _reference(task, seed, world, actions):
    """World ``world`` alone (world_offset), reset by hand after each done: what NEXT_STEP must give."""
    core = EnvCore(task, 1, seed=seed, world_offset=world)
    out, done = [], False
    for a in actions:
        if done:
            obs = core.reset()
            reward = torch.zeros(1) if obs.dim() == 2 else torch.zeros(1, obs.shape[1])
            out.append((obs[0], reward[0], False, False))
            done = False
        else:
            obs, reward, term, trunc = core.step(a[world:world + 1])
            out.append((obs[0], reward[0], bool(term[0]), bool(trunc[0])))
            done = bool(term[0] | trunc[0])
    return out


@pytest.mark.parametrize("ending", ["truncation", "termination"])
@pytest.mark.parametrize("name", ALL)
def test_next_step_autoreset_equals_a_manual_reset_bitwise(name, ending):
    task = _make(name, max_episode_steps=4 if ending == "truncation" else 50)
    if ending == "termination":
        task = with_termination(task)
    b, seed, steps = 3, 11, 13
    gen = torch.Generator().manual_seed(0)
    actions = [torch.rand(b, *task.action_shape, generator=gen) * 2 - 1 for _ in range(steps)]
    core = EnvCore(task, b, seed=seed)
    done = torch.zeros(b, dtype=torch.bool)
    got = []
    for a in actions:
        obs, reward, term, trunc = core.step(a, restart=done)
        done = term | trunc
        got.append((obs, reward, term, trunc))
    flags = 0
    for w in range(b):
        for t, (obs, reward, term, trunc) in enumerate(_reference(task, seed, w, actions)):
            g = got[t]
            assert torch.equal(g[0][w], obs), (name, ending, w, t)
            assert torch.equal(g[1][w], reward), (name, ending, w, t)
            assert bool(g[2][w]) == term and bool(g[3][w]) == trunc, (name, ending, w, t)
            flags += term if ending == "termination" else trunc
    assert flags >= 3  # every world ended at least one episode


def test_vector_env_next_step_ignores_the_action_and_episodes_last_exactly_max_episode_steps():
    env = rdpe_envs.ParticleVectorEnv("FlockSteer", 2, seed=3, num_particles=12, max_episode_steps=5)
    env.reset(seed=3)
    lengths, length = [], 0
    for t in range(17):
        obs, reward, term, trunc, _ = env.step(np.zeros((2, 5), np.float32))
        length += 1
        if trunc[0]:
            lengths.append(length)
            length = -1  # the next step is the reset step: not part of an episode
    assert lengths == [5, 5, 5]  # 17 steps: 5, the reset step, 5, the reset step, 5
    # the action on the autoreset step is ignored: -1 and +1 give the same next observation
    outs = []
    for value in (-1.0, 1.0):
        env = rdpe_envs.ParticleVectorEnv("FlockSteer", 2, seed=3, num_particles=12, max_episode_steps=2)
        env.reset(seed=3)
        for _ in range(2):
            env.step(np.zeros((2, 5), np.float32))
        obs, reward, term, trunc, _ = env.step(np.full((2, 5), value, np.float32))
        assert (reward == 0).all() and not term.any() and not trunc.any()
        outs.append(env.step(np.zeros((2, 5), np.float32))[0])
    assert np.array_equal(outs[0], outs[1])


@pytest.mark.parametrize("backend", ["numpy", "torch"])
def test_same_step_reports_final_observations(backend):
    env = rdpe_envs.ParticleVectorEnv("Herding", 3, seed=2, num_particles=12, max_episode_steps=3,
                                      autoreset_mode=AutoresetMode.SAME_STEP, array_backend=backend)
    env.reset(seed=2)
    zero = np.zeros((3, 2), np.float32) if backend == "numpy" else torch.zeros(3, 2)
    for _ in range(2):
        env.step(zero)
    obs, reward, term, trunc, info = env.step(zero)
    assert trunc.all() and info["_final_obs"].all() and "final_info" in info
    if backend == "torch":
        assert isinstance(info["final_obs"], torch.Tensor) and info["final_obs"].shape == obs.shape
        assert not torch.equal(info["final_obs"][0], obs[0])
    else:
        assert all(f.shape == obs[0].shape for f in info["final_obs"])
        assert not np.allclose(info["final_obs"][0], obs[0])  # obs is already the new episode's
    assert env.core.episode_step.tolist() == [0, 0, 0]


def test_disabled_autoreset_and_reset_mask_touch_only_masked_worlds():
    env = rdpe_envs.ParticleVectorEnv("FlockSteer", 3, seed=3, num_particles=12, max_episode_steps=3,
                                      autoreset_mode="disabled")
    env.reset(seed=3)
    for _ in range(3):
        env.step(np.zeros((3, 5), np.float32))
    before = env.core.sim.state.clone()
    obs, info = env.reset(options={"reset_mask": np.array([False, True, False])})
    after = env.core.sim.state
    assert torch.equal(after.pos[0], before.pos[0]) and torch.equal(after.pos[2], before.pos[2])
    assert not torch.equal(after.pos[1], before.pos[1])
    assert env.core.episode_step.tolist() == [3, 0, 3]
    with pytest.raises(ValueError, match="reset_mask"):
        env.reset(options={"reset_mask": np.array([1, 0, 1])})
    with pytest.raises(ValueError, match="autoreset_mode"):
        rdpe_envs.ParticleVectorEnv("FlockSteer", 1, autoreset_mode="sometimes")


@pytest.mark.parametrize("name", ALL)
def test_graphed_step_passes_equal_the_plain_step_bitwise(name):
    """The passes a CUDA graph replays (static buffers, copy-back, flags accumulated), run eagerly
    on the CPU, against the plain step: the same observations, rewards, flags and state; resets
    inside, steps without restarts, a manual reset and new episodes between."""
    task = with_termination(_make(name, max_episode_steps=4))
    b, steps = 3, 11
    gen = torch.Generator().manual_seed(1)
    actions = [torch.rand(b, *task.action_shape, generator=gen) * 2 - 1 for _ in range(steps)]
    plain = EnvCore(task, b, seed=5, sync_every=4, cuda_graph=False)
    graphed = EnvCore(task, b, seed=5, sync_every=4, cuda_graph=True)
    dones = [torch.zeros(b, dtype=torch.bool)] * 2
    ended = 0
    for t, a in enumerate(actions):
        if t == 6:  # a reset outside the step: the statics must take it up
            for core in (plain, graphed):
                core.reset(mask=torch.tensor([True, False, True]))
        # every fourth step without restarts (on the card: the second graph, with no reset path)
        outs = [core.step(a, restart=None if t % 4 == 3 else d) for core, d in zip((plain, graphed), dones)]
        for x, y in zip(*outs):
            assert torch.equal(x, y), (name, t)
        dones = [o[2] | o[3] for o in outs]
        ended += int(dones[0].sum())
        assert torch.equal(plain.sim.state.pos, graphed.sim.state.pos) and torch.equal(plain.sim.state.vel,
                                                                                        graphed.sim.state.vel)
        assert plain.info.keys() == graphed.info.keys()
        assert all(torch.equal(plain.info[k], graphed.info[k]) for k in plain.info)
    assert graphed.graphed is not None and graphed.graphed.graph is None  # the CPU twin ran, uncaptured
    assert ended >= 3  # episodes ended (and restarted inside the step)


def test_graphed_step_drops_non_finite_actions_as_the_plain_deferred_step():
    """The graph checks finiteness on the device: a NaN or inf entry is replaced by 0 as in the plain
    deferred step (the same outputs, bitwise) and reported at the same synchronization; the step's
    outputs are its own (the next step does not overwrite them) and do not share the observation's
    memory."""
    task = _make("Herding")
    cores = [EnvCore(task, 2, seed=0, sync_every=3, cuda_graph=g) for g in (False, True)]
    bad = torch.zeros(2, 2)
    bad[1, 0], bad[0, 1] = float("nan"), float("inf")
    first = [core.step(bad) for core in cores]
    for x, y in zip(*first):
        assert torch.equal(x, y)
    kept = [t.clone() for t in first[1]]
    second = [core.step(torch.full((2, 2), 0.5)) for core in cores]
    assert all(torch.equal(x, y) for x, y in zip(first[1], kept))  # not overwritten by the next step
    obs, reward = second[1][0], second[1][1]
    assert reward.untyped_storage().data_ptr() != obs.untyped_storage().data_ptr()
    for core in cores:
        with pytest.raises(ValueError, match="action: expected finite values.*within the last 3"):
            core.step(torch.zeros(2, 2))
    for _ in range(3):  # reported once: the flag was cleared
        outs = [core.step(torch.zeros(2, 2)) for core in cores]
        assert all(torch.equal(x, y) for x, y in zip(*outs))
    assert cores[1].graphed is not None


def test_the_captured_env_step_is_the_default_on_cuda_only():
    import rdpe_envs
    from rdpe_envs.core import EnvCore

    task = rdpe_envs.TASKS["FlockSteer"]()
    assert EnvCore(task, 2, device="cpu").cuda_graph is False  # no graphs on the CPU
    assert EnvCore(task, 2, device="cpu", sync_every=4, cuda_graph=True).cuda_graph is True  # the eager twin
    with pytest.raises(ValueError, match="sync_every > 1"):
        EnvCore(task, 2, device="cpu", sync_every=1, cuda_graph=True)
