"""Springs between particles: ``BondSprings`` (a bond list per particle), ``ChainSprings``
(each slot bonded to the next, a rope), ``RadialSprings`` (a hub and a ring, a soft wheel), and
``Bond`` (bonds made on contact). rdpe's soft bodies, ropes and cloth.

**Bond storage.** A bond list is an int channel of K components (``Channel("int", K,
default=-1)``): entry ``k`` of particle ``i`` is the index (within its world) of a partner, or -1
for none; an optional float channel of K components holds each bond's rest length (else one
``rest_length`` for all). The capacity K is fixed; :class:`Bond` reports the bonds it could not
make for want of a free slot (``diagnostics["rules[i].bonds_over_capacity"]``), never dropping
them silently. :func:`chain_bonds` and :func:`grid_bonds` build lists for ropes and cloth.

**The spring law** is rdpe's (``rules.rs`` 4987-5165), per particle and bond, with ``d`` the
distance to the partner (minimum image on periodic axes), ``u`` the unit vector to it:
``s = d - L``, plus ``(d/L - m) L · 10`` beyond a ``max_stretch`` ratio ``m`` (a stiff limit);
``a = k s u + c ((v_j - v_i) · u) u``; bonds shorter than 1e-4 act not. Each particle applies
its own half (rdpe reads the partner from a buffer written in place; here from the snapshot).

**Energy.** Without damping the springs are conservative: ``acceleration()`` and
``potential()`` (``½ k s² + 5 k (d - m L)²`` beyond ``m L``, counted once per bond), so the
Verlet integrator conserves energy (``benchmarks/bond_energy.py`` measures the drift). The
potential counts each listed entry half, which is exact when every bond is listed on both of its
particles (as :class:`Bond`, :func:`chain_bonds` and :func:`grid_bonds` make them).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from ..scene import Scene
from ..spatial.geometry import minimum_image
from .actions import check_channel
from .base import Rule
from .checks import scalar
from .context import PairContext, StepContext

NO_BOND = -1


# ----------------------------------------------------------------------------- bond lists
def chain_bonds(n: int, length: int | None = None) -> Tensor:
    """``[n, 2]`` int32 bond lists of chains of ``length`` consecutive slots (one chain if None):
    each slot bonded to the previous and the next of its chain (-1 at the ends)."""
    length = n if length is None else length
    i = torch.arange(n)
    first = (i % length) == 0
    last = ((i % length) == length - 1) | (i == n - 1)
    prev = torch.where(first, NO_BOND, i - 1)
    nxt = torch.where(last, NO_BOND, i + 1)
    return torch.stack([prev, nxt], -1).to(torch.int32)


def grid_bonds(rows: int, cols: int, diagonal: bool = False) -> Tensor:
    """``[rows·cols, 4 or 8]`` int32 bond lists of a ``rows x cols`` sheet (row-major slots):
    the 4 axis neighbors, and the 4 diagonal ones with ``diagonal`` (-1 where none). Cloth."""
    r = torch.arange(rows).repeat_interleave(cols)
    c = torch.arange(cols).repeat(rows)
    steps = [(-1, 0), (1, 0), (0, -1), (0, 1)] + ([(-1, -1), (-1, 1), (1, -1), (1, 1)] if diagonal else [])
    out = []
    for dr, dc in steps:
        rr, cc = r + dr, c + dc
        ok = (rr >= 0) & (rr < rows) & (cc >= 0) & (cc < cols)
        out.append(torch.where(ok, rr * cols + cc, NO_BOND))
    return torch.stack(out, -1).to(torch.int32)


def bond_lengths(pos: Tensor, bonds: Tensor) -> Tensor:
    """Rest lengths ``[..., N, K]``: the current distance of each bond (0 where none)."""
    safe = bonds.clamp(min=0).long()
    partner = torch.gather(pos, -2, safe.reshape(*safe.shape[:-2], -1, 1).expand(*safe.shape[:-2], -1, pos.shape[-1]))
    partner = partner.reshape(*bonds.shape, pos.shape[-1])
    d = (partner - pos[..., None, :]).norm(dim=-1)
    return torch.where(bonds >= 0, d, 0.0)


# ----------------------------------------------------------------------------- the law
def _gather_partners(values: Tensor, index: Tensor) -> Tensor:
    """``values [B, N, C]`` of partners ``index [B, N, K]`` (within the world; >= 0) -> ``[B, N, K, C]``."""
    b, n, k = index.shape
    flat = index.reshape(b, n * k, 1).expand(b, n * k, values.shape[-1])
    return torch.gather(values, 1, flat).reshape(b, n, k, values.shape[-1])


def _displacement(ctx: StepContext, partner_pos: Tensor, pos: Tensor) -> Tensor:
    disp = partner_pos - pos[:, :, None, :]
    scene = ctx.scene
    if any(scene.periodic):
        cols = []
        for a in range(scene.dim):
            d = disp[..., a]
            cols.append(minimum_image(d, scene.upper[a] - scene.lower[a]) if scene.periodic[a] else d)
        disp = torch.stack(cols, -1)
    return disp


def spring_terms(ctx: StepContext, state_pos: Tensor, state_vel: Tensor, index: Tensor, active: Tensor, rest,
                 stiffness, damping, max_stretch) -> tuple[Tensor, Tensor, Tensor]:
    """rdpe's bond law on partners ``index [B, N, K]`` where ``active``: ``(spring acceleration
    [B, N, D], damping acceleration [B, N, D], potential per entry [B, N, K])``."""
    safe = torch.where(active, index, 0).long()
    disp = _displacement(ctx, _gather_partners(state_pos, safe), state_pos)
    d2 = (disp * disp).sum(-1)
    apart = active & (d2 > 1e-8)  # rdpe: dist > 0.0001
    d = torch.sqrt(torch.where(apart, d2, 1.0))
    unit = torch.where(apart[..., None], disp / d[..., None], 0.0)
    stretch = d - rest
    energy = 0.5 * stiffness * stretch * stretch
    if max_stretch is not None:
        beyond = d - max_stretch * rest
        over = apart & (beyond > 0)
        stretch = stretch + torch.where(over, beyond * 10.0, 0.0)
        energy = energy + torch.where(over, 5.0 * stiffness * beyond * beyond, 0.0)
    spring = (unit * torch.where(apart, stretch * stiffness, 0.0)[..., None]).sum(2)
    energy = torch.where(apart, energy, 0.0)
    if isinstance(damping, (int, float)) and damping == 0:
        return spring, torch.zeros_like(spring), energy
    rel = ((_gather_partners(state_vel, safe) - state_vel[:, :, None, :]) * unit).sum(-1)
    damp = (unit * (rel * damping)[..., None]).sum(2)
    return spring, damp, energy


def _mirrored(index: Tensor, active: Tensor, hit: Tensor) -> Tensor:
    """``[B, N, K]``: entries whose partner's entry back to this particle is in ``hit``."""
    n = index.shape[1]
    safe = torch.where(active, index, 0).long()
    theirs = _gather_partners(torch.where(active, index, -1).long(), safe)  # [B, N, K, K] partners' lists
    their_hit = _gather_partners(hit.to(torch.int8), safe).bool()
    me = torch.arange(n, device=index.device).reshape(1, n, 1, 1)
    return active & ((theirs == me) & their_hit).any(-1)


