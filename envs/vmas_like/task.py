"""The base of the VMAS scenarios as this project's multi-agent tasks.

A :class:`VmasTask` is an :class:`~rdpe_envs.agent_tasks.AgentTask` whose simulation holds VMAS's
entities (agents, landmarks, obstacles, walls) as particles, one world per VMAS environment, and
steps them with VMAS's physics (:class:`~rdpe_envs.vmas_like.physics.Physics`, run by the
:class:`VmasStep` rule in the engine's position stage; rotations live in the ``rot`` and
``ang_vel`` channels). Every front end of this package runs it (``EnvCore``, Gymnasium's vector
env, ``AgentTorchRLEnv``, ``ParticleParallelEnv``).

A scenario subclass states VMAS's scenario: :meth:`bodies` and :meth:`world_config` (VMAS's
``make_world``), :meth:`spawn` (``reset_world_at``: positions from each world's own seed, so an
episode depends on its seed alone), :meth:`script` (scripted agents' forces, VMAS's
``action_script``) and :meth:`score` (VMAS's ``reward``, ``observation`` and ``done``, in VMAS's
order: rewards first, so a reward's side effects — eaten food — show in the observation).

Conventions (VMAS's): actions ``[B, M, 2]`` are forces in ``[-u_range, u_range]`` (newtons before
``u_multiplier``); rewards ``[B, M]``; observations ``[B, M, O]`` unbounded (``Box(-inf, inf)``, as
VMAS's spaces); ``terminated`` ``[B]`` is VMAS's ``done()``; truncation after
``max_episode_steps`` (VMAS's ``max_steps``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable, ClassVar

import torch
from torch import Tensor

import rdpe_torch as rt
from rdpe_torch import Input, Simulation
from rdpe_torch.constants import constant
from rdpe_torch.pairwise.fused import triton_available
from rdpe_torch.rules.base import Rule

from ..agent_tasks import AgentTask
from ..core import Evaluation, Shape, TaskState, seed_uniform
from .physics import Body, BodyState, Physics, WorldConfig

Uniform = Callable[..., Tensor]
"""``uniform(name, shape, counter=-1)``: ``[B, *shape]`` numbers in [0, 1) from each world's seed."""


@dataclass(frozen=True, eq=False)
class VmasStep(Rule):
    """Advance the bodies by one VMAS step (all its sub-steps) from the start-of-step state, with
    the action forces of the ``force`` input ``[B, E, 2]`` (position stage: it sets the final
    positions, velocities, rotations and angular velocities)."""

    registered: ClassVar[bool] = False
    physics: Physics = None  # type: ignore[assignment]
    force: Input = None  # type: ignore[assignment]
    held: Input | None = None
    """Optional ``[B, E]`` input: bodies where it is nonzero keep their position and rotation and
    come to rest (finished agents of a task with per-agent done; they still push the others)."""

    def requires(self) -> frozenset[str]:
        return frozenset({"rot", "ang_vel"})

    def constrain(self, ctx) -> None:
        start = ctx.state
        s = BodyState(start.pos, start.vel, start.get("rot"), start.get("ang_vel"))
        new = self.physics.step(s, ctx.inputs[self.force.name])
        if self.held is not None:
            held = ctx.inputs[self.held.name] != 0
            new = BodyState(torch.where(held[..., None], s.pos, new.pos), torch.where(held[..., None], 0.0, new.vel),
                            torch.where(held, s.rot, new.rot), torch.where(held, 0.0, new.ang_vel))
        ctx.pos, ctx.vel = new.pos, new.vel
        ctx.set("rot", new.rot)
        ctx.set("ang_vel", new.ang_vel)


def body_state(sim: Simulation) -> BodyState:
    """The bodies' state of a :class:`VmasTask` simulation (views, no copy)."""
    st = sim.state
    return BodyState(st.pos, st.vel, st.get("rot"), st.get("ang_vel"))


def with_body_state(sim: Simulation, s: BodyState):
    """``sim.state`` with the bodies' state replaced (a new :class:`~rdpe_torch.ParticleState`)."""
    st = sim.state
    return st.replace(pos=s.pos.to(st.dtype), vel=s.vel.to(st.dtype),
                      channels={**st.channels, "rot": s.rot.to(st.dtype), "ang_vel": s.ang_vel.to(st.dtype)})


