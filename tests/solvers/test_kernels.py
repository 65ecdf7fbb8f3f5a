"""The compiled per-fix loops against plain NumPy versions of the same quantities."""

from __future__ import annotations

import numpy as np
import pytest
from solver_scenes import BOX, ranges_to

from uwbswarm.errors import GeometryError
from uwbswarm.geometry import cond_sym, inv_sym
from uwbswarm.solvers import FixStatus, solve_gauss_newton, solve_lls
from uwbswarm.solvers.gauss_newton import lm_iterate
from uwbswarm.solvers.linear import linear_initial, mask_patterns
from uwbswarm.solvers.result import finish, information_matrix, model_distances, prepare

SAME = 1e-9  # relative agreement of two computations of one quantity
SAME_M = 1e-7  # positions from two LM loops that stop at step 1e-10 m


def _noisy(seed: int, n: int = 400, missing: float = 0.15) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pts = rng.uniform([1, 1, 0.5], [17, 11, 7.5], (n, 3))
    r = ranges_to(BOX, pts) + rng.normal(0, 0.1, (n, 8))
    r[rng.random(r.shape) < missing] = np.nan
    return pts, r


@pytest.mark.parametrize("height", [None, 1.5])
def test_compiled_lm_equals_numpy_lm(height: float | None) -> None:
    _, r = _noisy(1)
    prob = prepare(BOX, r, 0.1, height)
    x0, _ = linear_initial(prob)
    w = prob.weights()

    def plain(res: np.ndarray, s: np.ndarray) -> np.ndarray:  # IRLS with the LS weights: NumPy LM loop
        return 1.0 / (s * s)

    start = x0.copy()
    xk, ik, ck = lm_iterate(prob, x0, w, 30, 1e-10)
    np.testing.assert_array_equal(x0, start)  # the starting points are not overwritten
    xn, _, cn = lm_iterate(prob, x0, w, 30, 1e-10, weight_fn=plain)
    ok = np.isfinite(xn).all(axis=1)
    assert ok.sum() > 300
    np.testing.assert_allclose(xk[ok], xn[ok], atol=SAME_M)
    assert np.array_equal(np.isfinite(xk).all(axis=1), ok)
    assert np.mean(ck[ok] == cn[ok]) > 0.98  # the same fixes converge (2-D has a few slow ones)
    assert (ik[ok] >= 1).all() and (ik[~ok] == 0).all()


def test_a_fix_started_in_coplanar_anchors_plane_still_converges_in_it() -> None:
    """Over a ground robot's four responders the closed-form fix of a tag in their plane often lies in it,
    where no range sees the plane's normal and the normal matrix is singular. Before, the NaN step ended the
    fix at its start, with residuals 2.6x the least-squares ones (0.21 against 0.08 m RMS on 0.13 m noise).
    The compiled loop solves anchors at one height in (x, y, h²) and reaches the least-squares fix; the
    NumPy loop (IRLS) holds the height in the plane, steps off it where the plane is a saddle, and comes
    near it."""
    from scipy.optimize import least_squares

    plate = np.array([[2.69, 2.40, 0.21], [3.75, 2.39, 0.21], [3.77, 3.29, 0.21], [2.70, 3.29, 0.21]])
    truth = np.array([3.6, 1.0, 0.21])
    rng = np.random.default_rng(1)
    r = ranges_to(plate, truth[None]) + rng.normal(0.0, 0.13, (200, 4))
    prob = prepare(plate, r, 0.13)
    x0, _ = linear_initial(prob)
    normal = np.linalg.svd(prob.a - prob.a.mean(axis=0))[2][2]
    in_plane = np.abs((x0 - prob.a.mean(axis=0)) @ normal) < 1e-9
    assert in_plane.mean() > 0.3  # the case at hand: starts in the plane
    w = prob.weights()
    xk, _, ck = lm_iterate(prob, x0, w, 20, 1e-8)
    xn, _, _ = lm_iterate(prob, x0, w, 20, 1e-8, weight_fn=lambda res, s: 1.0 / (s * s))
    assert ck.mean() > 0.99

    def rms(res: np.ndarray) -> float:
        return float(np.sqrt(np.mean(res**2)))

    got = rms(r - model_distances(prob, xk))
    best = []
    for row in r:
        fits = [
            least_squares(lambda p, row=row: row - np.linalg.norm(p - plate, axis=1), [3.6, 1.0, z]).fun
            for z in (0.3, 1.0, 2.0)
        ]
        best.append(min(fits, key=lambda f: float(f @ f)))
    assert got < 1.01 * rms(np.array(best))
    assert rms(r - model_distances(prob, xn)) < 1.2 * rms(np.array(best))
    fix = solve_gauss_newton(plate, r, 0.13)
    assert rms(r - ranges_to(plate, fix.positions)) < 1.01 * rms(np.array(best))


