"""Named scenes, each a short definition. ``make(name, ...)`` builds one; ``PRESETS`` lists them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import torch

import math

from . import fields as F
from . import rules as R
from .fields import Field
from .simulation import Simulation
from .spawn import Box, Disk, Lattice, Spawn, SpawnContext, Sphere


@dataclass(frozen=True)
class Preset:
    """A named scene: a one-line description, defaults, and a builder."""

    name: str
    description: str
    num_particles: int
    dim: int
    build: Callable[..., Simulation]
    example: str | None = None
    """The rdpe example this scene reproduces with rdpe's parameters (a path in rdpe's repository), if any."""


def boids(n: int = 5000, dim: int = 3, **kw: Any) -> Simulation:
    """rdpe's bench_neighbors flock: separation, cohesion, alignment, collisions, drag, walls."""
    rules = [
        R.Separate(radius=0.05, strength=3.0),
        R.Cohere(radius=0.15, strength=1.0),
        R.Align(radius=0.1, strength=2.0),
        R.Collide(radius=0.02, restitution=0.8),
        R.Drag(k=1.0),
        R.SpeedLimit(min=0.2, max=1.5),
        R.BounceWalls(),
    ]
    return Simulation(n, rules, dim=dim, bounds=0.8, spawn=Spawn(Box(), speed=(0.2, 0.6)), **kw)


def particle_life(n: int = 3000, dim: int = 2, num_types: int = 6, seed: int = 0, **kw: Any) -> Simulation:
    """Particle life: a random type x type attraction matrix with a repulsive core, periodic box."""
    gen = torch.Generator().manual_seed(seed)
    matrix = (torch.rand(num_types, num_types, generator=gen, dtype=torch.float64) * 2 - 1).tolist()
    counts = [n // num_types + (1 if t < n % num_types else 0) for t in range(num_types)]
    rules = [
        R.InteractionMatrix(strength=matrix, radius=0.2, kernel="particle_life", core=0.3, core_strength=2.0),
        R.Drag(k=2.0),
        R.SpeedLimit(max=1.0),
        R.WrapWalls(),
    ]
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=Spawn(Box(), types=counts), seed=seed, **kw)


def infection(n: int = 3000, dim: int = 2, infected: int = 10, **kw: Any) -> Simulation:
    """SIR epidemic: susceptible (0) catch it on contact with infected (1), who recover (2)."""
    if n < infected:
        raise ValueError(f"n: the infection scene starts {infected} infected particles, so n must be at least {infected}, got {n}")
    rules = [
        R.Convert(from_type=0, to_type=1, trigger_type=1, radius=0.04, rate=4.0),
        R.Convert(from_type=1, to_type=2, rate=0.1),
        R.Separate(radius=0.03, strength=1.0),
        R.Wander(strength=1.0, frequency=2.0),
        R.Drag(k=0.5),
        R.SpeedLimit(max=0.3),
        R.BounceWalls(),
    ]
    spawn = Spawn(Box(), speed=(0.05, 0.2), types=[n - infected, infected, 0])
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=spawn, **kw)


def molecular_soup(n: int = 3000, dim: int = 3, **kw: Any) -> Simulation:
    """Lennard-Jones soup (rdpe's molecular_soup): particles cluster into droplets.

    The step is 1/480 s: the LJ time scale here is ``sigma sqrt(m / eps)`` = 0.028 s, and rdpe's
    1/60 s step (0.6 of it) pumps energy in without bound (the total energy grows 1e4-fold in
    640 steps, hidden only by the speed limit)."""
    kw.setdefault("dt", 1.0 / 480.0)
    rules = [
        R.LennardJones(epsilon=2.0, sigma=0.04, cutoff=0.1),
        R.Drag(k=0.5),
        R.SpeedLimit(max=2.0),
        R.BounceWalls(),
    ]
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=Spawn(Lattice(jitter=0.3), speed=(0.0, 0.3)), **kw)


