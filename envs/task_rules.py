"""Rules the tasks need that read a per-world point from an :class:`rdpe_torch.Input`.

The engine's point rules (``RepelFrom``, ``AttractTo``) take a point as a number vector or a
``[B, D]`` tensor, and vector parameters cannot be ``Input`` slots yet; binding a tensor and
changing it in place is the aliasing that pickling breaks. These rules read their point from a
per-particle input ``[B, N, D]`` instead (the environment sets it to the point broadcast over the
particles, ``point[:, None].expand(B, N, D)``, with ``Simulation.set_inputs``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from rdpe_torch import Input
from rdpe_torch.rules import Rule, scalar
from rdpe_torch.rules.vector_math import safe_unit


@dataclass(frozen=True, eq=False)
class PointForce(Rule):
    """A push away from (``strength > 0``) or pull toward (``strength < 0``) a point given each
    step, fading linearly to 0 at ``radius``: acceleration ``strength * (R - d) / R`` along the
    unit vector from the point to the particle (scene units / s^2).

    Args:
        point: ``Input(name, per_particle=D)``: each particle's point (scene units).
        strength: acceleration at the point.
        radius: reach (scene units; inf: everywhere, no fading).
    """

    point: Input = None  # type: ignore[assignment]
    strength: float = scalar(1.0)
    radius: float = math.inf

    def validate(self, scene) -> None:
        super().validate(scene)
        if not isinstance(self.point, Input) or self.point.per_particle != scene.dim:
            raise ValueError(f"PointForce.point: expected Input(name, per_particle={scene.dim}), got {self.point!r}")
        if not (isinstance(self.radius, (int, float)) and self.radius > 0):
            raise ValueError(f"PointForce.radius: expected a positive number, got {self.radius!r}")

    def apply(self, ctx) -> None:
        unit, d, ok = safe_unit(ctx.state.pos - ctx.inputs[self.point.name], 1e-3)
        if math.isfinite(self.radius):
            fall = torch.where(ok & (d < self.radius), (self.radius - d) / self.radius, 0.0)
        else:
            fall = ok.to(d.dtype)
        accel = unit * (fall * ctx.scalar(self.strength, 2))[..., None]
        ctx.accelerate(torch.where(ctx.alive()[..., None], accel, 0.0))


def broadcast_point(point: torch.Tensor, num_particles: int) -> torch.Tensor:
    """``[B, D]`` -> ``[B, N, D]`` (a view), the shape of a per-particle point input."""
    return point[:, None, :].expand(point.shape[0], num_particles, point.shape[1])
