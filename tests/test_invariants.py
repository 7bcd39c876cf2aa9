"""Invariants of slot life, bonds, sub-emitters, Absorb and messages, on random tiny scenes
(hypothesis, fresh examples every run: 90 + 60 + 30 + 30 scenes, three steps each).

Per step: ``live after = live before + births - deaths`` slot by slot; ``OnDeath`` and
``OnSpawn`` fire exactly once per death and birth; a death-triggered ``SubEmitter``'s children
are ``count`` x the step's deaths, less what it reports unmet; bonds are symmetric, between
live particles, and never outlive a generation of either slot; ``Absorb`` conserves its
channel's total and counts each death once whatever the neighbor cap; an inbox holds exactly this
step's messages whatever the condition of its ``Send``.
"""

from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.channels import Channel
from rdpe_torch.rules import slots

F64 = torch.float64
STEPS = 3


class Recorder:
    """A last rule (position stage) keeping each step's deaths and births as the slots module saw them."""

    def __init__(self) -> None:
        self.steps: list[tuple[torch.Tensor, torch.Tensor]] = []

    def __call__(self, ctx) -> None:
        self.steps.append((slots.died(ctx).clone(), slots.born(ctx).clone()))


@st.composite
def life_scenes(draw):
    n = draw(st.integers(3, 10))
    b = draw(st.integers(1, 2))
    seed = draw(st.integers(0, 2 ** 31 - 1))
    pos = torch.tensor(draw(st.lists(st.floats(-0.5, 0.5), min_size=2 * n * b, max_size=2 * n * b)), dtype=F64)
    alive = torch.tensor(draw(st.lists(st.booleans(), min_size=n * b, max_size=n * b)))
    age = torch.tensor(draw(st.lists(st.floats(0.0, 0.3), min_size=n * b, max_size=n * b)), dtype=F64)
    rules: list = [R.Age()]
    if draw(st.booleans()):
        rules.append(R.Lifetime(draw(st.floats(0.05, 0.3))))
    if draw(st.booleans()):
        x = draw(st.floats(-0.5, 0.5))
        rules.append(R.Die(lambda c, x=x: c.state.pos[..., 0] > x))
    bonded = draw(st.booleans())
    if bonded:
        rules += [R.Bond(radius=draw(st.floats(0.1, 0.6))), R.BondSprings(stiffness=5.0, rest_length=0.2,
                                                                        break_stretch=draw(st.sampled_from([None, 3.0])))]
    kind = draw(st.sampled_from(["emitter", "burst", "none"]))
    if kind == "emitter":
        rules.append(R.Emitter(shape="box", lower=(-0.5, -0.5), upper=(0.5, 0.5), rate=draw(st.floats(0.0, 200.0))))
    elif kind == "burst":
        rules.append(R.Burst(position=(0.0, 0.0), count=draw(st.integers(0, 4)), at_time=draw(st.sampled_from([0.0, 0.1]))))
    count = draw(st.integers(1, 3))
    sub = draw(st.booleans())
    if sub:
        rules.append(R.SubEmitter(child_type=1, count=count, speed=(0.0, 0.5)))
    return dict(n=n, b=b, seed=seed, pos=pos.reshape(b, n, 2), alive=alive.reshape(b, n), age=age.reshape(b, n),
                rules=rules, bonded=bonded, sub=sub, count=count)


def _build(scene, recorder):
    rules = list(scene["rules"]) + [R.OnDeath(R.Add("deaths", 1)), R.OnSpawn(R.Add("births", 1)),
                                    R.Custom(fn=recorder, stage="position")]
    fields = {"pos": scene["pos"], "alive": scene["alive"], "age": scene["age"],
              "type": torch.zeros(scene["b"], scene["n"], dtype=torch.int64)}
    channels = {"deaths": Channel("int"), "births": Channel("int")}
    if scene["bonded"]:
        channels["bonds"] = Channel("int", 2, default=-1)
    return rt.Simulation(scene["n"], rules, num_worlds=scene["b"], dim=2, bounds=1.0, dt=0.05, dtype=F64,
                         seed=scene["seed"], spawn=lambda ctx: fields, channels=channels, num_types=2)


@settings(max_examples=90)
@given(life_scenes())
def test_births_deaths_events_and_children_add_up(scene):
    recorder = Recorder()
    sim = _build(scene, recorder)
    sub = len(scene["rules"]) - 1 if scene["sub"] else None
    key = f"rules[{sub}].unmet_children"
    for _ in range(STEPS):
        before = sim.state
        unmet = sim.diagnostics[key].clone() if key in sim.diagnostics else torch.zeros(scene["b"], dtype=F64)
        sim.step()
        after = sim.state
        died, born = recorder.steps[-1]
        assert not (died & born & before.alive).any()  # a slot that died is not refilled in the step
        live = before.alive.long() + born.long() - died.long()
        assert torch.equal(live, after.alive.long())  # slot by slot, so in count too
        d_before, d_after = before.channels["deaths"], after.channels["deaths"]
        assert torch.equal(d_after[died], d_before[died] + 1)  # OnDeath once per death
        births = after.channels["births"]
        assert bool((births[born] == 1).all())  # reset on birth, then OnSpawn once
        quiet = ~died & ~born
        assert torch.equal(d_after[quiet], d_before[quiet]) and torch.equal(births[quiet], before.channels["births"][quiet])
        if sub is not None:
            children = (born & (after.type == 1)).sum(1).to(F64)
            missing = sim.diagnostics[key] - unmet
            torch.testing.assert_close(children, scene["count"] * died.sum(1).to(F64) - missing, rtol=0, atol=0)
            assert bool((missing >= 0).all())


