"""``uwbswarm bag info|convert`` and ``uwbswarm solve --ranges BAG``, in process and as a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bag_synthetic import ANCHOR, FWD, MEASUREMENTS, POSE, REV, write_ros1, write_ros2
from uwbswarm.cli.main import main

NS = 1_000_000_000
ATOL_S = 1e-6
CASE2 = "case2_inside_over_parallel"
#: The 4 responders of case 2 (README of the shared copy).
CASE2_ANCHORS_CSV = (
    "anchor_id,x,y,z\n1,2.69,2.40,0.21\n2,3.75,2.39,0.21\n3,3.77,3.29,0.21\n4,2.70,3.29,0.21\n"
)


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("cli_bags")
    return {"ros1": write_ros1(root / "synthetic.bag"), "ros2": write_ros2(root / "synthetic_ros2")}


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_bag_info_text(bags: dict[str, Path], kind: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bag", "info", str(bags[kind])]) == 0
    out = capsys.readouterr().out
    assert "12 messages, 4 topics" in out
    assert f"{FWD}" in out and "-> inter-node range 1-5" in out
    assert "-> pose (truth, anchor or platform)" in out
    assert "usable: 2 range topics" in out


def test_bag_info_json(bags: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bag", "info", str(bags["ros1"]), "--format", "json"]) == 0
    info = json.loads(capsys.readouterr().out)
    topics = {t["topic"]: t for t in info["topics"]}
    assert topics[REV]["messages"] == 4 and topics[REV]["type"] == "sensor_msgs/Range"
    assert topics[ANCHOR]["use"] == "pose (truth, anchor or platform)"
    assert info["duration_s"] == pytest.approx(0.3)


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_bag_convert_writes_the_tables(
    bags: dict[str, Path], kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tables"
    argv = [
        "bag",
        "convert",
        str(bags[kind]),
        "-o",
        str(out),
        "--truth",
        f"{POSE}=5",
        "--anchor",
        f"{ANCHOR}=1",
    ]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "7 range messages -> 4 measurements (3 twin pairs merged, 1 without a twin" in text
    assert f"header stamps disagree with the receive time on {ANCHOR}: every stamp is 0" in text
    # Node 1 is a named anchor: its link to node 5 is tag 5's anchor range (it went to inter_ranges.csv).
    assert "4 of them between an anchor and a tag (ranges.csv)" in text
    assert sorted(p.name for p in out.iterdir()) == ["anchors.csv", "ranges.csv", "truth.csv"]
    ranges = pd.read_csv(out / "ranges.csv")
    assert list(ranges.columns) == ["t", "tag_id", "anchor_id", "range_m"]
    np.testing.assert_allclose(ranges["t"], [m[0] / NS for m in MEASUREMENTS], rtol=0, atol=ATOL_S)
    assert ranges["range_m"].tolist() == [m[4] for m in MEASUREMENTS]
    assert (ranges["tag_id"].tolist(), ranges["anchor_id"].tolist()) == ([5] * 4, [1] * 4)
    assert pd.read_csv(out / "anchors.csv").to_numpy().tolist() == [[1, 0.5, 0.25, 0.0]]
    assert pd.read_csv(out / "truth.csv")["tag_id"].tolist() == [5, 5, 5]


def test_bag_convert_header_time_json(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tables"
    assert (
        main(["bag", "convert", str(bags["ros1"]), "-o", str(out), "--time", "header", "--format", "json"])
        == 0
    )
    summary = json.loads(capsys.readouterr().out)
    assert summary["time"] == "header" and summary["twins_merged"] == 3 and summary["measurements"] == 4
    assert [p.name for p in out.iterdir()] == ["inter_ranges.csv"]
    inter = pd.read_csv(out / "inter_ranges.csv")
    np.testing.assert_allclose(inter["t"], [m[1] / NS for m in MEASUREMENTS], rtol=0, atol=ATOL_S)
    assert all(t["flagged"] for t in summary["stamp_offsets"])


def test_bag_convert_into_a_used_folder_names_the_tables_not_from_this_bag(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tables"
    argv = ["bag", "convert", str(bags["ros1"]), "-o", str(out)]
    assert main([*argv, "--truth", f"{POSE}=5", "--anchor", f"{ANCHOR}=1"]) == 0
    capsys.readouterr()
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert f"{out}: also holds anchors.csv, ranges.csv, truth.csv, not from this bag" in err
    assert sorted(p.name for p in out.iterdir()) == [
        "anchors.csv",
        "inter_ranges.csv",
        "ranges.csv",
        "truth.csv",
    ]


def test_bag_convert_keeps_links_of_no_named_anchor_inter_node(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An anchor named (the mapping's fixed node 7) that no link touches: link 1-5 is between two other
    nodes (tags), so it stays in inter_ranges.csv, and no ranges.csv is written."""
    mapping = tmp_path / "map.toml"
    mapping.write_text("[anchors]\n7 = [0.0, 0.0, 0.0]\n")
    out = tmp_path / "tables"
    assert main(["bag", "convert", str(bags["ros1"]), "-o", str(out), "--map", str(mapping)]) == 0
    assert "between an anchor and a tag" not in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["anchors.csv", "inter_ranges.csv"]
    inter = pd.read_csv(out / "inter_ranges.csv")
    assert (inter["node_a"].tolist(), inter["node_b"].tolist()) == ([1] * 4, [5] * 4)


