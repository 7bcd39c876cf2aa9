"""Neighbor rules that change state: exchanges of channel values (``Diffuse``, ``Accumulate``,
``Signal``, ``Absorb``), contact events (``OnCollision``, ``OnCollisionDynamic``, ``DLA``) and
messaging (``Send`` fills an inbox channel that ``Receive`` reads in the next step).

Every sum over neighbors is a pair term (:mod:`rdpe_torch.pairwise.terms`) read from the
start-of-step snapshot on both sides of a pair, so results are the same in any particle order,
on every backend, bit for bit on the same device (edge sums in a fixed order; the fused kernel
accumulates each particle's sum in registers; no float atomics). rdpe reads a buffer written in
place during the pass, so a neighbor's value there may already be this frame's.

Two rules need more than a sum over pairs and read the neighbor lists instead (``ctx.pairs``):
``Accumulate`` with ``"max"``/``"min"`` (a term reduces by sum or nearest only) and ``Absorb``
(each absorbed particle goes to its nearest absorber, a reduction over the *neighbor's* list).

Channels read through pair terms are scalar (``[B, N]``) float, int or bool channels; sums come
back in the scene's float dtype. Written channels change for alive particles only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Mapping

import torch
from torch import Tensor

from ..expr.ops import clamp
from ..pairwise.terms import PairTerm
from ..params import resolve
from ..scene import Scene
from .actions import Action, Nested, as_rules, check_channel, read_float, run_masked, write_alive
from .base import NeighborRule, Rule
from .checks import scalar
from .context import PairContext, StepContext
from .custom import accelerate_returned
from .flocking import beyond_contact
from .types import check_type

FalloffName = Literal["constant", "linear", "inverse", "inverse_square", "smooth"]
FALLOFFS = ("constant", "linear", "inverse", "inverse_square", "smooth")


def falloff_weight(falloff: str | None, dist: Any, radius: Any) -> Any:
    """rdpe's ``Falloff`` weights of a distance (pair expressions or tensors): constant 1, linear
    ``1 - d/R``, inverse ``1/(d + 0.01)``, inverse_square ``1/(d² + 1e-4)``, smooth
    ``1 - smoothstep(0, R, d)``."""
    if falloff is None or falloff == "constant":
        return 1.0
    if falloff == "linear":
        return 1 - dist / radius
    if falloff == "inverse":
        return 1 / (dist + 0.01)
    if falloff == "inverse_square":
        return 1 / (dist * dist + 1e-4)
    t = clamp(dist / radius, 0.0, 1.0)
    return 1 - t * t * (3 - 2 * t)


def _check_falloff(rule: Rule, value) -> None:
    if value is not None and value not in FALLOFFS:
        raise ValueError(f"{type(rule).__name__}.falloff: expected None or one of {FALLOFFS}, got {value!r}")


def neighbor_value(name: str) -> Callable:
    """A pair function: the neighbor's value of the scalar channel ``name`` (as a float)."""

    def value(p):
        return p.other(name) * 1.0

    value.__name__ = f"neighbor_{name}"
    return value


def _scalar_channel(rule: Rule, field_name: str, name: str, scene: Scene, kinds=None) -> None:
    check_channel(rule, field_name, name, scene, components=(0,), kinds=kinds)


def _as_float(ctx: StepContext, value: Any) -> Tensor:
    if isinstance(value, Tensor):
        return value.to(ctx.dtype)
    return torch.full((ctx.scene.num_worlds, ctx.scene.num_particles), float(value), dtype=ctx.dtype, device=ctx.device)


