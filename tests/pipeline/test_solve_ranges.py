"""solve_ranges on asynchronous ranges: windowed fixes, EKF and smoother, runs, channels, inter-node rows.

The scene: two tags flying smooth loops among eight anchors in general position (no four coplanar); every
(tag, anchor) link ranges at its own rate of 10 to 40 Hz with a jitter of a tenth of its period and 10 %
dropouts, so that no two ranges share a time.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pandas as pd
import pytest

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.estimate import Estimates, Status
from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable
from uwbswarm.pipeline import SolveOptions, SolveRun, solve_ranges
from uwbswarm.solvers.window import latest_age

ANCHORS_M = np.array(
    [
        [-0.7, 1.0, 0.6],
        [16.4, -0.1, 0.3],
        [14.5, 10.7, 1.5],
        [0.9, 12.3, 0.0],
        [-0.5, -1.1, 5.6],
        [16.1, 0.9, 7.2],
        [15.0, 13.1, 8.0],
        [-0.4, 10.5, 7.8],
    ]
)
ANCHOR_IDS = np.arange(1, 9)
SIGMA_M = 0.05
DURATION_S = 6.0
LINK_HZ = (10.0, 40.0)
JITTER_PERIODS = 0.1
DROPOUT = 0.1
#: A tracker must beat the one before it by this factor of RMSE (windowed fixes, then EKF, then smoother).
BEAT_FACTOR = 0.8
#: Accuracy of a tracked tag on this scene (several sigma of the smoother's ~0.03 m).
TRACK_RMSE_M = 0.15
#: Accuracy of windowed fixes (motion inside the window adds to the range noise).
WINDOW_RMSE_M = 0.2
#: Share of windowed fixes that must be OK (a few fail the chi-square test on the motion in the window).
WINDOW_OK_SHARE = 0.95
EXACT_S = 1e-9
HEIGHT_M = 1e-9


def _path(t: np.ndarray, k: int, run: int = 0) -> np.ndarray:
    """(len(t), 3) position of tag k (0-based) in a run: a loop at about 2 m/s, different per run."""
    phase = 1.3 * k + 2.1 * run
    cx, cy = (8.0, 6.0) if run == 0 else (7.0, 5.0)
    x = cx + 4.0 * np.cos(0.5 * t + phase)
    y = cy + 3.0 * np.sin(0.5 * t + phase)
    z = 3.0 + 0.8 * np.sin(0.3 * t + phase) + 0.5 * run
    return np.stack([x, y, z], axis=-1)


def _simulate(
    rng: np.random.Generator,
    tag_ids: tuple[int, ...] = (1, 2),
    duration: float = DURATION_S,
    run: int = 0,
) -> pd.DataFrame:
    """Asynchronous ranges: each link at its own rate, with jitter and dropouts (unsorted rows)."""
    parts = []
    for k, tag in enumerate(tag_ids):
        for m, anchor in enumerate(ANCHOR_IDS):
            period = 1.0 / rng.uniform(*LINK_HZ)
            n = int(duration / period)
            t = rng.uniform(0.0, period) + period * np.arange(n)
            t = t + rng.normal(0.0, JITTER_PERIODS * period, n)
            t = t[rng.random(n) > DROPOUT]
            r = np.linalg.norm(_path(t, k, run) - ANCHORS_M[m], axis=-1) + rng.normal(0.0, SIGMA_M, len(t))
            parts.append(pd.DataFrame({"t": t, "tag_id": tag, "anchor_id": anchor, "range_m": r}))
    frame = pd.concat(parts, ignore_index=True)
    return frame.sample(frac=1.0, random_state=rng).reset_index(drop=True)


def _anchors() -> Anchors:
    return Anchors(ANCHOR_IDS, ANCHORS_M)


def _truth(est: Estimates, run: int = 0) -> np.ndarray:
    """(N, K, 3) true positions at the estimates' times (the k-th tag flies loop k)."""
    return np.stack([_path(est.times, k, run) for k in range(len(est.tag_ids))], axis=1)


def _errors(est: Estimates, run: int = 0) -> np.ndarray:
    """(N, K) position errors (m) against the truth of tags 1..K (NaN where no estimate)."""
    return np.linalg.norm(est.positions - _truth(est, run), axis=-1)


def _rmse(err: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(err**2)))


def _median_link_period(frame: pd.DataFrame) -> float:
    """Median interval between two ranges of the same link, computed here from the table itself."""
    dts = [np.diff(np.sort(g["t"].to_numpy())) for _, g in frame.groupby(["tag_id", "anchor_id"])]
    dt = np.concatenate(dts)
    return float(np.median(dt[dt > 0]))


def _ok_after_start(est: Estimates) -> bool:
    """Every row of each tag is OK from its first OK row on."""
    for k in range(len(est.tag_ids)):
        ok = est.ok[:, k]
        if not ok.any() or not ok[int(np.argmax(ok)) :].all():
            return False
    return True


