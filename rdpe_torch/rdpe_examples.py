"""rdpe's example scenes (``examples/*.rs``) with rdpe's parameters, as builders for
:mod:`rdpe_torch.presets`.

Each builder takes ``(n, dim, **kw)`` (``kw`` goes to :class:`~rdpe_torch.Simulation`) and
follows its example's rules in order with the example's numbers; the docstring says where it
differs. Common differences, not repeated below:

* rdpe's spawners draw from an unseeded CPU RNG; here the same formulas draw from the seeded
  per-world streams (``SpawnContext.uniform``), so scenes are reproducible;
* mouse and keyboard input become a scripted, time-driven stand-in (same formulas otherwise);
* visual-only settings (blend modes, trails, fragment shaders) are dropped; colors go to the
  ``color`` channel that the renderer draws;
* WGSL ``Custom`` code becomes a torch function of the step context (``Custom(fn=...)``),
  with rdpe's ``uniforms.time`` = the step's end, ``t + dt``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor

from . import rules as R
from .channels import Channel
from .constants import constant
from .fields import Field
from .params import Input
from .rules.looks import COLOR, SCALE
from .rules.bonds import chain_bonds, grid_bonds
from .rules.lifecycles import Lifecycle
from .simulation import Simulation
from .spawn import Box, Spawn, SpawnContext

F = Channel("float")
I32 = Channel("int")


# ----------------------------------------------------------------------------- helpers
def t_end(ctx, ndim: int = 2) -> Tensor:
    """rdpe's ``uniforms.time`` during the step: its end, ``[B, 1, ...]`` in the scene dtype."""
    return (ctx.state.time + ctx.dt).to(ctx.dtype).reshape(-1, *([1] * (ndim - 1)))


def rgba(rgb, alpha: float = 1.0) -> tuple[float, ...]:
    return (*rgb, alpha)


def set_rgb(ctx, rgb: Tensor, where: Tensor | None = None) -> None:
    """Set the color channel's RGB ``[B, N, 3]`` (alpha kept), where ``where [B, N]`` (all if None)."""
    color = ctx.value("color")
    new = torch.cat([rgb.clamp(0, 1).expand(*color.shape[:2], 3).to(color.dtype), color[..., 3:]], -1)
    if where is not None:
        new = torch.where(where[..., None], new, color)
    ctx.set("color", new)


def const(ctx, values) -> Tensor:
    """A constant tensor in the scene's dtype and device (``ctx`` a step or spawn context), made
    once (no host-to-device copy per step)."""
    return constant(values, ctx.scene.dtype, ctx.scene.device)


def lerp3(ctx, a, b, t: Tensor) -> Tensor:
    return const(ctx, a) * (1 - t[..., None]) + const(ctx, b) * t[..., None]


def rdpe_sphere(ctx: SpawnContext, r_low: float, r_high: float, stream: str) -> Tensor:
    """rdpe's examples' ``(r sinφ cosθ, r cosφ, r sinφ sinθ)`` with r, θ, φ uniform (φ in [0, π))."""
    n = ctx.scene.num_particles
    r = r_low + (r_high - r_low) * ctx.uniform(n, stream=stream + ".r")
    theta = 2 * math.pi * ctx.uniform(n, stream=stream + ".theta")
    phi = math.pi * ctx.uniform(n, stream=stream + ".phi")
    return torch.stack([r * torch.sin(phi) * torch.cos(theta), r * torch.cos(phi), r * torch.sin(phi) * torch.sin(theta)], -1)


def uniform_range(ctx: SpawnContext, low, high, *shape, stream: str) -> Tensor:
    return low + (high - low) * ctx.uniform(*shape, stream=stream)


def need_3d(name: str, dim: int) -> None:
    if dim != 3:
        raise ValueError(f"dim: {name} is a 3D scene (rdpe's example is 3D)")


def need_2d(name: str, dim: int) -> None:
    if dim != 2:
        raise ValueError(f"dim: {name} is a 2D scene (rdpe's example lives on a plane)")


def index(ctx, n: int) -> Tensor:
    return torch.arange(n, device=ctx.scene.device)


# ----------------------------------------------------------------------------- agent_demo
def _food(ctx) -> Tensor:
    t = t_end(ctx, 3)
    return torch.cat([torch.sin(t * 0.3) * 0.5, torch.cos(t * 0.4) * 0.3, torch.sin(t * 0.2) * 0.5], -1)


def agent_demo(n: int = 500, dim: int = 3, **kw: Any) -> Simulation:
    """agent_demo.rs: 4-state creatures (wandering, chasing, eating, resting) on an ``Agent`` state
    machine, chasing a moving food spot. rdpe's last Custom multiplies the color by
    ``0.5 + energy/2`` every frame (so colors darken toward black between state changes); here the
    state colors live in ``base`` and ``color = base · (0.5 + energy/2)`` each step."""
    need_3d("agent_demo", dim)
    wander, chase, eat, rest = 0, 1, 2, 3

    def spawn(ctx):
        pos = rdpe_sphere(ctx, 0.1, 0.8, "pos")
        base = const(ctx, (0.3, 0.5, 0.8)).expand(ctx.scene.num_worlds, n, 3).clone()
        return {"pos": pos, "energy": uniform_range(ctx, 0.5, 1.0, n, stream="energy"), "base": base}

    def sense(ctx):
        dist = (ctx.state.pos - _food(ctx)).norm(dim=-1)
        ctx.set("food_dist", dist)
        ctx.set("food_detected", (dist < 0.4).to(ctx.dtype))

    def energy_to(rate, top=True):
        def act(ctx):
            e = ctx.value("energy") + rate * ctx.dt
            ctx.set("energy", e.clamp(max=1.0) if top else e.clamp(min=0.0))
        return act

    def toward_food(ctx):
        d = _food(ctx) - ctx.state.pos
        ctx.vel = ctx.vel + d / d.norm(dim=-1, keepdim=True).clamp(min=1e-12) * 3.0 * ctx.dt

    def scale_wave(base, amp, freq):
        return lambda ctx: ctx.set("scale", base + torch.sin(ctx.value("timer") * freq) * amp)

    def scale_vel(factor):
        def act(ctx):
            ctx.vel = ctx.vel * factor
        return act

    energy = lambda ctx: ctx.value("energy")  # noqa: E731
    states = [
        R.AgentState(wander, "wandering").on_enter(R.Set("base", (0.3, 0.5, 0.8))).on_update(energy_to(0.05))
        .transition(chase, lambda c: (c.value("food_detected") > 0.5) & (energy(c) > 0.3))
        .transition(rest, lambda c: energy(c) < 0.15),
        R.AgentState(chase, "chasing").on_enter(R.Set("base", (1.0, 0.3, 0.2)))
        .on_update([energy_to(-0.15, top=False), toward_food]).on_exit(scale_vel(0.5))
        .transition(eat, lambda c: c.value("food_dist") < 0.1)
        .transition(wander, lambda c: c.value("food_detected") < 0.5)
        .transition(rest, lambda c: energy(c) < 0.1),
        R.AgentState(eat, "eating").on_enter([R.Set("base", (0.2, 0.9, 0.3)), R.Set("vel", (0.0, 0.0, 0.0))])
        .on_update([energy_to(0.4), scale_wave(1.0, 0.3, 10.0)]).on_exit(R.Set("scale", 1.0))
        .transition(wander, lambda c: c.value("timer") > 1.5),
        R.AgentState(rest, "resting").on_enter([R.Set("base", (0.5, 0.5, 0.5)), scale_vel(0.1)])
        .on_update([energy_to(0.15), scale_wave(0.8, 0.15, 3.0)]).on_exit(R.Set("scale", 1.0))
        .transition(wander, lambda c: energy(c) > 0.6),
    ]

    def tint(ctx):
        set_rgb(ctx, ctx.value("base") * (0.5 + ctx.value("energy") * 0.5)[..., None])

    rules = [
        R.Custom(fn=sense),
        R.Agent("state", "prev_state", "timer", states),
        R.Custom(fn=tint),
        R.Wander(strength=0.8, frequency=2.0),
        R.Drag(k=1.5),
        R.SpeedLimit(min=0.0, max=1.0),
        R.BounceWalls(),
    ]
    channels = {"color": COLOR, "scale": SCALE, "base": 3, "state": I32, "prev_state": I32, "timer": 0, "energy": 0,
                "food_dist": Channel("float", 0, 1.0), "food_detected": 0}
    return Simulation(n, rules, dim=3, bounds=1.0, spawn=spawn, channels=channels, **kw)


# ----------------------------------------------------------------------------- inbox
def _energy_rgb(ctx, e: Tensor) -> Tensor:
    low = lerp3(ctx, (0.1, 0.2, 0.8), (0.2, 0.8, 0.9), (e / 0.33).clamp(0, 1))
    mid = lerp3(ctx, (0.2, 0.8, 0.9), (1.0, 0.9, 0.2), ((e - 0.33) / 0.33).clamp(0, 1))
    high = lerp3(ctx, (1.0, 0.9, 0.2), (1.0, 0.3, 0.1), ((e - 0.66) / 0.34).clamp(0, 1))
    return torch.where((e < 0.33)[..., None], low, torch.where((e < 0.66)[..., None], mid, high))


def inbox(n: int = 5000, dim: int = 3, **kw: Any) -> Simulation:
    """inbox.rs: energy spreading through inbox messages on a sheet. Each particle sends
    ``energy · 0.02 · (1 - d/0.1)`` to every neighbor within 0.1 (beyond 1e-3); receivers take
    ``energy = clamp(0.96 energy + received, 0, 1)``. rdpe receives in the same pass as it
    sends (racy); here the messages of one step are read in the next (:class:`Send`,
    :class:`Receive`)."""
    need_3d("inbox", dim)

    def spawn(ctx):
        i = index(ctx, n).to(ctx.scene.dtype)
        x = (i % 50) / 50 * 2 - 1
        z = torch.div(i, 50, rounding_mode="floor") / 100 * 2 - 1
        jitter = uniform_range(ctx, -0.01, 0.01, n, 3, stream="jitter")
        pos = torch.stack([x, torch.zeros_like(x), z], -1) + jitter
        hot = (index(ctx, n) % 500) < 10
        return {"pos": pos, "energy": hot.to(ctx.scene.dtype).expand(ctx.scene.num_worlds, n).clone()}

    def color_and_wave(ctx):
        set_rgb(ctx, _energy_rgb(ctx, ctx.value("energy")))
        t = t_end(ctx)
        x, z = ctx.pos[..., 0], ctx.pos[..., 2]
        vel = ctx.vel.clone()
        vel[..., 1] = torch.sin(t * 2.0 + x * 5.0) * 0.01
        ctx.vel = vel
        pos = ctx.pos.clone()
        pos[..., 1] = torch.sin(t + x * 3.0 + z * 2.0) * 0.05
        ctx.pos = pos

    rules = [
        R.Send("inbox", lambda p: p.other("energy") * 0.02 * (1 - p.dist / 0.1), radius=0.1, where=lambda p: p.dist > 0.001),
        R.Receive("inbox", "energy", keep=0.96),
        R.Clamp("energy", min=0.0, max=1.0),
        R.Custom(fn=color_and_wave, stage="position", channels=("color",)),
    ]
    return Simulation(n, rules, dim=3, bounds=1.5, spawn=spawn, channels={"energy": 0, "inbox": 0, "color": COLOR}, **kw)


