"""uwbswarm.io.bagmcap.McapIndex: MCAP bags read in bulk give what rosbags gives, and fall back to it.

Every MCAP bag here is a copy of a ROS 2 SQLite bag made with rosbags' writer (``bag_synthetic.copy_mcap``):
uncompressed, lz4 and zstd chunks; rosbags' 1 MiB chunks or small ones with the messages written pairwise
out of order (so the log times run backwards inside chunks and across their ends). The SQLite original is
the twin whose tables the MCAP copy must reproduce exactly.
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from bag_synthetic import copy_mcap, write_bag
from uwbswarm.cli.main import main
from uwbswarm.errors import DatasetError
from uwbswarm.io import bag_messages as bags_module
from uwbswarm.io.bagcols import COLUMN_TYPES, decode_columns, raw_messages
from uwbswarm.io.bagfile import open_bag
from uwbswarm.io.bagmcap import McapIndex
from uwbswarm.io.bags import read_bag

T0 = 1_700_000_000 * 10**9
MS = 1_000_000
N = 60
RANGE_TOPICS = [f"/uwb/tof/n_{a}/n_{b}/distance" for a, b in ((1, 5), (5, 1), (2, 5), (5, 2), (3, 6))]
TRUTH = {"/mocap/uav5": 5}
ANCHORS = {"/anchor_2": 2}
#: (compression, messages per chunk or None for rosbags' 1 MiB, written pairwise out of order)
VARIANTS = [("", None, False), ("lz4", None, False), ("zstd", None, False), ("", 7, True), ("lz4", 5, True)]
VARIANTS += [("zstd", 11, True)]
CASE2 = "case2_inside_over_parallel"
CASE2_TRUTH = {"/vrpn_client_node/uwb_01/pose": 5, "/vrpn_client_node/uwb_02/pose": 6}
CASE2_ANCHORS = {f"/platform_0{k}": k for k in range(1, 5)}
FOOTER_SIZE = 37  # opcode, length, summary_start, summary_offset_start, summary_crc, magic


def _scene(store: Any) -> list[tuple[str, str, int, Any]]:
    """Range links at 40 Hz with jitter, a PoseStamped truth, a constant anchor pose received with it (ties
    between topics), an Odometry whose frame ids change length (payloads of several sizes on one topic) and
    a PoseWithCovarianceStamped, in receive order."""
    ty = store.types
    header, stamp = ty["std_msgs/msg/Header"], ty["builtin_interfaces/msg/Time"]
    pose, point, quat = (ty[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))
    cov_pose, twist = ty["geometry_msgs/msg/PoseWithCovariance"], ty["geometry_msgs/msg/TwistWithCovariance"]
    vec, tw = ty["geometry_msgs/msg/Vector3"], ty["geometry_msgs/msg/Twist"]
    gen = np.random.default_rng(3)

    def hdr(ns: int, frame: str = "uwb") -> Any:
        return header(stamp=stamp(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)

    def p(x: float, y: float, z: float) -> Any:
        return pose(position=point(x=x, y=y, z=z), orientation=quat(x=0.0, y=0.0, z=0.6, w=0.8))

    out = []
    for j, topic in enumerate(RANGE_TOPICS):
        for k in range(N):
            t = T0 + k * 25 * MS + j * 300_000 + int(gen.integers(0, 2 * MS))
            msg = ty["sensor_msgs/msg/Range"](
                header=hdr(t - 2 * MS),
                radiation_type=2,
                field_of_view=0.1,
                min_range=0.1,
                max_range=30.0,
                range=float(gen.uniform(0.5, 9.0)),
            )
            out.append((topic, "sensor_msgs/msg/Range", t, msg))
    for k in range(N):
        t = T0 + k * 20 * MS + 3 * MS
        truth = ty["geometry_msgs/msg/PoseStamped"](header=hdr(t, "world"), pose=p(0.01 * k, 1.0, 2.0))
        out.append(("/mocap/uav5", "geometry_msgs/msg/PoseStamped", t, truth))
        anchor = ty["geometry_msgs/msg/PoseStamped"](header=hdr(0, "world"), pose=p(3.0, 2.0, 0.2))
        out.append(("/anchor_2", "geometry_msgs/msg/PoseStamped", t, anchor))  # a tie with the truth
        odom = ty["nav_msgs/msg/Odometry"](
            header=hdr(t, "odom" * (1 + k % 3)),
            child_frame_id="base" * (k % 4),
            pose=cov_pose(pose=p(float(k), 0.5, 0.0), covariance=np.arange(36, dtype=np.float64) * k),
            twist=twist(
                twist=tw(linear=vec(x=1.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.1)),
                covariance=np.zeros(36),
            ),
        )
        out.append(("/odom", "nav_msgs/msg/Odometry", t + 2 * MS, odom))
        amcl = ty["geometry_msgs/msg/PoseWithCovarianceStamped"](
            header=hdr(t, "map"), pose=cov_pose(pose=p(1.0, float(k), 0.0), covariance=np.full(36, 0.5 * k))
        )
        out.append(("/amcl_pose", "geometry_msgs/msg/PoseWithCovarianceStamped", t + 9 * MS, amcl))
    return sorted(out, key=lambda m: m[2])


@pytest.fixture(scope="module")
def sqlite(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_bag(tmp_path_factory.mktemp("mcap") / "scene_sqlite", _scene, "ros2")


@pytest.fixture(scope="module")
def mcaps(sqlite: Path) -> dict[tuple[str, int | None, bool], Path]:
    out = {}
    for comp, chunk, swap in VARIANTS:
        name = f"scene_mcap_{comp or 'none'}_{chunk}_{'swap' if swap else 'sorted'}"
        out[comp, chunk, swap] = copy_mcap(
            sqlite, sqlite.parent / name, compression=comp, chunk_messages=chunk, swap=swap
        )
    return out


def _read(path: Path) -> Any:
    return read_bag(path, truth_topics=TRUTH, anchor_topics=ANCHORS)


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: str(v))
def test_index_gives_rosbags_messages_and_columns(
    mcaps: dict[tuple[str, int | None, bool], Path], variant: tuple[str, int | None, bool]
) -> None:
    path = mcaps[variant]
    index = McapIndex.read(path)
    assert index is not None
    with open_bag(path) as reader:
        assert index.topics == {c.topic: c.msgtype for c in reader.connections}
        conns = [c for c in reader.connections if c.msgtype in COLUMN_TYPES]
        assert {c.msgtype for c in conns} == COLUMN_TYPES
        fast = index.raw([c.topic for c in conns])
        ref = raw_messages(reader, conns)
        assert fast is not None and fast.fast and fast.cdr and not ref.fast
        # rosbags' order: by log time, ties in chunk then record order.
        assert fast.t_ns.tolist() == ref.t_ns.tolist() and fast.conn.tolist() == ref.conn.tolist()
        assert fast.size.tolist() == ref.size.tolist()
        for a, b, n in zip(fast.start.tolist(), ref.start.tolist(), fast.size.tolist(), strict=True):
            assert fast.buf[a : a + n].tobytes() == ref.buf[b : b + n].tobytes()
        for k, c in enumerate(conns):
            got = decode_columns(fast.select(fast.conn == k), c.msgtype)
            want = decode_columns(ref.select(ref.conn == k), c.msgtype)
            assert got.keys() == want.keys()
            for key in got:
                assert np.array_equal(got[key], want[key]), (c.topic, key)
            msgs = [reader.deserialize(d, c.msgtype) for _, _, d in reader.messages(connections=[c])]
            stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]
            assert got["stamp_ns"].tolist() == stamps, c.topic
    if variant[2]:  # written out of order: the order above was not the file's
        assert not np.array_equal(np.sort(fast.t_ns), fast.t_ns[np.argsort(fast.start)])


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: str(v))
def test_read_bag_equals_the_sqlite_twin_through_the_bulk_path(
    sqlite: Path,
    mcaps: dict[tuple[str, int | None, bool], Path],
    variant: tuple[str, int | None, bool],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    want = _read(sqlite)

    def no_rosbags(*args: object) -> None:
        raise AssertionError("the MCAP bag went message by message through rosbags")

    monkeypatch.setattr(bags_module, "raw_messages", no_rosbags)
    got = _read(mcaps[variant])
    _assert_same_tables(got, want)
    assert len(got.inter.frame) > 0 and got.truth is not None and got.anchors is not None


def _assert_same_tables(a: Any, b: Any) -> None:
    pd.testing.assert_frame_equal(a.inter.frame, b.inter.frame, check_exact=True)
    pd.testing.assert_frame_equal(a.truth.frame, b.truth.frame, check_exact=True)
    pd.testing.assert_frame_equal(a.anchors.to_frame(), b.anchors.to_frame(), check_exact=True)
    assert a.times == b.times and a.flagged == b.flagged
    assert (a.n_messages, a.n_merged, a.n_single, a.n_conflict) == (
        b.n_messages,
        b.n_merged,
        b.n_single,
        b.n_conflict,
    )


def _top_records(data: bytes) -> list[tuple[int, int]]:
    """(opcode, offset) of an MCAP file's top-level records, after the magic, up to the footer."""
    out, at = [], 8
    while True:
        op, n = struct.unpack_from("<BQ", data, at)
        out.append((op, at))
        if op == 0x02:
            return out
        at += 9 + n


