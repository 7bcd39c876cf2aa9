"""Springs and bonds against rdpe's bond law (``rules.rs`` 4987-5165) written per bond in float64,
energy drift with Verlet, bond creation (mutual, symmetric, overflow reported) and breaking."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rule_scenes import channel_scene

F64 = torch.float64
DT = 0.01
gen = torch.Generator().manual_seed(5)


def rdpe_bond_accel(x, v, bonds, rest, k, c, max_stretch=None):
    """rdpe's BondSprings per particle and bond field (its WGSL, line by line)."""
    n = x.shape[0]
    out = torch.zeros_like(x)
    for i in range(n):
        force = torch.zeros(x.shape[1], dtype=F64)
        for slot, j in enumerate(bonds[i].tolist()):
            if j < 0:
                continue
            L = rest if not isinstance(rest, torch.Tensor) else float(rest[i, slot])
            delta = x[j] - x[i]
            dist = float(delta.norm())
            if dist > 0.0001:
                u = delta / dist
                stretch = dist - L
                if max_stretch is not None and dist / L > max_stretch:
                    stretch += (dist / L - max_stretch) * L * 10.0
                force += u * stretch * k
                force += u * float(((v[j] - v[i]) * u).sum()) * c
        out[i] = force
    return out


@pytest.mark.parametrize("max_stretch", [None, 1.2])
def test_bond_springs_match_rdpe_law(max_stretch):
    n = 8
    x = torch.rand(n, 2, generator=gen, dtype=F64) * 0.3
    v = torch.randn(n, 2, generator=gen, dtype=F64) * 0.2
    bonds = R.chain_bonds(n, 4)
    bonds = torch.cat([bonds, torch.tensor([[5], [-1], [-1], [-1], [-1], [0], [-1], [-1]], dtype=torch.int32)], 1)
    rule = R.BondSprings(stiffness=40.0, damping=1.5, rest_length=0.08, max_stretch=max_stretch)
    sim = channel_scene([rule], x, v, channels={"bonds": rt.Channel("int", 3, default=-1)}, values={"bonds": bonds}, dt=DT)
    sim.step()
    ref = rdpe_bond_accel(x, v, bonds, 0.08, 40.0, 1.5, max_stretch)
    torch.testing.assert_close((sim.state.vel[0] - v) / DT, ref)


def test_bond_rest_channel_and_chain_and_radial_match_rdpe():
    n = 7
    x = torch.rand(n, 3, generator=gen, dtype=F64) * 0.4
    v = torch.randn(n, 3, generator=gen, dtype=F64) * 0.1
    bonds = R.chain_bonds(n)
    rest = torch.rand(n, 2, generator=gen, dtype=F64) * 0.1 + 0.05
    rule = R.BondSprings(stiffness=30.0, damping=0.5, rest="rest")
    chans = {"bonds": rt.Channel("int", 2, default=-1), "rest": 2}
    sim = channel_scene([rule], x, v, channels=chans, values={"bonds": bonds, "rest": rest}, dt=DT)
    sim.step()
    torch.testing.assert_close((sim.state.vel[0] - v) / DT, rdpe_bond_accel(x, v, bonds, rest, 30.0, 0.5))
    # ChainSprings: index - 1 and index + 1, one chain through the pool
    sim = channel_scene([R.ChainSprings(stiffness=30.0, damping=0.5, rest_length=0.1)], x, v, dt=DT)
    sim.step()
    torch.testing.assert_close((sim.state.vel[0] - v) / DT, rdpe_bond_accel(x, v, bonds, 0.1, 30.0, 0.5))
    # RadialSprings: ring slots to the hub (slot 0) and to their ring neighbors; the hub feels nothing
    sim = channel_scene([R.RadialSprings(hub_stiffness=20.0, ring_stiffness=35.0, damping=0.3, hub_length=0.2,
                                         ring_length=0.07)], x, v, dt=DT)
    sim.step()
    ref = torch.zeros_like(x)
    ring = n - 1
    for i in range(1, n):
        hub = rdpe_bond_accel(x, v, torch.tensor([[0]] * n), 0.2, 20.0, 0.3)[i]
        prev, nxt = (i - 1 + ring - 1) % ring + 1, (i - 1 + 1) % ring + 1
        ring_part = rdpe_bond_accel(x, v, torch.tensor([[prev, nxt]] * n), 0.07, 35.0, 0.3)[i]
        ref[i] = hub + ring_part
    torch.testing.assert_close((sim.state.vel[0] - v) / DT, ref)


def test_bonds_to_dead_partners_and_short_bonds_act_not():
    x = torch.tensor([[0.0, 0.0], [0.5, 0.0], [0.00005, 0.0]], dtype=F64)
    bonds = torch.tensor([[1, 2], [0, -1], [0, -1]], dtype=torch.int32)
    sim = channel_scene([R.BondSprings(stiffness=10.0, rest_length=0.1)], x, alive=[True, False, True],
                        channels={"bonds": rt.Channel("int", 2, default=-1)}, values={"bonds": bonds}, dt=DT)
    sim.step()
    assert sim.state.vel[0].abs().max() == 0  # partner 1 dead, partner 2 within 1e-4