# ----------------------------------------------------------------------------- bioluminescent_deep_sea
def bioluminescent_deep_sea(n: int = 15000, dim: int = 3, **kw: Any) -> Simulation:
    """bioluminescent_deep_sea.rs: plankton that flash when disturbed, pass the glow to their
    neighbors (``Diffuse``) and need to recharge (``Refractory``). The mouse becomes a
    disturber circling the tank (rdpe's disturb strength 1.0, "mouse held")."""
    need_3d("bioluminescent_deep_sea", dim)

    def spawn(ctx):
        lo = const(ctx, (-1.5, -0.8, -1.5))
        pos = lo + ctx.uniform(n, 3, stream="pos") * (-2 * lo)
        vel = (ctx.uniform(n, 3, stream="vel") * 2 - 1) * const(ctx, (0.02, 0.01, 0.02))
        return {"pos": pos, "vel": vel, "charge": torch.ones(ctx.scene.num_worlds, n, dtype=ctx.scene.dtype, device=ctx.scene.device),
                "scale": uniform_range(ctx, 0.6, 1.4, n, stream="size")}

    def disturb(ctx):
        t = t_end(ctx, 3)
        mouse = torch.cat([torch.sin(0.5 * t) * 1.0, torch.sin(0.7 * t) * 0.3, torch.cos(0.5 * t) * 1.0], -1)
        d = (mouse - ctx.state.pos).norm(dim=-1)
        charge = ctx.value("charge")
        hit = (d < 0.4) & (charge > 0.3)
        flash = (1.0 - d / 0.4) * 1.0 * 0.8 * charge
        glow = ctx.value("glow")
        ctx.set("glow", torch.where(hit, torch.maximum(glow, flash), glow))

    def shine(ctx):
        glow = ctx.value("glow") * 0.92
        glow = torch.where(glow < 0.02, 0.0, glow)
        ctx.set("glow", glow)
        low = lerp3(ctx, (0.01, 0.02, 0.05), (0.1, 0.8, 0.9), (glow * 2).clamp(0, 1))
        high = lerp3(ctx, (0.1, 0.8, 0.9), (0.3, 1.0, 0.95), ((glow - 0.5) * 2).clamp(0, 1))
        set_rgb(ctx, torch.where((glow < 0.5)[..., None], low, high))

    rules = [
        R.Turbulence(scale=1.5, strength=0.08),
        R.Wander(strength=0.15, frequency=50.0),
        R.Acceleration(a=(0.0, 0.02, 0.0)),
        R.Drag(k=3.0),
        R.SpeedLimit(min=0.0, max=0.3),
        R.Custom(fn=disturb, channels=("glow", "charge")),
        R.Diffuse("glow", rate=1.5, radius=0.12),
        R.Refractory("glow", "charge", active_threshold=0.05, depletion_rate=0.03, regen_rate=0.008),
        R.Custom(fn=shine, channels=("color",)),
        R.WrapWalls(),
    ]
    channels = {"glow": 0, "charge": Channel("float", 0, 1.0), "color": COLOR, "scale": SCALE}
    return Simulation(n, rules, dim=3, bounds=2.0, spawn=spawn, channels=channels, **kw)


# ----------------------------------------------------------------------------- crystal_growth
def crystal_growth(n: int = 15000, dim: int = 3, seeds: int = 5, **kw: Any) -> Simulation:
    """crystal_growth.rs: Brownian particles (speed 0.5 in a fresh random direction every step,
    pulled back beyond r = 0.85) freeze on touching a crystal (``OnCollision`` at 0.025, the
    crystal flag an int channel); five seed crystals on a ring of radius 0.3."""
    need_3d("crystal_growth", dim)

    def spawn(ctx):
        b = ctx.scene.num_worlds
        r = uniform_range(ctx, 0.05, 0.9, n, stream="r") ** (1 / 3)
        theta = 2 * math.pi * ctx.uniform(n, stream="theta")
        cos_phi = uniform_range(ctx, -1.0, 1.0, n, stream="phi")
        sin_phi = torch.sqrt(1 - cos_phi * cos_phi)
        pos = torch.stack([r * sin_phi * torch.cos(theta), r * sin_phi * torch.sin(theta), r * cos_phi], -1)
        k = min(seeds, n)
        angle = index(ctx, k).to(ctx.scene.dtype) * 2 * math.pi / seeds
        pos[:, :k] = torch.stack([torch.cos(angle) * 0.3, torch.sin(angle) * 0.3, torch.zeros_like(angle)], -1)
        crystal = (index(ctx, n) < k).to(torch.int32).expand(b, n).clone()
        return {"pos": pos, "is_crystal": crystal}

    def brownian(ctx):
        free = ctx.value("is_crystal") == 0
        n_, d = ctx.scene.num_particles, ctx.scene.dim
        v = ctx.normal(n_, d, stream=1)
        v = v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12) * 0.5
        pos = ctx.state.pos
        far = (pos.norm(dim=-1) > 0.85)[..., None]
        v = torch.where(far, v - pos * 0.3, v)
        ctx.vel = torch.where(free[..., None], v, torch.zeros_like(v))

    def colors(ctx):
        crystal = ctx.value("is_crystal") == 1
        t = torch.frac(ctx.value("crystallize_time") * 0.1)
        a = lerp3(ctx, (0.2, 0.4, 1.0), (0.2, 0.9, 1.0), t * 3)
        b_ = lerp3(ctx, (0.2, 0.9, 1.0), (1.0, 1.0, 1.0), (t - 0.33) * 3)
        c = lerp3(ctx, (1.0, 1.0, 1.0), (1.0, 0.5, 0.8), (t - 0.66) * 3)
        rgb = torch.where((t < 0.33)[..., None], a, torch.where((t < 0.66)[..., None], b_, c))
        set_rgb(ctx, torch.where(crystal[..., None], rgb, const(ctx, (0.3, 0.9, 0.3))))

    def freeze(ctx):
        ctx.set("is_crystal", torch.ones_like(ctx.value("is_crystal")))
        ctx.set("crystallize_time", t_end(ctx).expand_as(ctx.value("crystallize_time")).clone())
        ctx.vel = torch.zeros_like(ctx.vel)

    rules = [
        R.OnCollision(radius=0.025, where=lambda p: (p.other("is_crystal") == 1) & (p.own("is_crystal") == 0), action=freeze),
        R.Custom(fn=brownian),
        R.Custom(fn=colors, channels=("color",)),
    ]
    channels = {"is_crystal": I32, "crystallize_time": 0, "color": COLOR}
    return Simulation(n, rules, dim=3, bounds=1.0, spawn=spawn, channels=channels, **kw)


# ----------------------------------------------------------------------------- mycelial_network
def mycelial_network(n: int = 3010, dim: int = 2, nodes: int = 10, **kw: Any) -> Simulation:
    """experimental/mycelial_network_interactive.rs on its plane (rdpe's x-z is x-y here): hyphae
    (type 1) grow along a meandering heading, steer toward nutrient nodes (type 0), absorb near
    them, and pull nutrients from richer neighbors through the inbox; rdpe's default sliders."""
    need_2d("mycelial_network", dim)
    base_speed, boost, meander, chemo_range, chemo_strength = 0.06, 0.03, 1.2, 0.4, 0.5
    absorb, decay, transfer = 0.015, 0.003, 0.03
    sep_r, sep_s, coh_r, coh_s, drag, vmax = 0.02, 0.15, 0.08, 0.05, 3.0, 0.12
    k = min(nodes, n)

    def spawn(ctx):
        b, dt_ = ctx.scene.num_worlds, ctx.scene.dtype
        angle = index(ctx, k).to(dt_)[None] / nodes * 2 * math.pi + uniform_range(ctx, -0.2, 0.2, k, stream="na")
        r = 0.25 + uniform_range(ctx, 0.0, 0.55, k, stream="nr")
        node_pos = torch.stack([torch.cos(angle) * r, torch.sin(angle) * r], -1)  # [B, k, 2]
        source = (ctx.uniform(n, stream="src") * k).long().clamp(max=k - 1)
        off_a = 2 * math.pi * ctx.uniform(n, stream="oa")
        off_r = uniform_range(ctx, 0.02, 0.08, n, stream="or")
        pos = torch.gather(node_pos, 1, source[..., None].expand(-1, -1, 2)) + torch.stack(
            [torch.cos(off_a) * off_r, torch.sin(off_a) * off_r], -1)
        is_node = index(ctx, n) < k
        pos = torch.where(is_node[None, :, None], torch.cat([node_pos, pos[:, k:]], 1), pos)
        types = (~is_node).to(torch.int64).expand(b, n).clone()
        nutrients = torch.where(is_node, 1.0, 0.4).to(dt_).expand(b, n).clone()
        return {"pos": pos, "type": types, "nutrients": nutrients, "heading": torch.where(is_node, 0.0, off_a)}

    def nodes_pulse(ctx):
        node = ctx.state.type == 0
        t = t_end(ctx)
        nut = 0.7 + torch.sin(t * 0.4 + ctx.state.pos[..., 0] * 3.0) * 0.3
        ctx.vel = torch.where(node[..., None], 0.0, ctx.vel)
        ctx.set("nutrients", torch.where(node, nut, ctx.value("nutrients")))

    def hyphae_grow(ctx):
        hypha = ctx.state.type == 1
        t = t_end(ctx)
        heading, nut = ctx.value("heading"), ctx.value("nutrients")
        speed = base_speed + nut * boost
        vel = torch.stack([torch.cos(heading), torch.sin(heading)], -1) * speed[..., None]
        x, z = ctx.state.pos[..., 0], ctx.state.pos[..., 1]
        wiggle = torch.sin(t * 1.5 + x * 12.0 + heading * 3.0) * 0.6 + torch.cos(t * 1.1 + z * 10.0) * 0.4
        new_heading = heading + wiggle * ctx.dt * meander
        far = ctx.state.pos.norm(dim=-1) > 0.85
        target = torch.atan2(-z, -x)
        diff = torch.atan2(torch.sin(target - new_heading), torch.cos(target - new_heading))
        new_heading = torch.where(far, new_heading + diff * 0.1, new_heading)
        nut = (nut * (1.0 - decay)).clamp(min=0.05)
        ctx.vel = torch.where(hypha[..., None], vel, ctx.vel)
        ctx.set("heading", torch.where(hypha, new_heading, heading))
        ctx.set("nutrients", torch.where(hypha, nut, ctx.value("nutrients")))

    def chemotaxis(p):  # hyphae toward nodes (a list-reading NeighborCustom, as rdpe's)
        ctx = p.ctx
        types = ctx.state.type
        to_node = p.mask & (types[..., None] == 1) & (p.gather(types) == 0)
        steer = to_node & (p.dist < chemo_range) & (p.dist > 0.025)
        heading = ctx.value("heading")
        target = torch.atan2(p.disp[..., 1], p.disp[..., 0])
        diff = torch.atan2(torch.sin(target - heading[..., None]), torch.cos(target - heading[..., None]))
        hunger = 1.0 - ctx.state.channels["nutrients"]
        pull = chemo_strength / (p.dist + 0.1) * (0.5 + hunger[..., None] * 0.5)
        ctx.set("heading", heading + torch.where(steer, diff * pull, 0.0).sum(2) * ctx.dt)
        near = (to_node & (p.dist < 0.045)).sum(2).to(ctx.dtype)
        ctx.set("nutrients", torch.minimum(ctx.value("nutrients") + absorb * near, torch.ones_like(near)))

    hyphae = lambda p: (p.type_i == 1) & (p.type_j == 1)  # noqa: E731

    def keep_apart(p):  # separation and cohesion among hyphae
        ctx = p.ctx
        both = p.mask & (ctx.state.type[..., None] == 1) & (p.gather(ctx.state.type) == 1)
        sep = both & (p.dist < sep_r) & (p.dist > 0.001)
        coh = both & (p.dist < coh_r) & (p.dist > sep_r)
        away = -p.unit
        kick = (away * torch.where(sep, sep_s * (sep_r - p.dist), 0.0)[..., None]).sum(2)
        pull = (away * torch.where(coh, coh_s * ctx.dt, 0.0)[..., None]).sum(2)
        ctx.vel = ctx.vel + kick - pull

    def drag_limit(ctx):
        v = ctx.vel * (1.0 - drag * ctx.dt)
        speed = v.norm(dim=-1, keepdim=True)
        ctx.vel = torch.where(speed > vmax, v / speed.clamp(min=1e-12) * vmax, v)

    rules = [
        R.Custom(fn=nodes_pulse, channels=("nutrients",)),
        R.Custom(fn=hyphae_grow, channels=("heading",)),
        R.NeighborCustom(chemotaxis, radius=chemo_range, channels=("heading", "nutrients")),
        R.Send("inbox", lambda p: (p.other("nutrients") - p.own("nutrients")) * transfer, radius=0.07,
               where=lambda p: hyphae(p) & (p.dist > 0.003) & (p.other("nutrients") - p.own("nutrients") > 0.02)),
        R.Typed(R.Receive("inbox", "nutrients"), self_type=1),
        R.Typed(R.Clamp("nutrients", min=0.0, max=1.0), self_type=1),
        R.NeighborCustom(keep_apart, radius=coh_r),
        R.Custom(fn=drag_limit),
        R.Custom(fn=lambda ctx: set_rgb(ctx, torch.where(
            (ctx.state.type == 0)[..., None],
            const(ctx, (0.35, 0.2, 0.08)) + const(ctx, (0.25, 0.15, 0.07)) * ctx.value("nutrients")[..., None],
            lerp3(ctx, (0.5, 0.45, 0.35), (0.55, 0.85, 0.4), ctx.value("nutrients")))), channels=("color",)),
    ]
    channels = {"nutrients": 0, "heading": 0, "inbox": 0, "color": COLOR}
    return Simulation(n, rules, dim=2, bounds=1.3, spawn=spawn, channels=channels, num_types=2, **kw)


