"""``Scene``: the fixed facts of a simulation that rules and spawns may read.

A scene is immutable. Its topology is stated, not inferred: ``periodic`` says per axis whether
the box wraps (``Simulation(periodic=...)``, or the axes that rules such as ``WrapWalls``
declare through :meth:`Rule.periodic_axes`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch


@dataclass(frozen=True)
class Scene:
    """What rules may know about the scene they run in.

    Attributes:
        dim: 2 or 3. num_worlds: B. num_particles: N per world.
        lower, upper: the box per axis (scene units). periodic: per axis, whether it wraps.
        device, dtype: where and in what precision the state lives.
        channels: user channels, name -> :class:`~rdpe_torch.channels.Channel` (kind, components, default).
        num_types: particle types, if known.
        fields: grid fields by name (:class:`rdpe_torch.fields.FieldGrid`).
    """

    dim: int
    num_worlds: int
    num_particles: int
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    periodic: tuple[bool, ...]
    device: torch.device
    dtype: torch.dtype
    channels: dict[str, Any]
    num_types: int | None = None
    fields: dict[str, Any] = field(default_factory=dict)

    @property
    def channel_kinds(self) -> dict[str, str]:
        """The user channels' kinds by name (``"float"``, ``"int"``, ``"bool"``)."""
        return {name: spec.kind for name, spec in self.channels.items()}

    @property
    def lengths(self) -> tuple[float, ...]:
        return tuple(h - l for l, h in zip(self.lower, self.upper))


def parse_bounds(bounds: Any, dim: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``bounds`` as (lower, upper) per axis: a half-size b (-> [-b, b]), a pair of numbers, or a pair of sequences."""
    if isinstance(bounds, (int, float)) and not isinstance(bounds, bool):
        if not (math.isfinite(bounds) and bounds > 0):
            raise ValueError(f"bounds: expected a positive half-size, got {bounds}")
        return (-float(bounds),) * dim, (float(bounds),) * dim
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ValueError(f"bounds: expected a half-size or (lower, upper), got {bounds!r}") from None
    lo = (float(lo),) * dim if isinstance(lo, (int, float)) else tuple(float(v) for v in lo)
    hi = (float(hi),) * dim if isinstance(hi, (int, float)) else tuple(float(v) for v in hi)
    if len(lo) != dim or len(hi) != dim:
        raise ValueError(f"bounds: expected {dim} values per corner, got {len(lo)} and {len(hi)}")
    if not all(math.isfinite(a) and math.isfinite(b) and b > a for a, b in zip(lo, hi)):
        raise ValueError(f"bounds: expected finite lower < upper on every axis, got {lo} and {hi}")
    return lo, hi


def parse_periodic(periodic: Any, dim: int, declared: set[int]) -> tuple[bool, ...]:
    """Per-axis periodicity from ``periodic`` (None: the axes the rules declare; a bool: all axes;
    or D bools). A rule that needs an axis to wrap on a scene that says it does not is an error."""
    if periodic is None:
        return tuple(a in declared for a in range(dim))
    if isinstance(periodic, bool):
        flags = (periodic,) * dim
    else:
        flags = tuple(periodic)
        if len(flags) != dim or not all(isinstance(f, bool) for f in flags):
            raise ValueError(f"periodic: expected None, a bool or {dim} bools, got {periodic!r}")
    missing = sorted(a for a in declared if not flags[a])
    if missing:
        raise ValueError(f"periodic: axes {missing} are open, but a rule (WrapWalls) wraps them")
    return flags


def resolve_device(device: torch.device | str) -> torch.device:
    """``device`` as a checked ``torch.device``; a bare ``"cuda"`` becomes ``cuda:<current>``, as tensors report it."""
    try:
        device = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device: not a torch device: {device!r}") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("device: CUDA was asked for, but this torch has no usable CUDA device")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(f"device: {device} does not exist ({torch.cuda.device_count()} CUDA devices)")
    if device.type == "cuda" and device.index is None:
        device = torch.device("cuda", torch.cuda.current_device())  # tensors report an index: compare like with like
    return device
