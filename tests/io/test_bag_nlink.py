"""Bags of nlink_parser LinkTrack messages, other pose types, the mapping file and moving anchors.

The synthetic scene: LinkTrack anchors A0..A3 (module ids 0-3); tags 1 and 2 publish NODE_FRAME2 under
the namespaces /uav1 and /uav2 (tag 1 also ranges tag 2); tag 4 publishes TAG_FRAME0; anchor A0 publishes an
ANCHOR_FRAME0 listing tag 5. Truth of tag 1 is a PoseWithCovarianceStamped, of tag 2 a tf frame; a ground
platform's Odometry carries two anchors. Written as ROS 1, ROS 2 SQLite and ROS 2 MCAP.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from bag_synthetic import unindexed, write_bag
from uwbswarm.cli.main import main
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io.bagcols import COLUMN_TYPES, Ros1Index, Sqlite2Index, decode_columns, raw_messages
from uwbswarm.io.bagfile import open_bag
from uwbswarm.io.bagmap import BagMap, read_bag_map
from uwbswarm.io.bags import read_bag

T0 = 1_700_000_000 * 1_000_000_000
MS = 1_000_000
ANCHORS = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0], [0.0, 10.0, 2.0]])
TAGS = {1: np.array([3.0, 4.0, 1.5]), 2: np.array([6.0, 5.0, 2.0]), 4: np.array([5.0, 5.0, 1.0])}
TAG5 = np.array([2.0, 8.0, 1.0])
N = 10
YAW = 0.3
OFFSETS = {11: (0.5, 0.0, 0.2), 12: (-0.5, 0.0, 0.2)}


def _cm(d: float) -> float:
    """A distance on the whole centimetre (as the frames carry them), in float32."""
    return float(np.float32(round(d, 2)))


def _dist(p: np.ndarray, q: np.ndarray) -> float:
    return _cm(float(np.linalg.norm(p - q)))


def _platform(k: int) -> tuple[np.ndarray, np.ndarray]:
    return np.array([1.0 + 0.1 * k, 2.0, 0.0]), Rotation.from_euler("z", YAW + 0.05 * k).as_quat()


def _scene(
    store: Any, *, same_ids: bool = False, only_nodes: bool = False
) -> list[tuple[str, str, int, Any]]:
    ty = store.types
    node2, frame2 = ty["nlink_parser/msg/LinktrackNode2"], ty["nlink_parser/msg/LinktrackNodeframe2"]
    tagframe, anchorframe = (
        ty["nlink_parser/msg/LinktrackTagframe0"],
        ty["nlink_parser/msg/LinktrackAnchorframe0"],
    )
    ltag = ty["nlink_parser/msg/LinktrackTag"]
    header_t, time_t = ty["std_msgs/msg/Header"], ty["builtin_interfaces/msg/Time"]
    pose_t, point_t, quat_t = (ty[f"geometry_msgs/msg/{n}"] for n in ("Pose", "Point", "Quaternion"))
    pwc, pwcs = ty["geometry_msgs/msg/PoseWithCovariance"], ty["geometry_msgs/msg/PoseWithCovarianceStamped"]
    twc, twist, vec = (
        ty["geometry_msgs/msg/TwistWithCovariance"],
        ty["geometry_msgs/msg/Twist"],
        ty["geometry_msgs/msg/Vector3"],
    )
    odom_t, tfm, tfs, trf = (
        ty["nav_msgs/msg/Odometry"],
        ty["tf2_msgs/msg/TFMessage"],
        ty["geometry_msgs/msg/TransformStamped"],
        ty["geometry_msgs/msg/Transform"],
    )
    extra = {"seq": 0} if "seq" in header_t.__dataclass_fields__ else {}
    f3, f4 = (np.zeros(n, np.float32) for n in (3, 4))

    def hdr(ns: int, frame: str = "world") -> Any:
        return header_t(
            stamp=time_t(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame, **extra
        )

    def pose(p: np.ndarray, q: np.ndarray) -> Any:
        return pose_t(
            position=point_t(x=float(p[0]), y=float(p[1]), z=float(p[2])),
            orientation=quat_t(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        )

    out = []
    for k in range(N):
        t = T0 + k * 100 * MS
        local = 1000 + 100 * k
        for tag in (1, 2):
            nodes = [
                node2(role=1, id=j, dis=_dist(TAGS[tag], a), fp_rssi=-80.0 - j, rx_rssi=-78.0 - j)
                for j, a in enumerate(ANCHORS)
            ]
            if tag == 1:
                nodes.append(node2(role=2, id=2, dis=_dist(TAGS[1], TAGS[2]), fp_rssi=-81.0, rx_rssi=-79.0))
            msg = frame2(
                role=2,
                id=1 if same_ids else tag,
                local_time=local,
                system_time=0,
                voltage=5.0,
                pos_3d=f3,
                eop_3d=f3,
                vel_3d=f3,
                angle_3d=f3,
                quaternion=f4,
                imu_gyro_3d=f3,
                imu_acc_3d=f3,
                nodes=nodes,
            )
            out.append(
                (
                    f"/uav{tag}/nlink_linktrack_nodeframe2",
                    "nlink_parser/msg/LinktrackNodeframe2",
                    t + tag * MS,
                    msg,
                )
            )
        dis = np.zeros(8, np.float32)
        dis[:4] = [_dist(TAGS[4], a) for a in ANCHORS]
        out.append(
            (
                "/nlink_linktrack_tagframe0",
                "nlink_parser/msg/LinktrackTagframe0",
                t + 3 * MS,
                tagframe(
                    role=2,
                    id=4,
                    local_time=local,
                    system_time=0,
                    voltage=5.0,
                    pos_3d=f3,
                    eop_3d=f3,
                    vel_3d=f3,
                    dis_arr=dis,
                    angle_3d=f3,
                    quaternion=f4,
                    imu_gyro_3d=f3,
                    imu_acc_3d=f3,
                ),
            )
        )
        dis5 = np.zeros(8, np.float32)
        dis5[:4] = [_dist(TAG5, a) for a in ANCHORS]
        out.append(
            (
                "/nlink_linktrack_anchorframe0",
                "nlink_parser/msg/LinktrackAnchorframe0",
                t + 4 * MS,
                anchorframe(
                    role=1,
                    id=0,
                    local_time=local,
                    system_time=0,
                    voltage=5.0,
                    nodes=[ltag(role=2, id=5, pos_3d=f3, dis_arr=dis5)],
                ),
            )
        )
        ident = np.array([0.0, 0.0, 0.0, 1.0])
        cov = np.arange(36, dtype=np.float64)
        out.append(
            (
                "/vrpn/uav1",
                "geometry_msgs/msg/PoseWithCovarianceStamped",
                t + 5 * MS,
                pwcs(header=hdr(t + 5 * MS), pose=pwc(pose=pose(TAGS[1] + 0.01 * k, ident), covariance=cov)),
            )
        )
        p, q = _platform(k)
        zero = vec(x=0.0, y=0.0, z=0.0)
        out.append(
            (
                "/odom",
                "nav_msgs/msg/Odometry",
                t + 6 * MS,
                odom_t(
                    header=hdr(t + 6 * MS, "odom"),
                    child_frame_id="base_link",
                    pose=pwc(pose=pose(p, q), covariance=cov),
                    twist=twc(twist=twist(linear=zero, angular=zero), covariance=cov),
                ),
            )
        )
        tr = trf(
            translation=vec(x=float(TAGS[2][0]), y=float(TAGS[2][1]), z=float(TAGS[2][2] + 0.01 * k)),
            rotation=quat_t(x=0.0, y=0.0, z=0.0, w=1.0),
        )
        other = trf(translation=vec(x=9.0, y=9.0, z=9.0), rotation=quat_t(x=0.0, y=0.0, z=0.0, w=1.0))
        out.append(
            (
                "/tf",
                "tf2_msgs/msg/TFMessage",
                t + 7 * MS,
                tfm(
                    transforms=[
                        tfs(header=hdr(t + 7 * MS), child_frame_id="other", transform=other),
                        tfs(header=hdr(t + 7 * MS), child_frame_id="uav2_base", transform=tr),
                    ]
                ),
            )
        )
    if only_nodes:  # NODE frames number anchors by module id, TAG/ANCHOR_FRAME0 by slot + 1
        return [m for m in out if m[0] not in ("/nlink_linktrack_tagframe0", "/nlink_linktrack_anchorframe0")]
    return out


KINDS = ("ros1", "ros2", "mcap")


@pytest.fixture(scope="module")
def nlink_bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("nlink_bags")
    out = {k: write_bag(root / (f"{k}.bag" if k == "ros1" else k), _scene, k) for k in KINDS}
    out["same_ids"] = write_bag(root / "same.bag", lambda s: _scene(s, same_ids=True), "ros1")
    for k in ("ros1", "ros2"):
        name = "nodes.bag" if k == "ros1" else "nodes"
        out[f"nodes_{k}"] = write_bag(root / name, lambda s: _scene(s, only_nodes=True), k)
    return out


def _map(tmp_path: Path) -> Path:
    path = tmp_path / "map.toml"
    path.write_text(
        '[tags]\n1 = "/vrpn/uav1"\n2 = "/tf:uav2_base"\n4 = ""\n'
        '[platform]\npose = "/odom"\nanchors = { 11 = [0.5, 0.0, 0.2], 12 = [-0.5, 0.0, 0.2] }\n'
    )
    return path


def test_nlink_ranges_are_the_frames_rows(nlink_bags: dict[str, Path]) -> None:
    tables = read_bag(nlink_bags["ros1"])
    assert tables.ranges is not None and tables.n_nlink == 4 * N
    r = tables.ranges.frame
    # NODE_FRAME2 rows: tag = the message id, anchor = the module id (0-based); TAG/ANCHOR_FRAME0: slot + 1.
    for tag, first_anchor in ((1, 0), (2, 0), (4, 1), (5, 1)):
        rows = r[r["tag_id"] == tag]
        assert len(rows) == 4 * N, tag
        assert sorted(set(rows["anchor_id"])) == list(range(first_anchor, first_anchor + 4))
        pos = TAG5 if tag == 5 else TAGS[tag]
        for j, a in enumerate(ANCHORS):
            got = rows.loc[rows["anchor_id"] == j + first_anchor, "range_m"].to_numpy()
            assert np.allclose(got, _dist(pos, a), atol=1e-6), (tag, j)
    node_rows = r[r["tag_id"].isin([1, 2])]
    assert np.allclose(node_rows.loc[node_rows["anchor_id"] == 2, "fp_rssi_db"], -82.0)
    assert r[r["tag_id"].isin([4, 5])]["fp_rssi_db"].isna().all()
    inter = tables.inter.frame
    assert len(inter) == N and (inter["node_a"] == 1).all() and (inter["node_b"] == 2).all()
    assert np.allclose(inter["range_m"], _dist(TAGS[1], TAGS[2]))
    t = r.loc[r["tag_id"] == 1, "t"].to_numpy()
    assert np.allclose(np.unique(t) - T0 * 1e-9, np.arange(N) * 0.1 + 0.001, atol=1e-6)


def test_module_clock_is_the_header_time_of_nlink_topics(nlink_bags: dict[str, Path]) -> None:
    tables = read_bag(nlink_bags["ros1"], time="header")
    assert tables.ranges is not None
    t = np.unique(tables.ranges.frame["t"])
    assert np.allclose(t, 1.0 + 0.1 * np.arange(N))
    flagged = set(tables.flagged)
    assert "/uav1/nlink_linktrack_nodeframe2" in flagged  # a module clock is not the receive clock


@pytest.mark.parametrize("kind", ["ros2", "mcap"])
def test_ros1_and_ros2_give_identical_tables(nlink_bags: dict[str, Path], kind: str, tmp_path: Path) -> None:
    mapping = read_bag_map(_map(tmp_path))
    one, two = (read_bag(nlink_bags[k], mapping=mapping) for k in ("ros1", kind))
    assert one.ranges is not None and two.ranges is not None
    pd.testing.assert_frame_equal(one.ranges.frame, two.ranges.frame)
    pd.testing.assert_frame_equal(one.inter.frame, two.inter.frame)
    assert one.truth is not None and two.truth is not None
    pd.testing.assert_frame_equal(one.truth.frame, two.truth.frame)
    assert one.anchor_tracks is not None and two.anchor_tracks is not None
    pd.testing.assert_frame_equal(one.anchor_tracks, two.anchor_tracks)


def test_pose_types_tf_and_platform(nlink_bags: dict[str, Path], tmp_path: Path) -> None:
    tables = read_bag(nlink_bags["ros1"], mapping=read_bag_map(_map(tmp_path)))
    assert tables.truth is not None and tables.tag_ids == (1, 2, 4)
    truth = tables.truth.frame
    one, two = truth[truth["tag_id"] == 1], truth[truth["tag_id"] == 2]
    assert np.allclose(one[["x", "y", "z"]].to_numpy(), TAGS[1] + 0.01 * np.arange(N)[:, None])
    assert np.allclose(two[["x", "y"]].to_numpy(), TAGS[2][:2]) and len(two) == N  # only frame uav2_base
    tracks = tables.anchor_tracks
    assert tracks is not None and sorted(set(tracks["anchor_id"])) == [11, 12]
    for k in range(N):
        p, q = _platform(k)
        want = p + Rotation.from_quat(q).apply(np.array(OFFSETS[11]))
        got = tracks[tracks["anchor_id"] == 11][["x", "y", "z"]].to_numpy()[k]
        assert np.allclose(got, want)
    assert tables.platform is not None and len(tables.platform) == N
    with pytest.raises(
        DatasetError,
        match=r"no transform to the frame\(s\) /tf:nope on their tf topic; the frames it has: /tf:",
    ):
        read_bag(nlink_bags["ros1"], truth_topics={"/tf:nope": 7})


def test_an_unindexed_bag_gives_the_tables_of_the_whole_one(
    nlink_bags: dict[str, Path], tmp_path: Path
) -> None:
    """nlink_parser and tf messages (read one by one) of a bag rosbags refuses: decoded from the chunks."""
    bad = tmp_path / "killed.bag"
    bad.write_bytes(unindexed(nlink_bags["ros1"].read_bytes()))
    mapping = read_bag_map(_map(tmp_path))
    got, want = read_bag(bad, mapping=mapping), read_bag(nlink_bags["ros1"], mapping=mapping)
    assert got.ranges is not None and want.ranges is not None and got.n_nlink == want.n_nlink == 4 * N
    pd.testing.assert_frame_equal(got.ranges.frame, want.ranges.frame)
    pd.testing.assert_frame_equal(got.inter.frame, want.inter.frame)
    assert got.truth is not None and want.truth is not None
    pd.testing.assert_frame_equal(got.truth.frame, want.truth.frame)
    pd.testing.assert_frame_equal(got.anchor_tracks, want.anchor_tracks)


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_a_killed_recording_of_many_chunks_loses_only_its_damaged_chunk(
    tmp_path: Path, compression: str, caplog: pytest.LogCaptureFixture
) -> None:
    """Several chunks, compressed or not, without the index: every table as from the whole bag. With the
    last chunk's bytes zeros (a power cut writes a file's size before its last blocks), that chunk alone is
    lost, and said; the others are read."""
    import logging

    from uwbswarm.io.bagcols import Ros1Index

    whole = write_bag(tmp_path / "whole.bag", _scene, "ros1", compression=compression, chunk_bytes=2048)
    index = Ros1Index.read(whole)
    assert index is not None and len(index.chunks) >= 4
    killed = tmp_path / "killed.bag"
    killed.write_bytes(unindexed(whole.read_bytes()))
    mapping = read_bag_map(_map(tmp_path))
    got, want = read_bag(killed, mapping=mapping), read_bag(whole, mapping=mapping)
    assert got.ranges is not None and want.ranges is not None
    pd.testing.assert_frame_equal(got.ranges.frame, want.ranges.frame)
    assert got.truth is not None and want.truth is not None
    pd.testing.assert_frame_equal(got.truth.frame, want.truth.frame)
    at, length, _ = index.chunks[-1]
    data = bytearray(killed.read_bytes())
    data[at : at + length] = bytes(length)
    zeroed = tmp_path / "zeroed.bag"
    zeroed.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING):
        read_bag(zeroed)
    from uwbswarm.io.bag_recover import recover_ros1

    recovered = recover_ros1(zeroed)
    assert recovered is not None and 0 < len(recovered.time) < len(index.time)
    said = caplog.text
    assert ("cannot be decompressed" in said) if compression != "none" else ("that are no records" in said)


def test_an_open_chunk_of_a_killed_recorder_is_read(tmp_path: Path) -> None:
    """rosbag writes a chunk's size when it closes the chunk: a recorder killed in it leaves 0 there, and
    the chunk's messages run to the end of the file. They are read."""
    import struct

    from uwbswarm.io.bag_recover import recover_ros1
    from uwbswarm.io.bagcols import Ros1Index

    whole = write_bag(tmp_path / "whole.bag", _scene, "ros1", chunk_bytes=2048)
    index = Ros1Index.read(whole)
    assert index is not None
    at, length, _ = index.chunks[-1]
    data = bytearray(unindexed(whole.read_bytes()))[: at + length]  # no index-data records after it
    data[at - 4 : at] = struct.pack("<I", 0)
    killed = tmp_path / "killed.bag"
    killed.write_bytes(bytes(data))
    recovered = recover_ros1(killed)
    assert recovered is not None and len(recovered.time) == len(index.time)
    mapping = read_bag_map(_map(tmp_path))
    got, want = read_bag(killed, mapping=mapping), read_bag(whole, mapping=mapping)
    assert got.ranges is not None and want.ranges is not None
    pd.testing.assert_frame_equal(got.ranges.frame, want.ranges.frame)


