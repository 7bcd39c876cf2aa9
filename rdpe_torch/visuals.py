"""What the offline renderer and the live viewer both draw besides the particles: connection lines
(bonds), trails (the last k positions) and the legend of a colouring.

Everything here is torch and reads a simulation's rules and state; nothing draws. The renderer
(:mod:`rdpe_torch.render`) rasterizes the results, the viewer (:mod:`rdpe_torch.viewer`) sends
them to the browser.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from .state import ParticleState


# ----------------------------------------------------------------------------- connections
def bond_pairs(rules: Sequence, state: ParticleState, world: int = 0) -> Tensor:
    """The bonds of world ``world`` as index pairs ``[P, 2]`` (int64, ``i < j``, each bond once,
    both ends alive), from the scene's bond rules: ``BondSprings`` / ``Bond`` (their ``bonds``
    channel), ``ChainSprings`` (slot ``i`` to ``i + 1`` within each chain) and ``RadialSprings``
    (hub 0 to every ring slot, ring neighbours wrapping). Empty ``[0, 2]`` when there are none."""
    from .rules import bonds as B  # noqa: PLC0415

    n = state.num_particles
    device = state.device
    found: list[Tensor] = []
    seen_channels: set[str] = set()
    for rule in _walk(rules):
        if isinstance(rule, (B.BondSprings, B.Bond)) and rule.bonds not in seen_channels:
            seen_channels.add(rule.bonds)
            table = state.get(rule.bonds)
            if table is None or table.dim() != 3:
                continue
            partner = table[world].long()  # [N, K]
            i = torch.arange(n, device=device)[:, None].expand_as(partner)
            ok = (partner >= 0) & (partner < n)
            found.append(torch.stack([i[ok], partner[ok]], -1))
        elif isinstance(rule, B.ChainSprings) and n >= 2:
            length = n if rule.length is None else rule.length
            i = torch.arange(n - 1, device=device)
            keep = (i % length) != length - 1
            found.append(torch.stack([i[keep], i[keep] + 1], -1))
        elif isinstance(rule, B.RadialSprings) and n >= 4:
            ring = torch.arange(1, n, device=device)
            nxt = (ring - 1 + 1) % (n - 1) + 1
            found.append(torch.stack([torch.zeros_like(ring), ring], -1))
            found.append(torch.stack([ring, nxt], -1))
    if not found:
        return torch.zeros(0, 2, dtype=torch.long, device=device)
    pairs = torch.cat(found)
    pairs = torch.stack([pairs.min(1).values, pairs.max(1).values], -1)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    pairs = torch.unique(pairs, dim=0)
    alive = state.alive_mask()[world]
    return pairs[alive[pairs[:, 0]] & alive[pairs[:, 1]]]


def _walk(rules: Sequence):
    """Every rule, and the rules nested in rule fields (``Typed(rule=...)``, lists of rules)."""
    import dataclasses  # noqa: PLC0415

    from .rules.base import Rule  # noqa: PLC0415

    for rule in rules:
        if not isinstance(rule, Rule):
            continue
        yield rule
        for f in dataclasses.fields(rule):
            value = getattr(rule, f.name)
            if isinstance(value, Rule):
                yield from _walk([value])
            elif isinstance(value, (list, tuple)) and any(isinstance(v, Rule) for v in value):
                yield from _walk(value)


# ----------------------------------------------------------------------------- trails
class Trails:
    """The last ``length`` positions of the first ``limit`` slots of one world: a ring buffer of
    frames (``push`` one per drawn frame), read as line segments by :meth:`segments`.

    A segment is dropped where either end was dead, or where it jumps by more than half the box
    on an axis (a particle wrapped through a periodic wall).
    """

    def __init__(self, length: int, limit: int = 5000) -> None:
        if not (isinstance(length, int) and length >= 2):
            raise ValueError(f"trails: expected at least 2 positions per trail, got {length!r}")
        if not (isinstance(limit, int) and limit >= 1):
            raise ValueError(f"trail limit: expected a positive number of particles, got {limit!r}")
        self.length, self.limit = length, limit
        self._pos: list[Tensor] = []
        self._alive: list[Tensor] = []

    def clear(self) -> None:
        self._pos.clear()
        self._alive.clear()

    def push(self, pos: Tensor, alive: Tensor) -> None:
        """One frame: positions ``[N, D]`` and the alive mask ``[N]`` of the world shown."""
        m = min(self.limit, pos.shape[0])
        self._pos.append(pos[:m].detach().clone())
        self._alive.append(alive[:m].clone())
        if len(self._pos) > self.length:
            self._pos.pop(0)
            self._alive.pop(0)

    def segments(self, half_box: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """``(start [S, D], end [S, D], age [S])``: age 0 is the newest segment, ``length - 2`` the
        oldest; also the particle index of each segment in :attr:`last_index`."""
        if len(self._pos) < 2:
            empty = torch.zeros(0, self._pos[0].shape[1] if self._pos else 3)
            self.last_index = torch.zeros(0, dtype=torch.long)
            return empty, empty, torch.zeros(0)
        m = min(p.shape[0] for p in self._pos)
        pos = torch.stack([p[:m] for p in self._pos])  # [K, M, D], oldest first
        alive = torch.stack([a[:m] for a in self._alive])
        start, end = pos[:-1], pos[1:]
        ok = alive[:-1] & alive[1:]
        if half_box is not None:
            ok &= ((end - start).abs() <= half_box.to(pos)).all(-1)
        k = pos.shape[0] - 1
        age = (k - 1 - torch.arange(k, device=pos.device))[:, None].expand(k, m)
        index = torch.arange(m, device=pos.device)[None].expand(k, m)
        self.last_index = index[ok]
        return start[ok], end[ok], age[ok].to(pos.dtype)


# ----------------------------------------------------------------------------- legends
@dataclass(frozen=True)
class Legend:
    """What a colouring means. ``kind`` "types": ``entries`` are ``(label, rgb)`` per type;
    "scale": a colormap from ``low`` to ``high`` of ``title``; "own": the scene's colours."""

    kind: str
    title: str
    entries: tuple[tuple[str, tuple[int, int, int]], ...] = ()
    low: float = 0.0
    high: float = 1.0


def legend(renderer, state: ParticleState) -> Legend:
    """The legend of ``renderer``'s colouring of ``state`` (after it drew a frame, so that its
    robust colour range is the one used)."""
    from .render import TYPE_PALETTE  # noqa: PLC0415

    by = renderer.color_by
    if by == "type":
        num = int(state.type.max()) + 1 if state.type is not None and state.type.numel() else 1
        num = min(num, len(TYPE_PALETTE))
        return Legend("types", "type", tuple((f"type {t}", tuple(int(c) for c in TYPE_PALETTE[t])) for t in range(num)))
    if by in ("color", None):
        return Legend("own", "the scene's colours" if by == "color" else "one colour")
    if renderer.value_range is not None:
        low, high = renderer.value_range
    else:
        low = 0.0 if by == "speed" else renderer._cache.get("color_low", 0.0)
        high = renderer._cache.get("color_top", 1.0)
    return Legend("scale", by, (), float(low), float(high))
