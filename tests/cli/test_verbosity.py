"""``-v`` / ``-q`` before or after the subcommand (``uwbswarm solve ... -q`` was refused with exit 2)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import pytest

import uwbswarm.cli.info as info
from uwbswarm.cli.main import main


@pytest.fixture
def seen(monkeypatch: pytest.MonkeyPatch) -> dict[str, object]:
    """What ``info`` was run with (its verbosity) and the log level ``main`` set; ``info`` prints nothing."""
    got: dict[str, object] = {}

    def run(args: argparse.Namespace) -> int:
        got["verbose"], got["quiet"] = args.verbose, args.quiet
        got["extra"] = sorted(k for k in vars(args) if k.startswith("_"))
        return 0

    monkeypatch.setattr(info, "_run", run)
    monkeypatch.setattr(logging, "basicConfig", lambda **kw: got.setdefault("level", kw["level"]))
    return got


@pytest.mark.parametrize(
    ("argv", "verbose", "quiet", "level"),
    [
        (["-q", "info"], 0, True, logging.WARNING),
        (["info", "-q"], 0, True, logging.WARNING),
        (["info", "--quiet", "--format", "json"], 0, True, logging.WARNING),
        (["info", "-v"], 1, False, logging.INFO),
        (["-v", "info", "-v"], 2, False, logging.DEBUG),  # counted across the two places
        (["info"], 0, False, logging.WARNING),
    ],
)
def test_verbosity_is_taken_before_and_after_the_command(
    seen: dict[str, object], argv: list[str], verbose: int, quiet: bool, level: int
) -> None:
    assert main(argv) == 0
    assert (seen["verbose"], seen["quiet"], seen["level"]) == (verbose, quiet, level)
    assert seen["extra"] == []  # the command sees the top level's names only


@pytest.mark.parametrize("argv", [["-q", "info", "-v"], ["info", "-v", "-q"], ["-v", "info", "--quiet"]])
def test_quiet_and_verbose_together_stay_a_usage_error(
    seen: dict[str, object], argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    assert "not allowed with argument" in capsys.readouterr().err
    assert "verbose" not in seen  # the command did not run


def test_a_nested_subcommand_takes_them_with_config_and_once_each(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``bag info BAG -q`` (a subcommand of a subcommand), beside --config anywhere; a single-value option
    given twice is still refused, and a file cannot set -q (it names no option of the command)."""
    config = tmp_path / "u.toml"
    config.write_text('[bag.info]\nformat = "json"\n')
    missing = str(tmp_path / "nope.bag")
    assert main(["bag", "info", missing, "-q", "--config", str(config)]) == 1
    assert "nope.bag: no such bag file or folder" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stop:
        main(["bag", "info", missing, "-q", "--format", "json", "--format", "text"])
    assert stop.value.code == 2 and "given twice" in capsys.readouterr().err
    config.write_text("[bag.info]\nquiet = true\n")
    assert main(["bag", "info", missing, "--config", str(config)]) == 1
    assert "[bag.info] quiet: no such option" in capsys.readouterr().err
