"""Symbolic pair expressions: what a pair term's function computes, recorded for code generation.

A pair term's function (see :mod:`rdpe_torch.pairwise.terms`) is ordinary Python over the
arithmetic operators and the functions of :mod:`rdpe_torch.expr.ops`. Called on torch
tensors it computes the term (the torch backend); called on the :class:`Expr` leaves of a
:class:`Tracer` it records the same computation as a graph, from which the fused backend
generates a Triton kernel. Nodes are interned: equal subexpressions of all the terms of a
scene are one node, emitted once.

Scalars are :class:`Expr`; vectors are :class:`VecExpr`, D scalar components.
"""

from __future__ import annotations

import math
from typing import Any, Callable

from .dual import Dual

Number = (int, float, bool)


class Unsupported(Exception):
    """A pair function uses something the code generator cannot express (the torch backend runs it)."""


class Expr:
    """A scalar node: an operation on other nodes or constants. ``kind`` is ``"f"`` (float),
    ``"b"`` (bool) or ``"i"`` (integer)."""

    __slots__ = ("tracer", "op", "args", "kind", "index")
    __hash__ = object.__hash__

    def __init__(self, tracer: "Tracer", op: str, args: tuple, kind: str, index: int) -> None:
        self.tracer, self.op, self.args, self.kind, self.index = tracer, op, args, kind, index

    def _bin(self, op: str, other: Any, swap: bool = False) -> Any:
        if isinstance(other, Dual):
            return NotImplemented  # the dual's own operator carries the derivative
        if isinstance(other, VecExpr):
            return other._bin(op, self, not swap)
        a, b = (other, self) if swap else (self, other)
        return self.tracer.node(op, a, b)

    def __add__(self, o): return self._bin("add", o)
    def __radd__(self, o): return self._bin("add", o, True)
    def __sub__(self, o): return self._bin("sub", o)
    def __rsub__(self, o): return self._bin("sub", o, True)
    def __mul__(self, o): return self._bin("mul", o)
    def __rmul__(self, o): return self._bin("mul", o, True)
    def __truediv__(self, o): return self._bin("div", o)
    def __rtruediv__(self, o): return self._bin("div", o, True)
    def __lt__(self, o): return self._bin("lt", o)
    def __le__(self, o): return self._bin("le", o)
    def __gt__(self, o): return self._bin("gt", o)
    def __ge__(self, o): return self._bin("ge", o)
    def __eq__(self, o): return self._bin("eq", o)  # type: ignore[override]
    def __ne__(self, o): return self._bin("ne", o)  # type: ignore[override]
    def __and__(self, o): return self._bin("and", o)
    def __rand__(self, o): return self._bin("and", o, True)
    def __or__(self, o): return self._bin("or", o)
    def __ror__(self, o): return self._bin("or", o, True)
    def __neg__(self): return self.tracer.node("neg", self)
    def __invert__(self): return self.tracer.node("not", self)
    def __abs__(self): return self.tracer.node("abs", self)

    def __pow__(self, exponent):
        if not (isinstance(exponent, int) and 0 <= exponent <= 16):
            raise Unsupported(f"powers other than small non-negative ints (got {exponent!r})")
        result = None
        base = self
        n = exponent
        while n:  # binary powering: x**6 is three multiplications
            if n & 1:
                result = base if result is None else result * base
            n >>= 1
            if n:
                base = base * base
        return 1.0 if result is None else result

    def __bool__(self):
        raise Unsupported("a pair function branched on a traced value (use ops.where)")

    def __repr__(self) -> str:
        return f"Expr({self.op}#{self.index})"