def spawn_apart(uniform: Uniform, name: str, n: int, min_dist: float, x_bounds: tuple[float, float],
                y_bounds: tuple[float, float], occupied: Tensor | None = None, tries: int = 64) -> Tensor:
    """``[B, n, 2]`` positions uniform in the box, each at least ``min_dist`` from the ones before
    and from ``occupied`` ``[B, K, 2]`` (VMAS's ``spawn_entities_randomly``, by rejection: the first
    of ``tries`` candidates that fits; the last candidate if none does)."""
    cand = uniform(name, (n, tries, 2)).to(torch.float32)
    lo = constant((x_bounds[0], y_bounds[0]), cand.dtype, cand.device)  # made once: no copy to the device per reset
    hi = constant((x_bounds[1], y_bounds[1]), cand.dtype, cand.device)
    cand = lo + cand * (hi - lo)
    placed = [] if occupied is None else list(occupied.unbind(1))
    out = []
    for k in range(n):
        c = cand[:, k]  # [B, T, 2]
        if placed:
            others = torch.stack(placed, 1)  # [B, P, 2]
            ok = ((c[:, :, None] - others[:, None]).norm(dim=-1) >= min_dist).all(-1)  # [B, T]
        else:
            ok = torch.ones(c.shape[:2], dtype=torch.bool, device=c.device)
        ok[:, -1] = True
        # the first candidate that fits, as a min of indices: torch 2.11's Inductor computed the
        # argmax of this flag (as int8) wrongly (0 where the first fit came later)
        first = torch.where(ok, constant(range(tries), torch.int64, c.device), tries).amin(1)
        pos = c[torch.arange(c.shape[0], device=c.device), first]
        placed.append(pos)
        out.append(pos)
    return torch.stack(out, 1)


