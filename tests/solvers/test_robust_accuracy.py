"""The robust default (``auto``): NLOS accuracy against the CRLB, clean-data identity, scoring, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest
from solver_scenes import BOX, ranges_to

from uwbswarm.errors import GeometryError
from uwbswarm.geometry import crlb
from uwbswarm.solvers import FixStatus, solve_gauss_newton, solve_robust
from uwbswarm.solvers import robust as robust_mod

SIGMA_M = 0.1
N_FIXES = 2000
# Seeded Monte Carlo on 2,000 fixes (the benchmark measures 1.12 / 1.73 on 20,000); the margins cover the
# sampling error of a heavy-tailed RMSE on this smaller sample.
K1_RATIO = 1.25  # RMSE / CRLB of the LOS subset, one biased anchor (issue target 1.2 on the benchmark)
K2_RATIO = 2.1  # ... two biased anchors (issue target 2.0)
CLEAN_LOSS = 0.03  # RMSE loss against Gauss-Newton on clean data (the 3 %)
IDENTICAL_M = 1e-12  # a fix with T <= penalty is the Gauss-Newton fix itself
W_TEST_RTOL = 0.05  # w_i^2 against the exact drop of T (the range model's curvature)


def _scene(seed: int, k: int, bias: tuple[float, float] = (0.3, 1.5)) -> tuple[np.ndarray, ...]:
    """Tags uniform in BOX, noise SIGMA_M, k random anchors per fix biased by U(bias)."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform([0, 0, 0], [18, 12, 7.9], (N_FIXES, 3))
    r = ranges_to(BOX, pts) + rng.normal(0, SIGMA_M, (N_FIXES, 8))
    bad = np.argsort(rng.random((N_FIXES, 8)), axis=1)[:, :k]
    faulty = np.zeros((N_FIXES, 8), dtype=bool)
    faulty[np.arange(N_FIXES)[:, None], bad] = True
    r = r + faulty * rng.uniform(*bias, (N_FIXES, 8))
    return pts, r, faulty


def _rmse(est: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est - truth) ** 2, axis=1))))


@pytest.mark.parametrize(("k", "limit"), [(1, K1_RATIO), (2, K2_RATIO)])
def test_nlos_rmse_near_los_crlb(k: int, limit: float) -> None:
    pts, r, faulty = _scene(20 + k, k)
    bound = np.sqrt(np.mean(crlb(BOX, pts, np.where(faulty, np.nan, SIGMA_M)).peb ** 2))
    res = solve_robust(BOX, r, SIGMA_M)
    assert _rmse(res.positions, pts) < limit * bound
    # Most biased ranges are identified, and far fewer good ones are taken for biased.
    assert (~res.used[faulty]).mean() > 0.8
    assert (~res.used[~faulty]).mean() < 0.05


def test_clean_data_is_gauss_newton_below_the_penalty() -> None:
    pts, r, _ = _scene(30, 0)
    gn = solve_gauss_newton(BOX, r, SIGMA_M)
    auto = solve_robust(BOX, r, SIGMA_M)
    assert _rmse(auto.positions, pts) <= (1 + CLEAN_LOSS) * _rmse(gn.positions, pts)
    below = gn.cost <= robust_mod.EXCLUSION_PENALTY
    assert below.mean() > 0.9
    np.testing.assert_allclose(auto.positions[below], gn.positions[below], atol=IDENTICAL_M)
    assert (auto.n_used[below] == 8).all()


@pytest.mark.parametrize("staged_from", [0, 10**9])  # the staged trial of single faults, and all at once
def test_pruning_does_not_change_the_choice(monkeypatch: pytest.MonkeyPatch, staged_from: int) -> None:
    _, r, _ = _scene(40, 1)
    r = r[:400]
    monkeypatch.setattr(robust_mod, "STAGED_FROM", staged_from)
    pruned = solve_robust(BOX, r, SIGMA_M)
    monkeypatch.setattr(robust_mod, "PRUNE_FRACTION", 0.0)  # try every single-range subset
    monkeypatch.setattr(robust_mod, "SCORE_MARGIN", np.inf)
    full = solve_robust(BOX, r, SIGMA_M)
    np.testing.assert_array_equal(pruned.used, full.used)
    np.testing.assert_allclose(pruned.positions, full.positions, atol=IDENTICAL_M)


