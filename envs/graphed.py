"""An environment step captured in a CUDA graph: one launch per env step instead of hundreds.

:class:`GraphedEnvStep` runs :meth:`EnvCore._advance <rdpe_envs.core.EnvCore._advance>` (act,
simulate, restart the ended worlds, observe, reward) on static buffers. Every tensor the step
reads and replaces (the particle state, the simulation's inputs and diagnostics, Verlet's carried
acceleration, the task state, the episode counters) has a static copy; after each pass the new
values are copied into them and the core's references point at them again, so a replay reads
what the previous one wrote. The simulation's deferred flags
(overflow, capacity needed, non-finite state, radius) are accumulated in place and handed to the
simulation at the core's next synchronization.

Two graphs at most: the step with restarts (the reset path runs every step, masked, since the
host cannot know without a synchronization whether a world restarts) and, at the first step
called without them (``restart=None``), the step without the reset path.

Per step the host only refreshes the statics where the core replaced a tensor, copies the action in,
replays, and copies the outputs out (:class:`Outbox`: one clone per dtype); the action's finiteness
check runs in the graph. With ``EnvCore(compile_step=True)`` each pass is one compiled function.

On the CPU (no graphs) the same passes run eagerly: the tests check them against the plain step,
bitwise. A step that cannot be captured raises at construction; the core then steps eagerly.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from rdpe_torch.compiled import compiled_once
from rdpe_torch.graphs import capture
from rdpe_torch.step_flags import FlagTotals
from rdpe_torch.state import flatten_state, unflatten_state

if TYPE_CHECKING:
    from .core import EnvCore


class Outbox:
    """A pass's outputs (obs, reward, terminated, truncated) and info, where the next replay
    overwrites them (one per graph, written at every replay); :meth:`copies` copies them out in
    one clone per dtype instead of one per tensor.

    Everything but the observation is packed, inside the pass (so inside the graph), into one
    buffer per dtype (no reinterpreting views between dtypes: Inductor cannot lower a bool's). The
    observation keeps a clone of its own: a caller that keeps only rewards or flags does not keep
    the observations alive with them.
    """

    def __init__(self, outputs: tuple[Tensor, ...], info: dict[str, Tensor]) -> None:
        self.names = list(info)
        small = [*outputs[1:], *info.values()]
        self.forms = [(t.dtype, t.shape) for t in small]
        self.groups = [(dtype, [i for i, t in enumerate(small) if t.dtype == dtype])
                       for dtype in dict.fromkeys(t.dtype for t in small)]
        self.sizes = [[small[i].numel() for i in members] for _, members in self.groups]
        self.packed = [torch.empty(sum(sizes), dtype=dtype, device=outputs[0].device)
                       for (dtype, _), sizes in zip(self.groups, self.sizes)]
        self.obs = outputs[0]

    def fits(self, outputs: tuple[Tensor, ...], info: dict[str, Tensor]) -> bool:
        return list(info) == self.names and [(t.dtype, t.shape) for t in (*outputs[1:], *info.values())] == self.forms

    def pack(self, outputs: tuple[Tensor, ...], info: dict[str, Tensor]) -> None:
        """Write a pass's outputs into the buffers (the observation is kept by reference)."""
        small = [*outputs[1:], *info.values()]
        for (_, members), packed in zip(self.groups, self.packed):
            torch.cat([small[i].reshape(-1) for i in members], out=packed)
        self.obs = outputs[0]

    def copies(self) -> tuple[tuple[Tensor, Tensor, Tensor, Tensor], dict[str, Tensor]]:
        """(outputs, info) as new tensors (views of one fresh buffer per dtype, but the observation)."""
        small: list = [None] * len(self.forms)
        for (_, members), sizes, packed in zip(self.groups, self.sizes, self.packed):
            for i, part in zip(members, torch.split_with_sizes(packed.clone(), sizes)):
                shape = self.forms[i][1]
                small[i] = part if len(shape) == 1 else part.view(shape)
        outputs = (self.obs.clone(), *small[:3])
        return outputs, dict(zip(self.names, small[3:]))  # type: ignore[return-value]


class GraphedEnvStep:
    """``core``'s step on static buffers, captured in a CUDA graph where the core lives on CUDA
    (``capture=False``: its eager twin there too, the reference the tests hold the graph to).

    Attributes:
        action, restart: the static inputs (``[B, ...]`` float32, ``[B]`` bool).
        flags: the simulation's step flags since the last hand-over, added up.
    """

    def __init__(self, core: "EnvCore", warmup: int = 2, capture: bool = True) -> None:
        self.core = core
        device = core.device
        b = core.num_worlds
        self.action = torch.zeros(b, *core.task.action_shape, dtype=torch.float32, device=device)
        self.restart = torch.zeros(b, dtype=torch.bool, device=device)
        self.flags = FlagTotals(device, core.sim.scene.dtype, reports=False)  # reports: the diagnostics
        self._static: dict[str, Tensor] = {}
        self._outboxes: dict[bool, Outbox] = {}  # by with_restart: each graph writes its own, as the twin does
        self._compiled: dict = {}  # the compiled pass (rdpe_torch.compiled.compiled_once)
        self.compiles = bool(core.compile_step) and core.sim.compile is True
        """Whether each pass runs compiled as one function (``EnvCore(compile_step=True)`` on a
        compiled simulation)."""
        self._adopt()
        self.graph = None
        self.plain = None
        """The graph of a step without restarts (``step(action, None)``: no reset path), captured
        at its first use; False where that capture failed (the graph with restarts then runs,
        with none)."""
        self._warmup = warmup
        if device.type == "cuda" and capture:
            self.graph = self._captured(with_restart=True)
        else:  # the eager twin
            self._settle(with_restart=True)
        self.flags.clear()

    def _captured(self, with_restart: bool):
        """The graph of one pass (it writes the kind's outbox); the data left as the core had it."""
        saved = self._snapshot()
        try:
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):  # kernel compilation, cached constants, allocator pools
                for _ in range(self._warmup):
                    self._pass(with_restart=with_restart)
            torch.cuda.current_stream().wait_stream(side)
            self._restore(saved)
            # a compiled pass compiles in the warm-up: one compiled under capture would be another
            # graph than the twin's (and cannot make its constants), so there it is an error
            stance = "fail_on_recompile" if self.compiles else "default"
            with torch.compiler.set_stance(stance):
                return capture(lambda: self._pass(with_restart=with_restart))
        finally:  # warm-up and capture (also a failed one) leave the data as the core had it
            self._restore(saved)

    def _capture_plain(self):
        """:attr:`plain`, captured now (the flags so far handed over first, the simulation's
        deferred checks kept)."""
        self.hand_over_flags()
        deferred = list(self.core.sim.deferred)
        try:
            return self._captured(with_restart=False)
        except Exception as err:  # noqa: BLE001 - the graph with restarts still serves
            warnings.warn(f"the environment step without restarts could not be captured ({type(err).__name__}: "
                          f"{str(err)[:200]}); it runs the graph with restarts", RuntimeWarning, stacklevel=4)
            return False
        finally:
            self.core.sim.deferred[:] = deferred
            self.flags.clear()

    # ------------------------------------------------------------------ the mutable tensors
    def _current(self) -> dict[str, Tensor]:
        """Every tensor a step reads and replaces, by a flat name (what the statics mirror)."""
        core, sim = self.core, self.core.sim
        out = {f"state.{k}": v for k, v in sim.state.tensors().items()}
        out.update({f"inputs.{k}": v for k, v in sim.inputs.items()})
        out.update({f"diagnostics.{k}": v for k, v in sim.diagnostics.items()})
        out.update({f"task.{k}": v for k, v in core.task_state.items()})
        out["episode_step"] = core.episode_step
        if sim.carried_acceleration is not None:
            out["carry.accel"] = sim.carried_acceleration
        return out

    def _adopt(self) -> None:
        """Statics that mirror the core's current tensors (copies of them), and the core pointed at them."""
        leaves, spec = flatten_state(self.core.sim.state)
        self._state = unflatten_state([t.clone() for t in leaves], spec)  # built once: no validation per step
        self._static = {f"state.{k}": v for k, v in self._state.tensors().items()}
        self._static.update({name: value.clone() for name, value in self._current().items()
                             if not name.startswith("state.")})
        self._point_core_at_statics()

    def _point_core_at_statics(self) -> None:
        core, sim, st = self.core, self.core.sim, self._static
        sim.state = self._state
        sim.inputs = {k[7:]: v for k, v in st.items() if k.startswith("inputs.")}
        sim.diagnostics = {k[12:]: v for k, v in st.items() if k.startswith("diagnostics.")}
        core.task_state = {k[5:]: v for k, v in st.items() if k.startswith("task.")}
        core.episode_step = st["episode_step"]
        if "carry.accel" in st:
            sim.carried_acceleration = st["carry.accel"]

    def _copy_in(self, new: dict[str, Tensor], grow: bool = False) -> None:
        """``new`` tensors into the statics (``grow``: keys the statics lack are added, as a
        first step adds a rule's diagnostics); the core pointed at the statics again."""
        if new.keys() != self._static.keys():
            added, lost = set(new) - set(self._static), set(self._static) - set(new)
            if lost or not grow or any(not k.startswith("diagnostics.") for k in added):
                raise RuntimeError(f"the step changed which tensors it keeps ({sorted(added | lost)}); it cannot be "
                                   "replayed from static buffers")
            self._static.update({k: torch.zeros_like(new[k]) for k in added})
        for name, value in new.items():
            static = self._static[name]
            if value is not static:
                static.copy_(value)
        self._point_core_at_statics()

    def _load(self) -> None:
        """Bring the statics up to date where the core replaced a tensor outside the graph (a
        reset, new inputs)."""
        current = self._current()
        if any(current.get(k) is not v for k, v in self._static.items()) or current.keys() != self._static.keys():
            self._copy_in(current)

    def _snapshot(self) -> dict[str, Tensor]:
        saved = {name: value.clone() for name, value in self._static.items()}
        saved["bad_action"] = self.core._bad_action.clone()  # a warm-up pass must not flag an action again
        return saved

    def _restore(self, saved: dict[str, Tensor]) -> None:
        self.core._bad_action.copy_(saved["bad_action"])
        for name, value in self._static.items():
            if name in saved:
                value.copy_(saved[name])
            else:  # a diagnostic the first step added: it starts at zero
                value.zero_()
        self._point_core_at_statics()
        self.core.sim.deferred.clear()

    # ------------------------------------------------------------------ one pass
    def _pass(self, with_restart: bool = True) -> Outbox:
        """One step on the statics. With :attr:`compiles` every pass runs compiled as one function
        (:meth:`_device_pass`): the env core's bookkeeping and the copies into the statics fused
        into the kernels that compute them."""
        if with_restart not in self._outboxes:
            self._settle(with_restart)
        pass_ = compiled_once(self._compiled, "pass", self._device_pass, self.compiles)
        self._add_flags_of(pass_, self.restart if with_restart else None)
        return self._outboxes[with_restart]

    def _add_flags_of(self, run, *args) -> None:
        """``run(*args)``, the step reports it leaves in the simulation added to :attr:`flags`. The
        pass meets an empty list of reports (nothing for a compile to guard on: a capture's restore
        empties the list) and the reports are taken out of it here, not in the compiled pass (torch
        2.11 compiled the pass wrongly, positions off, where the pass cleared the list itself)."""
        sim = self.core.sim
        pending, sim.deferred = sim.deferred, []
        try:
            run(*args)
        finally:
            reports, sim.deferred = sim.deferred, pending
        for info in reports:
            self.flags.add(info)

    def _settle(self, with_restart: bool) -> None:
        """A pass of one kind run eagerly and undone (the data, flags and deferred checks left as
        they were): it makes the kind's outbox and the statics of a first step's diagnostics, so
        that every pass that counts, in the graph or in its twin, runs as the same (compiled) code."""
        self.hand_over_flags()
        deferred = list(self.core.sim.deferred)
        saved = self._snapshot()
        try:
            self._add_flags_of(self._device_pass, self.restart if with_restart else None, True)
        finally:
            self._restore(saved)
            self.core.sim.deferred[:] = deferred
            self.flags.clear()

    def _device_pass(self, restart: Tensor | None, grow: bool = False) -> None:
        """:meth:`EnvCore._advance <rdpe_envs.core.EnvCore._advance>` from the static action (its
        non-finite entries dropped), the outputs packed into the outbox of the pass's kind and the
        new tensors copied into the statics (the step's reports are left in the simulation's list:
        :meth:`_add_flags_of`)."""
        core = self.core
        outputs = core._advance(core._dropping_non_finite(self.action), restart)
        kind = restart is not None
        outbox = self._outboxes.get(kind)
        if outbox is None or not outbox.fits(outputs, core.info):
            outbox = self._outboxes[kind] = Outbox(outputs, core.info)
        outbox.pack(outputs, core.info)
        self._copy_in(self._current(), grow)

    def step(self, action: Tensor, restart: Tensor | None) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """One env step from the core's current tensors; the outputs (and ``core.obs``,
        ``core.info``) are copies, since the next replay overwrites the graph's."""
        self._load()
        self.action.copy_(action)
        if restart is not None:
            self.restart.copy_(restart)
        if self.graph is None:  # as a replay would: from the statics, whatever the core points at
            self._point_core_at_statics()
            outbox = self._pass(with_restart=restart is not None)
        else:
            if restart is None and self.plain is None:
                self.plain = self._capture_plain()
            if restart is None and self.plain:
                graph, outbox = self.plain, self._outboxes[False]  # it reads no restart mask
            else:
                if restart is None:  # the second graph could not be captured: no world restarts
                    self.restart.zero_()
                graph, outbox = self.graph, self._outboxes[True]
            graph.replay()
        outputs, info = outbox.copies()
        core = self.core
        core.obs, core.info = outputs[0], info
        return outputs

    # ------------------------------------------------------------------ flags
    def hand_over_flags(self) -> None:
        """Give the simulation the added-up flags (as one deferred step) and clear them."""
        self.core.sim.deferred.append(self.flags.info())
        self.flags.clear()
