"""The VMAS scenarios (``rdpe_envs.vmas_like``) as this project's tasks, without VMAS installed:
seeds, NEXT_STEP autoreset against a manual reset, the TorchRL and PettingZoo front ends, argument
errors. (``tests/test_vmas_like.py`` compares them with VMAS itself.)"""

from __future__ import annotations

import pytest
import torch

from rdpe_envs.core import EnvCore
from rdpe_envs.vmas_like import VMAS_TASKS
from rdpe_envs.vmas_like.physics import Body, Physics, WorldConfig
from rdpe_envs.vmas_like.task import body_state

NAMES = sorted(VMAS_TASKS)


@pytest.mark.parametrize("name", NAMES)
def test_a_worlds_start_depends_on_its_seed_alone(name):
    torch.set_num_threads(1)
    core = EnvCore(VMAS_TASKS[name](), 3, seed=0)
    core.reset(seed=[5, 6, 5])
    pos, obs = core.sim.state.pos, core.obs
    assert torch.equal(pos[0], pos[2]) and torch.equal(obs[0], obs[2]), name
    assert not torch.equal(pos[0], pos[1]), name
    alone = EnvCore(VMAS_TASKS[name](), 1, seed=0)
    alone.reset(seed=[5])
    assert torch.equal(alone.obs[0], obs[0]), name


