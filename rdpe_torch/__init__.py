"""rdpe_torch: a tensor-backed particle engine for ML pipelines.

Build a :class:`Simulation` from rules (:mod:`rdpe_torch.rules`), step it, read its
:class:`ParticleState` back. The spatial hash and :func:`radius_graph` are usable on their own.
"""

from . import fields, rules
from .channels import Channel
from .fields import Field
from .module import NonFiniteGradientError, SimModule
from .params import Input
from .presets import PRESETS, make
from .simulation import NonFiniteStateError, Simulation, StepInfo
from .spatial import (
    CSRGraph,
    Grid,
    NeighborCapacity,
    Neighbors,
    NeighborSearch,
    SpatialHash,
    brute_force_pairs,
    find_neighbors,
    radius_graph,
)
from .spawn import Box, Crystal, Disk, Gaussian, Lattice, Shell, Spawn, SpawnContext, Sphere, crystal_box, maxwell_boltzmann
from .state import ParticleState
from .threads import get_threads, set_threads, threads

__version__ = "0.1.0"


def view(sim: Simulation, **kw):
    """Show ``sim`` live in the browser (the ``view`` extra); see :func:`rdpe_torch.viewer.view`."""
    from .viewer import view as _view  # noqa: PLC0415

    return _view(sim, **kw)


__all__ = [
    "PRESETS",
    "Box",
    "CSRGraph",
    "Channel",
    "Crystal",
    "Disk",
    "Field",
    "Gaussian",
    "Grid",
    "Input",
    "Lattice",
    "NeighborCapacity",
    "NeighborSearch",
    "Neighbors",
    "NonFiniteGradientError",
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
    "crystal_box",
    "fields",
    "find_neighbors",
    "get_threads",
    "make",
    "maxwell_boltzmann",
    "radius_graph",
    "rules",
    "set_threads",
    "threads",
    "view",
]
