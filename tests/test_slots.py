"""Slot life (one death and one birth per slot and step, bonds and channels reset on recycling)
and the defects D1-D13 of the second attack trial (``shared/reference/trials/attack-suite-2.md``),
each with the repro that was silently wrong or failed badly before."""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.channels import Channel
from rdpe_torch.rules.looks import COLOR
from rule_scenes import channel_scene

F64 = torch.float64
NO = -1


def first_step(c):
    """A condition: the first step only."""
    return (c.state.step == 0)[:, None] & c.alive()


# ----------------------------------------------------------------------------- D1: bonds and channels on recycling
def test_a_revived_slot_starts_unbonded_with_default_channels_and_its_old_partner_lets_go():
    bonds = torch.tensor([[1, NO], [0, NO]], dtype=torch.int32)
    rules = [R.Die(lambda c: first_step(c) & (torch.arange(2) == 1)[None]),
             R.BondSprings(stiffness=10.0, rest_length=0.5),
             R.Emitter(shape="point", position=(5.0, 5.0), rate=1e6, speed=0.0)]
    channels = {"bonds": Channel("int", 2, default=-1), "mood": Channel("int", default=7), "glow": 0}
    sim = channel_scene(rules, [[0.0, 0.0], [0.5, 0.0]], channels=channels,
                        values={"bonds": bonds, "mood": [7, 3], "glow": [0.0, 2.5]}, alive=[True, True])
    assert sim.scene.channels["bonds"].role == "partners"  # given by BondSprings
    sim.step()  # particle 1 dies: its bond goes on both sides; its slot is not refilled in this step
    assert sim.state.alive[0].tolist() == [True, False]
    assert sim.state.channels["bonds"][0].tolist() == [[NO, NO], [NO, NO]]
    sim.step()  # the slot is free now: revived at (5, 5)
    assert sim.state.alive[0].tolist() == [True, True]
    torch.testing.assert_close(sim.state.pos[0, 1], torch.tensor([5.0, 5.0], dtype=F64))
    assert sim.state.channels["mood"][0].tolist() == [7, 7] and sim.state.channels["glow"][0].tolist() == [0.0, 0.0]
    sim.step()
    assert sim.state.vel[0, 0].abs().max() == 0  # no spring to the stranger
    assert sim.state.channels["bonds"][0].tolist() == [[NO, NO], [NO, NO]]


def test_a_bond_made_with_a_particle_that_died_this_step_is_cleared_when_its_slot_is_revived():
    rules = [R.Die(lambda c: first_step(c) & (torch.arange(3) == 1)[None]), R.Bond(radius=0.2),
             R.Emitter(shape="point", position=(3.0, 3.0), rate=1e6, speed=0.0)]
    sim = channel_scene(rules, [[0.0, 0.0], [0.1, 0.0], [5.0, 5.0]], channels={"bonds": Channel("int", 2, default=-1)},
                        alive=[True, True, True])
    for _ in range(3):
        sim.step()
        bonds, alive = sim.state.channels["bonds"][0], sim.state.alive[0]
        for i in range(3):
            for j in bonds[i].tolist():
                assert j == NO or (alive[i] and alive[j] and i in bonds[j].tolist())
    assert bool(sim.state.alive[0, 1]) and sim.state.channels["bonds"][0, 1].tolist() == [NO, NO]  # a new particle


# ----------------------------------------------------------------------------- D2: a death and a refill in one step
def test_a_slot_that_dies_is_not_refilled_in_that_step_so_both_events_see_it():
    n = 6
    alive = [True] + [False] * (n - 1)
    rules = [R.Die(lambda c: first_step(c) & (torch.arange(n) == 0)[None]),
             R.Burst(position=(0.0, 0.0), count=2, speed=0.0, at_time=0.0),
             R.OnDeath(R.Add("deaths", 1)), R.OnSpawn(R.Add("births", 1)),
             R.SubEmitter(count=2, speed=(0.0, 0.0))]
    channels = {"deaths": Channel("int"), "births": Channel("int")}
    sim = channel_scene(rules, torch.zeros(n, 2), channels=channels, alive=alive, dt=0.05)
    sim.step()
    state = sim.state
    assert state.alive[0].tolist() == [False, True, True, True, True, False]  # 1, 2 burst; 3, 4 children
    assert state.channels["deaths"][0, 0] == 1
    assert state.channels["births"][0].tolist() == [0, 1, 1, 0, 0, 0]
    assert float(sim.diagnostics["rules[4].unmet_children"][0]) == 0.0
    assert float(sim.diagnostics["rules[1].unmet_emissions"][0]) == 0.0


