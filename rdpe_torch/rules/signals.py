"""Per-particle signal processing on channels (rdpe's scalar rules, ``rules.rs`` 5775-5900):
``Lerp``, ``Smooth``, ``Decay``, ``Tween``, ``Threshold``, ``Hysteresis``, ``Latch``, ``Edge``,
``Select``, ``Blend``, ``Noise``, ``Remap``, ``Clamp``, ``Quantize``, ``Modulo``, ``Copy``,
``CopyField``, the fuzzy gates ``And``, ``Or``, ``Not``, ``Xor``, ``Refractory`` and ``Grow``.

Each reads channels as they stand in the step (``ctx.value``: the edits of earlier rules
included, like rdpe's sequential ``p.field`` updates), computes in the scene's float dtype, and
writes its output channel for alive particles only (rdpe skips dead slots); the value is cast to
the output's kind (an int channel truncates toward zero, a bool channel is ``value != 0``). Vector
channels ``[B, N, C]`` are handled component-wise. All act in the velocity stage.

Operands named ``target``, ``threshold``... may be numbers, ``[B]`` tensors or Inputs; where
rdpe pastes a WGSL expression (``Lerp.target``), a channel name is accepted too.

Rates: ``Lerp``, ``Smooth``, ``Decay``, ``Grow`` are per second (dt-scaled, as in rdpe);
``Noise`` and ``Refractory`` act per step, as rdpe's act per frame (so they depend on ``dt``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor

from ..scene import Scene
from .actions import (
    Condition,
    check_callable,
    check_channel,
    check_operand,
    evaluate,
    full_like,
    operand,
    read_float,
    write_alive,
)
from .base import Rule
from .checks import scalar
from .context import StepContext
from .noise import noise_seed, noise_values


def mix(a, b, t):
    """WGSL's ``mix(a, b, t) = a (1 - t) + b t``."""
    return a * (1 - t) + b * t


def _wide(value: Any) -> Any:
    """A scalar operand in float64 (tensors converted; numbers as they are)."""
    return value.to(torch.float64) if isinstance(value, Tensor) else value


def _like(value: Any, ref: Tensor) -> Any:
    """A per-world ``[B, 1]`` operand broadcast against a ``[B, N, C]`` channel."""
    if isinstance(value, Tensor) and ref.dim() == 3 and value.dim() == 2:
        return value[..., None]
    return value


@dataclass(frozen=True, eq=False)
class _OneChannel(Rule):
    """A rule that rewrites one channel from its own value: ``channel = f(channel)``."""

    channel: str = ""

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel} | {v for v in self._operands() if isinstance(v, str)})

    def _operands(self) -> tuple:
        return ()

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_channel(self, "channel", self.channel, scene)

    def new_value(self, ctx: StepContext, value: Tensor) -> Tensor:
        raise NotImplementedError

    def apply(self, ctx: StepContext) -> None:
        write_alive(ctx, self.channel, self.new_value(ctx, read_float(ctx, self.channel)))


def _op(ctx: StepContext, value: Any, ref: Tensor) -> Any:
    return _like(operand(ctx, value), ref)


@dataclass(frozen=True, eq=False)
class Lerp(_OneChannel):
    """``f = mix(f, target, clamp(rate dt, 0, 1))``: approach ``target`` (a number or a channel)
    at ``rate`` per second, never overshooting."""

    target: Any = 0.0
    rate: float | Tensor = scalar(1.0, "nonnegative")

    def _operands(self):
        return (self.target,)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_operand(self, "target", self.target, scene)

    def new_value(self, ctx, value):
        t = (ctx.scalar(self.rate, 2) * ctx.dt)
        t = t.clamp(0, 1) if isinstance(t, Tensor) else min(max(t, 0.0), 1.0)
        return mix(value, _op(ctx, self.target, value), _like(t, value))


@dataclass(frozen=True, eq=False)
class Smooth(Lerp):
    """``f = mix(f, target, rate dt)`` (unclamped: overshoots for ``rate dt > 1``, as rdpe's)."""

    def new_value(self, ctx, value):
        return mix(value, _op(ctx, self.target, value), _like(ctx.scalar(self.rate, 2) * ctx.dt, value))


