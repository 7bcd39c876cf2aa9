"""Event rules, actions and state machines against references written from rdpe's generated code
(``rules.rs``: OnCondition/OnInterval 4923-4938, Maybe/Periodic 5532-5578, Die/State/Agent
5599-5772), one step of small scenes, plus their edge cases."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rule_scenes import channel_scene

F64 = torch.float64


def energy_scene(rules, energy, n=None, dt=0.25, **kw):
    energy = torch.as_tensor(energy, dtype=F64)
    n = energy.numel()
    pos = torch.linspace(-1, 1, n, dtype=F64)[:, None].repeat(1, 2)
    chans = {"energy": 0, "state": rt.Channel("int"), "prev": rt.Channel("int"), "timer": 0,
             "lit": rt.Channel("bool"), "out": 0}
    chans.update(kw.pop("channels", {}))
    values = {"energy": energy}
    values.update(kw.pop("values", {}))
    return channel_scene(rules, pos, channels=chans, values=values, dt=dt, **kw)


# ----------------------------------------------------------------------------- conditions
@pytest.mark.parametrize("cls", [R.OnCondition, R.Trigger, R.Gate])
def test_on_condition_acts_where_the_condition_holds_and_the_particle_lives(cls):
    energy = [0.1, 0.5, 0.9, 0.7]
    alive = [True, True, True, False]
    sim = energy_scene([cls(lambda c: c.value("energy") >= 0.5, R.Set("out", 3.0))], energy, alive=alive)
    sim.step()
    # rdpe: `if cond { action }` per alive particle; the dead slot (0.7) is skipped
    assert sim.state.channels["out"][0].tolist() == [0.0, 3.0, 3.0, 0.0]


def test_condition_sees_the_edits_of_earlier_rules_and_must_be_a_bool_mask():
    sim = energy_scene([R.Set("energy", 1.0), R.OnCondition(lambda c: c.value("energy") > 0.9, R.Add("out", 1.0))],
                       [0.0, 0.0])
    sim.step()
    assert sim.state.channels["out"][0].tolist() == [1.0, 1.0]
    bad = energy_scene([R.OnCondition(lambda c: c.value("energy"), R.Set("out", 1.0))], [0.0])
    with pytest.raises(ValueError, match="OnCondition.condition: the condition must return a bool tensor"):
        bad.step()


def test_action_may_be_a_function_a_list_or_a_velocity_rule():
    def act(ctx):
        ctx.set("out", ctx.value("energy") * 2)

    sim = energy_scene([R.OnCondition(lambda c: c.value("energy") > 0.2, [act, R.Acceleration(a=(0.0, 4.0))])],
                       [0.1, 0.3])
    sim.step()
    assert sim.state.channels["out"][0].tolist() == [0.0, 0.6]
    assert sim.state.vel[0, :, 1].tolist() == [0.0, 1.0]  # 4 * dt for the second only


def test_missing_action_and_wrong_types_name_the_rule():
    with pytest.raises(ValueError, match="OnCondition.action: required"):
        energy_scene([R.OnCondition(lambda c: c.value("energy") > 0)], [0.0])
    with pytest.raises(TypeError, match="OnInterval.action: expected"):
        energy_scene([R.OnInterval(1.0, action=3)], [0.0])
    with pytest.raises(ValueError, match="Set.channel: the scene has no channel 'nope'"):
        energy_scene([R.OnCondition(lambda c: c.value("energy") > 0, R.Set("nope", 1.0))], [0.0])


# ----------------------------------------------------------------------------- time
def rdpe_interval_fires(t_end, dt, interval, phase=0.0):
    """rdpe: floor((t + φI)/I) != floor((t + φI - dt)/I), t = uniforms.time (the frame's end),
    with t = (k + 1) dt exact (no accumulated rounding; boundaries within 1e-9 count as reached)."""
    adjusted = t_end + phase * interval
    return math.floor(adjusted / interval + 1e-9) != math.floor((adjusted - dt) / interval + 1e-9)


@pytest.mark.parametrize("dt,interval", [(0.25, 0.5), (0.1, 0.25), (1 / 60, 0.5), (0.3, 0.2)])
def test_on_interval_fires_in_the_steps_rdpe_fires(dt, interval):
    sim = energy_scene([R.OnInterval(interval, R.Add("out", 1.0))], [0.0, 0.0], dt=dt)
    fired = []
    for k in range(40):
        before = float(sim.state.channels["out"][0, 0])
        sim.step()
        fired.append(float(sim.state.channels["out"][0, 0]) > before)
    # float64 reference from exact step counts (k + 1) dt (no accumulated rounding)
    expected = [rdpe_interval_fires((k + 1) * dt, dt, interval) for k in range(40)]
    assert fired == expected
    assert not fired[0] or dt >= interval  # the first step fires only when it reaches a whole interval


def test_on_interval_at_an_exact_boundary_fires_once():
    # dt = interval: every step ends exactly on a boundary, and fires exactly once
    sim = energy_scene([R.OnInterval(0.25, R.Add("out", 1.0))], [0.0], dt=0.25)
    sim.run(8)
    assert float(sim.state.channels["out"][0, 0]) == 8.0


def test_periodic_phase_shifts_each_particle():
    phase = torch.tensor([0.0, 0.25, 0.5, 0.75], dtype=F64)
    sim = energy_scene([R.Periodic(1.0, R.Add("out", 1.0), phase="energy")], phase, dt=0.25)
    fired = []
    for k in range(8):
        before = sim.state.channels["out"][0].clone()
        sim.step()
        fired.append((sim.state.channels["out"][0] > before).tolist())
    for k in range(8):
        for i, ph in enumerate(phase.tolist()):
            t = (k + 1) * 0.25
            cyc = lambda x: math.floor(x + 1e-9)  # noqa: E731
            assert fired[k][i] == (cyc(t + ph) != cyc(t + ph - 0.25)), (k, i)
    assert sum(f[0] for f in fired) == 2 and sum(f[3] for f in fired) == 2


# ----------------------------------------------------------------------------- chance
def test_maybe_rate_and_reproducibility():
    n = 4000
    sim = energy_scene([R.Maybe(0.3, R.Set("lit", True))], torch.zeros(n))
    sim.step()
    frac = sim.state.channels["lit"].to(F64).mean().item()
    assert abs(frac - 0.3) < 4 * math.sqrt(0.3 * 0.7 / n)
    again = energy_scene([R.Maybe(0.3, R.Set("lit", True))], torch.zeros(n))
    again.step()
    assert torch.equal(again.state.channels["lit"], sim.state.channels["lit"])
    for p, expect in ((0.0, 0), (1.0, n)):
        s = energy_scene([R.Maybe(p, R.Set("lit", True))], torch.zeros(n))
        s.step()
        assert int(s.state.channels["lit"].sum()) == expect


def test_two_maybe_rules_draw_different_numbers():
    n = 2000
    sim = energy_scene([R.Maybe(0.5, R.Set("lit", True)), R.Maybe(0.5, R.Set("out", 1.0))], torch.zeros(n))
    sim.step()
    a, b = sim.state.channels["lit"], sim.state.channels["out"] > 0
    assert 0.15 < (a & b).to(F64).mean().item() < 0.35  # independent, not the same draw (rdpe: the same)


# ----------------------------------------------------------------------------- switch
def test_switch_runs_then_and_else_and_neighbor_rules():
    pos = torch.tensor([[0.0, 0.0], [0.05, 0.0], [1.0, 0.0], [1.05, 0.0]], dtype=F64)
    sep = R.Separate(radius=0.1, strength=2.0)
    sim = channel_scene([R.Switch(lambda c: c.state.pos[..., 0] < 0.5, sep, R.Acceleration(a=(0.0, 1.0)))], pos,
                        dt=0.1)
    sim.step()
    v = sim.state.vel[0]
    w = 2.0 * (0.1 - 0.05) / 0.1
    torch.testing.assert_close(v[:2], torch.tensor([[-w * 0.1, 0.0], [w * 0.1, 0.0]], dtype=F64))  # Separate
    torch.testing.assert_close(v[2:], torch.tensor([[0.0, 0.1], [0.0, 0.1]], dtype=F64))  # else: Acceleration


# ----------------------------------------------------------------------------- birth and death
def test_on_death_and_die_and_lifetime():
    energy = [0.0, 2.0, 0.5, 3.0]
    rules = [R.Die(lambda c: c.value("energy") > 1.0), R.OnDeath(R.Set("out", 7.0)), R.OnDeath(R.Set("energy", -1.0))]
    sim = energy_scene(rules, energy)
    sim.step()
    assert sim.state.alive[0].tolist() == [True, False, True, False]
    assert sim.state.channels["out"][0].tolist() == [0.0, 7.0, 0.0, 7.0]
    assert sim.state.channels["energy"][0].tolist() == [0.0, -1.0, 0.5, -1.0]
    sim.step()  # already dead: no second death event
    assert sim.state.channels["out"][0].tolist() == [0.0, 7.0, 0.0, 7.0]
    # with Lifetime: the step where age passes the limit
    sim = energy_scene([R.Age(), R.Lifetime(0.5), R.OnDeath(R.Add("out", 1.0))], [0.0, 0.0], age=[0.0, 0.3])
    sim.run(3)  # ages 0.25/0.55 -> 0.5/0.8 -> 0.75/...
    assert sim.state.channels["out"][0].tolist() == [1.0, 1.0]


def test_die_clears_an_int_flag_channel():
    sim = energy_scene([R.Die(lambda c: c.value("energy") > 0.5, channel="state")], [0.2, 0.8],
                       values={"state": torch.tensor([5, 5], dtype=torch.int32)})
    sim.step()
    assert sim.state.channels["state"][0].tolist() == [5, 0]
    assert sim.state.channels["state"].dtype == torch.int32


def test_on_spawn_sees_emitter_revivals_only():
    n = 50
    rules = [R.Emitter(shape="point", position=(0.0, 0.0), rate=2000.0, speed=0.0), R.OnSpawn(R.Add("out", 1.0))]
    alive = torch.arange(n) < 10
    sim = energy_scene(rules, torch.zeros(n), alive=alive)
    sim.step()
    revived = sim.state.alive[0] & ~alive
    assert revived.any()
    assert torch.equal(sim.state.channels["out"][0] > 0, revived)
    sim.step()  # the revived ones are not spawned again
    assert sim.state.channels["out"][0].max() == 1.0


# ----------------------------------------------------------------------------- state machines
def test_state_table_cascades_in_order():
    # rdpe: `if p.f == from && cond { p.f = to }` in sequence: 0 -> 1 -> 2 in one step
    table = [(0, 1, lambda c: c.value("energy") > 0.5), (1, 2, lambda c: c.value("energy") > 0.7),
             (2, 0, lambda c: c.value("energy") > 10.0)]
    sim = energy_scene([R.State("state", table)], [0.2, 0.6, 0.9, 0.9], alive=[True, True, True, False])
    sim.step()
    assert sim.state.channels["state"][0].tolist() == [0, 1, 2, 0]


def rdpe_agent_step(p, states, dt):
    """rdpe's generated Agent code for one particle (a dict of channel values), line by line."""
    changed = p["state"] != p["prev"]
    if changed:
        p["timer"] = 0.0
    if changed:
        for s in states:
            if p["prev"] == s["id"] and s.get("exit"):
                s["exit"](p)
        for s in states:
            if p["state"] == s["id"] and s.get("enter"):
                s["enter"](p)
    p["prev"] = p["state"]
    for s in states:
        if p["state"] == s["id"] and s.get("update"):
            s["update"](p)
    p["timer"] += dt
    for s in states:
        if not s["transitions"]:
            continue
        if p["state"] == s["id"]:
            for to, cond, _ in sorted(s["transitions"], key=lambda t: -t[2]):
                if cond(p):
                    p["state"] = to
                    break


def test_agent_matches_rdpe_generated_code_over_several_steps():
    gen = torch.Generator().manual_seed(3)
    n, dt = 64, 0.1
    energy = torch.rand(n, generator=gen, dtype=F64)
    state = torch.randint(0, 3, (n,), generator=gen).to(torch.int32)
    prev = torch.where(torch.rand(n, generator=gen) < 0.5, state, (state + 1) % 3)
    # the same machine twice: as rdpe-style per-particle code, and as rules
    ref_states = [
        {"id": 0, "enter": lambda p: p.__setitem__("out", 10.0), "update": lambda p: p.__setitem__("energy", p["energy"] + 0.05),
         "transitions": [(1, lambda p: p["energy"] > 0.6, 0), (2, lambda p: p["energy"] > 0.9, 5)]},
        {"id": 1, "exit": lambda p: p.__setitem__("out", p["out"] + 1.0),
         "update": lambda p: p.__setitem__("energy", p["energy"] - 0.2),
         "transitions": [(0, lambda p: p["energy"] < 0.3, 0), (2, lambda p: p["timer"] > 0.25, 0)]},
        {"id": 2, "enter": lambda p: p.__setitem__("out", -5.0), "transitions": [(0, lambda p: p["timer"] > 0.15, 0)]},
    ]
    agent = R.Agent("state", "prev", "timer", [
        R.AgentState(0, "a").on_enter(R.Set("out", 10.0)).on_update(R.Add("energy", 0.05))
        .transition(1, lambda c: c.value("energy") > 0.6).transition(2, lambda c: c.value("energy") > 0.9, priority=5),
        R.AgentState(1).on_exit(R.Add("out", 1.0)).on_update(R.Add("energy", -0.2))
        .transition(0, lambda c: c.value("energy") < 0.3).transition(2, lambda c: c.value("timer") > 0.25),
        R.AgentState(2).on_enter(R.Set("out", -5.0)).transition(0, lambda c: c.value("timer") > 0.15),
    ])
    sim = energy_scene([agent], energy, dt=dt, values={"state": state, "prev": prev})
    ref = [{"state": int(state[i]), "prev": int(prev[i]), "timer": 0.0, "energy": float(energy[i]), "out": 0.0}
           for i in range(n)]
    visited = set()
    for _ in range(6):
        sim.step()
        for p in ref:
            rdpe_agent_step(p, ref_states, dt)
            visited.add(p["state"])
        for name in ("state", "prev", "timer", "energy", "out"):
            got = sim.state.channels[name][0].tolist()
            want = [p[name] for p in ref]
            assert got == pytest.approx(want, abs=1e-12), name
    assert visited == {0, 1, 2}  # every state was visited


def test_agent_entry_runs_one_step_after_the_transition_and_rejects_duplicate_ids():
    agent = R.Agent("state", "prev", "timer", [R.AgentState(0).transition(1, lambda c: c.value("energy") > 0.5),
                                               R.AgentState(1).on_enter(R.Set("out", 1.0))])
    sim = energy_scene([agent], [0.9])
    sim.step()
    assert (sim.state.channels["state"][0, 0].item(), sim.state.channels["out"][0, 0].item()) == (1, 0.0)
    sim.step()
    assert sim.state.channels["out"][0, 0].item() == 1.0 and sim.state.channels["timer"][0, 0].item() == 0.25
    with pytest.raises(ValueError, match="state id 0 appears twice"):
        energy_scene([R.Agent("state", "prev", None, [R.AgentState(0), R.AgentState(0)])], [0.0])


def test_agent_on_a_float_state_channel_and_batched_worlds():
    agent = R.Agent("s", "p", None, [R.AgentState(0).transition(1, lambda c: c.value("energy") > 0.5)])
    pos = torch.zeros(2, 3, 2, dtype=F64)
    energy = torch.tensor([[0.1, 0.6, 0.9], [0.7, 0.2, 0.1]], dtype=F64)
    sim = channel_scene([agent], pos, channels={"s": 0, "p": 0, "energy": 0}, values={"energy": energy})
    sim.step()
    assert sim.state.channels["s"].tolist() == [[0.0, 1.0, 1.0], [1.0, 0.0, 0.0]]


def test_nested_rules_draw_their_own_random_numbers():
    """Two Maybe rules inside one action: independent streams (not the wrapper's, twice)."""
    n = 4000
    always = lambda ctx: torch.ones(ctx.scene.num_worlds, ctx.scene.num_particles, dtype=torch.bool)  # noqa: E731
    rules = [R.OnCondition(always, [R.Maybe(0.5, R.Set("a", 1.0)), R.Maybe(0.5, R.Set("b", 1.0))])]
    sim = rt.Simulation(n, rules, dim=2, channels={"a": rt.Channel(), "b": rt.Channel()}, seed=3)
    sim.step()
    a, b = sim.state.channels["a"][0] > 0, sim.state.channels["b"][0] > 0
    assert abs(float(a.double().mean()) - 0.5) < 0.05 and abs(float(b.double().mean()) - 0.5) < 0.05
    both = float((a & b).double().mean())
    assert abs(both - 0.25) < 0.04, both  # independent: a quarter of the particles get both


def test_inputs_and_tensors_inside_actions_are_found_and_moved():
    from rdpe_torch.build import inputs_of as _inputs_of, moved as _moved

    push = rt.Input("push", default=0.0)
    rule = R.OnCondition(lambda ctx: ctx.state.pos[..., 0] > 0, [R.Set("a", push), R.Set("b", torch.tensor([2.0]))])
    assert [i.name for i in _inputs_of(rule)] == ["push"]
    moved = _moved(rule, torch.device("meta"))
    assert moved.action[1].value.device.type == "meta" and rule.action[1].value.device.type == "cpu"
    sim = rt.Simulation(10, [rule], dim=2, channels={"a": rt.Channel(), "b": rt.Channel()}, seed=0)
    sim.set_inputs(push=torch.tensor([3.0]))
    sim.step()
    right = sim.state.pos[0, :, 0] > 0
    assert torch.all(sim.state.channels["a"][0][right] == 3.0)