def test_a_bag_cut_in_its_last_chunk_info_reads_as_cut(nlink_bags: dict[str, Path], tmp_path: Path) -> None:
    """Every command sees the same bag: the ranges and the tf poses read, and the damage said."""
    from uwbswarm.io.bags import bag_info

    cut = tmp_path / "cut.bag"
    cut.write_bytes(nlink_bags["ros1"].read_bytes()[:-10])
    tables = read_bag(cut, mapping=read_bag_map(_map(tmp_path)))
    assert tables.truth is not None and tables.ranges is not None
    assert "inside its index" in bag_info(cut).damage


def test_two_namespaces_with_one_id_need_the_mapping(nlink_bags: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"both publish tag id 1.*\[nlink\]") as err:
        read_bag(nlink_bags["same_ids"])
    assert str(nlink_bags["same_ids"]) in str(err.value)
    path = tmp_path / "m.toml"
    path.write_text('[nlink]\n"/uav2/nlink_linktrack_nodeframe2" = 2\n')
    tables = read_bag(nlink_bags["same_ids"], mapping=read_bag_map(path))
    assert tables.ranges is not None
    assert sorted(set(tables.ranges.frame["tag_id"])) == [1, 2, 4, 5]


def test_columns_match_rosbags_deserialisation(nlink_bags: dict[str, Path]) -> None:
    for kind in ("ros1-index", "ros2-index", *KINDS):
        path = nlink_bags[kind.removesuffix("-index")]
        with open_bag(path) as reader:
            conns = [c for c in reader.connections if c.msgtype in COLUMN_TYPES]
            if kind.endswith("-index"):
                index = Ros1Index.read(path) if kind == "ros1-index" else Sqlite2Index.read(path)
                assert index is not None and index.topics == {c.topic: c.msgtype for c in reader.connections}
                got = index.raw([c.topic for c in conns])
                assert got is not None and got.fast
                raw = got
            else:
                raw = raw_messages(reader, conns)
            for k, c in enumerate(conns):
                cols = decode_columns(raw.select(raw.conn == k), c.msgtype)
                msgs = [reader.deserialize(d, c.msgtype) for _, _, d in reader.messages(connections=[c])]
                stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in msgs]
                assert cols["stamp_ns"].tolist() == stamps
                pos = [[m.pose.pose.position.x, m.pose.pose.position.y, m.pose.pose.position.z] for m in msgs]
                assert np.array_equal(cols["position"], np.array(pos))
                assert np.array_equal(cols["covariance"], np.array([m.pose.covariance for m in msgs]))


