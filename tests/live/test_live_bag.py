"""``live replay:BAG``: a ROS bag's UWB ranges through the live pipeline at their recorded rate."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bag_synthetic import write_bag
from uwbswarm.cli.main import main
from uwbswarm.io.tables import Anchors
from uwbswarm.live.config import EstimatorConfig, TrackMode
from uwbswarm.live.pipeline import Pipeline, RunSummary
from uwbswarm.live.ranges import rows_ranges
from uwbswarm.live.sources import RangeRows

ANCHORS = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0], [0.0, 10.0, 2.0]])
TAG = np.array([3.0, 4.0, 1.5])
T0 = 1_700_000_000 * 1_000_000_000


def _scene(store: object) -> list[tuple[str, str, int, object]]:
    """Range topics n_{anchor}/n_7 for anchors 1-4 and one tag 7 at rest, 20 Hz for 2 s."""
    types = store.types  # type: ignore[attr-defined]
    header, stamp, rng = (
        types["std_msgs/msg/Header"],
        types["builtin_interfaces/msg/Time"],
        types["sensor_msgs/msg/Range"],
    )
    extra = {"seq": 0} if "seq" in header.__dataclass_fields__ else {}
    out = []
    for k in range(40):
        for j, a in enumerate(ANCHORS, start=1):
            t = T0 + k * 50_000_000 + j * 1_000_000
            h = header(stamp=stamp(sec=t // 10**9, nanosec=t % 10**9), frame_id="uwb", **extra)
            d = float(np.linalg.norm(TAG - a))
            msg = rng(header=h, radiation_type=0, field_of_view=0.0, min_range=0.0, max_range=0.0, range=d)
            out.append((f"/uwb/tof/n_{j}/n_7/distance", "sensor_msgs/msg/Range", t, msg))
    return out


@pytest.mark.parametrize("kind", ["ros1", "ros2"])
def test_live_replays_a_bag(tmp_path: Path, kind: str) -> None:
    bag = write_bag(tmp_path / ("run.bag" if kind == "ros1" else "run"), _scene, kind)
    anchors = tmp_path / "anchors.csv"
    pd.DataFrame(
        {"anchor_id": [1, 2, 3, 4], "x": ANCHORS[:, 0], "y": ANCHORS[:, 1], "z": ANCHORS[:, 2]}
    ).to_csv(anchors, index=False)
    out = tmp_path / "live.ndjson"
    # Exact ranges, one per message: no frame has the ranges of a fix that could measure the common bias,
    # so the radios are stated calibrated (else its prior mean would be taken off).
    argv = ["live", f"replay:{bag}", "--anchors", str(anchors), "--tag-bias", "0", "-o", str(out)]
    assert main(argv) == 0
    fixes = [
        r for r in map(json.loads, out.read_text().splitlines()) if r["type"] == "fix" and r["status"] == "OK"
    ]
    assert len(fixes) > 100 and {f["tag"] for f in fixes} == {7}
    last = fixes[-1]
    assert np.allclose([last["x"], last["y"], last["z"]], TAG, atol=0.05)
    assert abs(last["t_device"] - (T0 * 1e-9 + 39 * 0.05 + 0.004)) < 1e-6  # the bag time of its range
    # A bag replay has no byte stream: --record is refused before anything is written.
    record = tmp_path / "rec.bin"
    assert main([*argv[:-2], "-o", str(tmp_path / "again.ndjson"), "--record", str(record)]) == 1
    assert not record.exists() and not (tmp_path / "again.ndjson").exists()


def test_an_anchors_table_listing_every_node_is_an_error_in_live_and_solve(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With the tag in the anchors table no node is a tag: both commands say so (live ran to its end with
    0 fixes and exit 0; solve said no range involved an anchor)."""
    bag = write_bag(tmp_path / "run.bag", _scene, "ros1")
    anchors = tmp_path / "anchors.csv"
    every = np.r_[ANCHORS, [[5.0, 5.0, 1.0]]]
    pd.DataFrame({"anchor_id": [1, 2, 3, 4, 7], "x": every[:, 0], "y": every[:, 1], "z": every[:, 2]}).to_csv(
        anchors, index=False
    )
    assert main(["live", f"replay:{bag}", "--anchors", str(anchors), "-o", str(tmp_path / "l.ndjson")]) == 1
    assert "every one between two nodes of the anchors table" in capsys.readouterr().err
    assert (
        main(["solve", "--anchors", str(anchors), "--ranges", str(bag), "-o", str(tmp_path / "f.csv")]) == 1
    )
    err = capsys.readouterr().err
    assert "every node of the ranges (1, 2, 3, 4, 7) is in the anchors table" in err
    assert not (tmp_path / "f.csv").exists()


