"""The scripts in examples/ run (CI runs them through this test)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def test_evaluate_a_flight_example(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "evaluate_a_flight.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "authors mean (m)" in proc.stdout and "method" in proc.stdout
    assert (tmp_path / "index.html").stat().st_size > 1000
    assert (tmp_path / "fixes.csv").stat().st_size > 1000


def test_track_asynchronous_ranges_example(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / "track_asynchronous_ranges.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    rmse = {line.split()[1]: float(line.split()[3]) for line in proc.stdout.splitlines() if "RMSE" in line}
    assert rmse["smoother"] < rmse["ekf"] < rmse["none"] < 0.5, proc.stdout
    assert (tmp_path / "smoother.csv").stat().st_size > 1000