def test_w_test_statistic_is_the_drop_of_t() -> None:
    _, r, _ = _scene(50, 0)
    r = r[:50].copy()
    r[:, 2] += 0.8
    prob = robust_mod.prepare(BOX, r, SIGMA_M)
    x = prob.from_world(solve_gauss_newton(BOX, r, SIGMA_M).positions)
    w2 = robust_mod._normalised_residuals_sq(prob.at, prob.offset, prob.d, prob.weights(), robust_mod.as3(x))
    t = solve_gauss_newton(BOX, r, SIGMA_M).cost
    without = solve_gauss_newton(BOX, np.where(np.arange(8) == 2, np.nan, r), SIGMA_M).cost
    np.testing.assert_allclose(w2[:, 2], t - without, rtol=W_TEST_RTOL)


def test_nlos_prior_refuses_to_explain_a_short_range_as_nlos() -> None:
    pts, r, _ = _scene(60, 0)
    r = r[:300].copy()
    r[:, 5] -= 1.0  # a range 10 sigma too short: not NLOS-shaped
    prior = solve_robust(BOX, r, SIGMA_M)
    free = solve_robust(BOX, r, SIGMA_M, nlos_prior=False)
    assert (~free.used[:, 5]).mean() > 0.95 and (free.status == FixStatus.OK).mean() > 0.95
    # With the one-sided prior no hypothesis explains the data: the fallback IRLS, flagged.
    assert (prior.status == FixStatus.INCONSISTENT).mean() > 0.9
    assert _rmse(prior.positions, pts[:300]) < 0.5  # the Cauchy fallback still bounds the damage


def test_missing_ranges_and_two_d_mode() -> None:
    pts, r, faulty = _scene(70, 1)
    r = r[:300].copy()
    r[:, 0] = np.nan  # 7 ranges: at most one can be left out
    res = solve_robust(BOX, r, SIGMA_M)
    assert (res.n_used >= 6).all() and not res.used[:, 0].any()
    flat = pts[:300].copy()
    flat[:, 2] = 4.0
    r2 = ranges_to(BOX, flat) + 0.5 * faulty[:300]
    res2 = solve_robust(BOX, r2, SIGMA_M, height=4.0)
    assert np.abs(res2.positions - flat).max() < 1e-6  # noise-free 2-D: the fault is found exactly


@pytest.mark.parametrize("penalty", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_penalty(penalty: float) -> None:
    with pytest.raises(GeometryError, match="penalty"):
        solve_robust(BOX, np.ones((2, 8)), penalty=penalty)


def test_bad_alpha() -> None:
    with pytest.raises(GeometryError, match="alpha"):
        solve_robust(BOX, np.ones((2, 8)), alpha=0.0)


def test_many_anchors_greedy_exclusion() -> None:
    # M > 10 takes the greedy search: on clean data it must keep Gauss-Newton's accuracy (a drop is taken
    # only when it lowers the score), and with one biased anchor it must still find it.
    rng = np.random.default_rng(40)
    anchors = rng.uniform(-10, 10, (12, 3))
    pts = rng.uniform(-4, 4, (N_FIXES, 3))
    clean = ranges_to(anchors, pts) + rng.normal(0, SIGMA_M, (N_FIXES, 12))
    gn = solve_gauss_newton(anchors, clean, SIGMA_M)
    auto = solve_robust(anchors, clean, SIGMA_M)
    assert _rmse(auto.positions, pts) <= (1 + CLEAN_LOSS) * _rmse(gn.positions, pts)
    assert (auto.n_used == 12).mean() > 0.95
    faulty = np.zeros(clean.shape, dtype=bool)
    faulty[np.arange(N_FIXES), rng.integers(0, 12, N_FIXES)] = True
    biased = clean + faulty * rng.uniform(0.5, 1.5, clean.shape)
    res = solve_robust(anchors, biased, SIGMA_M)
    bound = np.sqrt(np.mean(crlb(anchors, pts, np.where(faulty, np.nan, SIGMA_M)).peb ** 2))
    assert _rmse(res.positions, pts) < K1_RATIO * bound
    assert (~res.used[faulty]).mean() > 0.8 and (~res.used[~faulty]).mean() < 0.05
