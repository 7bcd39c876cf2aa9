"""Symbolic reverse mode over traced expressions: the derivatives of a scalar node as nodes.

:func:`gradients` walks a traced graph (:mod:`rdpe_torch.expr.nodes`) from a scalar output
back to the leaves it is asked about and returns, per leaf, an expression of its derivative,
built with the same :class:`~rdpe_torch.expr.nodes.Tracer` (so derivative nodes share the
forward's subexpressions and emit once in a generated kernel).

The local derivatives are torch autograd's, case by case, so that a kernel generated from them
gives the torch backend's gradients: ``abs`` has slope ``sign(x)`` (0 at 0), ``maximum`` /
``minimum`` of two tensors split the gradient in halves at a tie, while against a number (which
the torch path computes with ``clamp``) the tensor side takes all of it at a tie; ``where``
routes the gradient to the branch taken; comparisons, bools, integers and ``floor`` carry none.
``sqrt`` is ``g / (2 sqrt(x))`` with nothing guarded, as in torch: the guards of
:func:`~rdpe_torch.spatial.geometry.pair_distance` are ``where`` nodes, and route alike.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from .nodes import Expr
from .ops import cos, sin, where

_NUMERIC_OPS = {"add", "sub", "mul", "div", "neg", "sqrt", "exp", "log", "sin", "cos", "tanh", "atan", "abs", "floor"}
_NO_GRADIENT = {"const", "floor", "lt", "le", "gt", "ge", "eq", "ne", "and", "or", "not"}


def _zero(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x == 0


def _one(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and x == 1


def add(a: Any, b: Any) -> Any:
    """``a + b``, skipping zeros (numbers or nodes)."""
    if _zero(a):
        return b
    if _zero(b):
        return a
    return a + b


def mul(a: Any, b: Any) -> Any:
    """``a * b``, folding zeros and ones."""
    if _zero(a) or _zero(b):
        return 0.0
    if _one(a):
        return b
    if _one(b):
        return a
    return a * b


def neg(a: Any) -> Any:
    return 0.0 if _zero(a) else -a


def select(cond: Any, a: Any, b: Any) -> Any:
    """``where(cond, a, b)``, with zero on both sides folded."""
    if _zero(a) and _zero(b):
        return 0.0
    return where(cond, a, b)


def numeric_nodes(nodes: Sequence[Expr], number_leaf: Callable[[str], bool]) -> set[int]:
    """Indices of the nodes that are plain numbers on the torch path (constants, leaves for which
    ``number_leaf(name)`` holds, and arithmetic of those): there ``maximum`` / ``minimum`` is a clamp."""
    out: set[int] = set()
    for node in nodes:
        if node.op == "const" or node.op == "leaf" and number_leaf(node.args[0]) or \
                node.op in _NUMERIC_OPS and all(a.index in out for a in node.args):
            out.add(node.index)
    return out


def gradients(output: Any, wrt: Sequence[Expr], number_leaf: Callable[[str], bool] = lambda name: False) -> list[Any]:
    """``d output / d w`` for each ``w`` of ``wrt`` (leaves or ``lookup`` nodes, which are differentiated
    as leaves): a node or ``0.0``. ``number_leaf(name)``: whether the leaf ``name`` is a plain number
    on the torch path (decides how ties of ``maximum`` / ``minimum`` split, see the module's doc)."""
    if not isinstance(output, Expr) or output.kind != "f":
        return [0.0 for _ in wrt]
    targets = {w.index for w in wrt}
    tracer = output.tracer
    reach: set[int] = set()
    stack = [output]
    while stack:  # the float nodes the output depends on
        node = stack.pop()
        if node.index in reach or node.kind != "f" or node.op in _NO_GRADIENT:
            continue
        reach.add(node.index)
        if node.op not in ("leaf", "lookup") and node.index not in targets:
            stack.extend(a for a in node.args if isinstance(a, Expr))
    order = sorted(reach)
    numeric = numeric_nodes(tracer.nodes[:output.index + 1], number_leaf)
    adj: dict[int, Any] = {output.index: 1.0}
    found: dict[int, Any] = {}
    for index in reversed(order):
        g = adj.pop(index, 0.0)
        if _zero(g):
            continue
        node = tracer.nodes[index]
        if index in targets:
            found[index] = g
            continue
        if node.op in ("leaf", "lookup"):
            continue
        for arg, part in _local(node, g, numeric):
            if isinstance(arg, Expr) and arg.index in reach and not _zero(part):
                adj[arg.index] = add(adj.get(arg.index, 0.0), part)
    return [found.get(w.index, 0.0) for w in wrt]


def _local(node: Expr, g: Any, numeric: set[int]) -> list[tuple[Any, Any]]:
    """``(argument, g * d node / d argument)`` for each float argument, torch autograd's formulas."""
    op, args = node.op, node.args
    a = args[0]
    if op == "add":
        return [(a, g), (args[1], g)]
    if op == "sub":
        return [(a, g), (args[1], neg(g))]
    if op == "mul":
        return [(a, mul(g, args[1])), (args[1], mul(g, a))]
    if op == "div":
        b = args[1]
        return [(a, g / b), (b, neg(mul(g, a)) / (b * b))]
    if op == "neg":
        return [(a, neg(g))]
    if op == "sqrt":
        return [(a, g / (2.0 * node))]
    if op == "exp":
        return [(a, mul(g, node))]
    if op == "log":
        return [(a, g / a)]
    if op == "sin":
        return [(a, mul(g, cos(a)))]
    if op == "cos":
        return [(a, mul(g, -sin(a)))]
    if op == "tanh":
        return [(a, mul(g, 1.0 - node * node))]
    if op == "atan":
        return [(a, g / (1.0 + a * a))]
    if op == "abs":
        return [(a, where(a > 0, g, where(a < 0, neg(g), 0.0)))]
    if op == "where":
        cond, x, y = args
        return [(x, select(cond, g, 0.0)), (y, select(cond, 0.0, g))]
    if op in ("max", "min"):
        x, y = args
        wins = (lambda p, q: p > q) if op == "max" else (lambda p, q: p < q)
        keeps = (lambda p, q: p >= q) if op == "max" else (lambda p, q: p <= q)
        if y.index in numeric:  # torch.clamp(x, min=y): x takes the gradient at a tie
            return [(x, select(keeps(x, y), g, 0.0))]
        if x.index in numeric:
            return [(y, select(keeps(y, x), g, 0.0))]
        half = mul(g, 0.5)  # torch.maximum / minimum: a tie splits it
        return [(x, where(wins(x, y), g, select(x == y, half, 0.0))),
                (y, where(wins(y, x), g, select(x == y, half, 0.0)))]
    return []  # floor, comparisons: piecewise constant


def substitute(value: Any, mapping: dict[int, Any]) -> Any:
    """``value`` (a node, a number) with the nodes whose indices are in ``mapping`` replaced, rebuilt
    with the same tracer (so rebuilt nodes intern with existing ones)."""
    if not isinstance(value, Expr):
        return value
    tracer = value.tracer
    memo: dict[int, Any] = dict(mapping)
    stack = [value]
    while stack:
        node = stack[-1]
        if node.index in memo:
            stack.pop()
            continue
        if node.op in ("leaf", "const"):
            memo[node.index] = node
            stack.pop()
            continue
        pending = [a for a in node.args if isinstance(a, Expr) and a.index not in memo]
        if node.op == "lookup":
            pending = [a for a in node.args[1:] if a.index not in memo]
        if pending:
            stack.extend(pending)
            continue
        stack.pop()
        if node.op == "lookup":
            memo[node.index] = tracer.node("lookup", node.args[0], *(memo[a.index] for a in node.args[1:]))
        else:
            memo[node.index] = tracer.node(node.op, *(memo[a.index] for a in node.args))
    return memo[value.index]