@pytest.mark.parametrize("name", NAMES)
def test_next_step_restart_equals_a_manual_reset(name):
    """A world restarted inside ``step`` (NEXT_STEP) starts the episode a manual reset gives it."""
    torch.set_num_threads(1)
    task = VMAS_TASKS[name]()
    core = EnvCore(task, 2, seed=3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        core.step(torch.rand(2, task.num_agents, 2, generator=gen) * 2 - 1)
    restart = torch.tensor([True, False])
    obs, reward, terminated, truncated = core.step(torch.zeros(2, task.num_agents, 2), restart=restart)
    assert torch.equal(reward[0], torch.zeros_like(reward[0])) and not terminated[0] and not truncated[0]
    manual = EnvCore(task, 2, seed=3)
    for _ in range(4):
        manual.step(torch.zeros(2, task.num_agents, 2))
    manual.reset(mask=torch.tensor([True, False]))
    assert torch.equal(obs[0], manual.obs[0]), name  # the world's second episode, either way
    # and the next step from there rewards as from a fresh episode (shaping terms restarted)
    a = torch.rand(2, task.num_agents, 2, generator=gen) * 2 - 1
    assert torch.equal(core.step(a)[1][0], manual.step(a)[1][0]), name


def test_torchrl_and_pettingzoo_front_ends_run_them_by_name():
    torchrl = pytest.importorskip("torchrl")
    pytest.importorskip("pettingzoo")
    import rdpe_envs
    from pettingzoo.test import parallel_api_test
    from torchrl.envs.utils import check_env_specs

    torch.set_num_threads(1)
    del torchrl
    for name in NAMES:
        env = rdpe_envs.AgentTorchRLEnv(name, num_envs=2, seed=0)
        check_env_specs(env)
        assert env.n_agents == VMAS_TASKS[name]().num_agents
    parallel_api_test(rdpe_envs.ParticleParallelEnv("VmasNavigation", seed=0), num_cycles=10)


def test_errors_name_the_argument():
    with pytest.raises(ValueError, match="n_agents"):
        VMAS_TASKS["VmasNavigation"](n_agents=0)
    with pytest.raises(ValueError, match="n_agents"):
        VMAS_TASKS["VmasPassage"](n_agents=4)
    with pytest.raises(ValueError, match="bodies"):
        Physics([Body("a"), Body("a")], WorldConfig())
    with pytest.raises(NotImplementedError, match="line-line"):
        Physics([Body("a", "line", length=1, movable=True), Body("b", "line", length=1)], WorldConfig())
    with pytest.raises(ValueError, match="j"):
        Physics([Body("a", movable=True), Body("b")], WorldConfig()).overlapping(None, [0], [1, 0])


def test_discovery_moves_covered_targets_to_free_places():
    torch.set_num_threads(1)
    task = VMAS_TASKS["VmasDiscovery"]()
    core = EnvCore(task, 4, seed=0)
    agents, targets = core.sim.state.pos[:, :5], core.task_state["targets"]
    covered = torch.zeros(4, 7, dtype=torch.bool)
    covered[:, ::2] = True
    gen = torch.Generator().manual_seed(0)
    moved = task.respawn(agents, targets, covered, lambda name, shape: torch.rand(4, *shape, generator=gen))
    assert torch.equal(moved[:, 1::2], targets[:, 1::2]) and not torch.equal(moved[:, ::2], targets[:, ::2])
    assert moved.abs().max() <= 1
    everyone = torch.cat([agents, moved], 1)
    gaps = (everyone[:, :, None] - everyone[:, None]).norm(dim=-1) + torch.eye(12) * 9
    assert (gaps[:, 5::2] >= task.min_dist_between_entities).all()  # each moved target is clear of all


@pytest.mark.parametrize("name", NAMES)
def test_functional_step_is_the_env_step_with_finite_gradients(name):
    """``EnvCore.functional()``: the same observations as the env's step, and a return
    backpropagated through 5 steps of VMAS's physics has finite gradients (no 0/0 in the unused
    branch of a clamp or a contact point)."""
    torch.set_num_threads(1)
    task = VMAS_TASKS[name]()
    fenv = EnvCore(task, 2, seed=0).functional()
    state = fenv.initial()
    actions = torch.full((5, 2, task.num_agents, 2), 0.3, requires_grad=True)
    ref = EnvCore(task, 2, seed=0)
    total = 0
    for k in range(5):
        state, obs, reward, _ = fenv.step(state, actions[k])
        assert torch.equal(obs, ref.step(actions[k].detach())[0]), name
        total = total + reward.sum() + obs.sum()
    total.backward()
    assert torch.isfinite(actions.grad).all(), name


def test_contact_sums_gathered_per_body_equal_index_add():
    """On CUDA each body's contact terms are gathered through ``slots`` and summed by one reduction
    (no atomics: CUDA's ``index_add`` made a captured VmasPassage step differ from the eager one;
    the capture audit checks that path for atomics). Integer-valued terms sum exactly in any order,
    so the gathered sums equal ``index_add``'s bitwise exactly when every term reaches its body once."""
    from rdpe_envs.vmas_like.physics import _Pairs, _slots

    gen = torch.Generator().manual_seed(0)
    for num_bodies, num_pairs in ((3, 2), (6, 14), (30, 95)):
        a = torch.randint(0, num_bodies, (num_pairs,), generator=gen)
        b = (a + torch.randint(1, num_bodies, (num_pairs,), generator=gen)) % num_bodies
        both = torch.stack([a, b], 1).flatten()
        pairs = _Pairs(a, b, torch.ones(num_pairs), both, _slots(both.tolist(), num_bodies, torch.device("cpu")))
        for trailing in ((2,), ()):
            terms = torch.randint(-1000, 1000, (4, 2 * num_pairs, *trailing), generator=gen).float()
            zero = torch.zeros(4, num_bodies, *trailing)
            assert torch.equal(pairs.gathered_sum(terms), zero.index_add(1, both, terms))
            assert torch.equal(pairs.add_in_order(zero, terms), zero.index_add(1, both, terms))  # the CPU's


def _compiled_against_eager(name: str, worlds: int = 8, steps: int = 9, twin: bool = False) -> None:
    """``twin``: also the captured step's eager twin with ``compile=True, compile_step=True`` (its
    pass compiled as one function), against the eager step."""
    torch.set_num_threads(1)
    cores = [EnvCore(VMAS_TASKS[name](max_episode_steps=4, compile=c), worlds, seed=3) for c in (False, True)]
    if twin:
        cores.append(EnvCore(VMAS_TASKS[name](max_episode_steps=4, compile=True), worlds, seed=3, sync_every=4,
                             cuda_graph=True, compile_step=True))
    physics = cores[1].task.physics(cores[1].sim)
    gen = torch.Generator().manual_seed(0)
    dones = [torch.zeros(worlds, dtype=torch.bool)] * len(cores)
    for t in range(steps):  # with restarts inside (and every third step without, for the twin's second pass)
        action = torch.rand(worlds, *cores[0].task.action_shape, generator=gen) * 2 - 1
        outs = [core.step(action, restart=None if twin and t % 3 == 2 else d) for core, d in zip(cores, dones)]
        for x, *others in zip(*outs):
            for y in others:
                torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-4, msg=lambda m: f"{name}: {m}")
        dones = [o[2] | o[3] for o in outs]
    if twin:
        assert "pass" in cores[2].graphed._compiled, "the twin's pass did not run compiled"
        # what a capture meets: reports pending in the simulation (a hand-over) must not recompile the pass
        cores[2].graphed.hand_over_flags()
        with torch.compiler.set_stance("fail_on_recompile"):
            for r in (None, dones[2]):
                cores[2].step(action, restart=r)
    # the physics step runs inside the simulation's compiled step program (inlined there)
    assert set(physics._compiled) == {"score", "spawn"}, "the compiled score and spawn did not run"
    assert "step" in cores[1].sim.program._compiled, "the compiled step program did not run"
    assert not cores[0].task.physics(cores[0].sim)._compiled and not cores[0].sim.program._compiled


