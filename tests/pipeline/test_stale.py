"""Stale repeats of snapshots: a range equal to the link's previous one while the tag moved is dropped; a tag
at rest keeps the values quantisation repeats, and a frame whose every range repeats is kept."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbswarm.io.tables import Anchors, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

BOX = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=np.float64,
)
STALE = "stale repeats (a range equal to the link's previous one while the tag moved; not used)"


def _snapshots(path: np.ndarray, rng: np.random.Generator, sigma: float = 0.03) -> pd.DataFrame:
    """One tag's ranges to the 8 anchors at each point of ``path`` (epochs 1..N), quantised to 1 cm."""
    d = np.linalg.norm(path[:, None] - BOX[None], axis=2) + rng.normal(0.0, sigma, (len(path), len(BOX)))
    e, m = np.meshgrid(np.arange(1, len(path) + 1), np.arange(1, len(BOX) + 1), indexing="ij")
    return pd.DataFrame(
        {"epoch": e.ravel(), "tag_id": 1, "anchor_id": m.ravel(), "range_m": np.round(d, 2).ravel()}
    )


def _solve(frame: pd.DataFrame) -> object:
    return solve_ranges(Anchors(np.arange(1, 9), BOX), RangeTable.from_frame(frame), None, SolveOptions())


def test_a_repeat_while_the_tag_moves_is_dropped_and_counted() -> None:
    rng = np.random.default_rng(1)
    path = np.column_stack([np.linspace(2.0, 16.0, 30), np.full(30, 5.0), np.full(30, 4.8)])
    frame = _snapshots(path, rng)
    clean = _solve(frame)
    # The module lost a cycle on three links: they send the previous point's value again.
    stale = frame.copy()
    hit = np.zeros(len(stale), dtype=bool)
    for epoch, anchor in ((5, 2), (12, 7), (20, 4)):
        prev = stale.loc[(stale.epoch == epoch - 1) & (stale.anchor_id == anchor), "range_m"].iloc[0]
        row = ((stale.epoch == epoch) & (stale.anchor_id == anchor)).to_numpy()
        stale.loc[row, "range_m"] = prev
        hit |= row
    run = _solve(stale)
    assert run.counts[STALE] == 3
    np.testing.assert_array_equal(run.estimates[0].positions, _solve(stale[~hit]).estimates[0].positions)
    assert STALE not in clean.counts


def test_a_tag_at_rest_keeps_the_values_quantisation_repeats() -> None:
    rng = np.random.default_rng(2)
    frame = _snapshots(np.tile([[9.0, 6.0, 3.0]], (40, 1)), rng, sigma=0.03)
    prev = frame.groupby("anchor_id")["range_m"].shift(1)
    assert (frame["range_m"] == prev).sum() > 20  # 1 cm steps and 3 cm noise repeat many values
    assert STALE not in _solve(frame).counts


def test_a_frame_whose_every_range_repeats_is_kept() -> None:
    """At rest or sent again, nothing tells which: its fix is the last one."""
    rng = np.random.default_rng(3)
    frame = _snapshots(np.tile([[9.0, 6.0, 3.0]], (10, 1)), rng, sigma=0.03)
    again = frame[frame.epoch == 4].assign(epoch=5)
    frame = pd.concat([frame[frame.epoch != 5], again], ignore_index=True)
    run = _solve(frame)
    assert STALE not in run.counts and run.estimates[0].ok.all()


@pytest.mark.parametrize("repeated", [3, 5, 7])
@pytest.mark.parametrize("step", [1, 10])
def test_most_of_a_frame_repeated_while_moving_is_found_whatever_the_epoch_numbers(
    repeated: int, step: int
) -> None:
    rng = np.random.default_rng(5)
    path = np.column_stack([np.linspace(2.0, 16.0, 30), np.full(30, 5.0), np.full(30, 4.8)])
    frame = _snapshots(path, rng).assign(epoch=lambda f: f["epoch"] * step)
    now, before = (frame.epoch == 12 * step), (frame.epoch == 11 * step)
    links = frame.anchor_id <= repeated
    frame.loc[now & links, "range_m"] = frame.loc[before & links, "range_m"].to_numpy()
    assert _solve(frame).counts[STALE] == repeated


def test_ranges_at_their_own_times_are_never_stale() -> None:
    rng = np.random.default_rng(4)
    path = np.column_stack([np.linspace(2.0, 16.0, 30), np.full(30, 5.0), np.full(30, 4.8)])
    frame = _snapshots(path, rng)
    frame.loc[frame.epoch == 6, "range_m"] = frame.loc[frame.epoch == 5, "range_m"].to_numpy()
    timed = frame.assign(t=1.7e9 + frame["epoch"] + 0.01 * frame["anchor_id"]).drop(columns="epoch")
    assert STALE not in _solve(timed).counts


def test_window_and_track_options_snapshots_do_not_use_are_said() -> None:
    rng = np.random.default_rng(6)
    frame = _snapshots(np.tile([[9.0, 6.0, 3.0]], (5, 1)), rng)
    run = solve_ranges(
        Anchors(np.arange(1, 9), BOX),
        RangeTable.from_frame(frame),
        None,
        SolveOptions(rate=5.0, max_gap=4.0, channels="each"),
    )
    assert "--channels each: the ranges have no channel column, so there is one channel" in run.notes
    assert any(n.startswith("--rate / --window / --max-age shape the time windows") for n in run.notes)
    assert any(n.startswith("--max-gap restarts a track of --track ekf|smoother") for n in run.notes)
    flight = solve_ranges(
        Anchors(np.arange(1, 9), BOX),
        RangeTable.from_frame(frame),
        None,
        SolveOptions(rate=5.0, track="flight"),
    )
    assert any("snapshots, one smoothed place per epoch: not used" in n for n in flight.notes)
