"""Scenes that together hold every neighbor rule of the library that has pair terms, for checking
backends against each other (CPU tests, the Triton interpreter run, the GPU suite).

``catalog_scene(name, dim, periodic, layout, ...)`` builds one; ``CASES`` names them.
"""

from __future__ import annotations

import torch

import rdpe_torch as rt
from rdpe_torch import rules as R


def _rules(name: str, num_worlds: int, dtype: torch.dtype, device) -> list:
    t = lambda values: torch.tensor(values, dtype=dtype, device=device)  # noqa: E731
    if name == "boids":
        return [R.Separate(radius=0.05, strength=3.0), R.Cohere(radius=0.15), R.Align(radius=0.1, strength=2.0),
                R.Collide(radius=0.03, restitution=0.8)]
    if name == "smooth_boids":
        return [R.Cohere(radius=0.12, smooth=True), R.Align(radius=0.1, smooth=True), R.Flock(radius=0.1),
                R.Flock(radius=0.08, smooth=True), R.Avoid(radius=0.07)]
    if name == "fluids":
        return [R.Viscosity(radius=0.1, strength=2.0), R.Pressure(radius=0.1, target_density=2.0),
                R.SurfaceTension(radius=0.1, threshold=6.0)]
    if name == "molecular":
        return [R.LennardJones(sigma=0.03, cutoff=0.08), R.LennardJones(sigma=0.02, cutoff=0.06, mode="force_shift", max_force=50.0),
                R.NBodyGravity(strength=1e-3, softening=0.01, radius=0.1), R.NBodyGravity(radius=0.12, mode="force_shift")]
    if name == "types":
        matrix = [[0.5, -1.0, 0.3], [0.2, 0.4, -0.6], [-0.3, 0.8, 0.1]]
        per_world = t([matrix] * num_worlds) * t([1.0 + 0.5 * w for w in range(num_worlds)])[:, None, None]
        radii = t([[0.1, 0.12, 0.08], [0.12, 0.1, 0.09], [0.08, 0.09, 0.11]])
        return [R.Magnetism(radius=0.1, same_repel=False),
                R.InteractionMatrix(strength=matrix, radius=0.12, kernel="particle_life", core=0.3, core_strength=2.0),
                R.InteractionMatrix(strength=per_world, radius=radii, kernel="rdpe"),
                R.Chase(self_type=0, target_type=1, radius=0.15), R.Evade(self_type=1, threat_type=0, radius=0.1),
                R.Convert(from_type=0, to_type=2, trigger_type=1, radius=0.05, rate=1.0),
                R.Typed(R.Separate(radius=0.06), self_type=1, other_type=2)]
    if name == "per_world":
        radius = t([0.05 + 0.03 * w for w in range(num_worlds)])
        strength = t([1.0 + w for w in range(num_worlds)])
        return [R.Separate(radius=radius, strength=strength), R.Cohere(radius=radius * 2, strength=strength),
                R.Collide(radius=radius * 0.5, restitution=strength * 0.2)]
    if name == "messages":  # neighbor rules that write channels (rdpe_torch.rules.messages)
        rate = t([1.0 + w for w in range(num_worlds)])
        return [R.Diffuse("heat", rate=2.0, radius=0.08), R.Diffuse("heat", rate=rate, radius=0.1),
                R.Accumulate("heat", "total", radius=0.1), R.Accumulate("heat", "mean", radius=0.09, operation="average",
                                                                         falloff="smooth"),
                R.Accumulate("state", "total", radius=0.07, operation="average"),
                R.Signal("heat", "heard", radius=0.1, strength=rate, falloff="inverse"),
                R.Signal("lit", "heard", radius=0.06, falloff="linear"),
                R.OnCollision(radius=0.05, where=lambda p: p.other("lit") & (p.other("heat") > 0.5),
                              action=R.Set("lit", True)),
                R.DLA(seed_type=2, mobile_type=0, stick_radius=0.05, diffusion_strength=0.1),
                R.Send("inbox", lambda p, gain: p.other("heat") * gain * (1 - p.dist / 0.1), radius=0.1,
                       params={"gain": rate}, component=1),
                R.Send("inbox", lambda p: p.own("state") * 1.0 - p.other("state"), radius=0.08, component=0,
                       where=lambda p: p.type_j == 1)]
    raise KeyError(name)


CASES = ("boids", "smooth_boids", "fluids", "molecular", "types", "per_world", "messages")

CHANNELS = {"messages": {"heat": 0, "total": 0, "mean": 0, "heard": 0, "inbox": 2, "state": rt.Channel("int"),
                         "lit": rt.Channel("bool")}}
"""The channels a case's rules read and write."""


def _channel_values(name: str, ctx: rt.SpawnContext) -> dict:
    n = ctx.scene.num_particles
    if name != "messages":
        return {}
    return {"heat": ctx.uniform(n, stream="heat"), "state": (ctx.uniform(n, stream="state") * 4).to(torch.int32),
            "lit": ctx.uniform(n, stream="lit") < 0.3}


def _clustered(ctx: rt.SpawnContext) -> dict:
    """Particles in a few tight Gaussian blobs (many neighbors, coincident-ish pairs)."""
    scene = ctx.scene
    n, d = scene.num_particles, scene.dim
    lo = torch.tensor(scene.lower, dtype=scene.dtype, device=scene.device)
    hi = torch.tensor(scene.upper, dtype=scene.dtype, device=scene.device)
    centers = lo + ctx.uniform(4, d, stream="centers") * (hi - lo)
    pick = (ctx.uniform(n, stream="pick") * 4).long().clamp(max=3)
    pos = torch.gather(centers, 1, pick[..., None].expand(-1, -1, d)) + 0.03 * ctx.normal(n, d, stream="jitter")
    return pos.clamp(lo + 1e-4, hi - 1e-4)


def catalog_scene(name: str, dim: int = 2, periodic: bool = False, layout: str = "uniform", *, n: int = 120,
                  num_worlds: int = 2, dtype: torch.dtype = torch.float32, device="cpu", seed: int = 0,
                  neighbor_method: str = "auto", dt: float = 1.0 / 60.0) -> rt.Simulation:
    """The catalog scene ``name``: ``n`` particles per world of 3 types, ``layout`` uniform or
    clustered, in a box sized for about ten neighbors within 0.1, walls or periodic."""
    bounds = 0.35 if dim == 2 else 0.22
    rules = _rules(name, num_worlds, dtype, device) + [R.WrapWalls() if periodic else R.BounceWalls()]
    counts = [n // 3, n // 3, n - 2 * (n // 3)]

    def spawn(ctx: rt.SpawnContext) -> dict:
        out = rt.Spawn(rt.Box(), speed=(0.1, 0.5), types=counts)(ctx)
        if layout == "clustered":
            out["pos"] = _clustered(ctx)
        out.update(_channel_values(name, ctx))
        return out

    return rt.Simulation(n, rules, num_worlds=num_worlds, dim=dim, bounds=bounds, spawn=spawn, num_types=3, seed=seed,
                         dtype=dtype, device=device, neighbor_method=neighbor_method, dt=dt,
                         channels=CHANNELS.get(name))
