"""evaluate_fixes on asynchronous estimates and truth: matching, alignment, coverage, status, bad input."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from uwbswarm.analysis.evaluate import CHI2_95, evaluate_fixes, evaluation_text, metrics_table
from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io.tables import TruthTable

ATOL_M = 1e-9
ATOL_ABS_TIME_M = 1e-6  # float64 times near 1.6e9 s resolve ~2.4e-7 s
T0 = 1.6e9  # absolute bag receive times
VELOCITY = np.array([0.8, -0.4, 0.1])  # m/s
# Coverage of n seeded samples: the binomial standard error at 0.95 is sqrt(0.95 * 0.05 / n).
N_COVERAGE = 4000
COVERAGE_TOL = 4.0 * np.sqrt(0.95 * 0.05 / N_COVERAGE)


def _line(t: np.ndarray, tag: int) -> np.ndarray:
    """Tag ``tag`` flies a straight line: p(t) = (tag, 0, 1) + v (t - T0)."""
    return np.array([float(tag), 0.0, 1.0]) + (t - T0)[:, None] * VELOCITY


def _truth(tags: tuple[int, ...] = (1, 2), rate_hz: float = 100.0, span_s: float = 10.0) -> TruthTable:
    t = T0 + np.arange(0.0, span_s, 1.0 / rate_hz)
    parts = []
    for tag in tags:
        p = _line(t, tag)
        parts.append(pd.DataFrame({"t": t, "tag_id": tag, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}))
    return TruthTable.from_frame(pd.concat(parts, ignore_index=True))


def _estimates(t: np.ndarray, tags: tuple[int, ...] = (1, 2), shift_s: float = 0.0) -> pd.DataFrame:
    """Exact estimates at times ``t``, written with a clock ``shift_s`` behind the truth's."""
    parts = []
    for tag in tags:
        p = _line(t, tag)
        parts.append(
            pd.DataFrame({"t": t - shift_s, "tag_id": tag, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2]})
        )
    return pd.concat(parts, ignore_index=True)


def test_interpolated_truth_is_exact_on_a_linear_trajectory() -> None:
    rng = np.random.default_rng(11)
    t = T0 + np.sort(rng.uniform(0.5, 9.5, 200))  # 20 Hz-ish, never on a truth sample
    ev = evaluate_fixes(_estimates(t), _truth())
    assert ev.time_column == "t"
    assert ev.overlap.n_matched == 400 and ev.overlap.n_outside_span == 0 and ev.overlap.n_in_gap == 0
    assert ev.overlap.t_max_diff_default
    assert ev.overlap.truth_interval == pytest.approx(0.01, rel=1e-5)
    assert ev.overlap.t_max_diff == pytest.approx(0.025, rel=1e-5)
    assert ev.groups[0].metrics.e3d.max == pytest.approx(0.0, abs=ATOL_ABS_TIME_M)
    assert [dict(g.key) for g in ev.tags] == [{"tag_id": 1}, {"tag_id": 2}]


def test_t_offset_recovers_a_clock_shift() -> None:
    t = T0 + np.arange(1.0, 9.0, 0.1)
    est = _estimates(t, shift_s=0.37)  # the estimator's clock runs 0.37 s behind
    off = evaluate_fixes(est, _truth())
    err = float(np.linalg.norm(VELOCITY) * 0.37)
    assert off.groups[0].metrics.e3d.mean == pytest.approx(err, rel=1e-4)
    on = evaluate_fixes(est, _truth(), t_offset=0.37)
    assert on.groups[0].metrics.e3d.max == pytest.approx(0.0, abs=ATOL_ABS_TIME_M)
    assert on.overlap.t_offset == 0.37
    # The offset that minimises the error is the shift.
    grid = np.arange(0.30, 0.45, 0.01)
    means = [evaluate_fixes(est, _truth(), t_offset=o).groups[0].metrics.e3d.mean for o in grid]
    assert grid[int(np.argmin(means))] == pytest.approx(0.37)


