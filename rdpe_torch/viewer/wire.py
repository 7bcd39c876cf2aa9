"""What a frame costs on the way out: the device-to-host copy and the arrays handed to viser.

``handle.points = array`` in viser casts the array, compares it with the stored one element by
element (numpy compares float16 one element at a time: about 0.7 ms for 100k points on this
project's CPU, twice a frame) and copies it twice. :func:`assign` compares bytes instead and
stores the frame's array itself: the viewer's frame arrays are fresh each frame and never written
after they are handed over, so the stored and the queued array may be one object.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor


def to_host(tensor: Tensor) -> Tensor:
    """``tensor`` on the CPU: from a CUDA device through page-locked memory (one copy the device's
    copy engine makes at full speed; torch's pinned-memory cache reuses the buffers), else as is."""
    if tensor.device.type != "cuda":
        return tensor.cpu()
    host = torch.empty(tensor.shape, dtype=tensor.dtype, pin_memory=True)
    host.copy_(tensor, non_blocking=True)
    torch.cuda.current_stream(tensor.device).synchronize()
    return host


def assign(handle: Any, name: str, value: np.ndarray) -> None:
    """``handle.<name> = value`` for an array property of a viser scene handle, without viser's
    element-wise comparison and copies. ``value`` must not be written afterwards. Falls back to
    viser's own assignment where the stored value is not an array of the same shape and dtype
    (the first frame, a change of count) or the handle does not look as expected."""
    impl = getattr(handle, "_impl", None)
    props = getattr(impl, "props", None)
    current = getattr(props, name, None)
    value = np.ascontiguousarray(value)
    if (not isinstance(current, np.ndarray) or current.shape != value.shape or current.dtype != value.dtype
            or getattr(impl, "removed", True) or not hasattr(handle, "_queue_update")):
        setattr(handle, name, value)
        return
    if current.data.contiguous and np.array_equal(current.view(np.uint8), value.view(np.uint8)):
        return
    setattr(props, name, value)
    handle._queue_update(name, value)
    hook = getattr(handle, "_on_prop_assigned", None)
    if hook is not None:
        hook(name)