# ----------------------------------------------------------------------------- Diffuse
@dataclass(frozen=True, eq=False)
class Diffuse(NeighborRule):
    """Blend a scalar float channel toward its neighbors' mean: where a particle has neighbors
    within ``radius``, ``f = mix(f, mean_j f_j, rate dt)`` (``rate`` per second, unclamped as in rdpe)."""

    channel: str = ""
    rate: float | Tensor = scalar(1.0, "nonnegative")
    radius: float | Tensor = scalar(0.1, "positive")

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _scalar_channel(self, "channel", self.channel, scene, kinds=("float",))

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return (PairTerm("sum", neighbor_value(self.channel), self.radius), PairTerm("count", 1.0, self.radius))

    def apply(self, ctx: StepContext) -> None:
        sums = ctx.sums()
        count = _as_float(ctx, sums["count"])
        mean = _as_float(ctx, sums["sum"]) / count.clamp(min=1)
        value = read_float(ctx, self.channel)
        t = ctx.scalar(self.rate, 2) * ctx.dt
        write_alive(ctx, self.channel, value * (1 - t) + mean * t, where=count > 0)


# ----------------------------------------------------------------------------- Accumulate
@dataclass(frozen=True, eq=False)
class Accumulate(NeighborRule):
    """Gather a neighbor channel into ``target``: ``"sum"`` ``Σ w s_j``, ``"average"``
    ``Σ w s_j / Σ w`` (unchanged without neighbors), ``"max"``/``"min"`` the largest/smallest
    ``w s_j`` (0 without neighbors), over the neighbors within ``radius``, ``w`` the ``falloff``
    weight (1 if None). rdpe starts max and min at 0, so its "min" is never above 0 and its
    "max" never below 0; here they are the true extremes."""

    source: str = ""
    target: str = ""
    radius: float | Tensor = scalar(0.1, "positive")
    operation: Literal["sum", "average", "max", "min"] = "sum"
    falloff: FalloffName | None = None

    def requires(self) -> frozenset[str]:
        return frozenset({self.source, self.target})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if self.operation not in ("sum", "average", "max", "min"):
            raise ValueError(f"Accumulate.operation: expected 'sum', 'average', 'max' or 'min', got {self.operation!r}")
        _check_falloff(self, self.falloff)
        _scalar_channel(self, "source", self.source, scene)
        _scalar_channel(self, "target", self.target, scene)

    def _weight(self):
        falloff = self.falloff

        def weight(p):
            return falloff_weight(falloff, p.dist, p.radius)

        return weight

    def pair_terms(self) -> tuple[PairTerm, ...]:
        if self.operation in ("max", "min"):
            return ()
        weight, source = self._weight(), self.source

        def weighted(p):
            return p.other(source) * weight(p)

        terms = [PairTerm("sum", weighted, self.radius)]
        if self.operation == "average":
            terms.append(PairTerm("weight", weight if self.falloff not in (None, "constant") else 1.0, self.radius))
        return tuple(terms)

    def neighbor_radius(self):
        return self.radius if self.operation in ("max", "min") else None

    def apply(self, ctx: StepContext) -> None:
        if self.operation in ("max", "min"):
            p = ctx.pairs(self.radius)
            values = p.gather(read_float(ctx, self.source)) * falloff_weight(self.falloff, p.dist, p.radius)
            big = torch.finfo(ctx.dtype).max
            if self.operation == "max":
                extreme = torch.where(p.mask, values, -big).amax(2)
            else:
                extreme = torch.where(p.mask, values, big).amin(2)
            write_alive(ctx, self.target, torch.where(p.mask.any(2), extreme, 0.0))
            return
        sums = ctx.sums()
        total = _as_float(ctx, sums["sum"])
        if self.operation == "sum":
            write_alive(ctx, self.target, total)
            return
        weight = _as_float(ctx, sums["weight"])
        write_alive(ctx, self.target, total / torch.where(weight > 0, weight, 1.0), where=weight > 0)


