"""docs/architecture.md's layer table against the imports: every module placed in a layer, imports
pointing down or within a layer only, no ``_private`` name imported from another module, and the
engine never importing the environments, gymnasium or torchrl."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

pytestmark = pytest.mark.fast

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "rdpe_torch"


def _layers() -> list[list[str]]:
    """The table's layers, bottom first: each a list of module paths (``state.py``) or folders (``expr/``)."""
    text = (ROOT / "docs" / "architecture.md").read_text()
    table = text.split("## Layers", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in table.splitlines() if line.startswith("| ") and not line.startswith("| layer")]
    return [re.findall(r"`([\w/.]+)`", row.split("|")[2]) for row in rows]


def _layer_of(module: Path, layers: list[list[str]]) -> int | None:
    rel = module.relative_to(PACKAGE).as_posix()
    for i, entries in enumerate(layers):  # a file named in a row wins over its folder's row
        if rel in entries:
            return i
    for i, entries in enumerate(layers):
        if any(entry.endswith("/") and rel.startswith(entry) for entry in entries):
            return i
    return None


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if p.name not in ("__init__.py", "__main__.py"))


def _imports(module: Path) -> list[tuple[Path, list[str]]]:
    """(target module file, imported names) of every import of a module of the package."""
    tree = ast.parse(module.read_text())
    typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If)
                   and isinstance(block.test, ast.Name) and block.test.id == "TYPE_CHECKING"
                   for n in ast.walk(block)}
    out = []
    for node in ast.walk(tree):
        if id(node) in typing_only:  # annotations only: no import at run time
            continue
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.parent
                for _ in range(node.level - 1):
                    base = base.parent
                parts = node.module.split(".") if node.module else []
            elif node.module and node.module.split(".")[0] == "rdpe_torch":
                base, parts = PACKAGE, node.module.split(".")[1:]
            else:
                continue
            target = base.joinpath(*parts)
            names = [a.name for a in node.names]
            if target.with_suffix(".py").exists():
                out.append((target.with_suffix(".py"), names))
            elif (target / "__init__.py").exists():
                for name in names:  # "from . import rules" or "from .spatial import Grid"
                    sub = target / f"{name}.py"
                    out.append((sub if sub.exists() else target / "__init__.py", [name]))
    return out


def test_every_module_is_placed_in_the_layer_table():
    layers = _layers()
    assert len(layers) >= 6
    missing = [m.relative_to(PACKAGE).as_posix() for m in _modules() if _layer_of(m, layers) is None]
    assert not missing, f"modules missing from docs/architecture.md's layer table: {missing}"


def test_imports_point_down_and_take_no_private_names():
    layers = _layers()
    upward, private = [], []
    for module in _modules():
        mine = _layer_of(module, layers)
        for target, names in _imports(module):
            if target.name == "__init__.py":
                continue
            theirs = _layer_of(target, layers)
            if theirs is not None and mine is not None and theirs > mine:
                upward.append(f"{module.relative_to(PACKAGE)} -> {target.relative_to(PACKAGE)}")
            private += [f"{module.relative_to(PACKAGE)} imports {n} from {target.relative_to(PACKAGE)}"
                        for n in names if n.startswith("_") and not n.startswith("__")]
    assert not upward, f"imports pointing up the layer table: {upward}"
    assert not private, f"private names imported across modules: {private}"


def test_the_engine_never_imports_the_environments():
    for module in _modules():
        tree = ast.parse(module.read_text())
        for node in ast.walk(tree):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            for name in names:
                assert name.split(".")[0] not in ("rdpe_envs", "gymnasium", "torchrl"), (module, name)


def test_simulation_stays_a_runner_of_a_few_hundred_lines():
    """Scene construction lives in build.py and stepping in runner.py; simulation.py holds the
    constructor, control and configuration. A file that grows back past this is a sign the
    split is being undone."""
    lines = (ROOT / "rdpe_torch" / "simulation.py").read_text().count("\n")
    assert lines <= 380, f"rdpe_torch/simulation.py has {lines} lines; put construction in build.py, stepping in runner.py"
