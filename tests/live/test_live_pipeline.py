from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
from live_helpers import ANCHORS_M

from uwbswarm.device.scene import MovingScene
from uwbswarm.device.sources import FrameKind, SceneSource
from uwbswarm.errors import ConfigError
from uwbswarm.io.tables import Anchors
from uwbswarm.live.estimate import EstimatorConfig, TrackMode
from uwbswarm.live.pipeline import Pipeline
from uwbswarm.live.records import FixBatch, LinkStatus
from uwbswarm.live.sources import Chunk
from uwbswarm.protocol import SettingFrame0, encode_frame

RATE_HZ = 50.0
TOL_SOLVER_M = 0.25  # 5 cm noise, cm quantisation, 8 anchors: fixes well inside this
TOL_TRACK_M = 0.15
ZHANG_MEDIAN_M = 2.0  # per-epoch Gauss-Newton on the real ranges against the planned path


class Collect:
    """A sink that keeps everything."""

    def __init__(self) -> None:
        self.batches: list[FixBatch] = []
        self.statuses: list[LinkStatus] = []
        self.anchors: list[tuple[object, object]] = []
        self.closed = False

    def publish(self, batch: FixBatch) -> None:
        self.batches.append(batch)

    def status(self, status: LinkStatus) -> None:
        self.statuses.append(status)

    def set_anchors(self, ids: object, positions: object) -> None:
        self.anchors.append((ids, positions))

    def close(self) -> None:
        self.closed = True


def _scene_bytes(kind: FrameKind, tags: int, frames: int, seed: int = 0) -> tuple[list[bytes], np.ndarray]:
    scene = MovingScene(n_tags=tags, noise_std_m=0.05)
    source = SceneSource(scene, np.random.default_rng(seed), kind=kind, rate_hz=RATE_HZ)
    items = [source.frame_at(i / RATE_HZ) for i in range(frames)]
    truth = np.stack([item.truth_m for item in items if item.truth_m is not None])
    return [item.data for item in items], truth


def _table(kind: FrameKind = FrameKind.ANCHOR) -> Anchors:
    """The scene's anchors, numbered as the frames name them: A_j is anchor_id j + 1 in ANCHOR_FRAME0, its
    module id j in NODE frames."""
    first = 1 if kind is FrameKind.ANCHOR else 0
    return Anchors(np.arange(first, first + 8, dtype=np.int64), ANCHORS_M.copy())


@pytest.mark.parametrize("track", [TrackMode.NONE, TrackMode.EKF])
def test_anchor_frames_in_random_chunks(track: TrackMode) -> None:
    frames, truth = _scene_bytes(FrameKind.ANCHOR, tags=5, frames=60)
    stream = b"\x00\x55garbage" + b"".join(frames)
    rng = np.random.default_rng(1)
    cuts = np.sort(rng.choice(len(stream), size=200, replace=False))
    sink = Collect()
    record = io.BytesIO()
    pipe = Pipeline([sink], _table(), EstimatorConfig(track=track), record=record)
    for i, piece in enumerate(np.split(np.frombuffer(stream, dtype=np.uint8), cuts)):
        pipe.feed(Chunk(piece.tobytes(), float(i)))
    pipe.close()
    assert sink.closed and record.getvalue() == stream
    assert [b.seq for b in sink.batches] == list(range(60))
    assert pipe.stats.ranging_frames == 60 and pipe.stats.fixes == 300
    positions = np.stack([[f.position for f in b.fixes] for b in sink.batches])
    errors = np.linalg.norm(positions - truth, axis=2)
    tol = TOL_SOLVER_M if track is TrackMode.NONE else TOL_TRACK_M
    settled = errors[10:] if track is TrackMode.EKF else errors
    assert np.all(settled < tol), settled.max()
    last = sink.batches[-1].fixes[0]
    assert last.source == ("track" if track is TrackMode.EKF else "solver")
    assert (last.velocity is not None) == (track is TrackMode.EKF)
    assert last.status == "OK" and last.n_used == 8 and sorted(last.ranges) == list(range(1, 9))
    assert [f.tag_id for f in sink.batches[-1].fixes] == list(range(5))  # a device's stream: the id bytes
    assert len(sink.anchors) == 1
    timing = sink.batches[-1].timing
    assert timing.latency >= timing.solve >= 0.0


