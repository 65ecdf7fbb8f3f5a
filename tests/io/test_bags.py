"""uwbswarm.io.bags: synthetic ROS 1 and ROS 2 bags give exact tables; bad bags fail naming the file."""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bag_synthetic import (
    ANCHOR,
    FWD,
    HEADER_LAG_NS,
    MEASUREMENTS,
    POSE,
    POSES,
    REV,
    unindexed,
    write_bag,
    write_ros1,
    write_ros2,
)
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io.bag_messages import read_messages
from uwbswarm.io.bagfile import open_bag
from uwbswarm.io.bags import BagTables, TimeSource, bag_info, is_bag, merge_twins, read_bag, topic_regex
from uwbswarm.io.tables import read_table

#: Times are float seconds since 1970: float64 resolves them to ~0.24 us.
ATOL_S = 1e-6
NS = 1_000_000_000
CASE2_TRUTH = {"/vrpn_client_node/uwb_01/pose": 5, "/vrpn_client_node/uwb_02/pose": 6}
CASE2_ANCHORS = {f"/platform_0{k}": k for k in range(1, 5)}


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    return {
        "ros1": write_ros1(root / "synthetic.bag"),
        "ros2": write_ros2(root / "synthetic_ros2"),
        "mcap": write_ros2(root / "synthetic_mcap", storage="mcap"),
    }


def _read(path: Path, time: str = "receive") -> BagTables:
    return read_bag(path, time=time, truth_topics={POSE: 5}, anchor_topics={ANCHOR: 1})


@pytest.mark.parametrize("kind", ["ros1", "ros2", "mcap"])
@pytest.mark.parametrize(("time", "column"), [("receive", 0), ("header", 1)])
def test_synthetic_bag_gives_the_exact_inter_table(
    bags: dict[str, Path], kind: str, time: str, column: int
) -> None:
    got = _read(bags[kind], time)
    f = got.inter.frame
    assert list(f.columns) == ["t", "node_a", "node_b", "range_m"]
    np.testing.assert_allclose(f["t"], [m[column] / NS for m in MEASUREMENTS], rtol=0, atol=ATOL_S)
    assert f["node_a"].tolist() == [1] * 4 and f["node_b"].tolist() == [5] * 4
    assert f["range_m"].tolist() == [m[4] for m in MEASUREMENTS]
    assert (got.n_messages, got.n_merged, got.n_single, got.n_conflict) == (7, 3, 1, 0)
    assert got.time is TimeSource(time)


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_truth_anchors_and_time_report(bags: dict[str, Path], kind: str) -> None:
    got = _read(bags[kind])
    assert got.truth is not None and got.anchors is not None
    truth = got.truth.frame
    assert truth["tag_id"].tolist() == [5, 5, 5]
    np.testing.assert_allclose(truth["t"], [p[0] / NS for p in POSES], rtol=0, atol=ATOL_S)
    assert truth[["x", "y", "z"]].to_numpy().tolist() == [[p[2], p[3], p[4]] for p in POSES]
    assert got.anchors.ids.tolist() == [1]
    assert got.anchors.positions.tolist() == [[0.5, 0.25, 0.0]]
    report = {t.topic: t for t in got.times}
    assert sorted(report) == sorted([ANCHOR, FWD, POSE, REV])
    assert report[FWD].median_offset_s == pytest.approx(-HEADER_LAG_NS / NS, abs=1e-3)
    assert report[ANCHOR].all_zero and not report[FWD].all_zero
    assert set(got.flagged) == {ANCHOR, FWD, POSE, REV}
    header = _read(bags[kind], "header").truth
    assert header is not None
    np.testing.assert_allclose(header.frame["t"], [p[1] / NS for p in POSES], rtol=0, atol=ATOL_S)


