"""Pair geometry, defined once for the torch paths and the generated kernels.

Each function here is written with :mod:`rdpe_torch.expr.ops`, so it runs on torch tensors and
traces into a generated Triton kernel alike: the minimum image, the safe distance and the unit
vector have one definition each.
"""

from __future__ import annotations

from typing import Any

from ..expr.nodes import Tracer
from ..expr.ops import floor, sqrt, where
from ..expr.triton import emit_lines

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


def minimum_image_code(raw: str, length: str, out: str) -> str:
    """One line of Triton that sets ``out`` to :func:`minimum_image` of the variables ``raw`` and
    ``length``: the generated kernels' minimum image is this function, not a copy of it."""
    tracer = Tracer()
    d, period = tracer.leaf("raw"), tracer.leaf("length")
    lines, result = emit_lines(minimum_image(d, period), {d: raw, period: length}, prefix=f"{out}_mi")
    return "; ".join(lines + [f"{out} = {result}"])
