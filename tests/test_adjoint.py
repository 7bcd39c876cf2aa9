"""The generated adjoint against torch autograd.

* Symbolic reverse mode (:mod:`rdpe_torch.expr.adjoint`) on random expressions built from
  :mod:`rdpe_torch.expr.ops`, evaluated back on tensors, against autograd of the same functions
  on tensors, at ordinary points and at the adversarial ones (ties of ``maximum``/``minimum``,
  ``abs`` at 0, the guards of ``pair_distance`` at coincident pairs).
* The adjoint kernel (:mod:`rdpe_torch.pairwise.adjoint`) under Triton's interpreter
  (``tests/interpret_adjoint.py`` in a subprocess): every fusable catalog term's gradients in
  positions, velocities, channels, per-world parameters and tables against the edge reference.
"""

from __future__ import annotations

import math

import interpreter_runs
import pytest
import torch

from rdpe_torch.expr import ops
from rdpe_torch.expr.adjoint import gradients, substitute
from rdpe_torch.expr.nodes import Expr, Tracer, VecExpr
from rdpe_torch.spatial.geometry import pair_distance, pair_unit


_TORCH = {"add": torch.add, "sub": torch.sub, "mul": torch.mul, "div": torch.div, "neg": torch.neg,
          "sqrt": torch.sqrt, "exp": torch.exp, "log": torch.log, "sin": torch.sin, "cos": torch.cos,
          "tanh": torch.tanh, "atan": torch.atan, "abs": torch.abs, "floor": torch.floor, "max": torch.maximum,
          "min": torch.minimum, "lt": torch.lt, "le": torch.le, "gt": torch.gt, "ge": torch.ge, "eq": torch.eq,
          "ne": torch.ne, "and": torch.logical_and, "or": torch.logical_or, "not": torch.logical_not}


def evaluate(value, leaves: dict[str, torch.Tensor]):
    """A traced value (node or number) computed on tensors (no gradient), leaves by name."""
    if not isinstance(value, Expr):
        return torch.as_tensor(float(value), dtype=torch.float64)
    memo: dict[int, torch.Tensor] = {}
    for node in value.tracer.nodes[:value.index + 1]:
        if node.op == "leaf":
            memo[node.index] = leaves.get(node.args[0])
        elif node.op == "const":
            v = node.args[0]
            memo[node.index] = torch.tensor(v, dtype=torch.bool if node.kind == "b" else torch.float64)
        elif node.op == "where":
            c, a, b = (memo[x.index] for x in node.args)
            memo[node.index] = torch.where(c, a, b) if c is not None else None
        else:
            args = [memo[x.index] for x in node.args]
            memo[node.index] = None if any(a is None for a in args) else _TORCH[node.op](*args)
    return memo[value.index]


def _random_function(gen: torch.Generator, depth: int):
    """A random pair-like function of (x, y, z, c) from ops (c: a number on the torch path)."""
    def pick(n):
        return int(torch.randint(n, (1,), generator=gen))

    def build(d, tensor=True):  # the left operand is always a tensor (ops on two numbers are Python's)
        if d == 0:
            leaves = [lambda v: v["x"], lambda v: v["y"], lambda v: v["z"], lambda v: v["c"], lambda v: 0.5]
            return leaves[pick(3 if tensor else 5)]
        a, b = build(d - 1), build(d - 1, False)
        k = pick(15)
        return [lambda v: a(v) + b(v), lambda v: a(v) - b(v), lambda v: a(v) * b(v),
                lambda v: a(v) / (ops.absolute(b(v)) + 1.5), lambda v: ops.sqrt(ops.absolute(a(v)) + 0.1),
                lambda v: ops.exp(ops.tanh(a(v))), lambda v: ops.log(a(v) * a(v) + 1.0), lambda v: ops.sin(a(v)),
                lambda v: ops.cos(a(v)) * b(v), lambda v: ops.maximum(a(v), b(v)), lambda v: ops.minimum(a(v), b(v)),
                lambda v: ops.where(a(v) > b(v), a(v) * 2.0, -b(v)), lambda v: ops.absolute(a(v) - b(v)),
                lambda v: ops.clamp(a(v), -0.3, 0.4), lambda v: a(v) * ops.floor(b(v) * 3.0)][k]
    return build(depth)


def _check(fn, values: dict[str, torch.Tensor], number: str | None = "c"):
    tracer = Tracer()
    leaves = {k: tracer.leaf(k) for k in values}
    out = fn(leaves)
    wrt = [leaves[k] for k in values if k != number]
    symbolic = gradients(out, wrt, lambda name: name == number)
    inputs = {k: (v.clone().requires_grad_(True) if k != number else v) for k, v in values.items()}
    torch_values = {k: (float(v) if k == number else v) for k, v in inputs.items()}
    result = fn(torch_values)
    if not isinstance(result, torch.Tensor) or not result.requires_grad:
        return
    reference = torch.autograd.grad(result.sum(), [inputs[k] for k in values if k != number], allow_unused=True)
    for name, g, r in zip([k for k in values if k != number], symbolic, reference):
        expected = torch.zeros_like(values[name]) if r is None else r
        got = evaluate(g, values).expand_as(expected)
        torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-12, equal_nan=True, msg=name)