def test_gaps_span_and_tags_without_truth_are_counted_not_scored() -> None:
    truth = _truth()
    f = truth.frame
    # A 1 s motion-capture outage on tag 1 only.
    f = f[~((f["tag_id"] == 1) & (f["t"] > T0 + 4.0) & (f["t"] < T0 + 5.0))]
    t = T0 + np.arange(-1.0, 11.0, 0.1) + 0.003  # starts before and ends after the truth
    est = _estimates(t, tags=(1, 2, 3))
    ev = evaluate_fixes(est, TruthTable.from_frame(f))
    ov = ev.overlap
    n = len(t)
    outside = int(((t < T0) | (t > T0 + 9.99)).sum())
    gap = int(((t > T0 + 4.0) & (t < T0 + 5.0)).sum())  # 4.003 s is near 4.00 but 1 s from 5.00
    assert ov.n_estimates == 3 * n
    assert ov.n_outside_span == 2 * outside
    assert ov.n_in_gap == gap
    assert ov.n_without_truth == n and ov.without_truth == ("tag_id=3",)
    assert ov.n_matched == 2 * (n - outside) - gap
    assert ev.groups[0].metrics.e3d.count == ov.n_matched
    assert ev.groups[0].metrics.e3d.max == pytest.approx(0.0, abs=ATOL_ABS_TIME_M)
    # Both neighbours must be near: 0.6 s matches only the middle of the 1 s outage, 1 s bridges it.
    assert evaluate_fixes(est, TruthTable.from_frame(f), t_max_diff=0.6).overlap.n_in_gap == gap - 2
    assert evaluate_fixes(est, TruthTable.from_frame(f), t_max_diff=1.0).overlap.n_in_gap == 0
    text = "\n".join(ov.lines())
    assert f"in truth gaps {gap}," in text
    assert "default 2.5 x median truth interval" in text


def test_nan_coordinates_are_missing_fixes() -> None:
    t = T0 + np.arange(1.0, 3.0, 0.1)
    est = _estimates(t)
    est.loc[[0, 5], ["x", "y", "z"]] = np.nan
    ev = evaluate_fixes(est, _truth())
    assert ev.overlap.n_no_estimate == 2
    m = ev.groups[0].metrics
    assert m.e3d.n_missing == 2 and m.e3d.count == len(est) - 2
    assert m.authors.rmse == pytest.approx(0.0, abs=ATOL_ABS_TIME_M)


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_translation_alignment_is_fitted_per_tag() -> None:
    t = T0 + np.arange(0.5, 9.5, 0.05)
    truth = _truth()
    est = _estimates(t)
    # Tag 1 in a frame turned 0.2 rad about z and shifted; tag 2 only shifted. Truth = R est + d.
    r = _rotation_z(0.2)
    d = {1: np.array([0.5, -1.0, 0.2]), 2: np.array([-0.3, 0.0, 0.1])}
    for tag, rr in ((1, r), (2, np.eye(3))):
        sel = est["tag_id"] == tag
        p = est.loc[sel, ["x", "y", "z"]].to_numpy()
        est.loc[sel, ["x", "y", "z"]] = (p - d[tag]) @ rr  # the inverse motion: R^T (p - d)
    assert evaluate_fixes(est, truth).groups[0].metrics.e3d.mean > 0.1
    ev = evaluate_fixes(est, truth, align="translation")
    assert ev.tags[1].metrics.e3d.max == pytest.approx(0.0, abs=ATOL_ABS_TIME_M)  # tag 2: a shift only
    assert ev.tags[0].metrics.e3d.max > 0.01  # tag 1 is also turned: a translation cannot undo that
    np.testing.assert_allclose(ev.alignments[1].alignment.translation, d[2], atol=ATOL_ABS_TIME_M)


def _curved(t: np.ndarray, tag: int) -> np.ndarray:
    s = t - T0
    return np.c_[np.cos(s) + tag, np.sin(s), 1.0 + 0.1 * s]