@pytest.mark.parametrize("time", ["receive", "header"])
def test_ros1_and_ros2_give_identical_tables(bags: dict[str, Path], time: str) -> None:
    a, b = _read(bags["ros1"], time), _read(bags["ros2"], time)
    pd.testing.assert_frame_equal(a.inter.frame, b.inter.frame, check_exact=True)
    assert a.truth is not None and b.truth is not None and a.anchors is not None and b.anchors is not None
    pd.testing.assert_frame_equal(a.truth.frame, b.truth.frame, check_exact=True)
    pd.testing.assert_frame_equal(a.anchors.to_frame(), b.anchors.to_frame(), check_exact=True)
    assert a.times == b.times
    c = _read(bags["mcap"], time)
    pd.testing.assert_frame_equal(a.inter.frame, c.inter.frame, check_exact=True)


def test_metadata_yaml_path_and_is_bag(bags: dict[str, Path], tmp_path: Path) -> None:
    meta = bags["ros2"] / "metadata.yaml"
    pd.testing.assert_frame_equal(read_bag(meta).inter.frame, read_bag(bags["ros2"]).inter.frame)
    assert is_bag(bags["ros1"]) and is_bag(bags["ros2"]) and is_bag(meta)
    csv = tmp_path / "ranges.csv"
    csv.write_text("t,node_a,node_b,range_m\n")
    assert not is_bag(csv) and not is_bag(tmp_path)


def test_no_tables_asked_for_gives_none(bags: dict[str, Path]) -> None:
    got = read_bag(bags["ros1"])
    assert got.truth is None and got.anchors is None
    assert sorted(t.topic for t in got.times) == [FWD, REV]


def test_bag_info_lists_topics_and_uses(bags: dict[str, Path]) -> None:
    info = bag_info(bags["ros2"])
    by = {t.topic: t for t in info.topics}
    assert by[FWD].messages == 3 and by[REV].messages == 4 and by[POSE].messages == 3
    assert by[FWD].use == "inter-node range 1-5" and by[REV].use == "inter-node range 5-1"
    assert by[POSE].use.startswith("pose") and by[FWD].msgtype == "sensor_msgs/Range"
    assert by[POSE].rate_hz == pytest.approx(10.0)
    assert info.duration_s == pytest.approx(0.3) and info.messages == 12


