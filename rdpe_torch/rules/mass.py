"""Per-particle mass and density: ``Mass`` (accelerations divided by a mass channel) and
``DensityBuoyancy`` (lift from the difference to a medium's density)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..scene import Scene
from .actions import check_channel, read_float
from .base import Rule
from .checks import scalar
from .context import StepContext


@dataclass(frozen=True, eq=False)
class Mass(Rule):
    """``a = F / m``: the velocity change made by the rules before this one in the step is
    divided by ``max(m, 0.001)``, ``m`` the float channel ``channel`` (put it after the forces).

    rdpe's Mass (``rules.rs`` 5791-5798) multiplies the whole velocity by ``1 / m`` every frame
    (its comment assumes the velocity holds only this frame's change), so a particle of mass 2
    moving freely halves its speed each frame; here only this step's change is scaled, as the
    comment intends, and a free particle keeps its speed.
    """

    channel: str = "mass"

    def requires(self) -> frozenset[str]:
        return frozenset({self.channel})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_channel(self, "channel", self.channel, scene, kinds=("float",), components=(0,))

    def apply(self, ctx: StepContext) -> None:
        inv = 1.0 / read_float(ctx, self.channel).clamp(min=0.001)
        start = ctx.state.vel
        ctx.vel = start + (ctx.vel - start) * inv[..., None]


@dataclass(frozen=True, eq=False)
class DensityBuoyancy(Rule):
    """``v_y += (medium_density - ρ) · strength · dt``, ``ρ`` the float channel ``density``:
    lighter than the medium rises, denser sinks."""

    density: str = "density"
    medium_density: float | Tensor = scalar(1.0)
    strength: float | Tensor = scalar(1.0)

    def requires(self) -> frozenset[str]:
        return frozenset({self.density})

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        check_channel(self, "density", self.density, scene, kinds=("float",), components=(0,))

    def apply(self, ctx: StepContext) -> None:
        lift = (ctx.scalar(self.medium_density, 2) - read_float(ctx, self.density)) * ctx.scalar(self.strength, 2)
        up = torch.zeros_like(ctx.vel)
        up[..., 1] = lift * ctx.dt
        ctx.vel = ctx.vel + up
