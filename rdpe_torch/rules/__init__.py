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
from .actions import Add, Set
from .agents import Agent, AgentState, State, Transition
from .events import Die, Gate, Maybe, OnCondition, OnDeath, OnInterval, OnSpawn, Periodic, Switch, Trigger
from .messages import (
    DLA,
    Absorb,
    Accumulate,
    Contacts,
    Diffuse,
    OnCollision,
    OnCollisionDynamic,
    Receive,
    Send,
    Signal,
)
from .bonds import Bond, BondSprings, ChainSprings, RadialSprings, bond_lengths, chain_bonds, grid_bonds
from .lifecycles import Lifecycle, SubEmitter
from .looks import ColorByAge, ColorBySpeed, ColorOverLife, FadeOut, ScaleBySpeed, ShrinkOut
from .mass import DensityBuoyancy, Mass
from .thermostats import Langevin, NoseHooverChain, VelocityRescale
from .sph import FluidSPH
from .signals import (
    And,
    Blend,
    Clamp,
    Copy,
    CopyField,
    Decay,
    Edge,
    Grow,
    Hysteresis,
    Latch,
    Lerp,
    Modulo,
    Noise,
    Not,
    Or,
    Quantize,
    Refractory,
    Remap,
    Select,
    Smooth,
    Threshold,
    Tween,
    Xor,
)

__all__ = [
    "Bond", "BondSprings", "ChainSprings", "ColorByAge", "ColorBySpeed", "ColorOverLife", "DensityBuoyancy", "FadeOut",
    "FluidSPH", "Langevin", "Lifecycle", "Mass", "NoseHooverChain", "VelocityRescale", "RadialSprings", "ScaleBySpeed", "ShrinkOut", "SubEmitter", "bond_lengths", "chain_bonds",
    "grid_bonds",
    "Absorb", "Accumulate", "Add", "Agent", "AgentState", "And", "Blend", "Clamp", "Contacts", "Copy", "CopyField",
    "DLA", "Decay", "Die", "Diffuse", "Edge", "Gate", "Grow", "Hysteresis", "Latch", "Lerp", "Maybe", "Modulo", "Noise",
    "Not", "OnCollision", "OnCollisionDynamic", "OnCondition", "OnDeath", "OnInterval", "OnSpawn", "Or", "Periodic",
    "Quantize", "Receive", "Refractory", "Remap", "Select", "Send", "Set", "Signal", "Smooth", "State", "Switch",
    "Threshold", "Transition", "Trigger", "Tween", "Xor",
    "Acceleration", "Age", "Align", "Arrive", "AttractTo", "Avoid", "BounceWalls", "Buoyancy", "Burst",
    "Chase", "Cohere", "Collide", "Consume", "Convert", "Curl", "Current", "Custom", "Deposit", "Drag", "Emitter", "Evade", "Falloff",
    "Flee", "Flock", "Friction", "Gradient", "Gravity", "Input", "InteractionMatrix", "LearnedPairForce", "LennardJones", "Lifetime", "Magnetism",
    "NBodyGravity", "NeighborCustom", "NeighborRule", "Orbit", "Oscillate", "PairContext", "PairTerm", "Physarum", "PointGravity",
    "PositionNoise", "Pressure", "Pulse", "Radial", "RepelFrom", "RespawnBelow", "Rule", "Scene", "Seek", "Sense",
    "Separate", "Shockwave", "SpeedLimit", "Spring", "StepChanges", "StepContext", "SurfaceTension", "Sync", "Table",
    "Turbulence",
    "Thrust", "Typed", "Viscosity", "Vortex", "Wander", "Wind", "WrapWalls", "pair_feature_size", "scalar", "vector",
]
