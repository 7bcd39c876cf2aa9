"""Pair expressions that run on torch tensors and trace into generated kernels (see :mod:`.ops`)."""

from .nodes import Expr, Tracer, Unsupported, VecExpr, is_symbolic
from .ops import absolute, as_float, atan, clamp, cos, dot, exp, floor, log, maximum, minimum, sin, sqrt, tanh, where

__all__ = [
    "Expr", "Tracer", "Unsupported", "VecExpr", "absolute", "as_float", "atan", "clamp", "cos", "dot", "exp", "floor",
    "is_symbolic", "log", "maximum", "minimum", "sin", "sqrt", "tanh", "where",
]
