"""Each preset that says it uses an rdpe example's parameters, read against a table copied by
hand from that example file (github.com/sqrew/rdpe at 94979fc, ``examples/*.rs``): its particle
count, the rules with their numbers in order (a preset may add rules between them, e.g. a
colour rule), and the spawn (type counts, position and velocity ranges per type).

A mismatch here means the preset no longer uses rdpe's numbers: fix the preset, or its
docstring and this table together if the difference is deliberate (and documented)."""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch.presets import PRESETS

T = "Typed"
# rule entries: (class, {field: value}) or (Typed, self_type, other_type, class, {field: value})
TABLE = {
    "boids_classic": dict(  # examples/boids.rs:45-72
        n=5000, bounds=1.0,
        rules=[("Separate", {"radius": 0.05, "strength": 5.0}), ("Cohere", {"radius": 0.15, "strength": 1.0}),
               ("Align", {"radius": 0.1, "strength": 2.0}), ("Drag", {"k": 2.0}), ("BounceWalls", {})],
        spawn={None: dict(pos=0.75, speed=(0.25, 0.25))}),
    "infection_classic": dict(  # examples/infection.rs:72-170
        n=3000, bounds=1.0,
        rules=[("Convert", {"from_type": 0, "trigger_type": 1, "to_type": 1, "radius": 0.08, "probability": 0.15}),
               ("Convert", {"from_type": 1, "trigger_type": 1, "to_type": 2, "radius": 0.01, "probability": 0.002}),
               ("Separate", {"radius": 0.06, "strength": 1.0}), ("Wander", {"strength": 0.5, "frequency": 100.0}),
               ("SpeedLimit", {"min": 0.0, "max": 1.0}), ("Drag", {"k": 1.0}), ("BounceWalls", {})],
        types={0: 2995, 1: 5}, first_of_type={1: 0},
        spawn={None: dict(pos=(0.9, 0.9, 0.9), vel=(0.3, 0.3, 0.3))}),
    "aquarium": dict(  # examples/aquarium.rs:60-312
        n=1501, bounds=1.0,
        rules=[(T, 0, 0, "Separate", {"radius": 0.03, "strength": 1.5}), (T, 0, 0, "Cohere", {"radius": 0.15, "strength": 0.3}),
               (T, 0, 0, "Align", {"radius": 0.1, "strength": 1.0}),
               ("Evade", {"self_type": 0, "threat_type": 1, "radius": 0.2, "strength": 2.0}),
               ("Chase", {"self_type": 1, "target_type": 0, "radius": 0.6, "strength": 0.3}),
               (T, 0, None, "Drag", {"k": 2.5}), (T, 1, None, "Drag", {"k": 1.8}),
               (T, 0, None, "SpeedLimit", {"min": 0.02, "max": 0.5}), (T, 1, None, "SpeedLimit", {"min": 0.01, "max": 0.35}),
               ("BounceWalls", {})],
        types={0: 1500, 1: 1}, first_of_type={1: 1500},
        spawn={0: dict(pos=(0.8, 0.6, 0.8), vel=(0.05, 0.01, 0.05)), 1: dict(pos=(0.3, 0.2, 0.3), vel=(0.1, 0.0, 0.1))}),
    "multi_particle": dict(  # examples/multi_particle.rs:57-180
        n=3030, bounds=1.0,
        rules=[(T, 0, 0, "Separate", {"radius": 0.05, "strength": 2.5}), (T, 0, 0, "Cohere", {"radius": 0.15, "strength": 1.2}),
               (T, 0, 0, "Align", {"radius": 0.12, "strength": 1.8}),
               ("Evade", {"self_type": 0, "threat_type": 1, "radius": 0.3, "strength": 5.0}),
               ("Chase", {"self_type": 1, "target_type": 0, "radius": 0.5, "strength": 3.5}),
               (T, 1, 1, "Separate", {"radius": 0.15, "strength": 1.5}),
               ("SpeedLimit", {"min": 0.0, "max": 2.5}), ("Drag", {"k": 2.0}), ("BounceWalls", {})],
        types={0: 3000, 1: 30}, first_of_type={1: 3000},
        spawn={0: dict(pos=(0.9, 0.9, 0.9), vel=(0.05, 0.05, 0.05)), 1: dict(pos=(0.4, 0.4, 0.4), vel=(0.05, 0.05, 0.05))}),
    "shockwave": dict(  # examples/shockwave.rs:48-110
        n=30000, bounds=1.5,
        rules=[("Shockwave", {"origin": (0.0, 0.0, 0.0), "speed": 0.8, "width": 0.25, "strength": 4.0, "repeat": 3.0}),
               ("Pulse", {"point": (0.0, 0.0, 0.0), "strength": 0.5, "frequency": 0.3, "radius": 0.0}),
               ("Radial", {"point": (0.0, 0.0, 0.0), "strength": -0.8, "radius": 2.0}),
               ("Drag", {"k": 1.5}), ("SpeedLimit", {"min": 0.0, "max": 1.5}), ("BounceWalls", {})],
        spawn={None: dict(radius=(0.3, 0.7))}),
}


