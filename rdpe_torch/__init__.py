"""rdpe_torch: a tensor-backed particle engine for ML pipelines."""

from .spatial import (
    Grid,
    NeighborCapacity,
    Neighbors,
    NeighborSearch,
    SpatialHash,
    brute_force_pairs,
    find_neighbors,
    radius_graph,
)

__version__ = "0.1.0"

__all__ = [
    "Grid",
    "NeighborCapacity",
    "NeighborSearch",
    "Neighbors",
    "SpatialHash",
    "brute_force_pairs",
    "find_neighbors",
    "radius_graph",
]
