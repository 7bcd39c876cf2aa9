"""The live browser viewer (the ``view`` extra: viser): :func:`view` shows a simulation,
:func:`view_env` an environment acting with a policy or random actions.

Importing this package needs no viser; starting a viewer does (a clear ImportError otherwise).
"""

from __future__ import annotations

from .envs import view_env
from .server import Viewer, view

__all__ = ["Viewer", "view", "view_env"]
