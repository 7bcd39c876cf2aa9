"""The batched environment core shared by the Gymnasium, SB3 and TorchRL front ends.

A :class:`Task` says how a scene is built, how an action ``[B, A]`` reaches the simulation
(through :class:`rdpe_torch.Input` slots, by name: never by sharing tensors, so pickling and
``Simulation.to()`` keep the link), what is observed, rewarded and terminated, and what a render
shows. The :class:`EnvCore` runs B worlds of one :class:`rdpe_torch.Simulation` on one device,
all in torch:

- ``reset(mask)`` restarts only the masked worlds, each reproducibly from its own seed chain;
- ``step(action, restart=None)`` acts and advances every world; the worlds in ``restart`` are
  then reset and *not stepped* (what Gymnasium's NEXT_STEP autoreset needs: their action is
  ignored, their observation is the reset one, reward 0, flags False), with no host
  synchronization on accelerators.

Task state (a goal, a shepherd, a previous potential) is a dict of tensors with the world as the
first dimension; the core merges it by world masks, so a task never handles partial resets.
Nothing here imports gymnasium or torchrl.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from rdpe_torch import ParticleState, Simulation
from rdpe_torch import random as rnd
from rdpe_torch.constants import constant
from rdpe_torch.pairwise.fused import triton_available

TaskState = dict[str, Tensor]


class Evaluation(NamedTuple):
    """What a task reports for every world after a step (or a reset).

    Attributes:
        obs: ``[B, O]`` float32 observations (inside the task's bounds); ``[B, M, O]`` for M agents.
        reward: ``[B]`` rewards of the step that led here; ``[B, M]`` for M agents.
        terminated: ``[B]`` bool, the episode ended (success or failure), not by time.
        success: ``[B]`` bool, the task's success criterion holds now (``info["is_success"]``).
        metrics: ``[B]`` tensors by name (the task's measurements, reported in ``info``).
        state: the task state after this evaluation.
    """

    obs: Tensor
    reward: Tensor
    terminated: Tensor
    success: Tensor
    metrics: dict[str, Tensor]
    state: TaskState


@dataclass
class Shape:
    """A task object drawn over the particles in a render (2D scenes; 3D draws its center).

    Attributes:
        center: ``[B, D]`` scene coordinates.
        radius: scene units (a number or ``[B]``).
        color: RGB.
        filled: a disc (True) or a ring (False).
    """

    center: Tensor
    radius: float | Tensor
    color: tuple[int, int, int]
    filled: bool = False


def _rows(mask: Tensor, like: Tensor) -> Tensor:
    """A world mask ``[B]`` shaped to broadcast against ``like`` ``[B, ...]``."""
    return mask.reshape(-1, *([1] * (like.dim() - 1)))


def merge_state(mask: Tensor, new: TaskState, old: TaskState) -> TaskState:
    """``new`` in the worlds of ``mask`` (bool ``[B]``), ``old`` elsewhere; keys of both."""
    out = dict(old)
    for key, value in new.items():
        if key in old:
            out[key] = torch.where(_rows(mask, value), value, old[key])
        else:
            out[key] = value
    return out


def world_uniform(state: ParticleState, name: str, shape: tuple[int, ...], counter: int | Tensor = -1) -> Tensor:
    """``[B, *shape]`` uniform numbers in [0, 1) drawn from each world's own episode seed (so a
    world's draws depend only on its seed, not on the batch); ``counter`` separates draws of one
    episode (e.g. the k-th goal), ``name`` separates tasks' streams. Float32."""
    return seed_uniform(state.seed, name, shape, counter)


def seed_uniform(seed: Tensor, name: str, shape: tuple[int, ...], counter: int | Tensor = -1) -> Tensor:
    """:func:`world_uniform` from the worlds' episode seeds ``seed`` ``[B]`` (``ParticleState.seed``)."""
    if isinstance(counter, int):
        counter = torch.full_like(seed, counter)
    return rnd.uniform(seed, counter, rnd.stream_id(name), shape)


@dataclass
class Task:
    """A task on batched particle worlds. Subclasses implement :meth:`build`,
    :meth:`observation_bounds`, :meth:`initial`, :meth:`act` and :meth:`evaluate`, and may
    implement :meth:`shapes` (what a render draws) and :meth:`scripted` (a hand-written policy).

    Actions lie in ``[-1, 1]`` per component and are mapped affinely onto
    ``[action_low, action_high]`` (clipped) before :meth:`act` sees them as ``params``.

    Attributes:
        num_particles: N, particles per world.
        dim: D, 2 (or 3 where a task supports it).
        max_episode_steps: episodes are truncated after this many steps.
        sim_steps: simulation steps per environment step.
        neighbor_method: the simulation's pair backend (see :class:`rdpe_torch.Simulation`).
        action_low, action_high, action_names: set by each task.
    """

    num_particles: int = 64
    dim: int = 2
    max_episode_steps: int = 200
    sim_steps: int = 1
    neighbor_method: str = "auto"
    action_low: tuple[float, ...] = field(default=(), init=False)
    action_high: tuple[float, ...] = field(default=(), init=False)
    action_names: tuple[str, ...] = field(default=(), init=False)

    def check(self) -> None:
        """Validate the task's arguments (clear errors that name the argument)."""
        for name in ("num_particles", "max_episode_steps", "sim_steps"):
            value = getattr(self, name)
            low = 0 if name == "num_particles" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name}: expected an int >= {low}, got {value!r}")
        if self.dim not in self.dims:
            raise ValueError(f"dim: {type(self).__name__} supports dim in {self.dims}, got {self.dim!r}")

    dims: tuple[int, ...] = field(default=(2,), init=False, repr=False)

    # ------------------------------------------------------------------ to implement
    def build(self, num_worlds: int, device: torch.device, seed: int, world_offset: int = 0) -> Simulation:
        """The batched scene; pass ``seed`` and ``world_offset`` on to :class:`Simulation` so that
        a shard of worlds reproduces the same worlds of one batch."""
        raise NotImplementedError

    def observation_bounds(self) -> tuple[list[float], list[float]]:
        """Per-entry lower and upper bounds of the observation (every observation lies within)."""
        raise NotImplementedError

    def initial(self, sim: Simulation) -> tuple[TaskState, ParticleState | None]:
        """The task state of a fresh episode in *every* world (drawn from each world's seed with
        :func:`world_uniform`), and optionally a changed particle state (e.g. a flock moved to
        its start); the core keeps both only for the worlds being reset."""
        return {}, None

    def act(self, sim: Simulation, ts: TaskState, params: Tensor) -> TaskState:
        """Apply the rule parameters ``params`` ``[B, A]`` (already mapped and clipped): set the
        simulation's inputs (``sim.set_inputs(check=False, ...)``) and return the task state."""
        raise NotImplementedError

    def evaluate(self, sim: Simulation, ts: TaskState, params: Tensor) -> Evaluation:
        """Observe, reward and judge every world after a step (``params``: the step's action)."""
        raise NotImplementedError

    def shapes(self, sim: Simulation, ts: TaskState) -> list[Shape]:
        """Task objects to draw over the particles (goals, shepherds, landmarks)."""
        return []

    def scripted(self, sim: Simulation, ts: TaskState) -> Tensor:
        """A hand-written policy's actions ``[B, A]`` in ``[-1, 1]`` (for baselines); it may read
        the full state."""
        raise NotImplementedError(f"{type(self).__name__} has no scripted policy")

    # ------------------------------------------------------------------ derived
    @property
    def observation_size(self) -> int:
        return len(self.observation_bounds()[0])

    @property
    def action_size(self) -> int:
        return len(self.action_low)

    @property
    def action_shape(self) -> tuple[int, ...]:
        """The action of one world: ``(A,)``; ``(M, A)`` for M agents (see :mod:`rdpe_envs.agent_tasks`)."""
        return (self.action_size,)

    def to_params(self, action: Tensor) -> Tensor:
        """The rule parameters ``[B, A]`` an action in ``[-1, 1]`` stands for (clipped into range)."""
        low = constant(tuple(self.action_low), action.dtype, action.device)  # cached: no copy inside a graph
        high = constant(tuple(self.action_high), action.dtype, action.device)
        return low + (action.clamp(-1, 1) + 1) * 0.5 * (high - low)


def own_seeds(seeds: Sequence[int | None], current: Tensor) -> Tensor:
    """World seeds ``[B]`` (int64, as ``ParticleState.seed``) for per-world episode seeds: an int
    ``s`` gives the seed world 0 of an environment built with ``s`` has (so the episode depends on
    ``s`` alone, not on the slot); None gives the next seed of that world's chain (``current``)."""
    chain = rnd.next_seeds(current)
    given = [(w, s) for w, s in enumerate(seeds) if s is not None]
    if not given:
        return chain
    index = torch.tensor([w for w, _ in given], dtype=torch.int64, device=current.device)
    values = torch.cat([rnd.derive_seeds(int(s), 1, current.device) for _, s in given])
    return chain.index_copy(0, index, values)


def fresh_seed() -> int:
    """A seed from the operating system's entropy (what an unseeded environment uses), 64 bits."""
    return int(np.random.SeedSequence().entropy) & ((1 << 64) - 1)


class EnvCore:
    """B worlds of one task on one device (all tensors; no host synchronization in ``step`` on
    accelerators).

    Args:
        task: the :class:`Task`.
        num_worlds: B.
        device: where the worlds live.
        seed: the base seed (world w's first episode derives from it); None draws one from the
            operating system's entropy (so unseeded environments differ).
        world_offset: the global index of the first world, when these worlds are one shard of
            a larger batch (:mod:`rdpe_envs.sharded`).
        cuda_graph: capture the step in a CUDA graph (one launch per env step; needs deferred
            checks; on the CPU the same passes run uncaptured). None (the default): on CUDA with
            deferred checks, off elsewhere. Checked bitwise against the eager step on an H200
            (``tests/test_cuda.py``: FlockSteer, Herding, EpidemicContainment, Flocking with
            resets inside; 4.8x the eager env-steps/s at 4096 x 64) and on the CPU for every
            task. A step that cannot be captured warns once, leaves the state as it was and
            runs eagerly. On CUDA with Triton the simulation's spawn is compiled
            (``Simulation.compile = "spawn"``), captured or not: a step with restarts runs a reset's
            draws, fused instead of a kernel per operation.
        compile_step: with the captured step (``cuda_graph``) of a compiled simulation (the
            VMAS-like tasks on CUDA), run the whole pass the graph captures through
            ``torch.compile`` as one function: the env core's action check and bookkeeping and the
            copies into the graph's buffers fused into the step's kernels (H100, 4,096 worlds:
            navigation 46.1M env-steps/s, 35.7M without it, in two device calls, the first on a
            pass since mended). Off by default: the mended pass is checked against the eager step
            on the CPU with torch 2.11 and 2.13 (``tests/test_vmas_tasks.py``), not yet on a card.
        sync_every: env steps between host synchronizations (default 1 on the CPU, 32 on
            accelerators). In between, steps run with deferred checks: a neighbor-list overflow is
            detected at the next synchronization, the capacity grows, and the overflow is
            reported (a warning and ``overflowed_steps``) since the steps before cannot be
            redone; a non-finite state raises :class:`rdpe_torch.NonFiniteStateError`, a
            non-finite action a ``ValueError`` (such actions are replaced by 0 until then).
            Neighbor capacity gets 2x headroom in this mode so that overflows stay rare.

    Attributes:
        task_state: the task's tensors by name (``[B, ...]``).
        episode_step: ``[B]`` int64 steps taken in the current episode.
        truncate: True (default): a step reports ``truncated`` once ``episode_step`` reaches the
            task's ``max_episode_steps``; False: never (the horizon belongs to a wrapper, as
            Gymnasium's ``TimeLimit`` for :class:`~rdpe_envs.gym_env.ParticleEnv`).
        obs, info: the latest observation ``[B, O]`` and info (metrics ``[B]`` by name, and
            ``"is_success"``).
    """

    def __init__(self, task: Task, num_worlds: int, device: torch.device | str = "cpu", seed: int | None = 0,
                 sync_every: int | None = None, world_offset: int = 0, cuda_graph: bool | None = None,
                 compile_step: bool = False) -> None:
        if isinstance(num_worlds, bool) or not (isinstance(num_worlds, int) and num_worlds >= 1):
            raise ValueError(f"num_envs: expected a positive int, got {num_worlds!r}")
        if not isinstance(task, Task):
            raise TypeError(f"task: expected a Task, got {type(task).__name__}")
        task.check()
        self.task = task
        self.seed = fresh_seed() if seed is None else seed
        rnd.check_seed(self.seed)
        self.sim = task.build(num_worlds, torch.device(device), self.seed, world_offset)
        self.device = self.sim.device  # normalized ("cuda" -> "cuda:0"), as tensors report it
        if self.device.type == "cuda" and not self.sim.compile and triton_available():
            self.sim.compile = "spawn"
            self.sim.reset(seed=self.seed)  # every world's start from the compiled spawn, as its resets
        self.num_worlds = num_worlds
        self.world_offset = world_offset
        self.sync_every = sync_every or (1 if self.device.type == "cpu" else 32)
        if isinstance(self.sync_every, bool) or not (isinstance(self.sync_every, int) and self.sync_every >= 1):
            raise ValueError(f"sync_every: expected a positive int, got {sync_every!r}")
        self.deferred = self.sync_every > 1
        # accelerators: never read a tensor on the host inside step (the CPU may, to skip work)
        self.sync_free = self.device.type != "cpu"
        if self.deferred and self.sim.search is not None:
            self.sim.search.slack = 2.0
        if not isinstance(compile_step, bool):
            raise TypeError(f"compile_step: expected a bool, got {type(compile_step).__name__}")
        self.compile_step = compile_step
        self.cuda_graph = (self.device.type == "cuda" and self.deferred) if cuda_graph is None else bool(cuda_graph)
        if self.cuda_graph and not self.deferred:
            raise ValueError("cuda_graph: a captured step cannot check on the host; use sync_every > 1")
        self.graphed = None
        self.overflowed_steps = 0
        self._unchecked = 0
        self._bad_action = torch.zeros((), dtype=torch.bool, device=self.device)
        self.episode_step = torch.zeros(num_worlds, dtype=torch.int64, device=self.device)
        self.truncate = True
        self.task_state: TaskState = {}
        everything = torch.ones(num_worlds, dtype=torch.bool, device=self.device)
        self._start(everything)
        ev = task.evaluate(self.sim, self.task_state, self._neutral())
        self.task_state = ev.state
        self.obs, self.info = ev.obs, self._info(ev)

    # ------------------------------------------------------------------ helpers
    @property
    def action_size(self) -> int:
        return self.task.action_size

    @property
    def _host_free(self) -> bool:
        """No host read of a tensor now: on accelerators (``sync_free``) and while the step is being
        compiled (a read would break its graph)."""
        return self.sync_free or torch.compiler.is_compiling()

    def _neutral(self) -> Tensor:
        return self.task.to_params(torch.zeros(self.num_worlds, *self.task.action_shape, device=self.device))

    def _info(self, ev: Evaluation) -> dict[str, Tensor]:
        return {**ev.metrics, "is_success": ev.success}

    def check_action(self, action: Tensor) -> Tensor:
        """Validate an action batch ``[B, A]`` (``[B, M, A]`` for agents): type, shape, dtype, device, finiteness."""
        return self._finite(self.check_form(action))

    def check_form(self, action: Tensor) -> Tensor:
        """:meth:`check_action` without the finiteness check (no device operation): type, shape, dtype, device."""
        shape = (self.num_worlds, *self.task.action_shape)
        if not isinstance(action, Tensor):
            raise TypeError(f"action: expected a tensor or array of shape {shape}, got {type(action).__name__}")
        if tuple(action.shape) != shape:
            raise ValueError(f"action: expected shape {shape}, got {tuple(action.shape)}")
        if not action.is_floating_point():
            raise TypeError(f"action: expected a float tensor, got {action.dtype}")
        if action.device != self.device:
            raise ValueError(f"action: on {action.device}, but the environment runs on {self.device}")
        return action

    def _finite(self, action: Tensor) -> Tensor:
        """``action`` as float32, checked finite: with deferred checks its non-finite entries are
        replaced by 0 and remembered (raised at the next synchronization), else raised now."""
        action = action.to(torch.float32)
        if self.deferred:
            return self._dropping_non_finite(action)
        finite = torch.isfinite(action)
        if not bool(finite.all()):
            worlds = (~finite).reshape(self.num_worlds, -1).any(1).nonzero().flatten().tolist()
            raise ValueError(f"action: expected finite values in [-1, 1], got NaN or inf in worlds {worlds[:8]}")
        return action

    def _dropping_non_finite(self, action: Tensor) -> Tensor:
        """``action`` with non-finite entries replaced by 0, remembered in ``_bad_action`` (in place,
        so that a captured step updates the core's flag)."""
        finite = torch.isfinite(action)
        self._bad_action.logical_or_(~finite.all())
        return torch.where(finite, action, 0.0)

    def _start(self, mask: Tensor) -> None:
        """New episodes' task state (and particle placement) in the worlds of ``mask``."""
        fresh, state = self.task.initial(self.sim)
        self.task_state = merge_state(mask, fresh, self.task_state) if self.task_state else fresh
        if state is not None:
            merged = self.sim.state.where(mask, state)
            if self._host_free:  # set_state checks finiteness on the host; the task's placement is finite by design
                self.sim.state = merged
            else:
                self.sim.set_state(merged)
        self.episode_step = torch.where(mask, 0, self.episode_step)

    # ------------------------------------------------------------------ api
    def reset(self, mask: Tensor | None = None, seed: int | Sequence[int | None] | None = None) -> Tensor:
        """Restart the worlds in ``mask`` (all if None); returns the observation of every world.

        ``seed``: None (each reset world moves on to the next seed of its own chain), an int (the
        reset worlds start as in a new environment with that seed: world w as its world w), or
        one entry per world: an int ``s`` (world w starts the episode of ``s`` alone, the one
        ``gym.make(id).reset(seed=s)`` gives, whatever w and the other entries are; so
        ``seed=[7, 7, 7]`` gives three identical worlds), or None (its own chain).
        """
        b = self.num_worlds
        mask = torch.ones(b, dtype=torch.bool, device=self.device) if mask is None else mask.to(self.device)
        if seed is None or isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            self.sim.reset(mask, seed=None if seed is None else int(seed))
        else:
            seeds = list(seed)
            if len(seeds) != b:
                raise ValueError(f"seed: expected an int, None or {b} seeds (one per world), got {len(seeds)}")
            for w, s in enumerate(seeds):
                if s is not None:
                    rnd.check_seed(s, f"seed[{w}]")
            self.sim.reset(mask, world_seeds=own_seeds(seeds, self.sim.state.seed))
        self._start(mask)
        ev = self.task.evaluate(self.sim, self.task_state, self._neutral())
        self.task_state = merge_state(mask, ev.state, self.task_state)
        self.obs = torch.where(_rows(mask, ev.obs), ev.obs, self.obs)
        self.info = {k: torch.where(_rows(mask, v), v, self.info[k]) for k, v in self._info(ev).items()}
        return self.obs

    def step(self, action: Tensor, restart: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Act and advance every world; returns (obs, reward, terminated, truncated), ``[B, O]`` / ``[B]``.

        ``restart`` (bool ``[B]``): worlds that ended on the previous step. They are reset after
        the simulation step instead of stepped (their action is ignored): their observation is
        the reset one, their reward 0 and their flags False. The others step normally. No host
        synchronization on accelerators (``sync_free``; on the CPU a restart with no world in it is
        skipped).
        """
        action = self.check_form(action)
        if self.cuda_graph and self.graphed is None:
            self.graphed = self._capture()
        if self.graphed is not None:  # its pass drops (and remembers) non-finite entries on the device
            out = self.graphed.step(action, restart)
        else:
            out = self._advance(self._finite(action), restart)
        self._unchecked += 1
        if self.deferred and self._unchecked >= self.sync_every:
            self.synchronize()
        return out

    def _advance(self, action: Tensor, restart: Tensor | None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """The device part of :meth:`step` (a checked action; no counters, no synchronization):
        what :class:`~rdpe_envs.graphed.GraphedEnvStep` captures."""
        task = self.task
        params = task.to_params(action)
        self.task_state = {**self.task_state, **task.act(self.sim, self.task_state, params.to(self.sim.scene.dtype))}
        for _ in range(task.sim_steps):
            self.sim.step(check=not self.deferred)
        self.episode_step = self.episode_step + 1
        if restart is not None and (self._host_free or bool(restart.any())):
            self.sim.reset(restart)
            self._start(restart)
            # the reset worlds are observed as after a manual reset: with the neutral action
            params = torch.where(_rows(restart, params), self._neutral().to(params.dtype), params)
        else:
            restart = None
        ev = task.evaluate(self.sim, self.task_state, params)
        self.task_state = ev.state
        reward, terminated = ev.reward.to(torch.float32), ev.terminated
        truncated = (self.episode_step >= task.max_episode_steps) & ~terminated
        if not self.truncate:
            truncated = torch.zeros_like(truncated)
        if restart is not None:
            reward = torch.where(_rows(restart, reward), 0.0, reward)
            terminated, truncated = terminated & ~restart, truncated & ~restart
        self.obs, self.info = ev.obs, self._info(ev)
        return ev.obs, reward, terminated, truncated

    def functional(self):
        """The pure, differentiable step of these worlds' task:
        :class:`~rdpe_envs.functional.FunctionalEnv` (``step(state, action) -> (state, obs,
        reward, done)``, gradients through the dynamics; this core is read, never changed)."""
        from .functional import FunctionalEnv  # noqa: PLC0415

        return FunctionalEnv(self)

    def _capture(self):
        """The step as a CUDA graph, or None (with a warning, once) where it cannot be captured."""
        from .graphed import GraphedEnvStep  # noqa: PLC0415

        try:
            return GraphedEnvStep(self)
        except Exception as err:  # a host synchronization or an uncapturable op inside the step
            self.cuda_graph = False
            warnings.warn(f"the environment step could not be captured in a CUDA graph ({type(err).__name__}: "
                          f"{str(err)[:200]}); stepping eagerly", RuntimeWarning, stacklevel=3)
            return None

    def synchronize(self) -> None:
        """Resolve the deferred checks of the steps since the last synchronization."""
        if self.graphed is not None:
            self.graphed.hand_over_flags()
        capacity = self.sim.search.capacity if self.sim.search is not None else None
        overflowed, nonfinite = self.sim.resolve_deferred()
        if self.graphed is not None and self.sim.search is not None and self.sim.search.capacity != capacity:
            self.graphed = None  # the lists grew: the next step captures a new graph
        steps, self._unchecked = self._unchecked, 0
        if bool(self._bad_action):
            self._bad_action.zero_()  # in place: a captured step writes this tensor
            raise ValueError(f"action: expected finite values in [-1, 1], got NaN or inf within the last {steps} "
                             "environment steps (replaced by 0 in those steps)")
        if nonfinite:
            from rdpe_torch import NonFiniteStateError  # noqa: PLC0415

            raise NonFiniteStateError(f"non-finite positions or velocities in the last {steps} environment steps")
        if overflowed:
            self.overflowed_steps += steps
            warnings.warn(
                f"neighbor lists overflowed within the last {steps} environment steps (those steps saw incomplete "
                f"neighbor lists); capacity grown to {self.sim.search.capacity}. Pass sync_every=1 to check every step.",
                RuntimeWarning, stacklevel=3)

    def view(self, policy=None, **kw):
        """Watch the environment act live in the browser (the ``view`` extra): ``policy(obs) ->
        action`` or uniform random actions; see :func:`rdpe_torch.viewer.view_env`."""
        from rdpe_torch.viewer import view_env  # noqa: PLC0415

        return view_env(self, policy, **kw)

    def render(self, worlds: Sequence[int] | None = None, size: int = 256, agent_radius: float | None = None) -> Tensor:
        """``[B', H, W, 3]`` uint8 frames of the chosen worlds (all if None), task objects drawn.

        Multi-agent tasks draw agent ``i`` as a disc of ``agent_radius`` pixels (default
        ``max(2.5, size / 80)``) in palette colour ``i mod 10`` (bright on the dark background);
        their goals take their agent's colour."""
        from rdpe_torch.render import Renderer  # noqa: PLC0415

        from .drawing import draw_shapes  # noqa: PLC0415

        agents = getattr(self.task, "num_agents", None) is not None
        if agent_radius is not None and not agent_radius > 0:
            raise ValueError(f"agent_radius: expected a positive number of pixels, got {agent_radius!r}")
        radius = (agent_radius or max(2.5, size / 80)) if agents else None
        key = (size, radius)
        if getattr(self, "_renderer", None) is None or getattr(self, "_renderer_key", None) != key:
            # a fixed speed scale (top speeds are ~1 unit/s): colors do not change with the other worlds or frames
            extra = {"color_by": "index", "radius": radius} if agents else {}
            self._renderer = Renderer.for_scene(self.sim, size=(size, size), value_range=(0.0, 1.0), **extra)
            self._renderer_key = key
        frames = self._renderer(self.sim.state, worlds)
        shapes = self.task.shapes(self.sim, self.task_state)
        if worlds is not None:
            index = torch.as_tensor(list(worlds), device=self.device)
            shapes = [Shape(s.center[index], s.radius[index] if isinstance(s.radius, Tensor) and s.radius.dim() else s.radius,
                            s.color, s.filled) for s in shapes]
        return draw_shapes(frames, self._renderer, shapes)

    def __getstate__(self):
        state = dict(self.__dict__)
        state.pop("_renderer", None)
        state["graphed"] = None  # captured again after unpickling
        return state
