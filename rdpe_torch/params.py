"""Rule parameters given from outside each step: :class:`Input`.

A rule field set to ``Input("name")`` is not a value but a slot: the simulation keeps one
tensor per input name (``Simulation.inputs``: ``[B]``, or per particle ``[B, N(, C)]``, starting
at the input's ``default``), and every step reads the current one.
``Simulation.set_inputs(name=values)`` replaces it (checked: shape, device, finite). This is how an environment's action reaches the rules: by
name, through data the simulation owns, so it survives pickling and ``Simulation.to()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from torch import Tensor


@dataclass(frozen=True)
class Input:
    """A rule parameter set each step with ``Simulation.set_inputs(name=...)``.

    Attributes:
        name: the key in ``Simulation.inputs``.
        default: the value everything starts with.
        per_particle: None for one value per world (``[B]``); 0 for one per particle
            (``[B, N]``); C for C per particle (``[B, N, C]``, e.g. an action per agent).
    """

    name: str
    default: float = 0.0
    per_particle: int | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name):
            raise ValueError(f"Input.name: expected a non-empty string, got {self.name!r}")
        if not (isinstance(self.default, (int, float)) and not isinstance(self.default, bool) and math.isfinite(self.default)):
            raise ValueError(f"Input.default: expected a finite number, got {self.default!r}")
        if self.per_particle is not None and not (isinstance(self.per_particle, int) and self.per_particle >= 0):
            raise ValueError(f"Input.per_particle: expected None or an int >= 0, got {self.per_particle!r}")

    def shape(self, num_worlds: int, num_particles: int) -> tuple[int, ...]:
        """The shape of the input's values."""
        if self.per_particle is None:
            return (num_worlds,)
        return (num_worlds, num_particles) + ((self.per_particle,) if self.per_particle else ())


def resolve(value: Any, inputs: Mapping[str, Tensor] | None) -> Any:
    """``value``, or the current tensor of an :class:`Input`."""
    if isinstance(value, Input):
        if inputs is None or value.name not in inputs:
            raise KeyError(f"input {value.name!r} has no value (Simulation.set_inputs sets it)")
        return inputs[value.name]
    return value
