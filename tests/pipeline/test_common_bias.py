"""The range bias common to a tag's links: estimated where the anchors determine it, the prior elsewhere."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pandas as pd
import pytest

from quality_scene import BOX, loop
from uwbswarm.cli.main import main
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import COMMON_BIAS_MEAN_M, COMMON_BIAS_SIGMA_M, Estimates, Status
from uwbswarm.io.tables import Anchors, RangeTable, write_anchors
from uwbswarm.live.config import EstimatorConfig
from uwbswarm.pipeline import SolveOptions, solve_ranges
from uwbswarm.pipeline.quality import common_bias_prior
from uwbswarm.ranging.common_bias import fit_common_biases

#: The TIERS ground robot's 1 x 0.9 m plate: a bias there looks like a move away from it.
PLATE = np.array([[0, 0, 0.21], [1, 0, 0.21], [1, 0.9, 0.21], [0, 0.9, 0.21]], dtype=float)


def _residuals(
    anchors: np.ndarray, points: np.ndarray, bias: np.ndarray, noise: float, seed: int = 0
) -> tuple[np.ndarray, ...]:
    """Residuals about the true points of ranges to every anchor that read ``bias[tag]`` long."""
    rng = np.random.default_rng(seed)
    n, k = points.shape[:2]
    m = len(anchors)
    diff = points[:, :, None, :] - anchors  # (N, K, M, 3)
    u = diff / np.linalg.norm(diff, axis=-1, keepdims=True)
    tag = np.broadcast_to(np.arange(k)[None, :, None], (n, k, m))
    fix = np.broadcast_to((np.arange(n)[:, None] * k + np.arange(k))[:, :, None], (n, k, m))
    link = tag * m + np.arange(m)
    e = bias[tag] + rng.normal(0.0, noise, (n, k, m)) if noise else bias[tag].astype(float)
    return u.reshape(-1, 3), e.reshape(-1), fix.reshape(-1), tag.reshape(-1), link.reshape(-1)


def test_exact_residuals_give_each_tags_bias() -> None:
    points = np.stack(
        [loop(np.linspace(0, 20, 60)), loop(np.linspace(3, 23, 60)) + np.array([0, 0, 0.5])], axis=1
    )
    u, e, fix, tag, link = _residuals(BOX, points, np.array([0.31, -0.12]), 0.0)
    got = fit_common_biases(
        u, e, fix, tag, link, 2, sigma=0.1, prior_mean=0.0, prior_sigma=0.25, link_sigma=0.0
    )
    # The posterior: the data's estimate, pulled toward the prior mean 0 by the prior's share.
    np.testing.assert_allclose(got.bias, np.array([0.31, -0.12]) * got.data_share, atol=1e-9)
    assert (got.data_share > 0.99).all() and (got.sigma < 0.01).all()
    np.testing.assert_array_equal(got.n_ranges, [60 * 8, 60 * 8])
    # Each link's own part, spread 0.1 m: eight links cannot know the common part better than 0.1 / sqrt(8).
    spread = fit_common_biases(
        u, e, fix, tag, link, 2, sigma=0.1, prior_mean=0.0, prior_sigma=0.25, link_sigma=0.1
    )
    assert (spread.sigma > 0.1 / np.sqrt(8) * 0.99).all() and (spread.sigma < 0.04).all()


def test_links_that_disagree_widen_the_deviation() -> None:
    """Link parts of +-0.5 m (anchors misplaced): the links' scatter, not the prior 0.1 m, bounds the
    common part."""
    points = loop(np.linspace(0, 30, 200))[:, None, :]
    u, e, fix, tag, link = _residuals(BOX, points, np.array([0.2]), 0.02, seed=1)
    own = np.array([0.5, -0.5, 0.4, -0.4, 0.3, -0.3, 0.5, -0.5])
    e = e + own[link]
    got = fit_common_biases(
        u, e, fix, tag, link, 1, sigma=0.02, prior_mean=0.0, prior_sigma=0.25, link_sigma=0.1
    )
    assert got.sigma[0] > 0.12  # about std(own) / sqrt(8) = 0.15
    assert abs(got.bias[0] - 0.2) < 2.5 * got.sigma[0]


def test_rectangle_of_coplanar_anchors_says_nothing() -> None:
    """r1² + r3² = r2² + r4² for four coplanar anchors on a rectangle, wherever the tag: a common bias is
    not told from a move, however long the run."""
    plate = PLATE.copy()
    points = (loop(np.linspace(0, 60, 2000)) - loop(np.zeros(1))[0] + [0.5, 0.45, 1.2])[:, None, :]
    u, e, fix, tag, link = _residuals(plate, points, np.array([0.4]), 0.0)
    got = fit_common_biases(
        u, e, fix, tag, link, 1, sigma=0.1, prior_mean=0.0, prior_sigma=0.25, link_sigma=0.1
    )
    assert got.data_share[0] < 1e-9 and got.bias[0] == 0.0


def test_no_spare_range_leaves_the_prior() -> None:
    """Three ranges per fix: a move explains any bias, the ranges say nothing of it."""
    points = loop(np.linspace(0, 10, 30))[:, None, :]
    u, e, fix, tag, link = _residuals(BOX[:3], points, np.array([0.4]), 0.0)
    got = fit_common_biases(
        u, e, fix, tag, link, 1, sigma=0.1, prior_mean=0.05, prior_sigma=0.25, link_sigma=0.1
    )
    np.testing.assert_allclose(got.bias, [0.05], atol=1e-9)
    np.testing.assert_allclose(got.sigma, [0.25], rtol=1e-9)
    assert got.data_share[0] < 1e-9


def test_nlos_ranges_do_not_drag_the_bias() -> None:
    points = loop(np.linspace(0, 30, 200))[:, None, :]
    u, e, fix, tag, link = _residuals(BOX, points, np.array([0.2]), 0.05, seed=4)
    e[::11] += np.random.default_rng(5).uniform(0.5, 2.0, len(e[::11]))  # one range in 11 NLOS
    got = fit_common_biases(
        u, e, fix, tag, link, 1, sigma=0.05, prior_mean=0.0, prior_sigma=0.25, link_sigma=0.0
    )
    plain = np.nanmean(e)  # what an average would say
    assert abs(got.bias[0] - 0.2) < 0.03 < abs(plain - 0.2)


def test_bad_inputs_say_what_is_wrong() -> None:
    u = np.ones((4, 3)) / np.sqrt(3)
    z = np.zeros(4)
    kw = {"sigma": 0.1, "prior_mean": 0.0, "prior_sigma": 1.0, "link_sigma": 0.1}
    with pytest.raises(ConfigError, match="disagree"):
        fit_common_biases(u, np.zeros(3), z, z, z, 1, **kw)
    with pytest.raises(ConfigError, match="sigma must be positive and finite"):
        fit_common_biases(u, z, z, z, z, 1, **{**kw, "sigma": 0.0})
    with pytest.raises(ConfigError, match="link_sigma must be 0 or more"):
        fit_common_biases(u, z, z, z, z, 1, **{**kw, "link_sigma": -1.0})
    with pytest.raises(ConfigError, match="tag indices"):
        fit_common_biases(u, z, z, np.full(4, 3), z, 2, **kw)
    with pytest.raises(ConfigError, match="prior_mean must be one finite value or 2"):
        fit_common_biases(u, z, z, z, z, 2, **{**kw, "prior_mean": np.zeros(3)})
    with pytest.raises(ConfigError, match="link_sigma must be 0 or more and finite"):
        fit_common_biases(u, z, z, z, z, 1, **{**kw, "link_sigma": np.inf})
    with pytest.raises(ConfigError, match="link 0 has ranges of several tags"):
        fit_common_biases(u, z, z, np.array([0, 1, 0, 1]), z, 2, **kw)


def _flight(anchors: np.ndarray, bias: float, seed: int, centre: tuple[float, float, float]) -> pd.DataFrame:
    """One tag on a 2 m/s loop about ``centre``, every link at 20 Hz asynchronously, noise 0.1 m."""
    rng = np.random.default_rng(seed)
    rows = []
    for m in range(len(anchors)):
        t = rng.uniform(0, 0.05) + 0.05 * np.arange(400)
        p = loop(t) - loop(np.zeros(1))[0] * [1, 1, 0] + np.asarray(centre)
        r = np.linalg.norm(p - anchors[m], axis=1) + bias + rng.normal(0, 0.1, t.size)
        rows.append(pd.DataFrame({"t": t, "tag_id": 7, "anchor_id": m + 1, "range_m": r}))
    return pd.concat(rows, ignore_index=True)


@pytest.mark.parametrize("track", ["none", "smoother"])
def test_pipeline_removes_a_bias_the_anchors_determine(track: str) -> None:
    anchors = Anchors(np.arange(1, 9), BOX)
    table = RangeTable.from_frame(_flight(BOX, 0.35, 1, (6.0, 4.5, 0.0)))
    run = solve_ranges(anchors, table, options=SolveOptions(track=track))
    said = next(n for n in run.notes if "common to each tag's links" in n)
    assert "tag 7 +0.3" in said and "from the ranges" in said, said
    kept = solve_ranges(anchors, table, options=SolveOptions(track=track, tag_bias=0.0))
    assert not any("common to each" in n for n in kept.notes)

    def rmse(est: Estimates) -> float:
        e = est.positions[:, 0] - (loop(est.times) - loop(np.zeros(1))[0] * [1, 1, 0] + [6.0, 4.5, 0.0])
        return float(np.sqrt(np.nanmean(np.sum(e**2, axis=1))))

    assert rmse(run.estimates[0]) < 0.7 * rmse(kept.estimates[0])
    # The bias's own deviation (millimetres here), not the prior's 0.25 m, is in the covariance.
    ok = run.estimates[0].status[:, 0] == Status.OK
    assert np.median(run.estimates[0].covariance[ok, 0, 2, 2]) < np.median(
        kept.estimates[0].covariance[ok, 0, 2, 2]
    )


def test_a_bias_the_plate_cannot_see_keeps_the_prior() -> None:
    anchors = Anchors(np.arange(1, 5), PLATE)
    table = RangeTable.from_frame(_flight(PLATE, 0.35, 2, (0.5, 0.45, 1.2)))
    run = solve_ranges(anchors, table, options=SolveOptions(track="none"))
    said = next(n for n in run.notes if "common to each tag's links" in n)
    assert "do not determine it, so the prior +0.2 +- 0.25 m taken off their ranges" in said, said
    stated = solve_ranges(anchors, table, options=SolveOptions(track="none", tag_bias=0.35))
    assert not any("common to each" in n for n in stated.notes)
    # The prior's mean is what stands (the ranges give it a share of a few thousandths): about the same
    # fixes as the mean stated, nearer than no bias at all.
    at_mean = solve_ranges(anchors, table, options=SolveOptions(track="none", tag_bias=COMMON_BIAS_MEAN_M))
    gap = np.abs(run.estimates[0].positions - at_mean.estimates[0].positions)
    assert np.nanmedian(gap) < 0.01
    none = solve_ranges(anchors, table, options=SolveOptions(track="none", tag_bias=0.0))

    def rmse(est: Estimates) -> float:
        e = est.positions[:, 0] - (loop(est.times) - loop(np.zeros(1))[0] * [1, 1, 0] + [0.5, 0.45, 1.2])
        return float(np.sqrt(np.nanmean(np.sum(e[:, :2] ** 2, axis=1))))

    assert rmse(run.estimates[0]) < rmse(none.estimates[0])


def test_calibrated_ranges_keep_no_prior_mean() -> None:
    """Once a bias table or --bias-sigma LINK,0 says the radios are calibrated, nothing is taken off."""
    opts = SolveOptions(track="none")
    assert common_bias_prior(opts) == (COMMON_BIAS_MEAN_M, COMMON_BIAS_SIGMA_M)
    assert common_bias_prior(dataclasses.replace(opts, bias_sigma=(0.1, 0.0))) == (0.0, 0.0)
    anchors = Anchors(np.arange(1, 5), PLATE)
    table = RangeTable.from_frame(_flight(PLATE, 0.0, 4, (0.5, 0.45, 1.2)))
    run = solve_ranges(anchors, table, options=SolveOptions(track="none", bias_sigma=(0.1, 0.0)))
    stated = solve_ranges(anchors, table, options=SolveOptions(track="none", tag_bias=0.0))
    assert not any("common to each" in n for n in run.notes)
    np.testing.assert_allclose(run.estimates[0].positions, stated.estimates[0].positions, atol=1e-9)


def test_a_stated_prior_mean_is_what_the_plate_keeps(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    """--bias-mean moves the prior an undetermined bias keeps (and says so); with a stated bias or no
    common deviation nothing is estimated, so a mean there is an error, not ignored."""
    opts = SolveOptions(track="none", bias_mean=0.4)
    assert common_bias_prior(opts) == (0.4, COMMON_BIAS_SIGMA_M)
    with pytest.raises(ConfigError, match="common --bias-sigma of 0"):
        dataclasses.replace(opts, bias_sigma=(0.1, 0.0))
    with pytest.raises(ConfigError, match="--bias-mean with --tag-bias"):
        dataclasses.replace(opts, tag_bias=0.3)
    anchors = Anchors(np.arange(1, 5), PLATE)
    frame = _flight(PLATE, 0.4, 5, (0.5, 0.45, 1.2))
    table = RangeTable.from_frame(frame)
    run = solve_ranges(anchors, table, options=opts)
    said = next(n for n in run.notes if "common to each tag's links" in n)
    assert "the prior +0.4 +- 0.25 m taken off" in said, said
    at_mean = solve_ranges(anchors, table, options=SolveOptions(track="none", tag_bias=0.4))
    assert np.nanmedian(np.abs(run.estimates[0].positions - at_mean.estimates[0].positions)) < 0.01
    write_anchors(anchors, tmp_path / "anchors.csv")
    frame.to_csv(tmp_path / "ranges.csv", index=False)
    base = ["solve", "--anchors", str(tmp_path / "anchors.csv"), "--ranges", str(tmp_path / "ranges.csv")]
    assert main([*base, "--bias-mean", "0.4", "-o", str(tmp_path / "a.csv")]) == 0
    assert "the prior +0.4 +- 0.25 m taken off" in capsys.readouterr().out
    assert main([*base, "--bias-mean", "inf", "-o", str(tmp_path / "b.csv")]) == 1
    assert "--bias-mean must be a finite bias within ±3 m" in capsys.readouterr().err
    # A slip of sign or unit: over these coplanar anchors the ranges could not contradict it.
    assert main([*base, "--tag-bias", "-5", "-o", str(tmp_path / "b.csv")]) == 1
    assert "--tag-bias must be a finite bias within ±3 m" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="--tag-bias must be a finite bias"):
        EstimatorConfig(tag_bias=-5.0)
    assert main([*base, "--bias-mean", "0.4", "--tag-bias", "0.3", "-o", str(tmp_path / "b.csv")]) == 1
    assert "--bias-mean with --tag-bias" in capsys.readouterr().err
    assert not (tmp_path / "b.csv").exists()


def test_cli_states_the_bias(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:  # type: ignore[no-untyped-def]
    anchors = write_anchors(Anchors(np.arange(1, 9), BOX), tmp_path / "anchors.csv")
    ranges = tmp_path / "ranges.csv"
    _flight(BOX, 0.3, 3, (6.0, 4.5, 0.0)).to_csv(ranges, index=False)
    base = ["solve", "--anchors", str(anchors), "--ranges", str(ranges)]
    assert main([*base, "-o", str(tmp_path / "a.csv")]) == 0
    assert "common to each tag's links, estimated" in capsys.readouterr().out
    assert main([*base, "--tag-bias", "0.3", "-o", str(tmp_path / "b.csv")]) == 0
    said = capsys.readouterr().out
    assert "common to each" not in said and "0.3 m taken off every anchor range (--tag-bias)" in said
    a, b = pd.read_csv(tmp_path / "a.csv"), pd.read_csv(tmp_path / "b.csv")
    assert np.nanmax(np.abs(a[["x", "y", "z"]].to_numpy() - b[["x", "y", "z"]].to_numpy())) < 0.05
    assert main([*base, "--tag-bias", "nan", "-o", str(tmp_path / "c.csv")]) == 1
    assert "--tag-bias must be a finite bias" in capsys.readouterr().err
    assert not (tmp_path / "c.csv").exists()


def test_delays_of_known_geometry_are_not_taken_off_twice() -> None:
    """Anchor-anchor ranges would have the smoother calibrate node delays: once the common bias (tag delay
    plus the anchors' mean) is taken off, that calibration would take the anchors' delays off again."""
    from uwbswarm.io.tables import InterRangeTable

    rng = np.random.default_rng(0)
    delays = 0.15 + rng.normal(0, 0.02, 8)
    rows = []
    for m in range(8):
        t = np.sort(rng.uniform(0, 40, 800))
        r = np.linalg.norm(loop(t) - BOX[m], axis=1) + 0.1 + delays[m] + rng.normal(0, 0.05, t.size)
        rows.append(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
    pairs = []
    for a in range(8):
        for b in range(a + 1, 8):
            t = np.sort(rng.uniform(0, 40, 20))
            r = np.linalg.norm(BOX[a] - BOX[b]) + delays[a] + delays[b] + rng.normal(0, 0.05, t.size)
            pairs.append(pd.DataFrame({"t": t, "node_a": a + 1, "node_b": b + 1, "range_m": r}))
    run = solve_ranges(
        Anchors(np.arange(1, 9), BOX),
        RangeTable.from_frame(pd.concat(rows, ignore_index=True)),
        InterRangeTable.from_frame(pd.concat(pairs, ignore_index=True)),
        options=SolveOptions(track="smoother"),
    )
    assert any("node delays not calibrated" in n for n in run.notes)
    est = run.estimates[0]
    err = est.positions[:, 0] - loop(est.times)
    assert np.sqrt(np.nanmean(np.sum(err**2, axis=1))) < 0.1


def _channel_biases(note: str) -> dict[int, float]:
    """The bias per channel that a solve's note gives (m)."""
    return {int(c): float(b) for c, b in re.findall(r"ch(\d+) ([+-][0-9.]+) \+-", note)}


def _two_channels(seed: int) -> RangeTable:
    """Tag 1 on the loop, 8 anchors at 20 Hz on channel 2 (ranges +0.1 m long) and channel 3 (+0.4 m)."""
    rng = np.random.default_rng(seed)
    rows = []
    for channel, bias in ((2, 0.1), (3, 0.4)):
        for m in range(8):
            t = rng.uniform(0, 0.05) + 0.05 * np.arange(300)
            r = np.linalg.norm(loop(t) - BOX[m], axis=1) + bias + rng.normal(0, 0.1, t.size)
            rows.append(
                pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "channel": channel, "range_m": r})
            )
    table = RangeTable.from_frame(pd.concat(rows, ignore_index=True))
    return table


