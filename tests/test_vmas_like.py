"""VMAS's scenarios like for like: each of ``rdpe_envs.vmas_like``'s tasks against VMAS 1.5.2's
scenario of the same name, on the same initial state (VMAS's reset copied into our worlds) and
the same actions, step by step: observations, rewards and dones.

Tolerance: VMAS computes in float32 and so do we, with the same operations in the same order
(contact forces are even summed in VMAS's order). On the CPU nine of the eleven scenarios agree
bitwise on these runs; give_way differs by a few float32 ulps (at most 1.4e-7 in an observation)
because torch's vectorized kernels (log, exp) round differently for tensors of different sizes, and
VMAS stacks fewer contact pairs than we do; sampling (at most 3e-7) because we evaluate the
Gaussians' log-density in closed form where VMAS calls ``MultivariateNormal.log_prob``. The tolerance (1e-5 absolute on observations, 1e-4 on
rewards, which scale distances by up to 100) leaves room for such rounding over 50 steps of
contacts; a physics or reward difference shows up orders of magnitude above it
(``test_a_broken_physics_fails_the_comparison``).

The actions are random (seeded) plus a push toward what the scenario is about (goals, food, the
package, the bar), read from VMAS's own observation, so that the runs reach contacts, eating,
pushing and termination; each case checks that its event happened. Discovery's covered targets
move to random places drawn from VMAS's global RNG: there ours take VMAS's new places. Two modes: with
``vmas_batch_cull=True`` three worlds match VMAS's batch of three; by default (contact pairs culled
per world) each world matches VMAS run with ``num_envs=1``. Skipped without vmas (the ``bench``
extra).
"""

from __future__ import annotations

import dataclasses

import pytest
import torch

vmas = pytest.importorskip("vmas")

from rdpe_envs.core import EnvCore  # noqa: E402
from rdpe_envs.vmas_like import VMAS_TASKS, load_bodies  # noqa: E402
from rdpe_envs.vmas_like.navigation import VmasNavigation  # noqa: E402
from rdpe_envs.vmas_like.physics import BodyState  # noqa: E402

OBS_ATOL, REWARD_ATOL = 1e-5, 1e-4
WORLDS, STEPS = 3, 50


def vmas_bodies(env, task) -> BodyState:
    """VMAS's entity states, in our task's body order (matched by name)."""
    entities = {e.name: e for e in env.world.entities}
    es = [entities[b.name].state for b in task._bodies]
    return BodyState(torch.stack([e.pos for e in es], 1), torch.stack([e.vel for e in es], 1),
                     torch.stack([e.rot[:, 0] for e in es], 1), torch.stack([e.ang_vel[:, 0] for e in es], 1))


def _stack_obs(obs: list[torch.Tensor]) -> torch.Tensor:
    """VMAS's per-agent observations ``[B, O_i]`` as ours: ``[B, M, max O_i]``, zeros after each agent's own."""
    n = max(o.shape[-1] for o in obs)
    return torch.stack([torch.nn.functional.pad(o, (0, n - o.shape[-1])) for o in obs], 1)


def _toward(rel: torch.Tensor) -> torch.Tensor:
    return rel / rel.norm(dim=-1, keepdim=True).clamp(min=1e-3)


def _nearest_food(obs: torch.Tensor) -> torch.Tensor:
    foods = obs[..., 4:].unflatten(-1, (-1, 3))  # relative position, eaten flag
    dist = foods[..., :2].norm(dim=-1) + 10 * foods[..., 2]
    pick = dist.argmin(-1)
    return torch.gather(foods[..., :2], -2, pick[..., None, None].expand(*pick.shape, 1, 2))[..., 0, :]