def test_topic_pattern_changes_the_ids(bags: dict[str, Path]) -> None:
    got = read_bag(bags["ros1"], topic_pattern="/uwb/tof/n_{b}/n_{a}/distance")
    assert got.inter.frame["node_a"].tolist() == [1] * 4  # node_a < node_b whatever the order in the name
    assert topic_regex("/r/{a}_{b}").match("/r/12_3") is not None
    with pytest.raises(ConfigError, match=r"\{a\} and \{b\}"):
        topic_regex("/uwb/{a}/distance")


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda p: p / "missing.bag", "no such bag"),
        (lambda p: p, "without metadata.yaml"),
    ],
)
def test_missing_bags_name_the_path(tmp_path: Path, make: object, match: str) -> None:
    path = make(tmp_path)  # type: ignore[operator]
    with pytest.raises(DatasetError, match=match) as err:
        read_bag(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_the_folder_above_a_bag_names_the_bags_inside(tmp_path: Path, bags: dict[str, Path]) -> None:
    (tmp_path / "ros2" / "run_1").mkdir(parents=True)
    (tmp_path / "ros2" / "run_1" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    with pytest.raises(DatasetError, match=r"not a ROS 2 bag; the bag inside it is .*ros2/run_1$"):
        read_bag(tmp_path / "ros2")
    (tmp_path / "ros2" / "run_2.bag").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"it holds 2 bags: run_1, run_2\.bag$"):
        read_bag(tmp_path / "ros2")
    with pytest.raises(
        DatasetError, match=r"a folder, not a table .* it holds 3 bags: synthetic\.bag, synthetic_mcap"
    ):
        read_table(bags["ros1"].parent)


def test_pattern_matching_nothing_names_file_pattern_and_topics(bags: dict[str, Path]) -> None:
    with pytest.raises(DatasetError) as err:
        read_bag(bags["ros1"], topic_pattern="/range/{a}/{b}")
    text = str(err.value)
    assert str(bags["ros1"]) in text and "/range/{a}/{b}" in text and FWD in text and REV in text


def test_wrong_pose_topic_is_an_error(bags: dict[str, Path]) -> None:
    with pytest.raises(DatasetError, match="not in the bag") as err:
        read_bag(bags["ros1"], truth_topics={"/nope": 5})
    assert str(bags["ros1"]) in str(err.value)
    with pytest.raises(DatasetError, match="Range"):
        read_bag(bags["ros1"], truth_topics={FWD: 5})


def test_moving_anchor_topic_becomes_an_anchor_track(bags: dict[str, Path]) -> None:
    tables = read_bag(bags["ros1"], anchor_topics={POSE: 1})
    assert tables.anchors is None and tables.anchor_tracks is not None
    assert list(tables.anchor_tracks.columns) == ["t", "anchor_id", "x", "y", "z"]
    assert (tables.anchor_tracks["anchor_id"] == 1).all() and len(tables.anchor_tracks) > 1


def test_unindexed_ros1_bag_reads_whole_from_its_chunks(
    bags: dict[str, Path], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    bad = tmp_path / "unindexed.bag"
    bad.write_bytes(unindexed(bags["ros1"].read_bytes()))
    with caplog.at_level(logging.WARNING):
        got = _read(bad)
    want = _read(bags["ros1"])
    pd.testing.assert_frame_equal(got.inter.frame, want.inter.frame)
    assert got.truth is not None and want.truth is not None
    pd.testing.assert_frame_equal(got.truth.frame, want.truth.frame)
    said = caplog.text
    assert f"{bad}: the bag has no index" in said and "did not close" in said and "lost" not in said
    info, whole = bag_info(bad), bag_info(bags["ros1"])
    assert info.topics == whole.topics and (info.start_s, info.end_s) == (whole.start_s, whole.end_s)
    assert "no index" in info.damage and whole.damage == ""


@pytest.mark.parametrize(("keep", "lost"), [(0.6, True), (0.85, False)])
def test_truncated_ros1_bag_keeps_every_whole_message(
    bags: dict[str, Path], tmp_path: Path, keep: float, lost: bool, caplog: pytest.LogCaptureFixture
) -> None:
    """A copy cut short, in its last chunk or in its index: every message before the cut is read, in order,
    and the warning says what is lost."""
    data = bags["ros1"].read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: int(len(data) * keep)])
    with caplog.at_level(logging.WARNING):
        got = read_messages(cut, pose_topics=()).ranges
    want = read_messages(bags["ros1"], pose_topics=()).ranges
    assert 0 < len(got) and (len(got) < len(want)) == lost
    pd.testing.assert_frame_equal(got, want.iloc[: len(got)].reset_index(drop=True), check_categorical=False)
    assert ("; lost the last" in caplog.text) == lost
    assert (
        f"{cut}: the bag ends at byte {len(cut.read_bytes())}, " in caplog.text and "cut short" in caplog.text
    )


def test_bag_cut_before_its_first_message_is_one_error(bags: dict[str, Path], tmp_path: Path) -> None:
    cut = tmp_path / "cut.bag"
    cut.write_bytes(bags["ros1"].read_bytes()[:3000])
    with pytest.raises(DatasetError, match=r"cut short.*0 messages in 0 chunks: nothing to read") as err:
        read_bag(cut)
    assert str(err.value).startswith(str(cut)) and "\n" not in str(err.value)
    # Not a bag at all, and a bag whose index is there but damaged: rosbags' own error, naming the file.
    fake = tmp_path / "fake.bag"
    fake.write_bytes(b"not a bag\n" * 10)
    with pytest.raises(DatasetError, match=f"{fake}: cannot read the bag: File magic is invalid"):
        read_bag(fake)


def test_truncated_ros2_storage_names_the_bag(bags: dict[str, Path], tmp_path: Path) -> None:
    import shutil

    copy = tmp_path / "cut_ros2"
    shutil.copytree(bags["ros2"], copy)
    db = next(copy.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:1000])
    with pytest.raises(DatasetError, match="cannot read the bag") as err:
        read_bag(copy)
    assert str(copy) in str(err.value)


