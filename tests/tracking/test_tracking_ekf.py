"""EKF and smoothers: chi-square consistency (NEES, NIS), linear-problem equivalences, gating, cluster."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2
from tracking_scenes import BOX, cv_truth, ranges_to

from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.geometry import central_difference_jacobian
from uwbswarm.tracking import (
    ClusterEkf,
    EkfHistory,
    cv_factor,
    cv_process_noise,
    cv_transition,
    kalman_update,
    rts_smooth,
    run_ekf,
    smooth_gtsam,
    track_ekf,
    track_rts,
)

SIGMA = 0.1
DT = 0.02
Q = 1.0
P0 = np.diag([0.3**2] * 3 + [0.5**2] * 3)
#: Fraction of epochs whose run-averaged statistic must fall in its two-sided 95 % interval (expect 0.95;
#: consecutive epochs are correlated, so the fraction itself scatters by about 0.05 between seeds).
INSIDE_MIN = 0.80
LINEAR_ATOL = 1e-8


def _mc_runs(runs: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    nees = np.empty((runs, n))
    nis = np.empty((runs, n))
    start = np.array([10.0, 10.0, 4.0, 1.0, -0.5, 0.2])
    for run in range(runs):
        truth = cv_truth(rng, n, DT, Q, start)
        x0 = truth[0] + np.linalg.cholesky(P0) @ rng.standard_normal(6)
        r = ranges_to(BOX, truth[:, :3], rng, SIGMA)
        h = run_ekf(BOX, r, np.arange(n) * DT, sigma=SIGMA, q=Q, gate_prob=None, x0=x0[None], p0=P0[None])
        err = h.x_filt - truth
        nees[run] = np.einsum("ni,ni->n", err, np.linalg.solve(h.p_filt, err[..., None])[..., 0])
        nis[run] = np.nansum(h.nis_anchor[:, 0], axis=1)
    return nees, nis


def test_nees_and_nis_inside_chi_square_bounds() -> None:
    runs, n, m = 40, 60, BOX.shape[0]
    nees, nis = _mc_runs(runs, n, seed=42)
    lo, hi = chi2.ppf([0.025, 0.975], 6 * runs) / runs
    inside = np.mean((nees.mean(axis=0) >= lo) & (nees.mean(axis=0) <= hi))
    assert inside >= INSIDE_MIN, f"NEES inside its 95 % bounds at {inside:.2f} of epochs"
    lo_s, hi_s = chi2.ppf([0.025, 0.975], m * runs) / runs
    inside_s = np.mean((nis.mean(axis=0) >= lo_s) & (nis.mean(axis=0) <= hi_s))
    assert inside_s >= INSIDE_MIN, f"NIS inside its 95 % bounds at {inside_s:.2f} of epochs"
    # Over-all averages: 6 per state, M per epoch, within 10 %
    assert abs(nees.mean() / 6 - 1) < 0.1
    assert abs(nis.mean() / m - 1) < 0.1


def test_linear_kalman_filter_equals_batch_least_squares() -> None:
    """With Q = 0 the filter's final state equals the batch LS estimate of x_N from prior + all data."""
    rng = np.random.default_rng(1)
    n, dt, r = 40, 0.1, 0.05**2
    f = cv_transition(dt)
    m0 = rng.normal(size=6)
    x, p = m0.copy(), P0.copy()
    rows, zs = [], []
    xt = m0 + np.linalg.cholesky(P0) @ rng.standard_normal(6)
    for e in range(n):
        if e:
            x, p, xt = f @ x, f @ p @ f.T, f @ xt
        h = rng.normal(size=3)
        z = h @ xt[:3] + rng.normal(0, np.sqrt(r))
        x, p, _s = kalman_update(x, p, h, np.arange(3), z - h @ x[:3], r)
        rows.append(np.concatenate([h, np.zeros(3)]) @ np.linalg.matrix_power(f, e))
        zs.append(z)
    a = np.array(rows)
    info = np.linalg.inv(P0) + a.T @ a / r
    x0_ls = np.linalg.solve(info, np.linalg.inv(P0) @ m0 + a.T @ np.array(zs) / r)
    fn = np.linalg.matrix_power(f, n - 1)
    np.testing.assert_allclose(x, fn @ x0_ls, atol=LINEAR_ATOL)
    np.testing.assert_allclose(p, fn @ np.linalg.inv(info) @ fn.T, atol=LINEAR_ATOL)


