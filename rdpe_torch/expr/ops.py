"""The functions a pair term may call, each working on torch tensors and on traced expressions.

In the torch backend a pair scalar is a tensor ``[..., 1]`` and a pair vector ``[..., D]``, so
scalars broadcast over vectors; in the fused backend both are :mod:`~rdpe_torch.expr.nodes`
nodes. A pair function written with these and Python's operators is the single definition
both backends run.
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor

from .dual import Dual, mul
from .nodes import Expr, Tracer, Unsupported, VecExpr, is_symbolic


def _tracer(*values: Any) -> Tracer:
    for v in values:
        if isinstance(v, Expr):
            return v.tracer
        if isinstance(v, VecExpr):
            return v.components[0].tracer
    raise AssertionError("no traced value")


_MATH = {"sqrt": math.sqrt, "exp": math.exp, "log": math.log, "sin": math.sin, "cos": math.cos,
         "floor": math.floor, "tanh": math.tanh, "atan": math.atan, "abs": abs}


def _derivative(op: str, x: Any, fx: Any) -> Any:
    """``d op(x) / dx`` given ``x`` and ``fx = op(x)``, in the ops of this module."""
    if op == "sqrt":
        return 0.5 / fx
    if op == "exp":
        return fx
    if op == "log":
        return 1.0 / x
    if op == "sin":
        return cos(x)
    if op == "cos":
        return -sin(x)
    if op == "tanh":
        return 1.0 - fx * fx
    if op == "atan":
        return 1.0 / (1.0 + x * x)
    if op == "abs":
        sign = where(x < 0, -1.0, 1.0)
        return sign.to(x.dtype) if isinstance(x, Tensor) else sign
    return 0  # floor: piecewise constant


def _unary(op: str, x: Any, torch_fn) -> Any:
    if isinstance(x, Dual):
        fx = _unary(op, x.value, torch_fn)
        slope = 0 if isinstance(x.slope, (int, float)) and x.slope == 0 else mul(_derivative(op, x.value, fx), x.slope)
        return Dual(fx, slope)
    if isinstance(x, VecExpr):
        return VecExpr(tuple(_unary(op, c, torch_fn) for c in x.components))
    if isinstance(x, Expr):
        return x.tracer.node(op, x)
    if isinstance(x, (int, float)):  # a parameter given as a number
        return _MATH[op](x)
    return torch_fn(x)


def where(cond: Any, a: Any, b: Any) -> Any:
    """``a`` where ``cond`` holds, else ``b`` (vectors component-wise; duals value and slope alike)."""
    if isinstance(a, Dual) or isinstance(b, Dual):
        (va, sa), (vb, sb) = Dual.parts(a), Dual.parts(b)
        both_zero = all(isinstance(s, (int, float)) and s == 0 for s in (sa, sb))
        return Dual(where(cond, va, vb), 0 if both_zero else where(cond, sa, sb))
    if is_symbolic(cond, a, b):
        if isinstance(cond, VecExpr):
            raise Unsupported("a vector condition")
        if isinstance(a, VecExpr) or isinstance(b, VecExpr):
            n = len((a if isinstance(a, VecExpr) else b).components)
            ca = a.components if isinstance(a, VecExpr) else (a,) * n
            cb = b.components if isinstance(b, VecExpr) else (b,) * n
            return VecExpr(tuple(where(cond, x, y) for x, y in zip(ca, cb)))
        t = _tracer(cond, a, b)
        return t.node("where", cond, a, b)
    if not isinstance(a, Tensor) and not isinstance(b, Tensor):
        dtype = torch.get_default_dtype()
        a = torch.as_tensor(a, dtype=dtype, device=cond.device)
    return torch.where(cond, a, b)


def sqrt(x: Any) -> Any:
    return _unary("sqrt", x, torch.sqrt)


def exp(x: Any) -> Any:
    return _unary("exp", x, torch.exp)


def log(x: Any) -> Any:
    return _unary("log", x, torch.log)


def sin(x: Any) -> Any:
    return _unary("sin", x, torch.sin)


def cos(x: Any) -> Any:
    return _unary("cos", x, torch.cos)


def floor(x: Any) -> Any:
    return _unary("floor", x, torch.floor)


def tanh(x: Any) -> Any:
    return _unary("tanh", x, torch.tanh)


def atan(x: Any) -> Any:
    return _unary("atan", x, torch.atan)


def absolute(x: Any) -> Any:
    return _unary("abs", x, torch.abs)


def maximum(a: Any, b: Any) -> Any:
    """Element-wise maximum (either may be a number; a dual takes the slope of the larger)."""
    if isinstance(a, Dual) or isinstance(b, Dual):
        (va, _), (vb, _) = Dual.parts(a), Dual.parts(b)
        return where(va >= vb, a, b)
    if is_symbolic(a, b):
        return _tracer(a, b).node("max", a, b)
    if not isinstance(a, Tensor):
        return torch.clamp(b, min=a)
    if not isinstance(b, Tensor):
        return torch.clamp(a, min=b)
    return torch.maximum(a, b)


def minimum(a: Any, b: Any) -> Any:
    """Element-wise minimum (either may be a number; a dual takes the slope of the smaller)."""
    if isinstance(a, Dual) or isinstance(b, Dual):
        (va, _), (vb, _) = Dual.parts(a), Dual.parts(b)
        return where(va <= vb, a, b)
    if is_symbolic(a, b):
        return _tracer(a, b).node("min", a, b)
    if not isinstance(a, Tensor):
        return torch.clamp(b, max=a)
    if not isinstance(b, Tensor):
        return torch.clamp(a, max=b)
    return torch.minimum(a, b)


def clamp(x: Any, lo: Any = None, hi: Any = None) -> Any:
    """``x`` limited to ``[lo, hi]`` (either bound may be None)."""
    if lo is not None:
        x = maximum(x, lo)
    if hi is not None:
        x = minimum(x, hi)
    return x


def dot(a: Any, b: Any) -> Any:
    """The dot product of two pair vectors (a pair scalar)."""
    if isinstance(a, VecExpr) and isinstance(b, VecExpr):
        total = a.components[0] * b.components[0]
        for x, y in zip(a.components[1:], b.components[1:]):
            total = total + x * y
        return total
    if is_symbolic(a, b):
        raise Unsupported("dot of a vector and a scalar")
    return (a * b).sum(-1, keepdim=True)


def as_float(cond: Any) -> Any:
    """1.0 where ``cond`` holds, else 0.0."""
    if isinstance(cond, Expr):
        return cond.tracer.node("where", cond, 1.0, 0.0)
    return cond.to(torch.get_default_dtype()) if not isinstance(cond, Tensor) else cond.float()