def _mcap_file(folder: Path) -> Path:
    (path,) = folder.glob("*.mcap")
    return path


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_no_summary_falls_back_to_rosbags(
    sqlite: Path, mcaps: dict[tuple[str, int | None, bool], Path], tmp_path: Path
) -> None:
    bag = _copy(mcaps["zstd", None, False], tmp_path / "no_summary")
    f = _mcap_file(bag)
    data = bytearray(f.read_bytes())
    # Footer: opcode, length, then summary_start u64 (0: no summary section), summary_offset_start u64.
    data[-FOOTER_SIZE + 9 : -FOOTER_SIZE + 25] = bytes(16)
    f.write_bytes(bytes(data))
    assert McapIndex.read(bag) is None
    _assert_same_tables(_read(bag), _read(sqlite))


def test_unknown_chunk_compression_falls_back_and_rosbags_names_it(
    mcaps: dict[tuple[str, int | None, bool], Path], tmp_path: Path
) -> None:
    bag = _copy(mcaps["zstd", None, False], tmp_path / "brotli")
    f = _mcap_file(bag)
    data = f.read_bytes()
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - FOOTER_SIZE + 9)
    # The ChunkIndex records of the summary name the codec ("zstd", 4 bytes); another of the same length.
    summary = data[summary_start:].replace(b"\x04\x00\x00\x00zstd", b"\x04\x00\x00\x00brot")
    f.write_bytes(data[:summary_start] + summary)
    assert McapIndex.read(bag) is None
    with pytest.raises(DatasetError, match=r"cannot read the bag.*brot") as err:
        read_bag(bag)
    assert str(bag) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("keep", [0.3, 0.9, 0.999])
