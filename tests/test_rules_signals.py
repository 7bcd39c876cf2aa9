"""The scalar signal rules against rdpe's formulas (``rules.rs`` 5599-5900), written here in
float64 from the WGSL one rule at a time, one step of a small scene; with the edge cases
(values equal to thresholds, dead particles, int and bool channels, vector channels)."""

from __future__ import annotations

import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch import rules as R
from rule_scenes import channel_scene

F64 = torch.float64
DT = 0.1
gen = torch.Generator().manual_seed(7)


def mix(a, b, t):
    return a * (1 - t) + b * t


def run(rule, values, channels=None, alive=None, n=None, steps=1, pos=None, dt=DT):
    """Step ``rule`` once on channels ``values``; returns the new channels (world 0)."""
    first = next(iter(values.values()))
    n = first.shape[0] if n is None else n
    pos = torch.linspace(-0.9, 0.9, n, dtype=F64)[:, None].repeat(1, 3) if pos is None else pos
    specs = {name: 0 for name in values}
    specs.update(channels or {})
    sim = channel_scene([rule], pos, channels=specs, values=values, alive=alive, dt=dt)
    for _ in range(steps):
        sim.step()
    return {k: v[0] for k, v in sim.state.channels.items()}, sim


def rand(n=12, lo=-1.0, hi=1.0):
    return lo + (hi - lo) * torch.rand(n, generator=gen, dtype=F64)


# ----------------------------------------------------------------------------- one channel
def test_lerp_and_smooth():
    f = rand()
    out, _ = run(R.Lerp("f", target=0.5, rate=3.0), {"f": f})
    torch.testing.assert_close(out["f"], mix(f, 0.5, min(max(3.0 * DT, 0), 1)))
    out, _ = run(R.Lerp("f", target=0.5, rate=30.0), {"f": f})  # clamped at 1: lands on the target
    torch.testing.assert_close(out["f"], torch.full_like(f, 0.5))
    out, _ = run(R.Smooth("f", target=0.5, rate=30.0), {"f": f})  # unclamped: overshoots
    torch.testing.assert_close(out["f"], mix(f, 0.5, 30.0 * DT))
    g = rand()
    out, _ = run(R.Lerp("f", target="g", rate=2.0), {"f": f, "g": g})  # a channel as the target
    torch.testing.assert_close(out["f"], mix(f, g, 2.0 * DT))


def test_decay_tween_remap_clamp_quantize_modulo():
    f = rand()
    out, _ = run(R.Decay("f", rate=0.25), {"f": f})
    torch.testing.assert_close(out["f"], f * 0.25 ** DT)
    timer = torch.tensor([-1.0, 0.0, 0.5, 1.0, 2.0, 3.0], dtype=F64)
    out, _ = run(R.Tween("f", start=2.0, end=4.0, duration=2.0, timer="t"), {"f": torch.zeros(6, dtype=F64), "t": timer})
    torch.testing.assert_close(out["f"], mix(2.0, 4.0, (timer / 2.0).clamp(0, 1)))
    out, _ = run(R.Remap("f", in_min=-1.0, in_max=1.0, out_min=10.0, out_max=20.0), {"f": f})
    torch.testing.assert_close(out["f"], 10.0 + (f + 1.0) / 2.0 * 10.0)
    out, _ = run(R.Clamp("f", min=-0.2, max=0.3), {"f": f})
    torch.testing.assert_close(out["f"], f.clamp(-0.2, 0.3))
    q = torch.tensor([-0.25, -0.2, 0.0, 0.19, 0.2, 0.61], dtype=F64)
    out, _ = run(R.Quantize("f", step=0.2), {"f": q})
    torch.testing.assert_close(out["f"], torch.floor(q / 0.2) * 0.2)
    m = torch.tensor([-3.5, -1.0, 0.0, 1.0, 2.0, 7.25], dtype=F64)
    out, _ = run(R.Modulo("f", min=-1.0, max=2.0), {"f": m})
    ref = torch.tensor([-1.0 + math.fmod(math.fmod(x + 1.0, 3.0) + 3.0, 3.0) for x in m.tolist()], dtype=F64)
    torch.testing.assert_close(out["f"], ref)
    assert out["f"].min() >= -1.0 and out["f"].max() < 2.0  # [min, max): 2.0 wraps to -1.0