def test_anchors_a_millimetre_off_one_height_still_give_fixes_near_the_tag() -> None:
    """Four responders, one of them 1 mm higher than the others (a survey's rounding): the linear start's
    height came from that millimetre, hundreds of metres off, and Gauss-Newton did not come back (the noise
    scale measured from such fixes read 200 m). The start now takes its height from the ranges."""
    plate = np.array([[2.69, 2.40, 0.21], [3.75, 2.39, 0.211], [3.77, 3.29, 0.21], [2.70, 3.29, 0.21]])
    truth = np.array([3.6, 1.0, 1.15])
    rng = np.random.default_rng(2)
    r = ranges_to(plate, truth[None]) + rng.normal(0.0, 0.13, (300, 4))
    fix = solve_gauss_newton(plate, r, 0.13)
    flat = solve_gauss_newton(plate * [1, 1, 0] + [0, 0, 0.21], r, 0.13)  # the same at one height

    def off(positions: np.ndarray) -> np.ndarray:  # from the tag or its mirror below the plate
        return np.minimum(
            np.linalg.norm(positions - truth, axis=1),
            np.linalg.norm(positions - truth * [1, 1, -1] - [0, 0, 0.42], axis=1),
        )

    assert np.abs(fix.positions).max() < 10.0  # it was 1858 m, the median fix 154 m off
    assert np.median(off(fix.positions)) < 1.1 * np.median(off(flat.positions))
    assert np.quantile(off(fix.positions), 0.95) < 1.5
    assert np.sqrt(np.mean((r - ranges_to(plate, fix.positions)) ** 2)) < 0.2  # it was 257 m


def test_compiled_lm_never_increases_the_cost_and_respects_max_iter() -> None:
    _, r = _noisy(2, missing=0.0)
    prob = prepare(BOX, r, 0.1)
    x0 = prob.from_world(np.full((prob.b, 3), 9.0) + np.array([0.0, 0.0, -5.0]))  # far start
    w = prob.weights()

    def cost(x: np.ndarray) -> np.ndarray:
        return np.nansum(w * (prob.d - model_distances(prob, x)) ** 2, axis=1)

    prev = cost(x0)
    x = x0
    for k in (1, 2, 3, 5, 8):
        x, iters, _ = lm_iterate(prob, x0, w, k, 1e-12)
        assert (iters <= k).all()
        now = cost(x)
        assert (now <= prev * (1 + 1e-12)).all()
        prev = now