def test_node_frames_of_one_tag() -> None:
    frames, truth = _scene_bytes(FrameKind.NODE2, tags=3, frames=40)
    sink = Collect()
    pipe = Pipeline([sink], _table(FrameKind.NODE2), EstimatorConfig(track="ekf"))
    for data in frames:
        pipe.feed(Chunk(data, 0.0))
    assert len(sink.batches) == 40 and {b.frame for b in sink.batches} == {"NodeFrame2"}
    assert all(len(b.fixes) == 1 and b.fixes[0].tag_id == 0 for b in sink.batches)
    assert np.linalg.norm(sink.batches[-1].fixes[0].position - truth[-1, 0]) < TOL_TRACK_M


def test_anchors_from_setting_frame_when_no_table() -> None:
    frames, _ = _scene_bytes(FrameKind.ANCHOR, tags=2, frames=10)
    coords = tuple(tuple(row) for row in ANCHORS_M) + ((-8388.0,) * 3,) * 2
    setting = encode_frame(SettingFrame0(anchors_m=coords))
    sink = Collect()
    pipe = Pipeline([sink], None, EstimatorConfig(track="none"))
    for data in frames[:3]:
        pipe.feed(Chunk(data, 0.0))
    assert not sink.batches and pipe.stats.frames_without_anchors == 3
    pipe.feed(Chunk(setting, 0.0))
    assert len(sink.anchors) == 1
    assert sink.anchors[0][0].tolist() == list(range(1, 9))  # type: ignore[attr-defined]
    np.testing.assert_allclose(sink.anchors[0][1], ANCHORS_M, atol=1e-3)  # type: ignore[arg-type]
    for data in frames[3:]:
        pipe.feed(Chunk(data, 0.0))
    assert len(sink.batches) == 7


def test_bad_estimator_config() -> None:
    with pytest.raises(ConfigError, match="unknown method"):
        EstimatorConfig(method="guess")
    with pytest.raises(ConfigError, match="unknown track mode 'kalman'"):
        EstimatorConfig(track="kalman")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="range sigma"):
        EstimatorConfig(sigma_m=0.0)


@pytest.mark.parametrize(
    ("option", "value", "said"),
    [
        ("bias_sigma", (-1.0, -1.0), r"--bias-sigma \(-1\.0, -1\.0\); expected LINK,COMMON"),  # it ran
        ("bias_sigma", (float("nan"),) * 2, r"--bias-sigma \(nan, nan\)"),  # "inter_sigma must be positive"
        ("sigma_m", float("inf"), r"^--sigma: range sigma inf m; expected a finite value > 0"),
        ("max_age_s", float("inf"), r"^--max-age: window inf s"),  # "tracker option max_age must be ..."
        ("max_gap_s", float("inf"), r"^--max-gap: track gap inf s"),
        ("coop_window_s", float("inf"), r"^--coop-window: cooperative window inf s"),  # it ran
    ],
)
def test_an_estimator_value_out_of_its_range_names_its_option(option: str, value: object, said: str) -> None:
    with pytest.raises(ConfigError, match=said):
        EstimatorConfig(**{option: value})  # type: ignore[arg-type]


def test_a_table_numbered_like_the_modules_is_refused_for_anchor_frames() -> None:
    frames, _ = _scene_bytes(FrameKind.ANCHOR, tags=2, frames=2)
    pipe = Pipeline([Collect()], _table(FrameKind.NODE2), EstimatorConfig(track="none"))
    with pytest.raises(ConfigError, match=r"ANCHOR_FRAME0 has ranges to anchor_id \[8\]"):
        pipe.feed(Chunk(frames[0], 0.0))


