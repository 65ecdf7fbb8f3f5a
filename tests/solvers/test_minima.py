"""A fix's other minimum and its cost's profile (:mod:`uwbswarm.solvers.minima`), and the Newton-decrement
convergence rule (:func:`uwbswarm.solvers.gauss_newton.settled`)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from quality_scene import BOX, loop
from uwbswarm.estimate import Status
from uwbswarm.solvers import solve, solve_gauss_newton
from uwbswarm.solvers.minima import LIKELIER, SidePrior, other_minima, profile_widened

#: Three anchors in a tilted plane and a fourth just off it: a tag 1.5 m from that plane has a mirror image
#: whose range to the fourth differs by 2 h cos(angle) at most, h the fourth anchor's offset.
PLANE = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 2.0], [0.0, 8.0, 1.0]])
NORMAL = np.cross(PLANE[1] - PLANE[0], PLANE[2] - PLANE[0])
NORMAL /= np.linalg.norm(NORMAL)


def _scene(offset: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(anchors (4, 3), the tag, its mirror across the three anchors' plane); the fourth anchor ``offset``
    m off the plane, the tag 1.5 m off it on the other side."""
    fourth = np.array([5.0, 4.0, 1.5])
    fourth = fourth - ((fourth - PLANE[0]) @ NORMAL) * NORMAL + offset * NORMAL
    anchors = np.vstack([PLANE, fourth])
    centre = PLANE.mean(axis=0) + np.array([1.0, 0.5, 0.0])
    centre = centre - ((centre - PLANE[0]) @ NORMAL) * NORMAL
    tag = centre - 1.5 * NORMAL
    return anchors, tag, tag + 3.0 * NORMAL


def _ranges(anchors: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.linalg.norm(anchors - p, axis=-1)


def test_a_mirror_that_the_fourth_anchor_hardly_sees_is_ambiguous() -> None:
    anchors, tag, mirror = _scene(0.02)
    r = _ranges(anchors, tag)
    fix = solve_gauss_newton(anchors, r[None], sigma=0.1, x0=mirror)  # ends in the other valley
    assert fix.status[0] == Status.OK
    assert np.linalg.norm(fix.positions[0] - tag) > 2.0
    got = other_minima(anchors, r[None], fix, sigma=0.1)
    # The other valley fits better (exact ranges): the fix moves there, but not by LIKELIER times.
    assert got.moved[0] and got.ambiguous[0]
    assert got.fix.status[0] == Status.AMBIGUOUS
    np.testing.assert_allclose(got.fix.positions[0], tag, atol=1e-4)
    assert got.fix.cost[0] < 1e-8
    assert got.distance[0] == pytest.approx(3.0, abs=0.2)


def test_a_mirror_the_ranges_rule_out_is_left_and_a_fix_in_it_is_moved_out() -> None:
    anchors, tag, mirror = _scene(0.6)
    r = _ranges(anchors, tag)
    right = solve_gauss_newton(anchors, r[None], sigma=0.1)
    got = other_minima(anchors, r[None], right, sigma=0.1)
    assert not got.moved[0] and not got.ambiguous[0]
    assert got.fix.status[0] == Status.OK
    np.testing.assert_array_equal(got.fix.positions, right.positions)
    wrong = solve_gauss_newton(anchors, r[None], sigma=0.1, x0=mirror)
    if np.linalg.norm(wrong.positions[0] - tag) > 1.0:  # the mirror holds a valley of its own
        assert wrong.cost[0] > 2.0 * np.log(LIKELIER)
        moved = other_minima(anchors, r[None], wrong, sigma=0.1)
        assert moved.moved[0] and not moved.ambiguous[0]
        assert moved.fix.status[0] == Status.OK
        np.testing.assert_allclose(moved.fix.positions[0], tag, atol=1e-4)


def test_a_side_prior_rules_out_the_mirror() -> None:
    anchors, tag, _ = _scene(0.02)
    r = _ranges(anchors, tag)
    fix = solve_gauss_newton(anchors, r[None], sigma=0.1, x0=tag)
    assert np.linalg.norm(fix.positions[0] - tag) < 1e-4
    assert other_minima(anchors, r[None], fix, sigma=0.1).ambiguous[0]
    # The tag is on the side the normal does not point to.
    prior = SidePrior(PLANE[0], NORMAL, -1.0)
    got = other_minima(anchors, r[None], fix, sigma=0.1, prior=prior)
    assert not got.ambiguous[0] and got.fix.status[0] == Status.OK


def test_fixes_with_many_ranges_are_not_searched() -> None:
    rng = np.random.default_rng(5)
    p = loop(np.linspace(0, 20, 50))
    r = _ranges(BOX[None], p[:, None]) + rng.normal(0, 0.1, (50, 8))
    fix = solve(BOX, r, sigma=0.1)
    got = other_minima(BOX, r, fix, sigma=0.1)
    assert got.fix is fix and not got.moved.any() and np.isnan(got.distance).all()


def _coverage(fix, truth: np.ndarray) -> tuple[float, int]:  # type: ignore[no-untyped-def]
    ok = fix.status == Status.OK
    e = fix.positions[ok] - truth[ok]
    d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(fix.covariance[ok]), e)
    return float(np.mean(d2 <= chi2.ppf(0.95, 3))), int(ok.sum())