def test_truncated_mcap_names_the_bag(
    mcaps: dict[tuple[str, int | None, bool], Path], tmp_path: Path, keep: float
) -> None:
    bag = _copy(mcaps["lz4", 5, True], tmp_path / "cut")
    f = _mcap_file(bag)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * keep)])
    assert McapIndex.read(bag) is None
    with pytest.raises(DatasetError, match="cannot read the bag") as err:
        read_bag(bag)
    assert str(bag) in str(err.value) and "\n" not in str(err.value)


def test_damaged_message_index_falls_back_to_rosbags(
    sqlite: Path, mcaps: dict[tuple[str, int | None, bool], Path], tmp_path: Path
) -> None:
    bag = _copy(mcaps["", 7, True], tmp_path / "bad_index")
    f = _mcap_file(bag)
    data = bytearray(f.read_bytes())
    # The first MessageIndex record (after the first chunk) with entries: its first entry's offset points
    # into the middle of a record. Body: channel_id u16, array length u32, then (log_time u64, offset u64).
    at = next(
        at for op, at in _top_records(bytes(data)) if op == 0x07 and data[at + 11 : at + 15] != bytes(4)
    )
    struct.pack_into("<Q", data, at + 9 + 6 + 8, 1)
    f.write_bytes(bytes(data))
    index = McapIndex.read(bag)
    assert index is not None
    assert index.raw(sorted(index.topics)) is None
    _assert_same_tables(_read(bag), _read(sqlite))


# --- the shared TIERS recording, copied into MCAP ------------------------------------------------------