def test_zhang_capture_by_block(zhang_root: Path) -> None:
    """A real capture of the Zhang 2025 straight flight: 30 ANCHOR_FRAME0 of 7 UAVs (block k = UAV k+1)."""
    import scipy.io

    from uwbswarm.protocol.capture import read_capture

    env = zhang_root / "Environment0"
    anchors_cm = scipy.io.loadmat(env / "Anchors.mat")["Anchors"].astype(np.float64)
    anchors = Anchors(np.arange(1, 9, dtype=np.int64), anchors_cm.T / 100.0)
    planned = np.stack(
        [
            scipy.io.loadmat(env / "Flying_path" / "Flying_straight" / f"Position_UAV{k}.mat")[
                f"Position_UAV{k}"
            ]
            for k in range(1, 8)
        ]
    )  # (7, 3, 30) m
    capture = (
        zhang_root
        / "Raw_data"
        / "Environment0"
        / "Flying_straight"
        / "Original_data"
        / "data_hex_orgin_ch2.mat"
    )
    data = read_capture(capture)
    sink = Collect()
    Pipeline([sink], anchors, EstimatorConfig(method="gn", track="none"), view="positional").feed(
        Chunk(data, 0.0)
    )
    assert len(sink.batches) == 30
    assert all([f.tag_id for f in b.fixes] == list(range(1, 8)) for b in sink.batches)  # UAV1..UAV7
    errors = [
        np.linalg.norm(f.position - planned[f.tag_id - 1, :, b.seq]) for b in sink.batches for f in b.fixes
    ]
    # The dataset notes put the authors' own least-squares fixes 1.1-2.5 m (median) from the planned path.
    assert np.median(errors) < ZHANG_MEDIAN_M
    # By id byte the same frames hold only ids 0 and 1 (the dataset's id bytes are not UAV ids).
    vendor = Collect()
    Pipeline([vendor], anchors, EstimatorConfig(method="gn", track="none")).feed(Chunk(data, 0.0))
    assert {f.tag_id for b in vendor.batches for f in b.fixes} <= {0, 1}


def test_bias_table_is_removed_from_every_range() -> None:
    from uwbswarm.io.biases import RangeBiases

    frames, _ = _scene_bytes(FrameKind.ANCHOR, tags=2, frames=3)
    offsets = np.linspace(0.1, 0.45, 8)
    nan = np.full(8, np.nan)
    biases = RangeBiases(np.arange(1, 9, dtype=float), nan, nan, offsets, nan)
    plain, unbiased = Collect(), Collect()
    for sink, b in ((plain, None), (unbiased, biases)):
        pipe = Pipeline([sink], _table(), EstimatorConfig(track="none"), biases=b)
        for data in frames:
            pipe.feed(Chunk(data, 0.0))
    for p, u in zip(plain.batches, unbiased.batches, strict=True):
        for fp, fu in zip(p.fixes, u.fixes, strict=True):
            moved = np.array([fp.ranges[a] - fu.ranges[a] for a in range(1, 9)])
            np.testing.assert_allclose(moved, offsets, atol=1e-9)