def check_bond_channels(rule: Rule, scene: Scene) -> None:
    """``rule.bonds`` must be an int channel of K > 0 components (partner indices, -1 for none)
    and ``rule.rest``, if given, a float channel of the same width."""
    check_channel(rule, "bonds", rule.bonds, scene, kinds=("int",))
    width = scene.channels[rule.bonds].components
    if width == 0:
        raise ValueError(f"{type(rule).__name__}.bonds: {rule.bonds!r} must have K components (Channel('int', K, default=-1))")
    if rule.rest is not None:
        check_channel(rule, "rest", rule.rest, scene, kinds=("float",), components=(width,))


def _k(ctx: StepContext, value, k_dims: int = 3):
    """A per-world scalar shaped ``[B, 1, 1]`` (to broadcast over ``[B, N, K]``)."""
    return ctx.scalar(value, k_dims)


@dataclass(frozen=True, eq=False)
class _Springs(Rule):
    """Shared by the spring rules: conservative when undamped (and, for BondSprings, unbroken)."""

    @property
    def conservative(self) -> bool:  # type: ignore[override]
        return isinstance(self.damping, (int, float)) and self.damping == 0 and getattr(self, "break_stretch", None) is None  # type: ignore[attr-defined]

    def partners(self, ctx: StepContext) -> tuple[Tensor, Tensor, object]:
        """``(index [B, N, K], active [B, N, K], rest [B, N, K] or a scalar)``."""
        raise NotImplementedError

    def _law(self, ctx: StepContext, pos: Tensor, vel: Tensor):
        index, active, rest = self.partners(ctx)
        alive = ctx.state.alive_mask()
        active = active & _gather_partners(alive[..., None], torch.where(active, index, 0).long())[..., 0]
        stretch = self.max_stretch if getattr(self, "max_stretch", None) is not None else None  # type: ignore[attr-defined]
        return spring_terms(ctx, pos, vel, index, active, rest, _k(ctx, self.stiffness), _k(ctx, self.damping),  # type: ignore[attr-defined]
                            None if stretch is None else _k(ctx, stretch))

    def acceleration(self, ctx: StepContext) -> Tensor:
        spring, _, _ = self._law(ctx, ctx.state.pos, ctx.state.vel)
        return spring

    def potential(self, ctx: StepContext) -> Tensor:
        _, _, energy = self._law(ctx, ctx.state.pos, ctx.state.vel)
        alive = ctx.state.alive_mask()
        return 0.5 * torch.where(alive[..., None], energy, 0.0).sum((1, 2))

    def apply(self, ctx: StepContext) -> None:
        spring, damp, _ = self._law(ctx, ctx.state.pos, ctx.state.vel)
        ctx.accelerate(spring + damp)


