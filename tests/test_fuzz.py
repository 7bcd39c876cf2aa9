"""Random scenes: valid ones keep their invariants, invalid ones raise errors that name the argument."""

from __future__ import annotations

import math
import re

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

import rdpe_torch as rt
from rdpe_torch import rules as R

NUM_TYPES = 3


def _point(draw, dim):
    return tuple(draw(st.floats(-0.5, 0.5)) for _ in range(dim))


def _rule(draw, dim):
    """A random valid rule with random parameters (velocity-stage rules; walls come last)."""
    pos = st.floats(0.01, 3.0)
    radius = st.floats(0.02, 0.3)
    kind = draw(st.sampled_from([
        "gravity", "drag", "accel", "speed", "attract", "repel", "point", "spring", "radial", "vortex",
        "seek", "flee", "arrive", "wander", "turb", "curl", "wind", "separate", "cohere", "align", "flock",
        "avoid", "collide", "nbody", "lj", "visc", "pressure", "tension", "magnet", "matrix", "chase",
        "evade", "convert", "typed", "age", "life", "emitter",
    ]))
    if kind == "gravity":
        return R.Gravity(g=draw(st.floats(-5, 5)))
    if kind == "drag":
        return R.Drag(k=draw(st.floats(0, 50)))
    if kind == "accel":
        return R.Acceleration(a=_point(draw, dim))
    if kind == "speed":
        lo = draw(st.floats(0, 1))
        return R.SpeedLimit(min=lo, max=lo + draw(st.floats(0.01, 2)))
    if kind == "attract":
        return R.AttractTo(point=_point(draw, dim), strength=draw(st.floats(-3, 3)))
    if kind == "repel":
        return R.RepelFrom(point=_point(draw, dim), strength=draw(st.floats(-3, 3)), radius=draw(pos))
    if kind == "point":
        return R.PointGravity(point=_point(draw, dim), strength=draw(st.floats(0, 2)), softening=draw(st.floats(0.01, 0.5)))
    if kind == "spring":
        return R.Spring(anchor=_point(draw, dim), stiffness=draw(st.floats(0, 5)), damping=draw(st.floats(0, 2)))
    if kind == "radial":
        return R.Radial(point=_point(draw, dim), strength=draw(st.floats(-2, 2)), radius=draw(pos),
                        falloff=draw(st.sampled_from(list(R.Falloff))))
    if kind == "vortex":
        return R.Vortex(center=_point(draw, dim), strength=draw(st.floats(-2, 2)))
    if kind in ("seek", "flee", "arrive"):
        cls = {"seek": R.Seek, "flee": R.Flee, "arrive": R.Arrive}[kind]
        return cls(target=_point(draw, dim), max_speed=draw(st.floats(0, 2)), max_force=draw(st.floats(0, 5)))
    if kind == "wander":
        return R.Wander(strength=draw(st.floats(0, 3)), frequency=draw(st.floats(0.1, 10)))
    if kind == "turb":
        return R.Turbulence(scale=draw(st.floats(0.1, 5)), strength=draw(st.floats(-2, 2)))
    if kind == "curl":
        return R.Curl(scale=draw(st.floats(0.1, 5)), strength=draw(st.floats(-2, 2)))
    if kind == "wind":
        return R.Wind(direction=_point(draw, dim), strength=draw(st.floats(-2, 2)), turbulence=draw(st.floats(0, 2)))
    if kind in ("separate", "cohere", "align", "avoid", "visc"):
        cls = {"separate": R.Separate, "cohere": R.Cohere, "align": R.Align, "avoid": R.Avoid, "visc": R.Viscosity}[kind]
        return cls(radius=draw(radius), strength=draw(st.floats(0, 5)))
    if kind == "flock":
        return R.Flock(radius=draw(radius), separation=draw(st.floats(0, 3)), cohesion=draw(st.floats(0, 3)),
                       alignment=draw(st.floats(0, 3)))
    if kind == "collide":
        return R.Collide(radius=draw(radius), restitution=draw(st.floats(0, 1)))
    if kind == "nbody":
        return R.NBodyGravity(strength=draw(st.floats(0, 0.01)), softening=draw(st.floats(0.01, 0.1)), radius=draw(radius))
    if kind == "lj":
        return R.LennardJones(epsilon=draw(st.floats(0, 2)), sigma=draw(st.floats(0.005, 0.05)), cutoff=draw(radius),
                              max_force=draw(st.sampled_from([None, 100.0])))
    if kind == "pressure":
        return R.Pressure(radius=draw(radius), strength=draw(st.floats(0, 2)), target_density=draw(st.floats(0, 5)))
    if kind == "tension":
        return R.SurfaceTension(radius=draw(radius), strength=draw(st.floats(0, 2)), threshold=draw(st.floats(1, 20)))
    if kind == "magnet":
        return R.Magnetism(radius=draw(radius), strength=draw(st.floats(-2, 2)), same_repel=draw(st.booleans()))
    if kind == "matrix":
        m = [[draw(st.floats(-1, 1)) for _ in range(NUM_TYPES)] for _ in range(NUM_TYPES)]
        return R.InteractionMatrix(strength=m, radius=draw(radius), kernel=draw(st.sampled_from(["rdpe", "particle_life"])))
    if kind in ("chase", "evade"):
        a, b = draw(st.integers(0, NUM_TYPES - 1)), draw(st.integers(0, NUM_TYPES - 1))
        return (R.Chase(self_type=a, target_type=b, radius=draw(radius)) if kind == "chase"
                else R.Evade(self_type=a, threat_type=b, radius=draw(radius)))
    if kind == "convert":
        a, b = draw(st.integers(0, NUM_TYPES - 1)), draw(st.integers(0, NUM_TYPES - 1))
        if draw(st.booleans()):
            return R.Convert(from_type=a, to_type=b, rate=draw(st.floats(0, 20)))
        return R.Convert(from_type=a, to_type=b, trigger_type=draw(st.integers(0, NUM_TYPES - 1)), radius=draw(radius),
                         probability=draw(st.floats(0, 1)))
    if kind == "typed":
        return R.Typed(R.Separate(radius=draw(radius), strength=1.0), self_type=draw(st.integers(0, NUM_TYPES - 1)),
                       other_type=draw(st.sampled_from([None, 0, 1, 2])))
    if kind == "age":
        return R.Age()
    if kind == "life":
        return R.Lifetime(seconds=draw(st.floats(0.01, 1)))
    return R.Emitter(shape="point", position=_point(draw, dim), rate=draw(st.floats(0, 500)), speed=draw(st.floats(0, 2)))


