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
    ``[0, 3^action_size)``); raises a ``ValueError`` naming ``action`` for anything else."""
    if index.dtype.is_floating_point or index.dtype == torch.bool:
        if not bool((index == index.round()).all()):
            raise ValueError(f"action: expected integer choices in [0, {num_choices(action_size)}), got {index.dtype} "
                             f"values that are not whole numbers")
        index = index.round().to(torch.int64)
    index = index.to(torch.int64)
    n = num_choices(action_size)
    if index.numel() and not bool(((index >= 0) & (index < n)).all()):
        raise ValueError(f"action: expected integer choices in [0, {n}), got values from {int(index.min())} to "
                         f"{int(index.max())}")
    table = torch.tensor(DIGIT_TO_ACTION, dtype=dtype, device=index.device)
    digits = []
    for axis in range(action_size):
        place = 3 ** (action_size - 1 - axis)
        digits.append(table[(index // place) % 3])
    return torch.stack(digits, -1)
