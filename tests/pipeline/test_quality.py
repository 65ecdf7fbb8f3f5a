"""Honest quality figures: the noise scale measured from residuals, the range-bias covariance, coverage."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi2

from quality_scene import BOX, loop
from uwbswarm.estimate import Estimates, Status
from uwbswarm.io.tables import Anchors, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges
from uwbswarm.pipeline.quality import noise_scale, with_bias_floor


def test_noise_scale_takes_out_each_links_offset() -> None:
    rng = np.random.default_rng(3)
    links = np.repeat(np.arange(20), 200)
    resid = rng.normal(0.0, 0.15, links.size) + rng.normal(0.0, 1.0, 20)[links]  # offsets of up to metres
    resid[::37] += 5.0  # outliers
    scale = noise_scale(resid, links)
    assert scale is not None and abs(scale / 0.15 - 1) < 0.08
    # A fit that keeps half the variance in its residuals: the scale is divided by sqrt(0.5).
    half = noise_scale(resid * np.sqrt(0.5), links, redundancy=0.5)
    assert half is not None and abs(half / scale - 1) < 1e-9
    assert noise_scale(resid[:10], links[:10]) is None  # too few


def test_bias_floor_is_the_least_squares_sensitivity() -> None:
    anchors = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)  # coplanar, 1 m square
    p = np.array([[[0.3, 0.6, 1.5]]])
    est = Estimates(
        "t", np.zeros(1), np.array([1]), p, np.zeros((1, 1, 3, 3)), np.array([[4]]), np.array([[0]])
    )
    out = with_bias_floor(est, anchors, 0.1, 0.25)
    u = (p[0, 0] - anchors) / np.linalg.norm(p[0, 0] - anchors, axis=1)[:, None]
    g = np.linalg.inv(u.T @ u) @ u.T
    want = 0.1**2 * g @ g.T + 0.25**2 * np.outer(g @ np.ones(4), g @ np.ones(4))
    np.testing.assert_allclose(out.covariance[0, 0], want, rtol=1e-9)
    sig = np.sqrt(np.diag(out.covariance[0, 0]))
    assert sig[2] > 1.5 * max(sig[0], sig[1])  # z over coplanar anchors: the weak direction shows
    two = with_bias_floor(est, anchors, 0.1, 0.0, dims=2)
    assert two.covariance[0, 0, 2, 2] == 0 and two.covariance[0, 0, 0, 0] > 0


def _flight(rng: np.random.Generator, sigma: float, link_bias: float, common: float) -> pd.DataFrame:
    """One tag on a 2 m/s loop, 8 anchors, every link at 20 Hz, steady biases and Gaussian noise."""
    rows = []
    tag_bias = rng.normal(0.0, common)
    for m in range(len(BOX)):
        t = rng.uniform(0, 0.05) + 0.05 * np.arange(400)
        p = loop(t)
        r = (
            np.linalg.norm(p - BOX[m], axis=1)
            + tag_bias
            + rng.normal(0.0, link_bias)
            + rng.normal(0, sigma, t.size)
        )
        rows.append(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
    return pd.concat(rows, ignore_index=True)


@pytest.mark.parametrize("track", ["none", "ekf"])
def test_coverage_with_unknown_noise_and_biases(track: str) -> None:
    """Noise 0.25 m (the prior says 0.1) and biases from the stated priors: 95 % regions hold 85-99 %."""
    anchors = Anchors(np.arange(1, 9), BOX)
    inside, count = 0, 0
    for seed in range(12):
        frame = _flight(np.random.default_rng(seed), 0.25, 0.1, 0.25)
        run = solve_ranges(anchors, RangeTable.from_frame(frame), options=SolveOptions(track=track))
        est = run.estimates[0]
        assert any("noise scale" in n for n in run.notes)
        ok = est.status[:, 0] == Status.OK
        e = est.positions[ok, 0] - loop(est.times[ok])
        d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(est.covariance[ok, 0]), e)
        inside += int((d2 <= chi2.ppf(0.95, 3)).sum())
        count += int(ok.sum())
    share = inside / count
    assert 0.85 <= share <= 0.99, share
    # Without the bias priors and the measured scale the same estimates claim far too much.
    frame = _flight(np.random.default_rng(0), 0.25, 0.1, 0.25)
    naive = solve_ranges(
        anchors,
        RangeTable.from_frame(frame),
        options=SolveOptions(track=track, sigma=0.1, bias_sigma=(0.0, 0.0)),
    ).estimates[0]
    ok = naive.status[:, 0] == Status.OK
    e = naive.positions[ok, 0] - loop(naive.times[ok])
    d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(naive.covariance[ok, 0]), e)
    assert (d2 <= chi2.ppf(0.95, 3)).mean() < 0.6


def test_valley_bend_of_the_circle_about_a_line_of_anchors() -> None:
    """Anchors on a line: the places that fit lie on a circle about it, radius rho. Along the tangent
    (variance lam) the fit bends inward by s²/(2 rho): second moment 3/4 lam² / rho², arc
    sqrt(chi2 lam) / rho."""
    from uwbswarm.estimate import valley_bend

    anchors = np.array([[0, 0, 0], [4, 0, 0], [8, 0, 0], [12, 0, 0]], dtype=float)
    lam, rho = 4.0, 5.0
    extra, arc = valley_bend(np.array([[6.0, rho, 0.0]]), np.diag([0.01, 0.01, lam])[None], anchors)
    want = np.zeros((3, 3))
    want[1, 1] = 0.75 * lam**2 / rho**2
    np.testing.assert_allclose(extra[0], want, atol=1e-12)
    assert arc[0] == pytest.approx(np.sqrt(chi2.ppf(0.95, 3) * lam) / rho)
    # Well inside a box of anchors nothing bends; no estimate, no figure.
    extra, arc = valley_bend(np.array([[9.0, 6.0, 4.0], [np.nan] * 3]), np.stack([np.eye(3) * 0.01] * 2), BOX)
    assert arc[0] < 0.05 and np.abs(extra[0]).max() < 1e-4
    assert np.isnan(arc[1]) and not extra[1].any()


def test_valley_bend_holds_the_errors_of_a_small_cluster() -> None:
    """A 1 m cluster of anchors 3.7 m away: the first-order covariance holds 79 % of the Gauss-Newton
    errors in its 95 % region, the bend added 91 %."""
    from uwbswarm.estimate import valley_bend
    from uwbswarm.solvers import solve

    cluster = np.array([[0, 0, 0.2], [1, 0, 0.6], [1, 1, 0.2], [0, 1, 0.6]], dtype=float)
    truth = np.array([3.0, 2.0, 1.6])
    rng = np.random.default_rng(1)
    fix = solve(cluster, np.linalg.norm(truth - cluster, axis=1) + rng.normal(0, 0.1, (4000, 4)), sigma=0.1)
    ok = fix.status == Status.OK
    e, cov = fix.positions[ok] - truth, fix.covariance[ok]
    extra, _ = valley_bend(fix.positions[ok], cov, cluster)
    inside = chi2.ppf(0.95, 3)
    first = np.mean(np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov), e) <= inside)
    bent = np.mean(np.einsum("ni,nij,nj->n", e, np.linalg.inv(cov + extra), e) <= inside)
    assert first < 0.85 and bent >= 0.89, (first, bent)


def test_nearly_collinear_anchors_give_no_ok_fix_far_off() -> None:
    """Four anchors within 0.2 m of a 12 m line, the tag 5 m to one side: its position turns about the
    line almost freely. Without the valley check 25 % of the per-fix and 94 % of the tracked estimates said
    OK, a median 3.9 m and 2.1 m off (up to 8.7 m); now fewer than 5 % do."""
    line = np.array([[0, 0, 1.0], [4, 0.2, 1.15], [8, -0.15, 0.9], [12, 0.1, 1.1]])
    rng = np.random.default_rng(3)
    t = np.arange(200) * 0.1
    truth = np.stack([6 + 3 * np.sin(0.2 * t), 5 + np.cos(0.3 * t), 2 + 0.3 * np.sin(0.5 * t)], axis=1)
    rows = [
        pd.DataFrame(
            {
                "t": t,
                "tag_id": 1,
                "anchor_id": m + 1,
                "range_m": np.linalg.norm(truth - a, axis=1) + rng.normal(0, 0.1, t.size),
            }
        )
        for m, a in enumerate(line)
    ]
    table = RangeTable.from_frame(pd.concat(rows, ignore_index=True))
    for track in ("none", "ekf"):
        run = solve_ranges(Anchors(np.arange(1, 5), line), table, options=SolveOptions(track=track))
        est = run.estimates[0]
        ok = est.status[:, 0] == Status.OK
        assert ok.mean() < 0.05, (track, ok.mean())
        assert (est.status[~ok, 0] != Status.OK).all()
        # The positions are kept, with the bend in their covariance.
        assert np.isfinite(est.positions[:, 0]).mean() > 0.9
        # The layout is said, and no side is offered as the cure (the circle about a line has no sides).
        said = [n for n in run.notes if n.startswith("the anchors lie within 0.23 m of one line 12.0 m long")]
        assert len(said) == 1 and "no side or height prior resolves" in said[0], run.notes
        assert not any("--side above|below resolves it" in n for n in run.notes), run.notes


def test_three_anchors_in_3d_say_what_would_place_a_tag() -> None:
    """Three anchors cannot place a tag in 3-D: every row is TOO_FEW_RANGES, and the notes say that a
    known height (``--2d --height``) or a fourth anchor would; with the height, the fixes are placed."""
    three = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.5], [5.0, 8.0, 1.0]])
    tag = np.array([4.0, 3.0, 1.2])
    frame = pd.DataFrame(
        {
            "t": np.repeat(np.arange(50) * 0.05, 3),
            "tag_id": 1,
            "anchor_id": np.tile([1, 2, 3], 50),
            "range_m": np.tile(np.linalg.norm(tag - three, axis=1), 50),
        }
    )
    table = RangeTable.from_frame(frame)
    run = solve_ranges(Anchors(np.arange(1, 4), three), table, options=SolveOptions(track="none"))
    assert (run.estimates[0].status == Status.TOO_FEW_RANGES).all()
    said = [n for n in run.notes if n.startswith("3 anchors: a 3-D fix needs 4 ranges")]
    assert len(said) == 1 and "--2d with --height H" in said[0], run.notes
    opts = SolveOptions(track="none", height=1.2, tag_bias=0.0, bias_sigma=(0.0, 0.0))
    flat = solve_ranges(Anchors(np.arange(1, 4), three), table, options=opts)
    placed = flat.estimates[0].status == Status.OK
    assert placed.mean() > 0.9 and not any(n.startswith("3 anchors") for n in flat.notes)


def _said_scale(notes: list[str]) -> float | None:
    said = [n for n in notes if "range noise scale" in n]
    return float(said[0].split("range noise scale ")[1].split(" m")[0]) if said else None


@pytest.mark.parametrize("height", [0.21, 1.15])
def test_noise_scale_over_a_ground_robots_responders_is_the_radios(height: float) -> None:
    """Four responders at one height, a tag in their plane or 1 m above: the fixes are least-squares ones
    (a start in the plane used to stay there) and a fix in the plane spends no range on its height. The scale
    read 2.0x the truth in the plane and 1.25x above before."""
    plate = np.array([[2.69, 2.40, 0.21], [3.75, 2.39, 0.21], [3.77, 3.29, 0.21], [2.70, 3.29, 0.21]])
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 30.0, 0.0265)
    path = np.stack([3.5 + 0.3 * np.sin(0.9 * t), 2.5 + 2.5 * np.sin(0.28 * t), np.full(t.size, height)], 1)
    rows = [
        pd.DataFrame(
            {
                "t": t + m * 0.006,
                "tag_id": 5,
                "anchor_id": m + 1,
                "range_m": np.linalg.norm(path - a, axis=1) + rng.normal(0.0, 0.13, t.size),
            }
        )
        for m, a in enumerate(plate)
    ]
    table = RangeTable.from_frame(pd.concat(rows, ignore_index=True))
    run = solve_ranges(
        Anchors(np.arange(1, 5), plate), table, options=SolveOptions(track="none", tag_bias=0.0)
    )
    scale = _said_scale(run.notes)
    assert scale is not None and abs(scale / 0.13 - 1) < 0.1, scale


def test_noise_scale_of_asynchronous_ranges_is_the_radios() -> None:
    """Each asynchronous range is compared with the windowed fix that used it, and the fixes are made again
    at the scale found: the scale is the radios' (it read 1.25x with interpolated fixes, and 5 % low from
    fixes that excluded faults at the prior's 0.1 m)."""
    rng = np.random.default_rng(11)
    rows = []
    for m in range(len(BOX)):
        rate = rng.uniform(10.0, 40.0)
        t = np.sort(rng.uniform(0, 60.0, int(60 * rate)))
        r = np.linalg.norm(loop(t) - BOX[m], axis=1) + rng.normal(0.0, 0.2, t.size)
        rows.append(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
    table = RangeTable.from_frame(pd.concat(rows, ignore_index=True))
    run = solve_ranges(Anchors(np.arange(1, 9), BOX), table, options=SolveOptions(track="none", tag_bias=0.0))
    scale = _said_scale(run.notes)
    assert scale is not None and abs(scale / 0.2 - 1) < 0.05, scale


@pytest.mark.parametrize("shift_m", [0.0, 3.0])
def test_an_anchor_surveyed_metres_off_is_named(shift_m: float) -> None:
    """Its ranges swing about their links' levels as the tag moves, far beyond the other anchors'; a run of
    good anchors names none."""
    rng = np.random.default_rng(4)
    t = np.repeat(0.1 * np.arange(300), len(BOX))
    m = np.tile(np.arange(len(BOX)), 300)
    r = np.linalg.norm(loop(t) - BOX[m], axis=1) + rng.normal(0.0, 0.1, len(t))
    table = RangeTable.from_frame(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
    surveyed = BOX.copy()
    surveyed[5, 1] += shift_m  # across the lines of sight (along them it reads as the links' level)
    notes = solve_ranges(Anchors(np.arange(1, 9), surveyed), table, None, SolveOptions()).notes
    named = [n for n in notes if "check their surveyed positions" in n]
    if shift_m:
        assert len(named) == 1 and named[0].startswith("the ranges of anchor(s) 6 (")
    else:
        assert not named


def test_anchor_sigmas_of_a_calibration_hold_the_fixes_they_move() -> None:
    """Anchors surveyed off by N(0, 0.1 m) per coordinate: the fixes are off by what that does to them, which
    no range noise covers. With the table's sigma columns saying 0.1 m, their 95 % regions hold the error at
    about the nominal rate (0.94 over these surveys); without, 0.73."""
    rng = np.random.default_rng(7)
    t = np.repeat(0.2 * np.arange(150), len(BOX))
    m = np.tile(np.arange(len(BOX)), 150)
    covered: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(8):  # several surveys, each off in its own way
        true = BOX + rng.normal(0.0, 0.1, BOX.shape)
        r = np.linalg.norm(loop(t) - true[m], axis=1) + rng.normal(0.0, 0.1, len(t))
        table = RangeTable.from_frame(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
        for stated in (True, False):
            cov = np.tile(np.eye(3) * 0.1**2, (len(BOX), 1, 1)) if stated else None
            opts = SolveOptions(track="none", sigma=0.1, bias_sigma=(0.0, 0.0), tag_bias=0.0)
            run = solve_ranges(Anchors(np.arange(1, 9), BOX.copy(), cov), table, None, opts)
            est = run.estimates[0]
            ok = est.status[:, 0] == Status.OK
            e = est.positions[ok, 0] - loop(est.times[ok])
            d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(est.covariance[ok, 0]), e)
            covered[stated].append(float(np.mean(d2 < chi2.ppf(0.95, 3))))
            assert any("the anchors' own sigma columns" in n for n in run.notes) == stated
    assert 0.9 <= np.mean(covered[True]) <= 0.99, covered[True]
    assert np.mean(covered[False]) < 0.85, covered[False]


def test_anchor_sigma_columns_are_read_and_checked(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from uwbswarm.errors import DatasetError
    from uwbswarm.io.tables import read_anchors

    frame = pd.DataFrame({"anchor_id": [1, 2], "x": [0.0, 5.0], "y": 0.0, "z": 1.0})
    frame.to_csv(tmp_path / "plain.csv", index=False)
    assert read_anchors(tmp_path / "plain.csv").covariance is None
    frame.assign(sigma_x=[0.1, 0.2], sigma_y=0.1, sigma_z=0.3, cov_xy=[0.001, 0.0]).to_csv(
        tmp_path / "cal.csv", index=False
    )
    cov = read_anchors(tmp_path / "cal.csv").covariance
    assert cov is not None and np.allclose(cov[1].diagonal(), [0.04, 0.01, 0.09]) and cov[0, 1, 0] == 0.001
    frame.assign(sigma_x=[0.1, -0.2], sigma_y=0.1, sigma_z=0.3).to_csv(tmp_path / "bad.csv", index=False)
    with pytest.raises(DatasetError, match=r"bad.csv: row 1 \(line 3\): sigma_x -0.2 is not a sigma"):
        read_anchors(tmp_path / "bad.csv")


def test_links_that_read_apart_more_than_the_prior_widen_the_floor() -> None:
    """Links steadily 0.35 m apart (the prior says 0.1 m): their spread is measured from the per-fix
    residuals and said, and the floor that takes it covers far more of the fixes (0.78 against 0.41)."""
    from uwbswarm.estimate import link_spread

    anchors = Anchors(np.arange(1, 9), BOX)

    def coverage(stated: tuple[float, float] | None) -> tuple[float, list[str]]:
        inside, count, notes = 0, 0, []
        for seed in range(8):
            frame = _flight(np.random.default_rng(100 + seed), 0.1, 0.35, 0.1)
            run = solve_ranges(anchors, RangeTable.from_frame(frame), options=SolveOptions(bias_sigma=stated))
            est = run.estimates[0]
            ok = est.status[:, 0] == Status.OK
            e = est.positions[ok, 0] - loop(est.times[ok])
            d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(est.covariance[ok, 0]), e)
            inside += int((d2 <= chi2.ppf(0.95, 3)).sum())
            count += int(ok.sum())
            notes += run.notes
        return inside / count, notes

    measured, notes = coverage(None)
    assert any("levels" in n and "scatter" in n for n in notes)
    prior, _ = coverage((0.1, 0.25))
    # (The spread reads 0.20-0.50 m over these 8 draws of 8 links: one draw of levels is a small sample.)
    assert measured >= 0.75 and prior < measured - 0.25, (measured, prior)
    # The spread itself: levels N(0, 0.3) over 12 links of 3 tags, each tag's own level taken out.
    rng = np.random.default_rng(0)
    link = np.repeat(np.arange(12), 50)
    resid = (
        rng.normal(0.0, 0.3, 12)[link] + np.repeat([1.0, -2.0, 0.5], 200) + rng.normal(0.0, 0.1, link.size)
    )
    spread = link_spread(resid, link, link // 4)
    assert spread is not None and 0.15 < spread < 0.5
    assert link_spread(resid[:100], link[:100], link[:100] // 4) is None  # two links: too few


def test_steady_link_biases_are_read_with_the_fixes_that_absorb_them() -> None:
    """A fix absorbs much of its links' biases, unevenly as it moves: 0.3 m of steady link biases over 6
    anchors read 0.16 m from the links' median residuals, and the smoother's regions held 25 % of its
    errors. Fitted with the fixes' positions (:func:`uwbswarm.estimate.fitted_link_spread`) they read
    what they are, and the regions hold."""
    from uwbswarm.estimate import fitted_link_spread, link_spread
    from uwbswarm.solvers import solve_gauss_newton

    # The spread itself, exact ranges: 300 places over 8 anchors, biases N(0, 0.3²) per link.
    rng = np.random.default_rng(3)
    places = loop(np.linspace(0.0, 40.0, 300))
    bias = rng.normal(0.0, 0.3, 8)
    for noise in (0.0, 0.1):
        r = np.linalg.norm(places[:, None] - BOX[None], axis=2) + bias + rng.normal(0, noise, (300, 8))
        fix = solve_gauss_newton(BOX, r, sigma=0.1)
        resid = (r - np.linalg.norm(fix.positions[:, None] - BOX[None], axis=2)).ravel()
        towards = (fix.positions[:, None] - BOX[None]).reshape(-1, 3)
        towards /= np.linalg.norm(towards, axis=1, keepdims=True)
        link = np.tile(np.arange(8), 300)
        fixes = np.repeat(np.arange(300), 8)
        want = float(np.std(bias - bias.mean(), ddof=1))
        found = fitted_link_spread(resid, link, np.zeros_like(link), fixes, towards)
        assert found is not None and abs(found - want) < 0.1 * want + noise / 10, (found, want)
        medians = link_spread(resid, link, np.zeros_like(link), redundancy=5 / 8)
        assert medians is not None and medians < found
    # Noise alone reads no level.
    r = np.linalg.norm(places[:, None] - BOX[None], axis=2) + rng.normal(0, 0.1, (300, 8))
    fix = solve_gauss_newton(BOX, r, sigma=0.1)
    resid = (r - np.linalg.norm(fix.positions[:, None] - BOX[None], axis=2)).ravel()
    towards = (fix.positions[:, None] - BOX[None]).reshape(-1, 3)
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    still = fitted_link_spread(resid, link, np.zeros_like(link), fixes, towards)
    assert still is not None and still < 0.03, still
    # Through solve: 6 anchors, link biases of 0.35 m spread, a smoothed track.
    rows = []
    rng = np.random.default_rng(400)
    bias = rng.normal(0.0, 0.3, 6)
    for m in range(6):
        t = rng.uniform(0, 0.04) + 0.04 * np.arange(750)
        r = np.linalg.norm(loop(t) - BOX[m], axis=1) + bias[m] + rng.normal(0, 0.1, t.size)
        rows.append(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
    table = RangeTable.from_frame(pd.concat(rows, ignore_index=True))
    run = solve_ranges(Anchors(np.arange(1, 7), BOX[:6]), table, options=SolveOptions(track="smoother"))
    assert any("steady levels (fitted with the fixes' positions) scatter" in n for n in run.notes), run.notes
    est = run.estimates[0]
    ok = (est.status[:, 0] == Status.OK) & (est.times > 5.0)
    e = est.positions[ok, 0] - loop(est.times[ok])
    d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(est.covariance[ok, 0]), e)
    assert ok.sum() > 500 and np.mean(d2 <= chi2.ppf(0.95, 3)) >= 0.9


def test_an_anchor_surveyed_off_its_place_widens_the_tracks_floor() -> None:
    """Four anchors, one surveyed 1.5 m off: its range error changes as the tag moves, no steady link level
    shows it, and a tracker averages its noise but not that. The links' levels per second scatter, that is
    measured and said, and the tracks' 95 % regions hold their errors (at the 0.1 m prior the EKF's held
    67 %, the smoother's 43 %)."""
    from uwbswarm.estimate import link_spread

    surveyed = BOX[:4].copy()
    surveyed[1] += [0.9, 1.2, 0.0]
    inside, count, notes = 0, 0, []
    for seed in range(3):
        rng = np.random.default_rng(200 + seed)
        rows = []
        for m in range(4):
            t = rng.uniform(0, 0.04) + 0.04 * np.arange(1000)
            r = np.linalg.norm(loop(t) - BOX[m], axis=1) + rng.normal(0, 0.1, t.size)
            rows.append(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
        table = RangeTable.from_frame(pd.concat(rows, ignore_index=True))
        run = solve_ranges(Anchors(np.arange(1, 5), surveyed), table, options=SolveOptions(track="ekf"))
        est = run.estimates[0]
        ok = (est.status[:, 0] == Status.OK) & (est.times > 5.0)
        e = est.positions[ok, 0] - loop(est.times[ok])
        d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(est.covariance[ok, 0]), e)
        inside += int((d2 <= chi2.ppf(0.95, 3)).sum())
        count += int(ok.sum())
        notes += run.notes
    assert any("levels" in n and "scatter" in n and "off its surveyed place" in n for n in notes), notes
    assert count > 2000 and inside / count >= 0.9, inside / count
    # The timed spread itself: 4 links whose levels swing +-0.3 m, a quarter period apart (their mean, the
    # tag's level, stays 0), under white noise 0.1 m. Steady, each link's level is 0.
    t = np.tile(np.arange(2000) * 0.01, 4)
    link = np.repeat(np.arange(4), 2000)
    swing = 0.3 * np.sin(t + 0.5 * np.pi * link)
    resid = np.random.default_rng(1).normal(0.0, 0.1, t.size) + swing
    assert link_spread(resid, link, np.zeros_like(link)) is None  # four links: too few levels to speak of
    timed = link_spread(resid, link, np.zeros_like(link), times=t)
    # The swing's root mean square over 1 s segments with the tag's degree of freedom taken back:
    # 0.3 / sqrt(2) x sinc(0.5 rad) x sqrt(4 / 3) = 0.235 m.
    assert timed is not None and 0.2 < timed < 0.27, timed
    still = link_spread(np.random.default_rng(2).normal(0.0, 0.1, t.size), link, np.zeros_like(link), times=t)
    assert still is not None and still < 0.03, still  # white noise alone: its segment medians' noise is off
    # Few ranges per segment: noise 0.3 m at 5 Hz reads no level (it read 0.14 m, the noise of 5-range
    # medians taken off short), and steady levels of 3 Hz links still speak (1 s held too few ranges).
    rng = np.random.default_rng(4)
    slow_t = np.tile(np.arange(600) / 5.0, 8)
    slow_link = np.repeat(np.arange(8), 600)
    noisy = link_spread(rng.normal(0.0, 0.3, slow_t.size), slow_link, slow_link // 4, times=slow_t)
    assert noisy is not None and noisy < 0.05, noisy
    three, link3 = np.tile(np.arange(360) / 3.0, 8), np.repeat(np.arange(8), 360)
    steady = rng.normal(0.0, 0.3, 8)[link3] + rng.normal(0.0, 0.1, three.size)
    found = link_spread(steady, link3, link3 // 4, times=three)
    assert found is not None and abs(found - link_spread(steady, link3, link3 // 4)) < 0.02, found


def test_a_fix_held_in_coplanar_anchors_plane_is_unobservable_and_said() -> None:
    # Ranges a little shorter than any point of the plate's plane allows: the plane is the fit's minimum
    # across it, where no range sees the height, so the height has no finite variance.
    plate = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    tag = np.array([3.0, 0.4, 0.0])
    n = 40
    r = np.linalg.norm(tag - plate, axis=1) - 0.03
    frame = pd.DataFrame(
        {
            "t": np.repeat(np.arange(n) * 0.1, 4),
            "tag_id": 5,
            "anchor_id": np.tile(np.arange(1, 5), n),
            "range_m": np.tile(r, n),
        }
    )
    opts = SolveOptions(track="none", sigma=0.05, tag_bias=0.0, bias_sigma=(0.0, 0.0))
    run = solve_ranges(Anchors(np.arange(1, 5), plate), RangeTable.from_frame(frame), options=opts)
    est = run.estimates[0]
    unseen = est.status == Status.UNOBSERVABLE
    assert unseen.all()
    assert np.allclose(est.positions[unseen][:, 2], 0.0) and np.isnan(est.covariance[unseen]).all()
    said = [note for note in run.notes if "UNOBSERVABLE" in note]
    assert len(said) == 1 and said[0].startswith(f"{n} estimates UNOBSERVABLE") and "sigma columns" in said[0]


def test_a_bias_table_that_determined_nothing_leaves_the_measured_link_spread() -> None:
    """A calibration that determined nothing writes every row at its prior: solving with that table must
    give what solving without it gives, the links' measured spread in the floor included (it fell back to
    the prior 0.1 m, and the Zhang straight flight's coverage against the plan from 54-59 % to 7-13 %)."""
    from uwbswarm.io.biases import RangeBiases

    anchors = Anchors(np.arange(1, 9), BOX)
    table = RangeTable.from_frame(_flight(np.random.default_rng(102), 0.1, 0.35, 0.1))  # reads 0.29 m
    kept = RangeBiases.from_frame(
        pd.DataFrame(
            {
                "anchor_id": np.arange(1, 9),
                "tag_id": np.nan,
                "bias_m": 0.0,
                "sigma_m": 0.3,
                "determined": False,
            }
        ),
        "kept.csv",
    )
    plain = solve_ranges(anchors, table)
    tabled = solve_ranges(anchors, table, options=SolveOptions(biases=kept))
    assert any("levels" in n and "scatter" in n and "bias table leaves" in n for n in tabled.notes), (
        tabled.notes
    )
    np.testing.assert_allclose(tabled.estimates[0].covariance, plain.estimates[0].covariance, rtol=1e-9)
    np.testing.assert_allclose(tabled.estimates[0].positions, plain.estimates[0].positions, atol=1e-12)
    # A deviation stated with --bias-sigma stands.
    stated = solve_ranges(anchors, table, options=SolveOptions(biases=kept, bias_sigma=(0.1, 0.25)))
    assert not any("levels (over each 1 s) scatter" in n for n in stated.notes)


def test_ranges_that_do_not_fit_the_anchors_at_all_are_an_error(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Ranges solved against another layout's anchors (ids mixed up, columns swapped) measure a noise scale
    of metres: no covariance at that scale is honest, so the solve stops, naming the file and the scale."""
    from uwbswarm.errors import DatasetError

    frame = _flight(np.random.default_rng(3), 0.1, 0.0, 0.0)
    mixed = Anchors(np.arange(1, 9), BOX[[1, 0, 3, 2, 5, 4, 7, 6]])  # reads 2.16 m
    with pytest.raises(
        DatasetError, match=r"^flight\.csv: the ranges do not fit the anchors: .* is \d"
    ) as err:
        solve_ranges(mixed, RangeTable.from_frame(frame), source="flight.csv")
    assert "tag_id and anchor_id" in str(err.value) and "\n" not in str(err.value)
    # A stated scale is not measured, and the same ranges with their own anchors solve.
    solve_ranges(mixed, RangeTable.from_frame(frame), options=SolveOptions(sigma=0.1), source="flight.csv")
    assert solve_ranges(Anchors(np.arange(1, 9), BOX), RangeTable.from_frame(frame)).estimates


def test_the_default_side_of_anchors_at_ceiling_height_asks() -> None:
    """Tags are taken above one horizontal plane of anchors; at 2.5 m the note asks about a ceiling (under
    a ceiling of anchors that default put every OK fix on the wrong side, metres off), and the time note
    asks about seconds when a link's ranges lie over a second apart."""
    square = np.array([[0, 0, 2.5], [10, 0, 2.5], [10, 8, 2.5], [0, 8, 2.5]], dtype=float)
    tag = np.array([4.0, 3.0, 1.2])
    frame = pd.DataFrame(
        {
            "t": np.repeat(np.arange(20) * 2.0, 4) + np.tile([0.0, 0.3, 0.6, 0.9], 20),  # one link at a time
            "tag_id": 1,
            "anchor_id": np.tile([1, 2, 3, 4], 20),
            "range_m": np.tile(np.linalg.norm(tag - square, axis=1), 20),
        }
    )
    run = solve_ranges(Anchors(np.arange(1, 5), square), RangeTable.from_frame(frame))
    assert any(n.endswith("(they are at z = 2.50 m: on a ceiling, give --side below)") for n in run.notes)
    assert any("(slow for UWB ranging: is t in seconds?)" in n for n in run.notes), run.notes
    below = solve_ranges(
        Anchors(np.arange(1, 5), square), RangeTable.from_frame(frame), options=SolveOptions(side="below")
    )
    assert not any("on a ceiling" in n for n in below.notes)
    # A stated side is said too: nothing in the ranges checks it.
    assert any("tags are taken below it, as --side states" in n for n in below.notes), below.notes


def test_a_region_that_reaches_past_every_range_is_not_ok() -> None:
    """A track after a responder moved 2 m was OK at z = 167 m with sigma_z 133 m: "covered" by its sigma
    alone, though no range of the run was over 6 m. An OK region may not reach farther than the run's
    ranges do."""
    from uwbswarm.pipeline.quality import finish_quality

    plate = np.array([[0, 0, 0.2], [1, 0, 0.2], [1, 0.9, 0.2], [0, 0.9, 0.2]], dtype=float)
    p = np.array([[[0.5, 0.4, 2.0]], [[0.4, 0.5, 167.0]]])
    cov = np.zeros((2, 1, 3, 3))
    cov[:, 0] = np.diag([0.04, 0.04, 0.09])
    cov[1, 0, 2, 2] = 133.0**2
    est = Estimates("t", np.arange(2.0), np.array([5]), p, cov, np.array([[4], [1]]), np.zeros((2, 1), int))
    opts = SolveOptions(bias_sigma=(0.0, 0.0))
    out, said = finish_quality([est], plate, opts, 0.1, reach=6.0)
    assert out[0].status[:, 0].tolist() == [Status.OK, Status.ILL_CONDITIONED]
    assert any("reaches farther than the run's ranges (6 m with the anchors' extent)" in n for n in said), (
        said
    )
    same, _ = finish_quality([est], plate, opts, 0.1)
    assert (same[0].status == Status.OK).all()  # no reach given: as before


def test_links_slower_than_the_default_window_are_named() -> None:
    """Three links at 25 Hz, five at 5 Hz: windows of 1.5 median link periods (60 ms) missed the slow ones,
    and most rows were TOO_FEW_RANGES; the default window now holds each link's latest range 90 % of the
    time and says so. Links at 1 Hz are beyond its cap (5 median periods): the notes name their rate."""
    rng = np.random.default_rng(9)

    def table(slow: float) -> RangeTable:
        rows = []
        for m in range(8):
            period = 0.04 if m < 3 else slow
            t = rng.uniform(0, period) + period * np.arange(int(20 / period))
            r = np.linalg.norm(loop(t) - BOX[m], axis=1) + rng.normal(0, 0.1, t.size)
            rows.append(pd.DataFrame({"t": t, "tag_id": 1, "anchor_id": m + 1, "range_m": r}))
        return RangeTable.from_frame(pd.concat(rows, ignore_index=True))

    anchors = Anchors(np.arange(1, 9), BOX)
    run = solve_ranges(anchors, table(0.2), options=SolveOptions(track="none"))
    assert np.mean(run.estimates[0].status[:, 0] == Status.TOO_FEW_RANGES) < 0.05
    assert any("latest range that young 90% of the time" in n for n in run.notes), run.notes
    assert not any("links range every" in n for n in run.notes)
    run = solve_ranges(anchors, table(1.0), options=SolveOptions(track="none"))
    status = run.estimates[0].status[:, 0]
    assert np.mean(status == Status.TOO_FEW_RANGES) > 0.3
    said = [n for n in run.notes if "links range every 1000 ms, longer than the window's max age 200 ms" in n]
    assert len(said) == 1 and "--max-age S" in said[0], run.notes


def test_a_channel_that_the_other_channels_contradict_is_inconsistent() -> None:
    """Per-channel estimates of one place: the one that most others lie off beyond both regions is
    INCONSISTENT (on simulated Zhang flights the flight smoother per channel had OK rows 1-2.3 m off at
    sigmas of 0.1-0.4 m); a lone pair that disagrees is marked whole; estimates that agree are left."""
    from uwbswarm.pipeline.quality import with_channel_agreement

    def channel(c: int, z: float, status: int = 0) -> Estimates:
        p = np.array([[[1.0, 2.0, 1.5]], [[3.0, 1.0, z]]])
        cov = np.tile(np.diag([0.01, 0.01, 0.04]), (2, 1, 1, 1))
        return Estimates(
            "epoch",
            np.array([1.0, 2.0]),
            np.array([4]),
            p,
            cov,
            np.full((2, 1), 8),
            np.full((2, 1), status),
            channel=c,
        )

    out, marked = with_channel_agreement([channel(2, 4.0), channel(3, 1.5), channel(4, 1.6), channel(5, 1.4)])
    assert marked == 1
    assert out[0].status[:, 0].tolist() == [Status.OK, Status.INCONSISTENT]
    assert all((e.status == Status.OK).all() for e in out[1:])
    # Two channels left OK that disagree: nothing says which is right.
    pair, marked = with_channel_agreement(
        [channel(2, 4.0), channel(3, 1.5), channel(4, 1.6, int(Status.GATED))]
    )
    assert marked == 2 and pair[0].status[1, 0] == pair[1].status[1, 0] == Status.INCONSISTENT
    assert pair[2].status[1, 0] == Status.GATED
    given = [channel(2, 1.55), channel(3, 1.5), channel(4, 1.6)]
    same, marked = with_channel_agreement(given)
    assert marked == 0 and all(s is e for s, e in zip(same, given, strict=True))
