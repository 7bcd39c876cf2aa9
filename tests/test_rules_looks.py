"""Looks as data: the color/scale rules against rdpe's formulas (``rules.rs`` 5312-5350,
5511-5531), and through the renderer's output (a color that changes with age shows in the frames;
a shrunk particle disappears; a scene without looks has no color or scale channel)."""

from __future__ import annotations

import dataclasses

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.render import Renderer
from rdpe_torch.rules import looks
from rule_scenes import channel_scene

F64 = torch.float64
DT = 0.1


def mix(a, b, t):
    return a * (1 - t) + b * t


def scene(rules, age=None, vel=None, n=4, **kw):
    pos = torch.zeros(n, 2, dtype=F64)
    pos[:, 0] = torch.linspace(-0.5, 0.5, n)
    return channel_scene(rules, pos, vel, channels=looks.channels_for(rules), age=age, dt=DT, bounds=1.0, **kw)


def test_color_over_life_and_by_age():
    age = torch.tensor([0.0, 0.5, 1.0, 3.0], dtype=F64)
    start, end = (1.0, 0.9, 0.3), (0.8, 0.2, 0.0)
    sim = scene([R.ColorOverLife(start, end, duration=2.0)], age=age)
    sim.step()
    t = (age / 2.0).clamp(0, 1)  # age read before Age: no Age rule here
    ref = mix(torch.tensor(start, dtype=F64), torch.tensor(end, dtype=F64), t[:, None])
    torch.testing.assert_close(sim.state.channels["color"][0, :, :3], ref)
    assert sim.state.channels["color"][0, :, 3].tolist() == [1.0] * 4  # RGB colors keep the alpha
    sim = scene([R.ColorByAge((0.0, 0.0, 1.0, 1.0), (1.0, 0.0, 0.0, 0.0), max_age=1.0)], age=age)
    sim.step()
    torch.testing.assert_close(sim.state.channels["color"][0, :, 3], 1 - age.clamp(0, 1))


def test_color_and_scale_by_speed_use_the_running_velocity():
    vel = torch.tensor([[0.0, 0.0], [0.3, 0.4], [1.0, 0.0], [3.0, 4.0]], dtype=F64)
    rules = [R.Acceleration(a=(0.0, 10.0)), R.ColorBySpeed((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), max_speed=2.0),
             R.ScaleBySpeed(min_scale=0.5, max_scale=2.0, max_speed=2.0)]
    sim = scene(rules, vel=vel)
    sim.step()
    running = vel + torch.tensor([0.0, 10.0 * DT], dtype=F64)
    t = (running.norm(dim=-1) / 2.0).clamp(0, 1)
    torch.testing.assert_close(sim.state.channels["color"][0, :, 0], t)
    torch.testing.assert_close(sim.state.channels["scale"][0], mix(0.5, 2.0, t))


def test_fade_and_shrink_do_not_compound():
    rules = [R.Age(), R.FadeOut(2.0), R.ShrinkOut(2.0)]
    sim = scene(rules, age=torch.zeros(4, dtype=F64))
    for _ in range(5):
        sim.step()
    age = sim.state.age[0]
    # alpha = 1 - age/T from the age (rdpe multiplies the RGB by it every frame: Π (1 - age_k/T))
    torch.testing.assert_close(sim.state.channels["color"][0, :, 3], (1 - age / 2.0).clamp(0, 1))
    torch.testing.assert_close(sim.state.channels["scale"][0], (1 - age / 2.0).clamp(0, 1))
    assert sim.state.channels["color"][0, :, :3].eq(1.0).all()


def test_looks_rules_declare_their_channels_and_the_scene_may_override_them():
    sim = rt.Simulation(4, [R.Age(), R.FadeOut(1.0), R.OnCondition(lambda ctx: ctx.state.age > 1, R.Grow())])
    assert sim.state.channels["color"].shape == (1, 4, 4) and sim.state.channels["color"].eq(1.0).all()
    assert sim.state.channels["scale"].shape == (1, 4)  # declared through the event's inner rule
    own = rt.Simulation(4, [R.Age(), R.ShrinkOut(1.0)], channels={"scale": rt.Channel("float", 0, default=0.5)})
    assert own.state.channels["scale"].eq(0.5).all()


