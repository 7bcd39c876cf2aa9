"""Discrete actions for the multi-agent tasks, as VMAS's ``continuous_actions=False``.

VMAS's default discretisation gives each agent one categorical action of ``3^A`` choices (A the
action size): the flat index's base-3 digits, the first axis most significant, each digit
``0`` (stay), ``1`` (decrement) or ``2`` (increment) on its axis, i.e. ``0``, ``-u_range`` or
``+u_range`` (VMAS's ``Environment._set_action``). The tasks' continuous actions are normalised
to ``[-1, 1]`` per axis and mapped onto the same range, so a discrete action here is the
normalised action ``0``, ``-1`` or ``+1`` per axis: the same force as in VMAS.
"""

from __future__ import annotations

import torch
from torch import Tensor

DIGIT_TO_ACTION = (0.0, -1.0, 1.0)
"""A base-3 digit's normalised action on its axis: stay, decrement, increment."""


def num_choices(action_size: int) -> int:
    """The categorical size of an agent's discrete action: ``3 ** action_size``."""
    return 3 ** int(action_size)


def to_continuous(index: Tensor, action_size: int, dtype: torch.dtype = torch.float32) -> Tensor:
    """Normalised continuous actions ``[..., action_size]`` of discrete ``index`` ``[...]`` (ints in
    ``[0, 3^action_size)``, or floats with whole values). On the CPU anything else raises a
    ``ValueError`` naming ``action``; on an accelerator (no host synchronization per step) an
    out-of-range choice gives NaN actions, which the environment's finite check reports."""
    n = num_choices(action_size)
    if index.dtype == torch.bool:
        raise ValueError(f"action: expected integer choices in [0, {n}), got a bool tensor")
    checked = index.device.type == "cpu"  # elsewhere a check would synchronize every step with the host
    if index.dtype.is_floating_point:
        if checked and not bool((index == index.round()).all()):
            raise ValueError(f"action: expected integer choices in [0, {n}), got {index.dtype} values that are not "
                             f"whole numbers")
        index = index.round()
    index = index.to(torch.int64)
    if checked and index.numel() and not bool(((index >= 0) & (index < n)).all()):
        raise ValueError(f"action: expected integer choices in [0, {n}), got values from {int(index.min())} to "
                         f"{int(index.max())}")
    if not checked:  # an out-of-range choice becomes NaN, which the env's finite check reports
        index = torch.where((index >= 0) & (index < n), index, -1)
    table = torch.tensor(DIGIT_TO_ACTION, dtype=dtype, device=index.device)
    digits = []
    for axis in range(action_size):
        place = 3 ** (action_size - 1 - axis)
        digits.append(table[(index.clamp(min=0) // place) % 3])
    out = torch.stack(digits, -1)
    return out if checked else torch.where((index >= 0)[..., None], out, torch.nan)