def _assert_covariances(est: Estimates) -> None:
    """Rows with a position carry a finite, symmetric, positive-definite covariance."""
    has = np.isfinite(est.positions).all(axis=-1)
    cov = est.covariance[has]
    assert np.isfinite(cov).all()
    np.testing.assert_allclose(cov, np.swapaxes(cov, -1, -2), atol=1e-12)
    assert (np.linalg.eigvalsh(cov) > 0).all()
    # No position means no estimate: those rows say so.
    assert (est.status[~has] != Status.OK).all()


@pytest.fixture(scope="module")
def scene() -> tuple[pd.DataFrame, dict[str, SolveRun]]:
    frame = _simulate(np.random.default_rng(2024))
    table = RangeTable.from_frame(frame)
    runs = {
        track: solve_ranges(_anchors(), table, options=SolveOptions(track=track, sigma=SIGMA_M))
        for track in ("none", "ekf", "smoother")
    }
    return frame, runs


def test_windowed_fixes_at_the_derived_rate(scene: tuple[pd.DataFrame, dict[str, SolveRun]]) -> None:
    frame, runs = scene
    run = runs["none"]
    est = run.estimates[0]
    assert run.asynchronous and run.key == "t" and est.key == "t"
    assert run.method.endswith("-window") and est.velocities is None
    np.testing.assert_array_equal(est.tag_ids, [1, 2])
    period = _median_link_period(frame)
    np.testing.assert_allclose(np.diff(est.times), period, atol=EXACT_S)
    assert est.times[0] == pytest.approx(frame["t"].min(), abs=EXACT_S)
    assert est.times[-1] <= frame["t"].max() < est.times[-1] + period
    # The notes state the derived rate and window, with their numbers.
    rate_note = next(n for n in run.notes if "output rate" in n)
    hz = float(re.search(r"output rate ([0-9.]+) Hz", rate_note).group(1))  # type: ignore[union-attr]
    assert hz == pytest.approx(1.0 / period, rel=1e-3)
    window_note = next(n for n in run.notes if "window" in n and "ms" in n and "max age" in n)
    ms = float(re.search(r"([0-9.]+) ms", window_note).group(1))  # type: ignore[union-attr]
    # 1.5 median link periods, or (jittered links with dropouts) the age within which each link's latest
    # range lies 90 % of the time.
    links = frame["tag_id"].to_numpy() * 100 + frame["anchor_id"].to_numpy()
    held = latest_age(frame["t"].to_numpy(), links, 0.9, 5.0 * period)
    assert held is not None
    assert ms == pytest.approx(max(1.5 * period, held) * 1e3, abs=0.5)
    assert run.counts["ranges"] == len(frame)


def test_windowed_fixes_are_mostly_ok_and_accurate(scene: tuple[pd.DataFrame, dict[str, SolveRun]]) -> None:
    est = scene[1]["none"].estimates[0]
    assert est.ok.mean() >= WINDOW_OK_SHARE
    assert _rmse(_errors(est)[est.ok]) < WINDOW_RMSE_M
    # A fix uses at most one range per link and needs four.
    assert (est.n_ranges[est.ok] >= 4).all() and (est.n_ranges <= len(ANCHOR_IDS)).all()
    _assert_covariances(est)


@pytest.mark.parametrize("track", ["ekf", "smoother"])
def test_tracks_are_ok_once_started(scene: tuple[pd.DataFrame, dict[str, SolveRun]], track: str) -> None:
    run = scene[1][track]
    est = run.estimates[0]
    assert run.method == track and run.asynchronous
    assert est.velocities is not None and est.velocities.shape == est.positions.shape
    np.testing.assert_array_equal(est.times, scene[1]["none"].estimates[0].times)
    assert _ok_after_start(est)
    start = np.argmax(est.ok, axis=0)
    assert (est.times[start] - est.times[0] < 0.5).all()  # tracks start within half a second
    _assert_covariances(est)
    assert _rmse(_errors(est)[est.ok]) < TRACK_RMSE_M


def test_ekf_beats_windowed_fixes_and_smoother_beats_ekf(
    scene: tuple[pd.DataFrame, dict[str, SolveRun]],
) -> None:
    runs = scene[1]
    errs = {track: _errors(runs[track].estimates[0]) for track in runs}
    common = np.logical_and.reduce([np.isfinite(e) for e in errs.values()])
    rmse = {track: _rmse(e[common]) for track, e in errs.items()}
    assert rmse["ekf"] < BEAT_FACTOR * rmse["none"], rmse
    assert rmse["smoother"] < BEAT_FACTOR * rmse["ekf"], rmse


@pytest.mark.parametrize("track", ["none", "ekf", "smoother"])
def test_rate_is_honoured(track: str) -> None:
    frame = _simulate(np.random.default_rng(5), duration=3.0)
    run = solve_ranges(
        _anchors(), RangeTable.from_frame(frame), options=SolveOptions(track=track, sigma=SIGMA_M, rate=4.0)
    )
    est = run.estimates[0]
    np.testing.assert_allclose(np.diff(est.times), 0.25, atol=EXACT_S)
    assert est.times[0] == pytest.approx(frame["t"].min(), abs=EXACT_S)
    assert len(est.times) == int(np.floor((frame["t"].max() - frame["t"].min()) / 0.25)) + 1
    assert not any("output rate" in n for n in run.notes)
    assert any("window max age" in n for n in run.notes)  # the window is still derived