# ----------------------------------------------------------------------------- chemistry
ELEMENT_RGB = ((1.0, 1.0, 0.7), (1.0, 0.25, 0.2), (0.3, 0.5, 1.0), (0.5, 0.5, 0.5), (0.2, 0.9, 1.0))


def chemistry(n: int = 1500, dim: int = 3, **kw: Any) -> Simulation:
    """chemistry.rs: H (0), O (1), N (2), C (3) atoms in the example's proportions; H touching O
    becomes water (4, ``Convert`` with rdpe's 0.002 per step at 0.03); typed cohesion, a short
    separation, Coulomb-like charges, wander. rdpe's H-O and O-H pulls (``+ neighbor_dir``) and
    its charge force (``-q_i q_j``) have the opposite sign of their comments (they repel, and like
    charges attract); here they attract as the comments say, and like charges repel."""
    need_3d("chemistry", dim)

    def spawn(ctx):
        b, dt_ = ctx.scene.num_worlds, ctx.scene.dtype
        k = index(ctx, n) % 20
        element = torch.where(k <= 9, 0, torch.where(k <= 14, 1, torch.where(k <= 17, 2, 3)))
        mass = const(ctx, (1.0, 16.0, 14.0, 12.0))[element]
        charge = const(ctx, (0.1, -0.2, 0.0, 0.0))[element]
        return {"pos": rdpe_sphere(ctx, 0.1, 0.9, "pos"), "vel": uniform_range(ctx, -0.2, 0.2, n, 3, stream="vel"),
                "type": element.expand(b, n).clone(), "energy": uniform_range(ctx, 0.3, 0.7, n, stream="e"),
                "charge": charge.expand(b, n).clone(), "mass": mass.expand(b, n).clone()}

    def pull(strength):
        def fn(p):
            keep = p.mask & (p.dist < 0.15) & (p.dist > 0.02)
            return torch.where(keep[..., None], p.unit * (strength / (p.dist * p.dist + 0.01))[..., None], 0.0)
        return fn

    def coulomb(p):
        q = p.ctx.state.channels["charge"]
        keep = p.mask & (p.dist < 0.12) & (p.dist > 0.01)
        force = q[..., None] * p.gather(q) / (p.dist * p.dist + 0.001)
        return torch.where(keep[..., None], -p.unit * (force * 0.5)[..., None], 0.0)

    def energize_water(ctx):
        fresh = (ctx.state.type == 4) & (ctx.value("bonds") < 0.5)
        ctx.vel = torch.where(fresh[..., None], ctx.vel * 1.5, ctx.vel)
        ctx.set("bonds", torch.where(fresh, 1.0, ctx.value("bonds")))
        ctx.set("energy", torch.where(fresh, 1.0, ctx.value("energy")))

    def colors(ctx):
        rgb = const(ctx, ELEMENT_RGB)[ctx.state.type.clamp(max=4)]
        rgb = rgb * (0.6 + ctx.value("energy") * 0.6)[..., None] + ctx.vel.norm(dim=-1, keepdim=True) * 0.3
        set_rgb(ctx, rgb)

    def mass_scale(ctx):
        inv = 1.0 / ctx.value("mass").clamp(min=0.1)
        ctx.vel = ctx.vel * (1.0 * (1 - 0.02) + inv * 4.0 * 0.02)[..., None]

    rules = [
        R.Convert(from_type=0, trigger_type=1, to_type=4, radius=0.03, probability=0.002),
        R.Typed(R.NeighborCustom(pull(0.8), radius=0.15), self_type=0, other_type=1),
        R.Typed(R.NeighborCustom(pull(0.3), radius=0.15), self_type=1, other_type=0),
        R.Typed(R.Cohere(radius=0.12, strength=1.5), self_type=2, other_type=2),
        R.Typed(R.Cohere(radius=0.1, strength=0.8), self_type=3, other_type=0),
        R.Typed(R.Cohere(radius=0.1, strength=0.8), self_type=3, other_type=1),
        R.Typed(R.Cohere(radius=0.1, strength=0.5), self_type=3, other_type=2),
        R.Typed(R.Cohere(radius=0.15, strength=2.0), self_type=4, other_type=4),
        R.Separate(radius=0.025, strength=3.0),
        R.NeighborCustom(coulomb, radius=0.12, channels=("charge",)),
        R.Wander(strength=0.3, frequency=3.0),
        R.Custom(fn=energize_water, channels=("bonds", "energy")),
        R.Smooth("energy", target=0.5, rate=0.1),
        R.Custom(fn=colors, channels=("color",)),
        R.Custom(fn=mass_scale, channels=("mass",)),
        R.Drag(k=1.2),
        R.SpeedLimit(min=0.0, max=1.2),
        R.BounceWalls(),
    ]
    channels = {"energy": 0, "charge": 0, "mass": Channel("float", 0, 1.0), "bonds": 0, "color": COLOR}
    return Simulation(n, rules, dim=3, bounds=1.0, spawn=spawn, channels=channels, num_types=5, **kw)


# ----------------------------------------------------------------------------- classic rdpe examples
def boids_classic(n: int = 5000, dim: int = 3, **kw: Any) -> Simulation:
    """boids.rs: Separate 0.05/5, Cohere 0.15/1, Align 0.1/2, Drag 2, walls at ±1, spawned in
    ±0.75 moving at 0.25 (the ``boids`` preset is the benchmark's flock)."""
    rules = [R.Separate(radius=0.05, strength=5.0), R.Cohere(radius=0.15, strength=1.0),
             R.Align(radius=0.1, strength=2.0), R.Drag(k=2.0), R.BounceWalls()]
    box = Box((-0.75,) * dim, (0.75,) * dim)
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=Spawn(box, speed=0.25), **kw)


def infection_classic(n: int = 3000, dim: int = 3, infected: int = 5, **kw: Any) -> Simulation:
    """infection.rs with rdpe's per-step probabilities: infection 0.15 per contact within 0.08,
    "recovery" 0.002 per contact with another infected within 0.01 (rdpe's self-trigger trick,
    which needs a second particle that close); Separate 0.06, Wander 0.5 at 100 Hz, SpeedLimit 1,
    Drag 1. Healthy green, infected red, recovered blue. Spawn as in the example: slots
    0..4 infected (``initial_infected = 5``), positions U(-0.9, 0.9) and velocities U(-0.3, 0.3)
    per axis."""
    infected = min(infected, n)

    def colors(ctx):
        rgb = const(ctx, ((0.1, 0.9, 0.2), (1.0, 0.1, 0.1), (0.2, 0.4, 1.0)))[ctx.value("type").clamp(max=2)]
        set_rgb(ctx, rgb)

    rules = [
        R.Convert(from_type=0, trigger_type=1, to_type=1, radius=0.08, probability=0.15),
        R.Convert(from_type=1, trigger_type=1, to_type=2, radius=0.01, probability=0.002),
        R.Separate(radius=0.06, strength=1.0),
        R.Custom(fn=colors, channels=("color", "type")),
        R.Wander(strength=0.5, frequency=100.0),
        R.SpeedLimit(min=0.0, max=1.0),
        R.Drag(k=1.0),
        R.BounceWalls(),
    ]
    def spawn(ctx):
        b = ctx.scene.num_worlds
        return {"pos": uniform_range(ctx, -0.9, 0.9, n, dim, stream="pos"),
                "vel": uniform_range(ctx, -0.3, 0.3, n, dim, stream="vel"),
                "type": (index(ctx, n) < infected).to(torch.int64).expand(b, n).clone()}

    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=spawn, channels={"color": COLOR}, num_types=3, **kw)