@dataclass
class VmasTask(AgentTask):
    """Base of the VMAS scenarios (see the module docstring).

    Attributes:
        n_agents: VMAS's ``n_agents`` (the policy agents).
        max_episode_steps: VMAS's ``max_steps`` (100).
        vmas_batch_cull: cull contact pairs across the batch as VMAS does (False: per world,
            VMAS's step with ``num_envs=1`` for each world; see :mod:`.physics`).
        compile: run the physics, the score, the spawn and the simulation's step program and
            spawn (``Simulation(compile=True)``) through ``torch.compile`` (fused kernels:
            on an H200 at 4,096 worlds, a captured ``Physics.step`` of simple_tag 1.32 -> 0.12 ms);
            compiled on the first step (seconds; cached on disk by Inductor), equal to the eager
            step up to float32 rounding. None: on CUDA where Triton is installed. The CPU default
            stays eager, which is bitwise VMAS's arithmetic.
    """

    n_agents: int = 4
    max_episode_steps: int = 100
    vmas_batch_cull: bool = False
    compile: bool | None = None
    # AgentTask's own sensing and contact settings mean nothing here (VMAS's are the scenario's)
    num_particles: int = field(default=0, init=False, repr=False)  # the bodies, set from them
    k: int = field(default=0, init=False, repr=False)
    sense_radius: float = field(default=0.0, init=False, repr=False)
    thrust: float = field(default=1.0, init=False, repr=False)
    contact_radius: float = field(default=0.0, init=False, repr=False)
    contact_penalty: float = field(default=0.0, init=False, repr=False)
    vmas_scenario: ClassVar[str] = ""
    """VMAS's scenario name (``vmas.make_env(vmas_scenario, ...)``)."""

    def __post_init__(self) -> None:
        if isinstance(self.n_agents, bool) or not isinstance(self.n_agents, int) or self.n_agents < 1:
            raise ValueError(f"n_agents: expected an int >= 1, got {self.n_agents!r}")
        self._bodies = list(self.bodies())
        self.num_particles = len(self._bodies)
        agents = [b for b in self._bodies if b.agent and not b.scripted]
        ranges = {b.u_range for b in agents}
        if len(ranges) != 1:
            raise ValueError(f"bodies: the agents must share one u_range, got {sorted(ranges)}")
        u = ranges.pop()
        self.action_low, self.action_high = (-u, -u), (u, u)
        self.action_names = ("force[0]", "force[1]")

    # ------------------------------------------------------------------ the scenario
    def bodies(self) -> list[Body]:
        """The entities (VMAS's ``make_world``); the policy agents have ``agent=True``."""
        raise NotImplementedError

    def world_config(self) -> WorldConfig:
        raise NotImplementedError

    def no_contact(self) -> tuple[tuple[str, str], ...]:
        """Name pairs that never collide."""
        return ()

    def spawn(self, uniform: Uniform, num_worlds: int, device: torch.device) -> tuple[BodyState, TaskState]:
        """A fresh episode in every world: the bodies' state and the scenario's state."""
        raise NotImplementedError

    def script(self, s: BodyState, ts: TaskState) -> tuple[Tensor | None, TaskState]:
        """Forces ``[B, E, 2]`` of scripted bodies for this step (None: none), and the task state."""
        return None, ts

    def score(self, physics: Physics, s: BodyState, ts: TaskState, fresh: Tensor,
              draw: Uniform) -> tuple[Tensor, Tensor, Tensor, TaskState, dict[str, Tensor]]:
        """After a step: observations ``[B, M, O]``, rewards ``[B, M]``, done ``[B]``, the new task
        state and metrics ``[B]``. ``fresh`` ``[B]``: worlds just reset (VMAS computes no reward
        there: state a reward changes, such as eaten food, must stay as spawned). ``draw(name,
        shape)``: uniform numbers ``[B, *shape]`` for this step (a world's own, new every step)."""
        raise NotImplementedError

    def obs_size(self) -> int:
        """The per-agent observation length (the longest, for a task of several groups)."""
        raise NotImplementedError

    def group_obs_sizes(self) -> dict[str, int]:
        """Each group's observation length (default: :meth:`obs_size` for every group)."""
        return {g: self.obs_size() for g in self.groups()}

    # ------------------------------------------------------------------ AgentTask
    @property
    def num_agents(self) -> int:
        return len(self.agent_indices)

    @property
    def agent_indices(self) -> list[int]:
        return [i for i, b in enumerate(self._bodies) if b.agent and not b.scripted]

    def index(self, name: str) -> int:
        for i, b in enumerate(self._bodies):
            if b.name == name:
                return i
        raise KeyError(f"name: no body {name!r} in {type(self).__name__}")

    def to_params(self, action: Tensor) -> Tensor:
        u = self.action_high[0]
        return action.clamp(-1, 1) * u if u != 1 else action.clamp(-1, 1)

    def observation_bounds(self):
        n = self.obs_size()
        return [-float("inf")] * n, [float("inf")] * n

    def group_observation_bounds(self, group):
        sizes = self.group_obs_sizes()
        if group not in sizes:
            raise KeyError(f"group: {type(self).__name__} has groups {list(sizes)}, got {group!r}")
        return [-float("inf")] * sizes[group], [float("inf")] * sizes[group]

    def clip_obs(self, obs: Tensor) -> Tensor:
        return obs.to(torch.float32)

    def physics(self, sim: Simulation) -> Physics:
        return sim.rules[0].physics

    def build(self, num_worlds, device, seed, world_offset=0):
        config = dataclasses.replace(self.world_config(), batch_cull=self.vmas_batch_cull)
        compiled = torch.device(device).type == "cuda" and triton_available() if self.compile is None else self.compile
        physics = Physics(self._bodies, config, self.no_contact(), device=device, compile=compiled)
        held = Input("held", per_particle=0) if self.has_agent_done else None
        rule = VmasStep(physics=physics, force=Input("force", per_particle=2), held=held, name="vmas")
        return Simulation(self.num_particles, [rule], num_worlds=num_worlds, dim=2, bounds=1.0,
                          spawn=rt.Spawn(rt.Box(), speed=0.0), dt=physics.config.dt, seed=seed,
                          world_offset=world_offset, device=device, channels={"rot": 0, "ang_vel": 0},
                          neighbor_method=self.neighbor_method, compile=compiled)

    def initial(self, sim):
        spawned = self.physics(sim).compiled("spawn", self._spawned)  # compiled with the physics
        ts, s = spawned(sim.state.seed, sim.num_worlds, sim.device, sim.scene.dtype)
        return ts, with_body_state(sim, s)

    def _spawned(self, seed: Tensor, num_worlds: int, device: torch.device, dtype: torch.dtype):
        """:meth:`spawn` from the worlds' episode seeds ``seed`` ``[B]``, with the task state's
        bookkeeping (what :meth:`initial` compiles)."""
        prefix = type(self).__name__

        def uniform(name: str, shape: tuple[int, ...], counter: int = -1) -> Tensor:
            return seed_uniform(seed, f"{prefix}.{name}", shape, counter).to(dtype)

        s, ts = self.spawn(uniform, num_worlds, device)
        ts = {**ts, "fresh": torch.ones(num_worlds, dtype=torch.bool, device=device),
              "draws": torch.zeros(num_worlds, dtype=torch.int64, device=device)}
        return ts, s

    def act(self, sim, ts, params):
        physics = self.physics(sim)
        force = physics.action_force(params)
        extra, ts = self.script(body_state(sim), ts)
        if extra is not None:
            force = force + extra
        if not self.has_agent_done:
            sim.set_inputs(check=False, force=force)
            return ts
        # finished agents: their actions ignored, held where they are
        index = physics.agent_index
        held = torch.zeros(force.shape[:2], dtype=force.dtype, device=force.device)
        held = held.index_copy(1, index, ts["agent_done"].to(force.dtype))
        force = torch.where(held[..., None] != 0, 0.0, force)
        sim.set_inputs(check=False, force=force, held=held)
        return ts

    def evaluate(self, sim, ts, params):
        physics = self.physics(sim)
        scored = physics.compiled("score", self._scored)  # compiled with the physics, for it alone
        obs, reward, done, state, metrics = scored(physics, body_state(sim), ts, sim.state.seed, sim.scene.dtype)
        return Evaluation(obs, reward, done, done, metrics, state)

    def _scored(self, physics: Physics, s: BodyState, ts: TaskState, seed: Tensor, dtype: torch.dtype):
        """:meth:`score` with this step's draws from the worlds' ``seed`` ``[B]``, the task state's
        bookkeeping and float32 outputs (what :meth:`evaluate` compiles)."""
        fresh, count = ts["fresh"], ts["draws"]
        name = f"{type(self).__name__}.step"

        def draw(what: str, shape: tuple[int, ...]) -> Tensor:
            return seed_uniform(seed, f"{name}.{what}", shape, count).to(dtype)

        obs, reward, done, state, metrics = self.score(physics, s, ts, fresh, draw)
        state = {**state, "fresh": torch.zeros_like(fresh), "draws": count + 1}
        metrics = {k: v.float() for k, v in metrics.items()}
        return obs.to(torch.float32), reward.to(torch.float32), done, state, metrics

    def shapes(self, sim, ts):
        s = body_state(sim)
        return [Shape(s.pos[:, i], b.radius, (80, 220, 120)) for i, b in enumerate(self._bodies)
                if not b.agent and b.shape == "sphere" and not b.collide]


def load_bodies(core, s: BodyState, task_state: TaskState | None = None) -> Tensor:
    """Start every world of ``core`` (an :class:`~rdpe_envs.core.EnvCore` of a :class:`VmasTask`,
    just reset) from the bodies' state ``s`` (e.g. copied from VMAS) and the entries of
    ``task_state`` given (a scenario's hidden state, e.g. sampling's Gaussians), the shaping terms
    derived from them as at a reset; returns the new observation ``[B, M, O]``."""
    task = core.task
    if not isinstance(task, VmasTask):
        raise TypeError(f"core: expected an EnvCore of a VmasTask, got {type(task).__name__}")
    unknown = set(task_state or {}) - set(core.task_state)
    if unknown:
        raise KeyError(f"task_state: {sorted(unknown)} are not {type(task).__name__}'s (it has {sorted(core.task_state)})")
    core.sim.set_state(with_body_state(core.sim, s))
    ts = {**core.task_state, **(task_state or {}),
          "fresh": torch.ones(core.num_worlds, dtype=torch.bool, device=core.device)}
    ev = task.evaluate(core.sim, ts, core._neutral())
    core.task_state, core.obs = ev.state, ev.obs
    return ev.obs
