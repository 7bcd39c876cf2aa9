"""Declared rule parameters and their checks.

A rule's fields say what they accept with :func:`scalar` and :func:`vector`; ``Rule.validate``
checks every declared field against the scene, with errors that name the rule and the field::

    radius: float | Tensor = scalar(0.05, check="positive")

A scalar is a number, a tensor ``()``/``[1]``/``[B]`` on the scene's device and dtype, or an
:class:`~rdpe_torch.params.Input`; a vector is D numbers or a ``[D]``/``[B, D]`` tensor. Tensor
values are checked too (finite, and the constraint), once, when the rule is bound to a scene:
at construction and in ``set_params``, not every step.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, field
from typing import TYPE_CHECKING, Any, Literal, Sequence

import torch
from torch import Tensor

from ..params import Input

if TYPE_CHECKING:
    from ..scene import Scene

Check = Literal["any", "positive", "nonnegative", "fraction"]


def scalar(default: Any, check: Check = "any", *, optional: bool = False) -> Any:
    """A dataclass field holding a per-world scalar parameter (checked by ``Rule.validate``)."""
    return field(default=default, metadata={"param": "scalar", "check": check, "optional": optional})


def vector(default: Any = MISSING, *, optional: bool = False) -> Any:
    """A dataclass field holding a D-vector parameter (checked by ``Rule.validate``); required
    when no default is given."""
    return field(default=default, metadata={"param": "vector", "optional": optional})


def _name(rule: Any, name: str) -> str:
    return f"{type(rule).__name__}.{name}"


def check_scalar(rule: Any, name: str, value: Any, scene: "Scene", *, positive: bool = False,
                 nonnegative: bool = False, check: Check = "any") -> None:
    """A number, an :class:`Input`, or a tensor ``()``/``[1]``/``[B]`` on the scene's device and dtype."""
    where = _name(rule, name)
    check = "positive" if positive else "nonnegative" if nonnegative else check
    if isinstance(value, Input):
        _check_number(where, value.default, check)
        return
    if isinstance(value, bool):
        raise TypeError(f"{where}: expected a number or a tensor, got a bool")
    if isinstance(value, (int, float)):
        _check_number(where, value, check)
        return
    if not isinstance(value, Tensor):
        raise TypeError(f"{where}: expected a number or a tensor of shape [B], got {type(value).__name__}")
    if value.shape not in ((), (1,), (scene.num_worlds,)):
        raise ValueError(f"{where}: expected shape () or [B] = ({scene.num_worlds},), got {tuple(value.shape)}")
    check_tensor(where, value, scene)
    _check_values(where, value, check)


def check_vector(rule: Any, name: str, value: Any, scene: "Scene") -> None:
    """D numbers, or a tensor ``[D]`` or ``[B, D]`` on the scene's device and dtype."""
    where = _name(rule, name)
    d, b = scene.dim, scene.num_worlds
    if isinstance(value, Tensor):
        if value.shape not in ((d,), (1, d), (b, d)):
            raise ValueError(f"{where}: expected shape [D] = ({d},) or [B, D] = ({b}, {d}), got {tuple(value.shape)}")
        check_tensor(where, value, scene)
        _check_values(where, value, "any")
        return
    if not isinstance(value, Sequence) or len(value) != d or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise ValueError(f"{where}: expected {d} numbers (one per axis) or a tensor, got {value!r}")
    if not all(math.isfinite(v) for v in value):
        raise ValueError(f"{where}: expected finite numbers, got {value!r}")


def check_tensor(where: str, value: Tensor, scene: "Scene") -> None:
    if value.device != scene.device:
        raise ValueError(f"{where}: tensor on {value.device}, but the scene is on {scene.device}")
    if value.dtype != scene.dtype:
        raise ValueError(f"{where}: tensor of dtype {value.dtype}, but the scene uses {scene.dtype}")


def _check_number(where: str, value: float, check: Check) -> None:
    if not math.isfinite(value):
        raise ValueError(f"{where}: expected a finite number, got {value}")
    if check == "positive" and not value > 0:
        raise ValueError(f"{where}: expected a positive number, got {value}")
    if check == "nonnegative" and value < 0:
        raise ValueError(f"{where}: expected a non-negative number, got {value}")
    if check == "fraction" and not 0 <= value <= 1:
        raise ValueError(f"{where}: expected a number in [0, 1], got {value}")


def _check_values(where: str, value: Tensor, check: Check) -> None:
    """The tensor's values (one host synchronization)."""
    v = value.detach()
    if v.numel() == 0:
        return
    if not bool(torch.isfinite(v).all()):
        raise ValueError(f"{where}: the tensor holds non-finite values")
    low = float(v.min())
    if check == "positive" and not low > 0:
        raise ValueError(f"{where}: expected positive values, got a minimum of {low}")
    if check in ("nonnegative", "fraction") and low < 0:
        raise ValueError(f"{where}: expected non-negative values, got a minimum of {low}")
    if check == "fraction" and float(v.max()) > 1:
        raise ValueError(f"{where}: expected values in [0, 1], got a maximum of {float(v.max())}")


def world_view(value: Any, ndim: int) -> Any:
    """A per-world parameter shaped to broadcast against ``[B, ...]`` tensors of ``ndim`` dims."""
    if not isinstance(value, Tensor) or value.dim() == 0:
        return value
    return value.reshape(value.shape[0], *([1] * (ndim - 1)))