@dataclass(frozen=True, eq=False)
class BondSprings(_Springs):
    """Springs along each particle's bond list ``bonds`` (an int channel of K partner indices,
    -1 = none). Rest lengths: the float channel ``rest`` (K components) if given, else
    ``rest_length``. ``break_stretch``: bonds stretched beyond this ratio of their rest length
    break at the start of the step, both entries at once (an entry breaks when it or its
    partner's entry back to it is overstretched, so per-entry rest lengths never leave half a
    bond; reported as ``rules[i].bonds_broken``, pairs) and act no more. Parameters in scene
    units and 1/s². The bond list is a ``"partners"`` channel: a slot that dies or is revived
    loses its bonds on both sides (:mod:`rdpe_torch.rules.slots`)."""

    bonds: str = "bonds"
    stiffness: float | Tensor = scalar(100.0, "nonnegative")
    damping: float | Tensor = scalar(0.0, "nonnegative")
    rest_length: float | Tensor = scalar(0.1, "positive")
    max_stretch: float | Tensor | None = scalar(None, "positive", optional=True)
    rest: str | None = None
    break_stretch: float | Tensor | None = scalar(None, "positive", optional=True)

    def requires(self) -> frozenset[str]:
        return frozenset({self.bonds} | ({self.rest} if self.rest else set()))

    def channel_roles(self) -> dict[str, str]:
        """The bond list is a partners channel (cleared on both sides when a slot dies or revives)."""
        return {self.bonds: "partners"}

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_bond_channels(self, scene)

    def partners(self, ctx: StepContext):
        index = ctx.value(self.bonds).long()
        active = index >= 0
        rest = ctx.value(self.rest) if self.rest is not None else _k(ctx, self.rest_length)
        return index, active, rest

    def apply(self, ctx: StepContext) -> None:
        if self.break_stretch is not None:
            index, active, rest = self.partners(ctx)
            disp = _displacement(ctx, _gather_partners(ctx.state.pos, torch.where(active, index, 0)), ctx.state.pos)
            d = disp.norm(dim=-1)
            broken = active & (d > _k(ctx, self.break_stretch) * rest)
            broken = broken | _mirrored(index, active, broken)  # a bond breaks as a pair
            ctx.report("bonds_broken", broken.sum((1, 2)).to(ctx.dtype) / 2)
            ctx.set(self.bonds, torch.where(broken, NO_BOND, ctx.value(self.bonds)))
        super().apply(ctx)


