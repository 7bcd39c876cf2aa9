"""Rule parameters given from outside each step: :class:`Input`.

A rule field set to ``Input("name")`` is not a value but a slot: the simulation keeps one
``[B]`` tensor per input name (``Simulation.inputs``, starting at the input's ``default``), and
every step reads the current one. ``Simulation.set_inputs(name=values)`` replaces it (checked:
shape ``[B]`` or a number, finite). This is how an environment's action reaches the rules: by
name, through data the simulation owns, so it survives pickling and ``Simulation.to()``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from torch import Tensor


@dataclass(frozen=True)
class Input:
    """A per-world rule parameter set each step with ``Simulation.set_inputs(name=...)``.

    Attributes:
        name: the key in ``Simulation.inputs``.
        default: the value every world starts with.
    """

    name: str
    default: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name):
            raise ValueError(f"Input.name: expected a non-empty string, got {self.name!r}")
        if not (isinstance(self.default, (int, float)) and math.isfinite(self.default)):
            raise ValueError(f"Input.default: expected a finite number, got {self.default!r}")


def resolve(value: Any, inputs: Mapping[str, Tensor] | None) -> Any:
    """``value``, or the current tensor of an :class:`Input`."""
    if isinstance(value, Input):
        if inputs is None or value.name not in inputs:
            raise KeyError(f"input {value.name!r} has no value (Simulation.set_inputs sets it)")
        return inputs[value.name]
    return value