@pytest.mark.parametrize("cut", ["mid-line", "at a line end", "a bad flow list"])
def test_broken_ros2_metadata_is_one_line_naming_it(bags: dict[str, Path], tmp_path: Path, cut: str) -> None:
    """A metadata.yaml cut short or mistyped: one line naming that file and, for a YAML error, its line (it
    was the parser's dump over eight lines, naming no line of the file)."""
    import shutil

    copy = tmp_path / "meta_ros2"
    shutil.copytree(bags["ros2"], copy)
    meta = copy / "metadata.yaml"
    text = meta.read_text()
    lines = text.splitlines(keepends=True)
    broken = {
        "mid-line": "".join(lines[:13]) + lines[13][:6],  # in a key ("  message_count: 12")
        "at a line end": "".join(lines[:3]),
        "a bad flow list": "rosbag2_bagfile_information:\n  version: [5\n  storage_identifier: sqlite3\n",
    }[cut]
    meta.write_text(broken)
    said = {
        "mid-line": r"not valid YAML at line 14, column \d+: could not find expected ':'",
        "at a line end": r"rosbag2_bagfile_information\.version is missing",
        "a bad flow list": r"not valid YAML at line 3, column 21: expected ',' or '\]'",
    }[cut]
    with pytest.raises(DatasetError, match=f"^{re.escape(str(meta))}: .*{said}") as err:
        read_bag(copy)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    ("edit", "said"),
    [
        (
            ("  version: ", "  version: six # "),
            "rosbag2_bagfile_information.version is 'six'; expected a whole number",
        ),
        (
            ("    nanoseconds: ", "    nanoseconds: soon # "),
            "rosbag2_bagfile_information.duration.nanoseconds is 'soon'; expected a whole number",
        ),
        (
            ("    topic_metadata:\n", "    topic_meta:\n"),
            "rosbag2_bagfile_information.topics_with_message_count[0].topic_metadata is missing",
        ),
    ],
)
def test_a_bad_ros2_metadata_field_is_named_with_its_value(
    bags: dict[str, Path], tmp_path: Path, edit: tuple[str, str], said: str
) -> None:
    """The field is found by reading metadata.yaml (it was told by the word "metadata" in rosbags'
    message, which names no field; a duration of text was a TypeError traceback)."""
    import shutil

    copy = tmp_path / "field_ros2"
    shutil.copytree(bags["ros2"], copy)
    meta = copy / "metadata.yaml"
    text = meta.read_text()
    assert edit[0] in text
    meta.write_text(text.replace(*edit, 1))
    with pytest.raises(DatasetError) as err, open_bag(copy):
        pass
    assert str(err.value) == f"{meta}: {said} (cut short or edited by hand?)"


def test_broken_storage_in_a_folder_named_metadata_is_not_blamed_on_metadata_yaml(
    bags: dict[str, Path], tmp_path: Path
) -> None:
    """A sound metadata.yaml beside a cut .db3: the storage is what failed, whatever the folder is named
    (a path holding "metadata" made the message blame metadata.yaml)."""
    import shutil

    copy = tmp_path / "metadata_copies" / "run"
    shutil.copytree(bags["ros2"], copy)
    db = next(copy.glob("*.db3"))
    db.write_bytes(db.read_bytes()[:1000])
    with pytest.raises(DatasetError) as err, open_bag(copy):
        pass
    assert str(err.value).startswith(f"{copy}: cannot read the bag: ")
    assert "metadata.yaml" not in str(err.value) and "edited by hand" not in str(err.value)


# --- the shared TIERS recordings ------------------------------------------------------------------------


def _tiers(root: Path, case: str) -> tuple[Path, Path]:
    folder = root / case
    ros1 = sorted((folder / "ros1").glob("*.bag"))
    ros2 = sorted(p for p in (folder / "ros2").glob("*") if (p / "metadata.yaml").is_file())
    if len(ros1) != 1 or len(ros2) != 1:
        pytest.skip(f"shared TIERS recording {case} not found under {folder} (set UWBSWARM_SHARED)")
    return ros1[0], ros2[0]


