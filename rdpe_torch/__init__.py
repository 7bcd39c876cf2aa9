"""rdpe_torch: a tensor-backed particle engine for ML pipelines.

Build a :class:`Simulation` from rules (:mod:`rdpe_torch.rules`), step it, read its
:class:`ParticleState` back. The spatial hash and :func:`radius_graph` are usable on their own.
"""

from . import fields, rules
from .fields import Field
from .module import SimModule
from .presets import PRESETS, make
from .simulation import NonFiniteStateError, Simulation, StepInfo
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
from .spawn import Box, Disk, Gaussian, Lattice, Shell, Spawn, SpawnContext, Sphere
from .state import ParticleState

__version__ = "0.1.0"

__all__ = [
    "PRESETS",
    "Box",
    "Disk",
    "Field",
    "Gaussian",
    "Grid",
    "Lattice",
    "NeighborCapacity",
    "NeighborSearch",
    "Neighbors",
    "NonFiniteStateError",
    "ParticleState",
    "Shell",
    "SimModule",
    "Simulation",
    "SpatialHash",
    "StepInfo",
    "Spawn",
    "SpawnContext",
    "Sphere",
    "brute_force_pairs",
    "fields",
    "find_neighbors",
    "make",
    "radius_graph",
    "rules",
]