def test_bag_convert_bad_pattern_is_one_line_and_writes_nothing(
    bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "tables"
    assert main(["bag", "convert", str(bags["ros1"]), "-o", str(out), "--topic-pattern", "/r/{a}/{b}"]) == 1
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(bags["ros1"]) in err and "'/r/{a}/{b}' matches no topic" in err
    assert not out.exists()


def test_bag_convert_missing_bag_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bag", "info", str(tmp_path / "nope.bag")]) == 1
    assert "nope.bag: no such bag file or folder" in capsys.readouterr().err


@pytest.mark.parametrize("mapping", ["/mocap/uav5", "/mocap/uav5=five", "=5"])
def test_bag_convert_bad_mapping_is_a_usage_error(
    bags: dict[str, Path], tmp_path: Path, mapping: str
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["bag", "convert", str(bags["ros1"]), "-o", str(tmp_path), "--truth", mapping])
    assert exc.value.code == 2


def test_real_subprocess(bags: dict[str, Path]) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "uwbswarm.cli.main", "bag", "info", str(bags["ros2"] / "metadata.yaml")],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "inter-node range 5-1" in out.stdout


# The ROS 2 twin gives identical tables (tests/io/test_bags.py), so its ~25 s solve runs with -m slow only.
@pytest.mark.parametrize("kind", ["ros1", pytest.param("ros2", marks=pytest.mark.slow)])
def test_solve_ranges_from_the_tiers_bag(tiers_root: Path, tmp_path: Path, kind: str) -> None:
    """The held-out call: anchors.csv of the 4 responders, the bag as --ranges, tags 5 and 6 tracked."""
    folder = tiers_root / CASE2 / kind
    found = sorted(folder.glob("*.bag")) if kind == "ros1" else sorted(folder.glob("*/metadata.yaml"))
    if len(found) != 1:
        pytest.skip(f"no {kind} bag of {CASE2} under {folder}")
    bag = found[0] if kind == "ros1" else found[0].parent
    anchors = tmp_path / "anchors.csv"
    anchors.write_text(CASE2_ANCHORS_CSV)
    out = tmp_path / "fixes.csv"
    argv = [
        "solve",
        "--anchors",
        str(anchors),
        "--ranges",
        str(bag),
        "--track",
        "smoother",
        "--side",
        "above",
    ]
    assert main([*argv, "-o", str(out)]) == 0
    fixes = pd.read_csv(out)
    assert sorted(fixes["tag_id"].unique()) == [5, 6]
    ok = fixes[fixes["status"] == "OK"]
    assert len(ok) > 0.6 * len(fixes)
    assert ok["z"].median() > 1.0  # the tags fly about 1 m above the responders (z = 0.21 m)
    # Where the track slid down its valley into the responders' plane (z unobserved there, 1 m below the
    # truth), it says so: 190 of its 196 rows are ILL_CONDITIONED (the rest hold it inside 2.7 sigma_z).
    flat = fixes[fixes["z"] < 0.3]
    assert len(flat) > 100 and (flat["status"] != "OK").mean() > 0.95


def test_bag_convert_of_the_tiers_bag_writes_the_responders_links_as_anchor_ranges(
    tiers_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Case 2 with its 4 responders named (nodes 1-4): the 8 responder-tag links are ranges.csv of tags 5
    and 6, the rows solve --ranges BAG takes as anchor ranges; the bag has no tag-tag link."""
    found = sorted((tiers_root / CASE2 / "ros1").glob("*.bag"))
    if len(found) != 1:
        pytest.skip(f"no ros1 bag of {CASE2}")
    out = tmp_path / "tables"
    argv = ["bag", "convert", str(found[0]), "-o", str(out), "--format", "json"]
    for k in range(1, 5):
        argv += ["--anchor", f"/platform_0{k}={k}"]
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert (summary["measurements"], summary["anchor_links"], summary["anchor_ranges"]) == (4992, 4992, 4992)
    assert sorted(p.name for p in out.iterdir()) == ["anchors.csv", "ranges.csv"]
    ranges = pd.read_csv(out / "ranges.csv")
    links = ranges.groupby(["tag_id", "anchor_id"]).size()
    assert links.index.tolist() == [(tag, a) for tag in (5, 6) for a in (1, 2, 3, 4)]
    assert links.sum() == 4992


def test_calibrating_from_a_bag_with_a_survey_short_of_a_node_says_whom_it_took_for_tags(
    tiers_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    found = sorted((tiers_root / CASE2 / "ros1").glob("*.bag"))
    if len(found) != 1:
        pytest.skip(f"no ros1 bag of {CASE2}")
    survey = tmp_path / "three.csv"
    survey.write_text("\n".join(CASE2_ANCHORS_CSV.strip().splitlines()[:-1]) + "\n")  # node 4 left out
    argv = ["calibrate", "--anchors", str(survey), "--ranges", str(found[0]), "-o", str(tmp_path / "c.csv")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"(the bag's nodes [4, 5, 6] are taken as tags: they are not in {survey})" in err


def test_a_comma_list_of_pose_sources_asks_for_one_per_option(capsys: pytest.CaptureFixture[str]) -> None:
    """evaluate --truth takes BAG:A=1,B=2; bag convert takes one TOPIC=ID per --truth (or --anchor), and
    said the whole list was no pose topic of the bag."""
    with pytest.raises(SystemExit) as exc:
        main(["bag", "convert", "x.bag", "-o", "out", "--truth", "/a/pose=1,/b/pose=2"])
    assert exc.value.code == 2
    assert "one TOPIC=ID per option; repeat it" in capsys.readouterr().err