@pytest.mark.parametrize("track", ["none", "ekf", "smoother"])
def test_at_is_honoured(track: str) -> None:
    frame = _simulate(np.random.default_rng(6), duration=3.0)
    at = np.array([1.0, 2.5, 2.0, 0.75])
    run = solve_ranges(
        _anchors(), RangeTable.from_frame(frame), options=SolveOptions(track=track, sigma=SIGMA_M, at=at)
    )
    est = run.estimates[0]
    np.testing.assert_array_equal(est.times, np.sort(at))
    assert est.key == "t" and est.ok.all()
    assert _errors(est).max() < (WINDOW_RMSE_M if track == "none" else TRACK_RMSE_M) * 3


def test_at_does_not_note_a_derived_rate() -> None:
    frame = _simulate(np.random.default_rng(6), duration=2.0)
    run = solve_ranges(
        _anchors(), RangeTable.from_frame(frame), options=SolveOptions(sigma=SIGMA_M, at=np.array([1.0]))
    )
    assert not any("output rate" in n for n in run.notes), run.notes


def test_the_notes_say_which_process_noise_the_trackers_used() -> None:
    """Chosen per tag by default, stated with --q, and --q said to be unused by per-fix estimates."""
    table = RangeTable.from_frame(_simulate(np.random.default_rng(6), duration=4.0))

    def said(**options: object) -> list[str]:
        run = solve_ranges(_anchors(), table, options=SolveOptions(sigma=SIGMA_M, **options))  # type: ignore[arg-type]
        return [n for n in run.notes if "process noise" in n or "--q" in n]

    (chosen,) = said(track="ekf")
    assert re.match(r"tracker process noise q from the innovations \(m²/s³\): tag 1 \S+, tag 2 \S+", chosen)
    assert said(track="ekf", q=0.5) == ["tracker process noise q 0.5 m²/s³ for every tag (stated)"]
    assert said(track="none", q=0.5) == [
        "--q is the process noise of --track ekf|smoother; --track none does not use it"
    ]


@pytest.mark.parametrize("track", ["none", "ekf"])
def test_runs_are_solved_one_at_a_time(track: str) -> None:
    rng = np.random.default_rng(7)
    # Two runs on the same time base and tag ids, flying different loops: merged, they would be nonsense.
    a = _simulate(rng, duration=3.0, run=0).assign(run="a")
    b = _simulate(rng, duration=3.0, run=1).assign(run="b")
    frame = pd.concat([b, a], ignore_index=True)
    run = solve_ranges(
        _anchors(), RangeTable.from_frame(frame), options=SolveOptions(track=track, sigma=SIGMA_M)
    )
    assert sorted(run.runs) == ["a", "b"] and len(run.estimates) == 2
    assert any("2 runs solved one at a time" in n for n in run.notes)
    assert run.counts["ranges"] == len(frame)
    limit = WINDOW_RMSE_M if track == "none" else TRACK_RMSE_M
    for est, label in zip(run.estimates, run.runs, strict=True):
        mine, other = (0, 1) if label == "a" else (1, 0)
        part = a if label == "a" else b
        assert est.times[0] == pytest.approx(part["t"].min(), abs=EXACT_S)
        ok = est.ok
        assert ok.mean() >= WINDOW_OK_SHARE
        assert _rmse(_errors(est, mine)[ok]) < limit
        assert _rmse(_errors(est, other)[ok]) > 1.0  # the other run's loop is metres away
    table = run.to_frame()
    assert table.columns[0] == "run" and set(table["run"]) == {"a", "b"}
    assert len(table) == sum(e.positions.shape[0] * e.positions.shape[1] for e in run.estimates)


def _two_channels(rng: np.random.Generator, duration: float = 3.0) -> pd.DataFrame:
    ch2 = _simulate(rng, duration=duration).assign(channel=2)
    ch5 = _simulate(rng, duration=duration).assign(channel=5)
    return pd.concat([ch2, ch5], ignore_index=True)


def test_channels_on_one_clock_are_windowed_as_on_their_own() -> None:
    """Two channels whose ranges share their timestamps are two asynchronous streams: windowed fixes as
    when they are apart, not snapshots (which left 93 % of the rows without a position)."""
    one = _simulate(np.random.default_rng(9), duration=3.0)
    one = one.assign(t=(one["t"] / 0.015).round() * 0.015)  # a 15 ms clock: 2.6 ranges a tag per instant
    shared = pd.concat([one.assign(channel=2), one.assign(channel=5)], ignore_index=True)
    apart = shared.assign(t=shared["t"] + np.where(shared["channel"] == 5, 1e-3, 0.0))
    runs = [
        solve_ranges(
            _anchors(), RangeTable.from_frame(f), options=SolveOptions(sigma=SIGMA_M, channels="each")
        )
        for f in (shared, apart)
    ]
    for run in runs:
        assert run.asynchronous and run.method.endswith("window")
    ok = [np.mean([e.ok.mean() for e in run.estimates]) for run in runs]
    assert ok[0] > 0.5 and ok[0] >= 0.9 * ok[1], ok


