"""The offline renderer's trails, bond lines and legend, and multi-agent frames (agents in
palette colours, goals in their agent's colour)."""

from __future__ import annotations

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.render import TYPE_PALETTE, Renderer


def _two_bonded(bonded: bool):
    sim = rt.Simulation(2, [R.BondSprings(stiffness=0.0)], dim=2, bounds=1.0,
                        channels={"bonds": rt.Channel("int", 1, default=-1)})
    pos = torch.tensor([[[-0.5, 0.0], [0.5, 0.0]]])
    bonds = torch.tensor([[[1], [0]]] if bonded else [[[-1], [-1]]]).to(sim.state.get("bonds").dtype)
    sim.set_state(sim.state.replace(pos=pos, vel=torch.zeros_like(pos)).with_channel("bonds", bonds))
    return sim


def test_bond_lines_join_bonded_particles_only():
    lit = {}
    for bonded in (True, False):
        sim = _two_bonded(bonded)
        r = Renderer.for_scene(sim, size=(64, 64), color_by=None, color=(250, 250, 250), box_color=None)
        image = r(sim.state)[0]
        lit[bonded] = int((image[32, 20:44].max(-1).values > 200).sum())  # the row between the two
    assert lit[True] >= 22 and lit[False] == 0, lit


def test_trails_follow_a_moving_particle_and_fade():
    sim = rt.Simulation(1, [], dim=2, bounds=1.0)
    r = Renderer.for_scene(sim, size=(64, 64), color_by=None, color=(250, 250, 250), box_color=None, trails=6)
    plain = Renderer.for_scene(sim, size=(64, 64), color_by=None, color=(250, 250, 250), box_color=None)
    for x in (-0.6, -0.4, -0.2, 0.0, 0.2):
        state = sim.state.replace(pos=torch.tensor([[[x, 0.0]]]))
        image, without = r(state)[0], plain(state)[0]
    row = image[32].max(-1).values.float()
    assert (row[15:36] > 20).all()  # the path behind the particle (from x = -0.6, column 14) is drawn
    assert row[16] < row[30]  # older parts are dimmer
    assert int((without[32].max(-1).values > 20).sum()) <= 6  # no trail without trails=
    r.reset_trails()
    assert int((r(state)[0][32].max(-1).values > 20).sum()) <= 6


def test_legend_draws_type_swatches():
    sim = rt.make("particle_life", 60)
    image = Renderer.for_scene(sim, size=(96, 96), legend=True)(sim.state)[0]
    for t in range(6):
        assert torch.equal(image[4 + 9 * t + 3, 7], TYPE_PALETTE[t]), t
    bare = Renderer.for_scene(sim, size=(96, 96))(sim.state)[0]
    assert not torch.equal(image[:60, :30], bare[:60, :30])


def test_multi_agent_frames_draw_agents_in_palette_colours_and_goals_to_match():
    import rdpe_envs  # noqa: PLC0415

    core = rdpe_envs.EnvCore(rdpe_envs.AGENT_TASKS["MultiNavigation"](), 1, seed=0)
    frame = core.render(size=160)[0]
    for a in range(core.task.num_agents):
        color = TYPE_PALETTE[a % 10]
        hits = int((frame == color).all(-1).sum())
        assert hits >= 12, (a, hits)  # the agent's disc (radius 2.5 px) and its goal ring
    shapes = core.task.shapes(core.sim, core.task_state)
    assert [s.color for s in shapes] == [tuple(int(c) for c in TYPE_PALETTE[a]) for a in range(len(shapes))]


def test_additive_blend_sums_overlapping_particles_and_clips():
    from rdpe_torch import ParticleState  # noqa: PLC0415

    def image(points, blend):
        pos = torch.tensor(points, dtype=torch.float32)[None]
        state = ParticleState(pos, torch.zeros_like(pos))
        r = Renderer((-1, -1), (1, 1), size=(32, 32), radius=2.0, color_by=None, color=(100, 60, 200),
                     background=(10, 10, 10), box_color=None, blend=blend)
        return r(state)[0].to(torch.int32)

    one = image([[0.0, 0.0]], "additive")
    two = image([[0.0, 0.0], [0.0, 0.0]], "additive")
    four = image([[0.0, 0.0]] * 4, "additive")
    center = (16, 16)
    assert one[center].tolist() == [110, 70, 210]  # the background plus one colour
    assert two[center].tolist() == [210, 130, 255]  # plus two, blue clipped at 255
    assert four[center].tolist() == [255, 250, 255]
    assert (two >= one).all() and int((two > one).any(-1).sum()) >= 9  # the whole overlap is brighter
    opaque = image([[0.0, 0.0], [0.0, 0.0]], "opaque")
    assert opaque[center].tolist() == [100, 60, 200]  # the z-buffer: one colour wins
    with pytest.raises(ValueError, match="blend"):
        Renderer((-1, -1), (1, 1), blend="screen")


def test_colormap_table_is_within_one_step_of_the_colormap():
    from rdpe_torch.render import colormap, colormap_table  # noqa: PLC0415

    x = torch.rand(5000, generator=torch.Generator().manual_seed(0)) * 1.2 - 0.1
    assert int((colormap_table(x).int() - colormap(x).int()).abs().max()) <= 3
    assert torch.equal(colormap_table(torch.tensor([0.0, 1.0])), colormap(torch.tensor([0.0, 1.0])))
    assert colormap_table(torch.tensor([float("nan")])).tolist() == [[68, 1, 84]]
