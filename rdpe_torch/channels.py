"""User channels: named per-particle values next to pos and vel, float, integer or boolean.

``Simulation(channels={"energy": 0, "color": 4, "state": Channel("int"), "lit": Channel("bool")})``:
a bare number is a float channel of that many components (0 for ``[B, N]``); a :class:`Channel`
states the kind. Float channels take the scene's dtype; integer channels are int32 (rdpe's
u32/i32 custom fields), boolean ones bool. Every channel starts at its ``default`` unless the
spawn gives it. Rules that write a channel write through ``ctx.set``, which keeps the channel's dtype
(integer channels take integers: a non-finite value or one outside int32 is an error naming the rule).

A channel may have a ``role`` that the step honors (see :mod:`rdpe_torch.rules.slots`):
``"partners"`` (an int channel of partner slot indices, -1 for none, e.g. a bond list: the
entries pointing at a slot that dies or is revived are cleared on both sides) and ``"inbox"``
(rewritten every step: it reads as zeros in a step until a rule writes it). Rules that use such
a channel (``BondSprings``, ``Bond``, ``Send``) give it its role; ``Channel(..., role=...)``
states it for channels of one's own rules.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import torch

Kind = Literal["float", "int", "bool"]
Role = Literal["partners", "inbox"]
INT32_RANGE = (-(2 ** 31), 2 ** 31 - 1)
"""The values an int channel holds (int32)."""


@dataclass(frozen=True)
class Channel:
    """A user channel's kind, components (0 for ``[B, N]``, C for ``[B, N, C]``), initial value
    (also the value a revived particle's slot starts from) and optional ``role`` (see the module)."""

    kind: Kind = "float"
    components: int = 0
    default: float | int | bool = 0
    role: Role | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("float", "int", "bool"):
            raise ValueError(f"Channel.kind: expected 'float', 'int' or 'bool', got {self.kind!r}")
        if not (isinstance(self.components, int) and not isinstance(self.components, bool) and self.components >= 0):
            raise ValueError(f"Channel.components: expected an int >= 0, got {self.components!r}")
        if self.role not in (None, "partners", "inbox"):
            raise ValueError(f"Channel.role: expected None, 'partners' or 'inbox', got {self.role!r}")
        if self.role == "partners" and not (self.kind == "int" and self.components > 0):
            raise ValueError("Channel.role: a 'partners' channel is an int channel of K > 0 components")
        if self.role == "inbox" and self.kind != "float":
            raise ValueError("Channel.role: an 'inbox' channel is a float channel")
        value = self.default
        if self.kind == "bool":
            if value not in (0, 1, True, False) or not isinstance(value, (bool, int)):
                raise ValueError(f"Channel.default: expected True or False for a bool channel, got {value!r}")
            return
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"Channel.default: expected a finite number for a {self.kind} channel, got {value!r}")
        if self.kind == "int" and not float(value).is_integer():
            raise ValueError(f"Channel.default: an int channel needs an integer default, got {value!r}")
        if self.kind == "int" and not INT32_RANGE[0] <= value <= INT32_RANGE[1]:
            raise ValueError(f"Channel.default: an int channel holds int32 values in [{INT32_RANGE[0]}, "
                             f"{INT32_RANGE[1]}], got {value!r}")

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


def channel_values(where: str, value: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """``value`` as a channel's ``dtype``; for an int channel the values must be finite integers
    in int32's range (a spawn's 1.7 is an error, not a silent 1)."""
    if dtype != torch.int32 or value.dtype == torch.int32 or value.dtype == torch.bool:
        return value.to(dtype)
    if value.numel():
        wide = value.to(torch.float64) if value.is_floating_point() else value.to(torch.int64)
        bad = (wide < INT32_RANGE[0]) | (wide > INT32_RANGE[1])
        if value.is_floating_point():
            bad = bad | ~torch.isfinite(wide) | (wide != torch.trunc(wide))
        if bool(bad.any()):
            raise ValueError(f"{where}: an int channel takes integers in [{INT32_RANGE[0]}, {INT32_RANGE[1]}], got "
                             f"{value[bad][0].item()!r}")
    return value.to(dtype)
