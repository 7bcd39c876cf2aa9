"""VMAS's scenarios with VMAS's physics, observations, rewards and terminations, as this
project's multi-agent tasks (see ``docs/environments.md``, "VMAS's scenarios, like for like").

Modules: :mod:`.physics` (bodies, world constants, the step), :mod:`.geometry` (contact points and
force), :mod:`.lidar` (rays), :mod:`.task` (the task base), one module per scenario."""

from __future__ import annotations

from .balance import VmasBalance
from .discovery import VmasDiscovery
from .dispersion import VmasDispersion
from .flocking import VmasFlocking
from .give_way import VmasGiveWay
from .navigation import VmasNavigation
from .passage import VmasPassage
from .sampling import VmasSampling
from .tag import VmasTag
from .task import VmasTask, load_bodies
from .transport import VmasTransport
from .wheel import VmasWheel

VMAS_TASKS = {cls.__name__: cls for cls in (VmasNavigation, VmasDispersion, VmasFlocking, VmasTransport, VmasWheel,
                                             VmasBalance, VmasPassage, VmasGiveWay, VmasSampling,
                                             VmasDiscovery, VmasTag)}
"""The VMAS scenarios by task name; ``VMAS_TASKS[name].vmas_scenario`` is VMAS's name."""

__all__ = ["VMAS_TASKS", "VmasBalance", "VmasDiscovery", "VmasDispersion", "VmasFlocking", "VmasGiveWay",
           "VmasNavigation", "VmasPassage", "VmasSampling", "VmasTag", "VmasTask", "VmasTransport", "VmasWheel",
           "load_bodies"]