def test_a_revival_of_a_slot_that_died_this_step_is_refused_and_reported():
    def revive_all(ctx):
        ctx.set("alive", torch.ones_like(ctx.alive()))

    rules = [R.Die(lambda c: first_step(c)), R.Custom(fn=revive_all, stage="position")]
    sim = channel_scene(rules, torch.zeros(3, 2), alive=[True, True, False])
    sim.step()
    assert sim.state.alive[0].tolist() == [False, False, True]
    assert float(sim.diagnostics["rules[1].refused_revivals"][0]) == 2.0


def _count_splashes(sim, steps):
    """Per step: drop deaths, children born (type 1) and the change of unmet children."""
    at = [i for i, r in enumerate(sim.rules) if isinstance(r, R.SubEmitter)]
    assert len(at) == 1
    key = f"rules[{at[0]}].unmet_children"
    totals = [0, 0, 0]
    for _ in range(steps):
        before = sim.state
        unmet = float(sim.diagnostics.get(key, torch.zeros(1)).sum())
        sim.step()
        after = sim.state
        deaths = int((before.alive & (before.type == 0) & ~after.alive).sum())
        children = int((after.alive & ~before.alive & (after.type == 1)).sum())
        missing = float(sim.diagnostics[key].sum()) - unmet
        assert children == 4 * deaths - missing
        totals[0] += deaths
        totals[1] += children
        totals[2] += missing
    return totals


def test_every_rain_drop_that_dies_splashes_where_slots_exist():
    sim = rt.rdpe_examples.rain(n=600, dim=3, dt=1 / 30)  # drops reach the floor after ~28 steps
    deaths, children, missing = _count_splashes(sim, 60)
    assert deaths > 50 and children > 0 and children + missing == 4 * deaths


# ----------------------------------------------------------------------------- D3: integer channels
def test_int_channels_keep_every_integer_in_a_float32_scene():
    rules = [R.Set("id", 16777217), R.Add("count", 1), R.Copy(source="big", target="copy")]
    channels = {"id": Channel("int"), "count": Channel("int"), "big": Channel("int"), "copy": Channel("int")}
    sim = channel_scene(rules, torch.zeros(1, 2), channels=channels,
                        values={"count": [16777215], "big": [2 ** 31 - 5]}, dtype=torch.float32)
    sim.run(3)
    ch = sim.state.channels
    assert ch["id"].item() == 16777217 and ch["count"].item() == 16777218 and ch["copy"].item() == 2 ** 31 - 5


def test_a_non_finite_value_into_an_int_channel_is_an_error_naming_the_rule_and_channel():
    sim = channel_scene([R.Copy(source="x", target="n")], torch.zeros(1, 2), channels={"x": 0, "n": Channel("int")},
                        values={"x": [float("nan")]})
    with pytest.raises(ValueError, match=r"rules\[0\].*'n'"):
        sim.step()


def test_a_spawn_of_a_fraction_into_an_int_channel_is_an_error():
    with pytest.raises(ValueError, match="spawn: channel 'n'.*integers"):
        rt.Simulation(2, [], dim=2, channels={"n": Channel("int")},
                      spawn=lambda ctx: {"pos": torch.zeros(1, 2, 2), "n": torch.tensor([[1.7, 2.0]])})


def test_an_int_default_beyond_int32_is_a_clear_error():  # D11
    with pytest.raises(ValueError, match="Channel.default: an int channel holds int32"):
        Channel("int", default=2 ** 40)


# ----------------------------------------------------------------------------- D4: the inbox under a condition
def test_a_conditional_send_leaves_an_empty_inbox_not_last_steps_messages():
    rules = [R.OnCondition(first_step, R.Send(message=lambda p: 1.0, radius=0.1)),
             R.Receive(target="got", keep=1.0, gain=1.0)]
    sim = channel_scene(rules, [[0.0, 0.0], [0.05, 0.0]], channels={"inbox": 0, "got": 0})
    assert sim.scene.channels["inbox"].role == "inbox"
    sim.step()
    assert sim.state.channels["inbox"][0].tolist() == [1.0, 1.0]
    sim.run(3)
    assert sim.state.channels["got"][0].tolist() == [1.0, 1.0]  # received once
    assert sim.state.channels["inbox"][0].tolist() == [0.0, 0.0]


# ----------------------------------------------------------------------------- D5, D6: Inputs
@pytest.mark.parametrize("event", [R.OnInterval, R.Periodic])
def test_an_input_interval_fires_at_its_multiples(event):
    rule = event(interval=rt.Input("every", default=0.1), action=R.Add("n", 1))
    sim = channel_scene([rule], torch.zeros(1, 2), channels={"n": Channel("int")}, dt=0.05)
    sim.run(4)  # t = 0.05 .. 0.2: 0.1 and 0.2 reached
    assert sim.state.channels["n"].item() == 2
    sim.set_inputs(every=0.05)
    sim.run(2)
    assert sim.state.channels["n"].item() == 4