@pytest.mark.parametrize("height", [None, 2.0])
def test_finish_kernel_equals_numpy_information(height: float | None) -> None:
    _, r = _noisy(3)
    prob = prepare(BOX, r, 0.1, height)
    x0, _ = linear_initial(prob)
    x, _, _ = lm_iterate(prob, x0, prob.weights(), 20, 1e-9)
    used = prob.valid & np.isfinite(x).all(axis=1, keepdims=True)
    res = finish(prob, x, used, np.zeros(prob.b, np.int64), "gn")
    ok = np.isfinite(x).all(axis=1)
    w = np.where(used, prob.weights(), 0.0)
    info = information_matrix(prob, np.nan_to_num(x), w, model_distances(prob, np.nan_to_num(x)))
    inv, _ = inv_sym(info)
    d = prob.dims
    np.testing.assert_allclose(res.covariance[ok][:, :d, :d], inv[ok], rtol=SAME, atol=1e-15)
    np.testing.assert_allclose(res.condition[ok], cond_sym(info[ok]), rtol=1e-7)
    assert np.isnan(res.covariance[~ok]).all() and np.isnan(res.positions[~ok]).all()
    if height is not None:
        assert (res.covariance[ok][:, 2, :] == 0).all() and (res.positions[ok][:, 2] == height).all()
    resid = np.where(used, prob.d - model_distances(prob, x), np.nan)
    np.testing.assert_allclose(res.residuals, resid, rtol=SAME, atol=1e-12)
    np.testing.assert_allclose(res.cost[ok], np.nansum(resid[ok] ** 2 / 0.01, axis=1), rtol=SAME)
    assert (res.n_used == used.sum(axis=1)).all()


def test_linear_map_equals_lstsq_per_fix() -> None:
    _, r = _noisy(4, n=200, missing=0.3)
    res = solve_lls(BOX, r, 0.1)
    for i in range(len(r)):
        v = np.isfinite(r[i]) & (r[i] > 0)
        if v.sum() < 5:
            continue
        a = BOX[v]
        gam = np.concatenate([-2 * a, np.ones((len(a), 1))], axis=1)
        sol = np.linalg.lstsq(gam, r[i, v] ** 2 - (a * a).sum(1), rcond=None)[0]
        np.testing.assert_allclose(res.positions[i], sol[:3], atol=1e-8)
        # Linear propagation of var(d^2) = 4 d^2 s^2 + 2 s^4 through the pseudo-inverse.
        g = np.linalg.pinv(gam)[:3]
        v2 = 4 * r[i, v] ** 2 * 0.01 + 2 * 1e-4
        np.testing.assert_allclose(res.covariance[i], (g * v2) @ g.T, rtol=1e-7, atol=1e-12)


def test_scalar_sigma_stays_a_view_and_bad_ranges_are_missing() -> None:
    r = ranges_to(BOX, np.array([[5.0, 5.0, 3.0]] * 4))
    r[0, 1], r[1, 2], r[2, 3], r[3, 4] = 0.0, -1.0, np.inf, np.nan
    prob = prepare(BOX, r, 0.2)
    assert prob.sigma.strides == (0, 0) and prob.sigma.shape == (4, 8)
    assert not prob.valid[[0, 1, 2, 3], [1, 2, 3, 4]].any() and prob.valid.sum() == 28
    assert np.isnan(prob.d[~prob.valid]).all()
    w = prob.weights()
    assert (w[prob.valid] == pytest.approx(25.0)) and (w[~prob.valid] == 0).all()
    pats, inv = mask_patterns(prob.valid)
    assert len(pats) == 4 and (pats[inv] == prob.valid).all()
    res = solve_gauss_newton(BOX, r, 0.2)
    np.testing.assert_allclose(res.positions, [[5.0, 5.0, 3.0]] * 4, atol=1e-9)
    assert (res.n_used == 7).all() and (res.status == FixStatus.OK).all()
    with pytest.raises(GeometryError, match="sigma must be positive"):
        prepare(BOX, r, -0.1)
    with pytest.raises(GeometryError, match="sigma must be positive"):
        prepare(BOX, r, np.where(np.arange(8) == 3, 0.0, 0.1))


def test_many_anchors_use_the_chunked_numpy_patterns() -> None:
    rng = np.random.default_rng(6)
    anchors = rng.uniform(-10, 10, (14, 3))
    pts = rng.uniform(-3, 3, (300, 3))
    r = ranges_to(anchors, pts)
    r[rng.random(r.shape) < 0.3] = np.nan  # thousands of patterns: the per-fix normal equations
    res = solve_lls(anchors, r)
    ok = np.isfinite(r).sum(axis=1) >= 5
    np.testing.assert_allclose(res.positions[ok], pts[ok], atol=1e-6)


