"""Traced expressions as Triton source, and compiling generated Triton source.

:class:`TritonEmitter` writes expression nodes (:mod:`rdpe_torch.expr.nodes`) as Triton
assignments at two levels: query-level nodes (per particle of a block) before the loops, and
pair-level nodes (per tile of candidates) inside them; a query-level value used inside is
broadcast once (``name_b = name[:, None]``). :func:`compile_source` turns generated source into
a jitted kernel (Triton reads a kernel's source from its file, so the source is written once to
a cache folder and imported).
"""

from __future__ import annotations

import importlib.util
import os
import sys
import tempfile
from typing import Any, Callable

from .nodes import Expr, Unsupported

QUERY, PAIR = 1, 2
"""Levels of an emitted value: per particle of a block, or per pair of a tile."""

_BINARY = {"add": "+", "sub": "-", "mul": "*", "div": "/", "lt": "<", "le": "<=", "gt": ">", "ge": ">=",
           "eq": "==", "ne": "!=", "and": "&", "or": "|"}
_UNARY = {"sqrt": "tl.sqrt", "exp": "tl.exp", "log": "tl.log", "sin": "tl.sin", "cos": "tl.cos",
          "floor": "tl.floor", "abs": "tl.abs"}


class TritonEmitter:
    """Writes nodes as Triton assignments.

    Args:
        leaf: ``leaf(name) -> (variable, level)`` for each leaf the expressions use.
        lookup: ``lookup(slot, [index refs], inside) -> code`` for table lookups (None: none allowed).
        prefix: the prefix of generated variable names.
    """

    def __init__(self, leaf: Callable[[str], tuple[str, int]],
                 lookup: Callable[[int, list[str], bool], str] | None = None, prefix: str = "n") -> None:
        self.leaf, self.lookup, self.prefix = leaf, lookup, prefix
        self.names: dict[int, str] = {}
        self.level: dict[int, int] = {}  # 0 constant, QUERY or PAIR
        self.outer: list[str] = []
        self.inner: list[str] = []
        self.broadcast: dict[int, str] = {}

    def ref(self, node: Any, inside: bool) -> str:
        """The code that reads ``node`` (a node or a number) at the pair level (``inside``) or query level."""
        if not isinstance(node, Expr):
            return repr(node) if isinstance(node, bool) else repr(float(node))
        name = self.emit(node)
        if inside and self.level[node.index] == QUERY:
            self.broadcast[node.index] = name
            return name + "_b"
        return name

    def broadcasts(self) -> list[str]:
        return [f"{name}_b = {name}[:, None]" for _, name in sorted(self.broadcast.items())]

    def emit(self, node: Expr) -> str:
        if node.index in self.names:
            return self.names[node.index]
        if node.op == "const":
            value = node.args[0]
            self.names[node.index] = repr(value) if node.kind != "f" else repr(float(value))
            self.level[node.index] = 0
            return self.names[node.index]
        if node.op == "leaf":
            self.names[node.index], self.level[node.index] = self.leaf(node.args[0])
            return self.names[node.index]
        args = node.args[1:] if node.op == "lookup" else node.args
        for a in args:
            self.emit(a)
        inside = max([QUERY] + [self.level[a.index] for a in args]) == PAIR
        code = self._code(node, [self.ref(a, inside) for a in args], inside)
        name = f"{self.prefix}{node.index}"
        (self.inner if inside else self.outer).append(f"{name} = {code}")
        self.names[node.index] = name
        self.level[node.index] = PAIR if inside else QUERY
        return name

    def _code(self, node: Expr, refs: list[str], inside: bool) -> str:
        op = node.op
        if op in _BINARY:
            return f"({refs[0]} {_BINARY[op]} {refs[1]})"
        if op in _UNARY:
            return f"{_UNARY[op]}({refs[0]})"
        simple = {"neg": "(-{0})", "not": "({0} == 0)", "where": "tl.where({0}, {1}, {2})",
                  "max": "tl.maximum({0}, {1})", "min": "tl.minimum({0}, {1})",
                  "tanh": "(1.0 - 2.0 / (tl.exp(2.0 * {0}) + 1.0))"}
        if op in simple:
            return simple[op].format(*refs)
        if op == "lookup" and self.lookup is not None:
            return self.lookup(node.args[0].args[0], refs, inside)
        raise Unsupported(f"the fused kernel has no {op!r}")


def emit_lines(expr: Expr, names: dict[Expr, str], prefix: str) -> tuple[list[str], str]:
    """Straight-line code for ``expr`` whose leaves are the given variables: (lines, result name)."""
    by_leaf = {leaf.args[0]: name for leaf, name in names.items()}
    em = TritonEmitter(lambda leaf: (by_leaf[leaf], QUERY), prefix=prefix)
    result = em.emit(expr)
    return em.outer, result


# ----------------------------------------------------------------------------- compiling
_KERNELS: dict[str, Any] = {}


def interpreting() -> bool:
    """Whether Triton runs kernels in its CPU interpreter (``TRITON_INTERPRET=1``)."""
    return os.environ.get("TRITON_INTERPRET", "0") not in ("", "0")


def _kernel_dir() -> str:
    uid = os.getuid() if hasattr(os, "getuid") else 0
    path = os.path.join(tempfile.gettempdir(), f"rdpe_torch_kernels_{uid}")
    os.makedirs(path, exist_ok=True)
    return path


def compile_source(text: str, key: str, function: str) -> Any:
    """The jitted ``function`` of the generated module ``text`` (modules cached by ``key`` and the interpreter mode)."""
    mode = "interp" if interpreting() else "jit"
    cache_key = f"{key}_{mode}"
    module = _KERNELS.get(cache_key)
    if module is None:
        path = os.path.join(_kernel_dir(), f"{key}.py")
        if not os.path.exists(path):
            tmp = f"{path}.{os.getpid()}.tmp"
            with open(tmp, "w") as handle:
                handle.write(text)
            os.replace(tmp, path)
        name = f"rdpe_torch_generated_{key}_{mode}"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        _KERNELS[cache_key] = module
    return getattr(module, function)