def test_set_takes_a_per_particle_input():
    sim = channel_scene([R.Set("x", rt.Input("v", per_particle=0))], torch.zeros(2, 3, 2), channels={"x": 0})
    sim.set_inputs(v=torch.arange(6, dtype=F64).reshape(2, 3))
    sim.step()
    assert sim.state.channels["x"].tolist() == [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]


# ----------------------------------------------------------------------------- D7: Absorb under a cap
def test_absorb_under_a_neighbor_cap_credits_every_particle_it_kills():
    rules = [R.Absorb(target_type=1, radius=0.05, source="m", target="m")]
    sim = channel_scene(rules, [[0.0, 0.0], [0.02, 0.0], [-0.04, 0.0]], channels={"m": 0},
                        values={"m": [1.0, 2.0, 4.0]}, types=[0, 1, 1], num_types=2,
                        max_neighbors=1, neighbor_strategy="nearest")
    sim.step()
    state = sim.state
    assert state.alive[0].tolist() == [True, False, False]
    assert float(state.channels["m"][0, 0]) == 7.0
    assert float(sim.diagnostics["rules[0].absorbed"][0]) == 2.0


# ----------------------------------------------------------------------------- D8: bonds break as pairs
def test_a_bond_with_two_rest_lengths_breaks_on_both_sides():
    rules = [R.BondSprings(stiffness=1.0, rest="rest", break_stretch=2.0)]
    sim = channel_scene(rules, [[0.0, 0.0], [0.8, 0.0]], channels={"bonds": Channel("int", 2, default=-1), "rest": 2},
                        values={"bonds": [[1, NO], [0, NO]], "rest": [[0.5, 0.0], [0.3, 0.0]]})
    sim.step()
    assert sim.state.channels["bonds"][0].tolist() == [[NO, NO], [NO, NO]]
    assert float(sim.diagnostics["rules[0].bonds_broken"][0]) == 1.0


# ----------------------------------------------------------------------------- D9, D10: looks
def test_grow_with_min_above_max_is_refused():
    with pytest.raises(ValueError, match="Grow.min: expected min <= max"):
        channel_scene([R.Grow(min=2.0, max=1.0)], torch.zeros(1, 2))


@pytest.mark.parametrize("color", [(2.0, -1.0, 0.0), (0.5, 0.5, 0.5, 1.5)])
def test_colors_outside_0_1_are_refused(color):
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        channel_scene([R.ColorOverLife(color, (0.0, 0.0, 0.0), 1.0)], torch.zeros(1, 2), channels={"color": COLOR})
    with pytest.raises(ValueError, match=r"in \[0, 1\]"):
        channel_scene([R.ColorOverLife(torch.tensor(color, dtype=F64), (0.0, 0.0, 0.0), 1.0)], torch.zeros(1, 2),
                      channels={"color": COLOR})


def test_a_particle_revived_under_fadeout_is_opaque_in_its_first_frame():
    rules = [R.Age(), R.FadeOut(1.0), R.Emitter(shape="point", position=(0.0, 0.0), rate=1e6, speed=0.0)]
    sim = channel_scene(rules, torch.zeros(1, 2), channels={"color": COLOR}, values={"color": [[1.0, 1.0, 1.0, 0.0]]},
                        alive=[False], age=[5.0])
    sim.step()
    assert bool(sim.state.alive[0, 0]) and float(sim.state.channels["color"][0, 0, 3]) == 1.0


# ----------------------------------------------------------------------------- D12, D13: errors
def test_a_bond_index_beyond_the_pool_is_an_error_naming_the_rule():
    with pytest.raises(ValueError, match=r"channel 'bonds' \(read by rules\[0\] \(BondSprings\)\).*index 5"):
        channel_scene([R.BondSprings()], [[0.0, 0.0], [0.1, 0.0]], channels={"bonds": Channel("int", 2, default=-1)},
                      values={"bonds": [[5, NO], [0, NO]]})


@pytest.mark.parametrize("argv", [["run", "cloth", "--n", "0", "--steps", "1"], ["run", "cloth", "--n", "1", "--steps", "1"],
                                  ["run", "soft_body", "--n", "0", "--steps", "1"],
                                  ["run", "soft_body", "--n", "1", "--steps", "1"],
                                  ["bench", "neighbors", "--quick", "--out", "/dev/null/x"]])
def test_cli_size_and_folder_errors_are_one_line(argv, capsys):
    from rdpe_torch.cli import main

    assert main(argv + ["--threads", "1"] if argv[0] == "run" else argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rdpe-torch: error:") and "\n" not in err and ("--n" in err or "n:" in err or "--out" in err)