@dataclass(frozen=True, eq=False)
class Decay(_OneChannel):
    """``f *= rate ** dt``: ``rate`` is the fraction kept per second (0.5 halves it each second)."""

    rate: float | Tensor = scalar(0.5, "nonnegative")

    def new_value(self, ctx, value):
        rate = ctx.param(self.rate, 2)
        return value * _like(torch.pow(rate.to(ctx.dtype), ctx.dt), value)


@dataclass(frozen=True, eq=False)
class Tween(_OneChannel):
    """``f = mix(start, end, clamp(timer / duration, 0, 1))``, ``timer`` a float channel of
    seconds (advanced elsewhere, e.g. by an Agent's timer). rdpe's ``from``/``to``."""

    start: float | Tensor = scalar(0.0)
    end: float | Tensor = scalar(1.0)
    duration: float | Tensor = scalar(1.0, "positive")
    timer: str = "age"

    def _operands(self):
        return (self.timer,)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_channel(self, "timer", self.timer, scene, kinds=("float",), components=(0,))

    def new_value(self, ctx, value):
        t = (read_float(ctx, self.timer) / ctx.scalar(self.duration, 2)).clamp(0, 1)
        return mix(_like(ctx.scalar(self.start, 2), value), _like(ctx.scalar(self.end, 2), value), _like(t, value))


@dataclass(frozen=True, eq=False)
class Remap(_OneChannel):
    """``f = out_min + (f - in_min) / (in_max - in_min) (out_max - out_min)`` (no clamp)."""

    in_min: float | Tensor = scalar(0.0)
    in_max: float | Tensor = scalar(1.0)
    out_min: float | Tensor = scalar(0.0)
    out_max: float | Tensor = scalar(1.0)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if isinstance(self.in_min, (int, float)) and isinstance(self.in_max, (int, float)) and self.in_min == self.in_max:
            raise ValueError("Remap.in_max: must differ from in_min (rdpe divides by in_max - in_min)")

    def new_value(self, ctx, value):
        lo, hi = (_like(ctx.scalar(v, 2), value) for v in (self.in_min, self.in_max))
        out_lo, out_hi = (_like(ctx.scalar(v, 2), value) for v in (self.out_min, self.out_max))
        return out_lo + (value - lo) / (hi - lo) * (out_hi - out_lo)


@dataclass(frozen=True, eq=False)
class Clamp(_OneChannel):
    """``f = clamp(f, min, max)``."""

    min: float | Tensor = scalar(0.0)
    max: float | Tensor = scalar(1.0)

    def new_value(self, ctx, value):
        lo, hi = (_like(ctx.scalar(v, 2), value) for v in (self.min, self.max))
        return torch.minimum(torch.maximum(value, full_like(lo, value)), full_like(hi, value))


@dataclass(frozen=True, eq=False)
class Quantize(_OneChannel):
    """``f = floor(f / step) step``."""

    step: float | Tensor = scalar(0.1, "positive")

    def new_value(self, ctx, value):
        step = _like(ctx.scalar(self.step, 2), value)
        return torch.floor(value / step) * step


@dataclass(frozen=True, eq=False)
class Modulo(_OneChannel):
    """Wrap ``f`` into ``[min, max)``: ``min + fmod(fmod(f - min, r) + r, r)``, ``r = max - min``."""

    min: float | Tensor = scalar(0.0)
    max: float | Tensor = scalar(1.0)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if isinstance(self.min, (int, float)) and isinstance(self.max, (int, float)) and not self.max > self.min:
            raise ValueError(f"Modulo.max: expected max > min, got min={self.min}, max={self.max}")

    def new_value(self, ctx, value):
        lo, hi = (_like(ctx.param(v, 2), value) for v in (self.min, self.max))
        r = hi - lo
        return lo + torch.fmod(torch.fmod(value - lo, r) + r, r)