@pytest.fixture(scope="module")
def tiers_case2(tiers_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The case 2 ROS 2 SQLite bag and its MCAP copy (zstd chunks, as ``ros2 bag record`` writes them)."""
    folder = tiers_root / CASE2 / "ros2"
    found = sorted(p for p in folder.glob("*") if (p / "metadata.yaml").is_file())
    if len(found) != 1:
        pytest.skip(f"shared TIERS recording {CASE2} not found under {folder} (set UWBSWARM_SHARED)")
    return found[0], copy_mcap(found[0], tmp_path_factory.mktemp("tiers_mcap") / "case2", compression="zstd")


def test_tiers_mcap_read_bag_equals_the_sqlite_twin(tiers_case2: tuple[Path, Path]) -> None:
    sqlite, mcap = tiers_case2
    assert McapIndex.read(mcap) is not None
    a = read_bag(sqlite, truth_topics=CASE2_TRUTH, anchor_topics=CASE2_ANCHORS)
    b = read_bag(mcap, truth_topics=CASE2_TRUTH, anchor_topics=CASE2_ANCHORS)
    _assert_same_tables(a, b)
    assert (len(b.inter.frame), b.n_messages, b.n_merged, b.n_conflict) == (4992, 9906, 4914, 0)


def test_tiers_mcap_bag_convert_writes_the_sqlite_twins_bytes(
    tiers_case2: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    outputs = []
    for k, bag in enumerate(tiers_case2):
        out = tmp_path / f"tables{k}"
        argv = ["bag", "convert", str(bag), "-o", str(out), "--format", "json"]
        for topic, tag in CASE2_TRUTH.items():
            argv += ["--truth", f"{topic}={tag}"]
        for topic, anchor in CASE2_ANCHORS.items():
            argv += ["--anchor", f"{topic}={anchor}"]
        assert main(argv) == 0
        summary = capsys.readouterr().out.replace(str(bag), "BAG").replace(str(out), "OUT")
        outputs.append(({p.name: p.read_bytes() for p in out.iterdir()}, summary))
    (files_a, text_a), (files_b, text_b) = outputs
    assert sorted(files_a) == ["anchors.csv", "ranges.csv", "truth.csv"]  # nodes 1-4 named: anchor ranges
    assert files_a == files_b
    assert text_a == text_b and '"measurements": 4992' in text_a


def test_damaged_lz4_chunk_names_the_bag(
    mcaps: dict[tuple[str, int | None, bool], Path], tmp_path: Path
) -> None:
    bag = _copy(mcaps["lz4", None, False], tmp_path / "bad_lz4")
    f = _mcap_file(bag)
    data = bytearray(f.read_bytes())
    at = next(at for op, at in _top_records(bytes(data)) if op == 0x06)  # the first chunk
    (length,) = struct.unpack_from("<Q", data, at + 1)
    middle = at + 9 + length // 2
    data[middle : middle + 64] = bytes(64)  # zeros in the middle of the compressed records
    f.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="cannot read the bag") as err:
        read_bag(bag)
    assert str(bag) in str(err.value) and "\n" not in str(err.value)


def test_damaged_zstd_chunk_is_an_error_not_a_partial_read(
    mcaps: dict[tuple[str, int | None, bool], Path], tmp_path: Path
) -> None:
    """zstd frames without a checksum decompress damage to garbage of the right size; rosbags would then read
    part of the bag silently, so the bulk reader says the chunk is damaged instead of falling back."""
    bag = _copy(mcaps["zstd", None, False], tmp_path / "bad_zstd")
    f = _mcap_file(bag)
    data = bytearray(f.read_bytes())
    at = next(at for op, at in _top_records(bytes(data)) if op == 0x06)  # the first chunk
    (length,) = struct.unpack_from("<Q", data, at + 1)
    middle = at + 9 + length // 2
    data[middle : middle + 64] = bytes(64)
    f.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"cannot read the bag.*chunk at byte \d+ is damaged") as err:
        read_bag(bag)
    assert str(bag) in str(err.value) and "\n" not in str(err.value)


def test_uncompressed_chunk_whose_records_do_not_fit_is_an_error(
    mcaps: dict[tuple[str, int | None, bool], Path], tmp_path: Path
) -> None:
    bag = _copy(mcaps["", 7, True], tmp_path / "bad_records")
    f = _mcap_file(bag)
    data = bytearray(f.read_bytes())
    at = next(at for op, at in _top_records(bytes(data)) if op == 0x06)  # the first chunk
    # Chunk body: start, end, uncompressed size (u64 each), crc (u32), compression "" (u32 length), the
    # records' length (u64), then the records: the first one's length becomes absurd.
    records = at + 9 + 8 + 8 + 8 + 4 + 4 + 8
    struct.pack_into("<Q", data, records + 1, 2**40)
    f.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"chunk at byte \d+ is damaged"):
        read_bag(bag)