def _matches(rule, entry) -> bool:
    if entry[0] == T:
        _, self_type, other_type, cls, fields = entry
        if type(rule).__name__ != "Typed" or rule.self_type != self_type or rule.other_type != other_type:
            return False
        rule = rule.rule
    else:
        cls, fields = entry
    return type(rule).__name__ == cls and all(_same(getattr(rule, k), v) for k, v in fields.items())


def _same(a, b) -> bool:
    if isinstance(b, tuple):
        return len(a) == len(b) and all(abs(float(x) - y) < 1e-12 for x, y in zip(a, b))
    return a == b if isinstance(b, int) and not isinstance(b, bool) else abs(float(a) - b) < 1e-12


@pytest.mark.parametrize("name", sorted(TABLE))
def test_rdpe_example_preset_uses_the_examples_numbers(name):
    row = TABLE[name]
    assert PRESETS[name].num_particles == row["n"], "particle count"
    n = row["n"] if row["n"] <= 5000 else 2000  # the big shell: its layout, at a smaller size
    sim = rt.make(name, n, seed=4)
    assert tuple(sim.scene.upper) == (row["bounds"],) * 3
    rules, k = list(sim.rules), 0
    for entry in row["rules"]:  # in order, other rules allowed in between
        while k < len(rules) and not _matches(rules[k], entry):
            k += 1
        assert k < len(rules), f"{name}: no {entry} in order among {[r.label for r in sim.rules]}"
        k += 1
    state = sim.state
    if "types" in row:
        counts = torch.bincount(state.type[0], minlength=3)
        assert {t: int(counts[t]) for t in row["types"]} == row["types"]
        for t, first in row["first_of_type"].items():
            assert int((state.type[0] == t).nonzero()[0]) == first
    for t, spec in row["spawn"].items():
        pick = torch.ones_like(state.pos[0, :, 0], dtype=torch.bool) if t is None else state.type[0] == t
        pos, vel = state.pos[0, pick].abs(), state.vel[0, pick]
        many = int(pick.sum()) >= 20  # enough draws to test that the range is filled, not only kept
        if "pos" in spec:
            limit = torch.tensor(spec["pos"]).expand(3) if isinstance(spec["pos"], tuple) else torch.full((3,), spec["pos"])
            top = pos.max(0).values
            assert (top <= limit + 1e-6).all() and (not many or (top >= 0.8 * limit).all()), (t, top)
        if "vel" in spec:
            limit = torch.tensor(spec["vel"])
            top = vel.abs().max(0).values
            assert (top <= limit + 1e-6).all() and (not many or (top >= 0.5 * limit).all()), (t, top)
        if "speed" in spec:
            speed = vel.norm(dim=-1)
            assert float(speed.min()) >= spec["speed"][0] - 1e-6 and float(speed.max()) <= spec["speed"][1] + 1e-6
        if "radius" in spec:
            r = state.pos[0, pick].norm(dim=-1)
            assert float(r.min()) >= spec["radius"][0] - 0.05 and float(r.max()) <= spec["radius"][1] + 0.05
