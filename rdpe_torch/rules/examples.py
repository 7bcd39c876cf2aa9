"""Small example scenes of every rule of the library, for the conformance suite.

``EXAMPLES[class name]`` holds one or more :class:`Example`. The suite
(``tests/test_rule_contract.py``) builds each example's scene and checks, with nothing listed by
hand beyond what is declared here: that it runs and stays finite; that every declared scalar
parameter holding a number accepts each form (a number, a ``[B]`` tensor, an ``Input``) and acts
per world (a two-world scene with two values equals the two one-world scenes); that a ``where``
filter is obeyed; that the backends agree on the rule's pair terms and that the terms fuse as
declared; that conservative rules' forces are minus the gradient of their potentials; gradients
(gradcheck in float64) of the parameters named in ``learn``; and the example's own exact
boundary check. A rule class of the library without an entry here fails the suite.

Channel values start random (floats in [0, 1), ints in {0, 1, 2}, bools half true), types cycle
through ``types``; a ``bonds`` channel starts as a chain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import torch
from torch import nn

from ..channels import Channel
from ..fields import Field
from ..params import Input
from . import (
    DLA, Absorb, Acceleration, Accumulate, Add, Age, Agent, AgentState, Align, And, Arrive, AttractTo, Avoid, Blend,
    Bond, BondSprings, BounceWalls, Buoyancy, Burst, ChainSprings, Chase, Clamp, Cohere, Collide, ColorByAge,
    ColorBySpeed, ColorOverLife, Consume, Convert, Copy, CopyField, Curl, Current, Custom, Decay,
    DensityBuoyancy, Deposit, Die, Diffuse, Drag, Edge, Emitter, Evade, FadeOut, Flee, Flock, Friction, Gate,
    Gradient, Gravity, Grow, Hysteresis, InteractionMatrix, Latch, LearnedPairForce, LennardJones, Lerp,
    Lifetime, Magnetism, Mass, Maybe, Modulo, NBodyGravity, NeighborCustom, Noise, Not, OnCollision,
    OnCollisionDynamic, OnCondition, OnDeath, OnInterval, OnSpawn, Or, Orbit, Oscillate, Periodic, Physarum,
    PointGravity, PositionNoise, Pressure, Pulse, Quantize, Radial, RadialSprings, Receive, Refractory, Remap,
    RepelFrom, RespawnBelow, ScaleBySpeed, Seek, Select, Send, Sense, Separate, Set, Shockwave, ShrinkOut, Signal,
    Smooth, SpeedLimit, Spring, State, SubEmitter, SurfaceTension, Switch, Sync, Threshold, Thrust, Trigger,
    Turbulence, Tween, Typed, Viscosity, Vortex, Wander, Wind, WrapWalls, Xor, pair_feature_size,
)
from .base import Rule
from .sph import FluidSPH
from .thermostats import Langevin, NoseHooverChain, VelocityRescale


@dataclass(frozen=True)
class Example:
    """One small scene that exercises a rule.

    Attributes:
        rule: the rule under test, with numbers for its parameters (the suite varies each declared
            scalar parameter that holds a finite number).
        dim, n, types: the scene's dimension, particles and number of types (cycled over particles).
        channels: channels the scene declares (name -> size or :class:`~rdpe_torch.channels.Channel`).
        fields: grids (:class:`~rdpe_torch.fields.Field`) the scene holds.
        before, after: rules run before / after the rule under test (producers, walls).
        alive: particles alive at the start (the rest are free slots); None for all.
        dt, steps, bounds, periodic, integrator: the scene's time step, steps run, box half-width,
            periodicity and integrator.
        learn: parameters of the rule (``"Class.param"``) gradchecked in float64.
        fuses: every pair term of the rule must compile into the fused kernel.
        inputs: values to set for Inputs the example itself uses (name -> number).
        fixed: scalar parameters the forms check leaves alone, each with the reason.
        inert: parameters that have no effect in this scene, each with the reason.
        check: an exact check of the rule's semantics at a boundary value (runs with no arguments).
    """

    rule: Rule
    dim: int = 2
    n: int = 16
    types: int = 1
    channels: Mapping[str, Any] = field(default_factory=dict)
    fields: Sequence[Field] = ()
    before: Sequence[Rule] = ()
    after: Sequence[Rule] = ()
    alive: int | None = None
    dt: float = 0.05
    steps: int = 3
    bounds: float = 1.0
    periodic: bool = False
    integrator: str = "euler"
    learn: Sequence[str] = ()
    fuses: bool = False
    inputs: Mapping[str, float] = field(default_factory=dict)
    fixed: Mapping[str, str] = field(default_factory=dict)
    inert: Mapping[str, str] = field(default_factory=dict)
    check: Callable[[], None] | None = None

    @property
    def name(self) -> str:
        return type(self.rule).__name__


class _PairMLP(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(width, 8), nn.Tanh(), nn.Linear(8, 1))

    def forward(self, x):  # noqa: D102
        return self.net(x)


def _value(name: str) -> Callable:
    return lambda ctx: ctx.value(name)


P2 = (0.2, -0.1)
P3 = (0.2, -0.1, 0.1)
F = {"x": 0, "y": 0}
INT = Channel("int")
BOOL = Channel("bool")
ONE_SHOT = "a one-shot event: a change of it is seen by the boundary check"
NO_CONE = "spread is the cone around a direction; none is given"
POINT = "a point emitter has no radius"
RANDOM_EVENT = "Maybe's probability is covered by its boundary checks (0 and 1)"


def _exact_scene(rules: Sequence[Rule], channels: Mapping[str, Any], values: Mapping[str, Sequence[float]],
                 dt: float = 0.25) -> Any:
    """Four particles at rest with exact channel values (binary-exact numbers), float64."""
    from ..simulation import Simulation  # noqa: PLC0415

    def spawn(ctx):
        b, n = ctx.scene.num_worlds, ctx.scene.num_particles
        pos = torch.zeros(b, n, 2, dtype=torch.float64)
        out = {"pos": pos, "vel": torch.zeros_like(pos)}
        out.update({k: torch.tensor([list(v)] * b, dtype=torch.float64) for k, v in values.items()})
        return out

    return Simulation(4, list(rules), dim=2, bounds=1.0, dt=dt, dtype=torch.float64, spawn=spawn,
                      channels=dict(channels))


def _lifetime_at_exactly_its_age() -> None:
    """``age > seconds`` (strict): with dt = 0.25 and seconds = 0.5 the age reaches 0.5 exactly
    after two steps; the particle is still alive then and dead after the third."""
    sim = _exact_scene([Age(), Lifetime(seconds=0.5)], {}, {})
    sim.run(2)
    assert bool(sim.state.alive_mask().all()), "died at age == seconds (the rule is age > seconds)"
    sim.run(1)
    assert not bool(sim.state.alive_mask().any()), "alive past its lifetime"


def _threshold_at_exactly_its_threshold() -> None:
    """``above if input >= threshold``: inputs 0.25, 0.5 (the threshold, exactly), 0.75."""
    sim = _exact_scene([Threshold("x", "y", threshold=0.5, above=1.0, below=-1.0)], F,
                       {"x": (0.25, 0.5, 0.75, 0.5), "y": (0.0,) * 4})
    sim.step()
    assert sim.state.channels["y"][0].tolist() == [-1.0, 1.0, 1.0, 1.0]


def _hysteresis_at_exactly_its_bounds() -> None:
    """Strict on both sides: ``on`` where ``input > high``, ``off`` where ``input < low``; at the
    bounds themselves the output is unchanged."""
    sim = _exact_scene([Hysteresis("x", "y", low=0.25, high=0.75, on_value=1.0, off_value=0.0)], F,
                       {"x": (0.25, 0.75, 0.875, 0.125), "y": (0.5,) * 4})
    sim.step()
    assert sim.state.channels["y"][0].tolist() == [0.5, 0.5, 1.0, 0.0]


def _interval_fires_on_its_multiples() -> None:
    """``OnInterval(0.5)`` at dt = 0.25: fires in the steps that reach t = 0.5 and t = 1.0 (a
    multiple of the interval in ``(t, t + dt]``), twice in four steps."""
    sim = _exact_scene([OnInterval(0.5, Add("x", 1.0))], F, {"x": (0.0,) * 4, "y": (0.0,) * 4})
    sim.run(4)
    assert sim.state.channels["x"][0].tolist() == [2.0] * 4


def _speed_limit_at_exactly_its_max() -> None:
    """Speeds at exactly ``max`` are kept, faster ones clamped onto it."""
    from ..simulation import Simulation  # noqa: PLC0415

    vel = torch.tensor([[[0.5, 0.0], [0.0, 0.75], [1.0, 0.0], [0.0, 0.25]]], dtype=torch.float64)
    sim = Simulation(4, [SpeedLimit(min=0.0, max=0.5)], dim=2, bounds=10.0, dt=0.25, dtype=torch.float64,
                     spawn=lambda ctx: {"pos": torch.zeros_like(vel), "vel": vel})
    sim.step()
    assert sim.state.vel.norm(dim=-1)[0].tolist() == [0.5, 0.5, 0.5, 0.25]


def _build() -> dict[str, list[Example]]:
    grid = Field("f", 16, diffusion=1e-3)
    three = [[0.5, -1.0, 0.3], [0.2, 0.4, -0.6], [-0.3, 0.8, 0.1]]
    bonds = {"bonds": Channel("int", 2, default=-1)}
    inbox = {"inbox": 2, "x": 0}
    ex: list[Example] = [
        # --- forces and motion
        Example(Gravity(g=2.0), learn=["Gravity.g"]),
        Example(Drag(k=1.5), learn=["Drag.k"]),
        Example(Acceleration(a=(0.5, -0.2))),
        Example(SpeedLimit(min=0.1, max=0.3), fixed={"max": "kept above min"}, check=_speed_limit_at_exactly_its_max),
        Example(AttractTo(point=P2, strength=1.0), learn=["AttractTo.strength"]),
        Example(RepelFrom(point=P2, strength=1.0, radius=2.0), learn=["RepelFrom.strength"]),
        Example(PointGravity(point=P2, strength=0.1, softening=0.1), learn=["PointGravity.strength"]),
        Example(Spring(anchor=P2, stiffness=2.0, damping=0.3), learn=["Spring.stiffness"]),
        Example(Spring(anchor=P3, stiffness=2.0), dim=3),
        Example(Radial(point=P2, strength=0.5, radius=2.0, falloff="smooth"), learn=["Radial.strength"]),
        Example(Vortex(center=P2, strength=0.5), learn=["Vortex.strength"]),
        Example(Orbit(center=P2, strength=0.5), learn=["Orbit.strength"]),
        Example(Pulse(point=P2, strength=0.5, frequency=1.0, radius=0.8), learn=["Pulse.strength"]),
        Example(Oscillate(axis=(1.0, 0.0), amplitude=0.5, frequency=1.0, spatial_scale=1.0),
                learn=["Oscillate.amplitude"]),
        Example(Shockwave(origin=P2, speed=1.0, width=0.3, strength=1.0, repeat=0.3), steps=12),
        Example(Seek(target=P2, max_speed=0.5, max_force=0.3), learn=["Seek.max_speed"]),
        Example(Flee(target=P2, max_speed=0.5, max_force=0.3, panic_radius=1.0)),
        Example(Arrive(target=P2, max_speed=0.5, max_force=0.3, slowing_radius=0.8), learn=["Arrive.max_speed"]),
        Example(Wander(strength=0.5, frequency=1.0), learn=["Wander.strength"], steps=15),
        Example(Turbulence(scale=2.0, strength=0.5), learn=["Turbulence.strength"]),
        Example(Curl(scale=2.0, strength=0.5), learn=["Curl.strength"]),
        Example(Wind(direction=(1.0, 0.5), strength=1.0, turbulence=0.5)),
        Example(PositionNoise(scale=2.0, strength=0.1, speed=1.0)),
        Example(Buoyancy(surface_y=0.0, density=2.0)),
        Example(Friction(ground_y=0.0, strength=1.0, threshold=0.5)),
        Example(Thrust(input=Input("push", 0.0, per_particle=2), max=0.5), inputs={"push": 1.0}),
        Example(Mass("m"), channels={"m": 0}, after=[Gravity(g=1.0)]),
        Example(DensityBuoyancy("rho", medium_density=0.5, strength=2.0), channels={"rho": 0}),
        # --- boundaries
        Example(BounceWalls(restitution=0.7), steps=20, bounds=0.3),
        Example(WrapWalls(), steps=20, bounds=0.3, periodic=True),
        Example(RespawnBelow(threshold_y=-0.2, spawn_y=0.5), before=[Gravity(g=5.0)], steps=10),
        # --- flocking and neighbor forces
        Example(Separate(radius=0.3, strength=1.5), learn=["Separate.strength"], fuses=True),
        Example(Cohere(radius=0.3, strength=1.0, smooth=True), learn=["Cohere.strength"], fuses=True),
        Example(Cohere(radius=0.3, strength=1.0), fuses=True, dim=3, periodic=True),
        Example(Align(radius=0.3, strength=1.0, smooth=True), learn=["Align.strength"], fuses=True),
        Example(Flock(radius=0.3, separation=1.0, cohesion=1.0, alignment=1.0, smooth=True),
                learn=["Flock.cohesion"], fuses=True),
        Example(Avoid(radius=0.3, strength=1.0), learn=["Avoid.strength"], fuses=True),
        Example(Collide(radius=0.15, restitution=0.5, stiffness=10.0), learn=["Collide.stiffness"], fuses=True),
        Example(NBodyGravity(strength=0.01, softening=0.05, radius=0.3, mode="force_shift"), learn=["NBodyGravity.strength"],
                fuses=True),
        Example(NBodyGravity(strength=0.01, softening=0.05, radius=0.3), fuses=True, dim=3),
        Example(NBodyGravity(strength=0.01, softening=0.05, radius=0.3, mode="none"), fuses=True,
                learn=["NBodyGravity.softening"]),
        Example(LennardJones(epsilon=0.01, sigma=0.05, cutoff=0.3, mode="force_shift"), learn=["LennardJones.epsilon"],
                fuses=True, integrator="verlet"),
        Example(LennardJones(epsilon=0.01, sigma=0.05, cutoff=0.3), fuses=True, dim=3, periodic=True),
        Example(LennardJones(epsilon=0.01, sigma=0.05, cutoff=0.3, mode="none", max_force=5.0), fuses=True,
                learn=["LennardJones.sigma"]),
        Example(Viscosity(radius=0.3, strength=1.0), learn=["Viscosity.strength"], fuses=True),
        Example(Pressure(radius=0.3, strength=1.0, target_density=0.5), learn=["Pressure.strength"], fuses=True),
        Example(SurfaceTension(radius=0.3, strength=1.0, threshold=2.0), fuses=True),
        Example(Magnetism(radius=0.3, strength=1.0), learn=["Magnetism.strength"], fuses=True, types=2),
        Example(InteractionMatrix(strength=three, radius=0.3, kernel="particle_life", core=0.3, core_strength=2.0),
                fuses=True, types=3),
        Example(InteractionMatrix(strength=[[0.5, -0.3], [0.2, 0.1]], radius=0.3), learn=["InteractionMatrix.strength"],
                fuses=True, types=2, inert={"core_strength": "the rdpe kernel has no core"}),
        Example(Chase(self_type=0, target_type=1, radius=0.5), fuses=True, types=2),
        Example(Evade(self_type=1, threat_type=0, radius=0.5), fuses=True, types=2),
        Example(Convert(from_type=0, to_type=2, trigger_type=1, radius=0.3, rate=5.0), fuses=True, types=3),
        Example(Convert(from_type=0, to_type=1, probability=0.3), types=2),
        Example(Typed(Separate(radius=0.3), self_type=1, other_type=0), fuses=True, types=2),
        Example(LearnedPairForce(_PairMLP(pair_feature_size(2, 2)).double(), radius=0.3, num_types=2), types=2,
                learn=["LearnedPairForce"]),
        Example(NeighborCustom(lambda p: p.unit * 0.5, radius=0.3)),
        Example(Custom(lambda ctx: ctx.accelerate(-ctx.state.pos))),
        # --- lifecycles
        Example(Age(), steps=2),
        Example(Lifetime(seconds=0.12), before=[Age()], steps=3, check=_lifetime_at_exactly_its_age),
        Example(Emitter(shape="point", position=P2, rate=100.0, speed=0.5), alive=4, steps=4, inert={"radius": POINT, "spread": NO_CONE}),
        Example(Burst(count=6, position=P2, speed=0.5), alive=4, steps=2,
                inert={"rate": "a burst emits count particles at at_time; rate is the Emitter's", "radius": POINT,
                       "spread": NO_CONE}),
        Example(SubEmitter(parent_type=None, child_type=0, count=2, speed=(0.5, 0.5), spread=0.5,
                           inherit_velocity=0.5), before=[Age(), Lifetime(seconds=0.1)], alive=6, steps=5),
        Example(Die(lambda ctx: ctx.state.pos[..., 0] > 0.5)),
        # --- events
        Example(OnInterval(0.1, Add("x", 1.0)), channels=F, steps=5, check=_interval_fires_on_its_multiples),
        Example(Periodic(0.1, Add("x", 1.0)), channels=F, steps=5),
        Example(OnCondition(lambda ctx: ctx.value("x") > 0.5, Set("y", 2.0)), channels=F),
        Example(Trigger(lambda ctx: ctx.value("x") > 0.5, Add("y", 1.0)), channels=F),
        Example(Gate(lambda ctx: ctx.value("x") > 0.5, Gravity(g=1.0)), channels=F),
        Example(Switch(lambda ctx: ctx.state.pos[..., 0] < 0.0, Gravity(g=1.0), Acceleration(a=(1.0, 0.0)))),
        Example(Maybe(0.5, Add("x", 1.0)), channels=F, fixed={"probability": RANDOM_EVENT}),
        Example(OnSpawn(Set("x", 5.0)), channels=F, before=[Emitter(shape="point", position=P2, rate=100.0)], alive=4),
        Example(OnDeath(Add("y", 1.0)), channels=F, before=[Age(), Lifetime(seconds=0.1)], steps=4),
        # --- actions and signals on channels
        Example(Set("x", 0.7), channels=F),
        Example(Add("x", 0.5, per_second=True), channels=F),
        Example(Copy("x", "y", scale=2.0, offset=0.5), channels=F),
        Example(CopyField("x", "y"), channels=F),
        Example(Decay("x", rate=0.5), channels=F, learn=["Decay.rate"]),
        Example(Lerp("x", target=1.0, rate=2.0), channels=F),
        Example(Smooth("x", target=1.0, rate=2.0), channels=F),
        Example(Clamp("x", min=0.2, max=0.8), channels=F, fixed={"min": "kept below max", "max": "kept above min"}),
        Example(Modulo("x", min=0.0, max=0.5), channels=F, fixed={"max": "kept above min"}),
        Example(Quantize("x", step=0.25), channels=F),
        Example(Remap("x", in_min=0.0, in_max=1.0, out_min=-1.0, out_max=2.0), channels=F,
                fixed={"in_max": "kept above in_min"}),
        Example(Noise("x", amplitude=0.5, frequency=2.0, time_scale=1.5), channels=F),
        Example(Threshold("x", "y", threshold=0.5, above=2.0, below=-1.0), channels=F,
                check=_threshold_at_exactly_its_threshold),
        Example(Hysteresis("x", "y", low=0.3, high=0.7), channels=F,
                fixed={"low": "kept below high", "high": "kept above low"}, check=_hysteresis_at_exactly_its_bounds),
        Example(Edge("x", "p", "e", threshold=0.5), channels={"x": 0, "p": 0, "e": 0},
                before=[Add("x", 1.0, per_second=True)], steps=10),
        Example(Latch("y", set_condition=lambda c: c.value("x") > 0.7, reset_condition=lambda c: c.value("x") < 0.2),
                channels=F, before=[Noise("x", amplitude=1.0, frequency=3.0)]),
        Example(Not("x", "y"), channels=F),
        Example(And("x", "y", "z"), channels={**F, "z": 0}),
        Example(Or("x", "y", "z"), channels={**F, "z": 0}),
        Example(Xor("x", "y", "z"), channels={**F, "z": 0}),
        Example(Blend("x", "y", "w", "z"), channels={**F, "w": 0, "z": 0}),
        Example(Select(lambda c: c.value("x") > 0.5, "x", "y", "z"), channels={**F, "z": 0}),
        Example(Grow(rate=0.5, min=0.5, max=2.0), fixed={"min": "kept below max", "max": "kept above min"}),
        Example(Tween("x", start=2.0, end=4.0, duration=0.2), channels=F, before=[Age()]),
        Example(Refractory("x", "y", active_threshold=0.5, depletion_rate=0.3, regen_rate=0.1), channels=F),
        # --- state machines
        Example(State("s", [(0, 1, lambda c: c.state.pos[..., 0] > 0.0), (1, 2, lambda c: c.state.pos[..., 1] > 0.0)]),
                channels={"s": INT}),
        Example(Agent("s", "prev", "timer", [AgentState(0).transition(1, lambda c: c.value("x") > 0.5),
                                            AgentState(1).transition(0, lambda c: c.value("x") < 0.2)]),
                channels={"s": INT, "prev": INT, "timer": 0, "x": 0}, before=[Noise("x", amplitude=1.0)]),
        # --- looks
        Example(ColorByAge(max_age=0.2), before=[Age()]),
        Example(ColorBySpeed(max_speed=0.5)),
        Example(ColorOverLife((1.0, 0.5, 0.0), (0.0, 0.0, 1.0), duration=0.2), before=[Age()]),
        Example(FadeOut(duration=0.2), before=[Age()]),
        Example(ShrinkOut(duration=0.2), before=[Age()]),
        Example(ScaleBySpeed(min_scale=0.5, max_scale=2.0, max_speed=0.5), fixed={"min_scale": "kept below max_scale"}),
        # --- messages and neighbor writers
        Example(Diffuse("x", rate=2.0, radius=0.3), channels=F, fuses=True),
        Example(Accumulate("x", "y", radius=0.3), channels=F, fuses=True),
        Example(Accumulate("x", "y", radius=0.3, operation="average", falloff="smooth"), channels=F, fuses=True),
        Example(Signal("x", "y", radius=0.3, strength=2.0, falloff="inverse"), channels=F, fuses=True),
        Example(Send("inbox", lambda p: p.other("x") * (1 - p.dist / 0.3), radius=0.3, component=1), channels=inbox,
                fuses=True),
        Example(Send("inbox", lambda p: p.other("x"), radius=0.3, component=0, where=lambda p: p.other("x") > 0.3),
                channels=inbox, fuses=True),
        Example(Receive("inbox", "x", keep=0.5, gain=2.0, component=0), channels=inbox,
                before=[Send("inbox", lambda p: p.other("x"), radius=0.3, component=0)]),
        Example(OnCollision(radius=0.3, where=lambda p: p.other("x") > 0.5, action=Set("lit", True)),
                channels={"x": 0, "lit": BOOL}, fuses=True),
        Example(OnCollisionDynamic(radius=0.3, action=Add("x", 1.0)), channels=F),
        Example(Absorb(target_type=1, radius=0.3, source="x", target="x"), channels=F, types=2),
        Example(DLA(seed_type=0, mobile_type=1, stick_radius=0.3, diffusion_strength=0.1), types=2, fuses=True),
        # --- bonds
        Example(BondSprings(stiffness=30.0, damping=0.5, rest_length=0.1), channels=bonds, learn=["BondSprings.stiffness"],
                integrator="verlet"),
        Example(Bond(radius=0.3), channels={"bonds": Channel("int", 4, default=-1)}),
        Example(Bond(radius=0.3, where=lambda p: p.gather(p.ctx.value("x")) > 0.3), channels={"bonds": Channel("int", 4, default=-1),
                                                                              "x": 0}),
        Example(ChainSprings(stiffness=30.0, damping=0.5, rest_length=0.1), learn=["ChainSprings.stiffness"]),
        Example(RadialSprings(hub_stiffness=50.0, ring_stiffness=80.0, hub_length=0.3, ring_length=0.12)),
        Example(RadialSprings(hub_stiffness=50.0, ring_stiffness=80.0, hub_length=0.3, ring_length=0.12,
                              hub_reaction=True), integrator="verlet",
                fixed={"damping": "a number 0 makes the springs conservative (Verlet's kicks), any tensor or Input "
                                  "dissipative: the two forms integrate differently under Verlet by design"}),
        # --- thermostats and SPH
        Example(Langevin(temperature=1.0, friction=1.0), dim=3, integrator="verlet"),
        Example(VelocityRescale(temperature=1.0, tau=0.1), dim=3),
        Example(NoseHooverChain(temperature=1.0, tau=0.2), dim=3, integrator="verlet", steps=5,
                learn=["NoseHooverChain.temperature", "NoseHooverChain.tau"]),
        Example(NoseHooverChain(temperature=0.5, tau=0.3, chain=1, loops=2, yoshida=3, removed=0), dim=2),
        Example(FluidSPH(smoothing=0.026, mass=0.4, rest_density=1000.0, sound_speed=20.0, viscosity=0.1), n=50,
                bounds=0.2, dt=1e-4),
        # --- fields
        Example(Deposit(field="f", amount=1.0), fields=[grid]),
        Example(Sense(field="f", channel="x"), fields=[grid], channels=F, before=[Deposit(field="f", amount=1.0)]),
        Example(Gradient(field="f", strength=1.0), fields=[grid], before=[Deposit(field="f", amount=1.0)]),
        Example(Consume(field="f", rate=1.0, channel="x"), fields=[grid], channels=F,
                before=[Deposit(field="f", amount=1.0)]),
        Example(Current(field="f", strength=1.0), fields=[grid], before=[Deposit(field="f", amount=1.0)]),
        Example(Physarum(field="f"), fields=[grid], before=[Deposit(field="f", amount=1.0)]),
        Example(Sync(field="f", frequency=4.0), fields=[grid], channels={"phase": 0}, steps=12,
                inert={"detection_threshold": "no flash in the field reaches 0.1 at this size"}),
    ]
    out: dict[str, list[Example]] = {}
    for e in ex:
        out.setdefault(e.name, []).append(e)
    return out


EXAMPLES: dict[str, list[Example]] = _build()
