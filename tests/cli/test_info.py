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
    # The list is the installed requirements, so a new dependency shows up without editing the command.
    assert {"numba", "lazy_loader", "gtsam", "distributed"} <= set(versions)
    assert "pytest" not in versions  # test extras are not runtime dependencies


def test_an_error_with_format_json_is_json_on_stdout_too(capsys: pytest.CaptureFixture[str]) -> None:
    """A script reading the JSON summary got nothing on stdout when the command failed."""
    argv = ["solve", "--anchors", "nope.csv", "--ranges", "r.csv", "-o", "o.csv", "--format", "json"]
    assert main(argv) == 1
    out, err = capsys.readouterr()
    assert json.loads(out) == {"command": "solve", "error": "nope.csv: no such file", "exit_code": 1}
    assert err == "uwbswarm solve: error: nope.csv: no such file\n"
    assert main(argv[:-2]) == 1
    assert capsys.readouterr().out == ""  # text: the one line on stderr alone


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


def test_closed_stdout_ends_quietly() -> None:
    """``uwbswarm info | head -1``: a reader that goes away ends the command with 141, no traceback."""
    probe = (
        "import os, sys\n"
        "r, w = os.pipe(); os.close(r); os.dup2(w, 1)\n"
        "sys.stdout = open(1, 'w', buffering=1)\n"
        "from uwbswarm.cli.main import main\n"
        "sys.stderr.write(f'code={main([\"info\"])}')\n"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert out.stderr == "code=141", out.stderr