def aquarium(n: int = 1501, dim: int = 3, sharks: int = 1, **kw: Any) -> Simulation:
    """aquarium.rs: 1500 small fish (type 0; typed Separate 0.03/1.5, Cohere 0.15/0.3,
    Align 0.1/1) evading a shark (type 1, the last slot; Chase 0.6/0.3), panicking when it is
    within 0.15, darting when rested, keeping a preferred depth; the shark turns at walls at
    x, z = ±0.7 and y = ±0.5 and is pulled to y = 0 (``v.y -= 0.01 y``). Spawn as in the example:
    fish at depth y U(-0.6, 0.6) (x, z U(-0.8, 0.8)), velocity (U±0.05, U±0.01, U±0.05), energy
    U(0, 1), preferred depth = depth + U(-0.1, 0.1), colour by depth (gold near the surface, blue
    deep); the shark in (±0.3, ±0.2, ±0.3), velocity (U±0.1, 0, U±0.1), red, scale 4. rdpe's
    ``Typed{Drag}`` and ``Typed{SpeedLimit}`` emit nothing (dropped); here they act as written:
    fish Drag 2.5 and SpeedLimit 0.02..0.5, shark Drag 1.8 and SpeedLimit 0.01..0.35."""
    need_3d("aquarium", dim)
    sharks = min(sharks, n)

    def spawn(ctx):
        b = ctx.scene.num_worlds
        shark = (index(ctx, n) >= n - sharks).expand(b, n)
        depth = uniform_range(ctx, -0.6, 0.6, n, stream="depth")
        fish_pos = torch.stack([uniform_range(ctx, -0.8, 0.8, n, stream="x"), depth,
                                uniform_range(ctx, -0.8, 0.8, n, stream="z")], -1)
        shark_pos = uniform_range(ctx, -1.0, 1.0, n, 3, stream="shark") * const(ctx, (0.3, 0.2, 0.3))
        fish_vel = uniform_range(ctx, -1.0, 1.0, n, 3, stream="vel") * const(ctx, (0.05, 0.01, 0.05))
        shark_vel = uniform_range(ctx, -0.1, 0.1, n, 3, stream="svel") * const(ctx, (1.0, 0.0, 1.0))
        factor = (depth + 0.6) / 1.2
        fish_rgb = torch.stack([0.3 + factor * 0.4, 0.5 + uniform_range(ctx, 0.0, 0.3, n, stream="green"),
                                0.5 + (1.0 - factor) * 0.4], -1)
        rgb = torch.where(shark[..., None], const(ctx, (0.9, 0.2, 0.15)), fish_rgb)
        return {"pos": torch.where(shark[..., None], shark_pos, fish_pos),
                "vel": torch.where(shark[..., None], shark_vel, fish_vel), "type": shark.to(torch.int64),
                "preferred_depth": torch.where(shark, 0.0, depth + uniform_range(ctx, -0.1, 0.1, n, stream="pd")),
                "energy": torch.where(shark, 0.0, ctx.uniform(n, stream="energy")),
                "color": torch.cat([rgb, torch.ones_like(rgb[..., :1])], -1),
                "scale": torch.where(shark, 4.0, 1.0).to(ctx.scene.dtype)}

    def panic(p):
        ctx = p.ctx
        near = (p.mask & (p.gather(ctx.state.type) == 1) & (p.dist < 0.15)).any(2) & (ctx.state.type == 0)
        ctx.set("panic", torch.where(near, 0.5, ctx.value("panic")))

    def behave(ctx):
        fish, shark = ctx.state.type == 0, ctx.state.type == 1
        n_ = ctx.scene.num_particles
        panic_v = (ctx.value("panic") - 0.02).clamp(min=0.0)
        energy = ctx.value("energy") + 0.015
        speed = ctx.vel.norm(dim=-1)
        dart = fish & (energy > 1.0) & (speed > 0.01) & (panic_v < 0.3)
        v = torch.where(dart[..., None], ctx.vel + ctx.vel / speed.clamp(min=1e-12)[..., None] * 0.1, ctx.vel)
        energy = torch.where(dart, ctx.uniform(n_, stream=1) * 0.5, energy)
        scared = fish & (panic_v > 0.5)
        jolt = (ctx.uniform(n_, 3, stream=2) - 0.5) * (panic_v * 0.08)[..., None] * const(ctx, (1.0, 0.2, 1.0))
        v = torch.where(scared[..., None], v + jolt, v)
        x, y, z = ctx.state.pos[..., 0], ctx.state.pos[..., 1], ctx.state.pos[..., 2]
        vy = v[..., 1] + torch.where(fish, (ctx.value("preferred_depth") - y) * 0.015 - 0.08 * (y > 0.85) + 0.08 * (y < -0.85), 0.0)
        vx = v[..., 0] + torch.where(shark, -0.015 * (x > 0.7) + 0.015 * (x < -0.7), 0.0)
        vy = vy + torch.where(shark, -0.01 * (y > 0.5) + 0.01 * (y < -0.5) - y * 0.01, 0.0)
        vz = v[..., 2] + torch.where(shark, -0.015 * (z > 0.7) + 0.015 * (z < -0.7), 0.0)
        ctx.vel = torch.stack([vx, vy, vz], -1)
        ctx.set("panic", torch.where(fish, panic_v, ctx.value("panic")))
        ctx.set("energy", torch.where(fish, energy, ctx.value("energy")))
        ctx.set("scale", torch.where(shark, 4.0, ctx.value("scale")).to(ctx.dtype))

    rules = [
        R.Typed(R.Separate(radius=0.03, strength=1.5), self_type=0, other_type=0),
        R.Typed(R.Cohere(radius=0.15, strength=0.3), self_type=0, other_type=0),
        R.Typed(R.Align(radius=0.1, strength=1.0), self_type=0, other_type=0),
        R.Evade(self_type=0, threat_type=1, radius=0.2, strength=2.0),
        R.NeighborCustom(panic, radius=0.15, channels=("panic",)),
        R.Chase(self_type=1, target_type=0, radius=0.6, strength=0.3),
        R.Custom(fn=behave, channels=("energy", "preferred_depth", "scale")),
        R.Typed(R.Drag(k=2.5), self_type=0), R.Typed(R.Drag(k=1.8), self_type=1),
        R.Typed(R.SpeedLimit(min=0.02, max=0.5), self_type=0), R.Typed(R.SpeedLimit(min=0.01, max=0.35), self_type=1),
        R.BounceWalls(),
    ]
    channels = {"panic": 0, "energy": 0, "preferred_depth": 0, "scale": SCALE, "color": COLOR}
    return Simulation(n, rules, dim=3, bounds=1.0, spawn=spawn, channels=channels, num_types=2, **kw)


def multi_particle(n: int = 3030, dim: int = 3, predators: int = 30, **kw: Any) -> Simulation:
    """multi_particle.rs: boids (type 0; typed Separate 0.05/2.5, Cohere 0.15/1.2, Align 0.12/1.8,
    Evade 0.3/5) and predators (type 1; Chase 0.5/3.5, typed Separate 0.15/1.5) whose hunger
    (decaying at 0.02/s) boosts their speed by up to 1.5x per step; SpeedLimit 2.5, Drag 2. Spawn as
    in the example: 3000 boids in ±0.9 and 30 predators (the last slots) in ±0.4 per axis,
    velocities U(-0.05, 0.05) per axis."""
    predators = min(predators, n)

    def hungry(ctx):
        pred = ctx.state.type == 1
        hunger = (ctx.value("hunger") - ctx.dt * 0.02).clamp(min=0.0)
        boost = 1.0 + (1.0 - hunger) * 0.5
        ctx.vel = torch.where(pred[..., None], ctx.vel * boost[..., None], ctx.vel)
        ctx.set("hunger", torch.where(pred, hunger, ctx.value("hunger")))

    rules = [
        R.Typed(R.Separate(radius=0.05, strength=2.5), self_type=0, other_type=0),
        R.Typed(R.Cohere(radius=0.15, strength=1.2), self_type=0, other_type=0),
        R.Typed(R.Align(radius=0.12, strength=1.8), self_type=0, other_type=0),
        R.Evade(self_type=0, threat_type=1, radius=0.3, strength=5.0),
        R.Chase(self_type=1, target_type=0, radius=0.5, strength=3.5),
        R.Typed(R.Separate(radius=0.15, strength=1.5), self_type=1, other_type=1),
        R.Custom(fn=hungry, channels=("hunger",)),
        R.SpeedLimit(min=0.0, max=2.5),
        R.Drag(k=2.0),
        R.BounceWalls(),
    ]
    def spawn(ctx):
        b = ctx.scene.num_worlds
        predator = (index(ctx, n) >= n - predators).expand(b, n)
        spread = torch.where(predator, 0.4, 0.9).to(ctx.scene.dtype)[..., None]
        return {"pos": uniform_range(ctx, -1.0, 1.0, n, dim, stream="pos") * spread,
                "vel": uniform_range(ctx, -0.05, 0.05, n, dim, stream="vel"), "type": predator.to(torch.int64)}

    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=spawn, channels={"hunger": Channel("float", 0, 1.0)},
                      num_types=2, **kw)


def shockwave(n: int = 30000, dim: int = 3, **kw: Any) -> Simulation:
    """shockwave.rs: a shell of particles (the example's golden-ratio layout) hit by a repeating
    shockwave (speed 0.8, width 0.25, strength 4, every 3 s), a breathing Pulse (0.5 at 0.3 Hz),
    an inward Radial pull (-0.8, linear within 2), Drag 1.5, SpeedLimit 1.5, walls at ±1.5."""
    need_3d("shockwave", dim)

    def spawn(ctx):
        i = index(ctx, n).to(ctx.scene.dtype)
        phi = i / n * math.pi * 2.0 * 100.0
        theta = torch.remainder(i * 0.618034, 1.0) * math.pi
        r = 0.3 + torch.remainder(i * 0.381966, 0.4)
        pos = torch.stack([r * torch.sin(theta) * torch.cos(phi), r * torch.cos(theta), r * torch.sin(theta) * torch.sin(phi)], -1)
        return {"pos": pos.expand(ctx.scene.num_worlds, n, 3).clone()}

    zero = (0.0, 0.0, 0.0)
    rules = [
        R.Shockwave(origin=zero, speed=0.8, width=0.25, strength=4.0, repeat=3.0),
        R.Pulse(point=zero, strength=0.5, frequency=0.3, radius=0.0),
        R.Radial(point=zero, strength=-0.8, radius=2.0, falloff="linear"),
        R.Drag(k=1.5),
        R.SpeedLimit(min=0.0, max=1.5),
        R.BounceWalls(),
    ]
    return Simulation(n, rules, dim=3, bounds=1.5, spawn=spawn, **kw)


def _rainbow(ctx, t: Tensor) -> Tensor:
    h = torch.remainder(t, 1.0)
    r = (h * 6 - 3).abs().clamp(0, 1) - 0.0
    g = (2 - (h * 6 - 2).abs()).clamp(0, 1)
    b = (2 - (h * 6 - 4).abs()).clamp(0, 1)
    return torch.stack([r, g, b], -1)


def glow(n: int = 50000, dim: int = 3, **kw: Any) -> Simulation:
    """glow.rs: a swirling ball of sparks: AttractTo the center (0.5), a swirl ``0.3 / (r_xz + 0.1)``
    about +y, Drag 0.3, SpeedLimit 1.5, walls at ±2; spawned in a ball of 0.8 on tangent
    velocities of 0.3 to 0.6, rainbow colors."""
    need_3d("glow", dim)

    def spawn(ctx):
        b = ctx.scene.num_worlds
        v = ctx.normal(n, 3, stream="dir")
        pos = v / v.norm(dim=-1, keepdim=True).clamp(min=1e-12) * (0.8 * ctx.uniform(n, stream="r") ** (1 / 3))[..., None]
        tangent = torch.stack([-pos[..., 2], torch.zeros_like(pos[..., 0]), pos[..., 0]], -1)
        tangent = tangent / tangent.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        speed = uniform_range(ctx, 0.3, 0.6, n, stream="speed")
        rgb = _rainbow(ctx, index(ctx, n).to(ctx.scene.dtype) / max(n, 1)).expand(b, n, 3) * 0.9
        return {"pos": pos, "vel": tangent * speed[..., None], "color": torch.cat([rgb, torch.ones_like(rgb[..., :1])], -1)}

    def swirl(ctx):
        x, z = ctx.state.pos[..., 0], ctx.state.pos[..., 2]
        s = 0.3 / (torch.sqrt(x * x + z * z) + 0.1)
        return torch.stack([-z, torch.zeros_like(x), x], -1) * s[..., None]

    rules = [R.AttractTo(point=(0.0, 0.0, 0.0), strength=0.5), R.Custom(fn=swirl), R.Drag(k=0.3),
             R.SpeedLimit(min=0.0, max=1.5), R.BounceWalls()]
    return Simulation(n, rules, dim=3, bounds=2.0, spawn=spawn, channels={"color": COLOR}, **kw)


