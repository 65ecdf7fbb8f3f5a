"""A joint (cluster) solve of snapshots: its noise scale read from its anchor and inter-tag residuals, and the
bias common to each radio taken off its anchor and tag-tag ranges."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

from uwbswarm.arrays import FloatArray
from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

BOX = np.array(
    [[0, 0, 0], [20, 0, 0], [20, 20, 0], [0, 20, 0], [0, 0, 8], [20, 0, 8], [20, 20, 8], [0, 20, 8]],
    dtype=np.float64,
)
SIGMA_M = 0.05


def _cluster(
    rng: np.random.Generator,
    n: int,
    k: int,
    delays: tuple[float, float] = (0.0, 0.0),
    anchors_per_tag: int = 8,
) -> tuple[FloatArray, RangeTable, InterRangeTable]:
    """K tags drifting 2 m over N epochs inside BOX, ranging its anchors (each tag ``anchors_per_tag`` of
    them) and each other with noise SIGMA_M; every radio (anchor or tag) adds a delay U(delays) to each of
    its ranges. The truth (N, K, 3) and the two tables."""
    start = rng.uniform([3.0, 3.0, 1.5], [17.0, 17.0, 6.5], (k, 3))
    truth = start[None] + np.linspace(0.0, 2.0, n)[:, None, None]
    d_anchor, d_tag = rng.uniform(*delays, 8), rng.uniform(*delays, k)
    r = np.linalg.norm(truth[:, :, None] - BOX[None, None], axis=-1) + rng.normal(0.0, SIGMA_M, (n, k, 8))
    r += d_tag[None, :, None] + d_anchor[None, None, :]
    for kk in range(k):
        r[:, kk, [(kk + j) % 8 for j in range(8 - anchors_per_tag)]] = np.nan
    e, t, a = np.meshgrid(np.arange(1, n + 1), np.arange(101, 101 + k), np.arange(1, 9), indexing="ij")
    ranges = pd.DataFrame(
        {"epoch": e.ravel(), "tag_id": t.ravel(), "anchor_id": a.ravel(), "range_m": r.ravel()}
    )
    ia, ib = np.triu_indices(k, 1)
    q = np.linalg.norm(truth[:, ia] - truth[:, ib], axis=-1) + rng.normal(0.0, SIGMA_M, (n, len(ia)))
    q += d_tag[ia] + d_tag[ib]
    inter = pd.DataFrame(
        {
            "epoch": np.repeat(np.arange(1, n + 1), len(ia)),
            "node_a": np.tile(ia + 101, n),
            "node_b": np.tile(ib + 101, n),
            "range_m": q.ravel(),
        }
    )
    return truth, RangeTable.from_frame(ranges.dropna()), InterRangeTable.from_frame(inter)


def test_three_anchors_per_tag_read_the_noise_from_the_inter_tag_ranges_too() -> None:
    """With three anchors per tag, the anchor ranges place each tag almost exactly and the inter-tag ranges
    hold the redundancy: their anchor residuals alone read the noise 20-70 % low. (Radios stated calibrated:
    three anchors do not determine a tag's bias, and the prior's mean taken off unbiased ranges would make
    a fifth of the fixes INCONSISTENT, as it should.)"""
    _, ranges, inter = _cluster(np.random.default_rng(11), 40, 6, anchors_per_tag=3)
    run = solve_ranges(Anchors(np.arange(1, 9), BOX), ranges, inter, SolveOptions(tag_bias=0.0))
    said = next(x for x in run.notes if "range noise scale" in x)
    scale = float(re.search(r"range noise scale ([0-9.]+) m", said).group(1))  # type: ignore[union-attr]
    assert 0.9 * SIGMA_M <= scale <= 1.15 * SIGMA_M
    assert run.status_counts().get("OK", 0) >= 0.9 * 40 * 6


def test_a_bias_common_to_every_radio_comes_off_anchor_and_tag_tag_ranges() -> None:
    """Every radio adds 0.1-0.2 m to its ranges, so each link reads 0.2-0.4 m long, tag-tag links too. Eight
    anchors about each tag determine its common bias; taken off its anchor ranges, and the mean of the two
    tags' off each tag-tag range, the cluster's fixes are unbiased and their residual tests pass. Left in
    (the bias stated 0), the fixes are off by about the bias and fail their tests. (What is left is the
    anchors' delays about their mean, each link's own part.)"""
    truth, ranges, inter = _cluster(np.random.default_rng(3), 30, 5, delays=(0.1, 0.2))
    anchors = Anchors(np.arange(1, 9), BOX)
    run = solve_ranges(anchors, ranges, inter, SolveOptions())
    said = next(x for x in run.notes if "range bias common" in x)
    assert "estimated from the per-fix residuals" in said and "not determined" not in said
    est = run.estimates[0]
    err = np.linalg.norm(est.positions - truth, axis=-1)
    left = solve_ranges(anchors, ranges, inter, SolveOptions(tag_bias=0.0)).estimates[0]
    err_left = np.linalg.norm(left.positions - truth, axis=-1)
    assert np.sqrt(np.mean(err**2)) < 0.12 < 0.3 < np.sqrt(np.mean(err_left**2))  # 0.087 and 0.515 m
    assert any("mean of its two tags' common biases taken off" in n for n in run.notes)
    assert run.status_counts().get("OK", 0) >= 0.95 * 30 * 5
    assert (left.status == 0).mean() < 0.5


def test_tag_tag_ranges_the_bias_takes_to_zero_are_dropped_and_counted() -> None:
    """Two tags 0.15 m apart on unbiased radios: once the prior's +0.2 m mean comes off, their tag-tag
    ranges are at or below 0 m and say so, as anchor ranges do, instead of reaching the joint solve."""
    _, ranges, inter = _cluster(np.random.default_rng(5), 10, 2, anchors_per_tag=3)
    frame = inter.frame.copy()
    frame["range_m"] = np.abs(np.random.default_rng(6).normal(0.15, 0.02, len(frame)))
    run = solve_ranges(
        Anchors(np.arange(1, 9), BOX), ranges, InterRangeTable.from_frame(frame), SolveOptions()
    )
    said = next(n for n in run.notes if "at or below 0 m once their tag's bias is taken off" in n)
    assert int(said.split()[0]) >= len(frame) // 2


def test_joint_fixes_carry_the_bias_of_their_tag_tag_ranges_in_their_covariance() -> None:
    """Three anchors per tag, radios 0.1-0.2 m each: a common bias moves the cluster through its tag-tag
    ranges too, which a floor of each tag's anchors alone missed (OK fixes had a mean squared Mahalanobis
    error of 6.9 and 8.4 for 3 on these seeds, a quarter of them beyond the 1 % point). The joint floor
    holds them."""
    anchors = Anchors(np.arange(1, 9), BOX)
    for seed in (0, 2):
        truth, ranges, inter = _cluster(
            np.random.default_rng(seed), 30, 5, delays=(0.1, 0.2), anchors_per_tag=3
        )
        est = solve_ranges(anchors, ranges, inter, SolveOptions()).estimates[0]
        ok = est.status == 0
        d = est.positions - truth
        d2 = np.einsum("...i,...ij,...j->...", d, np.linalg.pinv(est.covariance), d)[ok]
        assert ok.sum() > 100 and d2.mean() < 3.0 and (d2 > 11.34).mean() < 0.01, (d2.mean(), ok.sum())


def test_a_track_starts_from_joint_fixes_where_no_tag_sees_enough_anchors() -> None:
    """Asynchronous ranges of a cluster whose every tag reaches 3 anchors: no tag's own anchor ranges start
    a track (3-D needs 4), but the joint fixes of anchor and tag-tag ranges place every tag, and the
    smoother starts each track there and follows it with both."""
    rng = np.random.default_rng(5)
    k, duration = 4, 20.0
    start = rng.uniform([4.0, 4.0, 2.0], [16.0, 16.0, 6.0], (k, 3))

    def where(t: FloatArray, kk: int) -> FloatArray:
        return start[kk] + np.stack([0.1 * t, 0.05 * t, 0.0 * t], axis=-1)

    rows, inter = [], []
    for kk in range(k):
        for m in [(kk + j) % 8 for j in range(3)]:  # three anchors per tag
            t = np.cumsum(rng.uniform(0.08, 0.12, int(duration * 10)))
            r = np.linalg.norm(where(t, kk) - BOX[m], axis=1) + rng.normal(0.0, SIGMA_M, t.size)
            rows.append(pd.DataFrame({"t": t, "tag_id": 101 + kk, "anchor_id": m + 1, "range_m": r}))
        for other in range(kk + 1, k):
            t = np.cumsum(rng.uniform(0.08, 0.12, int(duration * 10)))
            q = np.linalg.norm(where(t, kk) - where(t, other), axis=1) + rng.normal(0.0, SIGMA_M, t.size)
            inter.append(pd.DataFrame({"t": t, "node_a": 101 + kk, "node_b": 101 + other, "range_m": q}))
    ranges = RangeTable.from_frame(pd.concat(rows))
    links = InterRangeTable.from_frame(pd.concat(inter))
    opts = SolveOptions(track="smoother", tag_bias=0.0, bias_sigma=(0.0, 0.0))
    run = solve_ranges(Anchors(np.arange(1, 9), BOX), ranges, links, opts)
    est = run.estimates[0]
    assert any("tracks started from joint fixes" in n for n in run.notes), run.notes
    after = est.times > 3.0
    truth = np.stack([where(est.times, kk) for kk in range(k)], axis=1)
    err = np.linalg.norm(est.positions - truth, axis=-1)[after]
    assert np.isfinite(err).mean() > 0.95 and float(np.sqrt(np.nanmean(err**2))) < 0.3
    assert (est.status[after] == 0).mean() > 0.8
