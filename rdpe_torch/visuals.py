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


def has_bonds(rules: Sequence) -> bool:
    """Whether any of ``rules`` (nested ones included) is a bond rule :func:`bond_pairs` reads."""
    from .rules import bonds as B  # noqa: PLC0415

    return any(isinstance(r, (B.BondSprings, B.Bond, B.ChainSprings, B.RadialSprings)) for r in _walk(rules))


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


# ----------------------------------------------------------------------------- palettes
PALETTES: dict[str, tuple[tuple[int, int, int], ...]] = {
    "viridis": ((68, 1, 84), (72, 40, 120), (62, 74, 137), (49, 104, 142), (38, 130, 142),
                (31, 158, 137), (53, 183, 121), (109, 205, 89), (180, 222, 44), (253, 231, 37)),
    "magma": ((0, 0, 4), (28, 16, 68), (79, 18, 123), (129, 37, 129), (181, 54, 122),
              (229, 80, 100), (251, 135, 97), (254, 194, 135), (252, 253, 191)),
    "gray": ((0, 0, 0), (255, 255, 255)),
    "coolwarm": ((59, 76, 192), (221, 221, 221), (180, 4, 38)),
}
"""Colormaps as RGB control points (low to high), linearly interpolated by :func:`palette`."""


def palette(values: Tensor, name: str = "viridis") -> Tensor:
    """Colours ``[..., 3]`` uint8 of ``values`` in [0, 1] (clamped; NaN reads as 0) under palette
    ``name`` (a key of :data:`PALETTES`)."""
    if name not in PALETTES:
        raise ValueError(f"palette: expected one of {sorted(PALETTES)}, got {name!r}")
    stops = torch.tensor(PALETTES[name], dtype=torch.float32, device=values.device)
    t = torch.nan_to_num(values.to(torch.float32), nan=0.0).clamp(0, 1) * (len(stops) - 1)
    lo = t.floor().long().clamp(max=len(stops) - 2)
    frac = (t - lo)[..., None]
    return (stops[lo] * (1 - frac) + stops[lo + 1] * frac).round().to(torch.uint8)


# ----------------------------------------------------------------------------- field backdrops
AXES = "xyz"


def field_plane(values: Tensor, axis: int | None = None, index: int = 0) -> tuple[Tensor, tuple[int, int]]:
    """The 2D plane of one field component to draw: ``values`` ``[*resolution]`` (x first, as
    :mod:`rdpe_torch.fields` stores them). 2D: the field itself; 3D: the slice ``index`` along
    ``axis`` (0, 1, 2 = x, y, z). Returns ``(plane [n_a, n_b], (a, b))``, the plane's two axes
    in increasing order."""
    if values.dim() == 2:
        return values, (0, 1)
    if values.dim() != 3:
        raise ValueError(f"values: expected a 2D or 3D field component, got shape {tuple(values.shape)}")
    if axis not in (0, 1, 2):
        raise ValueError(f"axis: expected 0, 1 or 2 (x, y, z) for a 3D field, got {axis!r}")
    n = values.shape[axis]
    if not (isinstance(index, int) and 0 <= index < n):
        raise ValueError(f"index: expected 0 <= index < {n} along {AXES[axis]}, got {index!r}")
    plane = values.select(axis, index)
    return plane, tuple(a for a in range(3) if a != axis)  # type: ignore[return-value]


def field_image(plane: Tensor, value_range: tuple[float, float] | None = None, name: str = "viridis") -> Tensor:
    """An RGB image ``[H, W, 3]`` uint8 of a field plane ``[n_a, n_b]``: one pixel per cell,
    columns along axis ``a`` (increasing to the right), rows along ``b`` (increasing upward, so
    row 0 is the highest ``b``), coloured by palette ``name`` over ``value_range`` (None: the
    plane's min to max)."""
    plane = plane.detach().to(torch.float32)
    low, high = value_range if value_range is not None else (float(plane.min()), float(plane.max()))
    unit = (plane - low) / max(high - low, 1e-12)
    return palette(unit.T.flip(0), name)


# ----------------------------------------------------------------------------- the spatial hash
def occupied_cells(grid, pos: Tensor, alive: Tensor | None = None) -> Tensor:
    """The cells of ``grid`` (a :class:`~rdpe_torch.spatial.Grid`) that hold at least one living
    particle of ``pos`` ``[N, D]``: integer cell coordinates ``[C, D]`` (int64, unique, sorted),
    as the spatial hash assigns them (:meth:`Grid.cell_coords`: open axes clamp, periodic wrap)."""
    if alive is not None:
        pos = pos[alive]
    if pos.shape[0] == 0:
        return torch.zeros(0, grid.dim, dtype=torch.long)
    return torch.unique(grid.cell_coords(pos.detach()).cpu(), dim=0)


def cell_segments(grid, cells: Tensor) -> Tensor:
    """The outlines of ``cells`` ``[C, D]`` as line segments ``[C * E, 2, 3]`` float32 (scene
    units; E = 4 edges a square in 2D, drawn at z = 0, or 12 a cube in 3D), the ``E`` edges of
    cell ``c`` at rows ``c E`` to ``c E + E - 1``."""
    dim = grid.dim
    origin = torch.tensor(grid.origin, dtype=torch.float64)
    size = torch.tensor(grid.cell_size, dtype=torch.float64)
    low = origin + cells.to(torch.float64) * size  # [C, D]
    edges = []
    for c in range(1 << dim):
        for a in range(dim):
            if not (c >> a) & 1:
                edges.append(([(c >> k) & 1 for k in range(dim)], [((c | (1 << a)) >> k) & 1 for k in range(dim)]))
    corner = torch.tensor(edges, dtype=torch.float64)  # [E, 2, D] of 0/1
    seg = low[:, None, None, :] + corner[None] * size  # [C, E, 2, D]
    if dim == 2:
        seg = torch.cat([seg, torch.zeros_like(seg[..., :1])], -1)
    return seg.reshape(-1, 2, 3).to(torch.float32)


# ----------------------------------------------------------------------------- additive blending (emulated)
def additive_colors(pos: Tensor, colors: Tensor, cell: float) -> Tensor:
    """The viewer's emulation of additive blending (viser 1.1 draws points opaque): every point
    takes the sum, clipped to 255, of the colours ``[N, 3]`` uint8 of the points ``[N, D]`` that
    share its cube of side ``cell`` (scene units; the point size), so a pile of k points shows k
    times one colour. Overlaps across cube faces are not summed; the offline renderer's
    ``blend="additive"`` is exact per pixel."""
    if not cell > 0:
        raise ValueError(f"cell: expected a positive size in scene units, got {cell!r}")
    if pos.shape[0] == 0:
        return colors
    keys = torch.floor(pos.detach().to(torch.float64) / cell).to(torch.int64)
    _, inverse = torch.unique(keys, dim=0, return_inverse=True)
    sums = torch.zeros(int(inverse.max()) + 1, 3, dtype=torch.int32, device=colors.device)
    sums.index_add_(0, inverse, colors.to(torch.int32))
    return sums[inverse].clamp_(max=255).to(torch.uint8)
