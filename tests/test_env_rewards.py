"""Every task's reward against an independent formula written from its docstring (issue 25).

Each test steps a few worlds of an :class:`~rdpe_envs.core.EnvCore` under random and scripted
actions and recomputes every step's reward in float64 from the particle states before and after
the step (brute-force distances, no code of the task), the action (mapped as the docstring's
Action Space says) and the episode's drawn quantities (goal, waypoint, target phase, set-point).
Each test also asserts that every term of its formula was exercised (a contact, a bonus, an
arrival), so that a flipped sign, a dropped term or a wrong scale in the task fails it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytest.importorskip("gymnasium")

from rdpe_envs import (  # noqa: E402
    Dispersion,
    EnvCore,
    EpidemicContainment,
    Evasion,
    FlockSteer,
    Flocking,
    Herding,
    MultiNavigation,
    Navigation,
    TemperatureControl,
)

ATOL = 2e-4  # float32 simulation against float64 formulas; every term below is >= 1e-2 when it acts


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().double().numpy()


def rollout(task, steps: int, worlds: int = 6, scripted_worlds: int = 3, seed: int = 0):
    """Records (before, task state before, action, after, task state after, reward) per step.
    Worlds ``< scripted_worlds`` follow the task's scripted policy (plus noise), the others act
    uniformly at random."""
    core = EnvCore(task, worlds, seed=seed)
    core.reset(seed=list(range(100 * seed, 100 * seed + worlds)))
    gen = torch.Generator().manual_seed(seed)
    shape = core.task.action_shape
    out = []
    for _ in range(steps):
        before, ts_before = core.sim.state.clone(), {k: v.clone() for k, v in core.task_state.items()}
        action = torch.rand(worlds, *shape, generator=gen) * 2 - 1
        if scripted_worlds:
            noisy = task.scripted(core.sim, core.task_state) + 0.3 * torch.randn(worlds, *shape, generator=gen)
            action[:scripted_worlds] = noisy[:scripted_worlds].clamp(-1, 1)
        _, reward, _, _ = core.step(action)
        out.append((before, ts_before, _np(action), core.sim.state.clone(), dict(core.task_state), _np(reward)))
    return out


def pair_dist(pos: np.ndarray) -> np.ndarray:
    """``[B, N, N]`` distances, the diagonal set to infinity."""
    d = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    d[:, np.arange(pos.shape[1]), np.arange(pos.shape[1])] = np.inf
    return d


def check(records, expected, exercised):
    """Compare every step's reward with ``expected(record) -> (reward, {term: active})``;
    ``exercised``: terms that must have been active on some step."""
    seen = {}
    for t, rec in enumerate(records):
        want, active = expected(*rec[:5])
        np.testing.assert_allclose(rec[5], want, rtol=0, atol=ATOL, err_msg=f"step {t}")
        for name, value in active.items():
            seen[name] = seen.get(name, False) | bool(np.any(value))
    missing = [name for name in exercised if not seen.get(name)]
    assert not missing, f"terms never exercised (the test would not see them broken): {missing}"


# ---------------------------------------------------------------- single-agent tasks
def test_herding_reward():
    task = Herding(num_particles=10, success_fraction=0.5, goal_radius=1.3)

    def phi(pos, goal, shepherd):
        c = pos.mean(1)
        in_goal = (np.linalg.norm(pos - goal[:, None], axis=-1) < task.goal_radius).mean(1)
        away = c - goal
        drive = c + away / np.linalg.norm(away, axis=-1, keepdims=True) * task.drive_offset
        return in_goal - np.linalg.norm(c - goal, axis=-1) - 0.3 * np.linalg.norm(shepherd - drive, axis=-1), in_goal

    def expected(before, ts, action, after, _):
        goal, shepherd = _np(ts["goal"]), _np(ts["shepherd"])
        moved = np.clip(shepherd + action * task.shepherd_speed * 0.05 * task.sim_steps, -1, 1)  # top speed x dt
        phi0, _ = phi(_np(before.pos), goal, shepherd)
        phi1, in_goal = phi(_np(after.pos), goal, moved)
        success = in_goal >= task.success_fraction
        return 5 * (phi1 - phi0) - 0.01 + task.success_bonus * success, {"success": success, "failure": ~success}

    check(rollout(task, 15), expected, ["success", "failure"])


def test_flock_steer_reward():
    task = FlockSteer(num_particles=40, waypoint_radius=0.4)

    def expected(before, ts, action, after, _):
        waypoint = _np(ts["waypoint"])
        d0 = np.linalg.norm(_np(before.pos).mean(1) - waypoint, axis=-1)
        pos = _np(after.pos)
        d1 = np.linalg.norm(pos.mean(1) - waypoint, axis=-1)
        hit = d1 < task.waypoint_radius
        contact = (pair_dist(pos).min(-1) < 0.02).mean(1)
        return 5 * (d0 - d1) + hit - task.contact_penalty * contact, {"hit": hit, "contact": contact > 0}

    check(rollout(task, 15), expected, ["hit", "contact"])


def test_epidemic_containment_reward():
    task = EpidemicContainment(num_particles=40, import_rate=0.05)

    def expected(before, ts, action, after, _):
        s0 = (_np(before.type) == 0).mean(1)
        s1, i1 = (_np(after.type) == 0).mean(1), (_np(after.type) == 1).mean(1)
        separation = (action[:, 0] + 1) / 2 * 3.0  # onto [0, 3]
        speed = 0.05 + (action[:, 1] + 1) / 2 * 0.45  # onto [0.05, 0.5]
        restriction = np.clip((separation / 3 + (0.5 - speed) / 0.45) / 2, 0, 1)
        new_cases = np.maximum(s0 - s1, 0)
        reward = (-task.infection_weight * i1 - task.new_case_weight * new_cases - task.action_cost * restriction)
        return reward, {"infected": i1 > 0, "new_cases": new_cases > 0, "restriction": restriction > 0}

    check(rollout(task, 8), expected, ["infected", "new_cases", "restriction"])


def test_navigation_reward():
    task = Navigation(num_particles=30, goal_radius=1.2, contact_radius=0.15)

    def expected(before, ts, action, after, _):
        goal = _np(ts["goal"])
        d0 = np.linalg.norm(_np(before.pos)[:, 0] - goal, axis=-1)
        pos = _np(after.pos)
        d1 = np.linalg.norm(pos[:, 0] - goal, axis=-1)
        obstacle = _np(after.type)[:, 1:] == 1
        closest = np.where(obstacle, np.linalg.norm(pos[:, 1:] - pos[:, :1], axis=-1), np.inf).min(1)
        touching, arrived = closest < task.contact_radius, d1 < task.goal_radius
        reward = 5 * (d0 - d1) - task.contact_penalty * touching + task.goal_bonus * arrived
        return reward, {"touching": touching, "arrived": arrived}

    check(rollout(task, 20), expected, ["touching", "arrived"])


def test_temperature_control_reward():
    task = TemperatureControl(num_particles=24, hold_steps=7)

    def expected(before, ts, action, after, ts_after):
        temperature = (_np(after.vel) ** 2).sum(-1).mean(1)  # <|v|^2>
        error = np.abs(temperature - _np(ts_after["setpoint"]))
        return -error / (0.3 - 0.02), {"error": error > 0.02}

    records = rollout(task, 15)
    check(records, expected, ["error"])
    setpoints = np.stack([_np(r[4]["setpoint"]) for r in records])  # [T, B]: a new one every hold_steps steps
    changed = np.flatnonzero((np.diff(setpoints, axis=0) != 0).any(1)) + 1
    assert changed.tolist() == [6, 13], changed  # the 7th and 14th steps


def test_evasion_reward():
    task = Evasion(num_particles=7)

    def expected(before, ts, action, after, _):
        pos = _np(after.pos)
        chaser = _np(after.type)[:, 1:] == 1
        caught = np.where(chaser, np.linalg.norm(pos[:, 1:] - pos[:, :1], axis=-1), np.inf).min(1) < task.catch_radius
        return np.where(caught, -task.catch_penalty, 0.1), {"caught": caught, "alive": ~caught}

    check(rollout(task, 25, scripted_worlds=1), expected, ["caught", "alive"])


# ---------------------------------------------------------------- multi-agent tasks (rewards [B, M])
def _k_nearest_within(pos: np.ndarray, k: int, radius: float) -> np.ndarray:
    """``[B, M, M]`` bool: j is one of i's k nearest other agents within ``radius``."""
    d = pair_dist(pos)
    order = np.argsort(d, axis=-1, kind="stable")[..., :k]
    chosen = np.zeros_like(d, dtype=bool)
    np.put_along_axis(chosen, order, True, axis=-1)
    return chosen & (d < radius)


