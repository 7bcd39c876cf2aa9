"""The rule contract: one parametrized suite over the registry (``rdpe_torch.rules.registry``).

Every rule class of the library has examples (``rdpe_torch.rules.examples``); every check below
runs on every example, with nothing kept by hand but what the examples declare:

* the example runs and stays finite;
* every declared scalar parameter that holds a number accepts each form — a number, a ``[B]``
  tensor, a scalar ``Input`` — and acts per world: a two-world scene with two values equals
  the two one-world scenes world by world (``world_offset`` gives the second one its world), the
  Input form equals the tensor form, and the two values give different scenes unless the example
  says why the parameter is inert there;
* a ``where`` filter is obeyed (nothing selected: as if no pair were within the radius;
  everything: as if no filter were given);
* the rule's pair terms fuse where the example declares it, and the edge and padded backends
  agree with the float64 reference on every term;
* conservative rules: the acceleration is minus the gradient of the potential (unit masses);
* the parameters the example names in ``learn`` pass gradcheck in float64, with the same
  gradient on the edge and padded backends;
* the example's own exact boundary check.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch

import rdpe_torch as rt
from rdpe_torch.channels import channel_spec
from rdpe_torch.pairwise.check import compare_sums
from rdpe_torch.pairwise.backends import FusedBackend
from rdpe_torch.rules.bonds import chain_bonds
from rdpe_torch.rules.examples import EXAMPLES, Example
from rdpe_torch.rules.registry import library_rules, parameters

F64 = torch.float64
CASES = [(name, i, e) for name, found in sorted(EXAMPLES.items()) for i, e in enumerate(found)]
IDS = [f"{name}-{i}" for name, i, _ in CASES]


def _spawner(example: Example):
    def spawn(ctx):
        scene = ctx.scene
        n, d = scene.num_particles, scene.dim
        out = {"pos": (ctx.uniform(n, d, stream="pos") * 2 - 1) * scene.upper[0] * 0.9,
               "vel": (ctx.uniform(n, d, stream="vel") - 0.5) * 0.6}
        b = out["pos"].shape[0]
        if example.types > 1:
            out["type"] = (torch.arange(n) % example.types).expand(b, n).clone()
        if example.alive is not None:
            out["alive"] = (torch.arange(n) < example.alive).expand(b, n).clone()
        for name, declared in example.channels.items():
            spec = channel_spec(name, declared)
            shape = spec.shape(b, n)
            if name == "bonds":
                chain = torch.full(shape[1:], -1, dtype=spec.dtype(scene.dtype))
                chain[:, :2] = chain_bonds(n)
                value = chain.expand(shape).clone()
            else:
                u = ctx.uniform(*shape[1:], stream=f"channel.{name}")
                value = {"int": (u * 3).floor(), "bool": u < 0.5}.get(spec.kind, u)
                value = value.to(spec.dtype(scene.dtype))
            out[name] = value
        return out
    return spawn


def build(example: Example, rule=None, *, worlds: int = 2, offset: int = 0, dtype=F64, method: str = "auto",
          rules=None, inputs=None):
    rule = example.rule if rule is None else rule
    chosen = [*example.before, rule, *example.after] if rules is None else rules
    sim = rt.Simulation(example.n, chosen, num_worlds=worlds, world_offset=offset, dim=example.dim,
                        bounds=example.bounds, periodic=True if example.periodic else None, spawn=_spawner(example),
                        dt=example.dt, integrator=example.integrator, dtype=dtype, seed=3,
                        channels=dict(example.channels) or None, num_types=example.types if example.types > 1 else None,
                        fields=list(example.fields), neighbor_method=method)
    values = {**example.inputs, **(inputs or {})}
    if values:
        sim.set_inputs(**values)
    return sim


def _snapshot(sim) -> dict[str, torch.Tensor]:
    state = sim.state
    out = {"pos": state.pos, "vel": state.vel, "alive": state.alive, "type": state.type, **state.channels}
    out.update({f"field.{k}": v for k, v in state.fields.items()})
    return {k: v.detach().clone() for k, v in out.items() if isinstance(v, torch.Tensor)}


def _world(snapshot: dict, w: int) -> dict:
    return {k: v[w:w + 1] for k, v in snapshot.items() if v.dim() > 0 and v.shape[0] > w}


def _run(example: Example, rule=None, **kw) -> dict:
    sim = build(example, rule, **kw)
    sim.run(example.steps)
    return _snapshot(sim)


def _assert_same(a: dict, b: dict, what: str) -> None:
    for key in a:
        x, y = a[key], b[key]
        if x.dtype.is_floating_point:
            torch.testing.assert_close(x, y, rtol=1e-9, atol=1e-12, equal_nan=True, msg=lambda m: f"{what}: {key}: {m}")
        else:
            assert torch.equal(x, y), f"{what}: {key} differs"


def _differ(a: dict, b: dict) -> bool:
    for key in a:
        x, y = a[key], b[key]
        if x.dtype.is_floating_point:
            if not torch.allclose(x, y, rtol=1e-9, atol=1e-12, equal_nan=True):
                return True
        elif not torch.equal(x, y):
            return True
    return False


def _other_value(value: float, check: str) -> float:
    """A second valid value of a parameter, distinct from ``value``."""
    if check == "fraction":
        return value / 2 if value > 0 else 0.5
    if check == "positive":
        return value * 1.5
    return value + 0.5 * abs(value) + 0.1


def _number_parameters(example: Example) -> list[tuple[str, float, str]]:
    out = []
    for p in parameters(example.rule):
        if p.kind != "scalar" or p.name in example.fixed:
            continue
        value = getattr(example.rule, p.name)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            out.append((p.name, float(value), p.check))
    return out


# ----------------------------------------------------------------------------- the registry
@pytest.mark.fast
def test_every_library_rule_has_an_example_and_every_example_a_registered_rule():
    rules = library_rules()
    assert len(rules) > 100
    missing = sorted(set(rules) - set(EXAMPLES))
    assert not missing, f"rules without an example in rdpe_torch/rules/examples.py: {missing}"
    unknown = sorted(set(EXAMPLES) - set(rules))
    assert not unknown, f"examples of classes that are no registered rule: {unknown}"
    for name, found in EXAMPLES.items():
        assert all(type(e.rule) is rules[name] for e in found), name


@pytest.mark.fast
def test_a_rule_defined_anywhere_registers_itself():
    from rdpe_torch.rules.base import REGISTRY

    @dataclasses.dataclass(frozen=True, eq=False)
    class Doubled(rt.rules.Rule):
        def apply(self, ctx):
            ctx.accelerate(ctx.state.vel)

    assert any(cls is Doubled for cls in REGISTRY.values())
    assert "Doubled" not in library_rules()  # the library's list holds only its own


@pytest.mark.fast
def test_declared_parameters_and_examples_name_real_fields():
    for name, found in EXAMPLES.items():
        fields = {f.name for f in dataclasses.fields(found[0].rule)}
        for e in found:
            for key in [*e.fixed, *e.inert]:
                assert key in fields, f"{name}: example names unknown parameter {key!r}"
            for key in e.learn:
                assert key.split(".")[0] == name, f"{name}: learn entry {key!r} is another rule's"


# ----------------------------------------------------------------------------- per example
@pytest.mark.fast
@pytest.mark.parametrize("name,index,example", CASES, ids=IDS)
def test_example_runs_and_stays_finite(name, index, example):
    sim = build(example)
    before = _snapshot(sim)
    sim.run(example.steps)
    after = _snapshot(sim)
    for key, value in after.items():
        if value.dtype.is_floating_point:
            assert torch.isfinite(value).all(), f"{name}: {key} not finite"
    assert _differ(before, after) or example.steps == 0, f"{name}: the scene did not change at all"


@pytest.mark.parametrize("name,index,example", CASES, ids=IDS)
def test_every_parameter_form_acts_per_world(name, index, example):
    numbers = _number_parameters(example)
    if not numbers:
        pytest.skip(f"{name}: no scalar parameter holding a number")
    for param, value, check in numbers:
        other = _other_value(value, check)
        one = _run(example, dataclasses.replace(example.rule, **{param: value}), worlds=1, offset=0)
        two = _run(example, dataclasses.replace(example.rule, **{param: other}), worlds=1, offset=1)
        same_world_one = _run(example, dataclasses.replace(example.rule, **{param: value}), worlds=1, offset=1)
        tensor = torch.tensor([value, other], dtype=F64)
        batched = _run(example, dataclasses.replace(example.rule, **{param: tensor}))
        _assert_same(_world(batched, 0), one, f"{name}.{param}=[B] tensor, world 0")
        _assert_same(_world(batched, 1), two, f"{name}.{param}=[B] tensor, world 1")
        as_input = dataclasses.replace(example.rule, **{param: rt.Input("_form", value)})
        radii = [term.radius for term in as_input.pair_terms()] + [as_input.neighbor_radius()]
        if any(radius is getattr(as_input, param) for radius in radii):
            with pytest.raises(ValueError, match="radius cannot be an Input"):
                build(example, as_input)  # structural: refused at construction, naming the rule
        else:
            _assert_same(_run(example, as_input, inputs={"_form": tensor}), batched, f"{name}.{param}=Input")
        if param not in example.inert:
            assert _differ(same_world_one, two), (
                f"{name}.{param}: {value} and {other} give the same scene; make the example exercise it or "
                f"declare it inert with the reason")


@pytest.mark.parametrize("name,index,example", [c for c in CASES if "where" in {f.name for f in dataclasses.fields(c[2].rule)}
                                                 and c[2].rule.where is not None],
                         ids=lambda v: v if isinstance(v, str) else None)
def test_a_where_filter_is_obeyed(name, index, example):
    rule = example.rule
    nothing = dataclasses.replace(rule, where=lambda p: torch.zeros_like(p.dist, dtype=torch.bool))
    everything = dataclasses.replace(rule, where=lambda p: torch.ones_like(p.dist, dtype=torch.bool))
    no_pairs = _run(example, dataclasses.replace(rule, where=None, radius=1e-4))  # no pair that close
    _assert_same(_run(example, nothing), no_pairs, f"{name}: where selecting nothing")
    _assert_same(_run(example, everything), _run(example, dataclasses.replace(rule, where=None)),
                 f"{name}: where selecting everything")


@pytest.mark.parametrize("name,index,example", [c for c in CASES if c[2].rule.pair_terms()], ids=lambda v: v
                         if isinstance(v, str) else None)
def test_pair_terms_agree_across_backends_and_fuse_as_declared(name, index, example):
    for method in ("compact", "padded"):
        sim = build(example, method=method)
        sim.run(1)
        for e in compare_sums(sim):
            assert e.error < 1e-10 and e.found_mismatches == 0, f"{name} on {method}: {e}"
    sim = build(example)
    fused, rest = FusedBackend(example.dim, torch.float32, channel_kinds=sim.scene.channel_kinds).split(sim.program.terms)
    own = {b.key for b in rest if b.key[0][0] == len(example.before)}
    if example.fuses:
        assert not own, f"{name}: declared to fuse, but these terms do not: {sorted(own)}"


CONSERVATIVE = [c for c in CASES if c[2].rule.conservative]


@pytest.mark.parametrize("name,index,example", CONSERVATIVE, ids=[f"{c[0]}-{c[1]}" for c in CONSERVATIVE])
def test_conservative_forces_are_minus_the_gradient_of_the_potential(name, index, example):
    sim = build(example, rules=[example.rule])
    state = sim.state
    pos = state.pos.detach().clone().requires_grad_(True)
    probe = state.replace(pos=pos)
    potential = sim.program.energy(probe, sim.inputs)["potential"].sum()
    (gradient,) = torch.autograd.grad(potential, pos)
    accel = sim.program.conservative_acceleration(state, sim.inputs, [])
    alive = state.alive_mask()[..., None]
    torch.testing.assert_close(torch.where(alive, accel, 0.0), torch.where(alive, -gradient, 0.0), rtol=1e-7,
                               atol=1e-9, msg=lambda m: f"{name}: F != -grad U: {m}")
    assert float(accel.abs().max()) > 0, f"{name}: the example exerts no force"


LEARN = [c for c in CASES if c[2].learn]


def _flat(state) -> torch.Tensor:
    """Positions, velocities and float channels of a state in one vector (what the gradients are of)."""
    parts = [state.pos, state.vel] + [v for v in state.channels.values() if v.dtype.is_floating_point]
    return torch.cat([p.reshape(-1) for p in parts])


@pytest.mark.parametrize("name,index,example", LEARN, ids=[f"{c[0]}-{c[1]}" for c in LEARN])
def test_learnable_parameters_pass_gradcheck_and_agree_across_backends(name, index, example):
    learn = [k for k in example.learn if "." in k]
    grads = []
    for method in ("compact", "padded"):
        sim = build(example, worlds=1, method=method)
        module = rt.SimModule(sim, learn)
        grads.append(torch.autograd.grad(_flat(module(steps=2)).square().sum(), list(module.parameters())))
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-9, atol=1e-12)
        assert float(a.abs().max()) > 0, f"{name}: zero gradient"
    sim = build(example, worlds=1)
    module = rt.SimModule(sim, learn)
    names = [n for n, _ in module.named_parameters()]

    def flat(*theta):
        return _flat(torch.func.functional_call(module, dict(zip(names, theta)), (sim.state,), {"steps": 2}))

    theta = tuple(p.detach().clone().requires_grad_(True) for p in module.parameters())
    assert torch.autograd.gradcheck(flat, theta, eps=1e-6, atol=1e-6, rtol=1e-4)


CHECKED = [c for c in CASES if c[2].check is not None]


@pytest.mark.parametrize("name,index,example", CHECKED, ids=[f"{c[0]}-{c[1]}" for c in CHECKED])
def test_exact_boundary(name, index, example):
    example.check()
