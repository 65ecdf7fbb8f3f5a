"""Hardening (issue 16), CLI outputs: a bad ``-o`` is one error line before any work, nothing half-written.

For every command with an output, an ``-o`` whose parent is a file, that is a folder (for a file) or a file
(for a folder) exits 1 with exactly one line on stderr, before the work starts (``simulate sweep`` used to
fail only after the whole sweep had run). A tree that fails halfway leaves no file behind.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main
from uwbswarm.errors import DatasetError
from uwbswarm.protocol import AnchorFrame0

ANCHORS = pd.DataFrame(
    {"anchor_id": [1, 2, 3, 4], "x": [0, 10, 10, 0], "y": [0, 0, 10, 10], "z": [0, 0, 3, 3]}
)


@pytest.fixture
def inputs(tmp_path: Path) -> Path:
    """anchors, ranges, points, fixes, truth and a capture in ``tmp_path``; a plain file ``afile``."""
    ANCHORS.to_csv(tmp_path / "anchors.csv", index=False)
    p = np.array([4.0, 5.0, 1.0])
    d = np.linalg.norm(ANCHORS[["x", "y", "z"]].to_numpy(float) - p, axis=1)
    pd.DataFrame({"epoch": 1, "tag_id": 1, "anchor_id": ANCHORS["anchor_id"], "range_m": d}).to_csv(
        tmp_path / "ranges.csv", index=False
    )
    pd.DataFrame({"x": [5.0], "y": [5.0], "z": [1.0]}).to_csv(tmp_path / "points.csv", index=False)
    pd.DataFrame({"epoch": [1, 2], "tag_id": 1, "x": [1.0, 2.0], "y": 0.0, "z": 0.0}).to_csv(
        tmp_path / "fixes.csv", index=False
    )
    pd.DataFrame({"epoch": [1, 2], "tag_id": 1, "x": [1.1, 2.1], "y": 0.0, "z": 0.0}).to_csv(
        tmp_path / "truth.csv", index=False
    )
    dis = np.full((1, 8), np.nan)
    dis[0, :4] = d
    (tmp_path / "cap.bin").write_bytes(AnchorFrame0.from_ranges(dis).encode() * 3)
    (tmp_path / "afile").write_text("a file, not a folder\n")
    (tmp_path / "adir.csv").mkdir()
    return tmp_path


def _argv(command: str, out: str) -> list[str]:
    return {
        "solve": ["solve", "--anchors", "anchors.csv", "--ranges", "ranges.csv", "-o", out],
        "crlb": ["crlb", "--anchors", "anchors.csv", "--points", "points.csv", "-o", out],
        "decode": ["decode", "cap.bin", "-o", out],
        "sweep": ["simulate", "sweep", "--scheduler", "serial", "--replicates", "1", "-o", out],
        "zhang2025": ["simulate", "zhang2025", "--quick", "-o", out],
        "tiers": ["simulate", "tiers", "--quick", "-o", out],
        "convert": ["dataset", "convert", ".", "-o", out],
        "evaluate": ["evaluate", "--fixes", "fixes.csv", "--truth", "truth.csv", "-o", out],
        "live": ["live", "replay:cap.bin", "--anchors", "anchors.csv", "--duration", "5", "-o", out],
        "live-record": [
            "live",
            "replay:cap.bin",
            "--anchors",
            "anchors.csv",
            "--duration",
            "5",
            "--record",
            out,
        ],
    }[command]


FILE_OUTPUTS = ["solve", "crlb", "decode", "sweep", "live", "live-record"]
FOLDER_OUTPUTS = ["zhang2025", "tiers", "convert", "evaluate"]


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Make the long work of each command fail loudly if it starts: the -o check must come first."""
    started: list[str] = []

    def forbid(name: str) -> Callable[..., object]:
        def run(*args: object, **kwargs: object) -> object:
            started.append(name)
            raise AssertionError(f"{name} ran before the output was checked")

        return run

    for target in (
        "uwbswarm.sim.sweep.run_sweep",
        "uwbswarm.sim.zhang_synth.simulate_zhang_campaign",
        "uwbswarm.sim.tiers_campaign.simulate_tiers",
        "uwbswarm.io.zhang.reader.read_dataset",
        "uwbswarm.analysis.evaluate.evaluate_fixes",
        "uwbswarm.pipeline.solve_ranges",
        "uwbswarm.io.capture.decode_capture",
        "uwbswarm.live.sources.open_source",
    ):
        monkeypatch.setattr(target, forbid(target))
    return started


