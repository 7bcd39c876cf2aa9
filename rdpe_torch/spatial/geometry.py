"""Pair geometry, defined once for the torch paths and the generated kernels.

Each function here is written with :mod:`rdpe_torch.expr.ops`, so it runs on torch tensors and
traces into a generated Triton kernel alike: the minimum image, the safe distance and the unit
vector have one definition each.
"""

from __future__ import annotations

from typing import Any

from ..expr.ops import floor, sqrt, where

EPS_DIST2 = 1e-24
"""Squared distances at or below this count as coincident (direction undefined, taken as 0)."""


def minimum_image(d: Any, length: Any) -> Any:
    """A coordinate difference mapped to its nearest periodic image, ``d - L floor(d / L + 1/2)``
    (a difference of exactly ``L / 2`` maps to ``-L / 2``)."""
    return d - length * floor(d / length + 0.5)


def pair_distance(dist2: Any) -> Any:
    """Distances from squared distances, 0 for coincident pairs, with finite gradients everywhere
    (the double ``where``: the square root never sees a zero)."""
    apart = dist2 > EPS_DIST2
    return where(apart, sqrt(where(apart, dist2, 1.0)), 0.0)


def pair_unit(disp: Any, dist2: Any, dist: Any) -> Any:
    """Unit vectors ``disp / dist`` (``dist2`` and ``dist`` broadcast against ``disp``), 0 for coincident pairs."""
    apart = dist2 > EPS_DIST2
    return where(apart, disp / where(apart, dist, 1.0), 0.0)
