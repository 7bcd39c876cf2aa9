"""Sub-emitters, the lifecycle builder and its presets, Mass and DensityBuoyancy, against rdpe's
definitions (sub_emitter.rs, lifecycle.rs 88-460, rules.rs 5783-5798)."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rule_scenes import channel_scene

F64 = torch.float64
DT = 0.05


def test_sub_emitter_spawns_children_from_parents_that_die():
    n = 12
    pos = torch.zeros(n, 2, dtype=F64)
    pos[:3] = torch.tensor([[0.1, 0.2], [0.5, -0.5], [-0.3, 0.0]], dtype=F64)
    vel = torch.zeros(n, 2, dtype=F64)
    vel[:3] = torch.tensor([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]], dtype=F64)
    alive = torch.arange(n) < 3
    rules = [R.Die(lambda c: c.state.pos[..., 0] > 0.0),  # parents 0 and 1 die
             R.SubEmitter(parent_type=None, child_type=0, count=3, speed=(1.0, 1.0), spread=0.5, inherit_velocity=0.5)]
    sim = channel_scene(rules, pos, vel, alive=alive, dt=DT)
    sim.step()
    state = sim.state
    children = state.alive[0] & ~alive
    assert children.sum() == 6 and torch.nonzero(children).reshape(-1).tolist() == list(range(3, 9))  # lowest free slots
    # parent of child c is event c // 3 in index order: 3,4,5 from particle 0, 6,7,8 from particle 1
    for slots, parent in ((range(3, 6), 0), (range(6, 9), 1)):
        for s in slots:
            start = pos[parent] + vel[parent] * DT  # the parent's position at its death (after the move)
            v = state.vel[0, s]
            u = v - 0.5 * vel[parent]
            assert u.norm().item() == pytest.approx(1.0)  # speed 1 on top of half the parent's velocity
            assert math.acos(max(-1.0, min(1.0, u[1].item()))) <= 0.5 + 1e-9  # within 0.5 rad of +y
            torch.testing.assert_close(state.pos[0, s], start)  # spawn_radius 0
    assert not state.alive[0, :2].any() and state.alive[0, 2]
    assert float(sim.diagnostics["rules[1].unmet_children"][0]) == 0.0


def test_sub_emitter_reports_children_without_room_and_filters_the_parent_type():
    n = 6
    alive = torch.tensor([True, True, True, True, False, False])
    rules = [R.Die(lambda c: c.state.type == 1), R.SubEmitter(parent_type=1, child_type=2, count=2)]
    sim = channel_scene(rules, torch.zeros(n, 2), alive=alive, types=[1, 1, 0, 0, 0, 0], num_types=3, dt=DT)
    sim.step()
    assert sim.state.type[0].tolist()[4:] == [2, 2]
    assert float(sim.diagnostics["rules[1].unmet_children"][0]) == 2.0  # 4 wanted, 2 free slots


def test_sub_emitter_on_a_condition_keeps_the_parent_and_copies_its_color():
    n = 5
    color = torch.tensor([[1.0, 0.0, 0.0, 1.0]] + [[0.0, 0.0, 0.0, 0.0]] * 4, dtype=F64)
    rules = [R.SubEmitter(child_type=0, count=2, condition=lambda c: c.state.pos[..., 0] > 0.5)]
    pos = torch.tensor([[0.9, 0.0]] + [[0.0, 0.0]] * 4, dtype=F64)
    sim = channel_scene(rules, pos, alive=[True, False, False, False, False], channels={"color": R.looks.COLOR},
                        values={"color": color}, dt=DT)
    sim.step()
    assert sim.state.alive[0].tolist() == [True, True, True, False, False]
    assert sim.state.channels["color"][0, 1].tolist() == [1.0, 0.0, 0.0, 1.0]
    sim.step()  # fires again while the condition holds (rdpe: every frame)
    assert sim.state.alive[0].all()


def test_lifecycle_builder_order_and_presets():
    life = R.Lifecycle.fire((0.0, -0.8, 0.0), 100.0)
    names = [type(r).__name__ for r in life.rules()]
    assert names == ["Age", "Lifetime", "FadeOut", "ShrinkOut", "ColorOverLife", "Emitter"]  # rdpe's build order
    assert life.start_dead and set(life.channels()) == {"color", "scale"}
    assert R.Lifecycle(lifetime_range=(1.0, 3.0)).seconds == 2.0  # rdpe uses the midpoint
    expected = {"fire": (1.5, "cone"), "fountain": (3.0, "cone"), "smoke": (4.0, "cone"), "sparkler": (0.5, "sphere")}
    for name, (seconds, shape) in expected.items():
        life = getattr(R.Lifecycle, name)((0.0, 0.0, 0.0), 10.0)
        assert life.seconds == seconds and life.emitters[0].shape == shape
    assert R.Lifecycle.explosion((0.0, 0.0, 0.0), 50).emitters[0].count == 50
    assert R.Lifecycle.rain(10.0).emitters[0].shape == "box"
    with pytest.raises(ValueError, match="need a lifetime"):
        R.Lifecycle(fade_out=True).rules()


def test_start_dead_then_the_emitter_fills_the_pool():
    life = R.Lifecycle.fountain((0.0, -0.5), 2000.0)
    sim = rt.Simulation(100, life.rules(), dim=2, spawn=life.spawn(rt.Spawn()), channels=life.channels(), dt=DT)
    assert not sim.state.alive.any()
    sim.step()
    assert sim.state.alive.any()
    born = sim.state.alive[0]
    assert (sim.state.channels["color"][0, born, 3] == 1.0).all()  # FadeOut after the revival: age 0 -> opaque


def test_mass_divides_this_steps_change_only():
    v = torch.tensor([[1.0, 0.0], [1.0, 0.0], [1.0, 0.0]], dtype=F64)
    mass = torch.tensor([1.0, 2.0, 0.0], dtype=F64)
    sim = channel_scene([R.Acceleration(a=(0.0, 4.0)), R.Mass("m")], torch.zeros(3, 2), v, channels={"m": 0},
                        values={"m": mass}, dt=DT)
    sim.step()
    dv = sim.state.vel[0] - v
    torch.testing.assert_close(dv[:, 1], 4.0 * DT / mass.clamp(min=0.001))
    assert sim.state.vel[0, :, 0].tolist() == [1.0, 1.0, 1.0]  # a free particle keeps its speed (rdpe: v / m every frame)


def test_density_buoyancy():
    rho = torch.tensor([0.5, 1.0, 3.0], dtype=F64)
    sim = channel_scene([R.DensityBuoyancy("rho", medium_density=1.0, strength=2.0)], torch.zeros(3, 3),
                        channels={"rho": 0}, values={"rho": rho}, dt=DT)
    sim.step()
    torch.testing.assert_close(sim.state.vel[0, :, 1], (1.0 - rho) * 2.0 * DT)
    assert sim.state.vel[0, :, [0, 2]].abs().max() == 0


def test_an_emitter_revives_rate_dt_slots_per_step_and_reports_what_a_full_pool_cannot_take():
    b, n, dt = 16, 400, 0.05
    sim = rt.Simulation(n, [R.Emitter(shape="point", position=(0.0, 0.0), rate=600.0)], num_worlds=b, dim=2, dt=dt,
                        seed=0, spawn=rt.Spawn(alive=0))
    sim.step()
    born = sim.state.alive.sum(1).to(F64)  # binomial(400, 30 / 400) per world: mean 30, sd 5.3
    assert abs(float(born.mean()) - 600.0 * dt) < 5.0  # the mean of 16 worlds: sd 1.3
    assert float(sim.diagnostics["rules[0].unmet_emissions"].sum()) == 0.0
    full = rt.Simulation(10, [R.Emitter(shape="point", position=(0.0, 0.0), rate=1000.0)], dim=2, dt=dt,
                         spawn=rt.Spawn(alive=4))
    full.step()
    assert bool(full.state.alive.all()) and float(full.diagnostics["rules[0].unmet_emissions"][0]) == pytest.approx(1000.0 * dt - 6)
