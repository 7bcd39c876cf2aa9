"""Point clouds for neighbor-search tests: random and adversarial, generated from a seed."""

from __future__ import annotations

import numpy as np
import torch

KINDS = ("uniform", "clustered", "coincident", "lattice", "cell_boundary", "negative", "far_offset")


def make_points(kind: str, n: int, dim: int, radius: float, seed: int, dtype=torch.float32) -> torch.Tensor:
    """``[n, dim]`` points of the given kind, spread so that a point has tens of neighbors."""
    rng = np.random.default_rng(seed)
    side = radius * max(2.0, (n / 8.0) ** (1.0 / dim))
    if kind == "uniform":
        x = rng.uniform(0, side, (n, dim))
    elif kind == "clustered":
        centers = rng.uniform(0, side, (max(1, n // 50), dim))
        x = centers[rng.integers(0, len(centers), n)] + rng.normal(0, radius * 0.3, (n, dim))
    elif kind == "coincident":
        spots = rng.uniform(0, side, (rng.integers(1, 3), dim))
        x = spots[rng.integers(0, len(spots), n)]
    elif kind == "lattice":
        # spacing equal to the radius: many pairs exactly at the cutoff (excluded: d^2 < r^2 is strict)
        per_axis = max(1, int(np.ceil(n ** (1.0 / dim))))
        grid = np.stack(np.meshgrid(*[np.arange(per_axis)] * dim, indexing="ij"), -1).reshape(-1, dim)
        x = grid[:n] * radius
    elif kind == "cell_boundary":
        k = rng.integers(-3, 4, (n, dim))
        x = k * radius + rng.choice([-1.0, 0.0, 1.0], (n, dim)) * radius * 1e-6
    elif kind == "negative":
        x = rng.uniform(-side, 0, (n, dim))
    elif kind == "far_offset":
        x = 1e4 + rng.uniform(0, side, (n, dim))
    else:
        raise ValueError(kind)
    return torch.as_tensor(x, dtype=dtype)
