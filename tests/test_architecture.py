"""The package layering of the architecture document: imports point downward only.

The table below is the "may import" column of the project's ARCHITECTURE.md, plus what the closing notes
record: ``live`` reads frames through ``protocol``; ``choice`` (string-valued options), ``estimate`` (the
estimate contract and the one status vocabulary) and ``arrays`` (the array type aliases) are ground-floor
modules that every package may use, like ``errors``; ``pipeline`` (the solve pipeline, any range table to
any estimator) sits above ``tracking`` and below ``live``, ``analysis`` and ``cli``, at the lowest floor whose
imports it needs; ``calibration`` (anchors, delays and link offsets from the data: network surveys, flight
bundle adjustment, static tests) sits above ``coop`` and ``tracking`` beside ``pipeline``, which may use it.
The bias table every estimator applies is a file format and lives in ``io`` (``io.biases``); the common
range bias measured from the data lives in ``ranging`` (``ranging.common_bias``), which ``live`` uses for its
online estimate (it reached ``ranging`` through ``pipeline`` already). Imports inside functions and under
``TYPE_CHECKING`` count too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "uwbswarm"
EVERYWHERE = {"errors", "choice", "estimate", "arrays"}
ALLOWED: dict[str, set[str]] = {
    "protocol": set(),
    "io": {"protocol"},
    "device": {"protocol", "io"},
    "ranging": {"io"},
    "geometry": set(),
    "solvers": {"geometry"},
    "coop": {"solvers", "geometry"},
    "tracking": {"solvers", "geometry"},
    "pipeline": {"io", "ranging", "solvers", "coop", "tracking", "geometry", "calibration"},
    "calibration": {"io", "ranging", "solvers", "coop", "tracking", "geometry"},
    "sim": {"protocol", "io", "ranging", "geometry", "solvers", "coop", "tracking"},
    "analysis": {
        "protocol",
        "io",
        "device",
        "ranging",
        "geometry",
        "solvers",
        "coop",
        "tracking",
        "pipeline",
        "calibration",
        "sim",
    },
    "live": {"device", "io", "ranging", "solvers", "coop", "tracking", "pipeline", "protocol"},
}
ALLOWED["cli"] = set(ALLOWED) | {"analysis", "live"}


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute ``uwbswarm.`` import in the file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
        elif isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
    return [(line, m) for line, m in out if m.startswith("uwbswarm.")]


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_point_downward(package: str) -> None:
    bad = []
    for path in sorted((SRC / package).rglob("*.py")):
        for line, module in _imports(path):
            target = module.split(".")[1]
            if target == package or target in EVERYWHERE:
                continue
            if target not in ALLOWED[package]:
                bad.append(f"{path.relative_to(SRC)}:{line} imports {module}")
            elif package == "ranging" and module != "uwbswarm.io.tables":
                bad.append(
                    f"{path.relative_to(SRC)}:{line} imports {module} (ranging may use io's tables only)"
                )
    assert not bad, "\n".join(bad)


def test_every_package_is_in_the_table() -> None:
    packages = {p.name for p in SRC.iterdir() if (p / "__init__.py").is_file()}
    assert packages == set(ALLOWED), packages ^ set(ALLOWED)


def test_base_modules_import_nothing_else() -> None:
    assert _imports(SRC / "errors.py") == []
    assert [m for _, m in _imports(SRC / "choice.py")] == ["uwbswarm.errors"]


def test_arrays_module_imports_nothing_of_uwbswarm() -> None:
    assert _imports(SRC / "arrays.py") == []


def test_estimate_module_imports_only_the_ground_floor() -> None:
    assert [m for _, m in _imports(SRC / "estimate.py")] == ["uwbswarm.arrays", "uwbswarm.errors"]
