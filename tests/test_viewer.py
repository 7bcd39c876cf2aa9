"""The viewer's panel, picking, trails, bond lines and mouse inputs, without a browser (the
browser test is tests/test_viewer_browser.py)."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch import visuals
from rdpe_torch.viewer import panel


def _by_label(params, label):
    return next(p for p in params if p.label == label)


def test_slider_ranges_respect_each_check():
    for value in (0.0, 1e-3, 0.5, 7.0):
        low, high, step = panel.slider_range(value, "positive")
        assert 0 < low <= value or value == 0, (value, low)
        assert high >= value and step > 0
        low, high, _ = panel.slider_range(value, "nonnegative")
        assert low == 0 and high >= max(value, 1e-9)
        assert panel.slider_range(value, "fraction")[:2] == (0.0, 1.0) or value > 1
    assert panel.slider_range(-3.0, "any")[:2] == (-12.0, 12.0)
    assert panel.slider_range(2.0, "any", declared=(0.0, 5.0))[:2] == (0.0, 5.0)  # a declared range wins


def test_panel_lists_declared_parameters_nested_and_inputs():
    sim = rt.Simulation(20, [R.Separate(radius=0.05, strength=3.0), R.Typed(R.Drag(k=1.5), self_type=0),
                             R.Drag(k=rt.Input("k_in", 0.25))], num_types=2, num_worlds=2)
    params = panel.rule_params(sim)
    radius = _by_label(params, "Separate.radius")
    assert (radius.rule, radius.path, radius.check, radius.value) == (0, ("radius",), "positive", 0.05)
    nested = next(p for p in params if p.path == ("rule", "k"))
    assert nested.rule == 1 and nested.value == 1.5
    assert not any(p.rule == 2 for p in params)  # an Input field is the input's slider, not the rule's
    inp = next(p for p in params if p.rule is None)
    assert inp.path == ("k_in",) and inp.value == 0.25


def test_slider_changes_go_through_set_params_and_the_snippet_reproduces_them():
    def build():
        return rt.Simulation(20, [R.Separate(radius=0.05, strength=3.0), R.Typed(R.Drag(k=1.5), self_type=0),
                                  R.Drag(k=rt.Input("gain", 1.0))], num_types=2, num_worlds=2)

    sim = build()
    params = panel.rule_params(sim)
    panel.apply_param(sim, _by_label(params, "Separate.strength"), 5.0)
    panel.apply_param(sim, next(p for p in params if p.path == ("rule", "k")), 0.75)
    panel.apply_param(sim, next(p for p in params if p.rule is None), 2.5)
    assert sim.rules[0].strength == 5.0 and sim.rules[1].rule.k == 0.75
    assert sim.inputs["gain"].tolist() == [2.5, 2.5]
    with pytest.raises(ValueError, match="positive"):
        panel.apply_param(sim, _by_label(params, "Separate.radius"), -1.0)  # the rule's own check
    fresh = build()
    exec(panel.python_snippet(sim), {"sim": fresh})
    assert fresh.rules[0].strength == 5.0 and fresh.rules[1].rule.k == 0.75
    assert fresh.inputs["gain"].tolist() == [2.5, 2.5]


def test_per_world_values_change_only_the_chosen_world():
    sim = rt.Simulation(10, [R.Drag(k=torch.tensor([1.0, 2.0, 3.0]))], num_worlds=3)
    param = panel.rule_params(sim, world=1)[0]
    assert param.per_world and param.value == 2.0
    panel.apply_param(sim, param, 9.0, world=1)
    assert sim.rules[0].k.tolist() == [1.0, 9.0, 3.0]


def test_pick_finds_the_point_on_the_ray_and_only_in_front():
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.0, 0.0, 5.0]])
    origin, ahead = torch.tensor([0.0, 0.0, 2.0]), torch.tensor([0.0, 0.0, -1.0])
    assert panel.pick(pts, origin, ahead) == 0
    assert panel.pick(pts, origin, torch.tensor([0.3, 0.0, -2.0])) == 1
    assert panel.pick(pts[:2], origin, -ahead) is None  # both lie behind the camera
    assert panel.pick(pts[:1], origin, torch.tensor([1.0, 0.0, -1.0])) is None  # 45 degrees off


def test_screen_position_of_the_looked_at_point_is_the_center():
    # a camera at +z looking at the origin, y up: viser's wxyz turns camera +z (forward) to -z
    # and camera -y (up) to +y: a rotation by pi about x
    wxyz = (0.0, 1.0, 0.0, 0.0)
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 3.0]])
    s = panel.screen_position(pts, wxyz, (0.0, 0.0, 2.0), math.radians(60), 2.0)
    assert torch.allclose(s[0], torch.tensor([0.5, 0.5], dtype=torch.float64))
    assert s[1, 0] > 0.5 and abs(s[1, 1] - 0.5) < 1e-12  # right of center
    assert s[2, 1] < 0.5  # up is toward the top (smaller y)
    assert torch.isnan(s[3]).all()  # behind


def test_bond_pairs_of_each_bond_rule():
    chain = rt.make("rope", 10)
    pairs = visuals.bond_pairs(chain.rules, chain.state)
    assert pairs.tolist() == [[i, i + 1] for i in range(9)]
    wheel = rt.make("soft_body", 6)
    got = {tuple(p) for p in visuals.bond_pairs(wheel.rules, wheel.state).tolist()}
    assert got == {(0, i) for i in range(1, 6)} | {(1, 2), (2, 3), (3, 4), (4, 5), (1, 5)}
    bonds = torch.tensor([[[1, -1], [0, 2], [1, -1], [-1, -1]]])
    sim = rt.Simulation(4, [R.BondSprings()], channels={"bonds": rt.Channel("int", 2, default=-1)})
    sim.set_state(sim.state.with_channel("bonds", bonds.to(sim.state.get("bonds").dtype)))
    assert visuals.bond_pairs(sim.rules, sim.state).tolist() == [[0, 1], [1, 2]]
    alive = sim.state.alive_mask().clone()
    alive[0, 2] = False
    assert visuals.bond_pairs(sim.rules, sim.state.replace(alive=alive)).tolist() == [[0, 1]]  # a dead end is not drawn


def test_trails_keep_k_positions_and_drop_wraps_and_the_dead():
    trails = visuals.Trails(4, limit=2)
    alive = torch.tensor([True, True, True])
    trails.push(torch.tensor([[0.0, 0.0], [0.0, 0.0], [9.0, 9.0]]), alive)  # leaves the buffer
    trails.push(torch.tensor([[0.1, 0.0], [0.1, 0.0], [9.0, 9.0]]), alive)
    trails.push(torch.tensor([[0.2, 0.0], [0.2, 0.0], [9.0, 9.0]]), torch.tensor([True, False, True]))
    trails.push(torch.tensor([[0.3, 0.0], [0.3, 0.0], [9.0, 9.0]]), alive)
    trails.push(torch.tensor([[0.4, 0.0], [0.9, 0.0], [9.0, 9.0]]), alive)  # particle 1 wraps
    start, end, age = trails.segments(half_box=torch.tensor([0.5, 0.5]))
    # particle 0: three segments, oldest age 2; particle 1: two touch its dead frame, one wraps;
    # particle 2 is beyond the limit
    assert sorted(zip(trails.last_index.tolist(), age.tolist())) == [(0, 0.0), (0, 1.0), (0, 2.0)]
    assert torch.allclose(start[age == 2], torch.tensor([[0.1, 0.0]])) and torch.allclose(end[age == 0], torch.tensor([[0.4, 0.0]]))
    trails.segments()
    assert sorted(trails.last_index.tolist()) == [0, 0, 0, 1]  # without the box test the wrap is kept
    with pytest.raises(ValueError, match="trails"):
        visuals.Trails(1)


def test_mouse_attractor_reads_the_mouse_inputs():
    sim = rt.make("mouse_attractor", 50, seed=3)
    sim.run(2)
    assert float(sim.state.vel.abs().max()) == 0.0  # no button held: no force
    sim.set_inputs(mouse_x=1.5, mouse_y=0.0, mouse_z=0.0, mouse_left=1.0)
    x0 = sim.state.pos[..., 0].mean()
    sim.run(20)
    assert float(sim.state.pos[..., 0].mean()) > float(x0) + 0.05  # pulled toward x = 1.5
    sim.set_inputs(mouse_left=0.0, mouse_right=1.0)
    d0 = (sim.state.pos - torch.tensor([1.5, 0.0, 0.0])).norm(dim=-1).mean()
    sim.run(20)
    assert float((sim.state.pos - torch.tensor([1.5, 0.0, 0.0])).norm(dim=-1).mean()) > float(d0)  # pushed away


def test_legend_of_types_and_of_a_scale():
    sim = rt.make("particle_life", 60)
    from rdpe_torch.render import Renderer  # noqa: PLC0415

    renderer = Renderer.for_scene(sim)
    renderer(sim.state)
    lg = visuals.legend(renderer, sim.state)
    assert lg.kind == "types" and len(lg.entries) == 6
    renderer.color_by = "speed"
    renderer(sim.state)
    lg = visuals.legend(renderer, sim.state)
    assert lg.kind == "scale" and lg.low == 0.0 and lg.high > 0


# ----------------------------------------------------------------------------- with viser (no browser)
def test_viewer_drag_sets_mouse_inputs_and_click_selects():
    pytest.importorskip("viser", reason="the view extra is not installed (pip install 'rdpe-torch[view]')")
    from rdpe_torch.viewer import Viewer  # noqa: PLC0415

    sim = rt.make("mouse_attractor", 200, dim=2)
    viewer = Viewer(sim, port=8300, verbose=False)
    try:
        event = type("Drag", (), {"end_position": (0.4, -0.3, 0.0), "phase": "update"})()
        viewer._drag_handler("mouse_left")(event)
        viewer._commands.pop(0)()
        assert sim.inputs["mouse_x"].item() == pytest.approx(0.4) and sim.inputs["mouse_left"].item() == 1.0
        viewer._drag_handler("mouse_left")(type("Drag", (), {"end_position": (0.4, -0.3, 0.0), "phase": "end"})())
        viewer._commands.pop(0)()
        assert sim.inputs["mouse_left"].item() == 0.0
        viewer.send_frame()
        target = 17
        p = sim.state.pos[0, target]
        click = type("Click", (), {"ray_origin": (float(p[0]), float(p[1]), 3.0), "ray_direction": (0.0, 0.0, -1.0)})()
        viewer._on_click(click)
        viewer._commands.pop(0)()
        assert viewer.selected == target and f"particle {target}" in viewer.inspector.content
        assert "vel" in viewer.inspector.content
    finally:
        viewer.stop()


def test_cli_view_checks_its_arguments_before_serving(capsys):
    from rdpe_torch.cli import main  # noqa: PLC0415

    assert main(["view", "nope"]) == 2 and "unknown 'nope'" in capsys.readouterr().err
    assert main(["view", "gray_scott"]) == 2 and "no particles" in capsys.readouterr().err
    assert main(["view", "boids", "--n", "0"]) == 2 and "--n" in capsys.readouterr().err
