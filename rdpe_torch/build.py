"""Building a scene from a simulation's constructor arguments: checks, channels, bounds and
topology, fields, bound rules, input slots, the spawned state and the number of types.

:func:`build_scene` is what ``Simulation.__init__`` runs before it steps anything; the
functions below it are its parts, each checking its argument and naming it in errors. Nothing
here steps a scene (that is :mod:`rdpe_torch.runner`'s).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

from . import random as rnd
from .channels import channel_spec, channel_values
from .fields import Field, field_grid, initial_values
from .pairwise.terms import radius_bound
from .params import Input
from .program import BUILTIN_CHANNELS
from .rules.base import Rule
from .rules.slots import check_partners, mark_roles
from .scene import Scene, parse_bounds, parse_periodic
from .spawn import Spawn, SpawnContext
from .state import ParticleState


def check_arguments(num_particles, num_worlds, world_offset, dim, dt, substeps, integrator, nan_policy, dtype,
                    seed, compile=False) -> None:
    """The constructor's scalar arguments, each checked with an error that names it."""
    def count(name, value, low):
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
            raise ValueError(f"{name}: expected an int >= {low}, got {value!r}")

    count("num_particles", num_particles, 0)
    count("num_worlds", num_worlds, 1)
    count("world_offset", world_offset, 0)
    count("substeps", substeps, 1)
    if dim not in (2, 3):
        raise ValueError(f"dim: expected 2 or 3, got {dim!r}")
    if not (isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: expected a positive number of seconds, got {dt!r}")
    if integrator not in ("euler", "verlet"):
        raise ValueError(f"integrator: expected 'euler' or 'verlet', got {integrator!r}")
    if nan_policy not in ("raise", "quarantine"):
        raise ValueError(f"nan_policy: expected 'raise' or 'quarantine', got {nan_policy!r}")
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise ValueError(f"dtype: expected a floating-point torch dtype, got {dtype}")
    if dtype in (torch.float16, torch.bfloat16):
        raise ValueError(f"dtype: {dtype} is not supported for the particle state: half precision cannot hold "
                         f"positions, squared distances and their small guards (1e-4) accurately; use torch.float32 "
                         f"(or float64)")
    rnd.check_seed(seed)
    if compile not in (False, True, "spawn"):
        raise ValueError(f"compile: expected True, False or 'spawn', got {compile!r}")


class Built(NamedTuple):
    """A scene and its bound rules, as :func:`build_scene` makes them."""

    scene: Scene
    rules: list[Rule]
    needs: frozenset[str]


def build_scene(num_particles: int, rules: Sequence[Any], *, num_worlds: int, dim: int, bounds: Any, periodic: Any,
                spawn: Any, dt: float, device: torch.device, dtype: torch.dtype, channels: Mapping[str, Any] | None,
                num_types: int | None, fields: Sequence[Field], nan_policy: str) -> Built:
    """The scene (box, topology, channels, fields) and the rules bound to it (checked); ``dt``
    is the sub-step, for the fields' stability check."""
    rules = list(rules)
    for i, rule in enumerate(rules):
        if not isinstance(rule, Rule):
            raise TypeError(f"rules[{i}]: expected a Rule, got {type(rule).__name__}")
    num_types = check_spawn(spawn, num_particles, num_types)
    given = {name: channel_spec(name, spec) for name, spec in (channels or {}).items()}
    for name in given:
        if name in BUILTIN_CHANNELS or name in ("pos", "vel") or not isinstance(name, str):
            raise ValueError(f"channels[{name!r}]: expected a new name (not a built-in field)")
    chans = mark_roles({**declared_channels(rules), **given}, rules)  # bond lists, inboxes
    lower, upper = parse_bounds(bounds, dim)
    declared = {a for rule in rules for a in rule.periodic_axes(dim)}
    wraps = parse_periodic(periodic, dim, declared)
    grids = field_grids(fields, dim, lower, upper, wraps, dt)
    scene = Scene(dim, num_worlds, num_particles, lower, upper, wraps, device, dtype, chans, num_types, grids)
    bound = [bind_rule(rule, scene, f"rules[{i}]") for i, rule in enumerate(rules)]
    needs = frozenset().union(*(r.requires() for r in bound)) if bound else frozenset()
    if nan_policy == "quarantine":
        needs = needs | {"alive"}
    for name in needs - set(BUILTIN_CHANNELS):
        if name not in chans:
            raise ValueError(f"channels: a rule needs the channel {name!r}; declare it, e.g. channels={{{name!r}: 0}}")
    return Built(scene, bound, needs)


def check_spawn(spawn: Any, num_particles: int, num_types: int | None) -> int | None:
    """The number of types a spawn implies (``num_types`` wins if given); checks the spawn."""
    if isinstance(spawn, Spawn):
        spawn.check(num_particles)
        return spawn.num_types if num_types is None else num_types
    if not callable(spawn):
        raise TypeError(f"spawn: expected a Spawn or a callable, got {type(spawn).__name__}")
    return num_types


def declared_channels(rules: Sequence[Rule]) -> dict:
    """The channels rules declare themselves (:meth:`Rule.declared_channels`); two different
    declarations of one name are an error."""
    found: dict = {}
    for i, rule in enumerate(rules):
        for name, spec in rule.declared_channels().items():
            spec = channel_spec(name, spec)
            if name in found and found[name] != spec:
                raise ValueError(f"rules[{i}] ({rule.label}): declares the channel {name!r} as {spec}, another "
                                 f"rule as {found[name]}; declare it once with channels={{{name!r}: ...}}")
            found[name] = spec
    return found


def field_grids(fields: Sequence[Field], dim: int, lower, upper, periodic, dt: float) -> dict:
    """The scene's grid fields by name, each checked for stability at the sub-step ``dt``."""
    grids = {}
    for spec in fields:
        grid = field_grid(spec, dim, lower, upper, periodic)
        if spec.name in grids:
            raise ValueError(f"fields: two fields are named {spec.name!r}")
        grid.substeps(dt)  # the stability check, at construction
        grids[spec.name] = grid
    return grids


def bind_rule(rule: Rule, scene: Scene, where: str) -> Rule:
    """``rule`` prepared for ``scene`` and validated; errors name it as ``where`` (e.g. ``rules[2]``)."""
    rule = rule.prepare(scene)
    try:
        rule.validate(scene)
    except (ValueError, TypeError) as err:
        raise type(err)(f"{where} ({rule.label}): {err}") from None
    return rule


def find_rule(rules: Sequence[Rule], rule: Any) -> int:
    """The position in ``rules`` of a rule given by index, name (or class name if unique), or object."""
    if isinstance(rule, int) and not isinstance(rule, bool):
        if not 0 <= rule < len(rules):
            raise IndexError(f"rule: index {rule} out of range for {len(rules)} rules")
        return rule
    if isinstance(rule, Rule):
        for i, r in enumerate(rules):
            if r is rule:
                return i
        raise ValueError(f"rule: {rule.label} is not one of this simulation's rules")
    hits = [i for i, r in enumerate(rules) if r.name == rule] or [
        i for i, r in enumerate(rules) if type(r).__name__ == rule]
    if len(hits) != 1:
        raise ValueError(f"rule: {rule!r} matches {len(hits)} rules; use an index or give rules names")
    return hits[0]


def radius_of(rules: Sequence[Rule]) -> float | None:
    """The largest neighbor radius of ``rules`` (None if none reads neighbors; syncs for tensors)."""
    radii = []
    for rule in rules:
        for radius in [t.radius for t in rule.pair_terms()] + [rule.neighbor_radius()]:
            if isinstance(radius, Input):
                raise ValueError(f"{rule.label}: a neighbor radius cannot be an Input (the search radius is fixed "
                                 f"when the scene is built); give a number or a [B] tensor and change it with "
                                 f"set_params")
            if radius is not None:
                radii.append(radius_bound(radius))
    return max(radii) if radii else None


def inputs_of(value: Any) -> list[Input]:
    """Every ``Input`` inside a rule: its fields, nested rules, dataclasses, tuples, lists, dicts."""
    if isinstance(value, Input):
        return [value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return [found for f in dataclasses.fields(value) for found in inputs_of(getattr(value, f.name))]
    if isinstance(value, (tuple, list)):
        return [found for v in value for found in inputs_of(v)]
    if isinstance(value, dict):
        return [found for v in value.values() for found in inputs_of(v)]
    return []


def input_slots(rules: Sequence[Rule], scene: Scene) -> tuple[dict[str, Input], dict[str, Tensor]]:
    """The rules' input slots by name and their starting values (each slot's default)."""
    specs: dict[str, Input] = {}
    values: dict[str, Tensor] = {}
    for rule in rules:
        for slot in inputs_of(rule):
            known = specs.setdefault(slot.name, slot)
            if known.per_particle != slot.per_particle:
                raise ValueError(f"inputs: {slot.name!r} is declared with two shapes ({known} and {slot})")
            values.setdefault(slot.name, torch.full(slot.shape(scene.num_worlds, scene.num_particles),
                                                    float(slot.default), dtype=scene.dtype, device=scene.device))
    return specs, values


def input_value(spec: Input, name: str, value: Any, scene: Scene, check: bool) -> Tensor:
    """``value`` for the input ``name`` as a tensor of its shape, checked for shape, device and
    (with ``check``, one host sync) finiteness."""
    shape = spec.shape(scene.num_worlds, scene.num_particles)
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = torch.full(shape, float(value), dtype=scene.dtype, device=scene.device)
    elif not isinstance(value, Tensor) or tuple(value.shape) != shape:
        raise ValueError(f"set_inputs: {name} expected a number or a tensor of shape {shape}, got "
                         f"{tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__}")
    elif value.device != scene.device:
        raise ValueError(f"set_inputs: {name} is on {value.device}, the simulation on {scene.device}")
    if check and not bool(torch.isfinite(value).all()):
        raise ValueError(f"set_inputs: {name} holds non-finite values")
    return value.to(scene.dtype)


def world_mask(mask: Any, num_worlds: int, device: torch.device) -> Tensor:
    """``mask`` (a bool ``[B]`` tensor or array; None: every world) as a bool tensor on ``device``."""
    if mask is None:
        return torch.ones(num_worlds, dtype=torch.bool, device=device)
    mask = torch.as_tensor(np.asarray(mask) if not isinstance(mask, Tensor) else mask, device=device)
    if mask.dtype != torch.bool or mask.shape != (num_worlds,):
        raise ValueError(f"mask: expected a bool mask of shape ({num_worlds},), got {mask.dtype} {tuple(mask.shape)}")
    return mask


def spawn_state(scene: Scene, spawn: Any, needs: frozenset[str], rules: Sequence[Rule], seeds: Tensor) -> ParticleState:
    """The state ``spawn`` gives for per-world ``seeds [B]``, checked against the scene; the
    built-in channels are allocated where ``needs`` (or the spawn) asks for them."""
    b, n, d = scene.num_worlds, scene.num_particles, scene.dim
    fields = dict(spawn(SpawnContext(scene, seeds)))
    unknown = set(fields) - set(BUILTIN_CHANNELS) - {"pos", "vel"} - set(scene.channels)
    if unknown:
        raise ValueError(f"spawn: returned unknown fields {sorted(unknown)}")
    pos = fields.get("pos")
    if not isinstance(pos, Tensor) or pos.shape != (b, n, d):
        raise ValueError(f"spawn: 'pos' must be a tensor of shape {(b, n, d)}, got {getattr(pos, 'shape', pos)}")
    pos = pos.to(device=scene.device, dtype=scene.dtype)
    vel = fields.get("vel")
    vel = torch.zeros_like(pos) if vel is None else vel.to(device=scene.device, dtype=scene.dtype)
    needs = needs | {k for k in BUILTIN_CHANNELS if k in fields}
    defaults = {"type": (torch.int64, 0), "alive": (torch.bool, True), "age": (scene.dtype, 0)}
    kw: dict[str, Any] = {}
    for name in BUILTIN_CHANNELS:
        if name in needs:
            dtype, fill = defaults[name]
            value = fields.get(name)
            kw[name] = torch.full((b, n), fill, dtype=dtype, device=scene.device) if value is None else value.to(scene.device, dtype)
    chans = {}
    for name, spec in scene.channels.items():
        value, dtype, shape = fields.get(name), spec.dtype(scene.dtype), spec.shape(b, n)
        if value is None:
            chans[name] = torch.full(shape, spec.default, dtype=dtype, device=scene.device)
        elif not isinstance(value, Tensor) or tuple(value.shape) != shape:
            raise ValueError(f"spawn: channel {name!r} must be a tensor of shape {shape}, got {getattr(value, 'shape', value)}")
        else:
            chans[name] = channel_values(f"spawn: channel {name!r}", value.to(scene.device), dtype)
    grids = {name: initial_values(grid, b, scene.dtype, scene.device) for name, grid in scene.fields.items()}
    state = ParticleState(pos, vel, channels=chans, fields=grids, seed=seeds.to(scene.device), **kw)
    check_partners(scene, state, rules, "spawn")
    capturing = state.type is not None and state.type.is_cuda and torch.cuda.is_current_stream_capturing()
    if state.type is not None and scene.num_types is not None and n and b and not capturing:  # checked eagerly
        low, top = int(state.type.min()), int(state.type.max())
        if low < 0 or top >= scene.num_types:
            raise ValueError(f"spawn: type ids must lie in [0, {scene.num_types}), got {low} to {top}")
    return state


def infer_types(scene: Scene, state: ParticleState, rules: Sequence[Rule]) -> Scene:
    """With no ``num_types`` given, the scene with it taken from the spawned type ids and the ids
    rules give particles (``Convert.to_type``); the rules are checked against it (a 2 x 2
    interaction matrix cannot serve type 7)."""
    types = state.type
    if scene.num_types is not None or types is None or types.numel() == 0:
        return scene
    low = int(types.min())
    if low < 0:
        raise ValueError(f"spawn: type ids must be non-negative, got {low}")
    produced = [t for rule in rules for t in rule.produced_types()]
    scene = dataclasses.replace(scene, num_types=max([int(types.max())] + produced) + 1)
    for i, rule in enumerate(rules):
        try:
            rule.validate(scene)
        except (ValueError, TypeError) as err:
            raise type(err)(f"spawn: type ids reach {scene.num_types - 1}, but rules[{i}] ({rule.label}): "
                            f"{err}") from None
    return scene


def moved(value: Any, device: torch.device) -> Any:
    """``value`` with every tensor inside it (rules, dataclasses, tuples, lists, dicts) on ``device``."""
    if isinstance(value, Tensor):
        return value.to(device)
    if dataclasses.is_dataclass(value) and not isinstance(value, type) and not isinstance(value, Input):
        changes = {}
        for f in dataclasses.fields(value):
            if not f.init:
                continue
            old = getattr(value, f.name)
            new = moved(old, device)
            if new is not old:
                changes[f.name] = new
        return dataclasses.replace(value, **changes) if changes else value
    if isinstance(value, (tuple, list)):
        items = [moved(v, device) for v in value]
        return type(value)(items) if any(a is not b for a, b in zip(items, value)) else value
    if isinstance(value, dict):
        items = {k: moved(v, device) for k, v in value.items()}
        return items if any(items[k] is not value[k] for k in value) else value
    return value


def reboxed(scene: Scene, rules: Sequence[Rule], pos: Tensor, bounds: Any, scale_positions: bool
            ) -> tuple[Scene, Tensor]:
    """``scene`` with the box ``bounds`` (as ``Simulation(bounds=...)``) and the positions ``[B, N, D]``
    in it: with ``scale_positions`` each keeps its fractional coordinates (the affine map of the
    old box onto the new one), else they are unchanged. The rules are validated against the new
    box; a scene with grid fields is refused (their cells are laid on the box)."""
    if scene.fields:
        raise ValueError(f"bounds: the box of a scene with grid fields ({sorted(scene.fields)}) cannot change")
    lower, upper = parse_bounds(bounds, scene.dim)
    new = dataclasses.replace(scene, lower=lower, upper=upper)
    for i, rule in enumerate(rules):
        try:
            rule.validate(new)
        except (ValueError, TypeError) as err:
            raise type(err)(f"bounds: rules[{i}] ({rule.label}): {err}") from None
    if scale_positions:
        old_lo = torch.tensor(scene.lower, dtype=pos.dtype, device=pos.device)
        factor = torch.tensor([b / a for a, b in zip(scene.lengths, new.lengths)], dtype=pos.dtype, device=pos.device)
        pos = torch.tensor(lower, dtype=pos.dtype, device=pos.device) + (pos - old_lo) * factor
    return new, pos