class VecExpr:
    """A D-vector of scalar nodes; scalars broadcast over its components."""

    __slots__ = ("components",)

    def __init__(self, components: tuple) -> None:
        self.components = tuple(components)

    def _bin(self, op: str, other: Any, swap: bool = False) -> "VecExpr":
        if isinstance(other, VecExpr):
            if len(other.components) != len(self.components):
                raise Unsupported("vectors of different lengths")
            pairs = zip(other.components, self.components) if swap else zip(self.components, other.components)
        else:
            pairs = ((other, c) for c in self.components) if swap else ((c, other) for c in self.components)
        return VecExpr(tuple(_apply(op, a, b) for a, b in pairs))

    def __add__(self, o): return self._bin("add", o)
    def __radd__(self, o): return self._bin("add", o, True)
    def __sub__(self, o): return self._bin("sub", o)
    def __rsub__(self, o): return self._bin("sub", o, True)
    def __mul__(self, o): return self._bin("mul", o)
    def __rmul__(self, o): return self._bin("mul", o, True)
    def __truediv__(self, o): return self._bin("div", o)
    def __neg__(self): return VecExpr(tuple(-c for c in self.components))

    def __bool__(self):
        raise Unsupported("a pair function branched on a traced vector")


def _apply(op: str, a: Any, b: Any) -> Any:
    """``a op b`` for nodes and numbers (both numbers: folded here)."""
    if isinstance(a, Expr):
        return a.tracer.node(op, a, b)
    if isinstance(b, Expr):
        return b.tracer.node(op, a, b)
    return _FOLD[op](a, b)


_FOLD: dict[str, Callable[[Any, Any], Any]] = {
    "add": lambda a, b: a + b, "sub": lambda a, b: a - b, "mul": lambda a, b: a * b, "div": lambda a, b: a / b,
    "lt": lambda a, b: a < b, "le": lambda a, b: a <= b, "gt": lambda a, b: a > b, "ge": lambda a, b: a >= b,
    "eq": lambda a, b: a == b, "ne": lambda a, b: a != b, "and": lambda a, b: a and b, "or": lambda a, b: a or b,
}
_BOOL_OPS = {"lt", "le", "gt", "ge", "eq", "ne", "and", "or", "not"}


class Tracer:
    """Builds interned nodes. Leaves are named inputs (``"dx"``, ``"nb.vel.0"``, ``"param.3"``);
    :attr:`nodes` lists every node in creation order (a valid evaluation order)."""

    def __init__(self) -> None:
        self.nodes: list[Expr] = []
        self._table: dict[tuple, Expr] = {}

    def leaf(self, name: str, kind: str = "f") -> Expr:
        return self._intern(("leaf", name), kind)

    def const(self, value: Any) -> Expr:
        if isinstance(value, bool):
            return self._intern(("const", "b", value), "b")
        if isinstance(value, int):
            return self._intern(("const", "i", value), "i")
        if not math.isfinite(value):
            raise Unsupported(f"a non-finite constant {value!r}")
        return self._intern(("const", "f", float(value)), "f")

    def node(self, op: str, *args: Any) -> Any:
        if any(isinstance(a, VecExpr) for a in args):
            raise Unsupported(f"{op} of a vector (use ops.dot or per-component arithmetic)")
        nodes = tuple(a if isinstance(a, Expr) else self.const(a) for a in args)
        if op in _BOOL_OPS:
            kind = "b"
        elif op == "where":
            kind = "f" if "f" in (nodes[1].kind, nodes[2].kind) else nodes[1].kind
        elif op == "lookup":
            kind = "f"
        elif op in ("add", "sub", "mul", "neg", "abs", "max", "min") and all(n.kind == "i" for n in nodes):
            kind = "i"
        else:
            kind = "f"
        return self._intern((op, *(n.index for n in nodes)), kind, nodes)

    def _intern(self, key: tuple, kind: str, args: tuple | None = None) -> Expr:
        found = self._table.get(key)
        if found is None:
            op = key[0]
            found = Expr(self, op, args if args is not None else key[-1:], kind, len(self.nodes))
            self.nodes.append(found)
            self._table[key] = found
        return found


def is_symbolic(*values: Any) -> bool:
    return any(isinstance(v, (Expr, VecExpr)) for v in values)