# ----------------------------------------------------------------------------- Signal
@dataclass(frozen=True, eq=False)
class Signal(NeighborRule):
    """Receive neighbors' broadcasts: ``target += Σ_j s_j · strength · w(d) / count`` over the
    neighbors within ``radius`` (rdpe's pull model: each particle averages what it hears)."""

    source: str = ""
    target: str = ""
    radius: float | Tensor = scalar(0.1, "positive")
    strength: float | Tensor = scalar(1.0)
    falloff: FalloffName | None = None

    def requires(self) -> frozenset[str]:
        return frozenset({self.source, self.target})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        _check_falloff(self, self.falloff)
        _scalar_channel(self, "source", self.source, scene)
        _scalar_channel(self, "target", self.target, scene, kinds=("float",))

    def pair_terms(self) -> tuple[PairTerm, ...]:
        source, falloff = self.source, self.falloff

        def heard(p, strength):
            return p.other(source) * (falloff_weight(falloff, p.dist, p.radius) * strength)

        return (PairTerm("sum", heard, self.radius, {"strength": self.strength}), PairTerm("count", 1.0, self.radius))

    def apply(self, ctx: StepContext) -> None:
        sums = ctx.sums()
        count = _as_float(ctx, sums["count"])
        gain = _as_float(ctx, sums["sum"]) / count.clamp(min=1)
        write_alive(ctx, self.target, read_float(ctx, self.target) + gain, where=count > 0)


# ----------------------------------------------------------------------------- Absorb
@dataclass(frozen=True, eq=False)
class Absorb(NeighborRule):
    """Absorbers take in particles of ``target_type`` within ``radius``: each such particle goes
    to its nearest absorber (ties: the smallest index), which adds its ``source`` channel to its
    own ``target`` channel; the absorbed particle dies. Absorbers are particles of
    ``absorber_type`` (any other type if None). rdpe adds the sum but never kills (its comment
    says it should), so it re-absorbs the same particles every frame; here each is absorbed once.
    """

    target_type: int = 1
    radius: float | Tensor = scalar(0.05, "positive")
    source: str = ""
    target: str = ""
    absorber_type: int | None = None

    def requires(self) -> frozenset[str]:
        return frozenset({"type", "alive", self.source, self.target})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_type(self, "target_type", self.target_type, scene)
        check_type(self, "absorber_type", self.absorber_type, scene, optional=True)
        if self.absorber_type == self.target_type:
            raise ValueError("Absorb.absorber_type: must differ from target_type (a particle cannot absorb its own kind)")
        _scalar_channel(self, "source", self.source, scene)
        _scalar_channel(self, "target", self.target, scene, kinds=("float",))

    def neighbor_radius(self):
        return self.radius

    def _absorber(self, types: Tensor) -> Tensor:
        return types != self.target_type if self.absorber_type is None else types == self.absorber_type

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        types = ctx.state.type
        b, n = types.shape
        alive = ctx.alive()  # alive now: a particle killed earlier in this step absorbs and is absorbed no more
        absorbable = (types == self.target_type) & alive
        # each absorbable particle's nearest absorber (flat index; b*n where none)
        nbr_absorber = p.mask & self._absorber(p.gather(types)) & p.gather(alive)
        if nbr_absorber.shape[2] == 0:  # lists of width 0: nobody has a neighbor
            ctx.report("absorbed", torch.zeros(b, dtype=ctx.dtype, device=ctx.device))
            return
        key = torch.where(nbr_absorber, p.dist2, float("inf"))
        best = key.amin(2, keepdim=True)
        none = b * n
        chosen = torch.where(nbr_absorber & (key == best), p.geometry.index, none).amin(2)
        chosen = torch.where(absorbable, chosen, none)  # [B, N]
        # the absorber the particle chose takes its source: scattered along the particle's own
        # choice, so a neighbor cap (the absorber's list lacking the particle) loses nothing
        source = read_float(ctx, self.source)
        gain = torch.zeros(b * n + 1, dtype=source.dtype, device=source.device)
        # index_put with accumulate is sort-based on CUDA (a fixed order, no float atomics)
        gain = gain.index_put((chosen.reshape(-1),), source.reshape(-1), accumulate=True)[:-1].reshape(b, n)
        write_alive(ctx, self.target, read_float(ctx, self.target) + gain)
        absorbed = chosen < none
        ctx.set("alive", ctx.alive() & ~absorbed)
        ctx.report("absorbed", absorbed.sum(1).to(ctx.dtype))