def test_each_channel_has_its_own_bias() -> None:
    table = _two_channels(6)
    run = solve_ranges(Anchors(np.arange(1, 9), BOX), table, options=SolveOptions(channels="each"))
    said = next(n for n in run.notes if "common to each tag's links" in n)
    found = _channel_biases(said)
    assert found.keys() == {2, 3} and abs(found[2] - 0.1) < 0.08 and abs(found[3] - 0.4) < 0.08, said


def test_a_range_no_longer_than_the_stated_bias_is_not_used_and_counted_as_such() -> None:
    frame = _flight(BOX, 0.0, 4, (6.0, 4.5, 0.0))
    frame.loc[frame.index[:5], "range_m"] = 0.17
    frame.loc[frame.index[5:7], "range_m"] = np.nan
    run = solve_ranges(
        Anchors(np.arange(1, 9), BOX), RangeTable.from_frame(frame), options=SolveOptions(tag_bias=0.5)
    )
    assert run.counts["ranges at or below 0 m once --tag-bias 0.5 m is taken off (not used)"] == 5
    assert run.counts["invalid ranges (NaN, inf, <= 0; not used)"] == 2  # as read


def test_known_height_solves_see_the_bias_too() -> None:
    """With the height known (``height``) the fixes are 2-D: the horizontal parts of the directions decide.
    The loop climbs and sinks 0.5 m about the height given, which the bias fit must not take for a bias."""
    frame = _flight(BOX, 0.3, 7, (6.0, 4.5, 0.0))
    height = float(loop(np.zeros(1))[0, 2])
    run = solve_ranges(
        Anchors(np.arange(1, 9), BOX), RangeTable.from_frame(frame), options=SolveOptions(height=height)
    )
    said = next(n for n in run.notes if "common to each tag's links" in n)
    assert "tag 7 +0.3" in said, said