@dataclass(frozen=True, eq=False)
class ChainSprings(_Springs):
    """Each slot bonded to the previous and the next slot (rdpe: ``index - 1`` and ``index + 1``,
    one chain through the whole pool); ``length`` cuts the pool into chains of that many slots
    (several ropes)."""

    stiffness: float | Tensor = scalar(100.0, "nonnegative")
    damping: float | Tensor = scalar(0.0, "nonnegative")
    rest_length: float | Tensor = scalar(0.05, "positive")
    max_stretch: float | Tensor | None = scalar(None, "positive", optional=True)
    length: int | None = None

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if self.length is not None and not (isinstance(self.length, int) and self.length >= 2):
            raise ValueError(f"ChainSprings.length: expected None or an int >= 2, got {self.length!r}")

    def partners(self, ctx: StepContext):
        b, n = ctx.scene.num_worlds, ctx.scene.num_particles
        length = n if self.length is None else self.length
        i = torch.arange(n, device=ctx.device)  # on the device: no host-to-device copy per step
        first = (i % length) == 0
        last = ((i % length) == length - 1) | (i == n - 1)
        index = torch.stack([torch.where(first, NO_BOND, i - 1), torch.where(last, NO_BOND, i + 1)], -1).expand(b, n, 2)
        return index, index >= 0, _k(ctx, self.rest_length)


@dataclass(frozen=True, eq=False)
class RadialSprings(_Springs):
    """A hub (slot 0) and a ring (slots 1..N-1): every ring slot is bonded to the hub (``hub_*``)
    and to its two ring neighbors, wrapping (``ring_*``). In rdpe the hub feels nothing (it is
    driven by other rules or stays); ``hub_reaction=True`` gives it the reactions of its spokes
    (momentum and, undamped, energy conserved with a moving hub)."""

    hub_stiffness: float | Tensor = scalar(50.0, "nonnegative")
    ring_stiffness: float | Tensor = scalar(50.0, "nonnegative")
    damping: float | Tensor = scalar(0.0, "nonnegative")
    hub_length: float | Tensor = scalar(0.3, "positive")
    ring_length: float | Tensor = scalar(0.1, "positive")
    hub_reaction: bool = False

    @property
    def conservative(self) -> bool:  # type: ignore[override]
        """Only with ``hub_reaction``: without it the hub feels no reaction, so the force on the
        ring is minus the gradient of the spring energy but the hub's is not (found by the rule
        contract's F = -grad U check)."""
        return self.hub_reaction and super().conservative

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if scene.num_particles < 4:
            raise ValueError(f"RadialSprings: needs a hub and a ring of at least 3 slots, got {scene.num_particles} particles")

    def _law(self, ctx: StepContext, pos: Tensor, vel: Tensor):
        b, n = ctx.scene.num_worlds, ctx.scene.num_particles
        i = torch.arange(n, device=ctx.device)
        ring = n - 1
        prev = (i - 1 + ring - 1) % ring + 1
        nxt = (i - 1 + 1) % ring + 1
        on_ring = (i > 0)
        alive = ctx.state.alive_mask()
        hub_index = torch.zeros(b, n, 1, dtype=torch.long, device=ctx.device)
        ring_index = torch.stack([prev, nxt], -1).expand(b, n, 2)
        hub_active = on_ring.reshape(1, n, 1).expand(b, n, 1) & alive[:, :1, None]
        ring_active = on_ring.reshape(1, n, 1).expand(b, n, 2) & _gather_partners(alive[..., None], ring_index)[..., 0]
        damping = _k(ctx, self.damping)
        hs, hd, he = spring_terms(ctx, pos, vel, hub_index, hub_active, _k(ctx, self.hub_length), _k(ctx, self.hub_stiffness),
                                  damping, None)
        rs, rd, re = spring_terms(ctx, pos, vel, ring_index, ring_active, _k(ctx, self.ring_length),
                                  _k(ctx, self.ring_stiffness), damping, None)
        spring, damp = hs + rs, hd + rd
        if self.hub_reaction:
            spring = spring.clone()
            damp = damp.clone()
            spring[:, 0] = -(hs * alive[..., None]).sum(1)
            damp[:, 0] = -(hd * alive[..., None]).sum(1)
        # per-entry energies, each bond once: spokes fully (one entry), ring edges half of two entries
        energy = torch.cat([2 * he, re], -1)
        return spring, damp, energy