@dataclass(frozen=True, eq=False)
class Noise(_OneChannel):
    """``f += amplitude · noise(x · frequency + t · time_scale)`` every step (rdpe: every frame;
    the noise is Turbulence's seeded gradient noise, scaled to rdpe's amplitude, std 0.372)."""

    amplitude: float | Tensor = scalar(0.1)
    frequency: float | Tensor = scalar(1.0)
    time_scale: float | Tensor = scalar(1.0)

    def new_value(self, ctx, value):
        t = ctx.state.time.to(ctx.dtype) + ctx.dt  # rdpe's uniforms.time: the step's end
        q = ctx.state.pos * ctx.scalar(self.frequency) + (t.reshape(-1, 1, 1) * ctx.scalar(self.time_scale))
        n = noise_values(ctx, q, noise_seed(ctx, 3))
        return value + _like(n * ctx.scalar(self.amplitude, 2), value)


@dataclass(frozen=True, eq=False)
class Grow(Rule):
    """``scale = clamp(scale + rate dt, min, max)`` on the float channel ``channel`` (rdpe's
    ``p.scale``; the renderer draws it as the particle's size)."""

    rate: float | Tensor = scalar(0.1)
    min: float | Tensor = scalar(0.0)
    max: float | Tensor = scalar(2.0)
    channel: str = "scale"

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel})

    def declared_channels(self) -> dict:
        from .looks import SCALE  # noqa: PLC0415

        return {"scale": SCALE} if self.channel == "scale" else {}

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_channel(self, "channel", self.channel, scene, kinds=("float",))
        low, high = self.min, self.max
        if isinstance(low, Tensor) and isinstance(high, Tensor) and low.shape == high.shape:
            if bool((low > high).any()):
                raise ValueError(f"Grow.min: expected min <= max, got min {low.tolist()} and max {high.tolist()}")
        elif isinstance(low, (int, float)) and isinstance(high, (int, float)) and low > high:
            raise ValueError(f"Grow.min: expected min <= max, got min {low!r} and max {high!r}")

    def apply(self, ctx: StepContext) -> None:
        value = read_float(ctx, self.channel)
        grown = value + _like(ctx.scalar(self.rate, 2), value) * ctx.dt
        lo, hi = (_like(ctx.param(v, 2), value) for v in (self.min, self.max))
        write_alive(ctx, self.channel, torch.minimum(torch.maximum(grown, lo), hi))


# ----------------------------------------------------------------------------- input -> output
@dataclass(frozen=True, eq=False)
class _InOut(Rule):
    """A rule writing the channel named by the field ``output_field`` from the channels named by
    the fields ``input_fields``."""

    input_fields: ClassVar[tuple[str, ...]] = ()
    output_field: ClassVar[str] = "output"

    def requires(self) -> frozenset[str]:
        return frozenset(getattr(self, f) for f in (*self.input_fields, self.output_field))

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        for f in self.input_fields:
            check_channel(self, f, getattr(self, f), scene)
        check_channel(self, self.output_field, getattr(self, self.output_field), scene)


@dataclass(frozen=True, eq=False)
class Threshold(_InOut):
    """``output = above if input >= threshold else below`` (a step function)."""

    input: str = ""
    output: str = ""
    threshold: float | Tensor = scalar(0.5)
    above: float | Tensor = scalar(1.0)
    below: float | Tensor = scalar(0.0)

    input_fields: ClassVar[tuple[str, ...]] = ("input",)

    def apply(self, ctx):
        x = read_float(ctx, self.input)
        on = x >= _like(ctx.scalar(self.threshold, 2), x)
        above = full_like(_like(ctx.scalar(self.above, 2), x), x)
        below = full_like(_like(ctx.scalar(self.below, 2), x), x)
        write_alive(ctx, self.output, torch.where(on, above, below))


@dataclass(frozen=True, eq=False)
class Hysteresis(_InOut):
    """A Schmitt trigger: ``output = on_value`` where ``input > high``, ``off_value`` where
    ``input < low``, unchanged in between."""

    input: str = ""
    output: str = ""
    low: float | Tensor = scalar(0.3)
    high: float | Tensor = scalar(0.7)
    on_value: float | Tensor = scalar(1.0)
    off_value: float | Tensor = scalar(0.0)

    input_fields: ClassVar[tuple[str, ...]] = ("input",)

    def apply(self, ctx):
        x = read_float(ctx, self.input)
        out = read_float(ctx, self.output)
        hi = x > _like(ctx.scalar(self.high, 2), x)
        lo = x < _like(ctx.scalar(self.low, 2), x)
        on = full_like(_like(ctx.scalar(self.on_value, 2), x), x)
        off = full_like(_like(ctx.scalar(self.off_value, 2), x), x)
        write_alive(ctx, self.output, torch.where(hi, on, torch.where(lo, off, out)))