def test_se3_alignment_recovers_rotation_and_translation() -> None:
    t_truth = T0 + np.arange(0.0, 10.0, 0.001)  # 1 kHz so linear interpolation is exact to ~1e-7 m
    rows = []
    for tag in (1, 2):
        p = _curved(t_truth, tag)
        rows.append(pd.DataFrame({"t": t_truth, "tag_id": tag, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}))
    truth = TruthTable.from_frame(pd.concat(rows, ignore_index=True))
    t = T0 + np.arange(0.5, 9.5, 0.05)
    r, d = _rotation_z(0.2), np.array([0.5, -1.0, 0.2])
    est = []
    for tag in (1, 2):
        q = (_curved(t, tag) - d) @ r  # estimates in a frame such that truth = R est + d
        est.append(pd.DataFrame({"t": t, "tag_id": tag, "x": q[:, 0], "y": q[:, 1], "z": q[:, 2]}))
    fixes = pd.concat(est, ignore_index=True)
    assert evaluate_fixes(fixes, truth).groups[0].metrics.e3d.mean > 0.3
    ev = evaluate_fixes(fixes, truth, align="se3")
    assert ev.groups[0].metrics.e3d.max < 1e-6
    assert [a.label for a in ev.alignments] == ["tag_id=1", "tag_id=2"]
    for a in ev.alignments:
        np.testing.assert_allclose(a.alignment.rotation, r, atol=1e-7)
        np.testing.assert_allclose(a.alignment.translation, d, atol=1e-6)
        assert a.alignment.angle == pytest.approx(0.2, abs=1e-7)
    assert "rotation 0.20000 rad" in evaluation_text(ev)


def _gaussian_run(scale: float, planar: bool = False) -> pd.DataFrame:
    """Epoch-keyed estimates, errors drawn from a known correlated covariance, reported times ``scale``."""
    rng = np.random.default_rng(2024)
    a = np.array([[0.10, 0.0, 0.0], [0.06, 0.08, 0.0], [0.02, -0.03, 0.15]])
    cov = a @ a.T
    if planar:
        cov[2, :] = cov[:, 2] = 0.0
    e = rng.multivariate_normal(np.zeros(3), cov, N_COVERAGE)
    rep = cov * scale
    return pd.DataFrame(
        {
            "epoch": np.arange(N_COVERAGE),
            "tag_id": 1,
            "x": e[:, 0],
            "y": e[:, 1],
            "z": 1.0 + e[:, 2],
            "sigma_x": np.sqrt(rep[0, 0]),
            "sigma_y": np.sqrt(rep[1, 1]),
            "sigma_z": np.sqrt(rep[2, 2]),
            "cov_xy": rep[0, 1],
            "cov_xz": rep[0, 2],
            "cov_yz": rep[1, 2],
        }
    )


def _origin_truth(n: int) -> TruthTable:
    return TruthTable.from_frame(
        pd.DataFrame({"epoch": np.arange(n), "tag_id": 1, "x": 0.0, "y": 0.0, "z": 1.0})
    )


@pytest.mark.parametrize("planar", [False, True])
def test_coverage_is_95_percent_with_the_right_covariance(planar: bool) -> None:
    ev = evaluate_fixes(_gaussian_run(1.0, planar), _origin_truth(N_COVERAGE))
    cov = ev.groups[0].coverage
    assert cov is not None and cov.correlated and cov.count == N_COVERAGE
    assert ev.coverage_dims == cov.dims == (2 if planar else 3)
    assert cov.threshold == CHI2_95[cov.dims]
    assert cov.share == pytest.approx(0.95, abs=COVERAGE_TOL)


def test_coverage_collapses_with_a_covariance_ten_times_too_small() -> None:
    ev = evaluate_fixes(_gaussian_run(0.1), _origin_truth(N_COVERAGE))
    cov = ev.groups[0].coverage
    assert cov is not None
    # d^2 is 10 chi2(3) draws: P(chi2(3) <= 0.7815) = 0.146.
    assert cov.share == pytest.approx(0.146, abs=COVERAGE_TOL)
    assert cov.share < 0.5