def test_rts_on_linear_problem_equals_batch_least_squares_over_all_states() -> None:
    rng = np.random.default_rng(2)
    n, dt, r = 25, 0.1, 0.05**2
    f, qm = cv_transition(dt), cv_process_noise(dt, Q)
    m0 = rng.normal(size=6)
    x, p = m0.copy(), P0.copy()
    xp, pp, xf, pf, hs, zs = [], [], [], [], [], []
    xt = m0.copy()
    for e in range(n):
        if e:
            x, p = f @ x, f @ p @ f.T + qm
            xt = f @ xt + np.linalg.cholesky(qm) @ rng.standard_normal(6)
        xp.append(x)
        pp.append(p)
        h = rng.normal(size=3)
        z = h @ xt[:3] + rng.normal(0, np.sqrt(r))
        x, p, _s = kalman_update(x, p, h, np.arange(3), z - h @ x[:3], r)
        xf.append(x)
        pf.append(p)
        hs.append(h)
        zs.append(z)
    eye6 = np.eye(6)
    hist = EkfHistory(
        np.arange(n) * dt,
        np.array(xp),
        np.array(pp),
        np.array(xf),
        np.array(pf),
        np.array([eye6] + [f] * (n - 1)),
        np.zeros((n, 1, 0)),
        np.zeros((n, 1, 0), bool),
        np.zeros((n, 1, 1)),
        np.zeros((n, 1, 1), bool),
    )
    smoothed = rts_smooth(hist)
    # Batch: information matrix over all 6N states (prior, dynamics, measurements)
    big = np.zeros((6 * n, 6 * n))
    vec = np.zeros(6 * n)
    big[:6, :6] += np.linalg.inv(P0)
    vec[:6] += np.linalg.inv(P0) @ m0
    qi = np.linalg.inv(qm)
    for e in range(n - 1):
        blk = np.hstack([-f, eye6])  # x_{e+1} - F x_e = w
        sl = slice(6 * e, 6 * e + 12)
        big[sl, sl] += blk.T @ qi @ blk
    for e in range(n):
        h = np.concatenate([hs[e], np.zeros(3)])
        big[6 * e : 6 * e + 6, 6 * e : 6 * e + 6] += np.outer(h, h) / r
        vec[6 * e : 6 * e + 6] += h * zs[e] / r
    batch = np.linalg.solve(big, vec).reshape(n, 6)
    np.testing.assert_allclose(smoothed.positions[:, 0], batch[:, :3], atol=1e-7)
    np.testing.assert_allclose(smoothed.velocities[:, 0], batch[:, 3:], atol=1e-7)


def test_smoothers_beat_filter_and_gtsam_agrees_with_rts() -> None:
    rng = np.random.default_rng(3)
    n = 120
    truth = cv_truth(rng, n, DT, Q, np.array([8.0, 9.0, 3.0, 0.5, 0.5, 0.0]))
    r = ranges_to(BOX, truth[:, :3], rng, SIGMA)
    t = np.arange(n) * DT
    x0 = truth[:1]
    ekf = track_ekf(BOX, r, t, sigma=SIGMA, q=Q, x0=x0, p0=P0[None])
    rts = track_rts(BOX, r, t, sigma=SIGMA, q=Q, x0=x0, p0=P0[None])
    batch = smooth_gtsam(BOX, r, t, sigma=SIGMA, q=Q, covariance=False)
    isam = smooth_gtsam(BOX, r, t, sigma=SIGMA, q=Q, mode="isam2", covariance=False)

    def rmse(res: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((res[:, 0] - truth[:, :3]) ** 2, axis=1))))

    assert rmse(rts.positions) < 0.8 * rmse(ekf.positions)
    assert rmse(batch.positions) < 0.8 * rmse(ekf.positions)
    assert np.max(np.abs(batch.positions - rts.positions)) < 0.05  # EKF linearisation vs iterated batch
    assert np.max(np.abs(isam.positions - batch.positions)) < 0.01
    assert ekf.velocities.shape == (n, 1, 3) and batch.method == "gtsam-batch"


def test_cv_factor_jacobians_match_central_differences() -> None:
    import gtsam

    rng = np.random.default_rng(4)
    dt = 0.3
    fac = cv_factor(0, 0, dt, Q)
    keys = list(fac.keys())
    vals = rng.normal(size=12)

    def err(v: np.ndarray) -> np.ndarray:
        values = gtsam.Values()
        for i, key in enumerate(keys):
            values.insert(key, v[3 * i : 3 * i + 3])
        return np.asarray(fac.unwhitenedError(values))

    num = central_difference_jacobian(err, vals)
    values = gtsam.Values()
    for i, key in enumerate(keys):
        values.insert(key, vals[3 * i : 3 * i + 3])
    lin = fac.linearize(values)
    a_mat, _b = lin.jacobian()
    # linearize() whitens by Q^-1/2: undo it with the noise model's square-root information
    whiten = np.linalg.cholesky(np.linalg.inv(cv_process_noise(dt, Q))).T
    np.testing.assert_allclose(np.linalg.solve(whiten, a_mat), num, atol=1e-6)


def test_gating_rejects_an_outlier_and_robust_update_downweights() -> None:
    ekf = ClusterEkf(BOX, np.array([[10.0, 10.0, 4.0, 0, 0, 0]]), P0[None] * 0.1)
    d = float(np.linalg.norm(BOX[0] - [10.0, 10.0, 4.0]))
    before = ekf.state.copy()
    res = ekf.update_anchor(0, 0, d + 5.0, SIGMA)
    assert not res.accepted and res.nis > chi2.ppf(0.999, 1)
    np.testing.assert_array_equal(ekf.state, before)
    plain = ClusterEkf(BOX, before, P0[None] * 0.1, gate_prob=None)
    robust = ClusterEkf(BOX, before, P0[None] * 0.1, gate_prob=None, robust=True)
    a = plain.update_anchor(0, 0, d + 0.3, SIGMA)
    b = robust.update_anchor(0, 0, d + 0.3, SIGMA)
    assert a.weight == 1.0 and 0.0 < b.weight < 1.0
    assert np.linalg.norm(robust.state[0, :3] - before[0, :3]) < np.linalg.norm(
        plain.state[0, :3] - before[0, :3]
    )