def test_channels_each_and_fuse_windowed() -> None:
    table = RangeTable.from_frame(_two_channels(np.random.default_rng(8)))
    each = solve_ranges(_anchors(), table, options=SolveOptions(sigma=SIGMA_M, channels="each"))
    fuse = solve_ranges(_anchors(), table, options=SolveOptions(sigma=SIGMA_M, channels="fuse"))
    assert [e.channel for e in each.estimates] == [2, 5]
    assert [e.channel for e in fuse.estimates] == [None]
    each_frame, fuse_frame = each.to_frame(), fuse.to_frame()
    assert list(each_frame.columns[:3]) == ["t", "tag_id", "channel"]
    assert "channel" not in fuse_frame.columns
    assert set(each_frame["channel"]) == {2, 5}
    # Fusing puts both channels' ranges into one fix: more ranges per fix, a smaller error.
    f = fuse.estimates[0]
    assert np.median(f.n_ranges[f.ok]) > max(np.median(e.n_ranges[e.ok]) for e in each.estimates)
    rmse_each = min(_rmse(_errors(e)[e.ok]) for e in each.estimates)
    assert _rmse(_errors(f)[f.ok]) < rmse_each
    for est in [*each.estimates, f]:
        assert est.ok.mean() >= WINDOW_OK_SHARE
        _assert_covariances(est)


def test_channels_each_tracked() -> None:
    table = RangeTable.from_frame(_two_channels(np.random.default_rng(9)))
    each = solve_ranges(_anchors(), table, options=SolveOptions(sigma=SIGMA_M, channels="each", track="ekf"))
    assert [e.channel for e in each.estimates] == [2, 5]
    for est in each.estimates:
        assert _ok_after_start(est)
        assert _rmse(_errors(est)[est.ok]) < TRACK_RMSE_M


def _stationary_start_scene(
    anchors: np.ndarray, first: tuple[int, ...], channels: tuple[int, ...]
) -> pd.DataFrame:
    """Noise-free ranges of one still tag at (8, 6, 3): first only to the anchors ``first`` (indices), on
    every channel, then round robin over all anchors and channels every 2.5 ms for 2 s."""
    p = np.array([8.0, 6.0, 3.0])
    rows, t = [], 0.0
    for m in first:
        for ch in channels:
            rows.append((t, 1, m + 1, ch, float(np.linalg.norm(p - anchors[m]))))
            t += 0.002
    for i in range(800):
        m, ch = (i // len(channels)) % len(anchors), channels[i % len(channels)]
        rows.append((t, 1, m + 1, ch, float(np.linalg.norm(p - anchors[m]))))
        t += 0.0025
    return pd.DataFrame(rows, columns=["t", "tag_id", "anchor_id", "channel", "range_m"])


def test_tracked_start_on_each_channel_is_ok() -> None:
    frame = _stationary_start_scene(ANCHORS_M, (3, 6, 7), (2, 5))
    run = solve_ranges(
        _anchors(),
        RangeTable.from_frame(frame),
        options=SolveOptions(sigma=SIGMA_M, track="ekf", channels="each"),
    )
    for est in run.estimates:
        assert (est.status[1:] == Status.OK).all()
        np.testing.assert_allclose(
            est.positions[1:, 0], np.broadcast_to([8.0, 6.0, 3.0], (len(est.times) - 1, 3)), atol=1e-6
        )


def test_tracked_start_with_fused_channels_is_ok() -> None:
    frame = _stationary_start_scene(ANCHORS_M, (3, 6, 7), (2, 5))
    run = solve_ranges(
        _anchors(),
        RangeTable.from_frame(frame),
        options=SolveOptions(sigma=SIGMA_M, track="ekf", channels="fuse"),
    )
    est = run.estimates[0]
    assert (est.status[1:] == Status.OK).all(), est.status_counts()
    np.testing.assert_allclose(
        est.positions[1:, 0], np.broadcast_to([8.0, 6.0, 3.0], (len(est.times) - 1, 3)), atol=1e-6
    )


BOX_M = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=float,
)


def test_tracked_start_on_a_coplanar_subset_of_anchors_is_ok() -> None:
    frame = _stationary_start_scene(BOX_M, (0, 1, 4, 5), (0,)).drop(columns="channel")
    run = solve_ranges(
        Anchors(ANCHOR_IDS, BOX_M),
        RangeTable.from_frame(frame),
        options=SolveOptions(sigma=SIGMA_M, track="ekf"),
    )
    est = run.estimates[0]
    assert (est.status[1:] == Status.OK).all(), est.status_counts()
    np.testing.assert_allclose(
        est.positions[1:, 0], np.broadcast_to([8.0, 6.0, 3.0], (len(est.times) - 1, 3)), atol=1e-6
    )