def test_coverage_without_cov_columns_says_it_ignored_correlations() -> None:
    fixes = _gaussian_run(1.0).drop(columns=["cov_xy", "cov_xz", "cov_yz"])
    ev = evaluate_fixes(fixes, _origin_truth(N_COVERAGE))
    assert ev.groups[0].coverage is not None and not ev.groups[0].coverage.correlated
    assert "correlations taken as 0" in evaluation_text(ev)
    with pytest.raises(DatasetError, match=r"has column\(s\) \['cov_xy'\] but not \['cov_xz', 'cov_yz'\]"):
        evaluate_fixes(fixes.assign(cov_xy=0.0), _origin_truth(N_COVERAGE))


def test_metrics_per_status_show_what_the_flags_mean() -> None:
    t = T0 + np.arange(1.0, 9.0, 0.1)
    est = _estimates(t)
    est["status"] = "OK"
    est.loc[est.index[::10], "status"] = "GATED"
    est.loc[est.index[5::10], "status"] = "PREDICTED"
    est.loc[est["status"] == "GATED", "x"] += 1.0
    est.loc[est["status"] == "PREDICTED", "x"] += 0.5
    est.loc[est.index[7], ["x", "y", "z", "status"]] = [np.nan, np.nan, np.nan, "TOO_FEW_RANGES"]
    ev = evaluate_fixes(est, _truth())
    by = {dict(g.key)["status"]: g.metrics for g in ev.statuses}
    assert list(by) == ["OK", "not OK", "GATED", "PREDICTED", "TOO_FEW_RANGES"]
    assert by["OK"].e3d.max == pytest.approx(0.0, abs=ATOL_ABS_TIME_M)
    assert by["GATED"].e3d.mean == pytest.approx(1.0, abs=ATOL_ABS_TIME_M)
    assert by["PREDICTED"].e3d.mean == pytest.approx(0.5, abs=ATOL_ABS_TIME_M)
    assert by["TOO_FEW_RANGES"].e3d.count == 0 and by["TOO_FEW_RANGES"].e3d.n_missing == 1
    assert by["not OK"].e3d.count == by["GATED"].e3d.count + by["PREDICTED"].e3d.count
    table = metrics_table(ev, ("3d",), by="status")
    assert table.columns[0] == "status" and len(table.rows) == 5


def test_unknown_statuses_negative_sigmas_and_no_rows_are_errors_naming_them() -> None:
    t = T0 + np.arange(1.0, 9.0, 0.1)
    est = _estimates(t).assign(status="OK", sigma_x=0.1, sigma_y=0.1, sigma_z=0.1)
    evaluate_fixes(est.assign(status="ok"), _truth())  # any case
    with pytest.raises(DatasetError, match=r"^f.csv: status 'GOOD' is not one of OK, "):
        evaluate_fixes(est.assign(status="GOOD"), _truth(), source="f.csv")
    bad = est.copy()
    bad.loc[bad.index[3:], "sigma_y"] = -1.0
    with pytest.raises(DatasetError, match=r"f.csv: sigma_y -1 at row 3 \(and \d+ more\) is negative"):
        evaluate_fixes(bad, _truth(), source="f.csv")
    with pytest.raises(DatasetError, match=r"f.csv: no estimates \(the table holds no rows\)"):
        evaluate_fixes(est.iloc[:0], _truth(), source="f.csv")


def test_unsorted_estimates_give_the_same_figures() -> None:
    t = T0 + np.arange(1.0, 9.0, 0.1)
    est = _estimates(t)
    est["x"] += np.random.default_rng(1).normal(0.0, 0.1, len(est))
    a = evaluate_fixes(est, _truth())
    b = evaluate_fixes(est.sample(frac=1.0, random_state=3), _truth())
    assert a.groups[0].metrics.e3d == b.groups[0].metrics.e3d


