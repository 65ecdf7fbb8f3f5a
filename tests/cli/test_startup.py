"""``uwbswarm COMMAND --help`` must not pay for the heavy stack: the commands import their work lazily."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("numba", "pandas", "scipy", "gtsam", "matplotlib", "dask", "pymavlink")

PROBE = """
import sys
from uwbswarm.cli.main import build_parser
build_parser([{command!r}])
print(",".join(m for m in {heavy!r} if m in sys.modules))
"""


@pytest.mark.parametrize(
    "command",
    [
        "solve",
        "calibrate",
        "validate",
        "demo",
        "live",
        "dataset",
        "bag",
        "crlb",
        "decode",
        "evaluate",
        "simulate",
        "info",
    ],
)
def test_registering_a_command_imports_no_heavy_module(command: str) -> None:
    out = subprocess.run(
        [sys.executable, "-c", PROBE.format(command=command, heavy=HEAVY)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "", f"uwbswarm {command} --help imports {out.stdout.strip()}"


def test_top_level_help_imports_no_heavy_module() -> None:
    """``uwbswarm --help`` registers every command."""
    probe = PROBE.replace("build_parser([{command!r}])", "build_parser([])").format(heavy=HEAVY)
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"uwbswarm --help imports {out.stdout.strip()}"


#: Runs ``uwbswarm ARGV`` and stops it at its first open of the file MARK names: which heavy modules are
#: loaded by then (issue 17: a command is ready to read its input before pandas and the estimators load).
FIRST_READ_PROBE = """
import os, sys
mark = sys.argv[1]
def hook(event, args):
    if event == "open" and isinstance(args[0], str) and args[0].endswith(mark):
        print(",".join(m for m in {heavy!r} if m in sys.modules), flush=True)
        os._exit(0)
sys.addaudithook(hook)
from uwbswarm.cli.main import main
raise SystemExit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("command", ["solve", "live"])
def test_a_command_opens_its_first_input_before_the_heavy_modules(command: str, tmp_path: Path) -> None:
    anchors = tmp_path / "anchors.csv"
    anchors.write_text("anchor_id,x,y,z\n1,0,0,0\n2,10,0,0\n3,0,10,0\n4,0,0,5\n")
    ranges = tmp_path / "ranges.csv"
    ranges.write_text("epoch,tag_id,anchor_id,range_m\n0,1,1,5.0\n")
    argv = {
        "solve": ["solve", "--anchors", str(anchors), "--ranges", str(ranges), "-o", str(tmp_path / "o.csv")],
        "live": ["live", f"replay:{tmp_path / 'none.bin'}", "--anchors", str(anchors), "--duration", "0.1"],
    }[command]
    out = subprocess.run(
        [sys.executable, "-c", FIRST_READ_PROBE.format(heavy=HEAVY), anchors.name, *argv],
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "", f"uwbswarm {command} imports {out.stdout.strip()} before its input"


@pytest.mark.parametrize(
    "package",
    ["io", "geometry", "ranging", "solvers", "coop", "tracking", "calibration", "sim", "analysis", "live"],
)
def test_every_listed_name_of_a_lazy_package_loads(package: str) -> None:
    """The stub (``__init__.pyi``) and the modules agree: each name in ``__all__`` resolves."""
    import importlib

    module = importlib.import_module(f"uwbswarm.{package}")
    missing = [name for name in module.__all__ if not hasattr(module, name)]
    assert not missing, missing


def test_package_names_still_load_on_use() -> None:
    """The lazily loaded packages give the same objects as their modules."""
    import uwbswarm.solvers as solvers
    import uwbswarm.tracking as tracking
    from uwbswarm.solvers.dispatch import solve
    from uwbswarm.tracking.fixes import track_fixes

    assert solvers.solve is solve and tracking.track_fixes is track_fixes
    assert "solve" in dir(solvers) and "solve" in solvers.__all__
    with pytest.raises(AttributeError):
        _ = solvers.no_such_name  # type: ignore[attr-defined]