def test_tiers_case2_ros1_equals_ros2_and_merges_twins(tiers_root: Path) -> None:
    ros1, ros2 = _tiers(tiers_root, "case2_inside_over_parallel")
    a = read_bag(ros1, truth_topics=CASE2_TRUTH, anchor_topics=CASE2_ANCHORS)
    b = read_bag(ros2, truth_topics=CASE2_TRUTH, anchor_topics=CASE2_ANCHORS)
    pd.testing.assert_frame_equal(a.inter.frame, b.inter.frame, check_exact=True)
    assert a.truth is not None and b.truth is not None and a.anchors is not None and b.anchors is not None
    pd.testing.assert_frame_equal(a.truth.frame, b.truth.frame, check_exact=True)
    pd.testing.assert_frame_equal(a.anchors.to_frame(), b.anchors.to_frame(), check_exact=True)
    assert (len(a.inter.frame), a.n_messages, a.n_merged, a.n_conflict) == (4992, 9906, 4914, 0)
    assert a.anchors.positions.tolist() == [
        [2.69, 2.40, 0.21],
        [3.75, 2.39, 0.21],
        [3.77, 3.29, 0.21],
        [2.70, 3.29, 0.21],
    ]
    # The platform stamps are 0; the UWB and vrpn stamps agree with the receive time to a few ms.
    assert set(a.flagged) == set(CASE2_ANCHORS)
    assert all(abs(t.median_offset_s) < 0.05 for t in a.times if not t.flagged)


def test_tiers_case4_stamp_offset_is_flagged(tiers_root: Path) -> None:
    ros1, ros2 = _tiers(tiers_root, "case4_test1")
    a, b = read_bag(ros1), read_bag(ros2)
    pd.testing.assert_frame_equal(a.inter.frame, b.inter.frame, check_exact=True)
    assert len(a.times) == 56 and len(a.flagged) == 56
    assert all(t.median_offset_s == pytest.approx(-5.1725e6, rel=1e-4) for t in a.times)
    header = read_bag(ros1, time="header")
    shift = header.inter.frame["t"].median() - a.inter.frame["t"].median()
    assert shift == pytest.approx(-5.1725e6, rel=1e-4)


def test_merge_twins_counts_conflicts_and_keeps_both() -> None:
    ms = 1_000_000
    rows = pd.DataFrame(
        {
            "src": [1, 5, 1, 5],
            "dst": [5, 1, 5, 1],
            "t_ns": [0, 5 * ms, 100 * ms, 104 * ms],
            "stamp_ns": [0, ms // 2, 100 * ms, 100 * ms + ms // 2],
            "range_m": np.array([1.0, 1.0, 2.0, 2.5], dtype=np.float32),
        }
    )
    got = merge_twins(rows)
    assert (got.n_messages, got.n_merged, got.n_single, got.n_conflict) == (4, 1, 0, 2)
    assert got.table["range_m"].tolist() == [1.0, 2.0, 2.5]
    assert got.receive_gap_max_s == pytest.approx(0.005) and got.stamp_gap_max_s == pytest.approx(0.0005)
    far = merge_twins(rows, stamp_tol_s=1e-4)  # the stamps 0.5 ms apart are no longer twins
    assert (far.n_merged, far.n_single, far.n_conflict) == (0, 4, 0)


@pytest.mark.parametrize("case", ["case2_inside_over_parallel", "case4_test1"])
def test_tiers_columns_equal_rosbags_deserialisation(tiers_root: Path, case: str) -> None:
    from uwbswarm.io.bagcols import COLUMN_TYPES, Ros1Index, Sqlite2Index, decode_columns
    from uwbswarm.io.bagfile import open_bag

    for path in _tiers(tiers_root, case):
        index = Ros1Index.read(path) if path.is_file() else Sqlite2Index.read(path)
        assert index is not None  # the fast index reads both real containers
        with open_bag(path) as reader:
            conns = [c for c in reader.connections if c.msgtype in COLUMN_TYPES]
            raw = index.raw([c.topic for c in conns])
            assert raw is not None
            for k, c in enumerate(conns):
                cols = decode_columns(raw.select(raw.conn == k), c.msgtype)
                ref = [(t, reader.deserialize(d, c.msgtype)) for _, t, d in reader.messages(connections=[c])]
                assert raw.t_ns[raw.conn == k].tolist() == [t for t, _ in ref], c.topic
                stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in ref]
                assert cols["stamp_ns"].tolist() == stamps, c.topic
                if "range_m" in cols:
                    assert cols["range_m"].tolist() == [np.float32(m.range) for _, m in ref], c.topic
                else:
                    xyz = [[m.pose.position.x, m.pose.position.y, m.pose.position.z] for _, m in ref]
                    assert np.array_equal(cols["position"], np.array(xyz)), c.topic


