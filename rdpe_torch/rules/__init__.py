"""rdpe's rule library on tensors. See ``docs/rules.md`` for the math and every divergence from rdpe."""

from ..pairwise.terms import PairTerm, Table
from ..params import Input
from ..scene import Scene
from .base import NeighborRule, Rule
from .checks import scalar, vector
from .context import PairContext, StepChanges, StepContext
from .boundaries import BounceWalls, RespawnBelow, WrapWalls
from .custom import Custom, NeighborCustom
from .fields import Consume, Current, Deposit, Gradient, Physarum, Sense, Sync
from .flocking import Align, Avoid, Cohere, Flock, Separate
from .forces import (
    AttractTo,
    Falloff,
    Oscillate,
    Orbit,
    PointGravity,
    Pulse,
    Radial,
    RepelFrom,
    Shockwave,
    Spring,
    Vortex,
)
from .interactions import (
    Collide,
    InteractionMatrix,
    LennardJones,
    Magnetism,
    NBodyGravity,
    Pressure,
    SurfaceTension,
    Viscosity,
)
from .learned import LearnedPairForce, pair_feature_size
from .lifecycle import Age, Burst, Emitter, Lifetime
from .noise import Curl, PositionNoise, Turbulence, Wind
from .physics import Acceleration, Buoyancy, Drag, Friction, Gravity, SpeedLimit, Thrust
from .steering import Arrive, Flee, Seek, Wander
from .types import Chase, Convert, Evade, Typed

__all__ = [
    "Acceleration", "Age", "Align", "Arrive", "AttractTo", "Avoid", "BounceWalls", "Buoyancy", "Burst",
    "Chase", "Cohere", "Collide", "Consume", "Convert", "Curl", "Current", "Custom", "Deposit", "Drag", "Emitter", "Evade", "Falloff",
    "Flee", "Flock", "Friction", "Gradient", "Gravity", "Input", "InteractionMatrix", "LearnedPairForce", "LennardJones", "Lifetime", "Magnetism",
    "NBodyGravity", "NeighborCustom", "NeighborRule", "Orbit", "Oscillate", "PairContext", "PairTerm", "Physarum", "PointGravity",
    "PositionNoise", "Pressure", "Pulse", "Radial", "RepelFrom", "RespawnBelow", "Rule", "Scene", "Seek", "Sense",
    "Separate", "Shockwave", "SpeedLimit", "Spring", "StepChanges", "StepContext", "SurfaceTension", "Sync", "Table",
    "Turbulence",
    "Thrust", "Typed", "Viscosity", "Vortex", "Wander", "Wind", "WrapWalls", "pair_feature_size", "scalar", "vector",
]