@pytest.mark.parametrize("name,twin", [("VmasPassage", False), ("VmasDispersion", True)])
def test_the_compiled_step_equals_the_eager_one(name, twin):
    """``compile=True`` (the CUDA default): the step program (the physics inlined), the score and the
    spawn through ``torch.compile`` equal the eager step up to float32 rounding, restarts included;
    so does the captured step's pass compiled as one function (``twin``; on the CPU here; every task
    under ``-m slow``, and captured against its twin bitwise on the card in tests/test_cuda.py)."""
    _compiled_against_eager(name, twin=twin)


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_every_compiled_task_equals_its_eager_step(name):
    _compiled_against_eager(name, twin=True)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["VmasPassage", "VmasNavigation"])
def test_gradients_through_the_compiled_step_equal_the_eager_ones(name):
    """``EnvCore.functional()`` backpropagates through the compiled physics and score (the CUDA
    default) as through the eager ones: a return over 5 steps, on the CPU (about a minute each:
    the forward and backward graphs are compiled)."""
    torch.set_num_threads(1)
    grads = []
    for compiled in (False, True):
        task = VMAS_TASKS[name](compile=compiled)
        core = EnvCore(task, 2, seed=0)
        fenv = core.functional()
        state = fenv.initial()
        actions = torch.full((5, 2, task.num_agents, 2), 0.3, requires_grad=True)
        total = 0
        for k in range(5):
            state, obs, reward, _ = fenv.step(state, actions[k])
            total = total + reward.sum() + obs.sum()
        total.backward()
        grads.append(actions.grad)
        assert bool(task.physics(core.sim)._compiled) is compiled
    torch.testing.assert_close(grads[1], grads[0], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_what_compile_compiles_traces_as_one_graph(name):
    """The spawn, the score, the simulation's step program and the captured env pass (both kinds)
    of every task trace without a graph break (a break splits the compiled function, and torch
    compiles the rest frame by frame under a recompile limit shared by every task: on torch 2.11,
    the GPU machine's, ``str.encode`` in a stream's id did, and so did a nested compiled physics
    step on any version, and the thread count's context in the simulation's step)."""
    torch.set_num_threads(1)
    task = VMAS_TASKS[name]()
    core = EnvCore(task, 2, seed=0, sync_every=4, cuda_graph=True)  # the captured step's eager twin
    restart = torch.tensor([True, False])
    for r in (restart, None):  # a pass of each kind (with and without restarts) settles its outputs
        core.step(torch.zeros(2, *task.action_shape), restart=r)
    sim = core.sim
    physics = task.physics(sim)
    physics.compile = True  # as on CUDA: the program's physics step must inline, not call its compiled form
    traced = {"spawn": (task._spawned, (sim.state.seed, sim.num_worlds, sim.device, sim.scene.dtype)),
              "score": (task._scored, (physics, body_state(sim), core.task_state, sim.state.seed, sim.scene.dtype)),
              "step": (sim.program._run, (sim.state, sim.inputs, None)),
              "env pass": (core.graphed._device_pass, (restart,)),
              "env pass without restarts": (core.graphed._device_pass, (None,))}
    for what, (fn, args) in traced.items():
        torch._dynamo.reset()
        ex = torch._dynamo.explain(fn)(*args)
        assert ex.graph_break_count == 0, (name, what, [b.reason for b in ex.break_reasons][:2])
    torch._dynamo.reset()
