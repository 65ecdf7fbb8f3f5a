"""``live --coop``: NODE_FRAME2 of a few tags with inter-UAV ranges, one tag hearing only three anchors."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from live_helpers import ANCHORS_M

from uwbswarm.cli.main import main
from uwbswarm.errors import ConfigError
from uwbswarm.io.tables import Anchors, write_anchors
from uwbswarm.live.estimate import Estimator, EstimatorConfig, TrackMode
from uwbswarm.live.pipeline import Pipeline
from uwbswarm.live.records import FixBatch, LinkStatus, TagFix
from uwbswarm.live.sources import Chunk
from uwbswarm.protocol import NodeFrame2, NodeRange, Role, encode_frame

RATE_HZ = 50.0
NOISE_M = 0.05
TAGS = 4
SPARSE_TAG = 3  # hears only the anchors below, plus the other three tags
SPARSE_ANCHORS = (0, 2, 5)
STAGGER_S = 0.004  # the tags' frames of one epoch follow each other by 4 ms
TOL_COOP_M = 0.35  # joint fix of the sparse tag: 3 anchors + 3 neighbours at 5 cm noise
TOL_FULL_M = 0.25  # tags with all 8 anchors
TOL_TRACK_M = 0.3


def _truth(t: float) -> np.ndarray:
    """(TAGS, 3) m: four UAVs in a loose square, drifting at 0.5 m/s."""
    base = np.array([[6.0, 4.0, 3.0], [10.0, 4.5, 3.5], [10.5, 8.0, 3.0], [6.5, 8.5, 4.0]])
    return base + t * np.array([0.5, 0.2, 0.0])


def _frames(epochs: int, seed: int = 0) -> tuple[list[tuple[float, bytes]], np.ndarray]:
    """The NODE_FRAME2 of every tag at every epoch, with their times (s), and the truth (epochs, TAGS, 3)."""
    rng = np.random.default_rng(seed)
    frames = []
    truth = np.zeros((epochs, TAGS, 3))
    for n in range(epochs):
        for k in range(TAGS):
            t = n / RATE_HZ + k * STAGGER_S
            pos = _truth(t)
            truth[n, k] = pos[k]
            anchors = list(SPARSE_ANCHORS) if k == SPARSE_TAG else list(range(8))
            dis = np.linalg.norm(ANCHORS_M[anchors] - pos[k], axis=1) + rng.normal(0, NOISE_M, len(anchors))
            frame = NodeFrame2.from_ranges(k, anchors, dis, local_time_ms=round(t * 1000))
            # The sparse tag ranges to every other tag; each other tag ranges to the sparse one.
            others = [j for j in range(TAGS) if j != k] if k == SPARSE_TAG else [SPARSE_TAG]
            peers = tuple(
                NodeRange(
                    Role.TAG,
                    j,
                    float(np.linalg.norm(pos[j] - pos[k]) + rng.normal(0, NOISE_M)),
                    -80.0,
                    -78.0,
                    bytes(6),
                )
                for j in others
            )
            frame = dataclasses.replace(frame, nodes=frame.nodes + peers)
            frames.append((t, encode_frame(frame)))
    return frames, truth


class Collect:
    def __init__(self) -> None:
        self.batches: list[FixBatch] = []

    def publish(self, batch: FixBatch) -> None:
        self.batches.append(batch)

    def status(self, status: LinkStatus) -> None:
        pass

    def close(self) -> None:
        pass


def _run(config: EstimatorConfig, epochs: int = 30) -> tuple[dict[int, list[tuple[int, TagFix]]], np.ndarray]:
    """Feed the frames to a Pipeline; return per tag the (epoch, TagFix) list and the truth."""
    frames, truth = _frames(epochs)
    sink = Collect()
    pipe = Pipeline([sink], Anchors(np.arange(8, dtype=np.int64), ANCHORS_M.copy()), config)
    for t, data in frames:
        pipe.feed(Chunk(data, t))
    out: dict[int, list[tuple[int, TagFix]]] = {k: [] for k in range(TAGS)}
    for i, batch in enumerate(sink.batches):
        (fix,) = batch.fixes
        out[fix.tag_id].append((i // TAGS, fix))
    return out, truth


def _errors(fixes: list[tuple[int, TagFix]], truth: np.ndarray, tag: int) -> np.ndarray:
    return np.array([np.linalg.norm(f.position - truth[n, tag]) for n, f in fixes])


def test_sparse_tag_fixed_through_neighbours_without_tracking() -> None:
    coop, truth = _run(EstimatorConfig(track=TrackMode.NONE, coop=True))
    alone, _ = _run(EstimatorConfig(track=TrackMode.NONE))
    sparse = coop[SPARSE_TAG]
    # Epoch 0: the sparse tag reports last of its epoch, so its neighbours are already in the window.
    assert all(f.status == "OK" and f.source == "solver" for _, f in sparse)
    assert np.all(_errors(sparse, truth, SPARSE_TAG) < TOL_COOP_M), _errors(sparse, truth, SPARSE_TAG).max()
    assert sparse[-1][1].n_used == 3 + 3
    # The per-tag solver cannot fix it from three anchors.
    assert all(f.status == "TOO_FEW_RANGES" for _, f in alone[SPARSE_TAG])
    assert all(np.isnan(f.position).all() for _, f in alone[SPARSE_TAG])
    # The well-covered tags are fixed jointly too (n_used counts the inter-UAV range to the sparse tag).
    for k in range(SPARSE_TAG):
        assert all(f.status == "OK" for _, f in coop[k])
        assert np.all(_errors(coop[k], truth, k) < TOL_FULL_M)
        assert coop[k][-1][1].n_used == 8 + 1


def test_sparse_tag_tracked_with_coop_and_without() -> None:
    coop, truth = _run(EstimatorConfig(track=TrackMode.EKF, coop=True))
    alone, _ = _run(EstimatorConfig(track=TrackMode.EKF))
    sparse = coop[SPARSE_TAG]
    assert sparse[-1][1].source == "track" and sparse[-1][1].status == "OK"
    settled = _errors(sparse[10:], truth, SPARSE_TAG)
    assert np.all(settled < TOL_TRACK_M), settled.max()
    # Without the joint solve the tracker starts the tag itself, from its anchors and its tracked
    # neighbours (no per-epoch fix of its own ranges alone exists).
    started = [f for _, f in alone[SPARSE_TAG] if np.isfinite(f.position).all()]
    assert started and alone[SPARSE_TAG][-1][1].status == "OK"
    late = _errors(alone[SPARSE_TAG][-10:], truth, SPARSE_TAG)
    assert np.all(late < TOL_TRACK_M), late.max()


def test_window_excludes_stale_neighbours() -> None:
    """Neighbours last heard longer ago than the window do not form a cluster: back to the per-tag solve."""
    frames, _ = _frames(2)
    anchors = Anchors(np.arange(8, dtype=np.int64), ANCHORS_M.copy())
    sink = Collect()
    pipe = Pipeline([sink], anchors, EstimatorConfig(track=TrackMode.NONE, coop=True, coop_window_s=0.1))
    for t, data in frames[:SPARSE_TAG]:
        pipe.feed(Chunk(data, t))
    # The sparse tag's frame, re-stamped 1 s later (device time too) so that its neighbours are stale.
    late = NodeFrame2.decode(frames[SPARSE_TAG][1])
    pipe.feed(Chunk(encode_frame(dataclasses.replace(late, local_time_ms=late.local_time_ms + 1000)), 1.0))
    assert sink.batches[-1].fixes[0].status == "TOO_FEW_RANGES"


def test_unobservable_cluster() -> None:
    """Two tags linked to each other that hear one and the same anchor: no fix, status unobservable."""
    est = Estimator(ANCHORS_M, EstimatorConfig(track=TrackMode.NONE, coop=True))
    row = np.full((1, 8), np.nan)
    row[0, 0] = 5.0
    est.estimate(np.array([1]), row, 0.0, peers=((1, 2, 2.0),))
    fixes, _, _ = est.estimate(np.array([2]), row, 0.01, peers=((2, 1, 2.0),))
    assert fixes[0].status == "UNOBSERVABLE" and np.isnan(fixes[0].position).all()


def test_bad_coop_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(ConfigError, match=r"cooperative window 0\.0 s"):
        EstimatorConfig(coop=True, coop_window_s=0.0)
    capture = tmp_path / "capture.bin"
    capture.write_bytes(b"")
    csv = write_anchors(Anchors(np.arange(8, dtype=np.int64), ANCHORS_M.copy()), tmp_path / "anchors.csv")
    code = main(["live", f"replay:{capture}", "--anchors", str(csv), "--coop", "--coop-window", "-0.5"])
    err = capsys.readouterr().err
    assert code == 1 and "--coop-window: cooperative window -0.5 s; expected a finite value > 0" in err


def test_cli_replay_with_coop(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames, truth = _frames(15)
    capture = tmp_path / "capture.bin"
    capture.write_bytes(b"".join(data for _, data in frames))
    csv = write_anchors(Anchors(np.arange(8, dtype=np.int64), ANCHORS_M.copy()), tmp_path / "anchors.csv")
    argv = ["live", f"replay:{capture}", "--anchors", str(csv), "--json", "--track", "none"]
    assert main([*argv, "--coop"]) == 0
    with_coop = [r for r in map(json.loads, capsys.readouterr().out.splitlines()) if r["type"] == "fix"]
    assert main(argv) == 0
    without = [r for r in map(json.loads, capsys.readouterr().out.splitlines()) if r["type"] == "fix"]
    assert len(with_coop) == len(without) == len(frames)
    sparse = [r for r in with_coop if r["tag"] == SPARSE_TAG]
    assert len(sparse) == 15 and all(r["status"] == "OK" for r in sparse)
    for n, r in enumerate(sparse):
        assert np.linalg.norm([r["x"] - truth[n, SPARSE_TAG, 0], r["y"] - truth[n, SPARSE_TAG, 1],
                               r["z"] - truth[n, SPARSE_TAG, 2]]) < TOL_COOP_M  # fmt: skip
    assert {r["status"] for r in without if r["tag"] == SPARSE_TAG} == {"TOO_FEW_RANGES"}


def test_a_region_wider_than_the_anchor_layout_is_not_ok(monkeypatch: pytest.MonkeyPatch) -> None:
    """With --coop no valley bend is taken (tag-tag ranges shape the valleys), but a track whose 95 % region
    spans more than the anchors' whole layout has no determined place: ILL_CONDITIONED, not OK (a track's
    first updates after a start from a barely observed joint fix said OK at sigmas of 1e5 m)."""
    est = Estimator(ANCHORS_M, EstimatorConfig(track=TrackMode.EKF, coop=True))
    sure, wide = np.diag([0.04, 0.04, 0.09]), np.eye(3) * 1e10

    def tracked(tag_ids: np.ndarray, *_: object) -> tuple[np.ndarray, ...]:
        k = len(tag_ids)
        cov = np.stack([sure, wide][:k])
        return np.tile([6.0, 4.0, 3.0], (k, 1)), cov, np.zeros((k, 3)), np.full(k, 8), np.zeros(k, np.int64)

    monkeypatch.setattr(est, "_track", tracked)
    row = np.linalg.norm(np.array([6.0, 4.0, 3.0]) - ANCHORS_M, axis=1)
    fixes, _, _ = est.estimate(np.array([1, 2]), np.stack([row, row]), 0.0)
    assert [f.status for f in fixes] == ["OK", "ILL_CONDITIONED"]