def particle_inspector(n: int = 5000, dim: int = 3, **kw: Any) -> Simulation:
    """particle_inspector.rs: wandering particles (0.3 at 2 Hz) whose energy charges at 0.01/s
    and sets their brightness, a temperature wave; Drag 2, SpeedLimit 0.5, walls at ±2."""

    def spawn(ctx):
        rgb = ctx.uniform(n, 3, stream="rgb") * 0.8 + 0.2
        return {"pos": uniform_range(ctx, -1.5, 1.5, n, dim, stream="pos"), "energy": ctx.uniform(n, stream="e"),
                "color": torch.cat([rgb, torch.ones_like(rgb[..., :1])], -1)}

    def update(ctx):
        energy = (ctx.value("energy") + 0.01 * ctx.dt).clamp(max=1.0)
        ctx.set("energy", energy)
        i = index(ctx, ctx.scene.num_particles).to(ctx.dtype)
        ctx.set("temperature", (torch.sin(t_end(ctx) * 2.0 + i * 0.1) + 1.0) * 0.5)
        rgb = ctx.value("color")[..., :3]
        set_rgb(ctx, rgb * (0.3 + energy * 0.7)[..., None] / rgb.norm(dim=-1, keepdim=True).clamp(min=1e-6))

    rules = [R.Wander(strength=0.3, frequency=2.0), R.Drag(k=2.0), R.SpeedLimit(min=0.0, max=0.5),
             R.Custom(fn=update, channels=("energy", "temperature", "color")), R.BounceWalls()]
    return Simulation(n, rules, dim=dim, bounds=2.0, spawn=spawn, channels={"energy": 0, "temperature": 0, "color": COLOR}, **kw)


@dataclass(frozen=True, eq=False)
class DeclareInputs(R.Rule):
    """A rule that does nothing but hold Inputs that a scene's Custom functions read (a simulation
    makes a slot for every Input it finds in its rules' fields)."""

    registered: ClassVar[bool] = False

    a: Any = None
    b: Any = None
    c: Any = None
    d: Any = None


def custom_dynamic(n: int = 5000, dim: int = 3, **kw: Any) -> Simulation:
    """custom_dynamic.rs: the rule-inspector demo's three dynamic rules with their parameters as
    per-world Inputs (``pulse_freq`` 3, ``radial_strength`` 2, ``spin_speed`` 1.5, ``energy_decay``
    0.1; spacing rule: radius 0.12, ideal spacing 0.05, strength 3, transfer 0.01), Drag 1.5,
    SpeedLimit 2. rdpe silently drops the neighbor rule (``NeighborCustomDynamic`` is never
    emitted); here it runs."""
    need_3d("custom_dynamic", dim)
    freq, radial, spin, decay = (Input(k, v) for k, v in (("pulse_freq", 3.0), ("radial_strength", 2.0),
                                                               ("spin_speed", 1.5), ("energy_decay", 0.1)))

    def spawn(ctx):
        i = index(ctx, n).to(ctx.scene.dtype)
        angle, radius = i * 0.1, 0.3 + torch.remainder(i * 0.001, 0.4)
        y = uniform_range(ctx, -0.1, 0.1, n, stream="y")
        pos = torch.stack([(torch.cos(angle) * radius).expand_as(y), y, (torch.sin(angle) * radius).expand_as(y)], -1)
        return {"pos": pos, "energy": torch.ones_like(y), "phase": uniform_range(ctx, 0.0, 6.28, n, stream="phase")}

    def orbit(ctx):
        to_center = -ctx.state.pos
        dist = to_center.norm(dim=-1, keepdim=True)
        pulse = torch.sin(t_end(ctx) * ctx.scalar(freq, 2) + ctx.value("phase")) * 0.5 + 0.5
        force = torch.where(dist > 0.01, to_center / dist.clamp(min=1e-12) * (ctx.scalar(radial, 2) * pulse)[..., None], 0.0)
        tangent = torch.stack([to_center[..., 2], torch.zeros_like(dist[..., 0]), -to_center[..., 0]], -1)
        tangent = tangent / tangent.norm(dim=-1, keepdim=True).clamp(min=1e-12)
        return force + tangent * ctx.scalar(spin, 3)

    def energy_color(ctx):
        speed = ctx.vel.norm(dim=-1)
        e = ctx.value("energy")
        set_rgb(ctx, torch.stack([0.4 + speed * 0.2, 0.8 * e, 1.0 * (1.0 - speed * 0.1)], -1))
        ctx.set("energy", (e - ctx.scalar(decay, 2) * ctx.dt).clamp(min=0.1))

    def spacing(p):
        keep = p.mask & (p.dist < 0.12) & (p.dist > 0.01)
        diff = p.dist - 0.05
        acc = torch.where(keep[..., None], -p.unit * (torch.sign(diff) * diff.abs() * 3.0)[..., None], 0.0)
        close = (keep & (p.dist < 0.025)).any(2)
        e = p.ctx.value("energy")
        p.ctx.set("energy", torch.where(close, (e + 0.01).clamp(max=1.0), e))
        p.ctx.accelerate(acc.sum(2))

    rules = [DeclareInputs(freq, radial, spin, decay), R.Custom(fn=orbit),
             R.Custom(fn=energy_color, channels=("energy", "phase", "color")), R.NeighborCustom(spacing, radius=0.12),
             R.Drag(k=1.5), R.SpeedLimit(min=0.0, max=2.0), R.BounceWalls()]
    return Simulation(n, rules, dim=3, bounds=1.0, spawn=spawn, channels={"energy": 0, "phase": 0, "color": COLOR}, **kw)


def cpu_readback(n: int = 2000, dim: int = 3, leaders: int = 50, **kw: Any) -> Simulation:
    """cpu_readback.rs: leaders (type 0) wander (2.0 at 50 Hz); followers (type 1) head for the
    leaders' center of mass (3.0). rdpe reads the state back to the CPU every 10 frames and feeds
    the mean in as a uniform (so followers chase a stale center); here the center is a tensor
    reduction of the current step, no host round trip; Separate 0.08/2, SpeedLimit 1.5, Drag 1.5."""
    leaders = min(leaders, n)

    def follow(ctx):
        lead = (ctx.state.type == 0) & ctx.state.alive_mask()
        count = lead.sum(1, keepdim=True).clamp(min=1).to(ctx.dtype)
        com = (ctx.state.pos * lead[..., None]).sum(1, keepdim=True) / count[..., None]
        to = com - ctx.state.pos
        dist = to.norm(dim=-1, keepdim=True)
        acc = torch.where(dist > 0.01, to / dist.clamp(min=1e-12) * 3.0, 0.0)
        return torch.where((ctx.state.type == 1)[..., None], acc, 0.0)

    rules = [R.Typed(R.Wander(strength=2.0, frequency=50.0), self_type=0), R.Custom(fn=follow, channels=("type",)),
             R.Separate(radius=0.08, strength=2.0), R.SpeedLimit(min=0.0, max=1.5), R.Drag(k=1.5), R.BounceWalls()]
    spawn = Spawn(Box((-0.8,) * dim, (0.8,) * dim), types=[leaders, n - leaders])
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=spawn, **kw)


def mouse_force(ctx, point: Tensor, attract: Tensor, repel: Tensor) -> None:
    """input_demo.rs's mouse force toward ``point`` (``[B or 1, 1, D]``): a pull ``attract / (d + 0.5)``
    and a push ``repel / (d² + 0.3)`` within 2, both beyond 0.05; colours by speed (blue to orange at 3)."""
    to = point - ctx.state.pos
    dist = to.norm(dim=-1, keepdim=True)
    unit = to / dist.clamp(min=1e-12)
    pull = torch.where(dist > 0.05, unit * attract / (dist + 0.5), 0.0)
    push = torch.where((dist > 0.05) & (dist < 2.0), -unit * repel / (dist * dist + 0.3), 0.0)
    ctx.accelerate(pull + push)
    set_rgb(ctx, lerp3(ctx, (0.3, 0.6, 1.0), (1.0, 0.4, 0.2), (ctx.vel.norm(dim=-1) / 3.0).clamp(0, 1)))


def input_demo(n: int = 20000, dim: int = 3, **kw: Any) -> Simulation:
    """input_demo.rs: motes pulled toward the mouse (``8 / (d + 0.5)``, left button) or pushed away
    (``12 / (d² + 0.3)`` within 2, right button), colored by speed. The mouse is scripted: it
    circles at radius 1 in the z = 0 plane, attracting for 2 s and repelling for 1 s in turn;
    Drag 2, SpeedLimit 5, walls at ±2."""
    need_3d("input_demo", dim)

    def mouse(ctx):
        t = t_end(ctx, 3)
        force_pos = torch.cat([torch.cos(t * 0.7), torch.sin(t * 0.7), torch.zeros_like(t)], -1)
        phase = torch.remainder(t, 3.0)
        attract = torch.where(phase < 2.0, 8.0, 0.0)
        repel = torch.where(phase >= 2.0, 12.0, 0.0)
        mouse_force(ctx, force_pos, attract, repel)

    def spawn(ctx):
        return {"pos": uniform_range(ctx, -1.5, 1.5, n, 3, stream="pos")}

    rules = [R.Custom(fn=mouse, channels=("color",)), R.Drag(k=2.0), R.SpeedLimit(min=0.0, max=5.0), R.BounceWalls()]
    return Simulation(n, rules, dim=3, bounds=2.0, spawn=spawn, channels={"color": COLOR}, **kw)


def _terrain(x: Tensor, z: Tensor) -> Tensor:
    r2 = x * x + z * z
    return (torch.exp(-r2 * 3.0) * 0.5 + torch.sin(x * 8.0) * torch.sin(z * 8.0) * 0.1 * torch.exp(-r2 * 2.0)
            + torch.sin(x * 5.0 + 1.0) * torch.sin(z * 7.0 + 2.0) * 0.08)


