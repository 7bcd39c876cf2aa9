"""The energy watch: a scene of conservative and dissipative rules only cannot gain energy.

:class:`EnergyWatch` takes the total energy before the first checked step and looks again
every :attr:`EnergyWatch.EVERY` steps; if a world's total grew by orders of magnitude (an
unstable dt, overlapping starts, which no finiteness check catches) it warns once and stops.
"""

from __future__ import annotations

import warnings
from typing import Any, Callable, Sequence

import torch
from torch import Tensor

from .rules.base import Rule


class EnergyWatch:
    """The watch of one simulation (see the module docstring).

    ``energy`` is a function returning ``{"total": [B], "kinetic": [B], ...}`` of the current
    state; the watch calls it once at :meth:`start` and once per :attr:`EVERY` steps.
    """

    EVERY = 64
    """Steps between two looks at the total energy."""

    def __init__(self, rules: Sequence[Rule]) -> None:
        applies = bool(rules) and any(r.conservative for r in rules) and all(
            r.conservative or r.dissipative for r in rules)
        self._on = applies
        self._reference: tuple[Tensor, Tensor] | None = None  # (start total, scale) per world
        self._steps = 0

    @property
    def active(self) -> bool:
        """Whether the watch still looks (off: not applicable, or it has warned)."""
        return self._on

    @property
    def reference(self) -> tuple[Tensor, Tensor] | None:
        """``(total [B], scale [B])`` at the start (None before the first checked step)."""
        return self._reference

    def start(self, energy: Callable[[], dict[str, Tensor]]) -> None:
        """Take the reference energy (once, before the first checked step)."""
        if not self._on or self._reference is not None:
            return
        now = energy()
        self._reference = (now["total"], (now["total"].abs() + now["kinetic"]).clamp(min=1e-12))

    def observe(self, steps: int, energy: Callable[[], dict[str, Tensor]], dt: float) -> None:
        """Count ``steps`` checked steps; every :attr:`EVERY` steps, compare the total with the start."""
        if not self._on or self._reference is None:
            return
        self._steps += steps
        if self._steps < self.EVERY:
            return
        self._steps = 0
        start, scale = self._reference
        now = energy()["total"]
        grown = now - start > 100 * scale
        if bool(grown.any()):
            w = int(grown.nonzero()[0, 0])
            warnings.warn(f"the total energy of world {w} grew from {float(start[w]):.3g} to {float(now[w]):.3g} in a "
                          f"scene of conservative and dissipative rules only (it cannot grow): the integration is "
                          f"unstable; use a smaller dt (now {dt}), substeps, a guard (LennardJones.max_force) "
                          f"or integrator='verlet'", RuntimeWarning, stacklevel=4)
            self._on = False

    def to(self, device: torch.device) -> None:
        if self._reference is not None:
            self._reference = (self._reference[0].to(device), self._reference[1].to(device))

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint keeps: whether it is on, the reference (CPU tensors) and the step count."""
        ref = None if self._reference is None else [t.detach().to("cpu") for t in self._reference]
        return {"on": self._on, "reference": ref, "steps": self._steps}

    def load_state_dict(self, data: dict[str, Any], device: torch.device) -> None:
        self._on, self._steps = bool(data["on"]), int(data["steps"])
        ref = data["reference"]
        self._reference = None if ref is None else (ref[0].to(device), ref[1].to(device))
