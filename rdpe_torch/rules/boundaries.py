"""Boundaries. They act in the position stage, after ``x += v dt``, so every particle ends every
step inside the box, however far ``v dt`` carried it (rdpe checks before moving, so particles
can end a frame outside by up to ``|v| dt``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..constants import constant

from ..scene import Scene
from .base import Rule
from .checks import scalar
from .context import StepContext


def _axes(rule: Rule, axes: tuple[int, ...] | None, scene: Scene) -> tuple[int, ...]:
    if axes is None:
        return tuple(range(scene.dim))
    bad = [a for a in axes if not (isinstance(a, int) and 0 <= a < scene.dim)]
    if bad or len(set(axes)) != len(axes):
        raise ValueError(f"{type(rule).__name__}.axes: expected distinct axes in [0, {scene.dim}), got {axes}")
    return tuple(axes)


def _axis_mask(axes: tuple[int, ...], dim: int, device) -> Tensor:
    return constant([a in axes for a in range(dim)], torch.bool, device)


@dataclass(frozen=True, eq=False)
class BounceWalls(Rule):
    """Reflecting walls at the scene bounds.

    A position past a wall is folded back into the box (as many reflections as it takes: exact
    for any overshoot), and each reflection multiplies the velocity component normal to the
    wall by ``-restitution``. Restitution scales velocities only; the rebound distance within
    the step is that of an elastic bounce.

    Args:
        restitution: in ``[0, 1]``.
        axes: the axes that have walls (default all).
    """

    dissipative = True

    restitution: float | Tensor = scalar(1.0, "fraction")
    axes: tuple[int, ...] | None = None

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        if isinstance(self.restitution, (int, float)) and self.restitution > 1:
            raise ValueError(f"BounceWalls.restitution: expected at most 1, got {self.restitution}")
        _axes(self, self.axes, scene)

    def constrain(self, ctx: StepContext) -> None:
        scene = ctx.scene
        axes = _axes(self, self.axes, scene)
        lo = constant(scene.lower, ctx.dtype, ctx.device)
        hi = constant(scene.upper, ctx.dtype, ctx.device)
        length = hi - lo
        pos, vel = ctx.pos, ctx.vel
        u = pos - lo
        crossings = torch.floor(u / length)
        folded = torch.remainder(u, 2 * length)
        folded = torch.where(folded > length, 2 * length - folded, folded)
        inside = torch.minimum(torch.maximum(lo + folded, lo), hi)
        reflections = crossings.abs()
        sign = 1.0 - 2.0 * torch.remainder(reflections, 2)
        restitution = ctx.scalar(self.restitution)
        factor = sign * torch.pow(restitution, reflections)
        walls = _axis_mask(axes, scene.dim, ctx.device)
        out_now = (pos < lo) | (pos > hi)
        # a particle that started the step outside (an emitter or a spawn put it there) is not
        # folded back as if it had crossed: as in rdpe it goes onto the wall, moving inward
        start = ctx.state.pos
        out_before = (start < lo) | (start > hi)
        onto_wall = torch.minimum(torch.maximum(pos, lo), hi)
        inward = torch.where(pos < lo, vel.abs(), -vel.abs()) * restitution
        new_pos = torch.where(out_before, onto_wall, inside)
        new_vel = torch.where(out_before, inward, vel * factor)
        act = walls & out_now  # positions inside the box stay bit for bit
        ctx.pos = torch.where(act, new_pos, pos)
        ctx.vel = torch.where(act, new_vel, vel)


@dataclass(frozen=True, eq=False)
class WrapWalls(Rule):
    """Periodic boundaries at the scene bounds: positions wrap into ``[lower, upper)``.

    A scene with WrapWalls searches neighbors periodically (minimum image across the seam) on
    the wrapped axes; rdpe's search does not.

    Args:
        axes: the axes that wrap (default all).
    """

    dissipative = True

    axes: tuple[int, ...] | None = None

    def periodic_axes(self, dim: int) -> tuple[int, ...]:
        return tuple(a for a in (self.axes if self.axes is not None else range(dim)) if isinstance(a, int) and 0 <= a < dim)

    def validate(self, scene: Scene) -> None:
        super().validate(scene)
        axes = _axes(self, self.axes, scene)
        if not all(scene.periodic[a] for a in axes):
            raise ValueError("WrapWalls: the scene must be periodic on the wrapped axes (Simulation sets this)")

    def constrain(self, ctx: StepContext) -> None:
        scene = ctx.scene
        lo = constant(scene.lower, ctx.dtype, ctx.device)
        length = constant(scene.lengths, ctx.dtype, ctx.device)
        wrapped = lo + torch.remainder(ctx.pos - lo, length)
        wrapped = torch.where(wrapped >= lo + length, lo, wrapped)  # remainder may round up to length
        ctx.pos = torch.where(_axis_mask(_axes(self, self.axes, scene), scene.dim, ctx.device), wrapped, ctx.pos)


@dataclass(frozen=True, eq=False)
class RespawnBelow(Rule):
    """A particle that falls below ``threshold_y`` reappears at height ``spawn_y`` at a random
    place across the other axes of the scene bounds (rdpe hard-codes +-0.8 there).

    Args:
        threshold_y, spawn_y: heights. reset_velocity: zero the whole velocity (else only v_y).
    """

    threshold_y: float | Tensor = scalar(-1.0)
    spawn_y: float | Tensor = scalar(1.0)
    reset_velocity: bool = True

    def constrain(self, ctx: StepContext) -> None:
        scene = ctx.scene
        below = (ctx.pos[..., 1] < ctx.scalar(self.threshold_y, 2))[..., None]
        lo = constant(scene.lower, ctx.dtype, ctx.device)
        length = constant(scene.lengths, ctx.dtype, ctx.device)
        fresh = lo + ctx.uniform(scene.num_particles, scene.dim) * length
        spawn_y = ctx.scalar(self.spawn_y, 2)
        fresh = torch.cat([fresh[..., :1], (torch.zeros_like(fresh[..., 1]) + spawn_y)[..., None], fresh[..., 2:]], -1)
        ctx.pos = torch.where(below, fresh, ctx.pos)
        if self.reset_velocity:
            ctx.vel = torch.where(below, 0.0, ctx.vel)
        else:
            up = constant([a == 1 for a in range(scene.dim)], torch.bool, ctx.device)
            ctx.vel = torch.where(below & up, 0.0, ctx.vel)