def test_noise_is_rdpe_formula_on_the_seeded_noise():
    from rdpe_torch import random as rnd
    from rdpe_torch.rules.noise import NOISE_GAIN

    f = torch.rand(30, generator=gen, dtype=F64)
    out, sim = run(R.Noise("f", amplitude=0.5, frequency=2.0, time_scale=1.5), {"f": f})
    pos = torch.linspace(-0.9, 0.9, 30, dtype=F64)[:, None].repeat(1, 3)
    stream = rnd.mix32_int(0 * 0x10001 + 3 + 0x3C6EF372)  # the rule's stream 3 (rule index 0)
    seed = rnd.mix32(sim.state.seed ^ stream)
    q = pos[None] * 2.0 + (0.0 + DT) * 1.5  # rdpe: p.position * freq + vec3(t * time_scale), t the step's end
    torch.testing.assert_close(out["f"], f + 0.5 * rnd.gradient_noise(q, seed)[0] * NOISE_GAIN[3])


def test_noise_accumulates_gradient_noise_of_position_and_time():
    f = torch.zeros(40, dtype=F64)
    out1, sim = run(R.Noise("f", amplitude=0.5, frequency=2.0, time_scale=1.0), {"f": f})
    assert out1["f"].abs().max() > 0.01 and out1["f"].abs().max() <= 0.5 * 1.5
    out2, _ = run(R.Noise("f", amplitude=0.5, frequency=2.0, time_scale=1.0), {"f": f}, steps=2)
    assert not torch.allclose(out2["f"], 2 * out1["f"])  # time moves the noise
    again, _ = run(R.Noise("f", amplitude=0.5, frequency=2.0, time_scale=1.0), {"f": f})
    assert torch.equal(again["f"], out1["f"])  # seeded


def test_grow_on_the_scale_channel():
    s = torch.tensor([0.1, 0.5, 1.95], dtype=F64)
    out, _ = run(R.Grow(rate=1.0, min=0.2, max=2.0), {"scale": s})
    torch.testing.assert_close(out["scale"], (s + 1.0 * DT).clamp(0.2, 2.0))


# ----------------------------------------------------------------------------- in -> out
def test_threshold_at_equality_and_into_a_bool_channel():
    x = torch.tensor([0.2, 0.5, 0.5000001, 0.9], dtype=F64)
    out, _ = run(R.Threshold(input="x", output="y", threshold=0.5, above=2.0, below=-1.0), {"x": x, "y": torch.zeros(4, dtype=F64)})
    assert out["y"].tolist() == [-1.0, 2.0, 2.0, 2.0]  # rdpe: >= threshold is above
    out, _ = run(R.Threshold(input="x", output="on", threshold=0.5), {"x": x}, channels={"on": rt.Channel("bool")})
    assert out["on"].tolist() == [False, True, True, True] and out["on"].dtype == torch.bool


def test_hysteresis_keeps_its_value_between_and_at_the_thresholds():
    x = torch.tensor([0.1, 0.3, 0.5, 0.7, 0.9, 0.5], dtype=F64)
    before = torch.tensor([1.0, 1.0, 1.0, 0.0, 0.0, 0.0], dtype=F64)
    out, _ = run(R.Hysteresis(input="x", output="y", low=0.3, high=0.7), {"x": x, "y": before})
    # rdpe: > high -> on; < low -> off; else unchanged (0.3 and 0.7 themselves change nothing)
    assert out["y"].tolist() == [0.0, 1.0, 1.0, 0.0, 1.0, 0.0]


def test_latch_reset_wins_and_edge_detects_crossings():
    x = torch.tensor([0.1, 0.6, 0.9, 0.6, 0.2], dtype=F64)
    y = torch.tensor([1.0, 0.0, 1.0, 0.5, 0.5], dtype=F64)
    rule = R.Latch(output="y", set_condition=lambda c: c.value("x") > 0.5, reset_condition=lambda c: c.value("x") > 0.8)
    out, _ = run(rule, {"x": x, "y": y})
    assert out["y"].tolist() == [1.0, 1.0, 0.0, 1.0, 0.5]
    inp = torch.tensor([0.4, 0.5, 0.6, 0.4, 0.5, 0.2], dtype=F64)
    prev = torch.tensor([0.5, 0.4, 0.6, 0.6, 0.5, 0.5], dtype=F64)
    for rising, falling in ((True, False), (False, True), (True, True)):
        out, _ = run(R.Edge(input="x", prev="p", output="e", threshold=0.5, rising=rising, falling=falling),
                     {"x": inp, "p": prev, "e": torch.full((6,), 7.0, dtype=F64)})
        want = [float((rising and p < 0.5 <= i) or (falling and p >= 0.5 > i)) for i, p in zip(inp.tolist(), prev.tolist())]
        assert out["e"].tolist() == want
        assert torch.equal(out["p"], inp)  # prev = input afterwards