def test_a_failed_live_run_leaves_its_fixes_output_as_it_found_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The run above fails after its outputs were opened: the -o file it made (status records, no fix) is
    removed with the folders made for it, and one it appended to (--force) is cut back to its old bytes
    (both were left behind, holding the run's anchors and status records)."""
    bag = write_bag(tmp_path / "run.bag", _scene, "ros1")
    anchors = tmp_path / "anchors.csv"
    every = np.r_[ANCHORS, [[5.0, 5.0, 1.0]]]
    pd.DataFrame({"anchor_id": [1, 2, 3, 4, 7], "x": every[:, 0], "y": every[:, 1], "z": every[:, 2]}).to_csv(
        anchors, index=False
    )
    argv = ["-q", "live", f"replay:{bag}", "--anchors", str(anchors)]
    made = tmp_path / "runs" / "today" / "live.ndjson"
    assert main([*argv, "-o", str(made)]) == 1
    assert not (tmp_path / "runs").exists()
    kept = tmp_path / "kept.ndjson"
    kept.write_text('{"old": 1}\n')
    assert main([*argv, "-o", str(kept), "--force"]) == 1
    assert kept.read_text() == '{"old": 1}\n'
    errors = capsys.readouterr().err.splitlines()
    assert len(errors) == 2 and all("every one between two nodes of the anchors table" in e for e in errors)


def test_rows_split_by_the_anchors_table() -> None:
    z = np.zeros(0, np.int64)
    rows = RangeRows(
        0.0,
        0.0,
        z,
        z,
        np.zeros(0),
        np.array([1, 7, 7, 1]),
        np.array([7, 2, 8, 2]),
        np.array([1.0, 2.0, 3.0, 4.0]),
    )
    fr = rows_ranges(rows, [1, 2])
    assert fr is not None and fr.tag_ids.tolist() == [7]
    assert fr.ranges.tolist() == [[1.0, 2.0]]  # 1-2 is anchor-anchor: left out
    assert fr.peers == ((7, 8, 3.0),)


def test_impossible_ranges_are_dropped_before_solving_and_counted() -> None:
    anchors = np.array([[0, 0, 0], [8, 0, 0], [8, 6, 0], [0, 6, 0], [0, 0, 3], [8, 6, 3]], dtype=float)
    pipe = Pipeline([], Anchors(np.arange(1, 7), anchors), EstimatorConfig(track=TrackMode.NONE))
    tag = np.array([3.0, 2.0, 1.2])
    r = np.linalg.norm(tag - anchors, axis=1)
    r[0], r[1] = 1e12, -2.0  # a wrapped counter and a negative range
    z = np.zeros(0, np.int64)
    batch = pipe.feed_rows(RangeRows(0.0, 0.0, np.full(6, 9), np.arange(1, 7), r, z, z, np.zeros(0)))
    assert batch is not None and pipe.stats.gross_ranges == 2
    (fix,) = batch.fixes
    assert fix.status == "OK" and fix.n_used == 4 and np.allclose(fix.position, tag, atol=1e-6)
    assert set(fix.ranges) == {3, 4, 5, 6}  # the dropped ones are not reported as used


def test_live_summary_names_other_products_frames() -> None:
    """A port that also carries another product's frames: the run's summary line says so."""
    from uwbswarm.cli.live import _summary
    from uwbswarm.live.pipeline import run_live
    from uwbswarm.live.records import LinkState, LinkStatus
    from uwbswarm.live.sources import Chunk
    from uwbswarm.protocol import NodeFrame2

    sys.path.insert(0, str(Path(__file__).parents[1] / "protocol"))
    from protocol_samples import iot_frame

    a = np.array([[0, 0, 0], [8, 0, 0], [8, 6, 0], [0, 6, 2]], dtype=float)
    pos = np.array([3.0, 2.0, 1.0])
    frames = [
        NodeFrame2.from_ranges(
            9, [1, 2, 3, 4], np.linalg.norm(pos - a, axis=1), local_time_ms=20 * i
        ).encode()
        for i in range(20)
    ]
    data = b"".join(frames[:10]) + iot_frame([b"x"]) + b"".join(frames[10:])

    class Port:
        port = "test"

        def events(self, stop: object) -> object:
            yield Chunk(data, 0.0)
            yield LinkStatus(0.0, LinkState.ENDED, "test", "end")

    pipe = Pipeline([], Anchors(np.arange(1, 5), a), EstimatorConfig(track=TrackMode.NONE))
    summary = run_live(Port(), pipe)  # type: ignore[arg-type]
    assert summary.fixes == 20 and summary.stream == "other products' frames IOT_FRAME0 1"
    assert "other products' frames IOT_FRAME0 1" in _summary(summary)


def test_a_replay_at_another_speed_gives_the_same_fixes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = write_bag(tmp_path / "run.bag", _scene, "ros1")
    anchors = tmp_path / "anchors.csv"
    pd.DataFrame(
        {"anchor_id": [1, 2, 3, 4], "x": ANCHORS[:, 0], "y": ANCHORS[:, 1], "z": ANCHORS[:, 2]}
    ).to_csv(anchors, index=False)
    fixes = []
    for speed in ("1", "25"):
        out = tmp_path / f"live{speed}.ndjson"
        argv = ["live", f"replay:{bag}", "--anchors", str(anchors), "--tag-bias", "0", "--sigma", "0.1"]
        assert main([*argv, "--q", "1", "--speed", speed, "-o", str(out)]) == 0
        rows = [r for r in map(json.loads, out.read_text().splitlines()) if r["type"] == "fix"]
        fixes.append([(r["t_device"], r["x"], r["y"], r["z"], r["status"]) for r in rows])
    assert len(fixes[0]) > 100 and fixes[0] == fixes[1]
    capsys.readouterr()
    assert main(["live", f"replay:{bag}", "--anchors", str(anchors), "--speed", "0"]) == 1
    assert "--speed 0.0: the replay speed must be > 0" in capsys.readouterr().err


def test_a_replay_that_cannot_keep_its_speed_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--speed 1e6 asks a 2 s bag to play in 2 us: every range is still processed, and the summary says the
    replay fell behind (it was silent)."""
    bag = write_bag(tmp_path / "run.bag", _scene, "ros1")
    anchors = tmp_path / "anchors.csv"
    pd.DataFrame(
        {"anchor_id": [1, 2, 3, 4], "x": ANCHORS[:, 0], "y": ANCHORS[:, 1], "z": ANCHORS[:, 2]}
    ).to_csv(anchors, index=False)
    argv = ["live", f"replay:{bag}", "--anchors", str(anchors), "--tag-bias", "0", "--speed", "1e6"]
    assert main([*argv, "-o", str(tmp_path / "fast.ndjson")]) == 0
    assert "not the asked --speed 1e+06: the pipeline could not keep up" in capsys.readouterr().err


def test_a_noise_scale_of_metres_is_said_in_the_live_summary() -> None:
    from uwbswarm.cli.live import _scale

    base = RunSummary.__new__(RunSummary)  # only the two fields _scale reads
    object.__setattr__(base, "sigma_m", 1.9)
    object.__setattr__(base, "sigma_measured", True)
    assert "beyond 1 m: the ranges do not fit the anchors" in _scale(base)
    object.__setattr__(base, "sigma_m", 0.19)
    assert "beyond" not in _scale(base)


@pytest.mark.parametrize("error", [KeyboardInterrupt, OSError])
def test_a_stream_output_is_closed_and_not_left_empty_on_any_way_out(
    tmp_path: Path, error: type[BaseException]
) -> None:
    """Not only a uwbswarm error: an interrupt or a disk error before any record leaves no empty file and
    no folder made for it, and the handle is closed."""
    from uwbswarm.cli.live import _stream_output

    out = tmp_path / "new" / "fixes.ndjson"
    with pytest.raises(error), _stream_output(str(out), "-o", "a", undo_on_error=True) as handle:
        raise error()
    assert handle.closed and not out.exists() and not out.parent.exists()