def test_prior_mean_of_the_common_bias_over_anchors_in_one_plane() -> None:
    """Anchors in one plane do not determine the bias common to a tag's links: live takes the prior's
    mean off every range, and says so, unless the bias is stated or the radios are calibrated; anchors
    that determine it (solve measures it there) keep the ranges as read."""
    from uwbswarm.estimate import COMMON_BIAS_MEAN_M

    frames, _ = _scene_bytes(FrameKind.ANCHOR, tags=1, frames=2)
    flat = _table()
    flat = Anchors(flat.ids, np.c_[flat.positions[:, :2], np.full(8, 0.2)])

    def ranges(anchors: Anchors, **config: object) -> tuple[np.ndarray, tuple[str, ...]]:
        sink = Collect()
        pipe = Pipeline([sink], anchors, EstimatorConfig(track="none", **config))  # type: ignore[arg-type]
        for data in frames:
            pipe.feed(Chunk(data, 0.0))
        fix = sink.batches[-1].fixes[0]
        return np.array([fix.ranges[a] for a in range(1, 9)]), pipe.notes

    read, _ = ranges(flat, tag_bias=0.0)
    taken, notes = ranges(flat)
    np.testing.assert_allclose(read - taken, COMMON_BIAS_MEAN_M, atol=1e-9)
    assert any("no tag determined; where the ranges do not determine it, its prior +0.2" in n for n in notes)
    np.testing.assert_allclose(ranges(flat, bias_sigma=(0.1, 0.0))[0], read, atol=1e-9)
    stated, notes = ranges(flat, bias_mean=0.45)
    np.testing.assert_allclose(read - stated, 0.45, atol=1e-9)
    assert any("its prior +0.45 +- 0.25 m" in n for n in notes)
    with pytest.raises(ConfigError, match=r"--bias-mean must be a finite bias within ±3 m.*got nan"):
        EstimatorConfig(bias_mean=float("nan"))
    with pytest.raises(ConfigError, match="--bias-mean with --tag-bias"):
        EstimatorConfig(bias_mean=0.3, tag_bias=0.2)
    # A bias table calibrated the ranges: only its own offsets come off, not the prior's mean on top.
    from uwbswarm.io.biases import RangeBiases

    nan = np.full(8, np.nan)
    table = RangeBiases(np.arange(1, 9, dtype=float), nan, nan, np.full(8, 0.05), nan)
    sink = Collect()
    pipe = Pipeline([sink], flat, EstimatorConfig(track="none"), biases=table)
    for data in frames:
        pipe.feed(Chunk(data, 0.0))
    fix = sink.batches[-1].fixes[0]
    np.testing.assert_allclose(read - [fix.ranges[a] for a in range(1, 9)], 0.05, atol=1e-9)
    with pytest.raises(ConfigError, match="--bias-mean with --biases"):
        Pipeline([Collect()], flat, EstimatorConfig(track="none", bias_mean=0.3), biases=table)
    np.testing.assert_allclose(read - ranges(flat, tag_bias=0.35)[0], 0.35, atol=1e-9)
    box, notes = ranges(_table())
    np.testing.assert_allclose(box, ranges(_table(), tag_bias=0.0)[0], atol=1e-9)
    assert any("measured as the run goes" in n for n in notes)


def test_anchors_in_millimetres_stop_the_run_within_the_first_ranges() -> None:
    """As solve refuses them before solving: within its first 100 ranges live names the slip in one line,
    rather than run on with every fix TOO_FEW_RANGES."""
    from uwbswarm.errors import DatasetError
    from uwbswarm.live.pipeline import UNITS_CHECK_RANGES

    frames, _ = _scene_bytes(FrameKind.ANCHOR, tags=2, frames=40)
    mm = Anchors(np.arange(1, 9, dtype=np.int64), ANCHORS_M * 1000.0)
    pipe = Pipeline([Collect()], mm, EstimatorConfig(track="none"))
    fed = 0
    with pytest.raises(DatasetError, match=r"anchors table \(--anchors\) are .* apart: state both in metres"):
        for data in frames:
            pipe.feed(Chunk(data, 0.0))
            fed += 1
    assert fed * 2 * 8 <= 2 * UNITS_CHECK_RANGES  # within its first ranges (8 per tag and frame at most)
    ok = Pipeline([Collect()], _table(), EstimatorConfig(track="none"))
    for data in frames:
        ok.feed(Chunk(data, 0.0))


@pytest.mark.parametrize(
    "config",
    [
        EstimatorConfig(track=TrackMode.NONE),
        EstimatorConfig(track=TrackMode.EKF),
        EstimatorConfig(track=TrackMode.EKF, coop=True, side="below"),
    ],
)
def test_the_loops_are_warmed_before_the_port_opens(config: EstimatorConfig) -> None:
    from uwbswarm.live.estimate import warm_up

    warm_up(config)  # a made-up frame through the whole estimator, whatever the options