def test_flocking_reward():
    task = Flocking(num_particles=10, contact_radius=0.15)

    def expected(before, ts, action, after, _):
        pos, vel = _np(after.pos), _np(after.vel)
        angle = _np(ts["phase"]) + _np(ts["turn"]) * task.orbit_speed * float(after.time.reshape(-1)[0])
        target = task.orbit_radius * np.stack([np.cos(angle), np.sin(angle)], -1)
        distance = np.linalg.norm(pos - target[:, None], axis=-1)
        neighbors = _k_nearest_within(pos, task.k, task.sense_radius)
        mean = (neighbors[..., None] * vel[:, None]).sum(2)  # the direction of the neighbors' mean velocity
        speed, nspeed = np.linalg.norm(vel, axis=-1), np.linalg.norm(mean, axis=-1)
        ok = (speed > 1e-3) & (nspeed > 1e-3)
        align = np.where(ok, (vel * mean).sum(-1) / np.maximum(speed * nspeed, 1e-12), 0.0)
        contact = pair_dist(pos).min(-1) < task.contact_radius
        return -distance + 0.5 * align - task.contact_penalty * contact, {"contact": contact, "align": align != 0}

    check(rollout(task, 25), expected, ["contact", "align"])


def test_multi_navigation_reward():
    task = MultiNavigation(num_particles=3, goal_radius=0.35, contact_radius=0.15)

    def expected(before, ts, action, after, _):
        goal = _np(ts["goal"])
        d0 = np.linalg.norm(_np(before.pos) - goal, axis=-1)
        pos = _np(after.pos)
        d1 = np.linalg.norm(pos - goal, axis=-1)
        everyone = (d1 < task.goal_radius).all(1, keepdims=True)
        contact = pair_dist(pos).min(-1) < task.contact_radius
        return 5 * (d0 - d1) - task.contact_penalty * contact + task.goal_bonus * everyone, \
            {"contact": contact, "all_at_goal": everyone}

    check(rollout(task, 45), expected, ["contact", "all_at_goal"])


def test_dispersion_reward():
    task = Dispersion(num_particles=3, cover_radius=0.3, contact_radius=0.15)

    def terms(pos, marks):
        dist = np.linalg.norm(pos[:, :, None] - marks[:, None], axis=-1)  # [B, M, L]
        by = dist < task.cover_radius
        covered = by.any(1)  # [B, L]
        phi = covered.mean(1) - dist.min(1).mean(1)
        other = (by.sum(1, keepdims=True) - by) > 0  # covered by another agent
        free = np.where(other, np.inf, dist).min(-1)
        psi = np.where(np.isfinite(free), -free, 0.0)  # [B, M]
        return phi, psi, covered.all(1)

    def expected(before, ts, action, after, _):
        marks = _np(ts["landmarks"])
        phi0, psi0, _ = terms(_np(before.pos), marks)
        pos = _np(after.pos)
        phi1, psi1, done = terms(pos, marks)
        contact = pair_dist(pos).min(-1) < task.contact_radius
        team = 5 * (phi1 - phi0) + task.cover_bonus * done
        return team[:, None] + 5 * (psi1 - psi0) - task.contact_penalty * contact, {"contact": contact, "done": done}

    check(rollout(task, 45), expected, ["contact", "done"])
