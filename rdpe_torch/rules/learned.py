"""A pair interaction whose force comes from a user ``torch.nn.Module``, for fitting forces to data."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor, nn

from .base import NeighborRule
from .checks import scalar
from .context import StepContext
from .flocking import smooth_window


def pair_feature_size(dim: int, num_types: int | None = None, inputs: str = "all") -> int:
    """Width of the per-pair features :class:`LearnedPairForce` feeds its model."""
    return (1 + 2 * dim if inputs == "all" else 1) + (2 * num_types if num_types else 0)


@dataclass(frozen=True, eq=False)
class LearnedPairForce(NeighborRule):
    """Pair forces from ``model``, within ``radius``.

    Per pair (i, j) the model sees ``[d, x_j - x_i, v_j - v_i, onehot(type_i), onehot(type_j)]``
    (``inputs="distance"``: only ``d`` and the types; the types only when ``num_types`` is
    given), ``pair_feature_size(D, num_types, inputs)`` numbers,
    and returns either one number, the force along ``u_ij`` (``output="radial"``: positive
    attracts; symmetric in the pair when the model's value depends on d and the unordered types,
    and then momentum is conserved), or D numbers, the force vector (``output="vector"``). With
    ``smooth`` (default) the force is multiplied by ``(1 - (d/R)^2)^2``, so it vanishes with zero
    slope at the radius. The acceleration of i is the sum over its neighbors.

    Empty (padding) slots are given the features of a pair at distance ``radius`` before the
    model sees them, so a model singular at d = 0 (e.g. one scaled by 1/d^6) stays finite there,
    in value and gradient; real coincident pairs are the model's to handle. The model's
    parameters must be on the scene's device; wrap the simulation in
    :class:`rdpe_torch.SimModule` to train them.
    """

    model: nn.Module = None  # type: ignore[assignment]
    radius: float | Tensor = scalar(0.1, "positive")
    num_types: int | None = None
    output: Literal["radial", "vector"] = "radial"
    smooth: bool = True
    inputs: Literal["all", "distance"] = "all"

    def __post_init__(self) -> None:
        if not isinstance(self.model, nn.Module):
            raise TypeError(f"LearnedPairForce.model: expected a torch.nn.Module, got {type(self.model).__name__}")
        if self.output not in ("radial", "vector"):
            raise ValueError(f"LearnedPairForce.output: expected 'radial' or 'vector', got {self.output!r}")
        if self.inputs not in ("all", "distance"):
            raise ValueError(f"LearnedPairForce.inputs: expected 'all' or 'distance', got {self.inputs!r}")

    def requires(self) -> frozenset[str]:
        return frozenset({"type"}) if self.num_types else frozenset()

    def validate(self, scene) -> None:
        super().validate(scene)
        for name, param in self.model.named_parameters():
            if param.device != scene.device:
                raise ValueError(f"LearnedPairForce.model: parameter {name} is on {param.device}, the scene on {scene.device}")
        if self.num_types is not None and (not isinstance(self.num_types, int) or self.num_types < 1):
            raise ValueError(f"LearnedPairForce.num_types: expected None or a positive int, got {self.num_types!r}")

    def features(self, ctx: StepContext, p) -> Tensor:
        parts = [p.dist[..., None]]
        if self.inputs == "all":
            parts += [p.disp, p.vel - ctx.state.vel[:, :, None, :]]
        if self.num_types:
            types = ctx.state.type
            own = nn.functional.one_hot(types, self.num_types)[:, :, None, :].expand(*p.mask.shape, -1)
            other = nn.functional.one_hot(p.gather(types), self.num_types)
            parts += [own.to(ctx.dtype), other.to(ctx.dtype)]
        return torch.cat(parts, -1)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        features = self.features(ctx, p)
        # empty slots get the features of a pair at the radius, so the model (and its gradient)
        # never sees the padding's d = 0 (the double-where pattern at the model's boundary)
        at_radius = torch.zeros_like(features)
        at_radius[..., 0] = ctx.scalar(self.radius, 3)
        out = self.model(torch.where(p.mask[..., None], features, at_radius))
        expected = 1 if self.output == "radial" else ctx.scene.dim
        if out.shape != (*p.mask.shape, expected):
            raise ValueError(f"LearnedPairForce.model: returned shape {tuple(out.shape)}, expected {(*p.mask.shape, expected)}")
        force = p.unit * out if self.output == "radial" else out
        if self.smooth:
            force = force * smooth_window(p)[..., None]
        ctx.accelerate(p.sum(force))