# scenario: (our task, VMAS kwargs (the same for both), a push from VMAS's observation, a probe
# (VMAS's observation, reward, done) -> the number of agent-steps where the scenario's event occurred)
CASES = {
    "navigation": ("VmasNavigation", {"n_agents": 6}, lambda o: _toward(-o[..., 4:6]),
                   lambda o, r, d: (r < -0.5).sum()),  # a collision penalty
    "dispersion": ("VmasDispersion", {}, lambda o: _toward(_nearest_food(o)), lambda o, r, d: (r > 0).sum()),  # food eaten
    "flocking": ("VmasFlocking", {}, lambda o: _toward(-o[..., 4:6]), lambda o, r, d: (o[..., 6:] < 0.2).sum()),  # lidar hits
    "transport": ("VmasTransport", {}, lambda o: _toward(o[..., 6:8]),
                  lambda o, r, d: (o[..., 8:10].abs() > 0).sum()),  # the package pushed
    "wheel": ("VmasWheel", {}, lambda o: _toward(o[..., 6:8]), lambda o, r, d: (o[..., 11] > 0).sum()),  # the bar turns
    "balance": ("VmasBalance", {}, lambda o: torch.tensor([1.0, 0.0]).expand(*o.shape[:-1], 2),
                lambda o, r, d: d.sum()),  # the agents walk out from under the bar: a fall
    "passage": ("VmasPassage", {}, lambda o: _toward(o[..., 4:6]), lambda o, r, d: (r < -5).sum()),  # a wall hit
    "give_way": ("VmasGiveWay", {}, lambda o: torch.tensor([[1.0, 0.3], [-1.0, -0.3]]).expand(*o.shape[:-2], 2, 2),
                 lambda o, r, d: (o[..., 1].abs() > 0.2 - 0.16 - 4 / 600).sum()),  # pressed into the corridor walls
    "sampling": ("VmasSampling", {}, lambda o: torch.zeros(*o.shape[:-1], 2),
                 lambda o, r, d: (r > 0).sum() * (o[..., 16:] == 0).any()),  # cells paid, sampled cells seen
    # two teams, observations of 16 (adversaries) and 14 (the good agent): adversaries toward the
    # good agent, the good agent toward the third adversary; the event: a tag (adversaries paid)
    "simple_tag": ("VmasTag", {}, lambda o: _toward(o[..., 12:14]), lambda o, r, d: (r > 0).sum()),
}

@dataclasses.dataclass
class _DiscoveryWithVmasRespawns(VMAS_TASKS["VmasDiscovery"]):
    """Our discovery, its covered targets moved where VMAS's own RNG moved them (VMAS steps first)."""

    vmas_env: object = None

    def respawn(self, agents, targets, covered, draw):
        theirs = torch.stack([t.state.pos for t in self.vmas_env.scenario._targets], 1)
        return torch.where(covered[..., None], theirs, targets)


def _seek_targets(obs: torch.Tensor) -> torch.Tensor:
    """Toward the LIDAR's nearest target if it sees one, else toward the team's centroid."""
    rays = obs[..., 4:]
    angle = rays.argmin(-1).to(obs.dtype) * (2 * torch.pi / rays.shape[-1])
    seen = rays.min(-1).values < 0.35
    home = obs[..., :2].mean(-2, keepdim=True) - obs[..., :2]
    return torch.where(seen[..., None], torch.stack([angle.cos(), angle.sin()], -1), _toward(home))


CASES["discovery"] = ("_DiscoveryWithVmasRespawns", {}, _seek_targets,
                      lambda o, r, d: (r > 0).sum())  # targets covered (and moved)
TASK_CLASSES = {**VMAS_TASKS, "_DiscoveryWithVmasRespawns": _DiscoveryWithVmasRespawns}

# the scenario state VMAS keeps outside its entities, copied into ours with the entities
HIDDEN = {"sampling": lambda env: {"locs": torch.stack(env.scenario.locs, 1), "max_pdf": env.scenario.max_pdf.clone()}}


def compare(task, scenario: str, kwargs: dict, push, probe, seed: int = 0, worlds: int = WORLDS, steps: int = STEPS):
    """Run VMAS's scenario and ``task`` side by side; returns the largest differences and the probe's count."""
    env = vmas.make_env(scenario, num_envs=worlds, device="cpu", continuous_actions=True, seed=seed, max_steps=None,
                        **kwargs)
    first = _stack_obs(env.reset())
    if hasattr(task, "vmas_env"):
        task.vmas_env = env
    core = EnvCore(task, worlds, seed=seed)
    ours = load_bodies(core, vmas_bodies(env, task), HIDDEN[scenario](env) if scenario in HIDDEN else None)
    worst = {"obs": (first - ours).abs().max().item(), "reward": 0.0, "done": 0, "events": 0}
    gen = torch.Generator().manual_seed(seed)
    obs = first
    m = task.num_agents
    for _ in range(steps):
        noise = torch.rand(worlds, m, 2, generator=gen) * 2 - 1
        action = (0.5 * noise + push(obs)).clamp(-1, 1)
        # VMAS takes the physical action (ours maps [-1, 1] onto [-u_range, u_range]: exact for u_range 0.5, 1)
        v_obs, v_rew, v_done, _ = env.step([action[:, i] * task.action_high[0] for i in range(m)])
        obs = _stack_obs(v_obs)
        v_rew = torch.stack([r.reshape(worlds) for r in v_rew], 1)
        o, r, terminated, _ = core.step(action)
        worst["obs"] = max(worst["obs"], (obs - o).abs().max().item())
        worst["reward"] = max(worst["reward"], (v_rew - r).abs().max().item())
        worst["done"] += int((v_done != terminated).sum())
        worst["events"] += int(probe(obs, v_rew, v_done))
    return worst