def _galaxy_spawn(mass: float):
    def spawn(ctx: SpawnContext) -> dict[str, torch.Tensor]:
        rel = pos = Disk(radius=0.8, center=(0.0,) * ctx.scene.dim).sample(ctx)
        r = rel.norm(dim=-1, keepdim=True).clamp(min=0.05)
        if ctx.scene.dim == 2:
            tangent = torch.stack([-rel[..., 1], rel[..., 0]], -1)
        else:
            tangent = torch.stack([-rel[..., 2], torch.zeros_like(rel[..., 0]), rel[..., 0]], -1)
        speed = torch.sqrt(mass / r)  # circular orbits around the central mass
        return {"pos": pos, "vel": tangent / r * speed}

    return spawn


def galaxy(n: int = 4000, dim: int = 3, **kw: Any) -> Simulation:
    """A disk of stars orbiting a softened central mass, with short-range softened n-body gravity."""
    mass = 1.0
    rules = [
        R.PointGravity(point=(0.0,) * dim, strength=mass, softening=0.05),
        R.NBodyGravity(strength=2e-4, softening=0.02, radius=0.15),
        R.BounceWalls(),
    ]
    return Simulation(n, rules, dim=dim, bounds=1.5, spawn=_galaxy_spawn(mass), **kw)


def predator_prey(n: int = 2000, dim: int = 2, predators: int = 20, **kw: Any) -> Simulation:
    """Predators (0) chase the nearest prey (1); prey flock and evade predators."""
    if n < predators:
        raise ValueError(f"n: the predator_prey scene has {predators} predators, so n must be at least {predators}, got {n}")
    rules = [
        R.Chase(self_type=0, target_type=1, radius=0.3, strength=2.0),
        R.Evade(self_type=1, threat_type=0, radius=0.2, strength=4.0),
        R.Typed(R.Flock(radius=0.1, separation=2.0, cohesion=0.5, alignment=1.0), self_type=1, other_type=1),
        R.Typed(R.Separate(radius=0.1, strength=2.0), self_type=0, other_type=0),
        R.Drag(k=0.5),
        R.Typed(R.SpeedLimit(max=0.6), self_type=0),
        R.Typed(R.SpeedLimit(max=0.5), self_type=1),
        R.BounceWalls(),
    ]
    spawn = Spawn(Box(), speed=(0.1, 0.3), types=[predators, n - predators])
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=spawn, **kw)


def bouncing(n: int = 500, dim: int = 3, **kw: Any) -> Simulation:
    """Balls under gravity bouncing off the walls (restitution 0.9)."""
    rules = [R.Gravity(g=3.0), R.Drag(k=0.05), R.BounceWalls(restitution=0.9)]
    spawn = Spawn(Sphere(radius=0.4, center=(0.0, 0.4, 0.0)[:dim]), speed=(0.5, 1.5))
    return Simulation(n, rules, dim=dim, bounds=1.0, spawn=spawn, **kw)


def slime_mold(n: int = 4000, dim: int = 2, **kw: Any) -> Simulation:
    """Physarum (Jones 2010): agents sense a trail ahead, turn toward it and lay more of it;
    one-cell steps, sensors 9 cells ahead at 22.5 degrees, the trail decaying at 6/s."""
    if dim != 2:
        raise ValueError("dim: slime_mold is a 2D scene")
    cell = 2.0 / 128
    steps_per_s = 60
    trail = Field("trail", 128, diffusion=0.2 * cell * cell * steps_per_s, decay=6.0)
    rules = [
        R.Physarum(field="trail", speed=cell * steps_per_s, sensor_angle=math.pi / 8, sensor_distance=9 * cell,
                   rotation_angle=math.pi / 4),
        R.Deposit(field="trail", amount=5.0, kernel="nearest"),
        R.WrapWalls(),
    ]
    kw.setdefault("dt", 1 / steps_per_s)
    return Simulation(n, rules, dim=2, bounds=1.0, fields=[trail], spawn=Spawn(Box(), speed=1.0), **kw)


