"""Neighbor rules that write channels, against float64 all-pairs references written from rdpe's
per-neighbor and post-loop code (``rules.rs`` 6301-6380 and 6469-6530; inbox: simulation.rs
1349-1377), one step of small scenes, plus empty neighborhoods, dead particles, int/bool channels,
and the backends (padded lists, and the generated kernel's tracing) on the catalog case."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rdpe_torch.pairwise.backends import FusedBackend
from rdpe_torch.pairwise.check import compare_sums
from rule_catalog import catalog_scene
from rule_scenes import channel_scene
from scene_helpers import Dense

F64 = torch.float64
DT = 0.05
gen = torch.Generator().manual_seed(11)


def cloud(n=30, side=0.4, dim=2):
    return torch.rand(n, dim, generator=gen, dtype=F64) * side


def falloff(kind, d, r):
    if kind is None:
        return torch.ones_like(d)
    return {"linear": 1 - d / r, "inverse": 1 / (d + 0.01), "inverse_square": 1 / (d * d + 1e-4),
            "smooth": 1 - (d / r).clamp(0, 1) ** 2 * (3 - 2 * (d / r).clamp(0, 1))}[kind]


def step(rules, pos, values, channels=None, **kw):
    specs = {k: 0 for k in values}
    specs.update(channels or {})
    sim = channel_scene(rules, pos, channels=specs, values=values, dt=DT, **kw)
    sim.step()
    return sim


# ----------------------------------------------------------------------------- Diffuse
def test_diffuse_against_rdpe_mean_blend():
    pos, f = cloud(), torch.rand(30, generator=gen, dtype=F64)
    sim = step([R.Diffuse("f", rate=4.0, radius=0.1)], pos, {"f": f})
    g = Dense(pos, torch.zeros_like(pos), 0.1)
    count = g.mask.sum(1).to(F64)
    mean = g.sum(f[None, :].expand(30, 30)) / count.clamp(min=1)
    ref = torch.where(count > 0, f * (1 - 4.0 * DT) + mean * 4.0 * DT, f)  # mix(f, mean, rate dt)
    assert (count == 0).any() and (count > 0).any()  # both cases occur
    torch.testing.assert_close(sim.state.channels["f"][0], ref)


# ----------------------------------------------------------------------------- Accumulate
@pytest.mark.parametrize("op,fall", [("sum", None), ("sum", "linear"), ("average", "smooth"), ("average", None),
                                     ("max", "inverse"), ("min", None), ("max", None)])
def test_accumulate_operations(op, fall):
    pos = cloud(side=0.9)
    src = torch.rand(30, generator=gen, dtype=F64) - 0.7  # mostly negative: rdpe's 0-start bug would show
    tgt = torch.full((30,), 5.0, dtype=F64)
    sim = step([R.Accumulate("s", "t", radius=0.1, operation=op, falloff=fall)], pos, {"s": src, "t": tgt})
    g = Dense(pos, torch.zeros_like(pos), 0.1)
    w = falloff(fall, g.d, 0.1)
    vals = src[None, :] * w
    has = g.mask.any(1)
    if op == "sum":
        ref = g.sum(vals)
    elif op == "average":
        wsum = g.sum(w)
        ref = torch.where(wsum > 0, g.sum(vals) / torch.where(wsum > 0, wsum, 1.0), tgt)
    elif op == "max":
        ref = torch.where(has, torch.where(g.mask, vals, -math.inf).amax(1), 0.0)
    else:
        ref = torch.where(has, torch.where(g.mask, vals, math.inf).amin(1), 0.0)
    assert has.any() and not has.all()
    torch.testing.assert_close(sim.state.channels["t"][0], ref)
    if op == "max":
        assert (ref[has] < 0).any()  # true maxima below 0 (rdpe floors them at 0)


def test_accumulate_an_int_channel():
    pos = cloud(20)
    s = torch.randint(0, 5, (20,), generator=gen).to(torch.int32)
    specs = {"s": rt.Channel("int"), "t": 0}
    sim = channel_scene([R.Accumulate("s", "t", radius=0.12)], pos, channels=specs, values={"s": s}, dt=DT)
    sim.step()
    g = Dense(pos, torch.zeros_like(pos), 0.12)
    torch.testing.assert_close(sim.state.channels["t"][0], g.sum(s.to(F64)[None, :].expand(20, 20)))


# ----------------------------------------------------------------------------- Signal
@pytest.mark.parametrize("fall", [None, "inverse_square"])
def test_signal_averages_what_a_particle_hears(fall):
    pos = cloud()
    src, tgt = torch.rand(30, generator=gen, dtype=F64), torch.rand(30, generator=gen, dtype=F64)
    sim = step([R.Signal("s", "t", radius=0.1, strength=1.5, falloff=fall)], pos, {"s": src, "t": tgt})
    g = Dense(pos, torch.zeros_like(pos), 0.1)
    count = g.mask.sum(1).to(F64)
    heard = g.sum(src[None, :] * falloff(fall, g.d, 0.1) * 1.5)
    ref = torch.where(count > 0, tgt + heard / count.clamp(min=1), tgt)
    torch.testing.assert_close(sim.state.channels["t"][0], ref)


# ----------------------------------------------------------------------------- Absorb
def test_absorb_nearest_absorber_takes_each_particle_once():
    # absorbers (type 0) at x = 0 and 1; food (type 1) between them; a tie at x = 0.5
    pos = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.2, 0.0], [0.5, 0.0], [0.9, 0.0], [3.0, 0.0], [0.0, 0.3]], dtype=F64)
    types = [0, 0, 1, 1, 1, 1, 0]  # the last, an absorber near absorber 0, is not absorbed by it
    mass = torch.tensor([1.0, 1.0, 0.1, 0.2, 0.4, 0.8, 2.0], dtype=F64)
    sim = step([R.Absorb(target_type=1, radius=0.6, source="m", target="m")], pos, {"m": mass}, types=types, num_types=2)
    m, alive = sim.state.channels["m"][0], sim.state.alive[0]
    assert alive.tolist() == [True, True, False, False, False, True, True]  # the far one survives
    # 0.2 and the tie at 0.5 go to absorber 0 (nearest; ties to the smallest index), 0.9 to absorber 1
    assert m[:2].tolist() == pytest.approx([1.0 + 0.1 + 0.2, 1.0 + 0.4]) and m[6].item() == 2.0
    total_alive = m[alive].sum().item()
    assert total_alive == pytest.approx(mass.sum().item())  # conserved
    assert sim.diagnostics["rules[0].absorbed"].tolist() == [3.0]
    sim.step()  # nothing is absorbed twice
    assert m[:2].tolist() == sim.state.channels["m"][0, :2].tolist()


# ----------------------------------------------------------------------------- contacts
def test_on_collision_event_with_a_pair_predicate():
    # crystal_growth: a free particle touching a crystal becomes one (1e-4 < d < R)
    pos = torch.tensor([[0.0, 0.0], [0.02, 0.0], [0.5, 0.0], [0.52, 0.0], [0.0, 0.5], [0.0, 0.50005]], dtype=F64)
    crystal = torch.tensor([True, False, False, False, True, False])
    rule = R.OnCollision(radius=0.025, where=lambda p: p.other("c") & ~p.own("c"),
                         action=[R.Set("c", True), R.Set("vel", (0.0, 0.0))])
    vel = torch.ones_like(pos)
    sim = channel_scene([rule], pos, vel, channels={"c": rt.Channel("bool")}, values={"c": crystal}, dt=DT)
    sim.step()
    # particle 5 is within 1e-4 of its crystal: rdpe's contact test excludes it
    assert sim.state.channels["c"][0].tolist() == [True, True, False, False, True, False]
    assert sim.state.vel[0, 1].tolist() == [0.0, 0.0] and sim.state.vel[0, 2].tolist() == [1.0, 1.0]


def test_on_collision_response_sees_rdpe_overlap_and_relative_velocity():
    pos = torch.tensor([[0.0, 0.0], [0.03, 0.0]], dtype=F64)
    vel = torch.tensor([[1.0, 0.0], [-1.0, 0.0]], dtype=F64)
    seen = {}

    def response(c):
        seen["overlap"] = c.overlap[c.mask]
        seen["rel_vel"] = c.rel_vel[c.mask]
        return c.normal * (c.overlap * c.rel_vel)[..., None]  # per-contact accelerations

    sim = channel_scene([R.OnCollision(radius=0.05, response=response)], pos, vel, dt=DT)
    sim.step()
    assert seen["overlap"].tolist() == pytest.approx([0.02, 0.02])
    assert seen["rel_vel"].tolist() == pytest.approx([2.0, 2.0])  # approaching: positive, as rdpe's
    # normal points away from the neighbor: particle 0 is pushed to -x
    assert sim.state.vel[0, 0, 0].item() == pytest.approx(1.0 - 0.02 * 2.0 * DT)


def test_on_collision_dynamic_params_change_between_steps():
    pos = torch.tensor([[0.0, 0.0], [0.03, 0.0]], dtype=F64)
    rule = R.OnCollisionDynamic(radius=0.05, params={"k": torch.tensor([1.0], dtype=F64)},
                                response=lambda c: c.normal * c.params["k"].reshape(-1, 1, 1, 1))
    sim = channel_scene([rule], pos, dt=DT)
    sim.set_params(0, params={"k": torch.tensor([4.0], dtype=F64)})
    sim.step()
    assert sim.state.vel[0, 0, 0].item() == pytest.approx(-4.0 * DT)


def test_dla_sticks_on_contact_and_walks_otherwise():
    pos = torch.tensor([[0.0, 0.0], [0.04, 0.0], [0.5, 0.5], [0.06, 0.0]], dtype=F64)
    vel = torch.ones_like(pos)
    sim = channel_scene([R.DLA(seed_type=0, mobile_type=1, stick_radius=0.05, diffusion_strength=2.0)], pos, vel,
                        types=[0, 1, 1, 1], num_types=2, dt=DT)
    sim.step()
    assert sim.state.type[0].tolist() == [0, 0, 1, 1]  # 0.06 is beyond the stick radius
    assert sim.state.vel[0, 1].tolist() == [0.0, 0.0]
    kick = (sim.state.vel[0, 2:] - 1.0) / DT
    assert (kick.abs() <= 2.0).all() and (kick != 0).all()  # U(-1, 1) * strength, once per step
    assert sim.state.vel[0, 0].tolist() == [1.0, 1.0]  # seeds are not moved by DLA


# ----------------------------------------------------------------------------- inbox
def test_send_and_receive_next_step():
    pos = torch.tensor([[0.0, 0.0], [0.05, 0.0], [0.09, 0.0], [1.0, 0.0]], dtype=F64)
    energy = torch.tensor([1.0, 0.0, 0.5, 1.0], dtype=F64)
    message = lambda p: p.other("energy") * 0.02 * (1 - p.dist / 0.1)  # noqa: E731  (inbox.rs)
    rules = [R.Send("inbox", message, radius=0.1, where=lambda p: p.dist > 1e-3), R.Receive("inbox", "energy", keep=0.96)]
    sim = channel_scene(rules, pos, channels={"energy": 0, "inbox": 0}, values={"energy": energy}, dt=DT)
    sim.step()
    g = Dense(pos, torch.zeros_like(pos), 0.1)
    sent = g.sum(energy[None, :] * 0.02 * (1 - g.d / 0.1))
    torch.testing.assert_close(sim.state.channels["inbox"][0], sent)
    torch.testing.assert_close(sim.state.channels["energy"][0], energy * 0.96)  # the inbox was empty at the start
    e1 = energy * 0.96
    sim.step()
    torch.testing.assert_close(sim.state.channels["energy"][0], e1 * 0.96 + sent)  # last step's messages


def test_two_sends_add_up_and_components():
    pos = torch.tensor([[0.0, 0.0], [0.05, 0.0]], dtype=F64)
    rules = [R.Send("box", lambda p: p.other("e") * 1.0, radius=0.1, component=0),
             R.Send("box", lambda p: p.other("e") * 10.0, radius=0.1, component=0),
             R.Send("box", lambda p: p.dist * 1.0, radius=0.1, component=2)]
    sim = channel_scene(rules, pos, channels={"e": 0, "box": 3}, values={"e": torch.tensor([1.0, 2.0], dtype=F64)}, dt=DT)
    sim.step()
    sim.step()  # the inbox is rewritten each step, not accumulated
    assert sim.state.channels["box"][0].reshape(-1).tolist() == pytest.approx([22.0, 0.0, 0.05, 11.0, 0.0, 0.05])


def test_neighbor_custom_may_write_a_channel():
    pos = torch.tensor([[0.0, 0.0], [0.05, 0.0], [1.0, 0.0]], dtype=F64)

    def fn(p):
        p.ctx.set("n", p.count())

    sim = channel_scene([R.NeighborCustom(fn, radius=0.1, channels=("n",))], pos, channels={"n": 0}, dt=DT)
    sim.step()
    assert sim.state.channels["n"][0].tolist() == [1.0, 1.0, 0.0]


def test_dead_particles_neither_send_nor_change():
    pos = torch.tensor([[0.0, 0.0], [0.05, 0.0], [0.08, 0.0]], dtype=F64)
    f = torch.tensor([1.0, 0.0, 3.0], dtype=F64)
    sim = step([R.Diffuse("f", rate=10.0, radius=0.1)], pos, {"f": f}, alive=[True, True, False])
    assert sim.state.channels["f"][0].tolist() == pytest.approx([0.5, 0.5, 3.0])


# ----------------------------------------------------------------------------- backends
@pytest.mark.parametrize("dim,periodic,layout", [(2, True, "clustered"), (3, False, "uniform")])
def test_catalog_messages_on_padded_lists_and_the_kernel_tracer(dim, periodic, layout):
    sim = catalog_scene("messages", dim, periodic, layout, dtype=F64, neighbor_method="padded")
    errors = compare_sums(sim)
    assert errors and all(e.scale > 0 for e in errors)
    assert all(e.error < 1e-12 and e.found_mismatches == 0 for e in errors), errors
    _, unfused = FusedBackend(dim, torch.float32, channel_kinds=sim.scene.channel_kinds).split(sim.program.terms)
    assert not unfused  # every term of these rules traces into the generated kernel


def test_catalog_messages_bitwise_reproducible():
    a = catalog_scene("messages", 2, True, "clustered", dtype=torch.float32)
    b = catalog_scene("messages", 2, True, "clustered", dtype=torch.float32)
    a.run(3)
    b.run(3)
    for k, v in a.state.tensors().items():
        assert torch.equal(v, b.state.tensors()[k]), k
