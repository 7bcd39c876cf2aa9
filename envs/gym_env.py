"""Gymnasium front ends: a native batched ``VectorEnv`` (B worlds = one batched simulation) and a
single-world ``Env`` view.

Arrays: by default observations, rewards, flags and ``info`` values are numpy arrays and actions
may be numpy or torch. With ``array_backend="torch"`` everything stays a torch tensor on the
environment's device, end to end (SAME_STEP's ``info["final_obs"]`` too: a ``[B, O]`` tensor
whose rows are valid where ``info["_final_obs"]``); the spaces are still numpy-typed Gymnasium
spaces describing shapes, dtypes and bounds. Use :mod:`rdpe_envs.wrappers` for statistics and
normalization on the torch backend.

Autoreset (``autoreset_mode``, Gymnasium 1.x semantics):

- ``NEXT_STEP`` (default): a step that ends an episode returns its last observation; the next
  ``step`` resets that world and steps it *not at all* (its action is ignored): it returns the
  reset observation, reward 0 and False flags, while the other worlds step normally.
- ``SAME_STEP``: the world is reset inside the step that ended it; the step returns the reset
  observation and puts the last one in ``info["final_obs"]`` (``info["final_info"]`` holds the
  last step's info).
- ``DISABLED``: nothing resets by itself; call ``reset(options={"reset_mask": mask})``. Stepping
  a world that ended and was not reset raises a ``RuntimeError`` (Gymnasium's ``SyncVectorEnv``
  refuses it too); on accelerators the check is deferred to the next synchronization.

``info`` at the top level describes the returned observation: for the worlds SAME_STEP reset, the
reset info (their last step's info is in ``info["final_info"]``, whose ``"_<key>"`` masks are
those worlds), as Gymnasium's vector envs do. Actions may be numpy arrays, torch tensors or
(nested) Python lists of numbers. ``step`` or ``reset`` after ``close()`` raises
``gymnasium.error.ClosedEnvironmentError``.

``info`` holds the task's metrics and ``"is_success"`` for every world, each with its
``"_<key>"`` mask (all True), as Gymnasium's vector envs do.
"""

from __future__ import annotations

from typing import Any, Literal, Sequence

import gymnasium as gym
import numpy as np
from gymnasium.error import ClosedEnvironmentError
import torch
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .core import EnvCore, Task
from .tasks import TASKS


def make_spaces(task: Task) -> tuple[gym.spaces.Box, gym.spaces.Box]:
    """The single-world observation and action spaces of a task (bounded boxes, float32)."""
    low, high = task.observation_bounds()
    obs = gym.spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (task.action_size,), np.float32)
    return obs, act


def make_task(task: str | Task, kwargs: dict) -> Task:
    """A task from a name (with its arguments) or a :class:`Task` instance (without)."""
    from .agent_tasks import AGENT_TASKS, Centralized  # noqa: PLC0415

    if isinstance(task, Task):
        if kwargs:
            raise ValueError("task: pass task arguments to the Task itself when giving a Task instance")
        return task
    if task in TASKS:
        return TASKS[task](**kwargs)
    if task in AGENT_TASKS:  # a multi-agent task under one centralized controller
        return Centralized(AGENT_TASKS[task](**kwargs))
    raise ValueError(f"task: unknown {task!r}; choose from {', '.join([*TASKS, *AGENT_TASKS])}")


def parse_autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    """An :class:`AutoresetMode` from itself, its value (``"NextStep"``) or its name in any case
    (``"next_step"``, ``"DISABLED"``)."""
    if isinstance(mode, AutoresetMode):
        return mode
    if isinstance(mode, str):
        key = mode.replace("_", "").replace("-", "").lower()
        for m in AutoresetMode:
            if key in (m.value.lower(), m.name.replace("_", "").lower()):
                return m
    raise ValueError(f"autoreset_mode: expected one of {[m.name for m in AutoresetMode]} (or their values "
                     f"{[m.value for m in AutoresetMode]}), got {mode!r}")


def _is_seed_list(seed: Any) -> bool:
    return isinstance(seed, (list, tuple, np.ndarray))


