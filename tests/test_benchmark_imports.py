"""Every ``uwbswarm`` name a benchmark or example imports exists: CI runs no benchmark, so a module moved
in the package (``io.bagcols`` -> ``io.bagmcap``) would otherwise break one silently."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted([*ROOT.glob("benchmarks/*.py"), *ROOT.glob("examples/*.py")])


def _imports(path: Path) -> list[tuple[int, str, list[str]]]:
    """(line, module, names) of every ``uwbswarm`` import in the file (names empty for ``import m``)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if (
            isinstance(node, ast.ImportFrom)
            and node.level == 0
            and (node.module or "").startswith("uwbswarm")
        ):
            out.append((node.lineno, str(node.module), [a.name for a in node.names]))
        elif isinstance(node, ast.Import):
            out.extend((node.lineno, a.name, []) for a in node.names if a.name.startswith("uwbswarm"))
    return out


@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_uwbswarm_imports_resolve(path: Path) -> None:
    missing = []
    for line, module, names in _imports(path):
        try:
            mod = importlib.import_module(module)
        except ImportError as err:
            missing.append(f"{path.name}:{line}: {module} ({err})")
            continue
        for name in names:
            if not hasattr(mod, name):
                try:
                    importlib.import_module(f"{module}.{name}")
                except ImportError:
                    missing.append(f"{path.name}:{line}: {module}.{name}")
    assert not missing, missing


def test_scripts_are_found() -> None:
    assert len(SCRIPTS) > 10