def test_conflicting_channel_declarations_are_an_error():
    @dataclasses.dataclass(frozen=True, eq=False)
    class Odd(R.Gravity):
        def declared_channels(self):
            return {"scale": rt.Channel("int", 0)}

    with pytest.raises(ValueError, match="declares the channel 'scale'"):
        rt.Simulation(4, [R.ShrinkOut(1.0), Odd()])


def test_missing_channel_errors_say_how_to_declare_it():
    @dataclasses.dataclass(frozen=True, eq=False)
    class Hidden(R.FadeOut):  # a look that does not declare its channel
        def declared_channels(self):
            return {}

    with pytest.raises(ValueError, match="Hidden: the scene has no 'color' channel; declare it"):
        rt.Simulation(4, [R.Age(), Hidden(1.0)])
    with pytest.raises(ValueError, match="ColorOverLife.start: expected an RGB or RGBA color"):
        rt.Simulation(4, [R.ColorOverLife((1.0, 0.0), (0.0, 0.0, 0.0))], channels={"color": looks.COLOR})


def test_a_scene_without_looks_allocates_none():
    sim = rt.Simulation(10, [R.Gravity(), R.Drag()])
    assert "color" not in sim.state.channels and "scale" not in sim.state.channels
    assert looks.channels_for([R.Gravity()]) == {}
    assert set(looks.channels_for([R.FadeOut(1.0), R.Grow()])) == {"color", "scale"}


def _pixel(image, sim, i, renderer):
    pix, _, _ = renderer.project(sim.state.pos[0, i])
    col, row = pix.round().long().tolist()
    return image[row, col].tolist()


def test_rendered_frames_show_the_color_changing_with_age():
    rules = [R.Age(), R.ColorOverLife((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), duration=1.0)]
    sim = scene(rules, age=torch.zeros(4, dtype=F64), n=4)
    renderer = Renderer.for_scene(sim, size=(64, 64), radius=2.0, box_color=None)
    assert renderer.color_by == "color"
    sim.step()  # age 0.1: nearly red (the channel starts white)
    first = renderer(sim.state)[0]
    sim.run(12)  # ages past the duration: fully blue
    last = renderer(sim.state)[0]
    r0, _, b0 = _pixel(first, sim, 1, renderer)
    r1, _, b1 = _pixel(last, sim, 1, renderer)
    assert r0 > 200 and b0 < 50  # red
    assert b1 > 200 and r1 < 50  # ends blue


def test_rendered_alpha_fades_toward_the_background_and_scale_zero_hides():
    rules = [R.Age(), R.FadeOut(1.0)]
    sim = scene(rules, age=torch.tensor([0.0, 0.3, 0.6, 2.0], dtype=F64))
    sim.step()
    renderer = Renderer.for_scene(sim, size=(64, 64), radius=2.0, box_color=None)
    img = renderer(sim.state)[0]
    bright = [sum(_pixel(img, sim, i, renderer)) for i in range(4)]
    assert bright[0] > bright[1] > bright[2] > bright[3]
    assert _pixel(img, sim, 3, renderer) == list(renderer.background)  # alpha 0: background
    shrink = scene([R.Age(), R.ShrinkOut(1.0)], age=torch.tensor([0.0, 0.0, 5.0, 5.0], dtype=F64))
    shrink.step()
    r2 = Renderer.for_scene(shrink, size=(64, 64), radius=2.0, box_color=None, color_by=None)
    img = r2(shrink.state)[0]
    assert _pixel(img, shrink, 0, r2) != list(r2.background)
    assert _pixel(img, shrink, 3, r2) == list(r2.background)  # scale 0: not drawn


def test_scale_enlarges_the_disc():
    grow = scene([R.Grow(rate=10.0, min=0.0, max=3.0)], n=1)
    r = Renderer.for_scene(grow, size=(64, 64), radius=2.0, box_color=None, color_by=None)
    before = (r(grow.state)[0] != torch.tensor(r.background, dtype=torch.uint8)).any(-1).sum().item()
    grow.step()  # scale 1 -> 2
    after = (r(grow.state)[0] != torch.tensor(r.background, dtype=torch.uint8)).any(-1).sum().item()
    assert after > 2.5 * before
