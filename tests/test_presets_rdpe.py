"""The rdpe example presets, the soft bodies and the lifecycle presets: each runs at small size,
renders, is bitwise reproducible for a seed, and does what its scene is about."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch.presets import EXAMPLE_PRESETS, PRESETS
from rdpe_torch.render import Renderer

NEW = [p.name for p in EXAMPLE_PRESETS]
SMALL = {"mycelial_network": 150, "cloth": 64, "rope": 20, "soft_body": 17}


def small(name, **kw):
    return rt.make(name, SMALL.get(name, 150), **kw)


@pytest.mark.parametrize("name", NEW)
def test_preset_runs_renders_and_repeats_bitwise(name):
    a, b = small(name, seed=3, num_worlds=2), small(name, seed=3, num_worlds=2)
    a.run(4)
    b.run(4)
    for key, value in a.state.tensors().items():
        assert torch.equal(value, b.state.tensors()[key]), key
    assert torch.isfinite(a.state.pos).all()
    image = Renderer.for_scene(a, size=(32, 32))(a.state)
    assert image.shape == (2, 32, 32, 3) and image.dtype == torch.uint8


def test_at_least_25_presets_reproduce_rdpe_examples():
    examples = {p.example for p in PRESETS.values() if p.example}
    assert len(examples) >= 25, sorted(examples)


def test_agent_demo_agents_change_state():
    sim = small("agent_demo", seed=1)
    seen = set()
    for _ in range(30):
        sim.run(10)
        seen |= set(sim.state.channels["state"].unique().tolist())
    assert {0, 1} <= seen  # wandering creatures start chasing the food


def test_crystal_growth_grows():
    sim = rt.make("crystal_growth", 300, seed=2)
    pos = sim.state.pos.clone()  # move 40 free particles next to the seeds: crystals grow from there
    pos[0, 5:45] = pos[0, torch.arange(40) % 5] + 0.01 * torch.randn(40, 3, generator=torch.Generator().manual_seed(0))
    sim.set_state(sim.state.replace(pos=pos))
    start = int(sim.state.channels["is_crystal"].sum())
    sim.run(20)
    grown = int(sim.state.channels["is_crystal"].sum())
    assert grown > start + 5
    frozen = sim.state.channels["is_crystal"][0] == 1
    assert sim.state.vel[0, frozen].abs().max() == 0
    assert (sim.state.channels["crystallize_time"][0, frozen][5:] > 0).any()


def test_inbox_spreads_energy_from_the_hot_particles():
    sim = rt.make("inbox", 500, seed=1)
    hot0 = int((sim.state.channels["energy"] > 0.01).sum())
    sim.run(20)
    assert int((sim.state.channels["energy"] > 0.01).sum()) > hot0


def test_rope_hangs_from_its_pinned_end_and_rain_splashes():
    sim = rt.make("rope", 20)
    top = sim.state.pos[0, 0].clone()
    sim.run(200)
    assert torch.equal(sim.state.pos[0, 0], top)
    assert sim.state.pos[0, -1, 1] < top[1] - 0.3  # the free end fell
    rain = rt.make("rain", 400, dim=2, seed=1)
    rain.run(90)
    assert (rain.state.type[0][rain.state.alive[0]] == 1).any()  # splashes (sub-emitter children)


def test_cli_runs_a_new_preset_and_renders(tmp_path):
    out = tmp_path / "agents.gif"
    done = subprocess.run([sys.executable, "-m", "rdpe_torch", "run", "agent_demo", "--n", "100", "--steps", "4",
                           "--every", "2", "--size", "48", "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert out.exists() and out.stat().st_size > 0