def erosion(n: int = 5000, dim: int = 3, **kw: Any) -> Simulation:
    """erosion.rs: rain droplets flowing down an analytic heightmap (central difference ε = 0.02
    of the example's terrain, flow ``-2 ∇h``), jittered, damped ×0.97 per step, picking up
    sediment when fast; droplets leaving r = 0.95 or pooling low respawn near the summit."""
    need_3d("erosion", dim)

    def spawn(ctx):
        angle = 2 * math.pi * ctx.uniform(n, stream="a")
        r = 0.3 * ctx.uniform(n, stream="r")
        x, z = torch.cos(angle) * r, torch.sin(angle) * r
        return {"pos": torch.stack([x, _terrain(x, z) + 0.1, z], -1)}

    def flow(ctx):
        n_ = ctx.scene.num_particles
        x, z = ctx.state.pos[..., 0], ctx.state.pos[..., 2]
        eps = 0.02
        gx = (_terrain(x + eps, z) - _terrain(x - eps, z)) / (2 * eps)
        gz = (_terrain(x, z + eps) - _terrain(x, z - eps)) / (2 * eps)
        v = ctx.vel + torch.stack([-gx, torch.zeros_like(gx), -gz], -1) * 2.0 * ctx.dt
        jitter = ctx.normal(n_, 3, stream=1)
        jitter = jitter / jitter.norm(dim=-1, keepdim=True).clamp(min=1e-12) * 0.1
        v = v + jitter * const(ctx, (1.0, 0.0, 1.0)) * ctx.dt
        v = v * 0.97
        speed = v.norm(dim=-1)
        sed = ctx.value("sediment")
        sed = torch.where(speed > 0.2, (sed + speed * ctx.dt * 0.5).clamp(max=1.0), (sed - ctx.dt * 0.3).clamp(min=0.0))
        height = _terrain(x, z) + 0.1
        respawn = (torch.sqrt(x * x + z * z) > 0.95) | ((speed < 0.05) & (height < 0.15))
        angle = 2 * math.pi * ctx.uniform(n_, stream=2)
        r = 0.3 * ctx.uniform(n_, stream=3)
        nx, nz = torch.cos(angle) * r, torch.sin(angle) * r
        ctx.vel = torch.where(respawn[..., None], 0.0, v)
        ctx.set("sediment", torch.where(respawn, 0.0, sed))
        set_rgb(ctx, lerp3(ctx, (0.3, 0.6, 1.0), (0.6, 0.4, 0.2), sed))
        ctx.set("respawn_x", torch.where(respawn, nx, x))
        ctx.set("respawn_z", torch.where(respawn, nz, z))

    def place(ctx):  # rdpe edits the position in the same frame: y on the terrain, respawns moved
        x, z = ctx.value("respawn_x"), ctx.value("respawn_z")
        moved = (x != ctx.state.pos[..., 0]) | (z != ctx.state.pos[..., 2])
        x = torch.where(moved, x, ctx.pos[..., 0])
        z = torch.where(moved, z, ctx.pos[..., 2])
        ctx.pos = torch.stack([x, _terrain(x, z) + 0.1, z], -1)

    rules = [R.Custom(fn=flow, channels=("sediment", "color", "respawn_x", "respawn_z")), R.Custom(fn=place, stage="position")]
    channels = {"sediment": 0, "color": COLOR, "respawn_x": 0, "respawn_z": 0}
    return Simulation(n, rules, dim=3, bounds=1.0, spawn=spawn, channels=channels, **kw)


def gravity_visualizer(n: int = 8000, dim: int = 3, **kw: Any) -> Simulation:
    """gravity_visualizer.rs: softened n-body gravity (0.2, ε 0.05, radius 0.8), masses depositing
    a "potential" field (0.15 · mass per step; rdpe's 48³ grid, extent 1.5, decay 0.92/frame, blur
    0.25 twice: here a 48-cell field, decay rate ``-ln(0.92) · 60`` /s), drag 0.5 (``v *= 1 - 0.5 dt``)."""
    res = 48 if dim == 3 else 96
    field = Field("potential", res, diffusion=0.25 * (3.0 / res) ** 2 * 60 * 2, decay=-math.log(0.92) * 60)

    def spawn(ctx):
        pos = ctx.normal(n, dim, stream="pos") * 0.4
        return {"pos": pos.clamp(-1.4, 1.4), "mass": uniform_range(ctx, 0.5, 1.5, n, stream="m")}

    def drag(ctx):
        ctx.vel = ctx.vel * (1.0 - 0.5 * ctx.dt)

    rules = [R.NBodyGravity(strength=0.2, softening=0.05, radius=0.8),
             R.Deposit(field="potential", amount=0.15 * 60, channel="mass", kernel="nearest"),
             R.Custom(fn=drag), R.BounceWalls()]
    return Simulation(n, rules, dim=dim, bounds=1.5, spawn=spawn, fields=[field], channels={"mass": 0}, **kw)


def volume_render(n: int = 5000, dim: int = 3, **kw: Any) -> Simulation:
    """volume_render.rs: agents swirling (Vortex 0.5 about +y), wandering (0.3 at 100 Hz) and
    attracted to the center (0.2) lay a "density" field (0.3 per step; rdpe's 64³ grid, decay
    0.95, blur 0.2 twice), SpeedLimit 1, walls at ±1."""
    need_3d("volume_render", dim)
    field = Field("density", 64, diffusion=0.2 * (2.0 / 64) ** 2 * 60 * 2, decay=-math.log(0.95) * 60)

    def spawn(ctx):
        return {"pos": rdpe_sphere(ctx, 0.2, 0.8, "pos")}

    rules = [R.Vortex(center=(0.0, 0.0, 0.0), axis=(0.0, 1.0, 0.0), strength=0.5), R.Wander(strength=0.3, frequency=100.0),
             R.AttractTo(point=(0.0, 0.0, 0.0), strength=0.2), R.SpeedLimit(min=0.0, max=1.0),
             R.Deposit(field="density", amount=0.3 * 60, kernel="nearest"), R.BounceWalls()]
    return Simulation(n, rules, dim=3, bounds=1.0, spawn=spawn, fields=[field], **kw)


def lorenz_attractor(n: int = 20000, dim: int = 3, **kw: Any) -> Simulation:
    """experimental/lorenz_attractor_interactive.rs: every particle follows the Lorenz flow
    (σ 10, ρ 28, β 8/3, speed 0.15, scale 0.04; rdpe's y-up axes hold Lorenz z), plus Drag 0.1
    (applied after the flow sets the velocity, as rdpe's)."""
    need_3d("lorenz_attractor", dim)
    scale, sigma, rho, beta, speed = 0.04, 10.0, 28.0, 8.0 / 3.0, 0.15

    def spawn(ctx):
        i = index(ctx, n).to(ctx.scene.dtype)
        t = i / max(n, 1)
        angle = t * 2 * math.pi * 100.0
        r = 0.5 + torch.remainder(index(ctx, n), 100).to(ctx.scene.dtype) * 0.01
        x, y = 1.0 + r * torch.cos(angle) * 0.3, 1.0 + r * torch.sin(angle) * 0.3
        z = 25.0 + torch.remainder(index(ctx, n), 50).to(ctx.scene.dtype) * 0.1
        pos = torch.stack([x * scale, (z - 25.0) * scale, y * scale], -1)
        return {"pos": pos.expand(ctx.scene.num_worlds, n, 3).clone()}

    def flow(ctx):
        lx, ly, lz = ctx.state.pos[..., 0] / scale, ctx.state.pos[..., 2] / scale, ctx.state.pos[..., 1] / scale + 25.0
        dx, dy, dz = sigma * (ly - lx), lx * (rho - lz) - ly, lx * ly - beta * lz
        ctx.vel = torch.stack([dx, dz, dy], -1) * scale * speed

    return Simulation(n, [R.Custom(fn=flow), R.Drag(k=0.1)], dim=3, bounds=3.0, spawn=spawn, **kw)


def aurora(n: int = 150000, dim: int = 3, **kw: Any) -> Simulation:
    """experimental/aurora.rs: charged particles falling into a dipole field (strength 2, dipole
    0.8 below the center) feel the Lorentz force ``q v × B``, a weak gravity (0.1) and drag 0.3;
    those below y = -0.8 are re-injected at the top (speed 0.5), soft walls at |x|, |z| = 1.2."""
    need_3d("aurora", dim)

    def spawn(ctx):
        pos = torch.stack([uniform_range(ctx, -1.0, 1.0, n, stream="x"), uniform_range(ctx, 0.2, 0.9, n, stream="y"),
                           uniform_range(ctx, -1.0, 1.0, n, stream="z")], -1)
        vel = torch.stack([uniform_range(ctx, -0.05, 0.05, n, stream="vx"), uniform_range(ctx, -0.6, -0.4, n, stream="vy"),
                           uniform_range(ctx, -0.05, 0.05, n, stream="vz")], -1)
        charge = torch.where(ctx.uniform(n, stream="q") < 0.5, -1.0, 1.0).to(ctx.scene.dtype)
        return {"pos": pos, "vel": vel, "charge": charge, "energy": torch.ones_like(charge)}

    def lorentz(ctx):
        r = ctx.state.pos - const(ctx, (0.0, -0.8, 0.0))
        r_len = r.norm(dim=-1, keepdim=True).clamp(min=0.1)
        rn = r / r_len
        field_b = torch.stack([-rn[..., 0] * rn[..., 1], 1.0 - rn[..., 1] ** 2, -rn[..., 2] * rn[..., 1]], -1) * 2.0 / r_len ** 2
        v = ctx.vel
        v = v + torch.cross(v, field_b, dim=-1) * ctx.value("charge")[..., None] * ctx.dt
        v = v - const(ctx, (0.0, 0.1, 0.0)) * ctx.dt
        ctx.set("energy", (v.norm(dim=-1) * 2.0 + (0.5 - ctx.state.pos[..., 1]).clamp(min=0)).clamp(max=2.0))
        ctx.vel = v * (1.0 - 0.3 * ctx.dt)

    def inject(ctx):
        t = t_end(ctx)
        pos, vel = ctx.pos, ctx.vel
        low = pos[..., 1] < -0.8
        x = pos[..., 0] * 0.5 + torch.sin(t * 0.3 + pos[..., 2] * 2.0) * 0.3
        new_pos = torch.stack([x, torch.full_like(x, 0.9), pos[..., 2]], -1)
        new_vel = torch.stack([torch.sin(pos[..., 2] * 10.0) * 0.05, torch.full_like(x, -0.5), torch.cos(x * 10.0) * 0.05], -1)
        pos = torch.where(low[..., None], new_pos, pos)
        vel = torch.where(low[..., None], new_vel, vel)
        ctx.set("energy", torch.where(low, 0.5, ctx.value("energy")))
        wall = constant((True, False, True), torch.bool, ctx.device)
        out = (pos.abs() > 1.2) & wall
        pos = torch.where(out, torch.sign(pos) * 1.2, pos)
        vel = torch.where(out, vel * -0.3, vel)
        ctx.pos, ctx.vel = pos, vel
        e = ctx.value("energy").clamp(max=1.5)
        alt = (pos[..., 1] + 1.0) / 2.0
        green, purple = const(ctx, (0.1, 0.9, 0.3)), const(ctx, (0.6, 0.2, 0.8))
        set_rgb(ctx, torch.where((alt > 0.6)[..., None], purple, green) * e[..., None])

    rules = [R.Custom(fn=lorentz, channels=("charge", "energy")), R.Custom(fn=inject, stage="position", channels=("color",))]
    return Simulation(n, rules, dim=3, bounds=2.0, spawn=spawn, channels={"charge": 0, "energy": 0, "color": COLOR}, **kw)


