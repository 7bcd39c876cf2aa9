"""The rule registry: every rule class of the library, its declared parameters and its examples.

Every concrete :class:`~rdpe_torch.rules.base.Rule` subclass registers itself when its class is
defined (``Rule.__init_subclass__``); bases and helpers opt out with ``registered = False``.
:func:`library_rules` lists the library's own; :func:`parameters` reads each rule's declared
parameters (the ``scalar``/``vector`` fields with their checks); :func:`examples` gives the small
scenes of :mod:`rdpe_torch.rules.examples` that the conformance suite
(``tests/test_rule_contract.py``) runs every check on. A rule without an example fails that
suite, so a new rule cannot go unchecked.
"""

from __future__ import annotations

import dataclasses
import importlib
import pkgutil
from dataclasses import dataclass
from typing import Any

from .base import REGISTRY, Rule

_LIBRARY = ("rdpe_torch.rules.",)


@dataclass(frozen=True)
class Parameter:
    """One declared parameter of a rule.

    Attributes:
        name: the dataclass field.
        kind: ``"scalar"`` (a number, ``[B]`` tensor or Input) or ``"vector"`` (D numbers or ``[B, D]``).
        check: the declared range: ``"any"``, ``"positive"``, ``"nonnegative"`` or ``"fraction"`` ([0, 1]).
        default: the field's default (``dataclasses.MISSING`` when required).
        optional: whether None is accepted (the parameter is then off).
    """

    name: str
    kind: str
    check: str
    default: Any
    optional: bool

    @property
    def bounds(self) -> tuple[float | None, float | None]:
        """(low, high) of the declared range; None where open."""
        return {"positive": (0.0, None), "nonnegative": (0.0, None), "fraction": (0.0, 1.0)}.get(self.check, (None, None))


def _import_all() -> None:
    from .. import rules as package  # noqa: PLC0415

    for module in pkgutil.iter_modules(package.__path__):
        importlib.import_module(f"{package.__name__}.{module.name}")


def library_rules() -> dict[str, type[Rule]]:
    """The library's rule classes by class name (every module of ``rdpe_torch.rules`` imported)."""
    _import_all()
    found = {cls.__name__: cls for key, cls in REGISTRY.items() if key.startswith(_LIBRARY)}
    return dict(sorted(found.items()))


def parameters(rule: type[Rule] | Rule) -> list[Parameter]:
    """The declared parameters of a rule class or instance, in field order."""
    out = []
    for f in dataclasses.fields(rule):
        kind = f.metadata.get("param")
        if kind is not None:
            out.append(Parameter(f.name, kind, f.metadata.get("check", "any"), f.default,
                                 bool(f.metadata.get("optional"))))
    return out


def examples(cls: type[Rule]) -> tuple:
    """The declared examples of a rule class (empty when it has none)."""
    from .examples import EXAMPLES  # noqa: PLC0415

    return tuple(EXAMPLES.get(cls.__name__, ()))