@pytest.mark.parametrize("scene", ["chain", "grid", "radial"])
def test_undamped_springs_conserve_energy_with_verlet(scene):
    n = 16
    if scene == "radial":
        angle = torch.arange(n - 1, dtype=F64) * 2 * math.pi / (n - 1)
        x = torch.cat([torch.zeros(1, 2, dtype=F64), torch.stack([torch.cos(angle), torch.sin(angle)], -1) * 0.3])
        rules = [R.RadialSprings(hub_stiffness=50.0, ring_stiffness=80.0, hub_length=0.3, ring_length=0.12, hub_reaction=True)]
        chans, values = {}, {}
    else:
        bonds = R.chain_bonds(n) if scene == "chain" else R.grid_bonds(4, 4, diagonal=True)
        if scene == "chain":
            x = torch.stack([torch.arange(n, dtype=F64) * 0.1, torch.zeros(n, dtype=F64)], -1)
        else:
            r, c = torch.arange(n) // 4, torch.arange(n) % 4
            x = torch.stack([c.to(F64) * 0.1, r.to(F64) * 0.1], -1)
        rest = R.bond_lengths(x, bonds)
        rules = [R.BondSprings(stiffness=80.0, rest="rest", max_stretch=1.3)]
        chans = {"bonds": rt.Channel("int", bonds.shape[1], default=-1), "rest": bonds.shape[1]}
        values = {"bonds": bonds, "rest": rest}
    x = x + torch.randn(x.shape, generator=gen, dtype=F64) * 0.02
    v = torch.randn(x.shape, generator=gen, dtype=F64) * 0.1
    assert rules[0].conservative
    drift = {}
    for integrator in ("verlet", "euler"):
        sim = channel_scene(rules, x, v, channels=chans, values=values, dt=0.002, integrator=integrator, bounds=5.0)
        e0 = float(sim.energy()["total"])
        worst = 0.0
        for _ in range(4):
            sim.run(150)
            worst = max(worst, abs(float(sim.energy()["total"]) - e0))
        drift[integrator] = worst / e0
    print(scene, drift)
    assert drift["verlet"] < 2e-3, drift
    assert drift["euler"] > drift["verlet"], drift


def test_bond_creation_is_mutual_symmetric_and_reports_overflow():
    n = 60
    sim = rt.Simulation(n, [R.Bond(radius=0.12, rest="rest")], dim=2, bounds=0.4, seed=4, dtype=F64,
                        channels={"bonds": rt.Channel("int", 2, default=-1), "rest": 2})
    x = sim.state.pos[0]
    sim.step()
    b, rest = sim.state.channels["bonds"][0], sim.state.channels["rest"][0]
    made = 0
    for i in range(n):
        for slot, j in enumerate(b[i].tolist()):
            if j < 0:
                continue
            made += 1
            assert i in b[j].tolist()  # symmetric
            assert float((x[i] - x[j]).norm()) < 0.12
            assert rest[i, slot].item() == pytest.approx(float((x[i] - x[j]).norm()))
    assert made > 0 and made % 2 == 0
    # more candidates than the 2 slots: the shortfall is reported, not silently dropped
    d = (x[:, None] - x[None]).norm(dim=-1)
    candidates = ((d < 0.12) & ~torch.eye(n, dtype=torch.bool)).sum(1)
    assert (candidates > 2).any()
    over = float(sim.diagnostics["rules[0].bonds_over_capacity"][0])
    assert over == float((candidates - 2).clamp(min=0).sum())
    assert float(sim.diagnostics["rules[0].bonds_made"][0]) == made / 2
    before = b.clone()
    sim.step()  # nothing changes: no free slot pairs remain or the same pairs are already bonded
    assert (sim.state.channels["bonds"][0] >= 0).sum() >= (before >= 0).sum()


def test_bond_creation_picks_the_nearest_mutually():
    # 0 and 1 are each other's nearest; 2 is farther from 1; each has one slot
    x = torch.tensor([[0.0, 0.0], [0.05, 0.0], [0.12, 0.0]], dtype=F64)
    sim = channel_scene([R.Bond(radius=0.2)], x, channels={"bonds": rt.Channel("int", 1, default=-1)}, dt=DT)
    sim.step()
    assert sim.state.channels["bonds"][0].reshape(-1).tolist() == [1, 0, -1]


def test_bonds_break_beyond_the_stretch_ratio():
    x = torch.tensor([[0.0, 0.0], [0.1, 0.0], [0.3, 0.0]], dtype=F64)
    bonds = torch.tensor([[1], [0], [-1]], dtype=torch.int32)
    bonds = torch.tensor([[1, -1], [0, 2], [1, -1]], dtype=torch.int32)
    rule = R.BondSprings(stiffness=10.0, rest_length=0.1, break_stretch=1.5)
    sim = channel_scene([rule], x, channels={"bonds": rt.Channel("int", 2, default=-1)}, values={"bonds": bonds}, dt=DT)
    sim.step()
    assert sim.state.channels["bonds"][0].tolist() == [[1, -1], [0, -1], [-1, -1]]  # 0.2 > 1.5 * 0.1 breaks
    assert float(sim.diagnostics["rules[0].bonds_broken"][0]) == 1.0
    assert not rule.conservative  # breaking makes it a velocity-stage rule


def test_errors_name_rule_and_parameter():
    with pytest.raises(ValueError, match="BondSprings.bonds: 'bonds' must have K components"):
        rt.Simulation(4, [R.BondSprings()], channels={"bonds": rt.Channel("int")})
    with pytest.raises(ValueError, match="BondSprings.bonds: channel 'bonds' is float"):
        rt.Simulation(4, [R.BondSprings()], channels={"bonds": 2})
    with pytest.raises(ValueError, match="RadialSprings: needs a hub and a ring"):
        rt.Simulation(3, [R.RadialSprings()])
