"""``ParticleState``: the struct of tensors that a simulation steps.

Every tensor has the batch dimensions ``[B worlds, N particles]`` (per-particle fields) or
``[B]`` (per-world clocks). Only the channels a scene asks for exist: ``type``, ``alive``,
``age`` and user-named channels are optional. The state is immutable (a frozen
dataclass); a step returns a new one. It is registered as a pytree, so ``torch.compile``,
``torch.func`` and ``torch.utils._pytree`` see through it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
import torch
import torch.utils._pytree as pytree
from torch import Tensor

PARTICLE_FIELDS = ("pos", "vel", "type", "alive", "age")
CHANNEL_DTYPES = (torch.int32, torch.int64, torch.bool)
"""Non-float dtypes a user channel may hold (see :mod:`rdpe_torch.channels`)."""
WORLD_FIELDS = ("time", "step", "seed")


def _fail(name: str, expected: str, value: Any) -> None:
    got = f"shape {tuple(value.shape)}, {value.dtype}, {value.device}" if isinstance(value, Tensor) else repr(value)
    raise ValueError(f"{name}: expected {expected}, got {got}")


@dataclass(frozen=True, eq=False)
class ParticleState:
    """Particles of B worlds.

    Attributes:
        pos: ``[B, N, D]`` float positions in scene units, D = 2 or 3.
        vel: ``[B, N, D]`` velocities in scene units per second (same dtype and device as ``pos``).
        type: optional ``[B, N]`` int64 type ids (>= 0).
        alive: optional ``[B, N]`` bool; dead particles are neither stepped nor anyone's neighbor.
        age: optional ``[B, N]`` float seconds since (re)birth.
        channels: user-named channels (float, int or bool), each ``[B, N]`` or ``[B, N, C]``.
        fields: grid fields of the scene, each ``[B, C, *resolution]`` (see :mod:`rdpe_torch.fields`).
        time: ``[B]`` float64 simulated seconds per world (default zeros).
        step: ``[B]`` int64 steps taken per world (default zeros); drives the random streams.
        seed: ``[B]`` int64 per-world seeds (default ``0 .. B-1``).
    """

    pos: Tensor
    vel: Tensor
    type: Tensor | None = None
    alive: Tensor | None = None
    age: Tensor | None = None
    channels: Mapping[str, Tensor] = field(default_factory=dict)
    fields: Mapping[str, Tensor] = field(default_factory=dict)
    time: Tensor | None = None
    step: Tensor | None = None
    seed: Tensor | None = None

    def __post_init__(self) -> None:
        pos, vel = self.pos, self.vel
        if not isinstance(pos, Tensor) or pos.dim() != 3 or pos.shape[-1] not in (2, 3) or not pos.is_floating_point():
            _fail("pos", "a float tensor [B, N, D] with D = 2 or 3", pos)
        if not isinstance(vel, Tensor) or vel.shape != pos.shape or vel.dtype != pos.dtype or vel.device != pos.device:
            _fail("vel", f"a tensor of shape {tuple(pos.shape)}, {pos.dtype} on {pos.device} (like pos)", vel)
        bn = pos.shape[:2]
        dev = pos.device
        if self.type is not None:
            t = self.type
            if not isinstance(t, Tensor) or t.shape != bn or t.dtype != torch.int64 or t.device != dev:
                _fail("type", f"an int64 tensor [B, N] = {tuple(bn)} on {dev}", t)
        if self.alive is not None:
            a = self.alive
            if not isinstance(a, Tensor) or a.shape != bn or a.dtype != torch.bool or a.device != dev:
                _fail("alive", f"a bool tensor [B, N] = {tuple(bn)} on {dev}", a)
        if self.age is not None:
            a = self.age
            if not isinstance(a, Tensor) or a.shape != bn or a.dtype != pos.dtype or a.device != dev:
                _fail("age", f"a {pos.dtype} tensor [B, N] = {tuple(bn)} on {dev}", a)
        channels = dict(self.channels)
        for name, value in channels.items():
            if name in PARTICLE_FIELDS or name in WORLD_FIELDS:
                raise ValueError(f"channels: {name!r} is a built-in field name")
            if (not isinstance(value, Tensor) or value.dim() not in (2, 3) or value.shape[:2] != bn
                    or value.dtype not in CHANNEL_DTYPES and not value.is_floating_point() or value.device != dev):
                _fail(f"channels[{name!r}]", f"a float, int32/int64 or bool tensor [B, N] or [B, N, C] with B, N = "
                      f"{tuple(bn)} on {dev}", value)
        object.__setattr__(self, "channels", channels)
        grids = dict(self.fields)
        for name, value in grids.items():
            if (not isinstance(value, Tensor) or value.dim() < 3 or value.shape[0] != bn[0]
                    or not value.is_floating_point() or value.device != dev):
                _fail(f"fields[{name!r}]", f"a float tensor [B, C, *resolution] with B = {bn[0]} on {dev}", value)
        object.__setattr__(self, "fields", grids)
        b = bn[0]
        defaults = {
            "time": lambda: torch.zeros(b, dtype=torch.float64, device=dev),
            "step": lambda: torch.zeros(b, dtype=torch.int64, device=dev),
            "seed": lambda: torch.arange(b, dtype=torch.int64, device=dev),
        }
        dtypes = {"time": torch.float64, "step": torch.int64, "seed": torch.int64}
        for name in WORLD_FIELDS:
            value = getattr(self, name)
            if value is None:
                object.__setattr__(self, name, defaults[name]())
            elif not isinstance(value, Tensor) or value.shape != (b,) or value.dtype != dtypes[name] or value.device != dev:
                _fail(name, f"a {dtypes[name]} tensor [B] = ({b},) on {dev}", value)

    # ------------------------------------------------------------------ shape
    @property
    def num_worlds(self) -> int:
        return self.pos.shape[0]

    @property
    def num_particles(self) -> int:
        return self.pos.shape[1]

    @property
    def dim(self) -> int:
        return self.pos.shape[2]

    @property
    def device(self) -> torch.device:
        return self.pos.device

    @property
    def dtype(self) -> torch.dtype:
        return self.pos.dtype

    # ------------------------------------------------------------------ access
    def get(self, name: str) -> Tensor | None:
        """A built-in field or a user channel by name (None if the state has none)."""
        if name in PARTICLE_FIELDS or name in WORLD_FIELDS:
            return getattr(self, name)
        return self.channels.get(name)

    def has(self, name: str) -> bool:
        return self.get(name) is not None

    def alive_mask(self) -> Tensor:
        """``[B, N]`` bool, all True when the state has no ``alive`` channel."""
        if self.alive is not None:
            return self.alive
        return torch.ones(self.pos.shape[:2], dtype=torch.bool, device=self.device)

    def tensors(self) -> dict[str, Tensor]:
        """Every present field and channel by name."""
        out = {name: getattr(self, name) for name in PARTICLE_FIELDS + WORLD_FIELDS if getattr(self, name) is not None}
        out.update({f"channels.{k}": v for k, v in self.channels.items()})
        out.update({f"fields.{k}": v for k, v in self.fields.items()})
        return out

    def replace(self, **changes: Any) -> "ParticleState":
        """A copy with some fields (or ``channels``) replaced; validated like a new state."""
        return dataclasses.replace(self, **changes)

    def with_channel(self, name: str, value: Tensor) -> "ParticleState":
        """A copy with a built-in field or a user channel set."""
        if name in PARTICLE_FIELDS or name in WORLD_FIELDS:
            return self.replace(**{name: value})
        return self.replace(channels={**self.channels, name: value})

    def _map(self, fn, float_fn=None) -> "ParticleState":
        float_fn = float_fn or fn
        kw = {}
        for name in PARTICLE_FIELDS + WORLD_FIELDS:
            value = getattr(self, name)
            if value is None:
                kw[name] = None
            elif name in ("pos", "vel", "age"):
                kw[name] = float_fn(value)
            else:
                kw[name] = fn(value)
        kw["channels"] = {k: float_fn(v) if v.is_floating_point() else fn(v) for k, v in self.channels.items()}
        kw["fields"] = {k: float_fn(v) for k, v in self.fields.items()}
        return ParticleState(**kw)

    # ------------------------------------------------------------------ conversions
    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "ParticleState":
        """Move to ``device``; ``dtype`` converts the float fields (pos, vel, age, channels)."""
        if dtype is not None and not dtype.is_floating_point:
            raise ValueError(f"dtype: expected a floating-point dtype, got {dtype}")
        return self._map(lambda t: t.to(device), lambda t: t.to(device=device, dtype=dtype))

    def clone(self) -> "ParticleState":
        return self._map(lambda t: t.clone())

    def detach(self) -> "ParticleState":
        return self._map(lambda t: t.detach())

    def numpy(self) -> dict[str, np.ndarray]:
        """Every present field and channel as a numpy array (copied to the CPU)."""
        return {name: value.detach().cpu().numpy() for name, value in self.tensors().items()}

    # ------------------------------------------------------------------ worlds
    def select_worlds(self, worlds: Tensor) -> "ParticleState":
        """The worlds picked by a ``[B]`` bool mask or an index tensor, in order."""
        if worlds.dtype == torch.bool and worlds.shape != (self.num_worlds,):
            raise ValueError(f"worlds: expected a bool mask of shape ({self.num_worlds},), got {tuple(worlds.shape)}")
        worlds = worlds.to(self.device)
        return self._map(lambda t: t[worlds])

    def where(self, mask: Tensor, other: "ParticleState") -> "ParticleState":
        """Per world: ``other`` where ``mask [B]`` is True, this state elsewhere (same fields)."""
        if mask.shape != (self.num_worlds,) or mask.dtype != torch.bool:
            raise ValueError(f"mask: expected a bool tensor of shape ({self.num_worlds},), got {tuple(mask.shape)}")
        mine, theirs = self.tensors(), other.tensors()
        if mine.keys() != theirs.keys():
            raise ValueError(f"other: fields {sorted(theirs)} differ from this state's {sorted(mine)}")
        mask = mask.to(self.device)

        def pick(a: Tensor, b: Tensor) -> Tensor:
            return torch.where(mask.view(-1, *([1] * (a.dim() - 1))), b, a)

        kw = {name: None for name in PARTICLE_FIELDS + WORLD_FIELDS}
        for key in mine:
            if "." not in key:
                kw[key] = pick(mine[key], theirs[key])
        kw["channels"] = {k: pick(v, other.channels[k]) for k, v in self.channels.items()}
        kw["fields"] = {k: pick(v, other.fields[k]) for k, v in self.fields.items()}
        return ParticleState(**kw)

    def __repr__(self) -> str:
        extra = [n for n in ("type", "alive", "age") if getattr(self, n) is not None] + list(self.channels)
        return (f"ParticleState(B={self.num_worlds}, N={self.num_particles}, D={self.dim}, {self.dtype}, "
                f"{self.device}, channels={extra})")


def flatten_state(state: ParticleState) -> tuple[list[Tensor], tuple]:
    """The state's tensors (fields present, then channels and grids by name) and the structure
    that :func:`unflatten_state` rebuilds it from."""
    present = tuple(n for n in PARTICLE_FIELDS + WORLD_FIELDS if getattr(state, n) is not None)
    names = tuple(sorted(state.channels))
    grids = tuple(sorted(state.fields))
    children = ([getattr(state, n) for n in present] + [state.channels[n] for n in names]
                + [state.fields[n] for n in grids])
    return children, (present, names, grids)


def unflatten_state(children, context: tuple) -> ParticleState:
    """The state of :func:`flatten_state`'s structure ``context`` holding ``children``.

    Rebuilt without validation: pytree utilities may map leaves to non-tensors (shapes, None)."""
    present, names, grids = context
    children = list(children)
    state = object.__new__(ParticleState)
    for name in PARTICLE_FIELDS + WORLD_FIELDS:
        object.__setattr__(state, name, None)
    for name, value in zip(present, children):
        object.__setattr__(state, name, value)
    at = len(present)
    object.__setattr__(state, "channels", dict(zip(names, children[at:at + len(names)])))
    object.__setattr__(state, "fields", dict(zip(grids, children[at + len(names):])))
    return state


# torch has no public API for a custom pytree node with its own flatten (torch.export.register_dataclass
# would rebuild through the validating constructor), so the private registry it uses itself is used here.
pytree.register_pytree_node(
    ParticleState,
    flatten_state,
    unflatten_state,
    serialized_type_name="rdpe_torch.ParticleState",
)
