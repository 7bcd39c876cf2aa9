"""The renderer draws particles where they are (checked by position), on any device, batched."""

from __future__ import annotations

import pytest
import torch

from rdpe_torch import ParticleState
from rdpe_torch.render import TYPE_PALETTE, Renderer, colormap, write_video


def state_2d(points, types=None, vel=None):
    pos = torch.tensor(points, dtype=torch.float32)[None]
    vel = torch.zeros_like(pos) if vel is None else torch.tensor(vel, dtype=torch.float32)[None]
    return ParticleState(pos, vel, type=None if types is None else torch.tensor([types]))


def test_particles_land_at_their_pixels_and_nowhere_else():
    r = Renderer((-1, -1), (1, 1), size=(64, 64), radius=1.0, color_by="type", box_color=None)
    state = state_2d([[0.0, 0.0], [0.5, -0.5], [-0.9, 0.9]], types=[0, 1, 2])
    image = r(state)
    assert image.shape == (1, 64, 64, 3) and image.dtype == torch.uint8
    pix, _, _ = r.project(state.pos[0])
    background = torch.tensor(r.background, dtype=torch.uint8)
    for k, (col, row) in enumerate(pix.round().long().tolist()):
        assert torch.equal(image[0, row, col], TYPE_PALETTE[k])
    # +x is to the right, +y is up
    assert pix[1, 0] > pix[0, 0] and pix[1, 1] > pix[0, 1]
    painted = (image[0] != background).any(-1)
    assert 3 <= int(painted.sum()) <= 3 * 5  # three discs of radius 1 (5 pixels each)


def test_nearer_particle_wins_in_3d_and_dead_ones_are_hidden():
    r = Renderer((-1, -1, -1), (1, 1, 1), size=(48, 48), radius=2.0, color_by="type", box_color=None,
                 azimuth=0.0, elevation=0.0, projection="orthographic")
    pos = torch.tensor([[[0.0, 0.0, -0.5], [0.0, 0.0, 0.5]]])
    state = ParticleState(pos, torch.zeros_like(pos), type=torch.tensor([[0, 1]]))
    center = r.project(pos[0])[0][0].round().long().tolist()
    image = r(state)
    _, depth, _ = r.project(pos[0])
    nearer = int(depth.argmax())
    assert torch.equal(image[0, center[1], center[0]], TYPE_PALETTE[nearer])
    hidden = state.replace(alive=torch.tensor([[nearer != 0, nearer != 1]]))  # the nearer one is dead
    assert torch.equal(r(hidden)[0, center[1], center[0]], TYPE_PALETTE[1 - nearer])


def test_batched_worlds_and_speed_colors():
    r = Renderer((0, 0), (1, 1), size=(32, 32), color_by="speed", value_range=(0.0, 1.0))
    pos = torch.rand(3, 20, 2)
    vel = torch.rand(3, 20, 2)
    images = r(ParticleState(pos, vel))
    assert images.shape == (3, 32, 32, 3)
    assert not torch.equal(images[0], images[1])
    assert torch.equal(r(ParticleState(pos, vel), [1])[0], images[1])
    assert torch.equal(colormap(torch.tensor([0.0, 1.0]))[0], torch.tensor([68, 1, 84], dtype=torch.uint8))


def test_bad_arguments():
    with pytest.raises(ValueError, match="size"):
        Renderer((0, 0), (1, 1), size=(2, 2))
    with pytest.raises(ValueError, match="upper"):
        Renderer((0, 0), (0, 1))
    with pytest.raises(ValueError, match="color_by"):
        Renderer((0, 0), (1, 1), color_by="energy")(state_2d([[0.5, 0.5]]))
    with pytest.raises(ValueError, match="path"):
        write_video("out.avi", [torch.zeros(8, 8, 3, dtype=torch.uint8)])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu():
    r = Renderer((0, 0, 0), (1, 1, 1), size=(64, 64))
    pos = torch.rand(2, 100, 3)
    s = ParticleState(pos, torch.rand_like(pos))
    assert torch.equal(r(s.to("cuda")).cpu(), r(s))