def _check(scenario: str, worst: dict) -> None:
    assert worst["obs"] <= OBS_ATOL, (scenario, worst)
    assert worst["reward"] <= REWARD_ATOL, (scenario, worst)
    assert worst["done"] == 0, (scenario, worst)
    assert worst["events"] > 0, (scenario, worst)  # the run exercised the scenario


@pytest.mark.parametrize("scenario", sorted(CASES))
def test_matches_vmas_step_by_step(scenario):
    """Three worlds against VMAS's batch of three, with VMAS's batch-wide pair cull."""
    torch.set_num_threads(1)
    name, kwargs, push, probe = CASES[scenario]
    task = TASK_CLASSES[name](**kwargs, max_episode_steps=10 ** 6, vmas_batch_cull=True)
    assert task.vmas_scenario == scenario
    _check(scenario, compare(task, scenario, kwargs, push, probe))


@pytest.mark.parametrize("scenario", sorted(CASES))
def test_default_matches_single_world_vmas(scenario):
    """The default (per-world cull): each world steps as VMAS with ``num_envs=1``."""
    torch.set_num_threads(1)
    name, kwargs, push, probe = CASES[scenario]
    task = TASK_CLASSES[name](**kwargs, max_episode_steps=10 ** 6)
    worst = {"obs": 0.0, "reward": 0.0, "done": 0, "events": 0}
    for seed in (0, 1, 2):
        found = compare(task, scenario, kwargs, push, probe, seed=seed, worlds=1)
        worst = {k: max(v, found[k]) if k != "events" else v + found[k] for k, v in worst.items()}
    _check(scenario, worst)


# scenario options other than VMAS's defaults (the same keyword on both sides)
VARIANTS = [("navigation", {"n_agents": 3, "shared_rew": False, "agent_collision_penalty": -0.5}),
            ("dispersion", {"n_agents": 3, "n_food": 5, "share_reward": True, "penalise_by_time": True}),
            ("flocking", {"n_agents": 6, "n_obstacles": 3, "collision_reward": -1.0}),
            ("transport", {"n_agents": 3, "n_packages": 2, "package_mass": 5.0}),
            ("passage", {"shared_reward": True}),
            ("sampling", {"n_agents": 2, "shared_rew": False, "n_gaussians": 2}),
            ("simple_tag", {"num_adversaries": 2, "num_good_agents": 2, "num_landmarks": 3, "observe_same_team": False,
                            "shape_agent_rew": True, "shape_adversary_rew": True, "agents_share_rew": True,
                            "adversaries_share_rew": False, "bound": 0.8})]


@pytest.mark.parametrize("scenario, kwargs", VARIANTS, ids=[v[0] for v in VARIANTS])
def test_options_match_vmas(scenario, kwargs):
    torch.set_num_threads(1)
    name, _, push, probe = CASES[scenario]
    task = VMAS_TASKS[name](**kwargs, max_episode_steps=10 ** 6, vmas_batch_cull=True)
    worst = compare(task, scenario, kwargs, push, probe, steps=30)
    worst["events"] = 1  # the defaults' probes need not fire with other options
    _check(scenario, worst)


@dataclasses.dataclass
class _NoDrag(VmasNavigation):
    def world_config(self):
        return dataclasses.replace(super().world_config(), drag=0.0)


@dataclasses.dataclass
class _FlippedReward(VmasNavigation):
    def score(self, physics, s, ts, fresh, draw):
        obs, reward, done, state, metrics = super().score(physics, s, ts, fresh, draw)
        return obs, -reward, done, state, metrics


@pytest.mark.parametrize("broken", [_NoDrag, _FlippedReward])
def test_a_broken_physics_fails_the_comparison(broken):
    """The comparison earns its place: without drag, or with the reward's sign flipped, our
    navigation leaves the tolerance at once."""
    torch.set_num_threads(1)
    worst = compare(broken(n_agents=6, max_episode_steps=10 ** 6), "navigation", {"n_agents": 6},
                    *CASES["navigation"][2:], steps=5)
    assert worst["obs"] > 100 * OBS_ATOL or worst["reward"] > 100 * REWARD_ATOL, worst


