"""Every solver: exact recovery, invariances, monotone cost, robust vs GN, statuses, bad inputs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from solver_scenes import BOX, random_scene, ranges_to

from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.geometry import central_difference_jacobian, crlb
from uwbswarm.solvers import (
    FixStatus,
    Method,
    loss_weights,
    mask_patterns,
    range_jacobian,
    range_residuals,
    solve,
    solve_closed_form,
    solve_gauss_newton,
    solve_robust,
)

EXACT_M = 1e-6  # noise-free recovery
INVARIANCE_M = 1e-6  # same data in another frame / order
COST_SLACK = 1e-9  # relative slack for "cost never increases"
JAC_ATOL = 1e-7
ROBUST_MEDIAN_M = 0.01  # robust vs GN on clean data (sigma 0.1 m): median difference
ROBUST_P99_M = 0.2  # ... and 99th percentile (about 3x the CRLB RMSE of this box)

ALL_METHODS = [m.value for m in Method]


def _solve_exact(method: str, anchors: np.ndarray, ranges: np.ndarray, **kw: object):  # type: ignore[no-untyped-def]
    # The closed form removes the squaring bias sigma^2; on noise-free data give it a (near) zero sigma.
    sigma = 1e-9 if method == "closed-form" else None
    return solve(anchors, ranges, method=method, sigma=sigma, **kw)  # type: ignore[arg-type]


@pytest.mark.parametrize("method", ALL_METHODS)
@given(seed=st.integers(0, 2**31 - 1), m=st.integers(5, 10))
@settings(deadline=None, max_examples=40)
def test_noise_free_recovery(method: str, seed: int, m: int) -> None:
    anchors, pts = random_scene(seed, m)
    res = _solve_exact(method, anchors, ranges_to(anchors, pts))
    np.testing.assert_allclose(res.positions, pts, atol=EXACT_M)
    assert (res.status == FixStatus.OK).all()
    assert res.positions.shape == pts.shape and res.residuals.shape == (len(pts), m)


@pytest.mark.parametrize("method", ALL_METHODS)
def test_noise_free_recovery_with_missing_and_batched(method: str) -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform([1, 1, 1], [17, 11, 7], (6, 4, 3))  # (N, K, 3)
    r = ranges_to(BOX, pts)
    r[0, 0, 2] = np.nan
    r[1, 2, [0, 5]] = 0.0  # zero = missing
    r[2, 3, 7] = -1.0  # negative = missing
    res = _solve_exact(method, BOX, r)
    assert res.positions.shape == (6, 4, 3) and res.covariance.shape == (6, 4, 3, 3)
    np.testing.assert_allclose(res.positions, pts, atol=EXACT_M)
    assert res.n_used[1, 2] == 6 and res.n_used[0, 0] == 7
    assert np.isnan(res.residuals[1, 2, 0]) and not res.used[2, 3, 7]


@pytest.mark.parametrize("method", ["lls", "wls", "closed-form", "gn", "auto", "robust", "anchor-ref"])
@given(seed=st.integers(0, 2**31 - 1))
@settings(deadline=None, max_examples=30)
def test_rigid_motion_and_anchor_order_invariance(method: str, seed: int) -> None:
    anchors, pts = random_scene(seed)
    rng = np.random.default_rng(seed)
    r = ranges_to(anchors, pts) + rng.normal(0, 0.1, (len(pts), len(anchors)))
    fix = solve(anchors, r, method=method)
    # An iteration stopped at its cap (a tag a few decimetres from an anchor) is where rounding left it, in
    # any frame; the invariance is that of the solution.
    done = fix.status != FixStatus.NOT_CONVERGED
    base = fix.positions[done]
    rot = Rotation.random(random_state=seed % 1000).as_matrix()
    shift = rng.uniform(-100, 100, 3)
    moved = solve(anchors @ rot.T + shift, r, method=method).positions[done]
    np.testing.assert_allclose(moved, base @ rot.T + shift, atol=INVARIANCE_M)
    if method == "anchor-ref":
        return  # differencing against the first anchor makes the reference anchor special, by design
    perm = rng.permutation(len(anchors))
    shuffled = solve(anchors[perm], r[:, perm], method=method).positions[done]
    np.testing.assert_allclose(shuffled, base, atol=INVARIANCE_M)


@given(seed=st.integers(0, 2**31 - 1))
@settings(deadline=None, max_examples=40)
def test_gauss_newton_cost_never_increases(seed: int) -> None:
    anchors, pts = random_scene(seed, n=20)
    rng = np.random.default_rng(seed)
    r = ranges_to(anchors, pts) + rng.normal(0, 0.3, (20, len(anchors)))
    r[:, 0] += rng.uniform(0, 3, 20)  # outliers make the problem non-trivial
    x0 = pts + rng.normal(0, 3.0, pts.shape)  # a poor start
    costs = [solve_gauss_newton(anchors, r, x0=x0, max_iter=k).cost for k in range(8)]
    for before, after in itertools.pairwise(costs):
        assert (after <= before * (1 + COST_SLACK)).all()


def test_gauss_newton_reaches_crlb_efficiency() -> None:
    rng = np.random.default_rng(7)
    pts = rng.uniform([0, 0, 0], [18, 12, 7.9], (3000, 3))
    sigma = 0.1
    r = ranges_to(BOX, pts) + rng.normal(0, sigma, (3000, 8))
    mse_bound = np.mean(crlb(BOX, pts, sigma).peb ** 2)
    for fn in (solve_gauss_newton, solve_closed_form):
        res = fn(BOX, r, sigma)
        eff = mse_bound / np.mean(np.sum((res.positions - pts) ** 2, axis=1))
        assert eff > 0.9, (fn.__name__, eff)
        # The reported covariance is honest: its mean trace matches the bound.
        tr = np.trace(res.covariance, axis1=1, axis2=2)
        assert abs(np.mean(tr) / mse_bound - 1) < 0.05


def test_robust_equals_gauss_newton_on_clean_data() -> None:
    rng = np.random.default_rng(8)
    pts = rng.uniform([0, 0, 0], [18, 12, 7.9], (2000, 3))
    r = ranges_to(BOX, pts) + rng.normal(0, 0.1, (2000, 8))
    gn = solve_gauss_newton(BOX, r, 0.1).positions
    auto = solve_robust(BOX, r, 0.1)
    # Fixes the test still finds inconsistent get the fallback IRLS (with all ranges): not GN by design.
    kept = (auto.n_used == 8) & (auto.status == FixStatus.OK)
    assert kept.mean() > 0.97  # exclusion (penalty 10.83 per range) rarely fires on clean data
    np.testing.assert_allclose(auto.positions[kept], gn[kept], atol=1e-9)
    for loss in ("huber", "cauchy", "tukey"):
        rob = solve_robust(BOX, r, 0.1, loss=loss, exclusion=False).positions
        diff = np.linalg.norm(rob - gn, axis=1)
        assert np.median(diff) < ROBUST_MEDIAN_M and np.quantile(diff, 0.99) < ROBUST_P99_M, loss


def test_robust_rejects_nlos_anchor() -> None:
    rng = np.random.default_rng(9)
    pts = rng.uniform([0, 0, 0], [18, 12, 7.9], (2000, 3))
    r = ranges_to(BOX, pts) + rng.normal(0, 0.1, (2000, 8))
    r[:, 3] += rng.uniform(0.3, 1.5, 2000)
    los = crlb(BOX, pts, np.where(np.arange(8) == 3, np.nan, 0.1))
    bound = np.sqrt(np.mean(los.peb**2))
    gn_rmse = np.sqrt(np.mean(np.sum((solve_gauss_newton(BOX, r).positions - pts) ** 2, 1)))
    for kw in ({}, {"asymmetric": True}):
        res = solve_robust(BOX, r, 0.1, **kw)  # type: ignore[arg-type]
        rmse = np.sqrt(np.mean(np.sum((res.positions - pts) ** 2, 1)))
        assert rmse < 1.3 * bound < gn_rmse, (kw, rmse, bound, gn_rmse)
        assert (~res.used[:, 3]).mean() > 0.8


def test_loss_weights() -> None:
    r = np.array([-1.0, 0.0, 0.05, 1.0])
    s = np.full(4, 0.1)
    hub = loss_weights(r, s, "huber")
    np.testing.assert_allclose(hub[1:3], 100.0)
    np.testing.assert_allclose(hub[3], 100.0 * 1.345 / 10)
    assert loss_weights(r, s, "tukey")[3] == 0.0
    asym = loss_weights(r, s, "cauchy", asymmetric=True)
    assert asym[0] == pytest.approx(100.0) and asym[3] < 99.0
    with pytest.raises(ConfigError, match="huber"):
        loss_weights(r, s, "l7")


def test_degenerate_statuses() -> None:
    pt = np.array([[6.0, 5.0, 3.0]])
    r = ranges_to(BOX, pt)
    few = r.copy()
    few[0, 3:] = np.nan
    for method in ALL_METHODS:
        res = solve(BOX, few, method=method)
        assert res.status[0] == FixStatus.TOO_FEW_RANGES and np.isnan(res.positions).all()
    # Coplanar anchors: the fix above the plane is returned and flagged.
    floor = BOX[:4]
    for method in ("lls", "wls", "closed-form", "gn", "auto"):
        res = solve(
            floor, ranges_to(floor, pt), method=method, sigma=1e-9 if method == "closed-form" else None
        )
        assert res.status[0] == FixStatus.COPLANAR_AMBIGUOUS, method
        np.testing.assert_allclose(res.positions, pt, atol=1e-5)
    below = pt * [1, 1, -1]
    res = solve(floor, ranges_to(floor, below), method="gn")
    np.testing.assert_allclose(res.positions, pt, atol=1e-5)  # the mirror image: why it is flagged
    assert solve(floor, ranges_to(floor, pt), method="anchor-ref").status[0] == FixStatus.SINGULAR
    # Collinear anchors: singular, no guess.
    line = np.array([[0, 0, 0], [5, 0, 0], [10, 0, 0], [15, 0, 0], [20, 0, 0]], dtype=float)
    for method in ALL_METHODS:
        res = solve(line, ranges_to(line, pt), method=method)
        assert res.status[0] == FixStatus.SINGULAR and np.isnan(res.positions).all(), method
    # Nearly coplanar anchors and a tag in their slab: z is barely observable, flagged with the condition.
    thin = BOX.copy()
    thin[4:, 2] = 1e-4
    res = solve(thin, ranges_to(thin, np.array([[6.0, 5.0, 5e-5]])), method="gn")
    assert res.status[0] == FixStatus.ILL_CONDITIONED and res.condition[0] > 1e8
    # GN iteration limit.
    res = solve_gauss_newton(BOX, r + 0.3, x0=[30.0, 30.0, 30.0], max_iter=1)
    assert res.status[0] == FixStatus.NOT_CONVERGED and not res.converged[0]


def test_two_d_mode_known_height() -> None:
    rng = np.random.default_rng(10)
    pts = rng.uniform([1, 1, 4.0], [17, 11, 4.0], (50, 3))
    r = ranges_to(BOX, pts)
    for method in ALL_METHODS:
        res = _solve_exact(method, BOX, r, height=4.0)
        np.testing.assert_allclose(res.positions, pts, atol=EXACT_M)
        assert (res.covariance[:, 2, :] == 0).all()
    r3 = r.copy()
    r3[:, 3:] = np.nan
    assert (solve(BOX, r3, method="gn", height=4.0).status == FixStatus.OK).all()  # 3 ranges suffice in 2-D
    r3[:, 2] = np.nan
    assert (solve(BOX, r3, method="gn", height=4.0).status == FixStatus.TOO_FEW_RANGES).all()


def test_sigma_forms_agree() -> None:
    rng = np.random.default_rng(11)
    pts = rng.uniform([0, 0, 0], [18, 12, 7.9], (20, 3))
    r = ranges_to(BOX, pts) + rng.normal(0, 0.1, (20, 8))
    a = solve_gauss_newton(BOX, r, 0.2)
    b = solve_gauss_newton(BOX, r, np.full((20, 8), 0.2))
    c = solve_gauss_newton(BOX, r, lambda d: np.full_like(d, 0.2))
    np.testing.assert_allclose(a.covariance, b.covariance)
    np.testing.assert_allclose(a.covariance, c.covariance)
    lin = solve_gauss_newton(BOX, r, lambda d: 0.05 + 0.01 * d)
    assert np.isfinite(lin.positions).all()
    sig = np.full(8, 0.1)
    sig[2] = np.nan  # NaN sigma: that anchor is not used
    assert (solve_gauss_newton(BOX, r, sig).n_used == 7).all()


def test_range_jacobian_matches_central_differences() -> None:
    rng = np.random.default_rng(12)
    x = rng.uniform([1, 1, 1], [17, 11, 7], (10, 3))
    r = ranges_to(BOX, x)
    num = central_difference_jacobian(lambda y: range_residuals(BOX, r, y), x)
    np.testing.assert_allclose(range_jacobian(BOX, x), num, atol=JAC_ATOL)


def test_mask_patterns() -> None:
    valid = np.array([[1, 1, 0], [1, 1, 0], [0, 1, 1], [1, 1, 1]], dtype=bool)
    pats, inv = mask_patterns(valid)
    np.testing.assert_array_equal(pats[inv], valid)
    assert len(pats) == 3


def test_bad_inputs() -> None:
    with pytest.raises(GeometryError, match=r"\(M, 3\)"):
        solve(np.zeros((4, 2)), np.ones((1, 4)))
    with pytest.raises(GeometryError, match="expected"):
        solve(BOX, np.ones((3, 7)))
    with pytest.raises(GeometryError, match="non-finite"):
        solve(np.where(BOX == 18, np.nan, BOX), np.ones((1, 8)))
    with pytest.raises(GeometryError, match="positive"):
        solve(BOX, np.ones((1, 8)), sigma=-0.1)
    with pytest.raises(ConfigError, match="closed-form"):
        solve(BOX, np.ones((1, 8)), method="newton")
    with pytest.raises(GeometryError, match="x0"):
        solve_gauss_newton(BOX, np.ones((2, 8)), x0=np.zeros((3, 3)))
    with pytest.raises(GeometryError, match="max_iter"):
        solve_gauss_newton(BOX, np.ones((2, 8)), max_iter=-1)
    with pytest.raises(GeometryError, match="alpha"):
        solve_robust(BOX, np.ones((2, 8)), alpha=2.0)
    assert Method.parse("closed_form") is Method.CLOSED_FORM