def pheromone_trails(n: int = 2000, dim: int = 2, **kw: Any) -> Simulation:
    """Ants that wander, lay pheromone and follow its gradient: trails form and persist."""
    pheromone = Field("pheromone", 96, diffusion=2e-4, decay=0.3)
    rules = [
        R.Wander(strength=2.0, frequency=4.0),
        R.Gradient(field="pheromone", strength=3.0),
        R.Deposit(field="pheromone", amount=2.0),
        R.Drag(k=1.0),
        R.SpeedLimit(min=0.2, max=0.6),
        R.WrapWalls(),
    ]
    return Simulation(n, rules, dim=dim, bounds=1.0, fields=[pheromone], spawn=Spawn(Box(), speed=(0.2, 0.4)), **kw)


def _gray_scott_start(shape):
    """u = 1, v = 0, with a square of v = 0.25 (u = 0.5) in the middle and a little seeded noise."""
    gen = torch.Generator().manual_seed(0)
    values = torch.zeros(shape, dtype=torch.float64)
    values[0] = 1.0
    middle = tuple(slice(n // 2 - n // 10, n // 2 + n // 10) for n in shape[1:])
    values[(0, *middle)] = 0.5
    values[(1, *middle)] = 0.25
    return values + 0.01 * torch.rand(shape, generator=gen, dtype=torch.float64)


def gray_scott(n: int = 0, dim: int = 2, feed: float = 0.035, kill: float = 0.065, **kw: Any) -> Simulation:
    """A pure Gray-Scott reaction-diffusion field (Pearson's setup: 2.5 units, Du = 2e-5, Dv = 1e-5)."""
    field = Field("gray_scott", 128, components=2, diffusion=(2e-5, 1e-5), reaction=F.gray_scott(feed, kill),
                  initial=_gray_scott_start, boundary="periodic")
    kw.setdefault("dt", 1.0)
    return Simulation(n, [], dim=dim, bounds=(0.0, 2.5), fields=[field], **kw)


def reaction_particles(n: int = 600, dim: int = 2, **kw: Any) -> Simulation:
    """Particles coupled to a Gray-Scott field: they feed the activator v where they go and climb its gradient."""
    field = Field("gray_scott", 96, components=2, diffusion=(2e-5, 1e-5), reaction=F.gray_scott(0.035, 0.065),
                  initial=_gray_scott_start, boundary="periodic")
    rules = [
        R.Gradient(field="gray_scott", component=1, strength=0.02),
        R.Deposit(field="gray_scott", component=1, amount=0.02),
        R.Wander(strength=0.01, frequency=0.5),
        R.Drag(k=0.2),
        R.SpeedLimit(max=0.02),
        R.WrapWalls(),
    ]
    kw.setdefault("dt", 1.0)
    return Simulation(n, rules, dim=dim, bounds=(0.0, 2.5), fields=[field], spawn=Spawn(Box(), speed=0.005), **kw)


def mouse_attractor(n: int = 20000, dim: int = 3, **kw: Any) -> Simulation:
    """rdpe's input_demo.rs driven by a real mouse: the viewer (``rdpe-torch view mouse_attractor``)
    sets the Inputs ``mouse_x/y(/z)`` (scene units) and ``mouse_left`` / ``mouse_right`` (0 or 1;
    shift-drag / ctrl-drag in the viewer). Left pulls motes toward the pointer
    (``8 / (d + 0.5)`` beyond 0.05), right pushes them away (``12 / (d² + 0.3)`` within 2); colour
    by speed (blue to orange at 3); Drag 2, SpeedLimit 5, walls at ±2; spawn U(-1, 1) per axis
    at rest, as in the example. Without a viewer the inputs stay 0 (no force)."""
    from .params import Input  # noqa: PLC0415
    from .rdpe_examples import COLOR, DeclareInputs, mouse_force  # noqa: PLC0415

    mx, my, mz = Input("mouse_x"), Input("mouse_y"), Input("mouse_z")
    left, right = Input("mouse_left"), Input("mouse_right")

    def mouse(ctx):
        point = torch.stack([ctx.scalar(mx, 2), ctx.scalar(my, 2), ctx.scalar(mz, 2)][:dim], -1)  # [B, 1, D]
        attract = 8.0 * ctx.scalar(left, 2)[..., None]
        repel = 12.0 * ctx.scalar(right, 2)[..., None]
        mouse_force(ctx, point, attract, repel)

    rules = [DeclareInputs(mx, my, mz, left), DeclareInputs(right), R.Custom(fn=mouse, channels=("color",)),
             R.Drag(k=2.0), R.SpeedLimit(min=0.0, max=5.0), R.BounceWalls()]
    spawn = Spawn(Box((-1.0,) * dim, (1.0,) * dim))
    return Simulation(n, rules, dim=dim, bounds=2.0, spawn=spawn, channels={"color": COLOR}, **kw)


def _examples() -> list[Preset]:
    from . import rdpe_examples as X  # noqa: PLC0415

    ex = lambda name, text, n, dim, build, path: Preset(name, text, n, dim, build, path)  # noqa: E731
    return [
        ex("agent_demo", "4-state creatures on an Agent state machine chasing food", 500, 3, X.agent_demo,
           "examples/agent_demo.rs"),
        ex("inbox", "energy spreading through inbox messages on a sheet", 5000, 3, X.inbox, "examples/inbox.rs"),
        ex("bioluminescent_deep_sea", "plankton flashing, passing glow on (Diffuse) and recharging (Refractory)", 15000, 3,
           X.bioluminescent_deep_sea, "examples/bioluminescent_deep_sea.rs"),
        ex("crystal_growth", "Brownian particles freezing onto crystals on contact (OnCollision)", 15000, 3,
           X.crystal_growth, "examples/crystal_growth.rs"),
        ex("mycelial_network", "hyphae growing toward nutrient nodes, sharing nutrients by inbox", 3010, 2,
           X.mycelial_network, "examples/experimental/mycelial_network_interactive.rs"),
        ex("chemistry", "H, O, N, C atoms: H + O -> water, typed cohesion, charges", 1500, 3, X.chemistry,
           "examples/chemistry.rs"),
        ex("boids_classic", "rdpe's boids example (Separate 0.05/5, Cohere, Align, Drag 2)", 5000, 3, X.boids_classic,
           "examples/boids.rs"),
        ex("infection_classic", "rdpe's SIR example with its per-step probabilities", 3000, 3, X.infection_classic,
           "examples/infection.rs"),
        ex("aquarium", "a fish school evading a shark, panicking and darting", 1501, 3, X.aquarium, "examples/aquarium.rs"),
        ex("multi_particle", "boids and hungry predators", 3030, 3, X.multi_particle, "examples/multi_particle.rs"),
        ex("shockwave", "a shell hit by repeating shockwaves, breathing", 30000, 3, X.shockwave, "examples/shockwave.rs"),
        ex("glow", "a swirling ball of rainbow sparks", 50000, 3, X.glow, "examples/glow.rs"),
        ex("particle_inspector", "wandering particles charging their brightness", 5000, 3, X.particle_inspector,
           "examples/particle_inspector.rs"),
        ex("custom_dynamic", "the rule-inspector demo: runtime parameters as Inputs", 5000, 3, X.custom_dynamic,
           "examples/custom_dynamic.rs"),
        ex("cpu_readback", "followers heading for the leaders' center of mass", 2000, 3, X.cpu_readback,
           "examples/cpu_readback.rs"),
        ex("input_demo", "motes attracted and repelled by a scripted mouse", 20000, 3, X.input_demo,
           "examples/input_demo.rs"),
        ex("erosion", "rain droplets flowing down a heightmap, carrying sediment", 5000, 3, X.erosion,
           "examples/erosion.rs"),
        ex("gravity_visualizer", "n-body masses depositing a potential field", 8000, 3, X.gravity_visualizer,
           "examples/gravity_visualizer.rs"),
        ex("volume_render", "swirling agents laying a density field", 5000, 3, X.volume_render,
           "examples/volume_render.rs"),
        ex("lorenz_attractor", "particles on the Lorenz flow", 20000, 3, X.lorenz_attractor,
           "examples/experimental/lorenz_attractor_interactive.rs"),
        ex("aurora", "charged particles spiraling in a dipole field (Lorentz force)", 150000, 3, X.aurora,
           "examples/experimental/aurora.rs"),
        ex("galaxy_classic", "rdpe's galaxy example: central mass and mass-weighted star gravity", 30000, 3,
           X.galaxy_classic, "examples/galaxy.rs"),
        ex("particle_life_classic", "rdpe's particle life example, its ecosystem matrix", 6000, 3,
           X.particle_life_classic, "examples/experimental/particle_life_interactive.rs"),
        ex("black_hole", "an accretion disk falling in and shot out as polar jets", 25000, 3, X.black_hole,
           "examples/experimental/black_hole.rs"),
        ex("thought_storm", "charging neurons that cluster and burst", 18000, 3, X.thought_storm,
           "examples/experimental/thought_storm.rs"),
        Preset("rope", "a hanging rope (ChainSprings), one end pinned", 40, 2, X.rope),
        Preset("cloth", "a cloth sheet (BondSprings on a grid), its top row pinned", 400, 3, X.cloth),
        Preset("soft_body", "a soft wheel (RadialSprings) bouncing on the floor", 33, 2, X.soft_body),
        Preset("fire", "rdpe's Lifecycle.fire: a cone of fading, shrinking flames", 3000, 3, X.fire),
        Preset("fountain", "rdpe's Lifecycle.fountain: a jet under gravity", 3000, 3, X.fountain),
        Preset("explosion", "rdpe's Lifecycle.explosion: one burst, embers falling", 3000, 3, X.explosion),
        Preset("smoke", "rdpe's Lifecycle.smoke: a slow gray plume", 3000, 3, X.smoke),
        Preset("sparkler", "rdpe's Lifecycle.sparkler: short-lived sparks", 3000, 3, X.sparkler),
        Preset("rain", "rdpe's Lifecycle.rain, each drop splashing (a SubEmitter on death)", 3000, 3, X.rain),
    ]


EXAMPLE_PRESETS = _examples()

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in [
        Preset("boids", "3D flock at rdpe's bench_neighbors settings", 5000, 3, boids),
        Preset("particle_life", "6 types, random attraction matrix, periodic 2D box", 3000, 2, particle_life),
        Preset("infection", "SIR epidemic spreading on contact (Convert)", 3000, 2, infection),
        Preset("molecular_soup", "Lennard-Jones particles condensing into droplets", 3000, 3, molecular_soup,
               "examples/molecular_soup.rs"),
        Preset("galaxy", "stars orbiting a central mass with softened n-body gravity", 4000, 3, galaxy),
        Preset("predator_prey", "predators chase, flocking prey evade", 2000, 2, predator_prey),
        Preset("bouncing", "balls under gravity bouncing off the walls", 500, 3, bouncing),
        Preset("slime_mold", "Physarum agents laying and following a trail field", 4000, 2, slime_mold),
        Preset("pheromone_trails", "ants depositing and following pheromone", 2000, 2, pheromone_trails),
        Preset("gray_scott", "Gray-Scott reaction-diffusion field (no particles)", 0, 2, gray_scott),
        Preset("reaction_particles", "particles feeding and climbing a Gray-Scott field", 600, 2, reaction_particles),
        Preset("mouse_attractor", "input_demo with the viewer's mouse: shift-drag pulls, ctrl-drag pushes", 20000, 3,
               mouse_attractor),
        *EXAMPLE_PRESETS,
    ]
}


def make(name: str, num_particles: int | None = None, dim: int | None = None, **kw: Any) -> Simulation:
    """Build the preset ``name`` (see :data:`PRESETS`); other keywords go to :class:`Simulation`."""
    if name not in PRESETS:
        raise ValueError(f"preset: unknown {name!r}; choose from {', '.join(PRESETS)}")
    preset = PRESETS[name]
    return preset.build(num_particles if num_particles is not None else preset.num_particles,
                        dim if dim is not None else preset.dim, **kw)