def test_a_mapping_gives_a_ranged_node_one_role(
    bags: dict[str, Path], tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Range topics name each radio by one id: a node in [anchors] and [tags] is an error naming the
    mapping; a mapped node that no range topic names is said (nodes 1 and 5 range here)."""
    from uwbswarm.io.bagmap import read_bag_map

    both = tmp_path / "both.toml"
    both.write_text(f'[anchors]\n1 = [0.0, 0.0, 0.0]\n[tags]\n1 = "{POSE}"\n')
    with pytest.raises(ConfigError, match=r"both.toml: node 1 is in \[anchors\] and in \[tags\]"):
        read_bag(bags["ros1"], mapping=read_bag_map(both))
    typo = tmp_path / "typo.toml"
    typo.write_text(f'[anchors]\n1 = [0.0, 0.0, 0.0]\n[tags]\n9 = "{POSE}"\n')
    with caplog.at_level(logging.WARNING):
        tables = read_bag(bags["ros1"], mapping=read_bag_map(typo))
    assert tables.truth is not None
    assert "typo.toml: nodes [9] of the mapping are in no range topic" in caplog.text


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_payload_bytes_that_look_like_a_message_record_are_not_taken_for_one(
    tmp_path: Path, compression: str
) -> None:
    """The walk of a bag without its index finds message records by their header pattern all at once: a
    message whose payload holds that very pattern (a bag inside a bag, a hex dump) must not add a message."""
    import struct

    from uwbswarm.io.bag_recover import recover_ros1
    from uwbswarm.io.bagcols import Ros1Index

    # A whole message record as rosbags writes it (op, conn, time; 38-byte header), with 4 data bytes.
    # (Every byte under 0x80, so that the string's UTF-8 keeps them as they are.)
    op = struct.pack("<I", 4) + b"op=\x02"
    conn = struct.pack("<I", 9) + b"conn=" + struct.pack("<I", 0)
    stamp = struct.pack("<I", 13) + b"time=" + struct.pack("<II", 0x10203040, 5)
    fake = struct.pack("<I", 38) + op + conn + stamp + struct.pack("<I", 4) + b"abcd"

    def build(store: object) -> list[tuple[str, str, int, object]]:
        string = store.types["std_msgs/msg/String"]  # type: ignore[attr-defined]
        t0 = 1_700_000_000_000_000_000
        text = [(fake * (1 + k % 3)).decode("latin-1") for k in range(200)]
        return [("/dump", "std_msgs/msg/String", t0 + k * 10**7, string(data=text[k])) for k in range(200)]

    whole = write_bag(tmp_path / "dump.bag", build, "ros1", compression=compression, chunk_bytes=4096)
    killed = tmp_path / "killed.bag"
    killed.write_bytes(unindexed(whole.read_bytes()))
    got, want = recover_ros1(killed), Ros1Index.read(whole)
    assert got is not None and want is not None and len(want.time) == 200
    for name in ("time", "conn", "chunk", "offset"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name))