def _inter_only(rng: np.random.Generator) -> tuple[pd.DataFrame, int, int]:
    """Inter-node rows only, tags 11 and 12: anchor-tag (either node order), tag-tag and anchor-anchor."""
    at = _simulate(rng, tag_ids=(11, 12), duration=2.0).rename(
        columns={"tag_id": "node_a", "anchor_id": "node_b"}
    )
    swap = rng.random(len(at)) < 0.5
    at.loc[swap, ["node_a", "node_b"]] = at.loc[swap, ["node_b", "node_a"]].to_numpy()
    t_tt = np.sort(rng.uniform(0.0, 2.0, 40))
    d_tt = np.linalg.norm(_path(t_tt, 0) - _path(t_tt, 1), axis=-1) + rng.normal(0.0, SIGMA_M, len(t_tt))
    tt = pd.DataFrame({"t": t_tt, "node_a": 11, "node_b": 12, "range_m": d_tt})
    t_aa = np.sort(rng.uniform(0.0, 2.0, 12))
    aa = pd.DataFrame(
        {
            "t": t_aa,
            "node_a": np.where(np.arange(12) % 2 == 0, 1, 3),
            "node_b": np.where(np.arange(12) % 2 == 0, 2, 7),
            "range_m": np.where(
                np.arange(12) % 2 == 0,
                np.linalg.norm(ANCHORS_M[0] - ANCHORS_M[1]),
                np.linalg.norm(ANCHORS_M[2] - ANCHORS_M[6]),
            ),
        }
    )
    return pd.concat([at, tt, aa], ignore_index=True), len(at), len(aa)


@pytest.mark.parametrize("track", ["none", "ekf"])
def test_inter_node_ranges_only(track: str) -> None:
    frame, n_anchor_tag, n_anchor_anchor = _inter_only(np.random.default_rng(10))
    inter = InterRangeTable.from_frame(frame)
    run = solve_ranges(_anchors(), None, inter, SolveOptions(sigma=SIGMA_M, track=track))
    assert run.counts["anchor-anchor ranges (calibration only)"] == n_anchor_anchor
    assert run.counts["anchor-tag ranges among the inter-node ranges"] == n_anchor_tag
    assert run.counts["ranges"] == n_anchor_tag
    assert run.counts["tag-tag ranges"] == 40
    assert "invalid ranges (NaN, inf, <= 0; not used)" not in run.counts
    est = run.estimates[0]
    np.testing.assert_array_equal(est.tag_ids, [11, 12])
    assert run.asynchronous
    assert run.method == ("cooperative-window" if track == "none" else "ekf")
    assert est.ok.mean() >= WINDOW_OK_SHARE
    assert _rmse(_errors(est)[est.ok]) < (WINDOW_RMSE_M if track == "none" else TRACK_RMSE_M)
    _assert_covariances(est)


def test_invalid_tag_tag_ranges_are_counted() -> None:
    frame, _n, _m = _inter_only(np.random.default_rng(10))
    tag_tag = (frame["node_a"] == 11) & (frame["node_b"] == 12)
    frame.loc[frame.index[tag_tag][:3], "range_m"] = [np.nan, -1.0, 0.0]
    run = solve_ranges(_anchors(), None, InterRangeTable.from_frame(frame), SolveOptions(sigma=SIGMA_M))
    assert run.counts["invalid ranges (NaN, inf, <= 0; not used)"] == 3
    assert run.counts["tag-tag ranges"] == 37


def test_inter_node_ranges_with_a_known_height_hold_the_tags_at_it() -> None:
    frame, _n, _m = _inter_only(np.random.default_rng(10))
    inter = InterRangeTable.from_frame(frame)
    run = solve_ranges(_anchors(), None, inter, SolveOptions(sigma=SIGMA_M, height=3.0))
    est = run.estimates[0]
    assert run.method == "cooperative-window"
    has = np.isfinite(est.positions).all(axis=-1)
    np.testing.assert_array_equal(est.positions[has][:, 2], 3.0)
    assert (est.sigma[..., 2][has] == 0.0).all()
    # The height is stated, not true (the tags fly 2.2-3.8 m): the windows where it is far off fail their
    # residual test, and those that pass are where it is about right.
    off = np.abs(_truth(est)[..., 2] - 3.0)
    assert est.ok.any() and (est.status[has & ~est.ok] == Status.INCONSISTENT).mean() > 0.9
    assert np.median(off[est.ok]) < 0.5 * np.median(off[has & ~est.ok])
    horizontal = np.linalg.norm((est.positions - _truth(est))[..., :2], axis=-1)
    assert _rmse(horizontal[est.ok]) < WINDOW_RMSE_M


def test_a_missing_height_column_names_the_inter_node_table() -> None:
    frame, _n, _m = _inter_only(np.random.default_rng(10))
    inter = InterRangeTable.from_frame(frame)
    with pytest.raises(ConfigError, match=r"^net\.csv: --2d without --height needs a 'height' column"):
        solve_ranges(_anchors(), None, inter, SolveOptions(height_column=True), inter_source="net.csv")