def test_a_truncated_message_is_an_error_naming_the_type(nlink_bags: dict[str, Path]) -> None:
    with open_bag(nlink_bags["ros1"]) as reader:
        conns = [c for c in reader.connections if c.topic == "/odom"]
        raw = raw_messages(reader, conns)
    short = type(raw)(raw.t_ns, raw.conn, raw.buf, raw.start, raw.size - 8, raw.cdr, raw.fast)
    with pytest.raises(DatasetError, match="Odometry"):
        decode_columns(short, "nav_msgs/msg/Odometry")


def test_mapping_errors_name_file_and_key(tmp_path: Path) -> None:
    cases = {
        "[anchors]\nx = [0, 0, 0]\n": "node id 'x'",
        "[anchors]\n1 = [0, 0]\n": r"\[anchors\] 1",
        '[anchors]\n1 = [0, 0, 0]\n[platform]\npose = "/odom"\nanchors = { 1 = [0, 0, 0] }\n': "give it once",
        "colour = 1\n": "unknown key 'colour'",
        '[tags]\n5 = "pose"\n': "pose topic",
        '[platform]\npose = "/odom"\n': r"\[platform\]",
        "[anchors\n": "not valid TOML",
        'time = "hedaer"\n': "time: time source 'hedaer' is unknown",
    }
    for k, (text, match) in enumerate(cases.items()):
        path = tmp_path / f"m{k}.toml"
        path.write_text(text)
        with pytest.raises(ConfigError, match=match) as err:
            read_bag_map(path)
        assert str(path) in str(err.value)
    csv = tmp_path / "m.csv"
    csv.write_text(
        "node_id,role,source,x,y,z\n1,anchor,,0,0,0\n2,anchor,/platform_02,,,\n5,tag,/vrpn/uav1,,,\n"
    )
    m = read_bag_map(csv)
    assert m.anchors == {1: (0.0, 0.0, 0.0), 2: "/platform_02"} and m.tags == {5: "/vrpn/uav1"}
    csv.write_text("node_id,role\n1,robot\n")
    with pytest.raises(ConfigError, match=r"m\.csv: line 2: role 'robot'"):
        read_bag_map(csv)
    csv.write_text("node_id,role\n5,tag\n1,anchor\n")
    with pytest.raises(
        ConfigError, match=r"m.csv: line 3: anchor 1 needs a source \(a pose topic\) or x, y, z"
    ):
        read_bag_map(csv)


