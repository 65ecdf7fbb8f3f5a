"""``--config FILE``: option defaults from a TOML table per command, the command line first, clear errors."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from uwbswarm.cli.common import apply_config, finish_config, split_config_option
from uwbswarm.cli.main import COMMANDS, build_parser, main
from uwbswarm.errors import ConfigError


def _parse(argv: list[str], toml: str, tmp_path: Path) -> argparse.Namespace:
    path = tmp_path / "uwbswarm.toml"
    path.write_text(toml)
    rest, found = split_config_option([*argv[:1], "--config", str(path), *argv[1:]])
    assert found == str(path)
    parser = build_parser(rest)
    cfg = apply_config(parser, rest, found, COMMANDS)
    args = parser.parse_args(rest)
    finish_config(args, rest, cfg)
    return args


def test_file_values_become_defaults_and_the_command_line_wins(tmp_path: Path) -> None:
    toml = '[solve]\nanchors = "a.csv"\ntrack = "smoother"\nsigma = 0.08\n"max-age" = 0.5\n'
    args = _parse(["solve", "--ranges", "r.csv", "-o", "x.csv"], toml, tmp_path)
    assert (args.anchors, args.track, args.sigma, args.max_age) == ("a.csv", "smoother", 0.08, 0.5)
    args = _parse(
        ["solve", "--ranges", "r.csv", "-o", "x.csv", "--track", "ekf", "--sigma", "0.2"], toml, tmp_path
    )
    assert (args.anchors, args.track, args.sigma) == ("a.csv", "ekf", 0.2)


def test_flags_lists_positionals_and_subcommand_tables(tmp_path: Path) -> None:
    toml = (
        '[evaluate]\ntruth = "t.csv"\nmetric = ["xy", "z"]\nformation = true\n'
        '[validate]\npath = "Data_set"\n'
        '[dataset]\nformat = "json"\n[dataset.convert]\noutput = "tidy"\n'
    )
    args = _parse(["evaluate", "--fixes", "f.csv"], toml, tmp_path)
    assert (args.truth, args.metric, args.formation) == ("t.csv", ["xy", "z"], True)
    # a repeatable option on the command line replaces the file's list instead of adding to it
    args = _parse(["evaluate", "--fixes", "f.csv", "--metric", "3d"], toml, tmp_path)
    assert args.metric == ["3d"]
    args = _parse(["dataset", "convert", "D"], toml, tmp_path)
    assert (args.output, args.format) == ("tidy", "json")


@pytest.mark.parametrize(
    ("toml", "match"),
    [
        ("[slove]\nsigma = 1\n", r"table\(s\) \['slove'\] name no command"),
        ("[solve]\nmethd = 'auto'\n", r"\[solve\] methd: no such option; expected some of .*'method'"),
        ("[solve]\nsigma = 'abc'\n", r"\[solve\] sigma: 'abc' is not valid"),
        ("[solve]\nmethod = 'best'\n", r"\[solve\] method: 'best' is not one of lls, "),
        ("[solve]\npose = 1\n", r"\[solve\] pose: 1; this flag takes true or false"),
        ("[solve\n", r"not valid TOML"),
    ],
)
def test_bad_files_are_one_line_errors_naming_file_table_and_key(
    tmp_path: Path, toml: str, match: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "lab.toml"
    path.write_text(toml)
    assert main(["--config", str(path), "solve", "-o", "x.csv"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0]
    with pytest.raises(ConfigError, match=match):
        parser = build_parser(["solve"])
        apply_config(parser, ["solve"], str(path), COMMANDS)


def test_missing_file_and_missing_value(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--config", str(tmp_path / "absent.toml"), "info"]) == 1
    assert "cannot read" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="--config needs a file"):
        split_config_option(["info", "--config"])


def test_config_runs_a_command_end_to_end(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth, fixes = tmp_path / "truth.csv", tmp_path / "fixes.csv"
    truth.write_text("epoch,tag_id,x,y,z\n1,1,0,0,0\n2,1,0,0,0\n")
    fixes.write_text("epoch,tag_id,x,y,z\n1,1,3,4,0\n2,1,0,0,0\n")
    cfg = tmp_path / "uwbswarm.toml"
    cfg.write_text(f'[evaluate]\ntruth = "{truth}"\nmetric = ["3d"]\n')
    assert main(["evaluate", "--fixes", str(fixes), "--config", str(cfg)]) == 0
    out = capsys.readouterr().out
    assert "3d RMSE (m)" in out and "authors" not in out.split("Position error")[1].splitlines()[1]


def test_a_single_value_option_given_twice_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """argparse keeps the last of two values and drops the first without a word: here it is a usage error
    naming the option and both values, for every command; repeatable options stay repeatable."""
    argv = [
        "solve",
        "--anchors",
        "a.csv",
        "--ranges",
        "r.csv",
        "--anchors",
        "b.csv",
        "-o",
        str(tmp_path / "x"),
    ]
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "--anchors: given twice ('a.csv', then 'b.csv'); give it once" in err
    with pytest.raises(SystemExit):
        main(["live", "replay:x.bin", "--sigma", "0.1", "--sigma", "0.2"])
    assert "--sigma: given twice (0.1, then 0.2)" in capsys.readouterr().err
    # -o and --output are one option.
    with pytest.raises(SystemExit):
        main(["decode", "c.bin", "-o", "a.csv", "--output", "b.csv"])
    assert "given twice ('a.csv', then 'b.csv')" in capsys.readouterr().err
    # Repeatable options, a --config default with one command-line value, and -v -v are fine.
    args = build_parser(["evaluate"]).parse_args(
        ["evaluate", "--fixes", "f.csv", "--truth", "t.csv", "--metric", "xy", "--metric", "z"]
    )
    assert args.metric == ["xy", "z"]
    got = _parse(
        ["solve", "--ranges", "r.csv", "-o", "x.csv", "--anchors", "c.csv"],
        '[solve]\nanchors = "a.csv"\n',
        tmp_path,
    )
    assert got.anchors == "c.csv"
    assert build_parser([]).parse_args(["-v", "-v"]).verbose == 2


def test_an_error_about_a_path_from_the_file_says_where_it_came_from(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "uwbswarm.toml").write_text('[solve]\nanchors = "survey.csv"\nranges = "r.csv"\n')
    assert main(["--config", "uwbswarm.toml", "solve", "-o", "x.csv"]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        "uwbswarm solve: error: survey.csv: no such file (survey.csv is [solve] anchors of uwbswarm.toml)"
    )
    # Given on the command line instead, the name is the user's own: nothing is added.
    assert main(["--config", "uwbswarm.toml", "solve", "--anchors", "mine.csv", "-o", "x.csv"]) == 1
    assert capsys.readouterr().err.strip() == "uwbswarm solve: error: mine.csv: no such file"


def test_the_origin_is_said_for_path_options_and_dotted_paths(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "u.toml").write_text('[solve]\nanchors = "./survey.csv"\nranges = "r.csv"\n')
    assert main(["--config", "u.toml", "solve", "-o", "x.csv"]) == 1
    assert capsys.readouterr().err.strip().endswith("(./survey.csv is [solve] anchors of u.toml)")
    (tmp_path / "e.toml").write_text('[emulate]\nreplay = "gone.bin"\n')
    assert main(["--config", "e.toml", "emulate"]) == 1
    assert capsys.readouterr().err.strip().endswith("(gone.bin is [emulate] replay of e.toml)")


def test_a_value_error_from_the_file_names_its_table_and_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a.csv").write_text("anchor_id,x,y,z\n1,0,0,0\n2,5,0,0\n3,0,5,0\n4,5,5,2\n")
    ranges = "epoch,tag_id,anchor_id,range_m\n" + "".join(f"1,9,{a},3.0\n" for a in (1, 2, 3, 4))
    (tmp_path / "r.csv").write_text(ranges)
    (tmp_path / "u.toml").write_text("[solve]\nsigma = -1\n")
    argv = ["--config", "u.toml", "solve", "--anchors", "a.csv", "--ranges", "r.csv", "-o", "x.csv"]
    assert main(argv) == 1
    assert capsys.readouterr().err.strip().endswith("(from [solve] sigma of u.toml)")
    assert main([*argv, "--sigma", "-2"]) == 1  # the command line's own value: nothing added
    assert "of u.toml" not in capsys.readouterr().err