# ----------------------------------------------------------------------------- contacts
def contact_mask(pairs: PairContext) -> Tensor:
    """rdpe's collision test: ``1e-4 < d < R``."""
    return pairs.mask & (pairs.dist > 1e-4)


class Contacts:
    """rdpe's collision variables for every neighbor slot ``[B, N, K]`` of a particle: ``mask``
    (``1e-4 < d < R``), ``overlap = R - d``, ``normal`` (rdpe's ``neighbor_dir``, from the
    neighbor toward the particle, ``[B, N, K, D]``), ``rel_vel = (v_j - v_i) · normal`` (positive
    when approaching), ``pairs`` (the :class:`PairContext`), ``ctx`` and the resolved ``params``."""

    def __init__(self, pairs: PairContext, params: Mapping[str, Any]) -> None:
        self.pairs, self.ctx = pairs, pairs.ctx
        self.mask = contact_mask(pairs)
        self.overlap = pairs.radius - pairs.dist
        self.normal = -pairs.unit
        own = pairs.ctx.state.vel[:, :, None, :]
        self.rel_vel = ((pairs.vel - own) * self.normal).sum(-1)
        self.params = dict(params)

    def gather(self, values: Tensor) -> Tensor:
        return self.pairs.gather(values)

    def any(self, where: Tensor | None = None) -> Tensor:
        """``[B, N]``: some contact (where ``where [B, N, K]`` holds)."""
        keep = self.mask if where is None else self.mask & where
        return keep.any(2)

    def sum(self, values: Tensor) -> Tensor:
        """Sum of per-contact values ``[B, N, K, ...]`` over the contacts."""
        keep = self.mask.reshape(*self.mask.shape, *([1] * (values.dim() - 3)))
        return torch.where(keep, values, 0.0).sum(2)


@dataclass(frozen=True, eq=False)
class OnCollision(Nested):
    """rdpe's ``OnCollision``: code for the pairs closer than ``radius`` (and beyond 1e-4).

    Two forms:

    * ``action`` (and optionally ``where``): an event. The action (a rule, rules or a function
      of the context, as for :class:`~rdpe_torch.rules.events.OnCondition`) runs for the alive
      particles with at least one contact for which the pair predicate ``where(p)`` holds (a
      pair-term function: ``lambda p: p.other("is_crystal") > 0``). The contacts are counted
      by a pair term, so this form runs on every backend.
    * ``response``: a function ``response(contacts)`` of :class:`Contacts` (padded ``[B, N, K]``
      views with rdpe's ``overlap``, ``rel_vel`` and ``normal``) that may write through
      ``contacts.ctx`` and may return per-contact accelerations ``[B, N, K, D]`` (summed over
      the contacts) or per-particle ones ``[B, N, D]``. It reads the neighbor lists.

    In rdpe the response runs once per contact, in neighbor order, each seeing the previous
    ones' changes; here a particle's contacts are seen at once, from the snapshot.
    """

    radius: float | Tensor = scalar(0.05, "positive")
    action: Action | None = None
    where: Callable | None = None
    response: Callable[[Contacts], Any] | None = None
    channels: tuple[str, ...] = field(default_factory=tuple)
    params: Mapping[str, Any] = field(default_factory=dict)

    def groups(self):
        return (as_rules(self.action, "OnCollision.action"),)

    def requires(self) -> frozenset[str]:
        return super().requires() | frozenset(self.channels)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if (self.action is None) == (self.response is None):
            raise ValueError(f"{type(self).__name__}: give exactly one of action (an event on contact) or response "
                             "(a function of the contacts)")
        if self.response is not None and not callable(self.response):
            raise TypeError(f"{type(self).__name__}.response: expected a function of the contacts")
        if self.where is not None and self.action is None:
            raise ValueError(f"{type(self).__name__}.where: only with an action (a response filters contacts itself)")

    def own_terms(self) -> tuple[PairTerm, ...]:
        if self.action is None:
            return ()
        user = self.where

        def touching(p, **kw):
            return beyond_contact(p) if user is None else beyond_contact(p) & user(p)

        return (PairTerm("contacts", 1.0, self.radius, where=touching),)

    def neighbor_radius(self):
        if self.response is not None:
            inner = super().neighbor_radius()
            return self.radius if inner is None else inner
        return super().neighbor_radius()

    def apply(self, ctx: StepContext) -> None:
        if self.response is not None:
            contacts = Contacts(ctx.pairs(self.radius), {k: resolve(v, ctx.inputs) for k, v in self.params.items()})
            accelerate_returned(ctx, self.response(contacts), contacts.normal.shape, contacts.sum,
                                f"{type(self).__name__}.response", "per-contact")
            return
        hits = ctx.sums()["contacts"]
        run_masked(ctx, self.groups()[0], (hits > 0) & ctx.alive(), "velocity")

    def constrain(self, ctx: StepContext) -> None:
        if self.action is not None:
            run_masked(ctx, self.groups()[0], (ctx.sums()["contacts"] > 0) & ctx.alive(), "position")


