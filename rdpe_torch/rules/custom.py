"""User rules as torch functions, in place of rdpe's raw WGSL."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Literal

from torch import Tensor

from .base import Rule
from .checks import scalar
from .context import PairContext, StepContext


def accelerate_returned(ctx: StepContext, out, pair_shape: tuple, pair_sum: Callable[[Tensor], Tensor], who: str,
                        per: str) -> None:
    """Apply what a user's pair function returned: None (nothing), per-pair accelerations of
    ``pair_shape`` (summed over each particle's pairs by ``pair_sum``) or per-particle ones."""
    if out is None:
        return
    if isinstance(out, Tensor) and out.shape == pair_shape:
        ctx.accelerate(pair_sum(out))
    elif isinstance(out, Tensor) and out.shape == ctx.vel.shape:
        ctx.accelerate(out)
    else:
        raise ValueError(f"{who}: returned {type(out).__name__} {getattr(out, 'shape', '')}; expected None, "
                         f"{per} {tuple(pair_shape)} or per-particle {tuple(ctx.vel.shape)} accelerations")


@dataclass(frozen=True, eq=False)
class Custom(Rule):
    """A rule from a function of the :class:`StepContext`.

    ``fn(ctx)`` may change ``ctx.vel``, ``ctx.pos`` (position stage) or channels with
    ``ctx.set``, or return an acceleration ``[B, N, D]`` that is applied as ``v += a dt``.

    Args:
        fn: the function.
        stage: ``"velocity"`` (before ``x += v dt``) or ``"position"`` (after it).
        channels: channels the function reads or writes (so the scene allocates them).
    """

    fn: Callable[[StepContext], Tensor | None] = None  # type: ignore[assignment]
    stage: Literal["velocity", "position"] = "velocity"
    channels: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise TypeError(f"Custom.fn: expected a callable, got {type(self.fn).__name__}")
        if self.stage not in ("velocity", "position"):
            raise ValueError(f"Custom.stage: expected 'velocity' or 'position', got {self.stage!r}")

    def requires(self) -> frozenset[str]:
        return frozenset(self.channels)

    def _run(self, ctx: StepContext) -> None:
        out = self.fn(ctx)
        if out is not None:
            if not isinstance(out, Tensor) or out.shape != ctx.vel.shape:
                raise ValueError(f"Custom.fn: returned {type(out).__name__} {getattr(out, 'shape', '')}; "
                                 f"expected None or an acceleration of shape {tuple(ctx.vel.shape)}")
            ctx.accelerate(out)

    def apply(self, ctx: StepContext) -> None:
        if self.stage == "velocity":
            self._run(ctx)

    def constrain(self, ctx: StepContext) -> None:
        if self.stage == "position":
            self._run(ctx)


@dataclass(frozen=True, eq=False)
class NeighborCustom(Rule):
    """A neighbor rule from a function of the :class:`PairContext` within ``radius``.

    ``fn(pairs)`` returns per-pair accelerations ``[B, N, K, D]`` (masked to the radius and
    summed over neighbors by the engine), per-particle accelerations ``[B, N, D]``, or None when
    it wrote what it changes itself through ``pairs.ctx`` (``pairs.ctx.set(channel, value)``,
    ``pairs.ctx.vel``): like rdpe's NeighborCustom it may change any particle channel (declare
    them in ``channels``). The pair context offers ``disp`` (``x_j - x_i``), ``dist``, ``unit``,
    ``mask``, ``vel`` (neighbors' velocities), ``gather(values)`` (e.g.
    ``pairs.gather(ctx.state.type)``, a neighbor channel ``pairs.gather(ctx.state.channels["e"])``)
    and ``ctx`` (the step context).

    rdpe runs its code on every candidate of the 27 cells around the particle, with no radius
    test (so what it sees depends on the cell size); here ``fn`` sees the neighbors within
    ``radius`` only (``pairs.mask``), whatever the cell size.
    """

    fn: Callable[[PairContext], Tensor] = None  # type: ignore[assignment]
    radius: float | Tensor = scalar(0.1, "positive")
    channels: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise TypeError(f"NeighborCustom.fn: expected a callable, got {type(self.fn).__name__}")

    def neighbor_radius(self) -> float | Tensor:
        return self.radius

    def requires(self) -> frozenset[str]:
        return frozenset(self.channels)

    def apply(self, ctx: StepContext) -> None:
        p = ctx.pairs(self.radius)
        accelerate_returned(ctx, self.fn(p), p.disp.shape, p.sum, "NeighborCustom.fn", "per-pair")