def test_select_blend_copy_copyfield():
    a, b, w = rand(), rand(), rand(lo=0, hi=1)
    out, _ = run(R.Select(lambda c: c.value("w") > 0.5, "a", "b", "o"), {"a": a, "b": b, "w": w, "o": torch.zeros(12, dtype=F64)})
    torch.testing.assert_close(out["o"], torch.where(w > 0.5, a, b))
    out, _ = run(R.Blend("a", "b", "w", "o"), {"a": a, "b": b, "w": w, "o": torch.zeros(12, dtype=F64)})
    torch.testing.assert_close(out["o"], mix(a, b, w))
    out, _ = run(R.Copy("a", "o", scale=2.5, offset=-1.0), {"a": a, "o": torch.zeros(12, dtype=F64)})
    torch.testing.assert_close(out["o"], a * 2.5 - 1.0)
    big = torch.tensor([2**30 + 1, -7, 3], dtype=torch.int32)
    out, _ = run(R.CopyField("i", "j"), {"i": big}, channels={"i": rt.Channel("int"), "j": rt.Channel("int")})
    assert out["j"].tolist() == big.tolist()  # exact, no float round trip


def test_fuzzy_gates_on_floats_and_bools():
    a, b = rand(lo=0, hi=1), rand(lo=0, hi=1)
    o = torch.zeros(12, dtype=F64)
    for rule, ref in ((R.And("a", "b", "o"), torch.minimum(a, b)), (R.Or("a", "b", "o"), torch.maximum(a, b)),
                      (R.Xor("a", "b", "o"), (a - b).abs()), (R.Not("a", "o", max=2.0), 2.0 - a)):
        out, _ = run(rule, {"a": a, "b": b, "o": o})
        torch.testing.assert_close(out["o"], ref)
    p = torch.tensor([True, True, False, False])
    q = torch.tensor([True, False, True, False])
    bools = {"p": rt.Channel("bool"), "q": rt.Channel("bool"), "r": rt.Channel("bool")}
    for rule, ref in ((R.And("p", "q", "r"), p & q), (R.Or("p", "q", "r"), p | q), (R.Xor("p", "q", "r"), p ^ q),
                      (R.Not("p", "r"), ~p)):
        out, _ = run(rule, {"p": p, "q": q}, channels=bools)
        assert out["r"].tolist() == ref.tolist()


def test_refractory_depletes_while_active_and_regenerates():
    trig = torch.tensor([0.0, 0.05, 0.06, 0.5, 2.0], dtype=F64)
    charge = torch.tensor([0.5, 0.995, 0.5, 0.5, 0.5], dtype=F64)
    out, _ = run(R.Refractory("g", "c", active_threshold=0.05, depletion_rate=0.3, regen_rate=0.01), {"g": trig, "c": charge})
    ref = [max(c - g * 0.3, 0.0) if g > 0.05 else min(c + 0.01, 1.0) for g, c in zip(trig.tolist(), charge.tolist())]
    torch.testing.assert_close(out["c"], torch.tensor(ref, dtype=F64))  # 0.05 itself is not active; 2.0 floors at 0


# ----------------------------------------------------------------------------- shared behaviour
@pytest.mark.parametrize("rule", [R.Lerp("f", target=1.0, rate=5.0), R.Clamp("f", min=0.5, max=0.6),
                                  R.Threshold(input="f", output="f", threshold=0.0), R.Not("f", "f")])
def test_dead_particles_keep_their_values(rule):
    f = torch.tensor([0.1, 0.2, 0.3], dtype=F64)
    out, _ = run(rule, {"f": f}, alive=[True, False, True])
    assert out["f"][1].item() == 0.2 and out["f"][0].item() != 0.1


def test_vector_channels_per_component_and_per_world_parameters():
    c = torch.rand(5, 4, generator=gen, dtype=F64)
    out, _ = run(R.Clamp("c", min=0.2, max=0.7), {"c": c}, channels={"c": 4})
    torch.testing.assert_close(out["c"], c.clamp(0.2, 0.7))
    pos = torch.zeros(2, 3, 2, dtype=F64)
    f = torch.ones(2, 3, dtype=F64)
    rate = torch.tensor([1.0, 40.0], dtype=F64)
    sim = channel_scene([R.Lerp("f", target=0.0, rate=rate)], pos, channels={"f": 0}, values={"f": f}, dt=DT)
    sim.step()
    torch.testing.assert_close(sim.state.channels["f"][:, 0], torch.tensor([1 - 0.1, 0.0], dtype=F64))  # 40 dt clamps at 1


def test_errors_name_rule_and_parameter():
    with pytest.raises(ValueError, match="Lerp.channel: the scene has no channel 'nope'"):
        run(R.Lerp("nope", target=0.0), {"f": torch.zeros(2, dtype=F64)})
    with pytest.raises(ValueError, match="Modulo.max: expected max > min"):
        run(R.Modulo("f", min=1.0, max=1.0), {"f": torch.zeros(2, dtype=F64)})
    with pytest.raises(ValueError, match="Decay.rate: expected a non-negative number"):
        run(R.Decay("f", rate=-1.0), {"f": torch.zeros(2, dtype=F64)})
