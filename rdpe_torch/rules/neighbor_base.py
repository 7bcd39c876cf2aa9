"""Shared base of the rules that read neighbors within a radius."""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from .base import Rule, Scene, check_scalar


@dataclass(frozen=True, eq=False)
class NeighborRule(Rule):
    """A rule that reads the neighbors within ``self.radius`` (scene units; a number or a ``[B]``
    tensor). Subclasses declare the ``radius`` field where it reads best in their signature."""

    def neighbor_radius(self) -> float | Tensor:
        return self.radius  # type: ignore[attr-defined]

    def validate(self, scene: Scene) -> None:
        check_scalar(self, "radius", self.radius, scene, positive=True)  # type: ignore[attr-defined]