def test_cluster_filter_tracks_a_uav_with_two_anchors_through_its_neighbours() -> None:
    rng = np.random.default_rng(5)
    n, k = 150, 4
    starts = [np.array([6 + 3 * u, 8.0, 3.0 + 0.5 * u, 0.3, 0.2, 0.0]) for u in range(k)]
    truth = np.stack([cv_truth(rng, n, DT, 0.2, s) for s in starts], axis=1)  # (N, K, 6)
    r = ranges_to(BOX, truth[..., :3], rng, SIGMA)
    r[:, 0, 2:] = np.nan  # UAV 0 hears two anchors only
    q = np.linalg.norm(truth[:, :, None, :3] - truth[:, None, :, :3], axis=-1) + rng.normal(
        0, SIGMA, (n, k, k)
    )
    t = np.arange(n) * DT
    x0 = truth[0] + rng.normal(0, 0.2, (k, 6)) * [1, 1, 1, 0, 0, 0]
    alone = track_ekf(BOX, r, t, sigma=SIGMA, q=0.2, x0=x0)
    coop = track_ekf(BOX, r, t, q, sigma=SIGMA, q=0.2, x0=x0)
    e_alone = np.linalg.norm(alone.positions[-50:, 0] - truth[-50:, 0, :3], axis=1).mean()
    e_coop = np.linalg.norm(coop.positions[-50:, 0] - truth[-50:, 0, :3], axis=1).mean()
    assert e_coop < 0.15 and e_coop < 0.5 * e_alone
    assert np.all(np.isfinite(coop.nis_inter[:, 0, 1]))


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"times": np.array([0.0, 0.2, 0.1])}, GeometryError, "times decrease"),
        ({"times": np.zeros(2)}, GeometryError, "times have shape"),
        ({"ranges": np.ones((3, 1, 5))}, GeometryError, "ranges have shape"),
        ({"gate_prob": 1.5}, ConfigError, "gate_prob"),
        ({"q": -1.0}, ConfigError, "q is"),
        ({"x0": np.zeros((2, 6))}, GeometryError, "x0 has shape"),
        ({"inter_ranges": np.ones((3, 2, 2))}, GeometryError, "inter_ranges have shape"),
    ],
)
def test_bad_inputs_raise(kwargs: dict[str, object], error: type[Exception], match: str) -> None:
    args: dict[str, object] = {
        "anchors": BOX,
        "ranges": np.full((3, 1, 8), 10.0),
        "times": np.array([0.0, 0.1, 0.2]),
        "x0": np.array([[10.0, 10.0, 4.0, 0, 0, 0]]),
    }
    args.update(kwargs)
    with pytest.raises(error, match=match):
        run_ekf(**args)  # type: ignore[arg-type]


def test_a_lost_track_restarts_from_the_epoch_fix_and_the_smoother_keeps_the_segments_apart() -> None:
    from uwbswarm.tracking.track import rts_smooth, run_ekf

    rng = np.random.default_rng(21)
    t = np.arange(40.0)
    truth = np.where((t < 20)[:, None], [[4.0, 4.0, 2.0]], [[14.0, 8.0, 5.0]])  # a 11 m jump at t = 20
    r = ranges_to(BOX, truth[:, None, :], rng, 0.05)
    kept = run_ekf(BOX, r, t, sigma=0.05, q=0.01, x0=truth[:1])
    lost = run_ekf(BOX, r, t, sigma=0.05, q=0.01, x0=truth[:1], restart=False)
    assert kept.restarts is not None and kept.restarts[20, 0] and kept.restarts.sum() == 1
    err_kept = np.linalg.norm(kept.x_filt[:, :3] - truth, axis=1)
    err_lost = np.linalg.norm(lost.x_filt[:, :3] - truth, axis=1)
    assert err_kept[20:].max() < 0.3 and err_lost[25:].min() > 1.0  # without a restart every range is gated
    smooth = rts_smooth(kept).positions[:, 0]
    np.testing.assert_array_less(np.linalg.norm(smooth - truth, axis=1), 0.3)  # nothing leaks across t = 20
    # The public wrappers pass the option through.
    np.testing.assert_allclose(track_rts(BOX, r, t, sigma=0.05, q=0.01, x0=truth[:1]).positions[:, 0], smooth)
    assert (
        np.linalg.norm(
            track_ekf(BOX, r, t, sigma=0.05, q=0.01, x0=truth[:1], restart=False).positions[-1, 0] - truth[-1]
        )
        > 1.0
    )