def test_a_tag_whose_tracks_cannot_start_is_said() -> None:
    """Tag 2's links read long by metres against a stated 2 cm noise: no fix of it fits, so no track
    starts; its rows are INCONSISTENT without a position, and the notes say why (they were silent). Each
    link reads long by its own amount: links that read alike leave subsets that fit (below)."""
    rng = np.random.default_rng(14)
    frame = _simulate(rng, duration=3.0)
    two = frame["tag_id"] == 2
    frame.loc[two, "range_m"] += frame.loc[two, "anchor_id"].map(lambda a: 0.5 * a).to_numpy()
    run = solve_ranges(_anchors(), RangeTable.from_frame(frame), None, SolveOptions(track="ekf", sigma=0.02))
    est = run.estimates[0]
    col = int(np.searchsorted(est.tag_ids, 2))
    assert not np.isfinite(est.positions[:, col]).any()
    assert (est.status[1:, col] == Status.INCONSISTENT).all()  # (the first: too few ranges yet)
    assert any(n.startswith("tags [2]: no track started") for n in run.notes)
    assert np.isfinite(est.positions[:, 1 - col]).any()
    # Links that read long by 0, 0.8, 1.6 or 2.4 m by anchor: the fault exclusion finds windows where five
    # of them fit together (cost per degree of freedom 1.4), and a track starts there; none of its rows
    # is OK, for its other checks contradict it.
    frame = _simulate(np.random.default_rng(14), duration=3.0)
    frame.loc[two, "range_m"] += frame.loc[two, "anchor_id"].map(lambda a: 0.8 * (a % 4)).to_numpy()
    run = solve_ranges(_anchors(), RangeTable.from_frame(frame), None, SolveOptions(track="ekf", sigma=0.02))
    est = run.estimates[0]
    assert not (est.status[:, col] == Status.OK).any()
    assert (est.status[1:, col] == Status.INCONSISTENT).all()


def test_a_max_range_that_leaves_no_range_is_one_clear_error() -> None:
    table = RangeTable.from_frame(_simulate(np.random.default_rng(15), duration=1.0))
    said = r"^r\.csv: no anchor range is left to solve with: \d+ ranges beyond"
    with pytest.raises(DatasetError, match=said):
        solve_ranges(_anchors(), table, options=SolveOptions(max_range=1.0), source="r.csv")


def test_nothing_to_solve() -> None:
    with pytest.raises(ConfigError, match="nothing to solve"):
        solve_ranges(_anchors(), None, None)


@pytest.mark.parametrize("track", ["none", "flight", "smoother"])
def test_a_table_without_rows_is_one_error_naming_it(track: str) -> None:
    empty = RangeTable.from_frame(pd.DataFrame({"t": [], "tag_id": [], "anchor_id": [], "range_m": []}))
    with pytest.raises(DatasetError, match=r"^run.csv: no ranges \(the table holds no rows\)$"):
        solve_ranges(_anchors(), empty, options=SolveOptions(track=track), source="run.csv")


def test_a_tag_that_never_has_four_ranges_does_not_stop_the_flight_smoother() -> None:
    """Its rows say TOO_FEW_RANGES; the other tags are smoothed as they would be alone."""
    rng = np.random.default_rng(3)
    rows = []
    for epoch in range(20):
        for tag, p in ((1, np.array([5.0, 4.0, 1.5])), (2, np.array([9.0, 6.0, 2.0]))):
            for m, a in enumerate(ANCHORS_M[: (8 if tag == 1 else 3)]):
                d = float(np.linalg.norm(p + 0.1 * epoch - a)) + rng.normal(0.0, 0.05)
                rows.append({"epoch": epoch, "tag_id": tag, "anchor_id": ANCHOR_IDS[m], "range_m": d})
    both = RangeTable.from_frame(pd.DataFrame(rows))
    run = solve_ranges(_anchors(), both, options=SolveOptions(track="flight"))
    alone = solve_ranges(
        _anchors(),
        RangeTable.from_frame(pd.DataFrame(rows).query("tag_id == 1")),
        None,
        SolveOptions(track="flight"),
    )
    est = run.estimates[0]
    assert (est.status[:, 1] == Status.TOO_FEW_RANGES).all() and np.isnan(est.positions[:, 1]).all()
    np.testing.assert_array_equal(est.positions[:, 0], alone.estimates[0].positions[:, 0])
    assert any("tags [2] never have 4 ranges in one epoch" in n for n in run.notes)


