"""What a step reports instead of checking, and the one way to add reports up.

:class:`StepInfo` is the report of one step (the program's, :mod:`rdpe_torch.program`).
:func:`combine` adds the reports of a block of steps into one; :class:`FlagTotals` does the
same in place on the device, with no host synchronization, for steps replayed from a CUDA
graph (:mod:`rdpe_torch.graphs`, the environments' captured step). The runner checks a report
once (``Simulation.fix``), however it was gathered.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import torch
from torch import Tensor


@dataclasses.dataclass(frozen=True)
class StepInfo:
    """What a step reports instead of checking.

    Attributes:
        reports: per-world ``[B]`` amounts the rules reported (see ``Simulation.diagnostics``).
        overflow: ``[]`` bool, a neighbor list or cell exceeded the capacity (None without
            lists); the step must then be redone with ``needed``.
        needed: ``[2]`` int64 capacity that would have fit (neighbors, cell).
        nonfinite: ``[]`` bool, some position or velocity is NaN or inf.
        radius: ``[]`` the largest radius any rule asked for (None when every radius is a
            number); beyond the search radius the step must be redone with a larger search.
        accel: Verlet's conservative acceleration at the new state (None for Euler), which
            the next step may reuse.
    """

    reports: dict
    overflow: Tensor | None
    needed: Tensor | None
    nonfinite: Tensor
    radius: Tensor | None = None
    accel: Tensor | None = None


def combine(infos: Sequence[StepInfo]) -> StepInfo | None:
    """One report for a block of steps (None for no steps): ``overflow`` and ``nonfinite`` if any
    step had them, ``needed`` and ``radius`` the largest, ``reports`` summed, ``accel`` the last's."""
    if not infos:
        return None
    overflows = [i.overflow for i in infos if i.overflow is not None]
    needs = [i.needed for i in infos if i.needed is not None]
    radii = [i.radius for i in infos if i.radius is not None]
    reports: dict[str, Tensor] = {}
    for info in infos:
        for name, value in info.reports.items():
            reports[name] = reports[name] + value if name in reports else value
    return StepInfo(
        reports=reports,
        overflow=torch.stack(overflows).any() if overflows else None,
        needed=torch.stack(needs).amax(0) if needs else None,
        nonfinite=torch.stack([i.nonfinite for i in infos]).any(),
        radius=torch.stack([r.to(radii[0].dtype) for r in radii]).amax() if radii else None,
        accel=infos[-1].accel,
    )


class FlagTotals:
    """The flags of steps added up in place on ``device`` (graph-safe: :meth:`add` only writes
    into tensors allocated here, or on the first add for a report name).

    Attributes:
        overflow, needed, nonfinite, radius: the running totals (see :class:`StepInfo`).
        reports: per-world report totals (only with ``reports=True``).
    """

    def __init__(self, device: torch.device, dtype: torch.dtype, reports: bool = True) -> None:
        self.overflow = torch.zeros((), dtype=torch.bool, device=device)
        self.needed = torch.zeros(2, dtype=torch.int64, device=device)
        self.nonfinite = torch.zeros((), dtype=torch.bool, device=device)
        self.radius = torch.zeros((), dtype=dtype, device=device)
        self.reports: dict[str, Tensor] = {}
        self._reports = reports
        self._saw = {"lists": False, "radius": False}

    def add(self, info: StepInfo) -> None:
        if info.overflow is not None:
            self._saw["lists"] = True
            self.overflow.logical_or_(info.overflow)
            torch.maximum(self.needed, info.needed, out=self.needed)
        self.nonfinite.logical_or_(info.nonfinite)
        if info.radius is not None:
            self._saw["radius"] = True
            torch.maximum(self.radius, info.radius.to(self.radius.dtype), out=self.radius)
        if self._reports:
            for name, value in info.reports.items():
                if name not in self.reports:
                    self.reports[name] = torch.zeros_like(value)
                self.reports[name].add_(value)

    def clear(self) -> None:
        for value in (self.overflow, self.needed, self.nonfinite, self.radius, *self.reports.values()):
            value.zero_()

    def info(self, accel: Tensor | None = None) -> StepInfo:
        """The totals as one report (copies: later adds do not change it)."""
        lists, radius = self._saw["lists"], self._saw["radius"]
        return StepInfo(
            reports={name: value.clone() for name, value in self.reports.items()},
            overflow=self.overflow.clone() if lists else None,
            needed=self.needed.clone() if lists else None,
            nonfinite=self.nonfinite.clone(),
            radius=self.radius.clone() if radius else None,
            accel=accel,
        )
