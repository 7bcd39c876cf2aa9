"""Slot life: the one place where a slot of the fixed pool dies or is revived.

Every change of the ``alive`` channel goes through :meth:`StepContext.set` (``Lifetime``,
``Die``, ``Absorb``, the emitters, ``SubEmitter``, the quarantine of non-finite particles, a
user's ``Custom``), which hands it to :func:`change_alive`. There, in this order:

1. **A slot that died in this step is not revived in this step** (it is free again from the next
   step). A revival of such a slot is refused and counted in
   ``Simulation.diagnostics["rules[i].refused_revivals"]``; the built-in emitters never ask for
   one, as they fill :func:`free_slots` only. Hence every slot has at most one death and one
   birth per step (a birth first, for a slot that was dead at the start), and
   ``alive after = alive before + births - deaths`` holds for every step.
2. The step's deaths and births are recorded (``ctx.changes.died``, ``ctx.changes.born``):
   ``OnDeath``, ``OnSpawn`` and a death-triggered ``SubEmitter`` read them (:func:`died`,
   :func:`born`), so a death is seen by every event rule after it even where the slot's alive
   flag was restored by something later in the step.
3. On a death or a birth, every ``"partners"`` channel (a bond list, see
   :mod:`rdpe_torch.channels`) is cleared on both sides: the slot's own entries and every
   entry of another slot pointing at it become -1. A new particle starts unbonded, and no
   survivor keeps a bond to a stranger.
4. On a birth, every user channel of the slot goes back to its declared default and ``age``
   to 0 (a revived particle is a new one: an Agent's state, a color, a counter start afresh).
   A reviver sets what the newborn inherits after reviving it (``Emitter``: age and type;
   ``SubEmitter``: type, scale and the parent's or its own color).
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, Iterable, Mapping

import torch
from torch import Tensor

from ..channels import Channel

if TYPE_CHECKING:
    from .context import StepContext

NO_PARTNER = -1


# ----------------------------------------------------------------------------- roles
def _walk(value: Any, seen: set | None = None) -> Iterable[Any]:
    """Every rule inside ``value`` (rules, nested rules, tuples, lists, dicts)."""
    seen = set() if seen is None else seen
    if id(value) in seen:
        return
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        seen.add(id(value))
        yield value
        for f in dataclasses.fields(value):
            yield from _walk(getattr(value, f.name), seen)
    elif isinstance(value, (tuple, list)):
        for v in value:
            yield from _walk(v, seen)
    elif isinstance(value, Mapping):
        for v in value.values():
            yield from _walk(v, seen)


def mark_roles(channels: Mapping[str, Channel], rules: Iterable[Any]) -> dict[str, Channel]:
    """``channels`` with the roles that ``rules`` (and the rules inside them) give their channels
    (a rule's optional ``channel_roles() -> {name: role}``). A channel a rule needs but the scene
    lacks is left for the rule's own validation to report; two roles for one channel are an error."""
    out = dict(channels)
    for rule in _walk(list(rules)):
        roles = getattr(rule, "channel_roles", None)
        if not callable(roles):
            continue
        for name, role in roles().items():
            spec = out.get(name)
            if spec is None or spec.role == role:
                continue
            if spec.role is not None:
                raise ValueError(f"channels[{name!r}]: has the role {spec.role!r}, but {type(rule).__name__} uses it "
                                 f"as {role!r}")
            try:
                out[name] = dataclasses.replace(spec, role=role)
            except ValueError:
                continue  # the wrong kind or width: the rule's validation names it
    return out


def partner_channels(scene: Any) -> list[str]:
    """The names of the scene's ``"partners"`` channels."""
    return [name for name, spec in scene.channels.items() if spec.role == "partners"]


def check_partners(scene: Any, state: Any, rules: Iterable[Any], when: str) -> None:
    """Every entry of every partners channel of ``state`` is -1 or a slot index in ``[0, N)``
    (one host sync per channel); the error names the channel and the rules that read it."""
    n = scene.num_particles
    for name in partner_channels(scene):
        value = state.channels.get(name)
        if value is None or value.numel() == 0 or (value.is_cuda and torch.cuda.is_current_stream_capturing()):
            continue
        bad = (value < NO_PARTNER) | (value >= n)
        if bool(bad.any()):
            users = [f"rules[{i}] ({r.label})" for i, r in enumerate(rules)
                     if any(name in (getattr(x, "channel_roles", lambda: {})() or {}) for x in _walk(r))]
            w, i, k = (int(v) for v in bad.nonzero()[0])
            raise ValueError(f"{when}: channel {name!r} (read by {', '.join(users) or 'no rule'}) holds partner index "
                             f"{int(value[w, i, k])} at (world {w}, particle {i}, entry {k}); expected -1 (none) or a "
                             f"slot in [0, {n})")


# ----------------------------------------------------------------------------- the step's deaths and births
def died(ctx: "StepContext") -> Tensor:
    """``[B, N]`` bool: the slots that died in this step so far."""
    found = ctx.changes.died
    return found if found is not None else torch.zeros_like(ctx.alive())


def born(ctx: "StepContext") -> Tensor:
    """``[B, N]`` bool: the slots revived in this step so far."""
    found = ctx.changes.born
    return found if found is not None else torch.zeros_like(ctx.alive())


def free_slots(ctx: "StepContext") -> Tensor:
    """``[B, N]`` bool: the slots a reviver may fill now (dead, and not dead of this step)."""
    free = ~ctx.alive()
    return free if ctx.changes.died is None else free & ~ctx.changes.died


def change_alive(ctx: "StepContext", new: Tensor) -> None:
    """Set the alive channel to ``new [B, N]`` (bool) as the module describes."""
    changes = ctx.changes
    old = ctx.alive()
    new = new.to(torch.bool)
    revived = ~old & new
    before = changes.died
    if before is not None:
        refused = revived & before
        new = new & ~refused
        revived = revived & ~before
        ctx.report("refused_revivals", refused.sum(1).to(ctx.dtype))
    gone = old & ~new
    if before is not None:
        gone = gone & ~before  # a dying slot shown alive to an OnDeath action dies once
    changes.edits["alive"] = new
    changes.died = gone if before is None else before | gone
    changes.born = revived if changes.born is None else changes.born | revived
    clear_partners(ctx, gone | revived)
    reset_slots(ctx, revived)


def clear_partners(ctx: "StepContext", slots: Tensor) -> None:
    """Clear the entries of ``slots [B, N]`` and every entry pointing at them in every partners channel."""
    for name in partner_channels(ctx.scene):
        if name not in ctx.state.channels:
            continue
        index = ctx.value(name)
        b, n, k = index.shape
        safe = index.long().clamp(0, max(n - 1, 0))
        points = torch.gather(slots, 1, safe.reshape(b, n * k)).reshape(b, n, k) & (index >= 0)
        cleared = points | slots[..., None]
        ctx.changes.edits[name] = torch.where(cleared, torch.full((), NO_PARTNER, dtype=index.dtype,
                                                                   device=index.device), index)


def reset_slots(ctx: "StepContext", slots: Tensor) -> None:
    """The user channels of ``slots [B, N]`` back to their declared defaults, ``age`` to 0."""
    state = ctx.state
    if state.age is not None:
        age = ctx.value("age")
        ctx.changes.edits["age"] = torch.where(slots, torch.zeros((), dtype=age.dtype, device=age.device), age)
    for name, spec in ctx.scene.channels.items():
        if name not in state.channels or spec.role == "partners":
            continue
        value = ctx.value(name)
        m = slots if value.dim() == 2 else slots[..., None]
        ctx.changes.edits[name] = torch.where(m, torch.full((), spec.default, dtype=value.dtype, device=value.device),
                                              value)


def merge_life(parent: "StepContext", child: "StepContext", mask: Tensor) -> None:
    """After a masked child's changes were merged (``StepContext.merge``): take its deaths and births
    where ``mask`` holds, and clear the partners of the new ones outside the mask too (the merge
    kept only the masked rows of the partners channels)."""
    mine, theirs = parent.changes, child.changes
    if theirs.died is mine.died and theirs.born is mine.born:
        return
    fresh = []
    for attr in ("died", "born"):
        value = getattr(theirs, attr)
        if value is None or value is getattr(mine, attr):
            continue
        value = value & mask
        own = getattr(mine, attr)
        fresh.append(value if own is None else value & ~own)
        setattr(mine, attr, value if own is None else own | value)
    if fresh:
        clear_partners(parent, fresh[0] if len(fresh) == 1 else fresh[0] | fresh[1])