def test_mapping_fixed_anchors_solve_without_an_anchors_file(
    nlink_bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "m.toml"
    rows = "\n".join(f"{j} = [{a[0]}, {a[1]}, {a[2]}]" for j, a in enumerate(ANCHORS))
    path.write_text(f'[anchors]\n{rows}\n[tags]\n1 = "/vrpn/uav1"\n')
    out = tmp_path / "fixes.csv"
    assert (
        main(
            [
                "solve",
                "--ranges",
                str(nlink_bags["nodes_ros2"]),
                "--map",
                str(path),
                "--track",
                "ekf",
                "--tag-bias",
                "0",  # exact ranges: four anchors do not determine a bias, and its prior's mean is +0.2 m
                "-o",
                str(out),
            ]
        )
        == 0
    )
    fixes = pd.read_csv(out)
    last = fixes[fixes["tag_id"] == 2].iloc[-1]
    assert np.allclose(last[["x", "y", "z"]].to_numpy(float), TAGS[2], atol=0.05)
    for suffix in (".db3", ".mcap"):
        bag_out = tmp_path / f"fixes{suffix}"
        assert (
            main(["solve", "--ranges", str(nlink_bags["nodes_ros1"]), "--map", str(path), "-o", str(bag_out)])
            == 0
        )
        folder = tmp_path / "fixes"
        assert (folder / "metadata.yaml").is_file()
        # The storage file is named after the bag, not after the hidden folder it was written in.
        assert sorted(p.name for p in folder.iterdir()) == sorted(["metadata.yaml", f"fixes{suffix}"])
        with open_bag(folder) as reader:
            assert any(c.msgtype == "geometry_msgs/msg/PoseWithCovarianceStamped" for c in reader.connections)
        import shutil

        shutil.rmtree(folder)
    capsys.readouterr()


def test_empty_mapping_is_no_mapping() -> None:
    assert BagMap().anchor_ids == set()


def test_evaluate_takes_its_truth_from_a_bag(
    nlink_bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fixes = tmp_path / "fixes.csv"
    t = T0 * 1e-9 + 0.1 * np.arange(N) + 0.005
    pd.DataFrame(
        {
            "t": t,
            "tag_id": 1,
            "x": TAGS[1][0] + 0.01 * np.arange(N) + 0.3,
            "y": TAGS[1][1] + 0.01 * np.arange(N),
        }
    ).assign(z=TAGS[1][2] + 0.01 * np.arange(N), status=0).to_csv(fixes, index=False)
    for spec in (f"{nlink_bags['ros1']}:/vrpn/uav1", f"{nlink_bags['ros2']}:/vrpn/uav1=1"):
        assert (
            main(["evaluate", "--fixes", str(fixes), "--truth", spec, "--metric", "3d", "--format", "json"])
            == 0
        )
        summary = json.loads(capsys.readouterr().out)
        assert summary["overlap"]["n_matched"] >= N - 1
        rmse = [v for k, v in _flat(summary) if k == "rmse"]
        assert any(abs(v - 0.3) < 1e-6 for v in rmse), rmse  # the 3-D RMSE of the 0.3 m offset in x
    assert main(["evaluate", "--fixes", str(fixes), "--truth", f"{nlink_bags['ros1']}:/nope"]) == 1
    err = capsys.readouterr().err
    assert "/nope" in err and "pose topics in the bag: " in err and "/vrpn/uav1" in err
    assert main(["evaluate", "--fixes", str(fixes), "--truth", f"{nlink_bags['ros1']}:vrpn/uav1"]) == 1
    assert "a pose topic starts with '/' (BAG:/vrpn/uav1)" in capsys.readouterr().err


def test_evaluate_finds_whose_truth_a_bag_pose_is(
    nlink_bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Fixes of two tags and a pose source named without its tag: it is the truth of the tag whose estimates
    lie nearest to it (said on stderr); with both tags' estimates in the same place, an error asks."""
    t = T0 * 1e-9 + 0.1 * np.arange(N) + 0.005
    step = 0.01 * np.arange(N)[:, None]
    rows = []
    for tag, centre in ((1, TAGS[1]), (2, TAGS[2])):
        p = centre + step + np.array([0.2, 0.0, 0.0])
        rows.append(
            pd.DataFrame({"t": t, "tag_id": tag, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "status": 0})
        )
    fixes = tmp_path / "fixes.csv"
    pd.concat(rows).to_csv(fixes, index=False)
    spec = f"{nlink_bags['ros1']}:/vrpn/uav1"
    assert (
        main(["evaluate", "--fixes", str(fixes), "--truth", spec, "--metric", "3d", "--format", "json"]) == 0
    )
    out = capsys.readouterr()
    assert "/vrpn/uav1 taken as tag 1's" in out.err
    summary = json.loads(out.out)
    assert [g["group"]["tag_id"] for g in summary["tags"]] == [1]
    assert summary["overlap"]["without_truth"] == ["tag_id=2"]
    same = tmp_path / "same.csv"
    pd.concat(rows).assign(
        x=rows[0]["x"].tolist() * 2, y=rows[0]["y"].tolist() * 2, z=rows[0]["z"].tolist() * 2
    ).to_csv(same, index=False)
    assert main(["evaluate", "--fixes", str(same), "--truth", spec]) == 1
    assert "say whose truth /vrpn/uav1 is (SOURCE=ID)" in capsys.readouterr().err


def _flat(obj: Any, key: str = "") -> list[tuple[str, Any]]:
    """(key, value) of every scalar in a JSON document."""
    if isinstance(obj, dict):
        return [kv for k, v in obj.items() for kv in _flat(v, str(k))]
    if isinstance(obj, list):
        return [kv for v in obj for kv in _flat(v, key)]
    return [(key, obj)]


def test_an_unindexed_bag_is_decoded_with_its_own_definitions(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A driver version whose NODE_FRAME3 carries one more field than the documented one: rosbags decodes
    an intact bag with the definitions it stores, and so must the walk of a bag without its index (with the
    documented ones it would read every field after the new one from the wrong bytes)."""
    from rosbags.typesys import get_types_from_msg

    import uwbswarm.io.bag_nlink as bag_nlink

    name = "nlink_parser/msg/LinktrackNodeframe3"
    variant = bag_nlink.MSG_DEFINITIONS[name].replace("uint8 id\n", "uint8 id\nuint16 firmware\n", 1)
    standard = bag_nlink.register_nlink

    def register_variant(store: Any) -> None:
        store.register(get_types_from_msg(variant, name))
        standard(store)

    def scene(store: Any) -> list[tuple[str, str, int, Any]]:
        frame, node = store.types[name], store.types["nlink_parser/msg/LinktrackNode2"]
        return [
            (
                "/uav1/nlink_linktrack_nodeframe3",
                name,
                T0 + k * 20 * MS,
                frame(
                    role=2,
                    id=1,
                    firmware=513,
                    local_time=1000 + 20 * k,
                    system_time=k,
                    voltage=4.7,
                    nodes=[
                        node(role=1, id=a, dis=_cm(3.0 + a + 0.01 * k), fp_rssi=-80.0, rx_rssi=-78.0)
                        for a in range(4)
                    ],
                ),
            )
            for k in range(N)
        ]

    monkeypatch.setattr(bag_nlink, "register_nlink", register_variant)
    whole = write_bag(tmp_path / "variant.bag", scene, "ros1")
    monkeypatch.setattr(bag_nlink, "register_nlink", standard)
    killed = tmp_path / "killed.bag"
    killed.write_bytes(unindexed(whole.read_bytes()))
    got, want = read_bag(killed), read_bag(whole)
    assert want.ranges is not None and got.ranges is not None and len(want.ranges.frame) == 4 * N
    first = want.ranges.frame.sort_values(["t", "anchor_id"])["range_m"].to_numpy()[:4]
    np.testing.assert_allclose(first, [3.0, 4.0, 5.0, 6.0], atol=1e-6)
    pd.testing.assert_frame_equal(got.ranges.frame, want.ranges.frame)