def test_anchors_in_millimetres_are_refused_and_a_sparse_layout_said() -> None:
    """Anchors 10x or more farther apart than the longest range are in other units: an error. Closer than
    that (a tag could follow one anchor at a time), it is said, where the ranges' noise scale does not stop
    the solve first."""
    table = RangeTable.from_frame(_simulate(np.random.default_rng(11), duration=1.0))
    said = "no range reaches two anchors at once"
    mm = Anchors(ANCHOR_IDS, ANCHORS_M * 1000.0)
    with pytest.raises(DatasetError, match=said + r".*x apart: state both in metres"):
        solve_ranges(mm, table, options=SolveOptions(track="none"))
    far = Anchors(ANCHOR_IDS, ANCHORS_M * 8.0)
    ranges = table.frame["range_m"].to_numpy()
    spread = np.linalg.norm(far.positions[:, None] - far.positions[None], axis=-1)
    assert (
        2.0 * ranges.max() < spread[np.triu_indices(len(spread), 1)].min()
    )  # the scene: nothing reaches two
    # Their noise scale reads metres (the ranges fit no place), which stops the solve; at a stated scale
    # it goes on and says why.
    with pytest.raises(DatasetError, match="the ranges do not fit the anchors"):
        solve_ranges(far, table, options=SolveOptions(track="none"))
    stated = SolveOptions(track="none", sigma=0.1)
    assert any(said in n for n in solve_ranges(far, table, options=stated).notes)
    plain = solve_ranges(_anchors(), table, options=SolveOptions(track="none"))
    assert not any(said in n for n in plain.notes)


def test_flight_on_asynchronous_ranges_is_a_config_error() -> None:
    table = RangeTable.from_frame(_simulate(np.random.default_rng(11), duration=1.0))
    with pytest.raises(ConfigError, match=r"--track flight smooths snapshots.*use --track smoother"):
        solve_ranges(_anchors(), table, options=SolveOptions(track="flight"))


def _latest_height(frame: pd.DataFrame, times: np.ndarray, tag: int) -> np.ndarray:
    """The height column's value of the newest range of ``tag`` at or before each time."""
    part = frame[frame["tag_id"] == tag].sort_values("t", kind="stable")
    i = np.searchsorted(part["t"].to_numpy(), times, side="right") - 1
    return np.where(i >= 0, part["height"].to_numpy()[np.clip(i, 0, None)], np.nan)


@pytest.mark.parametrize("track", ["none", "ekf", "smoother"])
def test_height_column_keeps_z_at_the_height(track: str) -> None:
    frame = _simulate(np.random.default_rng(12), duration=1.5)
    # The known height: the true z, as a barometer or a flight plan would give it with each range.
    frame["height"] = [
        float(_path(np.array([t]), k - 1)[0, 2]) for t, k in zip(frame["t"], frame["tag_id"], strict=True)
    ]
    table = RangeTable.from_frame(frame)
    run = solve_ranges(
        _anchors(), table, options=SolveOptions(track=track, sigma=SIGMA_M, height_column=True)
    )
    est = run.estimates[0]
    has = np.isfinite(est.positions).all(axis=-1)
    assert has[1:].all()
    for k, tag in enumerate(est.tag_ids):
        expected = _latest_height(table.frame, est.times, int(tag))
        np.testing.assert_allclose(est.positions[has[:, k], k, 2], expected[has[:, k]], atol=HEIGHT_M)
    assert (est.sigma[..., 2][has] < 1e-5).all()
    assert est.ok.mean() >= WINDOW_OK_SHARE
    horizontal = np.linalg.norm((est.positions - _truth(est))[..., :2], axis=-1)
    assert _rmse(horizontal[est.ok]) < WINDOW_RMSE_M


def test_height_column_missing_is_a_config_error() -> None:
    table = RangeTable.from_frame(_simulate(np.random.default_rng(13), duration=1.0))
    with pytest.raises(ConfigError, match="needs a 'height' column"):
        solve_ranges(_anchors(), table, options=SolveOptions(height_column=True))


def test_known_start_positions() -> None:
    frame = _simulate(np.random.default_rng(14), duration=2.0)
    t0 = float(frame["t"].min())
    x0 = np.stack([_path(np.array([t0]), k)[0] for k in range(2)])
    opts = SolveOptions(track="ekf", sigma=SIGMA_M, x0=x0, x0_tags=np.array([1, 2]))
    est = solve_ranges(_anchors(), RangeTable.from_frame(frame), options=opts).estimates[0]
    # Both tracks exist from the first output on (no TOO_FEW_RANGES row), at the given positions.
    assert not (est.status == Status.TOO_FEW_RANGES).any()
    # The start is a prior (1 m): the first ranges refine it, by millimetres for these exact starts.
    np.testing.assert_allclose(est.positions[0], x0, atol=0.05)
    assert _rmse(_errors(est)) < TRACK_RMSE_M


def test_horizontal_coplanar_anchors_default_to_tags_above() -> None:
    flat = np.array([[0, 0, 0.2], [6, 0, 0.2], [6, 5, 0.2], [0, 5, 0.2]], dtype=float)
    rng = np.random.default_rng(9)
    t = np.arange(400) * 0.0125 + rng.uniform(0, 0.002, 400)
    m = np.arange(400) % 4  # the anchors in turn, each at 20 Hz
    pos = np.array([3.0, 2.0, 1.5])
    frame = pd.DataFrame(
        {"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": np.linalg.norm(pos - flat[m], axis=1)}
    )
    anchors = Anchors(np.arange(1, 5), flat)
    for track in ("none", "ekf"):
        # Exact ranges: the radios are stated calibrated (no common bias), else the prior's mean is taken
        # off these ranges, which the plane does not separate from the height.
        opts = SolveOptions(track=track, tag_bias=0.0)
        run = solve_ranges(anchors, RangeTable.from_frame(frame), options=opts)
        est = run.estimates[0]
        ok = est.status[:, 0] == Status.OK
        assert ok.mean() > 0.8 and (est.positions[ok, 0, 2] > 1.0).all()
        assert any("horizontal plane" in n for n in run.notes)
        below = solve_ranges(
            anchors, RangeTable.from_frame(frame), options=dataclasses.replace(opts, side="below")
        ).estimates[0]
        assert (below.positions[below.status[:, 0] == Status.OK, 0, 2] < -0.5).all()