def test_the_profile_holds_what_the_linear_ellipse_misses() -> None:
    # Six anchors of a 12 x 9 m room, 0.3 m noise: the height is seen weakly and unevenly, and the linear
    # ellipse at the fixes held 85-91 % of the errors.
    rng = np.random.default_rng(1)
    truth = loop(np.linspace(0, 60, 2000))
    anchors = BOX[:6]
    r = _ranges(anchors[None], truth[:, None]) + rng.normal(0, 0.3, (len(truth), 6))
    fix = solve_gauss_newton(anchors, r, sigma=0.3)
    before, _ = _coverage(fix, truth)
    wide = profile_widened(anchors, r, fix, sigma=0.3)
    after, n = _coverage(wide.fix, truth)
    assert before < 0.91
    assert 0.935 <= after <= 0.98 and n > 0.9 * len(truth)
    assert wide.widened.mean() > 0.2
    # Only the covariance along the weakest direction grows: the positions stay.
    np.testing.assert_array_equal(wide.fix.positions, fix.positions)
    grown = np.linalg.eigvalsh(wide.fix.covariance - fix.covariance)
    assert grown.min() > -1e-9


def test_a_cost_that_is_nearly_quadratic_is_left_as_it_is() -> None:
    rng = np.random.default_rng(2)
    truth = loop(np.linspace(0, 20, 200))
    r = _ranges(BOX[None], truth[:, None]) + rng.normal(0, 0.02, (len(truth), 8))
    fix = solve_gauss_newton(BOX, r, sigma=0.02)
    wide = profile_widened(BOX, r, fix, sigma=0.02)
    change = np.abs(wide.fix.covariance - fix.covariance).max(axis=(1, 2)) / np.abs(fix.covariance).max(
        axis=(1, 2)
    )
    # What changes is the observed curvature against Gauss-Newton's (residuals of noise): a few per cent.
    assert np.median(change) < 0.03 and np.percentile(change, 90) < 0.08


def test_a_fix_whose_remaining_step_is_negligible_has_converged() -> None:
    rng = np.random.default_rng(1)
    truth = loop(np.linspace(0, 60, 2000))
    anchors = BOX[:6]
    r = _ranges(anchors[None], truth[:, None]) + rng.normal(0, 0.3, (len(truth), 6))
    fix = solve_gauss_newton(anchors, r, sigma=0.3)
    long = solve_gauss_newton(anchors, r, sigma=0.3, max_iter=500)
    # Linear convergence along the weak height: a step rule in metres left 22 % NOT_CONVERGED.
    assert np.mean(fix.status == Status.NOT_CONVERGED) < 0.10
    ok = fix.status == Status.OK
    moved = np.linalg.norm(long.positions[ok] - fix.positions[ok], axis=1)
    sigma = np.sqrt(np.linalg.eigvalsh(fix.covariance[ok])[:, -1])
    assert np.max(moved / sigma) < 0.05