@pytest.mark.fast
@pytest.mark.parametrize("seed", range(40))
def test_reverse_mode_matches_autograd_on_random_expressions(seed):
    gen = torch.Generator().manual_seed(seed)
    fn = _random_function(gen, 3)
    n = 64
    values = {k: torch.randn(n, generator=gen, dtype=torch.float64) for k in "xyz"}
    values["y"][:16] = values["x"][:16]  # ties of maximum / minimum, zeros of abs(x - y)
    values["z"][16:24] = 0.0
    values["z"][24:32] = 0.4  # ties with clamp's bounds
    values["c"] = torch.tensor(float(torch.randn(1, generator=gen)), dtype=torch.float64)
    _check(fn, values)


@pytest.mark.fast
def test_ties_and_kinks_take_torchs_conventions():
    x = torch.tensor([-1.0, 0.0, 0.3, 0.3, 2.0], dtype=torch.float64)
    y = torch.tensor([0.5, 0.0, 0.3, -0.2, 2.0], dtype=torch.float64)
    values = {"x": x, "y": y, "z": torch.zeros(5, dtype=torch.float64), "c": torch.tensor(0.3, dtype=torch.float64)}
    for fn in (lambda v: ops.maximum(v["x"], v["y"]), lambda v: ops.minimum(v["x"], v["y"]),
               lambda v: ops.maximum(v["x"], v["c"]), lambda v: ops.minimum(v["c"], v["x"]),
               lambda v: ops.clamp(v["x"], 0.0, 0.3), lambda v: ops.absolute(v["x"]) * v["y"],
               lambda v: ops.where(v["x"] > 0.2, v["x"] * v["y"], ops.sqrt(ops.absolute(v["y"]) + 1.0))):
        _check(fn, values)


@pytest.mark.fast
def test_the_distance_guards_give_finite_gradients_at_coincident_pairs():
    """pair_distance / pair_unit at d = 0 (and just above the guard), as the torch path runs them
    (``disp [n, 2]``, ``dist2 [n, 1]``) and autograd differentiates them."""
    disp = torch.tensor([[0.0, 0.0], [1e-13, 0.0], [0.3, -0.4], [-0.2, 0.1]], dtype=torch.float64)

    def fn(vec, comp):
        d2 = comp(vec, 0) * comp(vec, 0) + comp(vec, 1) * comp(vec, 1)
        dist = pair_distance(d2)
        unit = pair_unit(vec, d2, dist)
        return dist * 3.0 + comp(unit, 0) * 2.0 - comp(unit, 1) + (1.0 - dist / 0.5) ** 2

    tracer = Tracer()
    x, y = tracer.leaf("x"), tracer.leaf("y")
    symbolic = gradients(fn(VecExpr((x, y)), lambda v, i: v.components[i]), [x, y])
    leaf = disp.clone().requires_grad_(True)
    (reference,) = torch.autograd.grad(fn(leaf, lambda v, i: v[..., i:i + 1]).sum(), [leaf])
    got = torch.stack([evaluate(g, {"x": disp[:, 0], "y": disp[:, 1]}) for g in symbolic], -1)
    assert torch.isfinite(reference).all()
    torch.testing.assert_close(got, reference, rtol=1e-12, atol=1e-12)


@pytest.mark.fast
def test_substitute_rebuilds_with_interning():
    tracer = Tracer()
    x, y = tracer.leaf("x"), tracer.leaf("y")
    e = ops.sin(x) * y + x
    swapped = substitute(e, {x.index: y, y.index: x})
    assert swapped is ops.sin(y) * x + y
    assert substitute(e, {}) is e
    assert math.isclose(float(evaluate(swapped, {"x": torch.tensor(0.2, dtype=torch.float64),
                                                 "y": torch.tensor(0.7, dtype=torch.float64)})),
                        math.sin(0.7) * 0.2 + 0.7)


SCENE_NAMES = ("boids", "smooth_boids", "fluids", "molecular", "types", "per_world", "messages")
INTERPRETED = ([f"adjoint {name}" for name in SCENE_NAMES] + [f"adjoint cell {name}" for name in SCENE_NAMES]
               + ["nearest falls back", "float32 rounding per_world", "module gradients"])


@pytest.fixture(scope="module")
def interpreted():
    """One run of tests/interpret_adjoint.py under TRITON_INTERPRET=1: each check's result by name."""
    if not interpreter_runs.available():
        pytest.skip("Triton is not installed (the dev extra has it)")
    results, log = interpreter_runs.results("interpret_adjoint.py")
    assert results is not None, log[-8000:]
    return results, log


@pytest.mark.interpreter
@pytest.mark.parametrize("check", INTERPRETED)
def test_adjoint_kernel_in_the_triton_interpreter(interpreted, check):
    """The generated adjoint kernel under Triton's CPU interpreter against autograd of the edge
    reference (float64, rel 1e-10): the catalog's terms, the fallback, float32 against the float64
    truth, SimModule gradients."""
    results, log = interpreted
    assert check in results, f"the interpreter run made no check {check!r}; it made {sorted(results)}"
    assert results[check], "\n".join(line for line in log.splitlines() if check.split()[1] in line)[-4000:]