@settings(max_examples=60)
@given(life_scenes())
def test_bonds_are_symmetric_between_live_particles_of_one_generation(scene):
    scene = {**scene, "bonded": True}
    if not any(isinstance(r, R.Bond) for r in scene["rules"]):
        scene["rules"] = [R.Bond(radius=0.5), R.BondSprings(stiffness=5.0, rest_length=0.2)] + list(scene["rules"])
    recorder = Recorder()
    sim = _build(scene, recorder)
    b, n = scene["b"], scene["n"]
    generation = torch.zeros(b, n, dtype=torch.int64)
    made: dict[tuple[int, int, int], tuple[int, int]] = {}
    for _ in range(STEPS):
        sim.step()
        generation += recorder.steps[-1][1].long()
        bonds, alive = sim.state.channels["bonds"], sim.state.alive
        seen = set()
        for w in range(b):
            for i in range(n):
                for j in bonds[w, i].tolist():
                    if j < 0:
                        continue
                    assert bool(alive[w, i]) and bool(alive[w, j]) and i in bonds[w, j].tolist() and i != j
                    key = (w, min(i, j), max(i, j))
                    gens = (int(generation[w, key[1]]), int(generation[w, key[2]]))
                    assert made.setdefault(key, gens) == gens  # the bond's two particles are those it was made with
                    seen.add(key)
        made = {k: v for k, v in made.items() if k in seen}


@settings(max_examples=30)
@given(n=st.integers(2, 12), cap=st.sampled_from([None, 1, 2, 3]), strategy=st.sampled_from(["nearest", "first"]),
       data=st.data())
def test_absorb_conserves_its_channel_and_counts_each_death_whatever_the_cap(n, cap, strategy, data):
    pos = torch.tensor(data.draw(st.lists(st.floats(-0.1, 0.1), min_size=2 * n, max_size=2 * n)), dtype=F64).reshape(1, n, 2)
    types = torch.tensor(data.draw(st.lists(st.integers(0, 1), min_size=n, max_size=n))).reshape(1, n)
    mass = torch.tensor(data.draw(st.lists(st.integers(1, 9), min_size=n, max_size=n)), dtype=F64).reshape(1, n)
    fields = {"pos": pos, "type": types, "m": mass, "alive": torch.ones(1, n, dtype=torch.bool)}
    kw = {} if cap is None else {"max_neighbors": cap, "neighbor_strategy": strategy}
    sim = rt.Simulation(n, [R.Absorb(target_type=1, radius=0.08, source="m", target="m")], dim=2, dtype=F64, dt=0.01,
                        spawn=lambda ctx: fields, channels={"m": 0}, num_types=2, **kw)
    total = float(mass.sum())
    for _ in range(2):
        before = sim.state.alive.sum()
        sim.step()
        state = sim.state
        assert float(state.channels["m"][state.alive].sum()) == total  # integers in float64: exact
        absorbed = float(sim.diagnostics["rules[0].absorbed"].sum())
        assert absorbed == float(n - state.alive.sum()) and before >= state.alive.sum()


@settings(max_examples=30)
@given(n=st.integers(2, 10), data=st.data())
def test_an_inbox_holds_exactly_this_steps_messages_whatever_the_condition(n, data):
    pos = torch.tensor(data.draw(st.lists(st.floats(-0.3, 0.3), min_size=2 * n, max_size=2 * n)), dtype=F64).reshape(1, n, 2)
    listen = torch.tensor(data.draw(st.lists(st.booleans(), min_size=n * STEPS, max_size=n * STEPS))).reshape(STEPS, n)

    def hears(c):
        return listen[c.state.step.clamp(max=STEPS - 1)] & c.alive()

    rules = [R.OnCondition(hears, R.Send(message=lambda p: 1.0, radius=0.2)), R.Receive(target="got")]
    sim = rt.Simulation(n, rules, dim=2, dtype=F64, spawn=lambda ctx: {"pos": pos}, channels={"inbox": 0, "got": 0})
    disp = pos[0, None] - pos[0, :, None]  # x_j - x_i, squared as the pair terms square it
    heard = (((disp * disp).sum(-1) < 0.2 * 0.2) & ~torch.eye(n, dtype=torch.bool)).sum(1).to(F64)
    got = torch.zeros(n, dtype=F64)
    for step in range(STEPS):
        got = got + sim.state.channels["inbox"][0]  # what Receive adds in this step: last step's inbox
        sim.step()
        assert torch.equal(sim.state.channels["inbox"][0], torch.where(listen[step], heard, 0.0))
        assert torch.equal(sim.state.channels["got"][0], got)