def galaxy_classic(n: int = 30000, dim: int = 3, **kw: Any) -> Simulation:
    """galaxy.rs: a disk of stars (masses 0.5 to 4.5, power law) on near-circular orbits around a
    softened central mass (GM 0.3, ε 0.1, capped at 3), with mass-weighted softened gravity
    between stars within 0.2 (``0.015 m_j / (d² + 0.03²)``; rdpe's has no radius test and sees
    its 27 cells), Drag 0.1, walls at ±10, scale ``√m / 2``."""
    need_3d("galaxy_classic", dim)

    def spawn(ctx):
        r = uniform_range(ctx, 0.05, 0.9, n, stream="r") ** 0.5
        theta = 2 * math.pi * ctx.uniform(n, stream="theta")
        z = uniform_range(ctx, -0.02, 0.02, n, stream="z") * (1 - r)
        speed = torch.sqrt(0.5 / r.clamp(min=0.1)) * 0.8
        perturb = uniform_range(ctx, -0.05, 0.05, n, stream="p")
        pos = torch.stack([r * torch.cos(theta), r * torch.sin(theta), z], -1)
        vel = torch.stack([-torch.sin(theta) * speed + perturb, torch.cos(theta) * speed + perturb, torch.zeros_like(z)], -1)
        mass = ctx.uniform(n, stream="m") ** 3 * 4.0 + 0.5
        return {"pos": pos, "vel": vel, "mass": mass, "scale": torch.sqrt(mass) * 0.5}

    def stars(p):
        m = p.gather(p.ctx.state.channels["mass"])
        force = m * 0.015 / (p.dist * p.dist + 0.03 * 0.03)
        return torch.where(p.mask[..., None], p.unit * force[..., None], 0.0)

    def center(ctx):
        to = -ctx.state.pos
        dist = to.norm(dim=-1, keepdim=True)
        acc = (0.3 / (dist * dist + 0.01)).clamp(max=3.0)
        return to / dist.clamp(min=0.01) * acc

    rules = [R.NeighborCustom(stars, radius=0.2, channels=("mass",)), R.Drag(k=0.1), R.Custom(fn=center, channels=("scale",)),
             R.BounceWalls()]
    return Simulation(n, rules, dim=3, bounds=10.0, spawn=spawn, channels={"mass": 0, "scale": SCALE}, **kw)


def particle_life_classic(n: int = 6000, dim: int = 3, **kw: Any) -> Simulation:
    """experimental/particle_life_interactive.rs, its "ecosystem" preset: 4 types, rdpe's
    ``s (1 - d/r)²`` kernel with a per-pair radius, Drag 2, SpeedLimit 1.5, periodic box ±1.5.
    rdpe's code repels for positive strength; here positive attracts, as its UI labels say."""
    strength = [[0.5, 1.0, -0.3, 0.2], [-0.8, 0.3, 0.6, 0.1], [0.4, -0.5, 0.2, 0.3], [0.3, 0.3, 0.3, -0.8]]
    radius = [[0.3, 0.4, 0.2, 0.3], [0.3, 0.25, 0.35, 0.2], [0.3, 0.25, 0.2, 0.3], [0.4, 0.4, 0.4, 0.3]]
    dtype = kw.get("dtype", torch.float32)
    device = kw.get("device", "cpu")
    rules = [R.InteractionMatrix(strength=strength, radius=torch.tensor(radius, dtype=dtype, device=device), kernel="rdpe"),
             R.Drag(k=2.0), R.SpeedLimit(max=1.5), R.WrapWalls()]
    counts = [n // 4 + (1 if t < n % 4 else 0) for t in range(4)]
    return Simulation(n, rules, dim=dim, bounds=1.5, spawn=Spawn(Box(), types=counts), **kw)


# ----------------------------------------------------------------------------- soft bodies (issue 20)
def rope(n: int = 40, dim: int = 2, **kw: Any) -> Simulation:
    """A rope: ``ChainSprings`` (stiffness 2000, damping 2, rest 0.04, max stretch 1.5) under
    gravity, its first slot pinned; a chain of ``n`` slots hanging from the top left."""
    rest = 0.04

    def spawn(ctx):
        i = index(ctx, n).to(ctx.scene.dtype)
        pos = torch.zeros(ctx.scene.num_worlds, n, dim, dtype=ctx.scene.dtype, device=ctx.scene.device)
        pos[..., 0] = -0.8 + i * rest
        pos[..., 1] = 0.8
        return {"pos": pos, "pinned": (index(ctx, n) == 0).expand(ctx.scene.num_worlds, n).clone()}

    rules = [R.Gravity(g=2.0), R.ChainSprings(stiffness=2000.0, damping=2.0, rest_length=rest, max_stretch=1.5),
             R.OnCondition(lambda c: c.value("pinned"), R.Set("vel", (0.0,) * dim)), R.BounceWalls()]
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=spawn, channels={"pinned": Channel("bool")},
                      dt=kw.pop("dt", 1 / 240), **kw)


def cloth(n: int = 400, dim: int = 3, **kw: Any) -> Simulation:
    """A cloth: a ``cols x rows`` sheet (``n`` rounded to a full rectangle of ~n slots, the
    rest dead) bonded to its 4 axis and 4 diagonal neighbors (``BondSprings``, stiffness 1500,
    damping 1, rest lengths from the layout), the top row pinned, falling under gravity."""
    need_3d("cloth", dim)
    if not (isinstance(n, int) and n >= 4):
        raise ValueError(f"cloth: n: expected at least 4 particles (a 2 x 2 sheet), got {n!r}")
    cols = max(2, int(math.sqrt(n)))
    rows = max(1, n // cols)
    used = rows * cols
    spacing = 1.2 / max(cols - 1, 1)

    def spawn(ctx):
        b, dt_ = ctx.scene.num_worlds, ctx.scene.dtype
        r = torch.arange(n) // cols
        c = torch.arange(n) % cols
        pos = torch.stack([-0.6 + c * spacing, 0.8 - torch.zeros(n), -0.6 + r * spacing], -1).to(dt_)
        bonds = torch.full((n, 8), -1, dtype=torch.int32)
        bonds[:used] = grid_bonds(rows, cols, diagonal=True)
        from .rules.bonds import bond_lengths  # noqa: PLC0415

        rest = bond_lengths(pos, bonds)
        alive = torch.arange(n) < used
        pinned = (r == 0) & alive
        expand = lambda t: t.expand(b, *t.shape).clone()  # noqa: E731
        return {"pos": expand(pos), "bonds": expand(bonds), "rest": expand(rest), "alive": expand(alive),
                "pinned": expand(pinned)}

    rules = [R.Gravity(g=2.0), R.BondSprings(stiffness=1500.0, damping=1.0, rest="rest"),
             R.OnCondition(lambda c: c.value("pinned"), R.Set("vel", (0.0, 0.0, 0.0))), R.BounceWalls()]
    channels = {"bonds": Channel("int", 8, default=-1), "rest": 8, "pinned": Channel("bool")}
    return Simulation(n, rules, dim=3, bounds=1.0, spawn=spawn, channels=channels, dt=kw.pop("dt", 1 / 240), **kw)


def soft_body(n: int = 33, dim: int = 2, **kw: Any) -> Simulation:
    """A soft wheel: ``RadialSprings`` (a hub, slot 0, and a ring of ``n - 1``; hub stiffness 300,
    ring 600, damping 0.5, the hub feeling its spokes' reactions) dropped onto the floor."""
    if not (isinstance(n, int) and n >= 4):
        raise ValueError(f"soft_body: n: expected at least 4 particles (a hub and a ring of 3), got {n!r}")
    ring = n - 1
    radius = 0.3
    ring_length = 2 * radius * math.sin(math.pi / ring)

    def spawn(ctx):
        angle = index(ctx, ring).to(ctx.scene.dtype) * 2 * math.pi / ring
        pts = torch.zeros(n, dim, dtype=ctx.scene.dtype, device=ctx.scene.device)
        pts[1:, 0] = torch.cos(angle) * radius
        pts[1:, 1] = torch.sin(angle) * radius
        pts[:, 1] += 0.4
        return {"pos": pts.expand(ctx.scene.num_worlds, n, dim).clone(),
                "vel": const(ctx, (0.5, 0.0, 0.0)[:dim]).expand(ctx.scene.num_worlds, n, dim).clone()}

    rules = [R.Gravity(g=2.0), R.RadialSprings(hub_stiffness=300.0, ring_stiffness=600.0, damping=0.5, hub_length=radius,
                                               ring_length=ring_length, hub_reaction=True), R.BounceWalls(restitution=0.6)]
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=spawn, dt=kw.pop("dt", 1 / 240), **kw)


# ----------------------------------------------------------------------------- lifecycles (issue 20)
def _lifecycle_scene(life: Lifecycle, n: int, dim: int, extra=(), **kw: Any) -> Simulation:
    rules = life.rules() + list(extra)
    channels = {**life.channels(), **kw.pop("channels", {})}
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=life.spawn(Spawn()), channels=channels, **kw)


def _at(dim: int, *xyz: float) -> tuple[float, ...]:
    return tuple(xyz[:dim])


def fire(n: int = 3000, dim: int = 3, **kw: Any) -> Simulation:
    """rdpe's ``Lifecycle::fire``: a cone of flames rising from the floor (1.5 s lives, fading,
    shrinking, yellow-white to red-orange), rate 1500/s, with a little lift and drag."""
    return _lifecycle_scene(Lifecycle.fire(_at(dim, 0.0, -0.8, 0.0), 1500.0), n, dim,
                            [R.Acceleration(a=_at(dim, 0.0, 0.5, 0.0)), R.Drag(k=0.5)], **kw)


def fountain(n: int = 3000, dim: int = 3, **kw: Any) -> Simulation:
    """rdpe's ``Lifecycle::fountain``: a narrow jet (speed 2.5, spread 0.2, 3 s) under gravity 2,
    rate 800/s, bouncing on the floor."""
    return _lifecycle_scene(Lifecycle.fountain(_at(dim, 0.0, -0.9, 0.0), 800.0), n, dim,
                            [R.Gravity(g=2.0), R.BounceWalls(restitution=0.4)], **kw)


def explosion(n: int = 3000, dim: int = 3, **kw: Any) -> Simulation:
    """rdpe's ``Lifecycle::explosion``: a burst of all ``n`` particles at speed 3 (1.2 s lives,
    flash to ember), with the editor's Explosion gravity 3 and drag 0.3."""
    return _lifecycle_scene(Lifecycle.explosion(_at(dim, 0.0, 0.0, 0.0), n), n, dim,
                            [R.Gravity(g=3.0), R.Drag(k=0.3), R.BounceWalls()], **kw)


def smoke(n: int = 3000, dim: int = 3, **kw: Any) -> Simulation:
    """rdpe's ``Lifecycle::smoke``: a slow wide plume (speed 0.3, spread 0.6, 4 s, gray fading),
    rate 600/s, drifting up through turbulence."""
    return _lifecycle_scene(Lifecycle.smoke(_at(dim, 0.0, -0.8, 0.0), 600.0), n, dim,
                            [R.Acceleration(a=_at(dim, 0.0, 0.15, 0.0)), R.Turbulence(scale=2.0, strength=0.2), R.Drag(k=0.3)],
                            **kw)


def sparkler(n: int = 3000, dim: int = 3, **kw: Any) -> Simulation:
    """rdpe's ``Lifecycle::sparkler``: sparks flying out of a small sphere (r 0.02, speed 2, 0.5 s,
    white to orange), rate 4000/s, under gravity 1."""
    return _lifecycle_scene(Lifecycle.sparkler(_at(dim, 0.0, 0.3, 0.0), 4000.0), n, dim, [R.Gravity(g=1.0)], **kw)


