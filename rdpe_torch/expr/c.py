"""Traced expressions as C source: the CPU twin of :mod:`rdpe_torch.expr.triton`.

:class:`CEmitter` writes expression nodes (:mod:`rdpe_torch.expr.nodes`) as C declarations at
two levels: query-level nodes (per particle: own values, per-world parameters and what depends
only on them) into :attr:`~CEmitter.outer`, emitted once before the neighbor loop, and
pair-level nodes into :attr:`~CEmitter.inner`, inside it. Leaves are read where first used.

Types follow the node kinds: ``"f"`` is ``real`` (a ``typedef`` of ``float`` or ``double``, the
kernel's dtype), ``"b"`` is ``int`` holding 0 or 1, ``"i"`` is ``int64_t``. Float constants are
written as the double Python holds, cast to ``real`` (``(real)0.1``: rounded once to float32, as
torch casts a Python scalar). Integer and bool operands of float operations are converted to
``real`` first (torch's type promotion). ``max``/``min`` propagate NaN as ``torch.maximum`` does.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .nodes import Expr, Unsupported

QUERY, PAIR = 1, 2
"""Levels of an emitted value: per query particle, or per candidate pair."""

_CTYPE = {"f": "real", "b": "int", "i": "int64_t"}
_ARITH = {"add": "+", "sub": "-", "mul": "*", "div": "/"}
_COMPARE = {"lt": "<", "le": "<=", "gt": ">", "ge": ">=", "eq": "==", "ne": "!="}
_MATH = ("sqrt", "exp", "log", "sin", "cos", "floor", "tanh", "atan")

PRELUDE = """\
static inline real rdpe_max(real a, real b) { return a != a ? a : (b != b ? b : (a < b ? b : a)); }
static inline real rdpe_min(real a, real b) { return a != a ? a : (b != b ? b : (b < a ? b : a)); }
static inline int64_t rdpe_imax(int64_t a, int64_t b) { return a < b ? b : a; }
static inline int64_t rdpe_imin(int64_t a, int64_t b) { return b < a ? b : a; }
"""
"""Helpers the emitted code calls (after ``typedef ... real;``)."""

Leaf = Callable[[str], tuple[str, int, "str | None"]]
"""``leaf(name) -> (variable, level, load)``: ``load`` (C code) initialises the variable where it
is first used (None: the variable exists already)."""


def literal(value: Any, kind: str) -> str:
    """A constant of ``kind`` as C code."""
    if kind == "b":
        return "1" if value else "0"
    if kind == "i":
        return f"((int64_t){int(value)})"
    return f"((real){float(value)!r})"


class CEmitter:
    """Writes nodes as C declarations.

    Args:
        leaf: see :data:`Leaf`.
        lookup: ``lookup(slot, [type_i ref, type_j ref], inside) -> code`` for table lookups (None: none allowed).
        real: ``"float"`` or ``"double"`` (picks the math functions: ``sqrtf`` or ``sqrt``).
        prefix: the prefix of generated variable names.
    """

    def __init__(self, leaf: Leaf, lookup: Callable[[int, list[str], bool], str] | None = None,
                 real: str = "double", prefix: str = "n") -> None:
        if real not in ("float", "double"):
            raise ValueError(f"CEmitter real: expected 'float' or 'double', got {real!r}")
        self.leaf, self.lookup, self.real, self.prefix = leaf, lookup, real, prefix
        self.names: dict[int, str] = {}
        self.level: dict[int, int] = {}  # 0 constant, QUERY or PAIR
        self.kinds: dict[int, str] = {}
        self.outer: list[str] = []
        self.inner: list[str] = []
        self.inner_nodes: list[int] = []  # the node of each line of ``inner``

    def ref(self, node: Any, kind: str | None = None) -> str:
        """The code that reads ``node`` (a node or a number), converted to ``kind`` if given."""
        if not isinstance(node, Expr):
            if isinstance(node, bool):
                code, have = literal(node, "b"), "b"
            elif isinstance(node, int):
                code, have = literal(node, "i"), "i"
            else:
                code, have = literal(node, "f"), "f"
        else:
            code, have = self.emit(node), node.kind
        if kind == "f" and have != "f":
            return f"((real){code})"
        return code

    def emit(self, node: Expr) -> str:
        """The variable (or literal) holding ``node``, emitting it and what it needs first."""
        if node.index in self.names:
            return self.names[node.index]
        if node.op == "const":
            self.names[node.index], self.level[node.index] = literal(node.args[0], node.kind), 0
            return self.names[node.index]
        if node.op == "leaf":
            name, level, load = self.leaf(node.args[0])
            if load is not None:
                self._line(level == PAIR, node, f"const {_CTYPE[node.kind]} {name} = {load};")
            self.names[node.index], self.level[node.index] = name, level
            return name
        args = node.args[1:] if node.op == "lookup" else node.args
        for a in args:
            self.emit(a)
        inside = max([QUERY] + [self.level[a.index] for a in args]) == PAIR
        code = self._code(node, args, inside)
        name = f"{self.prefix}{node.index}"
        self._line(inside, node, f"const {_CTYPE[node.kind]} {name} = {code};")
        self.names[node.index] = name
        self.level[node.index] = PAIR if inside else QUERY
        return name

    def _line(self, inside: bool, node: Expr, line: str) -> None:
        if inside:
            self.inner.append(line)
            self.inner_nodes.append(node.index)
        else:
            self.outer.append(line)

    def _fn(self, name: str) -> str:
        if name == "abs":
            name = "fabs"
        return name + "f" if self.real == "float" else name

    def _code(self, node: Expr, args: tuple, inside: bool) -> str:
        op, kind = node.op, node.kind
        if op in _ARITH:
            want = "i" if kind == "i" else "f"
            return f"({self.ref(args[0], want)} {_ARITH[op]} {self.ref(args[1], want)})"
        if op in _COMPARE:
            want = "f" if "f" in (args[0].kind, args[1].kind) else None
            return f"({self.ref(args[0], want)} {_COMPARE[op]} {self.ref(args[1], want)})"
        if op in ("and", "or"):
            bad = [a.kind for a in args if a.kind != "b"]
            if bad:
                raise Unsupported(f"{op} of a non-bool ({bad[0]!r}) value")
            return f"({self.ref(args[0])} {'&' if op == 'and' else '|'} {self.ref(args[1])})"
        if op == "not":
            return f"(!{self.ref(args[0])})"
        if op == "neg":
            return f"(-{self.ref(args[0], 'i' if kind == 'i' else 'f')})"
        if op == "abs":
            return f"llabs({self.ref(args[0])})" if kind == "i" else f"{self._fn('abs')}({self.ref(args[0], 'f')})"
        if op in _MATH:
            return f"{self._fn(op)}({self.ref(args[0], 'f')})"
        if op == "where":
            want = "f" if kind == "f" else None
            return f"({self.ref(args[0])} ? {self.ref(args[1], want)} : {self.ref(args[2], want)})"
        if op in ("max", "min"):
            if kind == "i":
                return f"rdpe_i{op}({self.ref(args[0])}, {self.ref(args[1])})"
            return f"rdpe_{op}({self.ref(args[0], 'f')}, {self.ref(args[1], 'f')})"
        if op == "lookup" and self.lookup is not None:
            return self.lookup(node.args[0].args[0], [self.ref(a) for a in args], inside)
        raise Unsupported(f"the C kernel has no {op!r}")


def emit_lines(expr: Expr, names: dict[Expr, str], real: str, prefix: str) -> tuple[list[str], str]:
    """Straight-line C for ``expr`` whose leaves are the given variables: (declarations, result)."""
    by_leaf = {leaf.args[0]: name for leaf, name in names.items()}
    em = CEmitter(lambda leaf: (by_leaf[leaf], QUERY, None), real=real, prefix=prefix)
    result = em.emit(expr)
    return em.outer, result