def test_bad_input_is_one_precise_error() -> None:
    t = T0 + np.arange(1.0, 3.0, 0.1)
    est = _estimates(t)
    with pytest.raises(
        DatasetError, match=r"est.csv: 2 rows share their \(t, tag_id\), e.g. t=1600000001.5 tag_id=1"
    ):
        evaluate_fixes(pd.concat([est, est.iloc[[5]]]), _truth(), source="est.csv")
    one = _truth().frame
    one = one[(one["tag_id"] == 1) | (one.index == one.index[-1])]
    with pytest.raises(
        DatasetError, match=r"truth.csv: tag_id=2 has 1 sample in column 't' \(t=1600000009.99\)"
    ):
        evaluate_fixes(est, TruthTable.from_frame(one), truth_source="truth.csv")
    with pytest.raises(
        DatasetError, match=r"est.csv: none of the 40 estimates overlaps truth.csv in column 't'"
    ):
        evaluate_fixes(est, _truth(), t_offset=100.0, source="est.csv", truth_source="truth.csv")
    other = TruthTable.from_frame(_truth().frame.query("tag_id == 1").assign(tag_id=9))
    with pytest.raises(
        DatasetError, match=r"est.csv: no tag of the estimates has truth in truth.csv: .* the truth tag_id=9$"
    ):
        evaluate_fixes(est, other, source="est.csv", truth_source="truth.csv")
    epochs = TruthTable.from_frame(pd.DataFrame({"epoch": [1, 2], "tag_id": 1, "x": 0.0, "y": 0.0, "z": 0.0}))
    with pytest.raises(DatasetError, match=r"est\.csv is keyed by 't' but truth\.csv by 'epoch'"):
        evaluate_fixes(est, epochs, source="est.csv", truth_source="truth.csv")
    with pytest.raises(ConfigError, match="t_offset and t_max_diff apply to 't' keys"):
        evaluate_fixes(est.rename(columns={"t": "epoch"}).assign(epoch=1), epochs, t_offset=0.5)
    with pytest.raises(ConfigError, match=r"t_max_diff \(--t-max-diff\) is -1\.0 s"):
        evaluate_fixes(est, _truth(), t_max_diff=-1.0)


def test_a_tag_whose_alignment_cannot_be_fitted_is_named() -> None:
    t = T0 + np.arange(1.0, 3.0, 0.1)
    with pytest.raises(
        DatasetError, match=r"est.csv: tag_id=1: se3 alignment: the 20 matched estimates are collinear"
    ):
        evaluate_fixes(_estimates(t), _truth(), align="se3", source="est.csv")


def test_epoch_keys_give_a_row_to_a_tag_a_group_never_fixed() -> None:
    truth = TruthTable.from_frame(
        pd.DataFrame({"epoch": [1, 1, 2, 2], "tag_id": [1, 2, 1, 2], "x": 0.0, "y": 0.0, "z": 0.0})
    )
    fixes = pd.DataFrame(
        {"epoch": [1, 2, 1, 2, 1], "tag_id": [1, 1, 2, 2, 1], "method": ["a"] * 4 + ["b"], "x": 1.0, "y": 0.0}
    ).assign(z=0.0)
    ev = evaluate_fixes(fixes, truth)
    assert [dict(g.key) for g in ev.tags] == [
        {"method": "a", "tag_id": 1},
        {"method": "a", "tag_id": 2},
        {"method": "b", "tag_id": 1},
        {"method": "b", "tag_id": 2},
    ]
    b1, b2 = ev.tags[2].metrics.e3d, ev.tags[3].metrics.e3d
    assert (b1.count, b1.n_missing, b2.count, b2.n_missing) == (1, 1, 0, 2)
    assert ev.groups[1].metrics.e3d.n_missing == b1.n_missing + b2.n_missing


def test_two_runs_ask_for_group_by_and_untested_covariances_are_said() -> None:
    t = T0 + np.arange(1.0, 9.0, 0.1)
    est = _estimates(t).assign(sigma_x=0.1, sigma_y=0.1, sigma_z=0.1)
    both = pd.concat([est.assign(run="a"), est.assign(run="b")], ignore_index=True)
    with pytest.raises(DatasetError, match="--group-by run evaluates each run"):
        evaluate_fixes(both, _truth())
    est.loc[est.index[:3], "sigma_x"] = np.nan
    text = evaluation_text(evaluate_fixes(est, _truth()))
    assert "3 estimates with a position but an empty or singular covariance are not tested" in text


