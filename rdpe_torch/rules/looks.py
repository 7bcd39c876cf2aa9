"""Looks as data: a per-particle ``color`` (RGBA in [0, 1], ``[B, N, 4]``) and ``scale``
(``[B, N]``, 1 = the renderer's base size) channel, and the rules that drive them:
``FadeOut``, ``ShrinkOut``, ``ColorOverLife``, ``ColorBySpeed``, ``ColorByAge``, ``ScaleBySpeed``
(``Grow`` is in :mod:`rdpe_torch.rules.signals`).

rdpe injects ``scale`` into every particle and has an RGB ``#[color]`` field; here a scene has
them only if a rule uses them: the looks rules declare them (:meth:`Rule.declared_channels`), and a
scene's own ``channels=`` entry for ``color`` or ``scale`` (another default) takes precedence.

:data:`COLOR` starts white and opaque, :data:`SCALE` at 1. The renderer
(:class:`rdpe_torch.render.Renderer`) draws a scene's ``color`` channel (alpha blended over the
background) and sizes discs by ``scale`` (0: not drawn). The rules act in the velocity stage, for
alive particles, reading ages from ``age`` and speeds from the running velocity (as rdpe's do).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import torch
from torch import Tensor

from ..channels import Channel
from ..constants import constant
from ..scene import Scene
from .actions import check_channel, write_alive
from .base import Rule
from .checks import check_tensor, scalar
from .context import StepContext

COLOR = Channel("float", 4, default=1.0)
"""The color channel's declaration: RGBA, starting white and opaque."""
SCALE = Channel("float", 0, default=1.0)
"""The scale channel's declaration: starting at 1."""

Color = Sequence[float] | Tensor


def channels_for(rules: Sequence[Rule]) -> dict[str, Channel]:
    """The declarations of ``color`` and ``scale`` that ``rules`` need (to merge into ``channels=``)."""
    needed = frozenset().union(*(r.requires() for r in rules)) if rules else frozenset()
    out = {}
    if "color" in needed:
        out["color"] = COLOR
    if "scale" in needed:
        out["scale"] = SCALE
    return out


def check_color(rule: Rule, name: str, value: Any, scene: Scene) -> None:
    """An RGB or RGBA color: 3 or 4 finite numbers, or a ``[3|4]`` / ``[B, 3|4]`` tensor."""
    where = f"{type(rule).__name__}.{name}"
    if isinstance(value, Tensor):
        if value.shape[-1:] not in ((3,), (4,)) or value.dim() not in (1, 2) or (
                value.dim() == 2 and value.shape[0] not in (1, scene.num_worlds)):
            raise ValueError(f"{where}: expected a [3|4] or [B, 3|4] tensor, got {tuple(value.shape)}")
        check_tensor(where, value, scene)
        if value.numel() and not bool(((value >= 0) & (value <= 1)).all()):
            raise ValueError(f"{where}: expected color components in [0, 1], got values from {float(value.min())} "
                             f"to {float(value.max())}")
        return
    if not (isinstance(value, (list, tuple)) and len(value) in (3, 4)
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and 0 <= v <= 1
                    for v in value)):
        raise ValueError(f"{where}: expected an RGB or RGBA color (3 or 4 numbers in [0, 1]), got {value!r}")


def _missing_hint(name: str) -> str:
    return f"declare it with Simulation(channels={{{name!r}: rdpe_torch.rules.looks.{name.upper()}}})"


def _color(ctx: StepContext, value: Color) -> Tensor:
    """A color parameter as ``[B or 1, 1, C]``."""
    value = value if isinstance(value, Tensor) else constant(tuple(float(v) for v in value), ctx.dtype, ctx.device)
    return value.reshape(1, 1, -1) if value.dim() == 1 else value.reshape(value.shape[0], 1, -1)


def _mix_color(ctx: StepContext, a: Color, b: Color, t: Tensor) -> Tensor:
    """``mix(a, b, t)`` written into the color channel: RGB colors keep the current alpha."""
    ca, cb = _color(ctx, a), _color(ctx, b)
    rgb = ca * (1 - t[..., None]) + cb * t[..., None]
    current = ctx.value("color")
    if rgb.shape[-1] == 3:
        return torch.cat([rgb.expand(*current.shape[:2], 3), current[..., 3:]], -1)
    return rgb.expand_as(current)


def _clamp01(x: Tensor) -> Tensor:
    return x.clamp(0, 1)


def _speed(ctx: StepContext) -> Tensor:
    v = ctx.vel
    return torch.sqrt((v * v).sum(-1))


