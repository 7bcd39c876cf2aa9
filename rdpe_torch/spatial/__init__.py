"""Exact spatial hashing: Morton keys, one stable sort, cell tables, fixed-width neighbor lists."""

from .brute import brute_force_pairs
from .cells import CellTable, SpatialHash
from .grid import CELL_MARGIN, Grid
from .morton import morton_decode, morton_encode
from .neighbors import (
    NeighborCapacity,
    Neighbors,
    NeighborSearch,
    estimate_capacity,
    find_neighbors,
)
from .radius_graph import CSRGraph, radius_graph

__all__ = [
    "CELL_MARGIN",
    "CSRGraph",
    "CellTable",
    "Grid",
    "NeighborCapacity",
    "NeighborSearch",
    "Neighbors",
    "SpatialHash",
    "brute_force_pairs",
    "estimate_capacity",
    "find_neighbors",
    "morton_decode",
    "morton_encode",
    "radius_graph",
]
