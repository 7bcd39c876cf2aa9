"""Lifecycles: sub-emitters (children spawned from a parent's state on its death or on an event)
and rdpe's lifecycle builder with its presets (fire, fountain, explosion, smoke, sparkler, rain).

The pool is fixed, as in rdpe: children revive dead slots. A :class:`SubEmitter` acts in the
position stage, after the step's deaths, and gives each of its events ``count`` children in the
lowest-indexed free slots (dead slots that did not die in this step: a dying parent's slot, and
any slot that died in this step, is free from the next step on), events in index order;
children it cannot place are counted in ``Simulation.diagnostics["rules[i].unmet_children"]``
(never dropped silently). rdpe probes up to 100 slots per child without a lock, so two events
can claim the same slot, and skips children it does not find room for.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Sequence

import torch
from torch import Tensor

from ..channels import Channel
from ..constants import constant
from ..scene import Scene
from ..spawn import Spawner, SpawnContext
from .actions import Condition, check_callable, evaluate
from .base import Rule
from .checks import scalar
from .context import StepContext
from .lifecycle import Age, Burst, Emitter, Lifetime, random_directions
from .looks import COLOR, SCALE, ColorOverLife, FadeOut, ShrinkOut, check_color
from .slots import died, free_slots
from .types import check_type


def _up_cone(ctx: StepContext, spread, stream: int) -> Tensor:
    """``[B, N, D]`` unit vectors uniform on the cap within ``spread`` radians of +y (2D: within
    ``spread`` of +y in the plane)."""
    n, d = ctx.scene.num_particles, ctx.scene.dim
    if d == 2:
        angle = (2 * ctx.uniform(n, stream=stream) - 1) * spread
        return torch.stack([torch.sin(angle), torch.cos(angle)], -1)
    cos_max = torch.cos(spread) if isinstance(spread, Tensor) else math.cos(spread)
    cos_t = 1 - ctx.uniform(n, stream=stream) * (1 - cos_max)
    sin_t = torch.sqrt((1 - cos_t * cos_t).clamp(min=0))
    theta = 2 * math.pi * ctx.uniform(n, stream=stream + 1)
    return torch.stack([sin_t * torch.cos(theta), cos_t, sin_t * torch.sin(theta)], -1)


@dataclass(frozen=True, eq=False)
class SubEmitter(Rule):
    """Spawn ``count`` children per event of a parent of ``parent_type`` (any type if None).

    Events: the parent's death in this step (``condition=None``, rdpe's ``OnDeath`` trigger), or
    every step in which ``condition(ctx)`` holds for an alive parent (rdpe's ``OnCondition``
    trigger; the parent lives on). Each child starts at the parent's position (plus a random
    offset of ``spawn_radius``), with velocity ``inherit_velocity · v_parent + speed · u``, ``u``
    uniform within ``spread`` radians of +y (rdpe: a polar angle uniform in ``[0, spread]``, which
    crowds the axis), ``speed`` uniform in ``(low, high)``; it gets ``age = 0``, type
    ``child_type``, ``scale = 1`` and ``child_color`` (or the parent's color) where those exist.
    rdpe's ``child_lifetime`` does nothing; give children a Lifetime rule instead.
    """

    parent_type: int | None = None
    child_type: int = 0
    count: int = 10
    speed: tuple[float, float] = (0.5, 1.5)
    spread: float | Tensor = scalar(math.pi, "nonnegative")
    inherit_velocity: float | Tensor = scalar(0.3, "fraction")
    spawn_radius: float | Tensor = scalar(0.0, "nonnegative")
    child_color: Sequence[float] | Tensor | None = None
    condition: Condition | None = None

    def requires(self) -> frozenset[str]:
        need = {"alive"}
        if self.parent_type is not None or self.child_type:
            need.add("type")
        if self.child_color is not None:
            need.add("color")
        return frozenset(need)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_type(self, "parent_type", self.parent_type, scene, optional=True)
        check_type(self, "child_type", self.child_type, scene)
        if not (isinstance(self.count, int) and not isinstance(self.count, bool) and self.count >= 1):
            raise ValueError(f"SubEmitter.count: expected an int >= 1, got {self.count!r}")
        low, high = self.speed if isinstance(self.speed, (tuple, list)) and len(self.speed) == 2 else (None, None)
        if not (isinstance(low, (int, float)) and isinstance(high, (int, float)) and 0 <= low <= high):
            raise ValueError(f"SubEmitter.speed: expected (low, high) with 0 <= low <= high, got {self.speed!r}")
        check_callable(self, "condition", self.condition, optional=True)
        if self.child_color is not None:
            check_color(self, "child_color", self.child_color, scene)

    def events(self, ctx: StepContext) -> Tensor:
        """``[B, N]`` parents with an event this step."""
        if self.condition is None:
            hit = died(ctx)  # every death of this step so far (see rules.slots)
        else:
            hit = ctx.alive() & evaluate(self, "condition", self.condition, ctx)
        if self.parent_type is not None:
            hit = hit & (ctx.state.type == self.parent_type)
        return hit

    def constrain(self, ctx: StepContext) -> None:
        b, n = ctx.scene.num_worlds, ctx.scene.num_particles
        events = self.events(ctx)
        free = free_slots(ctx) & ~events
        wanted = events.sum(1, keepdim=True) * self.count  # [B, 1]
        slot_rank = torch.cumsum(free.to(torch.int64), 1) - 1
        child = free & (slot_rank < wanted)
        # the parent of the slot holding child c is event c // count, in index order
        order = torch.argsort((~events).to(torch.int8), dim=1, stable=True)  # events first
        parent_rank = torch.where(child, torch.div(slot_rank, self.count, rounding_mode="floor"), 0)
        parent = torch.gather(order, 1, parent_rank)
        gather = lambda values: torch.gather(values, 1, parent[..., None].expand(-1, -1, values.shape[-1]))  # noqa: E731
        pos, vel = gather(ctx.pos), gather(ctx.vel)
        low, high = (float(v) for v in self.speed)
        speed = low + (high - low) * ctx.uniform(n, stream=11)
        new_vel = vel * ctx.scalar(self.inherit_velocity) + _up_cone(ctx, ctx.scalar(self.spread, 2), 12) * speed[..., None]
        new_pos = pos + random_directions(ctx, stream=14) * ctx.scalar(self.spawn_radius)
        m = child[..., None]
        ctx.pos = torch.where(m, new_pos, ctx.pos)
        ctx.vel = torch.where(m, new_vel, ctx.vel)
        ctx.set("alive", ctx.alive() | child)
        if ctx.state.age is not None:
            ctx.set("age", torch.where(child, 0.0, ctx.value("age")))
        if ctx.state.type is not None:
            ctx.set("type", torch.where(child, self.child_type, ctx.value("type")))
        if "scale" in ctx.state.channels:
            ctx.set("scale", torch.where(child, 1.0, ctx.value("scale")))
        if "color" in ctx.state.channels:
            color = ctx.value("color")
            if self.child_color is not None:
                c = self.child_color
                c = c if isinstance(c, Tensor) else constant(tuple(float(v) for v in c), ctx.dtype, ctx.device)
                c = c.reshape(-1 if c.dim() == 2 else 1, 1, c.shape[-1])
                if c.shape[-1] == 3:
                    c = torch.cat([c, torch.ones_like(c[..., :1])], -1)
                new_color = c.expand_as(color)
            else:
                new_color = gather(color)
            ctx.set("color", torch.where(m, new_color, color))
        ctx.report("unmet_children", (wanted[:, 0] - child.sum(1)).to(ctx.dtype))


# ----------------------------------------------------------------------------- the builder
@dataclass(frozen=True)
class Lifecycle:
    """rdpe's lifecycle builder: ``rules()`` gives, in rdpe's order, ``Age``, ``Lifetime``,
    ``FadeOut``, ``ShrinkOut``, ``ColorOverLife`` (those configured) and the emitters;
    ``spawn(base)`` makes every particle start dead when ``start_dead``; ``channels()`` the
    ``color``/``scale`` declarations the rules need.

    ``lifetime_range=(a, b)`` uses the midpoint, as rdpe does (one lifetime for all particles).
    """

    lifetime: float | None = None
    lifetime_range: tuple[float, float] | None = None
    fade_out: bool = False
    shrink_out: bool = False
    color_over_life: tuple[Sequence[float], Sequence[float]] | None = None
    emitters: tuple[Rule, ...] = ()
    start_dead: bool = False

    def with_lifetime(self, seconds: float) -> "Lifecycle":
        return replace(self, lifetime=seconds, lifetime_range=None)

    def with_emitter(self, emitter: Rule) -> "Lifecycle":
        return replace(self, emitters=self.emitters + (emitter,))

    @property
    def seconds(self) -> float | None:
        if self.lifetime_range is not None:
            a, b = self.lifetime_range
            return (a + b) / 2
        return self.lifetime

    def rules(self) -> list[Rule]:
        seconds = self.seconds
        if seconds is None and (self.fade_out or self.shrink_out or self.color_over_life):
            raise ValueError("Lifecycle: fade_out, shrink_out and color_over_life need a lifetime")
        out: list[Rule] = [Age()]
        if seconds is not None:
            out.append(Lifetime(seconds))
            if self.fade_out:
                out.append(FadeOut(seconds))
            if self.shrink_out:
                out.append(ShrinkOut(seconds))
            if self.color_over_life is not None:
                start, end = self.color_over_life
                out.append(ColorOverLife(tuple(start), tuple(end), seconds))
        return out + list(self.emitters)

    def channels(self) -> dict[str, Channel]:
        out = {}
        if self.fade_out or self.color_over_life is not None:
            out["color"] = COLOR
        if self.shrink_out:
            out["scale"] = SCALE
        return out

    def spawn(self, base: Spawner) -> Spawner:
        if not self.start_dead:
            return base

        def spawn(ctx: SpawnContext) -> dict[str, Tensor]:
            out = dict(base(ctx))
            scene = ctx.scene
            out["alive"] = torch.zeros(scene.num_worlds, scene.num_particles, dtype=torch.bool, device=scene.device)
            return out

        return spawn

    # rdpe's presets (lifecycle.rs 111-300), 3D vectors; 2D scenes take the first two components
    @staticmethod
    def fire(position: Sequence[float], rate: float) -> "Lifecycle":
        return Lifecycle(1.5, None, True, True, ((1.0, 0.9, 0.3), (0.8, 0.2, 0.0)),
                         (_cone(position, 0.8, 0.4, rate),), True)

    @staticmethod
    def fountain(position: Sequence[float], rate: float) -> "Lifecycle":
        return Lifecycle(3.0, None, True, False, ((0.7, 0.85, 1.0), (0.2, 0.4, 0.8)),
                         (_cone(position, 2.5, 0.2, rate),), True)

    @staticmethod
    def explosion(position: Sequence[float], count: int) -> "Lifecycle":
        return Lifecycle(1.2, None, True, True, ((1.0, 1.0, 0.8), (1.0, 0.3, 0.0)),
                         (Burst(position=tuple(position), count=count, speed=3.0),), True)

    @staticmethod
    def smoke(position: Sequence[float], rate: float) -> "Lifecycle":
        return Lifecycle(4.0, None, True, False, ((0.4, 0.4, 0.4), (0.15, 0.15, 0.15)),
                         (_cone(position, 0.3, 0.6, rate),), True)

    @staticmethod
    def sparkler(position: Sequence[float], rate: float) -> "Lifecycle":
        return Lifecycle(0.5, None, True, True, ((1.0, 1.0, 1.0), (1.0, 0.6, 0.1)),
                         (Emitter(shape="sphere", position=tuple(position), radius=0.02, speed=2.0, rate=rate),), True)

    @staticmethod
    def rain(rate: float, dim: int = 3) -> "Lifecycle":
        lower, upper = (-1.0, 0.9, -1.0)[:dim], (1.0, 1.0, 1.0)[:dim]
        return Lifecycle(2.0, None, False, False, ((0.6, 0.7, 0.9), (0.4, 0.5, 0.7)),
                         (Emitter(shape="box", lower=lower, upper=upper, velocity=(0.0, -2.0, 0.0)[:dim], rate=rate),), True)


def _cone(position: Sequence[float], speed: float, spread: float, rate: float) -> Emitter:
    up = (0.0, 1.0, 0.0)[:len(position)]
    return Emitter(shape="cone", position=tuple(position), direction=up, speed=speed, spread=spread, rate=rate)