def test_grouped_by_status_no_group_counts_the_others_fixes_as_missing() -> None:
    """Epoch-keyed fixes grouped by a column of the fixes (status): a truth point no fix reached belongs
    to no status, and each group counted the other status's fixes as its missing ones."""
    truth = TruthTable.from_frame(
        pd.DataFrame(
            {
                "epoch": np.repeat(np.arange(1, 11), 2),
                "tag_id": np.tile([1, 2], 10),
                "x": 1.0,
                "y": 2.0,
                "z": 3.0,
            }
        )
    )
    fixes = truth.frame.assign(x=1.1, status=np.where(np.arange(20) % 4 == 0, "INCONSISTENT", "OK"))
    ev = evaluate_fixes(fixes, truth, group_by=["status"])
    counts = {g.key: (g.metrics.e3d.count, g.metrics.e3d.n_missing) for g in ev.groups}
    assert counts == {(("status", "INCONSISTENT"),): (5, 0), (("status", "OK"),): (15, 0)}


def test_se3_on_a_nearly_straight_track_says_the_rotation_is_weak() -> None:
    t = T0 + np.arange(1.0, 9.0, 0.1)
    s = t - T0
    truth = TruthTable.from_frame(
        pd.DataFrame({"t": t, "tag_id": 1, "x": 2.0 * s, "y": 0.02 * np.sin(s), "z": 1.0})
    )
    rng = np.random.default_rng(4)
    noise = rng.normal(0.0, 0.1, (len(t), 2))
    est = truth.frame.assign(y=truth.frame["y"] + noise[:, 0], z=truth.frame["z"] + noise[:, 1])
    ev = evaluate_fixes(est, truth, align="se3")
    assert ev.alignments[0].alignment.weak
    assert "the rotation about it is weakly determined" in " ".join(evaluation_text(ev).split())
    circle = pd.DataFrame({"t": t, "tag_id": 1, "x": np.cos(s), "y": np.sin(s), "z": 1.0 + 0.1 * s})
    curved = evaluate_fixes(circle, TruthTable.from_frame(circle), align="se3")
    assert not curved.alignments[0].alignment.weak


@pytest.mark.parametrize("key", ["t", "epoch"])
def test_a_truth_without_times_is_each_tags_place_at_rest(key: str) -> None:
    """One place per tag, no time column (a network's mean mocap positions): the truth of every estimate of
    its tag, whatever the key; a tag with two places is an error naming it."""
    rng = np.random.default_rng(2)
    times = T0 + np.arange(20) * 0.1 if key == "t" else np.arange(20)
    place = {1: np.array([1.0, 2.0, 0.1]), 2: np.array([4.0, -1.0, 0.2])}
    rows = [
        {key: k, "tag_id": tag, **dict(zip("xyz", place[tag] + rng.normal(0.0, 0.05, 3), strict=True))}
        for k in times
        for tag in (1, 2)
    ]
    fixes = pd.DataFrame(rows)
    truth = TruthTable.from_frame(
        pd.DataFrame([{"tag_id": t, **dict(zip("xyz", p, strict=True))} for t, p in place.items()])
    )
    ev = evaluate_fixes(fixes, truth)
    assert ev.overlap.n_matched == 40
    assert ev.groups[0].metrics.e3d.rmse == pytest.approx(0.05 * np.sqrt(3), rel=0.35)
    one = fixes[fixes["tag_id"] == 1].iloc[:1]  # a tag estimated once (t keys need two truth samples)
    assert evaluate_fixes(one, truth).overlap.n_matched == 1
    twice = pd.concat([truth.frame, truth.frame.iloc[:1]], ignore_index=True)
    with pytest.raises(DatasetError, match=r"one place per tag .* tag 1 has 2 rows"):
        evaluate_fixes(fixes, TruthTable.from_frame(twice))