def test_seeded_spawns_depend_on_the_seed_alone():
    """Our own resets (not VMAS's): a world's start is a function of its seed, whatever its slot."""
    for name in sorted(VMAS_TASKS):
        core = EnvCore(VMAS_TASKS[name](), 3, seed=0)
        core.reset(seed=[5, 6, 5])
        pos = core.sim.state.pos
        assert torch.equal(pos[0], pos[2]) and not torch.equal(pos[0], pos[1]), name


def test_the_like_for_like_benchmark_runs():
    from rdpe_envs.bench import compare_like

    torch.set_num_threads(1)
    rows = compare_like(["VmasWheel"], [2], "cpu", steps=2, repeats=1)
    assert len(rows) == 1 and rows[0]["rdpe_env_steps_per_s"] > 0 and rows[0]["VMAS_env_steps_per_s"] > 0
    assert rows[0]["threads"] == 1 and rows[0]["compiled"] is False  # the CPU default
    (row,) = compare_like(["VmasWheel"], [2], "cpu", steps=2, repeats=1, compile=True)
    assert row["compiled"] is True and row["rdpe_env_steps_per_s"] > 0


def test_box_box_contacts_match_vmas():
    """Two packages of transport started 0.002 to 0.004 apart (set on VMAS's side), within the
    contact range: box-box contacts push them apart, as in VMAS. (Boxes whose outlines cross get
    no force in VMAS: the two contact points coincide; nor here.)"""
    torch.set_num_threads(1)
    kwargs = {"n_agents": 2, "n_packages": 2}
    task = VMAS_TASKS["VmasTransport"](**kwargs, max_episode_steps=10 ** 6, vmas_batch_cull=True)
    env = vmas.make_env("transport", num_envs=3, device="cpu", continuous_actions=True, seed=0, max_steps=None,
                        **kwargs)
    env.reset()
    first, second = (e for e in env.world.landmarks if e.name.startswith("package"))
    second.set_pos(first.state.pos + torch.tensor([[0.152, 0.03], [0.05, 0.153], [-0.154, -0.1]]), batch_index=None)
    core = EnvCore(task, 3, seed=0)
    load_bodies(core, vmas_bodies(env, task))
    moved = 0.0
    for t in range(10):
        v_obs, v_rew, _, _ = env.step([torch.zeros(3, 2)] * 2)
        obs, reward, _, _ = core.step(torch.zeros(3, 2, 2))
        assert (torch.stack(v_obs, 1) - obs).abs().max() <= OBS_ATOL
        if t > 0:  # VMAS's first shaping term is the one of its reset, from before the move
            assert (torch.stack(v_rew, 1) - reward).abs().max() <= REWARD_ATOL
        moved = max(moved, obs[..., 8:10].abs().max().item())  # the first package's velocity
    assert moved > 1e-3  # they pushed each other apart (50 kg each)


@pytest.mark.parametrize("scenario, shape", [("passage", "box"), ("give_way", "line")])
def test_lidar_against_boxes_and_lines_matches_vmas(scenario, shape):
    """Our rays against VMAS's ``World.cast_rays`` on the walls of a scenario whose own sensors
    see only spheres, from random agent positions near them (rotated rays, 24 per agent)."""
    from rdpe_envs.vmas_like.lidar import cast_rays, ray_angles

    torch.set_num_threads(1)
    name = CASES[scenario][0]
    task = VMAS_TASKS[name](vmas_batch_cull=True)
    env = vmas.make_env(scenario, num_envs=4, device="cpu", continuous_actions=True, seed=0, max_steps=None)
    env.reset()
    gen = torch.Generator().manual_seed(1)
    walls = [e for e in env.world.landmarks if e.shape.__class__.__name__.lower() == shape and e.collide]
    for agent in env.world.agents:
        agent.set_pos((torch.rand(4, 2, generator=gen) * 2 - 1) * torch.tensor([2.4 if shape == "line" else 0.9, 0.3]),
                      batch_index=None)
        agent.set_rot(torch.rand(4, 1, generator=gen) * 6.28, batch_index=None)
    core = EnvCore(task, 4, seed=0)
    load_bodies(core, vmas_bodies(env, task))
    s = vmas_bodies(env, task)
    physics = task.physics(core.sim)
    targets = [task.index(w.name) for w in walls]
    ours = cast_rays(physics, s, task.agent_indices, targets, 24, 0.5)
    for k, agent in enumerate(env.world.agents):
        theirs = env.world.cast_rays(agent, ray_angles(24)[None] + agent.state.rot, max_range=0.5,
                                     entity_filter=lambda e: e in walls)
        assert (theirs - ours[:, k]).abs().max() <= OBS_ATOL
    assert (ours < 0.5).sum() > 10  # the rays hit walls
