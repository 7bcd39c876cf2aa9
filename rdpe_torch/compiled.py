"""``torch.compile`` of one object's method, cached for that object alone.

``torch.compile`` keeps its compiled graphs on the function's code object, guarded by the
identity of the objects the function reads (``self`` among them), and past a recompile limit
(``torch._dynamo.config.recompile_limit``, 8) it silently runs the function eagerly. Methods
shared by many instances (a physics per environment core, a task per simulation) would reach that
limit in one process, and an instance would then step uncompiled while another step of the same
scene is compiled: different kernels, different rounding. :func:`compile_method` gives each
bound method a code object of its own, so each instance has its own cache and limit.
"""

from __future__ import annotations

import types
from typing import Any, Callable

import torch


def compile_method(method: Callable, **options: Any) -> Callable:
    """``torch.compile(method, **options)`` for the bound ``method``, under a fresh copy of its code
    object (see the module docstring). The copy is compiled on its first call."""
    if not isinstance(method, types.MethodType):
        raise TypeError(f"method: expected a bound method, got {type(method).__name__}")
    func = method.__func__
    copy = types.FunctionType(func.__code__.replace(), func.__globals__, func.__name__, func.__defaults__,
                              func.__closure__)
    copy.__kwdefaults__ = func.__kwdefaults__
    copy.__qualname__ = func.__qualname__
    return torch.compile(types.MethodType(copy, method.__self__), **options)


def compiled_once(cache: dict[str, Callable], name: str, method: Callable, enabled: bool) -> Callable:
    """``method`` (bound) itself where not ``enabled`` or while an enclosing function is being
    compiled (inlined there: a nested compiled call would break its graph); else its
    :func:`compile_method` with static shapes, made at the first call and kept in ``cache``
    (the owner's) under ``name``."""
    if not enabled or torch.compiler.is_compiling():
        return method
    if name not in cache:
        cache[name] = compile_method(method, dynamic=False)
    return cache[name]