# ----------------------------------------------------------------------------- making bonds
@dataclass(frozen=True, eq=False)
class Bond(Rule):
    """Make bonds on contact: alive pairs closer than ``radius`` that are not bonded yet bond
    when each is among the other's nearest candidates that fit its free slots (mutual choice,
    nearest first, ties to the smaller index; deterministic). The new entries go into the first
    free slots of both bond lists, the rest length (channel ``rest``, if given) is the distance
    at bonding. ``where(pairs) -> [B, N, K] bool`` may restrict the candidates (e.g. by type).
    Candidates beyond a particle's free slots are counted in ``rules[i].bonds_over_capacity``.
    Acts in the velocity stage, from the snapshot; it reads the neighbor lists (a choice among
    neighbors is not a sum over pairs)."""

    radius: float | Tensor = scalar(0.05, "positive")
    bonds: str = "bonds"
    rest: str | None = None
    where: Callable[[PairContext], Tensor] | None = None

    def neighbor_radius(self):
        return self.radius

    def requires(self) -> frozenset[str]:
        return frozenset({self.bonds} | ({self.rest} if self.rest else set()))

    def channel_roles(self) -> dict[str, str]:
        """The bond list is a partners channel (cleared on both sides when a slot dies or revives)."""
        return {self.bonds: "partners"}

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_bond_channels(self, scene)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        b, n = ctx.scene.num_worlds, ctx.scene.num_particles
        bonds = ctx.value(self.bonds).long()  # [B, N, Kb]
        local = p.geometry.index - torch.arange(b, device=ctx.device).reshape(b, 1, 1) * n  # neighbor index in its world
        already = (local[..., None] == bonds[:, :, None, :]).any(-1)
        alive = ctx.alive()  # both alive now (not dead of an earlier rule of this step)
        cand = p.mask & ~already & alive[..., None] & p.gather(alive)
        if self.where is not None:
            cand = cand & self.where(p)
        free = (bonds < 0).sum(-1)  # [B, N]
        width = cand.shape[2]
        if width == 0:
            ctx.report("bonds_over_capacity", torch.zeros(b, dtype=ctx.dtype, device=ctx.device))
            return
        # rank of each candidate among the particle's candidates: nearest first, ties by index
        order_key = torch.where(cand, p.dist2, float("inf"))
        order = torch.argsort(torch.where(cand, local, b * n), dim=2, stable=True)  # by index first
        order = torch.gather(order, 2, torch.argsort(torch.gather(order_key, 2, order), dim=2, stable=True))
        rank = torch.empty_like(order)
        rank.scatter_(2, order, torch.arange(width, device=ctx.device).expand_as(order))
        picks = cand & (rank < free[..., None])
        ctx.report("bonds_over_capacity", (cand & ~picks).sum((1, 2)).to(ctx.dtype))
        # mutual: i picks j and j picks i
        me = (torch.arange(b, device=ctx.device).reshape(b, 1, 1) * n + torch.arange(n, device=ctx.device).reshape(1, n, 1))
        keys = torch.where(picks, me * (b * n) + p.geometry.index, -1).reshape(-1)
        picked = torch.sort(keys).values
        reverse = (p.geometry.index * (b * n) + me).reshape(-1)
        at = torch.searchsorted(picked, reverse).clamp(max=picked.numel() - 1)
        mutual = picks & (picked[at] == reverse).reshape(picks.shape)
        # the a-th accepted partner (in rank order) goes into the a-th free slot
        accepted_rank = torch.where(mutual, rank, width)
        partners_sorted = torch.sort(accepted_rank, dim=2)
        count = mutual.sum(2)  # [B, N]
        slot_rank = torch.cumsum((bonds < 0).to(torch.int64), -1) - 1  # rank among free slots
        take = (bonds < 0) & (slot_rank < count[..., None])
        which = torch.gather(partners_sorted.indices, 2, slot_rank.clamp(min=0, max=width - 1))
        new_partner = torch.gather(local, 2, which)
        new_bonds = torch.where(take, new_partner, bonds)
        ctx.set(self.bonds, new_bonds.to(torch.int32))
        if self.rest is not None:
            new_rest = torch.gather(p.dist, 2, which)
            ctx.set(self.rest, torch.where(take, new_rest, ctx.value(self.rest)))
        ctx.report("bonds_made", mutual.sum((1, 2)).to(ctx.dtype) / 2)
