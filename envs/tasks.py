"""The single-agent tasks by name (each in its own module) and their Gymnasium ids."""

from __future__ import annotations

from .epidemic import EpidemicContainment
from .evasion import Evasion
from .flock_steer import FlockSteer
from .herding import Herding
from .navigation import Navigation
from .temperature import TemperatureControl

TASKS = {
    "FlockSteer": FlockSteer,
    "Herding": Herding,
    "EpidemicContainment": EpidemicContainment,
    "Navigation": Navigation,
    "TemperatureControl": TemperatureControl,
    "Evasion": Evasion,
}

# Gymnasium version of each task's id: v1 where the task was redesigned (issue 16), v0 for new ones
VERSIONS = {"FlockSteer": 1, "Herding": 1, "EpidemicContainment": 1, "Navigation": 0, "TemperatureControl": 0,
            "Evasion": 0}


def gym_id(name: str) -> str:
    """The registered Gymnasium id of a task, e.g. ``rdpe/FlockSteer-v1``."""
    return f"rdpe/{name}-v{VERSIONS[name]}"