def test_gross_ranges_are_counted_and_never_shape_a_fix() -> None:
    frame = _simulate(np.random.default_rng(31), duration=2.0)
    frame.loc[frame.index[::50], "range_m"] = 1e12
    run = solve_ranges(_anchors(), RangeTable.from_frame(frame))
    name = next(k for k in run.counts if k.startswith("ranges beyond the plausible maximum"))
    assert run.counts[name] == len(frame.index[::50])
    est = run.estimates[0]
    assert np.nanmax(np.abs(est.positions)) < 100.0
    tight = SolveOptions(max_range=2.5)
    frame.loc[frame.index[::50], "range_m"] = 2.0  # these alone are left under it
    left = solve_ranges(_anchors(), RangeTable.from_frame(frame), options=tight)
    assert sum(v for k, v in left.counts.items() if "plausible maximum 2 m" in k) > len(frame) // 2


def test_an_anchor_far_beyond_any_local_frame_is_an_input_error() -> None:
    frame = pd.DataFrame(
        {"anchor_id": [1, 2, 3, 4], "x": [0, 1, 0, 1e300], "y": [0, 0, 1, 1], "z": [0, 1, 2, 0]}
    )
    with pytest.raises(DatasetError, match=r"anchor_id 4 at .* is beyond"):
        Anchors.from_frame(frame)


def test_fused_channels_keep_each_anchor_when_the_last_anchor_is_silent() -> None:
    # The highest-numbered anchor never ranges: the fused columns must still map to the right anchors.
    frame = _simulate(np.random.default_rng(41), duration=2.0)
    last = int(frame["anchor_id"].max())
    frame = frame[frame["anchor_id"] != last]
    two = pd.concat([frame.assign(channel=2), frame.assign(channel=3)], ignore_index=True)
    # A fixed sigma: the copies change the measured noise scale, which is not what this tests.
    opts = SolveOptions(channels="fuse", sigma=0.1)
    fused = solve_ranges(_anchors(), RangeTable.from_frame(two), options=opts)
    each = solve_ranges(_anchors(), RangeTable.from_frame(frame), options=SolveOptions(sigma=0.1))
    np.testing.assert_allclose(fused.estimates[0].positions, each.estimates[0].positions, atol=0.05)


def test_smoother_on_snapshots_without_times_is_the_flight_smoother() -> None:
    """Waypoint snapshots keyed by epoch (no 't'): --track smoother must not run a motion model on epoch
    numbers taken as seconds; it smooths them as --track flight does, and says so."""
    rng = np.random.default_rng(4)
    k = np.arange(40)[:, None]
    points = np.array([2.0, 3.0, 2.0]) + k * np.array([0.3, 0.15, 0.05])  # waypoints, 1 epoch each
    r = np.linalg.norm(points[:, None] - ANCHORS_M, axis=2) + rng.normal(0, 0.1, (40, 8))
    frame = pd.DataFrame(
        {
            "epoch": np.repeat(np.arange(40), 8),
            "tag_id": 1,
            "anchor_id": np.tile(ANCHOR_IDS, 40),
            "range_m": r.ravel(),
        }
    )
    table = RangeTable.from_frame(frame)
    smooth = solve_ranges(_anchors(), table, options=SolveOptions(track="smoother"))
    flight = solve_ranges(_anchors(), table, options=SolveOptions(track="flight"))
    assert any("--track smoother smooths them as --track flight" in n for n in smooth.notes)
    np.testing.assert_array_equal(smooth.estimates[0].positions, flight.estimates[0].positions)
    err = np.linalg.norm(smooth.estimates[0].positions[:, 0] - points, axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.2
    # With times the EKF + RTS runs (no such note).
    timed = frame.assign(t=frame["epoch"] * 0.05).drop(columns="epoch")
    run = solve_ranges(_anchors(), RangeTable.from_frame(timed), options=SolveOptions(track="smoother"))
    assert not any("as --track flight" in n for n in run.notes)


def test_an_error_in_one_run_names_the_run() -> None:
    rng = np.random.default_rng(7)
    a = _simulate(rng, duration=3.0, run=0).assign(run="a")
    b = _simulate(rng, duration=3.0, run=1).assign(run="b")
    b["range_m"] *= 1000.0  # run b in mm
    frame = pd.concat([a, b], ignore_index=True)
    with pytest.raises(
        DatasetError, match=r"^flight\.csv \(run b\): .* ranges lie beyond the plausible maximum"
    ):
        solve_ranges(_anchors(), RangeTable.from_frame(frame), source="flight.csv")