@st.composite
def scenes(draw):
    dim = draw(st.sampled_from([2, 3]))
    n = draw(st.sampled_from([0, 1, 5, 40, 120]))
    worlds = draw(st.integers(1, 3))
    rules = [_rule(draw, dim) for _ in range(draw(st.integers(0, 5)))]
    wall = draw(st.sampled_from(["bounce", "wrap"]))
    rules.append(R.BounceWalls(restitution=draw(st.floats(0, 1))) if wall == "bounce" else R.WrapWalls())
    counts = [n // 3, n // 3, n - 2 * (n // 3)]
    return dict(num_particles=n, rules=rules, num_worlds=worlds, dim=dim, bounds=0.5,
                spawn=rt.Spawn(rt.Box(), speed=(0.0, draw(st.floats(0, 3))), types=counts),
                dt=draw(st.sampled_from([0.001, 0.01, 0.05])), integrator=draw(st.sampled_from(["euler", "verlet"])),
                seed=draw(st.integers(0, 1000)), wall=wall)


@given(scenes())
def test_random_valid_scenes_keep_their_invariants(config):
    wall = config.pop("wall")
    sim = rt.Simulation(**config)
    alive0 = int(sim.state.alive_mask().sum())
    has_emitter = any(isinstance(r, R.Emitter) for r in sim.rules)
    has_lifetime = any(isinstance(r, R.Lifetime) for r in sim.rules)
    for _ in range(4):
        before = sim.state
        sim.step()
        s = sim.state
        assert torch.equal(s.step, before.step + 1) and torch.equal(s.time, before.time + sim.dt)
        if sim.integrator == "euler" and not has_emitter:  # (emitters move revived particles)
            # x_new = x + v_new dt for particles that were alive and far from every wall (the drift happened)
            drifted = before.pos + s.vel * sim.dt
            margin = sim.dt * (before.vel.norm(dim=-1) + s.vel.norm(dim=-1) + 10.0)[..., None]
            inside = ((before.pos.abs() < 0.5 - margin) & (s.pos.abs() < 0.5 - margin)).all(-1)
            inside &= before.alive_mask() & s.alive_mask()
            torch.testing.assert_close(s.pos[inside], drifted[inside], rtol=1e-5, atol=1e-6)
        assert torch.isfinite(s.pos).all() and torch.isfinite(s.vel).all()
        if wall == "bounce":
            assert (s.pos.abs() <= 0.5).all()
        else:
            assert (s.pos >= -0.5).all() and (s.pos < 0.5).all()
        if s.type is not None and s.type.numel():
            assert int(s.type.min()) >= 0 and int(s.type.max()) < NUM_TYPES
        alive = int(s.alive_mask().sum())
        if not has_emitter and not has_lifetime:
            assert alive == alive0
        if has_lifetime and not has_emitter:
            assert alive <= alive0


INVALID = [
    ("Separate.radius", lambda v: R.Separate(radius=v), [0.0, -1.0, math.nan, math.inf, torch.tensor([0.1, -0.1])]),
    ("Cohere.strength", lambda v: R.Cohere(radius=0.1, strength=v),
     [math.nan, "strong", torch.ones(7), torch.ones(2, dtype=torch.float16), torch.tensor([1.0, math.inf])]),
    ("Drag.k", lambda v: R.Drag(k=v), [-1.0, math.inf, True, torch.tensor([-50.0, 1.0])]),
    ("AttractTo.point", lambda v: R.AttractTo(point=v), [(0.0,), (1.0, math.nan, 0.0), "origin", torch.zeros(5)]),
    ("Lifetime.seconds", lambda v: R.Lifetime(seconds=v), [0.0, -2.0]),
    ("Convert.to_type", lambda v: R.Convert(from_type=0, to_type=v, rate=1.0), [-1, 9, 1.5]),
    ("LennardJones.cutoff", lambda v: R.LennardJones(cutoff=v), [0.0, -0.1]),
    ("Radial.falloff", lambda v: R.Radial(point=(0.0, 0.0, 0.0), falloff=v), ["cubic"]),
    ("BounceWalls.restitution", lambda v: R.BounceWalls(restitution=v), [-0.5, 2.0]),
]


@pytest.mark.parametrize("name,make,bad", [(name, make, bad) for name, make, values in INVALID for bad in values])
def test_invalid_parameters_raise_naming_the_rule_and_parameter(name, make, bad):
    with pytest.raises((ValueError, TypeError), match=re.escape(name)):
        rt.Simulation(20, [make(bad)], num_worlds=2, spawn=rt.Spawn(types=[10, 10]))