_CONCURRENT = """
import numpy as np
from concurrent.futures import ThreadPoolExecutor
from uwbswarm.solvers import _jit, solve
_jit.SERIAL_BELOW = 1000  # the 2,000-fix batches run the parallel loops
a = np.array([[0,0,0],[18,0,0],[18,12,0],[0,12,0],[0,0,7.9],[18,0,7.9],[18,12,7.9],[0,12,7.9]], float)
rng = np.random.default_rng(0)
r = np.linalg.norm(rng.uniform(1, 7, (4, 2000, 1, 3)) - a, axis=-1)
one = [solve(a, x).positions for x in r]
with ThreadPoolExecutor(4) as pool:
    many = list(pool.map(lambda x: solve(a, x).positions, list(r) * 3))
assert all(np.array_equal(m, one[i % 4]) for i, m in enumerate(many))
print("ok")
"""


@pytest.mark.parametrize("layer", ["default", "workqueue", None])  # None: the layer uwbswarm picks
def test_solvers_from_several_threads_at_once(layer: str | None) -> None:
    # numba's workqueue layer aborts on concurrent parallel launches unless they are serialised.
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    if layer is not None:
        env["NUMBA_THREADING_LAYER"] = layer
    out = subprocess.run(
        [sys.executable, "-c", _CONCURRENT], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"


@pytest.mark.parametrize("method", ["lls", "anchor-ref", "wls", "closed-form", "gn", "auto", "robust"])
def test_empty_batches(method: str) -> None:
    from uwbswarm.solvers import solve

    for lead in ((0,), (0, 5)):
        res = solve(BOX, np.zeros((*lead, 8)), method)
        assert res.positions.shape == (*lead, 3) and res.covariance.shape == (*lead, 3, 3)
        assert res.status.shape == lead and res.residuals.shape == (*lead, 8)


@pytest.mark.parametrize(
    ("loss", "asymmetric", "height"), [("cauchy", False, None), ("huber", True, None), ("tukey", False, 1.5)]
)
def test_compiled_irls_equals_numpy_irls(loss: str, asymmetric: bool, height: float | None) -> None:
    from uwbswarm.solvers.loss import Loss
    from uwbswarm.solvers.robust import _irls, loss_weights

    _, r = _noisy(7)
    rng = np.random.default_rng(7)
    r[np.arange(len(r)), rng.integers(0, 8, len(r))] += rng.uniform(0.3, 1.5, len(r))  # one NLOS range
    prob = prepare(BOX, r, 0.1, height)
    x0, _ = linear_initial(prob)

    def weights(res: np.ndarray, s: np.ndarray) -> np.ndarray:
        return loss_weights(res, s, loss, asymmetric)

    xn, iters_n, conv_n = lm_iterate(prob, x0, prob.weights(), 60, 1e-7, weight_fn=weights)
    xk, iters_k, conv_k = _irls(prob, x0, Loss.parse(loss), asymmetric, 60, 1e-7)
    ok = np.isfinite(xn).all(axis=1)
    assert ok.sum() > 300 and np.array_equal(np.isfinite(xk).all(axis=1), ok)
    # Both stop at a step below tol = 1e-7 m; the NumPy loop goes on stepping converged fixes while most of
    # the batch iterates, which can move a fix whose Tukey weight drops out on the way.
    near = np.abs(xk[ok] - xn[ok]).max(axis=1) <= 10 * 1e-7
    assert near.mean() > 0.99 and np.abs(xk[ok] - xn[ok]).max() < 1e-3
    # The NumPy loop goes on iterating a converged fix until enough of the batch has converged.
    assert (iters_k[ok] <= iters_n[ok] + 1).all() and np.mean(conv_k[ok] == conv_n[ok]) > 0.98


def test_numpy_versions_of_the_small_loops_equal_the_compiled_ones() -> None:
    from uwbswarm.solvers import _elementwise as k

    rng = np.random.default_rng(10)
    d = rng.uniform(-1, 10, (500, 8))
    d[rng.random(d.shape) < 0.1] = np.nan
    d[rng.random(d.shape) < 0.05] = np.inf
    results = []
    for build in ("small", "serial"):

        def run(kernel, *args, build=build):  # type: ignore[no-untyped-def]
            return (kernel if build == "small" else kernel.serial)(*args)

        valid = np.empty(d.shape, dtype=bool)
        bad = run(k.valid_ranges_kernel, d, valid)
        clean = np.empty_like(d)
        run(k.masked_copy_kernel, d, valid, clean)
        codes, seen = np.empty(len(d), dtype=np.int64), np.zeros(256, dtype=bool)
        run(k.pattern_codes_kernel, valid, codes, seen)
        looked = np.empty(len(d), dtype=np.int64)
        run(k.lookup_kernel, np.arange(256) * 3, codes, looked)
        counts = np.empty(len(d), dtype=np.int64)
        run(k.row_counts_kernel, valid, counts)
        results.append((bad, valid, clean, codes, seen, looked, counts))
    (bad, valid, clean, codes, seen, looked, counts), other = results
    assert bad == other[0] == (~valid).sum() and 0 < bad < d.size
    for a, b in zip(results[0][1:], other[1:], strict=True):
        np.testing.assert_array_equal(a, b)
    assert (counts == valid.sum(axis=1)).all() and (looked == 3 * codes).all() and seen[codes].all()
    assert np.isnan(clean[~valid]).all() and (clean[valid] == d[valid]).all()


def test_cached_pattern_maps_give_the_fresh_fixes() -> None:
    from uwbswarm.solvers import linear

    _, r = _noisy(9, n=300, missing=0.3)
    linear._MAP_TABLES.clear()
    whole = solve_lls(BOX, r, 0.1)  # computes every pattern's map
    one_by_one = [solve_lls(BOX, row, 0.1) for row in r[:60]]  # each from the table
    shifted = solve_lls(BOX + 1e-3, r[:60], 0.1)  # another geometry: its own table
    for i, res in enumerate(one_by_one):
        np.testing.assert_allclose(res.positions, whole.positions[i], atol=1e-9, equal_nan=True)
        assert res.status == whole.status[i]
        if res.status == FixStatus.OK:  # (a singular pattern's inverse is rounding noise)
            np.testing.assert_allclose(res.covariance, whole.covariance[i], rtol=1e-9, atol=1e-15)
    assert len(linear._MAP_TABLES) == 2
    assert not np.allclose(shifted.positions, whole.positions[:60], equal_nan=True)


def test_a_full_pattern_table_starts_again_with_every_pattern_of_the_batch(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Past its row cap a geometry's table starts again; it must hold the batch's old patterns too (they
    were looked up in the new table and raised KeyError)."""
    from uwbswarm.solvers import linear

    monkeypatch.setattr(linear, "_MAX_TABLE_ROWS", 40)
    _, r = _noisy(12, n=400, missing=0.35)
    linear._MAP_TABLES.clear()
    whole = solve_lls(BOX, r, 0.1)  # many patterns: the table restarts within this batch already
    codes = np.unique(np.isfinite(r) @ (1 << np.arange(8)), return_index=True)[1]
    first, later = codes[:30], codes[30:60]
    linear._MAP_TABLES.clear()
    solve_lls(BOX, r[first], 0.1)
    mixed = np.concatenate([first[:5], later])  # 5 known patterns and 30 new ones: past the cap
    again = solve_lls(BOX, r[mixed], 0.1)
    np.testing.assert_allclose(again.positions, whole.positions[mixed], atol=1e-9, equal_nan=True)
