"""The functional, differentiable environment step (``rdpe_envs.functional``): the same steps as
the environment's, no side effects on it, and gradients of a return with respect to the actions
that match central finite differences."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("gymnasium")

from rdpe_envs import EnvCore, MultiNavigation, Navigation  # noqa: E402
from rdpe_envs.functional import EnvState, functional  # noqa: E402


def _setup(task, seed=0):
    core = EnvCore(task, 2, seed=seed)
    core.reset(seed=[1, 2])
    gen = torch.Generator().manual_seed(seed)
    actions = (torch.rand(6, 2, *task.action_shape, generator=gen) * 2 - 1) * 0.5
    return core, (functional(core) if seed else core.functional()), actions, gen


def _return(fenv, start, actions):
    state, total = start, torch.zeros((), dtype=torch.float64)
    for a in actions:
        state, _, reward, _ = fenv.step(state, a)
        total = total + reward.double().sum()
    return total


@pytest.mark.parametrize("task", [MultiNavigation(num_particles=3), Navigation(num_particles=8)],
                         ids=["MultiNavigation", "Navigation"])
def test_functional_step_equals_the_env_step_and_its_gradient_matches_finite_differences(task):
    core, fenv, actions, gen = _setup(task)
    start = fenv.initial()
    before = core.sim.state.clone()
    state = start
    outs = []
    for a in actions[:4]:
        state, obs, reward, done = fenv.step(state, a)
        outs.append((obs, reward, done))
    assert isinstance(state, EnvState) and state.episode_step.tolist() == [4, 4]
    assert torch.equal(core.sim.state.pos, before.pos)  # the environment itself did not move
    for a, (obs, reward, done) in zip(actions[:4], outs):
        o, r, terminated, truncated = core.step(a)
        assert torch.equal(o, obs) and torch.equal(r, reward) and torch.equal(terminated | truncated, done)

    a = actions.clone().requires_grad_(True)
    _return(fenv, start, list(a)).backward()
    assert a.grad is not None and a.grad.abs().sum() > 0
    eps = 1e-2
    for _ in range(2):
        d = torch.randn(a.shape, generator=gen)
        d /= d.norm()
        with torch.no_grad():
            fd = (_return(fenv, start, list(actions + eps * d)) - _return(fenv, start, list(actions - eps * d))) / (2 * eps)
        analytic = (a.grad * d).sum().double()
        assert float(analytic) == pytest.approx(float(fd), rel=2e-2, abs=3e-4)


def test_functional_step_checks_its_arguments():
    core, fenv, actions, _ = _setup(MultiNavigation(num_particles=3))
    import rdpe_envs

    vector = rdpe_envs.ParticleVectorEnv("MultiNavigation", 2, seed=0, num_particles=3)
    assert vector.functional().core is vector.core
    with pytest.raises(ValueError, match="action: expected a tensor of shape"):
        fenv.step(fenv.initial(), actions[0, :1])
    with pytest.raises(TypeError, match="state: expected an EnvState"):
        fenv.step(core.sim.state, actions[0])