@dataclass(frozen=True, eq=False)
class OnCollisionDynamic(OnCollision):
    """rdpe's ``OnCollisionDynamic`` (whose ``params`` are runtime uniforms): an
    :class:`OnCollision` whose ``params`` (numbers, ``[B]`` tensors or Inputs, set each step with
    ``Simulation.set_inputs``) reach the response as ``contacts.params``. rdpe never emits this
    variant (it is missing from ``requires_neighbors``); here it runs."""


# ----------------------------------------------------------------------------- DLA
@dataclass(frozen=True, eq=False)
class DLA(NeighborRule):
    """Diffusion-limited aggregation: a particle of ``mobile_type`` with a ``seed_type`` neighbor
    closer than ``stick_radius`` becomes ``seed_type`` and stops (``v = 0``); the others still
    mobile random-walk, ``v += U(-1, 1)^D · diffusion_strength · dt`` once per step. rdpe adds
    the random kick once per *candidate neighbor* (so isolated particles never move and crowded
    ones jitter more); here it is once per particle. The new type shows from the next step."""

    seed_type: int = 0
    mobile_type: int = 1
    stick_radius: float | Tensor = scalar(0.05, "positive")
    diffusion_strength: float | Tensor = scalar(0.5)

    def requires(self) -> frozenset[str]:
        return frozenset({"type"})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_type(self, "seed_type", self.seed_type, scene)
        check_type(self, "mobile_type", self.mobile_type, scene)

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return (PairTerm("seeds", 1.0, self.stick_radius, own_type=self.mobile_type, neighbor_type=self.seed_type),)

    def apply(self, ctx: StepContext) -> None:
        mobile = (ctx.state.type == self.mobile_type) & ctx.alive()
        stick = mobile & (ctx.sums()["seeds"] > 0)
        walk = mobile & ~stick
        kick = (2 * ctx.uniform(ctx.scene.num_particles, ctx.scene.dim) - 1) * ctx.scalar(self.diffusion_strength)
        vel = torch.where(walk[..., None], ctx.vel + kick * ctx.dt, ctx.vel)
        ctx.vel = torch.where(stick[..., None], 0.0, vel)
        ctx.set("type", torch.where(stick, self.seed_type, ctx.value("type")))


