from __future__ import annotations

import json
import subprocess
import sys

import pytest

from uwbswarm import __version__
from uwbswarm.cli.main import main


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert __version__ in capsys.readouterr().out


def test_info_json_lists_dependencies(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "--format", "json"]) == 0
    versions = json.loads(capsys.readouterr().out)
    assert versions["uwbswarm"] == __version__
    assert versions["numpy"] != "not installed"


def test_no_command_is_usage_error() -> None:
    assert main([]) == 2


def test_unknown_command_exits_2() -> None:
    with pytest.raises(SystemExit) as exc:
        main(["no-such-command"])
    assert exc.value.code == 2


def test_real_subprocess() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "uwbswarm.cli.main", "info"], capture_output=True, text=True, check=True
    )
    assert "uwbswarm" in out.stdout
