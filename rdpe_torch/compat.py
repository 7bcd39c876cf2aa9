"""Drop-in replacements with other libraries' defaults.

:func:`radius_graph` is ``torch_cluster.radius_graph``: the same signature *and* defaults,
``max_num_neighbors=32`` included. Where torch-cluster keeps an implementation-defined subset of
a point's neighbors beyond 32, this keeps the 32 nearest (ties in cell order). The exact
default of :func:`rdpe_torch.radius_graph` (every neighbor) is usually what a model wants.
"""

from __future__ import annotations

from typing import Literal

from torch import Tensor

from .spatial.radius_graph import radius_graph as _radius_graph


def radius_graph(x: Tensor, r: float, batch: Tensor | None = None, loop: bool = False, max_num_neighbors: int = 32,
                 flow: Literal["source_to_target", "target_to_source"] = "source_to_target", num_workers: int = 1,
                 batch_size: int | None = None) -> Tensor:
    """``torch_cluster.radius_graph`` with its defaults (at most 32 neighbors per point, the nearest)."""
    return _radius_graph(x, r, batch, loop, max_num_neighbors, flow, num_workers, batch_size)
