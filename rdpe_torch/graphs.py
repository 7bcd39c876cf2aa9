"""Steps captured in a CUDA graph: one launch for a whole step instead of hundreds.

:class:`GraphedStep` captures one step of a :class:`~rdpe_torch.program.StepProgram` on static
buffers: the step's result is copied back into its own input inside the graph, and its report
is added up in place (:class:`~rdpe_torch.step_flags.FlagTotals`), so ``replay(k)`` advances
the state ``k`` steps with no host synchronization and the runner checks the totals once. A program that cannot be
captured (a host synchronization inside) raises at construction; the runner then steps eagerly.
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import Tensor

from .program import StepProgram
from .state import ParticleState
from .step_flags import FlagTotals, StepInfo


def capture(body) -> torch.cuda.CUDAGraph:
    """``body()`` captured in a new CUDA graph. Where the capture fails, the error is raised after
    the current device's default generator is given back a state outside capture: a capture that
    fails never reaches the step that releases it, and every later random draw on the device (the
    user's, another library's) would raise "Offset increment outside graph capture"."""
    graph = torch.cuda.CUDAGraph()
    generator = torch.cuda.default_generators[torch.cuda.current_device()]
    try:
        with torch.cuda.graph(graph):
            body()
    except BaseException:
        generator.graphsafe_set_state(generator.clone_state())  # same seed and offset, not capturing
        raise
    return graph


class GraphedStep:
    """One step of ``program`` as a CUDA graph on static copies of ``state`` and ``inputs``.

    Attributes:
        state: the static state the graph reads and writes (valid after :meth:`replay`).
        flags: the reports of the replays since :meth:`load`, added up (see :meth:`info`).
    """

    def __init__(self, program: StepProgram, state: ParticleState, inputs: Mapping[str, Tensor],
                 accel: Tensor | None = None, warmup: int = 2) -> None:
        if state.device.type != "cuda":
            raise ValueError("GraphedStep: CUDA graphs need a CUDA state")
        self.program = program
        self.state = state.clone()
        self.inputs = {k: v.clone() for k, v in inputs.items()}
        self.accel = None if accel is None and not program.verlet else (
            accel.clone() if accel is not None else program.conservative_acceleration(self.state, self.inputs, []))
        self.flags = FlagTotals(state.device, state.dtype)
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        start = self.state.clone()
        with torch.cuda.stream(side):  # first calls: kernel compilation, cached constants, allocator pools
            for _ in range(warmup):
                self._body()
        torch.cuda.current_stream().wait_stream(side)
        self.load(start, inputs, self.accel)
        self.graph = capture(self._body)
        self.load(start, inputs, self.accel)  # capture ran nothing on the data; start clean

    def _body(self) -> None:
        new, info = self.program(self.state, self.inputs, self.accel)
        for name, value in new.tensors().items():
            self._static(name).copy_(value)
        if info.accel is not None:
            self.accel.copy_(info.accel)
        self.flags.add(info)

    def _static(self, name: str) -> Tensor:
        return self.state.tensors()[name]

    def load(self, state: ParticleState, inputs: Mapping[str, Tensor], accel: Tensor | None = None) -> None:
        """Copy ``state``, ``inputs`` (and Verlet's ``accel``) into the graph's buffers; clear the totals."""
        static = self.state.tensors()
        for name, value in state.tensors().items():
            if static[name] is not value:
                static[name].copy_(value)
        for name, value in inputs.items():
            self.inputs[name].copy_(value)
        if self.accel is not None and accel is not None and accel is not self.accel:
            self.accel.copy_(accel)
        self.flags.clear()

    def replay(self, steps: int = 1) -> None:
        """Advance the static state ``steps`` steps (no host synchronization)."""
        for _ in range(steps):
            self.graph.replay()

    def info(self) -> StepInfo:
        """The report of the replays since :meth:`load`, as one step's (copies)."""
        return self.flags.info(None if self.accel is None else self.accel.clone())
