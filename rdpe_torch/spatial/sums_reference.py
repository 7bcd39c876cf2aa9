"""The torch twin of the fused Triton neighbor sums (:mod:`rdpe_torch.spatial.triton_sums`).

The same sums, term by term and with the same masks, computed from the exact neighbor lists of
the step (:class:`~rdpe_torch.rules.base.PairGeometry`). It runs anywhere, so the tests on the
CPU exercise the fused path of the rules (their ``fused_terms`` and the formulas they apply
to the sums) and the GPU suite checks the Triton kernel against it.
"""

from __future__ import annotations

import torch
from torch import Tensor

from ..rules.base import PairGeometry, pair_distance, pair_unit, world_view


def neighbor_sums_reference(geometry: PairGeometry, vel: Tensor, radii: dict[str, Tensor | float]) -> dict[str, Tensor]:
    """``{kind: sums}`` as :func:`~rdpe_torch.spatial.triton_sums.neighbor_sums` returns them.

    Args:
        geometry: the step's neighbor lists (``[B, N, K]`` views), at a radius at least as large
            as every radius in ``radii``.
        vel: ``[B, N, D]`` start-of-step velocities.
        radii: per kind, a number or a ``[B]`` tensor.
    """
    b, n, k = geometry.valid.shape
    d2, disp, valid = geometry.dist2, geometry.disp, geometry.valid
    dim = disp.shape[-1]
    dist = pair_distance(d2)
    unit = pair_unit(disp, d2, dist)

    def within(kind: str) -> tuple[Tensor, Tensor | float]:
        r = world_view(radii[kind], 3)
        return valid & (d2 < r * r), r

    def total(values: Tensor, mask: Tensor) -> Tensor:
        return torch.where(mask[..., None], values, 0.0).sum(2)

    out: dict[str, Tensor] = {}
    if any(kind in radii for kind in ("alignment", "collision")):
        vel_j = vel.reshape(b * n, dim).index_select(0, geometry.index.reshape(-1)).reshape(b, n, k, dim)
    if "separation" in radii:
        m, r = within("separation")
        m = m & (dist > 1e-4)
        out["separation"] = total(unit * ((r - dist) / r)[..., None], m)
    if "cohesion" in radii:
        m, _ = within("cohesion")
        out["cohesion"] = (total(disp, m), m.sum(2).to(disp.dtype))
    if "alignment" in radii:
        m, _ = within("alignment")
        out["alignment"] = (total(vel_j, m), m.sum(2).to(disp.dtype))
    if "collision" in radii:
        m, r = within("collision")
        m = m & (dist > 1e-4)
        approach = -((vel_j - vel[:, :, None, :]) * unit).sum(-1)
        push = approach.clamp(min=0.0)
        out["collision"] = (total(-unit * push[..., None], m), total(-unit * (r - dist)[..., None], m))
    if "count" in radii:
        m, _ = within("count")
        out["count"] = m.sum(2).to(disp.dtype)
    return out
