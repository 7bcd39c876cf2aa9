"""Noise-driven motion: Turbulence, a divergence-free Curl flow, gusty Wind and PositionNoise.

rdpe uses simplex noise of position and wall-clock time; here the noise is seeded gradient
noise (:func:`rdpe_torch.random.gradient_noise`) of position and simulated time, per world.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import torch
from torch import Tensor

from ..constants import constant

from .. import random as rnd
from ..scene import Scene
from .base import Rule
from .checks import scalar, vector
from .context import StepContext
from .vector_math import safe_unit

Vector = Sequence[float] | Tensor


NOISE_GAIN = {3: 0.372 / 0.2702, 2: 0.372 / 0.2155}
"""Scales the seeded gradient noise to rdpe's simplex amplitude: rdpe's ``noise3`` has a standard
deviation of 0.372 (measured in the audit, ``shared/reference/rdpe-audit.md`` U2); the Perlin
noise here has 0.2702 in 3D and 0.2155 in 2D (measured over 4e5 points)."""

CURL_GAIN = 3.39 / 1.645
"""Scales Curl's flow to rdpe's magnitude: rdpe's mean |a| at strength 1 is 3.39 (the audit,
scales 0.5 to 8), this curl's 1.645 (measured, 2e4 points, before the gain)."""


def noise_values(ctx: StepContext, q: Tensor, seed: Tensor) -> Tensor:
    """Gradient noise at ``q`` scaled to rdpe's amplitude (:data:`NOISE_GAIN`)."""
    return rnd.gradient_noise(q, seed) * NOISE_GAIN[ctx.scene.dim]


def noise_seed(ctx: StepContext, salt: int = 0) -> Tensor:
    return rnd.mix32(ctx.state.seed ^ ctx.stream(salt))


def _offsets(dim: int, amount: float, ctx: StepContext) -> Tensor:
    """Offsets ``[D, D]`` that decorrelate the noise components: 0, amount*x, amount*y, ..."""
    rows = [[amount if (k > 0 and a == k - 1) else 0.0 for a in range(dim)] for k in range(dim)]
    return constant(rows, ctx.dtype, ctx.device)


def noise_vector(ctx: StepContext, q: Tensor, amount: float = 100.0) -> Tensor:
    """``[B, N, D]``: D decorrelated noise values at ``q [B, N, D]``."""
    seed = noise_seed(ctx)
    off = _offsets(ctx.scene.dim, amount, ctx)
    return torch.stack([noise_values(ctx, q + off[k], seed) for k in range(ctx.scene.dim)], -1)


@dataclass(frozen=True, eq=False)
class Turbulence(Rule):
    """A smooth random force field, drifting in time: ``a = strength * noise(x * scale + 0.5 t)``."""

    scale: float | Tensor = scalar(1.0, "positive")
    strength: float | Tensor = scalar(1.0)

    def apply(self, ctx: StepContext) -> None:
        q = ctx.state.pos * ctx.scalar(self.scale) + 0.5 * ctx.world_time(3)
        ctx.accelerate(noise_vector(ctx, q) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Curl(Rule):
    """A divergence-free flow: the curl of a noise vector potential (2D: of a stream function),
    taken in the scaled coordinate ``q = x · scale``: ``a = strength · CURL_GAIN · curl_q ψ(q)``.

    rdpe's Curl mixes partials of three unrelated fields and is not divergence-free; this one
    is, exactly (analytic gradients of the noise). As in rdpe the magnitude does not grow with
    ``scale`` (the derivatives are with respect to ``q``), and :data:`CURL_GAIN` brings the mean
    magnitude to rdpe's (3.39 at strength 1).
    """

    scale: float | Tensor = scalar(1.0, "positive")
    strength: float | Tensor = scalar(1.0)

    def apply(self, ctx: StepContext) -> None:
        scale = ctx.scalar(self.scale)
        q = ctx.state.pos * scale
        seed = noise_seed(ctx)
        if ctx.scene.dim == 2:
            _, g = rnd.gradient_noise(q, seed, with_gradient=True)
            flow = torch.stack([g[..., 1], -g[..., 0]], -1)
        else:
            off = _offsets(3, 100.0, ctx)
            grads = [rnd.gradient_noise(q + off[k], seed, with_gradient=True)[1] for k in range(3)]
            (ax, ay, az) = grads  # gradients of the potential's x, y, z components
            flow = torch.stack([az[..., 1] - ay[..., 2], ax[..., 2] - az[..., 0], ay[..., 0] - ax[..., 1]], -1)
        ctx.accelerate(flow * (CURL_GAIN * (NOISE_GAIN[ctx.scene.dim] / NOISE_GAIN[3])) * ctx.scalar(self.strength))


@dataclass(frozen=True, eq=False)
class Wind(Rule):
    """Wind along ``direction``; with ``turbulence > 0`` its strength and direction gust with noise."""

    direction: Vector = vector()
    strength: float | Tensor = scalar(1.0)
    turbulence: float | Tensor = scalar(0.0, "nonnegative")

    def apply(self, ctx: StepContext) -> None:
        unit, _, _ = safe_unit(ctx.vector(self.direction))
        strength = ctx.scalar(self.strength)
        turb = ctx.scalar(self.turbulence)
        if not isinstance(turb, Tensor) and turb == 0:
            ctx.accelerate(unit * strength)
            return
        q = 3.0 * ctx.state.pos + 2.0 * ctx.world_time(3)
        gust = noise_values(ctx, q, noise_seed(ctx, 1))[..., None]
        wobble = noise_vector(ctx, q)
        ctx.accelerate((unit + wobble * turb * 0.5) * strength * (1 + gust * turb))


@dataclass(frozen=True, eq=False)
class PositionNoise(Rule):
    """Jitter positions directly (position stage): ``x += strength * noise(x * scale + t * speed) * dt``.

    rdpe adds ``strength * noise`` per frame (frame-rate dependent); here ``strength`` is a
    displacement per second.
    """

    scale: float | Tensor = scalar(1.0, "positive")
    strength: float | Tensor = scalar(0.1)
    speed: float | Tensor = scalar(1.0)

    def constrain(self, ctx: StepContext) -> None:
        q = ctx.pos * ctx.scalar(self.scale) + ctx.world_time(3) * ctx.scalar(self.speed)
        ctx.pos = ctx.pos + noise_vector(ctx, q, 31.7) * ctx.scalar(self.strength) * ctx.dt