# ----------------------------------------------------------------------------- inbox messaging
@dataclass(frozen=True, eq=False)
class Send(NeighborRule):
    """Messages to neighbors: every particle ``j`` sends ``message(p)`` to each neighbor ``i``
    within ``radius`` (and ``where(p)``, if given), and ``i``'s ``inbox`` channel (``component``
    of it, if a vector channel) becomes the sum of what it was sent this step.

    ``message`` and ``where`` are pair-term functions seen from the receiver: ``p.other(name)``
    reads the sender's channel, ``p.own(name)`` the receiver's, ``p.dist`` their distance (rdpe's
    ``inbox_send(other_idx, ch, p.energy * 0.02 * weight)`` is ``lambda p: p.other("energy") *
    0.02 * (1 - p.dist / 0.1)``). Sends of one step add up; the inbox is rewritten each step
    (rdpe zeroes its inbox every frame): it is an ``"inbox"`` channel, zero in every step until a
    Send writes it, so a Send under a condition leaves zeros, not last step's messages, where the
    condition does not hold. Read it next step, from the snapshot (:class:`Receive`):
    rdpe reads it in the same pass, seeing only the sends of threads that ran earlier.
    """

    inbox: str = "inbox"
    message: Callable = None  # type: ignore[assignment]
    radius: float | Tensor = scalar(0.1, "positive")
    where: Callable | None = None
    component: int | None = None
    params: Mapping[str, Any] = field(default_factory=dict)

    def requires(self) -> frozenset[str]:
        return frozenset({self.inbox})

    def channel_roles(self) -> dict[str, str]:
        """The inbox is rewritten every step (it reads as zeros in a step until a Send writes it)."""
        return {self.inbox: "inbox"}

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_channel(self, "inbox", self.inbox, scene, kinds=("float",))
        width = scene.channels[self.inbox].components
        if width and not (isinstance(self.component, int) and 0 <= self.component < width):
            raise ValueError(f"Send.component: the inbox has {width} components; give one in [0, {width})")
        if not width and self.component is not None:
            raise ValueError("Send.component: the inbox is a scalar channel (no components)")
        if not callable(self.message):
            raise TypeError("Send.message: expected a pair function p -> value (p.other reads the sender)")

    def pair_terms(self) -> tuple[PairTerm, ...]:
        return (PairTerm("received", self.message, self.radius, dict(self.params), where=self.where),)

    def apply(self, ctx: StepContext) -> None:
        received = _as_float(ctx, ctx.sums()["received"])
        base = ctx.value(self.inbox)  # an inbox channel: zeros, or what earlier Sends of this step wrote
        if self.component is None:
            new = base + received
        else:
            new = base.clone()
            new[..., self.component] = new[..., self.component] + received
        write_alive(ctx, self.inbox, new)


@dataclass(frozen=True, eq=False)
class Receive(Rule):
    """Read an inbox from the start-of-step snapshot (what was sent last step):
    ``target = keep · target + gain · inbox`` (``component`` of a vector inbox)."""

    inbox: str = "inbox"
    target: str = ""
    keep: float | Tensor = scalar(1.0)
    gain: float | Tensor = scalar(1.0)
    component: int | None = None

    def requires(self) -> frozenset[str]:
        return frozenset({self.inbox, self.target})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_channel(self, "inbox", self.inbox, scene, kinds=("float",))
        check_channel(self, "target", self.target, scene, kinds=("float",), components=(0,))
        width = scene.channels[self.inbox].components
        if width and not (isinstance(self.component, int) and 0 <= self.component < width):
            raise ValueError(f"Receive.component: the inbox has {width} components; give one in [0, {width})")

    def apply(self, ctx: StepContext) -> None:
        inbox = ctx.state.channels[self.inbox]
        if self.component is not None:
            inbox = inbox[..., self.component]
        value = read_float(ctx, self.target)
        write_alive(ctx, self.target, ctx.scalar(self.keep, 2) * value + ctx.scalar(self.gain, 2) * inbox)