def test_fused_channels_have_their_own_biases_too() -> None:
    table = _two_channels(9)
    fused = solve_ranges(Anchors(np.arange(1, 9), BOX), table)  # channels fused (the default)
    said = next(n for n in fused.notes if "common to each tag's links" in n)
    found = _channel_biases(said)
    assert found.keys() == {2, 3} and abs(found[2] - 0.1) < 0.08 and abs(found[3] - 0.4) < 0.08, said
    est = fused.estimates[0]
    e = est.positions[:, 0] - loop(est.times)
    assert np.sqrt(np.nanmean(np.sum(e**2, axis=1))) < 0.35


def test_delays_of_known_geometry_stand_where_the_bias_is_not_determined() -> None:
    """Over the plate, the smoother with anchor-anchor ranges calibrates node delays: the prior's mean is
    not taken off on top of them."""
    from uwbswarm.io.tables import InterRangeTable

    rng = np.random.default_rng(1)
    pairs = []
    for a in range(4):
        for b in range(a + 1, 4):
            t = np.sort(rng.uniform(0, 20, 20))
            r = np.linalg.norm(PLATE[a] - PLATE[b]) + 0.3 + rng.normal(0, 0.05, t.size)
            pairs.append(pd.DataFrame({"t": t, "node_a": a + 1, "node_b": b + 1, "range_m": r}))
    anchors = Anchors(np.arange(1, 5), PLATE)
    table = RangeTable.from_frame(_flight(PLATE, 0.3, 5, (0.5, 0.45, 1.2)))
    inter = InterRangeTable.from_frame(pd.concat(pairs, ignore_index=True))
    run = solve_ranges(anchors, table, inter, options=SolveOptions(track="smoother"))
    assert any("delay calibration measures the delays" in n for n in run.notes), run.notes
    assert not any("taken off their ranges" in n or "not calibrated" in n for n in run.notes)