def rain(n: int = 3000, dim: int = 3, **kw: Any) -> Simulation:
    """rdpe's ``Lifecycle::rain``: drops from a sheet at the top (y in [0.9, 1], falling at 2,
    2 s lives, blue-gray), rate 1000/s; each drop splashes into 4 short-lived droplets on
    reaching the floor (a ``SubEmitter`` on death: ``Die`` below y = -0.9)."""
    life = Lifecycle.rain(1000.0, dim)
    splash = [R.Die(lambda c: (c.state.pos[..., 1] < -0.9) & (c.state.type == 0)),
              R.SubEmitter(parent_type=0, child_type=1, count=4, speed=(0.3, 0.8), spread=1.0, inherit_velocity=0.0),
              R.Typed(R.Gravity(g=3.0), self_type=1), R.Typed(R.Lifetime(0.4), self_type=1)]
    rules = life.rules() + splash
    rules[1] = R.Typed(R.Lifetime(2.0), self_type=0)  # the drops' lifetime; splashes have their own
    channels = {**life.channels()}
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=life.spawn(Spawn(types=[n, 0])), channels=channels,
                      num_types=2, **kw)


# ----------------------------------------------------------------------------- more rdpe examples
def black_hole(n: int = 25000, dim: int = 3, **kw: Any) -> Simulation:
    """experimental/black_hole.rs: an accretion disk (type 0, 4/5 of the slots) orbiting a central
    mass (``1.5 / d²``, kept near circular, spiralling in, flattened), falling in (type 1,
    ``8 / d²`` plus 3 inward) within 0.06 and shot out along the poles as jets (type 2, ``±4`` up,
    pulled to the axis) that rejoin the disk beyond |y| = 1.5; Drag 0.3, SpeedLimit 5, periodic ±2.
    rdpe's noise-driven choices (jet side, rejoin radius) use the seeded noise here."""
    need_3d("black_hole", dim)
    disk = n * 4 // 5

    def spawn(ctx):
        b, dt_ = ctx.scene.num_worlds, ctx.scene.dtype
        angle = 2 * math.pi * ctx.uniform(n, stream="a")
        r_disk = uniform_range(ctx, 0.2, 0.9, n, stream="r")
        height = uniform_range(ctx, -0.02, 0.02, n, stream="h") * r_disk
        orbital = torch.sqrt(0.8 / r_disk)
        disk_pos = torch.stack([torch.cos(angle) * r_disk, height, torch.sin(angle) * r_disk], -1)
        disk_vel = torch.stack([-torch.sin(angle) * orbital, torch.zeros_like(angle), torch.cos(angle) * orbital], -1)
        r_jet = uniform_range(ctx, 0.0, 0.05, n, stream="rj")
        side = torch.where(ctx.uniform(n, stream="side") < 0.5, -1.0, 1.0).to(dt_)
        jet_pos = torch.stack([torch.cos(angle) * r_jet, side * uniform_range(ctx, 0.05, 0.1, n, stream="y"),
                               torch.sin(angle) * r_jet], -1)
        jet_vel = torch.stack([torch.zeros_like(side), side * 2.0, torch.zeros_like(side)], -1)
        is_disk = (index(ctx, n) < disk)[None, :, None]
        types = torch.where(index(ctx, n) < disk, 0, 2).expand(b, n).clone()
        return {"pos": torch.where(is_disk, disk_pos, jet_pos), "vel": torch.where(is_disk, disk_vel, jet_vel), "type": types}

    def gravity(pos, mass):
        dist = pos.norm(dim=-1, keepdim=True)
        return torch.where(dist < 0.05, 0.0, -pos / dist.clamp(min=1e-12) * mass / (dist * dist).clamp(min=1e-12))

    def hole(ctx):
        pos, v, types = ctx.state.pos, ctx.vel, ctx.value("type")
        dt = ctx.dt
        n_ = ctx.scene.num_particles
        # the disk
        x, y, z = pos[..., 0], pos[..., 1], pos[..., 2]
        r = torch.sqrt(x * x + z * z)
        vd = v + gravity(pos, 1.5) * dt
        orbital = torch.sqrt(1.5 / r.clamp(min=0.1))
        tangent = torch.stack([-z, torch.zeros_like(x), x], -1) / r.clamp(min=0.01)[..., None]
        tv = (vd * tangent).sum(-1)
        vd = torch.where((tv < orbital * 0.9)[..., None], vd + tangent * ((orbital - tv) * 0.5 * dt)[..., None], vd)
        inward = -torch.stack([x, torch.zeros_like(x), z], -1) / r.clamp(min=1e-12)[..., None] * 0.02
        vd = torch.where((r > 0.15)[..., None], vd + inward * dt, vd)
        vd = vd - torch.stack([torch.zeros_like(y), y * 3.0 * dt, torch.zeros_like(y)], -1)
        dist = pos.norm(dim=-1)
        falls = (types == 0) & (dist < 0.06)
        vd = torch.where(falls[..., None], vd - pos / dist.clamp(min=1e-12)[..., None] * 3.0 * dt, vd)
        # falling in
        vf = v + gravity(pos, 8.0) * dt - pos / dist.clamp(min=1e-12)[..., None] * 3.0 * dt
        out = (types == 1) & (dist < 0.02)
        side = torch.where(ctx.uniform(n_, stream=1) < 0.5, -1.0, 1.0).to(ctx.dtype)
        # jets
        y_sign = torch.sign(y)
        vj = v + torch.stack([-x * 2.0 * dt, y_sign * 4.0 * dt, -z * 2.0 * dt], -1)
        rejoin = (types == 2) & (y.abs() > 1.5)
        angle = 2 * math.pi * ctx.uniform(n_, stream=2)
        rr = 0.4 + ctx.uniform(n_, stream=3) * 0.4
        new_v = torch.where((types == 0)[..., None], vd, torch.where((types == 1)[..., None], vf, vj))
        jet_v = torch.stack([(ctx.uniform(n_, stream=4) - 0.5) * 0.6, side * 3.0, (ctx.uniform(n_, stream=5) - 0.5) * 0.6], -1)
        new_v = torch.where(out[..., None], jet_v, new_v)
        orb = torch.sqrt(0.8 / rr)
        disk_v = torch.stack([-torch.sin(angle) * orb, torch.zeros_like(rr), torch.cos(angle) * orb], -1)
        new_v = torch.where(rejoin[..., None], disk_v, new_v)
        ctx.vel = new_v
        types = torch.where(falls, 1, torch.where(out, 2, torch.where(rejoin, 0, types)))
        ctx.set("type", types)
        ctx.set("jump", torch.where(out, 1.0, torch.where(rejoin, 2.0, 0.0)).to(ctx.dtype))
        ctx.set("jump_x", torch.where(out, 0.0, torch.cos(angle) * rr))
        ctx.set("jump_y", torch.where(out, side * 0.05, 0.0))
        ctx.set("jump_z", torch.where(out, 0.0, torch.sin(angle) * rr))

    def place(ctx):  # rdpe moves the jets' and rejoining particles' positions within the frame
        jump = ctx.value("jump") > 0
        target = torch.stack([ctx.value("jump_x"), ctx.value("jump_y"), ctx.value("jump_z")], -1)
        ctx.pos = torch.where(jump[..., None], target, ctx.pos)

    rules = [R.Custom(fn=hole, channels=("type", "jump", "jump_x", "jump_y", "jump_z")), R.Drag(k=0.3),
             R.SpeedLimit(min=0.0, max=5.0), R.Custom(fn=place, stage="position"), R.WrapWalls()]
    channels = {"jump": 0, "jump_x": 0, "jump_y": 0, "jump_z": 0}
    return Simulation(n, rules, dim=3, bounds=2.0, spawn=spawn, channels=channels, num_types=3, **kw)


def thought_storm(n: int = 18000, dim: int = 3, **kw: Any) -> Simulation:
    """experimental/thought_storm.rs: "neurons" whose energy charges (0.25/s, more on a traveling
    wave and on noise spikes) until they burst outward (energy above 0.75, a kick of
    ``(e - 0.75) · 20``), cluster along noise gradients while calm, stay within r = 0.7, drift up
    (0.3) and along noise differences; scale ``0.5 + 1.5 e``; Drag 2.5, SpeedLimit 2, periodic ±1.5."""
    need_3d("thought_storm", dim)
    from .rules.noise import noise_seed, noise_values  # noqa: PLC0415

    def spawn(ctx):
        return {"pos": rdpe_sphere(ctx, 0.0, 0.7, "pos"), "energy": ctx.uniform(n, stream="e") * 0.5,
                "phase": ctx.uniform(n, stream="phase")}

    def noise(ctx, q, salt=0):
        return noise_values(ctx, q, noise_seed(ctx, salt))

    def think(ctx):
        dt, t = ctx.dt, t_end(ctx, 3)
        pos = ctx.state.pos
        phase = ctx.value("phase") + 0.5 * dt
        ctx.set("phase", torch.where(phase > 1.0, phase - 1.0, phase))
        e = ctx.value("energy") * (1 - 0.02 * dt) + 0.25 * dt
        wave = torch.sin(t[..., 0] * 1.5 + pos.norm(dim=-1) * 4.0)
        e = torch.where(wave > 0.8, e + 0.5 * dt, e)
        spike = noise(ctx, pos * 5.0 + t * 2.0)
        e = torch.where(spike > 0.6, e + (spike - 0.6) * 2.0 * dt, e).clamp(max=1.2)
        eye = torch.eye(3, dtype=ctx.dtype, device=ctx.device) * 0.1
        q = pos * 3.0 + t * 0.1
        grad = torch.stack([noise(ctx, q + eye[k], 1) - noise(ctx, q - eye[k], 1) for k in range(3)], -1)
        v = ctx.vel + grad * ((1.0 - e) * 2.0 * dt)[..., None]
        burst = torch.stack([noise(ctx, pos * 3.0 + t, 2 + k) for k in range(3)], -1)
        strength = (e - 0.75) * 20.0
        dist = pos.norm(dim=-1, keepdim=True)
        outward = torch.where(dist > 0.01, pos / dist.clamp(min=1e-12), 0.0)
        bursting = e > 0.75
        v = torch.where(bursting[..., None], v + burst * strength[..., None] + outward * (strength * 0.5)[..., None], v)
        e = torch.where(bursting, 0.05, e)
        jitter = torch.stack([noise(ctx, pos * 3.0 + t * 3.0, 5 + k) for k in range(3)], -1)
        v = torch.where((e > 0.4)[..., None], v + jitter * ((e - 0.4) * 2.0 * dt)[..., None], v)
        push = ((dist - 0.7) * 5.0).clamp(min=0)
        v = v - outward * push * dt + const(ctx, (0.0, 0.3, 0.0)) * dt
        c = pos * 2.0 + t * 0.2
        drift = torch.stack([noise(ctx, c + eye[(k + 1) % 3] * 1000, 8) - noise(ctx, c - eye[(k + 1) % 3] * 1000, 8)
                             for k in range(3)], -1)
        ctx.vel = v + drift * 0.8 * dt
        ctx.set("energy", e)
        ctx.set("scale", 0.5 + e * 1.5)

    rules = [R.Custom(fn=think, channels=("energy", "phase", "scale")), R.Drag(k=2.5), R.SpeedLimit(min=0.0, max=2.0),
             R.WrapWalls()]
    return Simulation(n, rules, dim=3, bounds=1.5, spawn=spawn, channels={"energy": 0, "phase": 0, "scale": SCALE}, **kw)