def _one_error_line(capsys: pytest.CaptureFixture[str], command: str, *words: str) -> str:
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert len(lines) == 1, err
    prefix = {"sweep": "simulate", "zhang2025": "simulate", "tiers": "simulate", "convert": "dataset"}
    assert lines[0].startswith(f"uwbswarm {prefix.get(command, command.split('-')[0])}: error: ")
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("command", FILE_OUTPUTS + FOLDER_OUTPUTS)
def test_an_output_under_a_file_is_one_line_before_any_work(
    command: str,
    inputs: Path,
    no_work: list[str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(inputs)
    out = "afile/out.csv" if command in FILE_OUTPUTS else "afile/out"
    if command == "live":
        out = "afile/fixes.ndjson"
    assert main(_argv(command, out)) == 1
    _one_error_line(capsys, command, "afile", "not a folder")
    assert no_work == []
    assert (inputs / "afile").read_text() == "a file, not a folder\n"


@pytest.mark.parametrize("out", ["ranges.csv", "anchors.csv", "./sub/../ranges.csv"])
def test_solve_never_writes_over_its_input(
    out: str,
    inputs: Path,
    no_work: list[str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(inputs)
    (inputs / "sub").mkdir()
    before = {p: (inputs / p).read_bytes() for p in ("ranges.csv", "anchors.csv")}
    assert main(_argv("solve", out)) == 1
    _one_error_line(capsys, "solve", f"{Path(out)}: the output is the input", "it would be lost")
    assert no_work == [] and before == {p: (inputs / p).read_bytes() for p in before}


def test_solve_never_replaces_a_recording_or_a_folder(
    inputs: Path, no_work: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """-o X.bag over a recording, -o X.mcap over a ROS 2 recording X/ or over a folder X/ that is no bag:
    refused before any work, the files untouched. A bag uwbswarm wrote is replaced."""
    from bag_synthetic import write_ros1, write_ros2

    monkeypatch.chdir(inputs)
    write_ros1(inputs / "rec.bag")
    write_ros2(inputs / "rec2")
    (inputs / "results").mkdir()
    (inputs / "results" / "notes.txt").write_text("mine\n")
    for out, words in (
        ("rec.bag", ("rec.bag holds a recording (/anchor_1", "never replaced")),
        ("rec2.mcap", ("rec2 holds a recording", "never replaced")),
        ("results.db3", ("would replace the folder results, which is not a bag and holds notes.txt",)),
    ):
        assert main(_argv("solve", out)) == 1
        _one_error_line(capsys, "solve", *words)
    assert no_work == [] and (inputs / "results" / "notes.txt").read_text() == "mine\n"
    assert {p.name for p in (inputs / "rec2").iterdir()} >= {"metadata.yaml"}
    from uwbswarm.io.bag_writer import write_estimates_bag
    from uwbswarm.io.estimates import check_output

    own = pd.DataFrame({"t": [1.7e9], "tag_id": [1], "x": [0.0], "y": [0.0], "z": [0.0]})
    write_estimates_bag(own, inputs / "mine.bag")
    assert check_output(inputs / "mine.bag") == inputs / "mine.bag"


def test_a_ros2_output_never_replaces_files_beside_its_bag(
    inputs: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """-o X.db3 replaces the folder X: a bag uwbswarm wrote there is replaced, but not when X also holds
    another file or one of the run's inputs."""
    monkeypatch.chdir(inputs)
    ranges = pd.read_csv("ranges.csv").assign(t=lambda f: 1.7e9 + f["epoch"]).drop(columns="epoch")
    ranges.to_csv("timed.csv", index=False)
    argv = ["solve", "--anchors", "anchors.csv", "--ranges", "timed.csv", "-o", "est.db3"]
    assert main(argv) == 0
    assert main(argv) == 0  # its own bag: replaced
    capsys.readouterr()
    assert main([*argv[:-1], "est.mcap"]) == 1  # the folder est of -o est.db3: not replaced unasked
    _one_error_line(capsys, "solve", "the folder est holds a bag written as -o est.db3", "remove est first")
    assert (inputs / "est" / "est.db3").is_file()
    (inputs / "est" / "notes.txt").write_text("mine\n")
    capsys.readouterr()
    assert main(argv) == 1
    _one_error_line(capsys, "solve", "a bag with other files beside it and holds notes.txt")
    (inputs / "est" / "notes.txt").rename(inputs / "est" / "timed.csv")
    assert main(["solve", "--anchors", "anchors.csv", "--ranges", "est/timed.csv", "-o", "est.db3"]) == 1
    _one_error_line(capsys, "solve", "the output holds the input est/timed.csv")
    assert (inputs / "est" / "timed.csv").is_file()
    assert (
        main(
            [
                "solve",
                "--anchors",
                "anchors.csv",
                "--ranges",
                "ranges.csv",
                "--at",
                "ranges.csv",
                "-o",
                "ranges.csv",
            ]
        )
        == 1
    )


def test_an_output_where_no_file_can_be_made_fails_before_the_work(
    inputs: Path, no_work: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """os.access says yes to root anywhere; /proc takes no file: the probe file says so first."""
    monkeypatch.chdir(inputs)
    if not Path("/proc/self").exists():
        pytest.skip("no /proc")
    assert main(_argv("solve", "/proc/f.csv")) == 1
    _one_error_line(capsys, "solve", "/proc/f.csv: cannot write in /proc")
    assert no_work == []


@pytest.mark.parametrize("command", FILE_OUTPUTS)
def test_a_file_output_that_is_a_folder_is_one_line(
    command: str,
    inputs: Path,
    no_work: list[str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(inputs)
    assert main(_argv(command, "adir.csv")) == 1
    _one_error_line(capsys, command, "adir.csv")
    assert no_work == []


@pytest.mark.parametrize("command", FOLDER_OUTPUTS)
def test_a_folder_output_that_is_a_file_is_one_line(
    command: str,
    inputs: Path,
    no_work: list[str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(inputs)
    assert main(_argv(command, "afile")) == 1
    _one_error_line(capsys, command, "afile", "exists and is not a folder")
    assert no_work == [] and (inputs / "afile").read_text() == "a file, not a folder\n"


def _in_a_locked_folder(inputs: Path, argv: list[str]) -> int:
    """``main(argv)`` with ``inputs/locked`` a folder the user may read but not write."""
    locked = inputs / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        return main(argv)
    finally:
        locked.chmod(0o700)


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere")
@pytest.mark.parametrize("command", ["solve", "crlb", "decode", "sweep", "tiers", "evaluate"])
def test_an_unwritable_folder_is_one_line(
    command: str,
    inputs: Path,
    no_work: list[str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(inputs)
    out = "locked/out.csv" if command in FILE_OUTPUTS else "locked/out"
    assert _in_a_locked_folder(inputs, _argv(command, out)) == 1
    _one_error_line(capsys, command, "not writable")
    assert no_work == []


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes anywhere")
@pytest.mark.parametrize("extra", [["--tum", "locked/tum"], ["--plot", "locked/p.png"]])
def test_an_unwritable_tum_or_plot_output_is_refused_before_any_work(
    extra: list[str],
    inputs: Path,
    no_work: list[str],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """--tum and --plot are checked as -o is: a refusal after the solve left -o written and them not."""
    monkeypatch.chdir(inputs)
    assert _in_a_locked_folder(inputs, [*_argv("solve", "est.csv"), *extra]) == 1
    _one_error_line(capsys, "solve", "not writable")
    assert no_work == [] and not (inputs / "est.csv").exists()


def test_a_bag_output_of_epoch_ranges_is_refused_before_any_work(
    inputs: Path, no_work: list[str], capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Bags need times: said before the solve (it was said after it)."""
    monkeypatch.chdir(inputs)
    assert main(_argv("solve", "est.bag")) == 1
    _one_error_line(capsys, "solve", "est.bag: bags need times in seconds; the ranges are keyed by epoch")
    assert no_work == [] and not (inputs / "est.bag").exists()


def test_a_bag_output_in_a_folder_not_made_yet(inputs: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Its folders are made, as for every other output (it raised FileNotFoundError after the solve)."""
    monkeypatch.chdir(inputs)
    ranges = pd.read_csv("ranges.csv").assign(t=lambda f: 1.7e9 + f["epoch"]).drop(columns="epoch")
    ranges.to_csv("timed.csv", index=False)
    for out in ("new/a/est.db3", "new/b/est.bag"):
        assert main(["solve", "--anchors", "anchors.csv", "--ranges", "timed.csv", "-o", out]) == 0
    assert (inputs / "new" / "a" / "est" / "metadata.yaml").is_file()
    assert (inputs / "new" / "b" / "est.bag").is_file()


def test_crlb_and_decode_write_atomically(inputs: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(inputs)
    assert main(_argv("crlb", "b.csv")) == 0 and main(_argv("decode", "r.csv")) == 0
    assert pd.read_csv("b.csv")["rmse_bound"].notna().all() and len(pd.read_csv("r.csv")) == 12
    assert not [p.name for p in inputs.iterdir() if ".part" in p.name]


def test_a_synthetic_dataset_that_fails_halfway_leaves_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import uwbswarm.sim.zhang_synth as synth

    def half(root: Path, dataset: object, **kwargs: object) -> tuple[Path, ...]:
        (Path(root) / "Environment0").mkdir(parents=True)
        (Path(root) / "Environment0" / "Anchors.mat").write_bytes(b"half")
        raise DatasetError("simulated failure halfway through the tree")

    monkeypatch.setattr(synth, "write_dataset", half)
    monkeypatch.setattr(synth, "campaign_to_dataset", lambda camp: camp)
    campaign = synth.ZhangCampaign.__new__(
        synth.ZhangCampaign
    )  # never looked into: write_dataset fails first
    with pytest.raises(DatasetError, match="halfway"):
        synth.write_synthetic_dataset(tmp_path / "Data_set", campaign)
    assert list(tmp_path.iterdir()) == []


def test_tiers_campaign_written_whole(tmp_path: Path) -> None:
    from uwbswarm.sim.tiers_campaign import simulate_tiers, write_tiers

    campaign = simulate_tiers(0, quick=True, field=False, separations_m=[2.0], flights=["vertical"])
    files = write_tiers(tmp_path / "tiers", campaign)
    assert files and all(f.is_file() and tmp_path / "tiers" in f.parents for f in files)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiers"]