def test_a_unit_trusted_only_in_the_first_round_keeps_what_it_took_off(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The second round's fit is about what the first took off: falling under the threshold there keeps the
    first round's amount, plus the second's fit and the prior's share of its mean."""
    from uwbswarm.pipeline import quality
    from uwbswarm.ranging.common_bias import CommonBiases

    answers = iter([(0.24, 0.8), (0.01, 0.7)])

    def fake(*args, **kwargs):  # type: ignore[no-untyped-def]
        b, share = next(answers)
        return CommonBiases(np.array([b]), np.array([0.1]), np.array([share]), np.array([10]))

    monkeypatch.setattr(quality, "tag_biases", fake)
    table = RangeTable.from_frame(_flight(BOX, 0.0, 6, (6.0, 4.5, 0.0)))
    from uwbswarm.pipeline.inputs import group_ranges

    opts = SolveOptions(track="none")
    anchors = Anchors(np.arange(1, 9), BOX)
    g, tags = group_ranges(table.frame, None, anchors, "t", opts, None)
    shifted, sd, _, changed = quality.common_biases(
        g, [], lambda group, scale: [], tags, BOX, 0.1, opts, prior_mean=0.2
    )
    assert changed and sd is None
    np.testing.assert_allclose(g.r - shifted.r, 0.24 + 0.01 + 0.3 * 0.2, atol=1e-12)