@dataclass(frozen=True, eq=False)
class Latch(_InOut):
    """An SR flip-flop: ``output = reset_value`` where ``reset(ctx)``, else ``set_value`` where
    ``set(ctx)``, else unchanged (reset wins). Conditions are functions ``ctx -> [B, N] bool``."""

    output: str = ""
    set_condition: Condition = None  # type: ignore[assignment]
    reset_condition: Condition = None  # type: ignore[assignment]
    set_value: float | Tensor = scalar(1.0)
    reset_value: float | Tensor = scalar(0.0)

    def validate(self, scene):
        super().validate(scene)
        check_callable(self, "set_condition", self.set_condition)
        check_callable(self, "reset_condition", self.reset_condition)

    def apply(self, ctx):
        out = read_float(ctx, self.output)
        reset = evaluate(self, "reset_condition", self.reset_condition, ctx)
        on = evaluate(self, "set_condition", self.set_condition, ctx)
        if out.dim() == 3:
            reset, on = reset[..., None], on[..., None]
        sv = full_like(_like(ctx.scalar(self.set_value, 2), out), out)
        rv = full_like(_like(ctx.scalar(self.reset_value, 2), out), out)
        write_alive(ctx, self.output, torch.where(reset, rv, torch.where(on, sv, out)))


@dataclass(frozen=True, eq=False)
class Edge(_InOut):
    """An edge detector: ``output = 1`` in the step where ``input`` crosses ``threshold`` upward
    (``rising``: ``prev < thr <= input``) or downward (``falling``: ``prev >= thr > input``), else 0;
    then ``prev = input`` (the channel ``prev`` remembers the last step's input)."""

    input: str = ""
    prev: str = ""
    output: str = ""
    threshold: float | Tensor = scalar(0.5)
    rising: bool = True
    falling: bool = False

    input_fields: ClassVar[tuple[str, ...]] = ("input", "prev",)

    def apply(self, ctx):
        x = read_float(ctx, self.input)
        before = read_float(ctx, self.prev)
        thr = _like(ctx.scalar(self.threshold, 2), x)
        hit = torch.zeros_like(x, dtype=torch.bool)
        if self.rising:
            hit = hit | ((before < thr) & (x >= thr))
        if self.falling:
            hit = hit | ((before >= thr) & (x < thr))
        write_alive(ctx, self.output, hit.to(ctx.dtype))
        write_alive(ctx, self.prev, x)


@dataclass(frozen=True, eq=False)
class Select(_InOut):
    """``output = then_channel where condition(ctx) else else_channel``."""

    condition: Condition = None  # type: ignore[assignment]
    then_channel: str = ""
    else_channel: str = ""
    output: str = ""

    input_fields: ClassVar[tuple[str, ...]] = ("then_channel", "else_channel",)

    def validate(self, scene):
        super().validate(scene)
        check_callable(self, "condition", self.condition)

    def apply(self, ctx):
        a, b = read_float(ctx, self.then_channel), read_float(ctx, self.else_channel)
        cond = evaluate(self, "condition", self.condition, ctx)
        write_alive(ctx, self.output, torch.where(cond[..., None] if a.dim() == 3 else cond, a, b))


@dataclass(frozen=True, eq=False)
class Blend(_InOut):
    """``output = mix(a, b, weight)``, all three channels."""

    a: str = ""
    b: str = ""
    weight: str = ""
    output: str = ""

    input_fields: ClassVar[tuple[str, ...]] = ("a", "b", "weight",)

    def apply(self, ctx):
        a, b = read_float(ctx, self.a), read_float(ctx, self.b)
        write_alive(ctx, self.output, mix(a, b, _like(read_float(ctx, self.weight), a)))


