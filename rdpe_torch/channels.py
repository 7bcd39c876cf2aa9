"""User channels: named per-particle values next to pos and vel, float, integer or boolean.

``Simulation(channels={"energy": 0, "color": 4, "state": Channel("int"), "lit": Channel("bool")})``:
a bare number is a float channel of that many components (0 for ``[B, N]``); a :class:`Channel`
states the kind. Float channels take the scene's dtype; integer channels are int32 (rdpe's
u32/i32 custom fields), boolean ones bool. Every channel starts at its ``default`` unless the
spawn gives it. Rules that write a channel write through ``ctx.set``, which keeps the channel's dtype.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import torch

Kind = Literal["float", "int", "bool"]


@dataclass(frozen=True)
class Channel:
    """A user channel's kind, components (0 for ``[B, N]``, C for ``[B, N, C]``) and initial value."""

    kind: Kind = "float"
    components: int = 0
    default: float | int | bool = 0

    def __post_init__(self) -> None:
        if self.kind not in ("float", "int", "bool"):
            raise ValueError(f"Channel.kind: expected 'float', 'int' or 'bool', got {self.kind!r}")
        if not (isinstance(self.components, int) and not isinstance(self.components, bool) and self.components >= 0):
            raise ValueError(f"Channel.components: expected an int >= 0, got {self.components!r}")
        value = self.default
        if self.kind == "bool":
            if value not in (0, 1, True, False) or not isinstance(value, (bool, int)):
                raise ValueError(f"Channel.default: expected True or False for a bool channel, got {value!r}")
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"Channel.default: expected a finite number for a {self.kind} channel, got {value!r}")
        if self.kind == "int" and not float(value).is_integer():
            raise ValueError(f"Channel.default: an int channel needs an integer default, got {value!r}")

    def dtype(self, float_dtype: torch.dtype) -> torch.dtype:
        """The channel's tensor dtype in a scene of ``float_dtype``."""
        return {"float": float_dtype, "int": torch.int32, "bool": torch.bool}[self.kind]

    def shape(self, num_worlds: int, num_particles: int) -> tuple[int, ...]:
        return (num_worlds, num_particles) if self.components == 0 else (num_worlds, num_particles, self.components)


def channel_spec(name: str, value: Any) -> Channel:
    """A channel declaration (a :class:`Channel`, or an int: a float channel of that many components)."""
    if isinstance(value, Channel):
        return value
    if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
        return Channel("float", value)
    raise ValueError(f"channels[{name!r}]: expected a component count (int >= 0) or a Channel, got {value!r}")
