"""Steps captured in a CUDA graph: one launch for a whole step instead of hundreds.

:class:`GraphedStep` captures one step of a :class:`~rdpe_torch.program.StepProgram` on static
buffers: the step's result is copied back into its own input inside the graph, and its flags
(overflow, the capacity needed, non-finite values, the largest radius) and reports are
accumulated in place, so ``replay(k)`` advances the state ``k`` steps with no host
synchronization and the runner checks the accumulated flags once. A program that cannot be
captured (a host synchronization inside) raises at construction; the runner then steps eagerly.
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import Tensor

from .program import StepProgram
from .state import ParticleState


class GraphedStep:
    """One step of ``program`` as a CUDA graph on static copies of ``state`` and ``inputs``.

    Attributes:
        state: the static state the graph reads and writes (valid after :meth:`replay`).
        overflow, needed, nonfinite, radius: flags accumulated over replays since :meth:`load`.
        reports: per-world report totals accumulated likewise.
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
        device = state.device
        self.overflow = torch.zeros((), dtype=torch.bool, device=device)
        self.needed = torch.zeros(2, dtype=torch.int64, device=device)
        self.nonfinite = torch.zeros((), dtype=torch.bool, device=device)
        self.radius = torch.zeros((), dtype=state.dtype, device=device)
        self.reports: dict[str, Tensor] = {}
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        start = self.state.clone()
        with torch.cuda.stream(side):  # first calls: kernel compilation, cached constants, allocator pools
            for _ in range(warmup):
                self._body()
        torch.cuda.current_stream().wait_stream(side)
        self.load(start, inputs, self.accel)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph):
            self._body()
        self.load(start, inputs, self.accel)  # capture ran nothing on the data; start clean

    def _body(self) -> None:
        new, info = self.program(self.state, self.inputs, self.accel)
        for name, value in new.tensors().items():
            self._static(name).copy_(value)
        if info.accel is not None:
            self.accel.copy_(info.accel)
        if info.overflow is not None:
            self.overflow.logical_or_(info.overflow)
            torch.maximum(self.needed, info.needed, out=self.needed)
        self.nonfinite.logical_or_(info.nonfinite)
        if info.radius is not None:
            torch.maximum(self.radius, info.radius.to(self.radius.dtype), out=self.radius)
        for name, value in info.reports.items():
            if name not in self.reports:
                self.reports[name] = torch.zeros_like(value)
            self.reports[name].add_(value)

    def _static(self, name: str) -> Tensor:
        return self.state.tensors()[name]

    def load(self, state: ParticleState, inputs: Mapping[str, Tensor], accel: Tensor | None = None) -> None:
        """Copy ``state``, ``inputs`` (and Verlet's ``accel``) into the graph's buffers; clear the flags."""
        static = self.state.tensors()
        for name, value in state.tensors().items():
            if static[name] is not value:
                static[name].copy_(value)
        for name, value in inputs.items():
            self.inputs[name].copy_(value)
        if self.accel is not None and accel is not None and accel is not self.accel:
            self.accel.copy_(accel)
        self.overflow.zero_()
        self.needed.zero_()
        self.nonfinite.zero_()
        self.radius.zero_()
        for value in self.reports.values():
            value.zero_()

    def replay(self, steps: int = 1) -> None:
        """Advance the static state ``steps`` steps (no host synchronization)."""
        for _ in range(steps):
            self.graph.replay()