@dataclass(frozen=True, eq=False)
class _Look(Rule):
    def declared_channels(self) -> dict[str, Channel]:
        return channels_for([self])

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        for name in self.requires():
            if name in ("color", "scale") and name not in scene.channels:
                raise ValueError(f"{type(self).__name__}: the scene has no {name!r} channel; {_missing_hint(name)}")
            if name == "color":
                check_channel(self, "color", "color", scene, kinds=("float",), components=(4,))
            elif name == "scale":
                check_channel(self, "scale", "scale", scene, kinds=("float",), components=(0,))
        for name in ("start", "end", "slow_color", "fast_color", "young_color", "old_color"):
            if hasattr(self, name):
                check_color(self, name, getattr(self, name), scene)


@dataclass(frozen=True, eq=False)
class FadeOut(_Look):
    """``alpha = clamp(1 - age / duration, 0, 1)``. rdpe multiplies the RGB color by this factor
    every frame, so it compounds (``Π (1 - age_k/T)``) and never recovers for a revived particle;
    here the alpha is set from the age, so a revived particle is opaque again."""

    duration: float | Tensor = scalar(1.0, "positive")

    def requires(self) -> frozenset[str]:
        return frozenset({"color", "age"})

    def apply(self, ctx: StepContext) -> None:
        color = ctx.value("color")
        alpha = _clamp01(1 - ctx.value("age") / ctx.scalar(self.duration, 2))
        write_alive(ctx, "color", torch.cat([color[..., :3], alpha[..., None]], -1))


@dataclass(frozen=True, eq=False)
class ShrinkOut(_Look):
    """``scale = clamp(1 - age / duration, 0, 1)``."""

    duration: float | Tensor = scalar(1.0, "positive")

    def requires(self) -> frozenset[str]:
        return frozenset({"scale", "age"})

    def apply(self, ctx: StepContext) -> None:
        write_alive(ctx, "scale", _clamp01(1 - ctx.value("age") / ctx.scalar(self.duration, 2)))


@dataclass(frozen=True, eq=False)
class ColorOverLife(_Look):
    """``color = mix(start, end, clamp(age / duration, 0, 1))`` (RGB colors keep the alpha)."""

    start: Color = (1.0, 1.0, 1.0)
    end: Color = (0.0, 0.0, 0.0)
    duration: float | Tensor = scalar(1.0, "positive")

    def requires(self) -> frozenset[str]:
        return frozenset({"color", "age"})

    def apply(self, ctx: StepContext) -> None:
        t = _clamp01(ctx.value("age") / ctx.scalar(self.duration, 2))
        write_alive(ctx, "color", _mix_color(ctx, self.start, self.end, t))


@dataclass(frozen=True, eq=False)
class ColorByAge(_Look):
    """``color = mix(young_color, old_color, clamp(age / max_age, 0, 1))``."""

    young_color: Color = (1.0, 1.0, 1.0)
    old_color: Color = (0.0, 0.0, 0.0)
    max_age: float | Tensor = scalar(1.0, "positive")

    def requires(self) -> frozenset[str]:
        return frozenset({"color", "age"})

    def apply(self, ctx: StepContext) -> None:
        t = _clamp01(ctx.value("age") / ctx.scalar(self.max_age, 2))
        write_alive(ctx, "color", _mix_color(ctx, self.young_color, self.old_color, t))


@dataclass(frozen=True, eq=False)
class ColorBySpeed(_Look):
    """``color = mix(slow_color, fast_color, clamp(|v| / max_speed, 0, 1))`` (the running velocity)."""

    slow_color: Color = (0.0, 0.0, 1.0)
    fast_color: Color = (1.0, 0.0, 0.0)
    max_speed: float | Tensor = scalar(1.0, "positive")

    def requires(self) -> frozenset[str]:
        return frozenset({"color"})

    def apply(self, ctx: StepContext) -> None:
        t = _clamp01(_speed(ctx) / ctx.scalar(self.max_speed, 2))
        write_alive(ctx, "color", _mix_color(ctx, self.slow_color, self.fast_color, t))


@dataclass(frozen=True, eq=False)
class ScaleBySpeed(_Look):
    """``scale = mix(min_scale, max_scale, clamp(|v| / max_speed, 0, 1))``."""

    min_scale: float | Tensor = scalar(0.5, "nonnegative")
    max_scale: float | Tensor = scalar(2.0, "nonnegative")
    max_speed: float | Tensor = scalar(1.0, "positive")

    def requires(self) -> frozenset[str]:
        return frozenset({"scale"})

    def apply(self, ctx: StepContext) -> None:
        t = _clamp01(_speed(ctx) / ctx.scalar(self.max_speed, 2))
        lo, hi = ctx.scalar(self.min_scale, 2), ctx.scalar(self.max_scale, 2)
        write_alive(ctx, "scale", lo * (1 - t) + hi * t)