@dataclass(frozen=True, eq=False)
class Copy(_InOut):
    """``target = source · scale + offset``."""

    source: str = ""
    target: str = ""
    scale: float | Tensor = scalar(1.0)
    offset: float | Tensor = scalar(0.0)

    input_fields: ClassVar[tuple[str, ...]] = ("source",)

    output_field: ClassVar[str] = "target"

    def apply(self, ctx):
        target = ctx.value(self.target)
        if target.is_floating_point() or target.dtype == torch.bool:
            x = read_float(ctx, self.source)
            write_alive(ctx, self.target, x * _like(ctx.scalar(self.scale, 2), x) + _like(ctx.scalar(self.offset, 2), x))
            return
        # an int target: integer arithmetic where source, scale and offset are integers, else float64
        x = ctx.value(self.source)
        scale, offset = ctx.scalar(self.scale, 2), ctx.scalar(self.offset, 2)
        whole = all(isinstance(v, (int, float)) and float(v).is_integer() for v in (scale, offset))
        if whole and not x.is_floating_point():
            out = x.to(torch.int64) * int(scale) + int(offset)
        else:
            x = x.to(torch.float64)
            out = x * _like(_wide(scale), x) + _like(_wide(offset), x)
        write_alive(ctx, self.target, out)


@dataclass(frozen=True, eq=False)
class CopyField(_InOut):
    """``target = source``, exactly (any kinds; int to int and bool to bool keep every bit)."""

    source: str = ""
    target: str = ""

    input_fields: ClassVar[tuple[str, ...]] = ("source",)

    output_field: ClassVar[str] = "target"

    def apply(self, ctx):
        write_alive(ctx, self.target, ctx.value(self.source))


@dataclass(frozen=True, eq=False)
class _Gate(_InOut):
    a: str = ""
    b: str = ""
    output: str = ""

    input_fields: ClassVar[tuple[str, ...]] = ("a", "b",)


@dataclass(frozen=True, eq=False)
class And(_Gate):
    """Fuzzy AND: ``output = min(a, b)``."""

    def apply(self, ctx):
        write_alive(ctx, self.output, torch.minimum(read_float(ctx, self.a), read_float(ctx, self.b)))


@dataclass(frozen=True, eq=False)
class Or(_Gate):
    """Fuzzy OR: ``output = max(a, b)``."""

    def apply(self, ctx):
        write_alive(ctx, self.output, torch.maximum(read_float(ctx, self.a), read_float(ctx, self.b)))


@dataclass(frozen=True, eq=False)
class Xor(_Gate):
    """Fuzzy XOR: ``output = |a - b|``."""

    def apply(self, ctx):
        write_alive(ctx, self.output, (read_float(ctx, self.a) - read_float(ctx, self.b)).abs())


@dataclass(frozen=True, eq=False)
class Not(_InOut):
    """Fuzzy NOT: ``output = max - input``."""

    input: str = ""
    output: str = ""
    max: float | Tensor = scalar(1.0)

    input_fields: ClassVar[tuple[str, ...]] = ("input",)

    def apply(self, ctx):
        x = read_float(ctx, self.input)
        write_alive(ctx, self.output, _like(ctx.scalar(self.max, 2), x) - x)


@dataclass(frozen=True, eq=False)
class Refractory(_InOut):
    """A charge that an active trigger spends and that recovers (per step, as rdpe's per frame):
    where ``trigger > active_threshold``, ``charge = max(charge - trigger · depletion_rate, 0)``,
    elsewhere ``charge = min(charge + regen_rate, 1)``."""

    trigger: str = ""
    charge: str = ""
    active_threshold: float | Tensor = scalar(0.5)
    depletion_rate: float | Tensor = scalar(0.1, "nonnegative")
    regen_rate: float | Tensor = scalar(0.01, "nonnegative")

    input_fields: ClassVar[tuple[str, ...]] = ("trigger",)

    output_field: ClassVar[str] = "charge"

    def validate(self, scene):
        Rule.validate(self, scene)
        check_channel(self, "trigger", self.trigger, scene)
        check_channel(self, "charge", self.charge, scene, kinds=("float",))

    def apply(self, ctx):
        trig = read_float(ctx, self.trigger)
        charge = read_float(ctx, self.charge)
        active = trig > _like(ctx.scalar(self.active_threshold, 2), trig)
        spent = (charge - trig * _like(ctx.scalar(self.depletion_rate, 2), trig)).clamp(min=0)
        regen = (charge + _like(ctx.scalar(self.regen_rate, 2), trig)).clamp(max=1)
        write_alive(ctx, self.charge, torch.where(active, spent, regen))
