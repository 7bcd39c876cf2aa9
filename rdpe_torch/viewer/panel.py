"""The viewer's control panel as data: every declared scalar parameter of a scene's rules (and
every per-world Input) with a slider range, the change a slider makes, and the scene's current
parameters as Python. No browser or viser here, so all of it is tested directly.

Ranges: a field's metadata ``range=(low, high)`` where the rule declares one; otherwise from its
declared check and its current value ``v`` (magnitude ``m = |v|``, or 1 where ``v = 0``):
``positive`` ``[m / 100, 4 m]``, ``nonnegative`` ``[0, 4 m]``, ``fraction`` ``[0, 1]``, ``any``
``[-4 m, 4 m]``. A slider never leaves the range its check allows.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from ..params import Input
from ..rules.base import Rule

MOUSE_INPUTS = ("mouse_x", "mouse_y", "mouse_z", "mouse_left", "mouse_right")
"""Inputs the viewer drives from the mouse (shift-drag = left button, ctrl-drag = right)."""


@dataclass(frozen=True)
class Param:
    """One slider: rule ``rule`` (its index in ``sim.rules``), the field path inside it (nested
    rules, e.g. ``("rule", "k")`` in ``Typed``), or an Input (``rule`` None, ``path = (name,)``)."""

    rule: int | None
    path: tuple[str, ...]
    label: str
    value: float
    low: float
    high: float
    step: float
    check: str
    per_world: bool

    @property
    def key(self) -> str:
        return f"input:{self.path[0]}" if self.rule is None else f"{self.rule}:{'.'.join(self.path)}"


def slider_range(value: float, check: str, declared: tuple[float, float] | None = None) -> tuple[float, float, float]:
    """``(low, high, step)`` of a slider for a parameter of current ``value`` (see the module docstring)."""
    if declared is not None:
        low, high = float(declared[0]), float(declared[1])
    else:
        m = abs(value) if value != 0 else 1.0
        low, high = {"positive": (m / 100, 4 * m), "nonnegative": (0.0, 4 * m), "fraction": (0.0, 1.0)}.get(
            check, (-4 * m, 4 * m))
    low, high = min(low, value), max(high, value)
    step = _nice((high - low) / 200)
    return low, high, step


def _nice(x: float) -> float:
    """The 1-2-5 number at or below ``x`` (> 0)."""
    if not x > 0:
        return 1e-6
    e = math.floor(math.log10(x))
    for f in (5, 2, 1):
        if f * 10 ** e <= x:
            return f * 10 ** e
    return 10 ** e


def _number(value: Any, world: int) -> tuple[float, bool] | None:
    """``(value in world, per_world)`` of a scalar parameter, or None when it is not a plain
    value (an Input, None, a tensor that needs grad)."""
    if isinstance(value, bool) or value is None or isinstance(value, Input):
        return None
    if isinstance(value, (int, float)):
        return float(value), False
    if isinstance(value, Tensor) and value.dim() <= 1 and not value.requires_grad and value.is_floating_point():
        if value.numel() == 1:
            return float(value.reshape(())), False
        return float(value[world]), True
    return None


def rule_params(sim, world: int = 0) -> list[Param]:
    """Sliders of every declared scalar parameter of ``sim``'s rules, nested rules included, then
    of every per-world Input (mouse inputs excepted: the mouse sets them)."""
    out: list[Param] = []
    for i, rule in enumerate(sim.rules):
        out.extend(_params_of(i, rule, (), rule.label, world))
    for name, spec in sim.input_specs.items():
        if spec.per_particle is not None or name in MOUSE_INPUTS:
            continue
        value = float(sim.inputs[name][world])
        low, high, step = slider_range(value, "any")
        out.append(Param(None, (name,), f"input {name}", value, low, high, step, "any", True))
    return out


def _params_of(index: int, rule: Rule, prefix: tuple[str, ...], label: str, world: int) -> list[Param]:
    out = []
    for f in dataclasses.fields(rule):
        value = getattr(rule, f.name)
        if isinstance(value, Rule):
            out.extend(_params_of(index, value, prefix + (f.name,), f"{label} / {value.label}", world))
            continue
        if f.metadata.get("param") != "scalar":
            continue
        got = _number(value, world)
        if got is None:
            continue
        number, per_world = got
        check = f.metadata.get("check", "any")
        low, high, step = slider_range(number, check, f.metadata.get("range"))
        out.append(Param(index, prefix + (f.name,), f"{label}.{f.name}", number, low, high, step, check, per_world))
    return out


def apply_param(sim, param: Param, value: float, world: int | None = None) -> None:
    """Set ``param`` to ``value`` through ``sim.set_params`` (or ``sim.set_inputs``): in every
    world, or, for a per-world parameter with ``world`` given, only in that world."""
    value = float(value)
    if param.rule is None:
        name = param.path[0]
        current = sim.inputs[name]
        new = torch.full_like(current, value) if world is None else current.clone().index_fill_(0, torch.tensor(
            [world], device=current.device), value)
        sim.set_inputs(**{name: new})
        return
    rule = sim.rules[param.rule]
    sim.set_params(param.rule, **{param.path[0]: _replaced(rule, param.path, value, world)})


def _replaced(rule: Rule, path: tuple[str, ...], value: float, world: int | None) -> Any:
    """The new value of field ``path[0]`` of ``rule`` with the leaf at ``path`` set."""
    current = getattr(rule, path[0])
    if len(path) > 1:
        return dataclasses.replace(current, **{path[1]: _replaced(current, path[1:], value, world)})
    if isinstance(current, Tensor) and current.dim() == 1 and current.numel() > 1:
        new = current.detach().clone()
        if world is None:
            new.fill_(value)
        else:
            new[world] = value
        return new
    if isinstance(current, Tensor):
        return torch.full_like(current, value)
    return value


def python_snippet(sim, world: int = 0) -> str:
    """The scene's current slider values as Python calls (``sim.set_params`` / ``sim.set_inputs``)
    that set them again; per-world values read in world ``world``."""
    lines: list[str] = []
    by_rule: dict[int, list[Param]] = {}
    for p in rule_params(sim, world):
        if p.rule is None:
            lines.append(f"sim.set_inputs({p.path[0]}={p.value!r})")
        else:
            by_rule.setdefault(p.rule, []).append(p)
    calls = []
    for index, params in by_rule.items():
        rule = sim.rules[index]
        flat = [p for p in params if len(p.path) == 1]
        nested = [p for p in params if len(p.path) > 1]
        args = [f"{p.path[0]}={p.value!r}" for p in flat]
        for field_name in dict.fromkeys(p.path[0] for p in nested):
            inner = getattr(rule, field_name)
            inner_args = ", ".join(f"{p.path[-1]}={p.value!r}" for p in nested if p.path[0] == field_name and len(p.path) == 2)
            args.append(f"{field_name}=dataclasses.replace(sim.rules[{index}].{field_name}, {inner_args})"
                        if inner_args else "")
        args = [a for a in args if a]
        if args:
            calls.append(f"sim.set_params({index}, {', '.join(args)})  # {rule.label}")
    header = ["import dataclasses", ""] if any("dataclasses" in c for c in calls) else []
    return "\n".join(header + calls + lines)


def particle_channels(state, world: int, index: int) -> dict[str, list[float] | float | int | bool]:
    """Every field of particle ``index`` in ``world``: pos, vel, type, alive, age, the channels."""
    out: dict[str, Any] = {}
    for name, tensor in state.tensors().items():
        if tensor.dim() < 2 or tensor.shape[0] <= world or tensor.shape[1] <= index:
            continue
        value = tensor[world, index].detach().cpu()
        key = name.removeprefix("channels.")
        out[key] = value.tolist() if value.dim() else value.item()
    return out


def pick(points: Tensor, origin: Tensor, direction: Tensor, tolerance: float = 0.02) -> int | None:
    """The point of ``points [N, 3]`` nearest a ray (``origin``, ``direction`` ``[3]``) in angle as
    seen from the origin, if within ``tolerance`` radians and in front of it; else None."""
    if points.shape[0] == 0:
        return None
    p = points.to(torch.float64)
    o = torch.as_tensor(origin, dtype=torch.float64)
    d = torch.as_tensor(direction, dtype=torch.float64)
    d = d / d.norm().clamp(min=1e-12)
    rel = p - o
    along = rel @ d
    perp = (rel - along[:, None] * d).norm(dim=1)
    angle = torch.where(along > 0, torch.atan2(perp, along), torch.full_like(perp, math.inf))
    best = int(torch.argmin(angle))
    return best if float(angle[best]) <= tolerance else None


def screen_position(points: Tensor, wxyz, position, fov: float, aspect: float) -> Tensor:
    """Where points ``[N, 3]`` appear on a viser camera's screen: ``[N, 2]`` in [0, 1] (x right,
    y down; OpenCV image coordinates, as viser's click events report), for a camera of
    orientation ``wxyz`` (world from camera; the camera looks along its +z, y down), ``position``,
    vertical field of view ``fov`` (radians) and ``aspect`` = width / height. Points behind the
    camera get NaN."""
    w, x, y, z = (float(v) for v in wxyz)
    rot = torch.tensor([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]], dtype=torch.float64)
    cam = (points.to(torch.float64) - torch.as_tensor(position, dtype=torch.float64)) @ rot  # R^T (p - t)
    depth = cam[:, 2]
    t = math.tan(fov / 2)
    sx = 0.5 + cam[:, 0] / depth / (2 * t * aspect)
    sy = 0.5 + cam[:, 1] / depth / (2 * t)
    out = torch.stack([sx, sy], 1)
    return torch.where((depth > 0)[:, None], out, torch.full_like(out, math.nan))
