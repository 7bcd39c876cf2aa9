"""VMAS's scenarios with VMAS's physics, observations, rewards and terminations, as this
project's multi-agent tasks (see ``docs/environments.md``, "VMAS's scenarios, like for like")."""

from __future__ import annotations

from .balance import VmasBalance
from .dispersion import VmasDispersion
from .flocking import VmasFlocking
from .navigation import VmasNavigation
from .passage import VmasPassage
from .transport import VmasTransport
from .wheel import VmasWheel
from .task import VmasTask, load_bodies

VMAS_TASKS = {"VmasNavigation": VmasNavigation, "VmasDispersion": VmasDispersion, "VmasFlocking": VmasFlocking,
              "VmasTransport": VmasTransport, "VmasWheel": VmasWheel, "VmasBalance": VmasBalance,
              "VmasPassage": VmasPassage}

__all__ = ["VMAS_TASKS", "VmasBalance", "VmasTransport", "VmasWheel", "VmasDispersion", "VmasFlocking", "VmasNavigation", "VmasPassage", "VmasTask", "load_bodies"]
