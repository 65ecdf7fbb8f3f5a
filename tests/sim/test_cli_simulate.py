"""``uwbswarm simulate``: in-process runs with exit codes and output, and one real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from uwbswarm.cli.main import main


def test_simulate_tiers_writes_tables(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = [
        "simulate",
        "tiers",
        "-o",
        str(tmp_path),
        "--quick",
        "--separations",
        "0.6",
        "16",
        "--flights",
        "vertical",
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "median errors" in text
    assert (tmp_path / "summary.csv").is_file()
    assert (tmp_path / "vertical_0.6m_epoch" / "truth.csv").is_file()
    assert (tmp_path / "field" / "tracks.csv").is_file()


def test_simulate_sweep_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "sweep", "--scenes", "atlantis", "--scheduler", "serial"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scene 'atlantis'" in err
    out = tmp_path / "r.csv"
    code = main(
        [
            "simulate",
            "sweep",
            "--scenes",
            "tiers-4",
            "--flights",
            "hover",
            "--replicates",
            "1",
            "--scheduler",
            "serial",
            "-o",
            str(out),
        ]
    )
    assert code == 0 and out.is_file()


def test_simulate_needs_a_subcommand() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate"])
    assert exc.value.code == 2


def test_subprocess_sweep() -> None:
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "uwbswarm.cli.main",
            "simulate",
            "sweep",
            "--scenes",
            "zhang-indoor",
            "--flights",
            "grid",
            "--noises",
            "gaussian-0.05",
            "--estimators",
            "gn",
            "--replicates",
            "1",
            "--format",
            "json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["tasks"] == 1