class ParticleVectorEnv(VectorEnv):
    """B worlds of a particle task as one Gymnasium vector environment.

    Args:
        task: a task name (see ``rdpe_envs.TASKS``; a multi-agent task name gives its centralized
            view) or a :class:`Task`.
        num_envs: B, worlds stepped together on ``device``.
        device: ``"cpu"`` or ``"cuda"``.
        seed: base seed; None (default) draws one from the operating system's entropy, so two
            unseeded environments differ (``reset(seed=...)`` reseeds).
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default), ``SAME_STEP`` or ``DISABLED`` (or
            their string values); see the module docstring.
        array_backend: ``"numpy"`` (default) or ``"torch"`` (tensors on ``device``).
        render_mode: None or ``"rgb_array"`` (``render()`` returns a tuple of frames, one per
            world, with the task's objects drawn).
        max_episode_steps: overrides the task's truncation horizon.
        world_offset: the global index of the first world when this env is one shard of a
            larger batch (one process per GPU; see :mod:`rdpe_envs.sharded`).
        sync_every: see :class:`~rdpe_envs.core.EnvCore`.
        **task_kwargs: the task's arguments (see its docstring).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        task: str | Task = "FlockSteer",
        num_envs: int = 1,
        *,
        device: str | torch.device = "cpu",
        seed: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        array_backend: Literal["numpy", "torch"] = "numpy",
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
        world_offset: int = 0,
        sync_every: int | None = None,
        **task_kwargs: Any,
    ) -> None:
        if max_episode_steps is not None:
            task_kwargs["max_episode_steps"] = max_episode_steps
        if array_backend not in ("numpy", "torch"):
            raise ValueError(f"array_backend: expected 'numpy' or 'torch', got {array_backend!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.autoreset_mode = parse_autoreset_mode(autoreset_mode)
        self.task = make_task(task, task_kwargs)
        self.core = EnvCore(self.task, num_envs, device, seed, sync_every=sync_every, world_offset=world_offset)
        self.num_envs = num_envs
        self.device = self.core.device
        self.array_backend = array_backend
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.single_observation_space, self.single_action_space = make_spaces(self.task)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._done = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self._stepped_finished = torch.zeros((), dtype=torch.bool, device=self.device)  # DISABLED misuse, deferred
        self._refuse_finished = True  # DISABLED: a finished world must be reset before it steps again

    # ------------------------------------------------------------------ arrays
    def _out(self, value: torch.Tensor):
        return value if self.array_backend == "torch" else value.detach().cpu().numpy()

    def _info(self, info: dict[str, torch.Tensor], mask: torch.Tensor | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {}
        every = torch.ones(self.num_envs, dtype=torch.bool, device=self.device) if mask is None else mask
        for key, value in info.items():
            if mask is not None:  # zero outside the mask, as Gymnasium's vector envs fill it
                value = torch.where(mask.reshape(-1, *([1] * (value.dim() - 1))), value, torch.zeros_like(value))
            out[key], out[f"_{key}"] = self._out(value), self._out(every)
        return out

    def _check_open(self, method: str) -> None:
        if self.closed:
            raise ClosedEnvironmentError(f"{method}: the environment was closed (close() was called)")

    def _check_not_finished(self) -> None:
        """DISABLED autoreset: refuse to step worlds that ended and were not reset (deferred on accelerators)."""
        if self.autoreset_mode != AutoresetMode.DISABLED or not self._refuse_finished:
            return
        if self.core.sync_free:
            self._stepped_finished = self._stepped_finished | self._done.any()
            if self.core._unchecked + 1 < self.core.sync_every:
                return
            bad, self._stepped_finished = bool(self._stepped_finished), torch.zeros_like(self._stepped_finished)
            if bad:
                raise RuntimeError("step: a world that ended (terminated or truncated) was stepped again without a "
                                   "reset within the last steps; with autoreset_mode DISABLED call "
                                   "reset(options={'reset_mask': mask}) first")
        elif bool(self._done.any()):
            worlds = self._done.nonzero().flatten().tolist()
            raise RuntimeError(f"step: worlds {worlds[:8]} ended (terminated or truncated) and were not reset; with "
                               "autoreset_mode DISABLED call reset(options={'reset_mask': mask}) first")

    def _action(self, action) -> torch.Tensor:
        if isinstance(action, (list, tuple)):
            try:
                action = np.asarray(action, dtype=np.float32)
            except (TypeError, ValueError) as err:
                raise TypeError(f"action: expected a (nested) list of numbers of shape {self.action_space.shape}, "
                                f"got a list that numpy cannot read as one ({err})") from None
        if isinstance(action, np.ndarray):
            if action.dtype.kind != "f":
                raise TypeError(f"action: expected a float array, got {action.dtype}")
            action = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        elif not isinstance(action, torch.Tensor):
            raise TypeError(f"action: expected a numpy array, torch tensor or list, got {type(action).__name__}")
        # with deferred checks the step itself drops non-finite entries (and raises later): no
        # second pass over the action here; without, the error is raised now, before the others
        return self.core.check_form(action) if self.core.deferred else self.core.check_action(action)

    def _mask(self, mask) -> torch.Tensor:
        mask = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask, device=self.device)
        if mask.dtype != torch.bool or mask.shape != (self.num_envs,):
            raise ValueError(f"reset_mask: expected a bool array of shape ({self.num_envs},), got {mask.dtype} {tuple(mask.shape)}")
        return mask

    # ------------------------------------------------------------------ api
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        """Reset every world, or those of ``options["reset_mask"]``.

        ``seed``: an int (world w starts as world w of an env built with that seed), a list of
        one int or None per world (world w starts the episode ``gym.make(id).reset(seed=seed[w])``
        starts, whatever its slot; None: its own chain), or None (each reset world takes the next
        seed of its own chain).
        """
        self._check_open("reset")
        if _is_seed_list(seed):
            seed = [None if s is None else int(s) for s in seed]
            super().reset(seed=None)
        else:
            super().reset(seed=seed)
        mask = None
        if options is not None and options.get("reset_mask") is not None:
            mask = self._mask(options["reset_mask"])  # read, not popped: wrappers inspect it after us
        obs = self.core.reset(mask, seed=seed)
        self._done = torch.zeros_like(self._done) if mask is None else self._done & ~mask
        return self._out(obs), self._info(self.core.info)

    def step(self, actions):
        self._check_open("step")
        action = self._action(actions)
        self._check_not_finished()
        core = self.core
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            obs, reward, terminated, truncated = core.step(action, restart=self._done)
        else:
            obs, reward, terminated, truncated = core.step(action)
        done = terminated | truncated
        info = self._info(core.info)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and (self.core.sync_free or bool(done.any())):
            last_info = core.info
            if self.array_backend == "torch":
                info["final_obs"] = obs
            else:
                final = obs.detach().cpu().numpy()
                final_obs = np.empty(self.num_envs, dtype=object)
                for i in np.flatnonzero(done.cpu().numpy()):
                    final_obs[i] = final[i]
                info["final_obs"] = final_obs
            obs = core.reset(done)
            info = {**self._info(core.info),  # the returned (reset) observation's info, as Gymnasium's
                    "final_obs": info["final_obs"], "_final_obs": self._out(done),
                    "final_info": self._info(last_info, done), "_final_info": self._out(done)}
        self._done = done
        return self._out(obs), self._out(reward), self._out(terminated), self._out(truncated), info

    def functional(self):
        """The pure, differentiable step of these worlds (see :mod:`rdpe_envs.functional`)."""
        return self.core.functional()

    def view(self, policy=None, **kw):
        """Watch the environment act live in the browser: ``policy`` maps the observation tensor
        ``[B, O]`` to actions ``[B, A]`` (None: random); see :func:`rdpe_torch.viewer.view_env`."""
        return self.core.view(policy, **kw)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        self._check_open("render")
        frames = self.core.render()
        return tuple(frame.cpu().numpy() for frame in frames)


class ParticleEnv(gym.Env):
    """One world of a particle task as a Gymnasium ``Env`` (numpy in, numpy out).

    Same arguments as :class:`ParticleVectorEnv`, without ``num_envs`` and autoreset; ``seed``
    None (default) draws fresh entropy, like ``reset()`` without a seed on a new Gymnasium env.

    The horizon is Gymnasium's: with ``max_episode_steps=None`` (default) the env never truncates
    by itself, and the ``TimeLimit`` that ``gym.make`` adds ends the episode (after the task's
    ``max_episode_steps``, the registered ``spec.max_episode_steps``, or
    ``gym.make(id, max_episode_steps=N)``'s N; ``TimeLimit(env.unwrapped, N)`` works as well).
    An int ``max_episode_steps`` makes the env truncate by itself after that many steps.
    Stepping after the episode ended continues the world (with a warning, once), as
    Gymnasium's classic-control envs do; call ``reset()``. ``close()`` releases nothing and
    stops nothing (a Gymnasium env may be closed and still copied into workers, as
    ``AsyncVectorEnv`` does with its probe env); the vector env refuses steps after ``close()``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, task: str | Task = "FlockSteer", *, device: str | torch.device = "cpu", seed: int | None = None,
                 render_mode: str | None = None, max_episode_steps: int | None = None, **task_kwargs: Any) -> None:
        self.vector = ParticleVectorEnv(task, 1, device=device, seed=seed, autoreset_mode=AutoresetMode.DISABLED,
                                        render_mode=render_mode, max_episode_steps=max_episode_steps, **task_kwargs)
        self.vector.core.truncate = max_episode_steps is not None
        self.vector._refuse_finished = False  # a single env warns instead (see the class docstring)
        self._warned_finished = False
        self.task = self.vector.task
        self.observation_space = self.vector.single_observation_space
        self.action_space = self.vector.single_action_space
        self.render_mode = render_mode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.vector.reset(seed=seed)
        return obs[0].copy(), self._one(info)

    @staticmethod
    def _one(info: dict) -> dict:
        return {k: (v[0].item() if hasattr(v[0], "item") else v[0]) for k, v in info.items() if not k.startswith("_")}

    def step(self, action):
        action = np.asarray(action, dtype=np.float32)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action: expected shape {self.action_space.shape}, got {action.shape}")
        if bool(self.vector._done[0]) and not self._warned_finished:
            self._warned_finished = True
            gym.logger.warn("step() called after this episode ended (terminated or truncated); the world goes on, "
                            "but call reset() to start a new episode")
        obs, reward, terminated, truncated, info = self.vector.step(action[None])
        return obs[0].copy(), float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._one(info)

    def view(self, policy=None, **kw):
        """Watch the environment act live in the browser: ``policy`` maps the observation tensor
        ``[B, O]`` to actions ``[B, A]`` (None: random); see :func:`rdpe_torch.viewer.view_env`."""
        return self.vector.core.view(policy, **kw)

    def render(self):
        frames = self.vector.render()
        return None if frames is None else frames[0]
