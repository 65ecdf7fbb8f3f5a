"""The compiled rounds of the fault exclusion against a plain enumeration of the single-fault hypotheses."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import chdtri, log_ndtr
from solver_scenes import ranges_to

from uwbswarm.solvers import _jit, _kernels, solve_gauss_newton, solve_robust
from uwbswarm.solvers import robust as robust_mod
from uwbswarm.solvers._exclusion import log_ndtr as compiled_log_ndtr

SIGMA_M = 0.1
# Six anchors: k = 1 is the only exclusion level in 3-D ((6 - 3 - 1) // 2) and in 2-D (6 - 2 - 2 - ...).
# Five lie in z = 0, so leaving out the sixth leaves a coplanar subset (the mirror-ambiguous LLS start).
SIX = np.array([[0, 0, 0], [12, 0, 0], [12, 9, 0], [0, 9, 0], [6, 4.5, 0], [6, -3, 4.0]], dtype=float)
SAME_M = 1e-6  # GN from the same start to the same minimum, within its step tolerance


def test_the_rounds_cache_follows_the_row_loops() -> None:
    """numba keys its disk cache of the compiled rounds on ``_exclusion.py`` alone; they call row loops of
    ``_kernels.py``. A change there must change ``_exclusion.KERNELS_DIGEST`` (and so that file), or a cached
    round keeps calling the old loops: the enumeration test below then fails on a developer's machine only."""
    import hashlib
    from pathlib import Path

    from uwbswarm.solvers import _exclusion

    digest = hashlib.sha256(Path(_kernels.__file__).read_bytes()).hexdigest()[:16]
    assert digest == _exclusion.KERNELS_DIGEST, (
        f"_kernels.py changed: set KERNELS_DIGEST = {digest!r} in solvers/_exclusion.py"
    )


def test_log_ndtr_equals_scipy() -> None:
    z = np.concatenate([np.linspace(-60, 40, 4001), [-37.0, -37.001, 0.0, 1e-300, -1e-300, 8.5, 40.0]])
    got = np.array([compiled_log_ndtr(v) for v in z])
    np.testing.assert_allclose(got, log_ndtr(z), rtol=1e-12, atol=1e-14)  # (a score term: absolute counts)


def _reference_choice(
    anchors: np.ndarray, r: np.ndarray, sigma: np.ndarray, height: float | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The single-fault choice by enumeration: S = T_kept + penalty - 2 ln Phi(r_j / sigma_j) for each
    left-out range j against T of all ranges, each hypothesis solved by Gauss-Newton from its own LLS; the
    ranges used, the position and whether the chosen hypothesis passes the chi-square test."""
    m, dims = len(anchors), 2 if height is not None else 3
    penalty, alpha = robust_mod.EXCLUSION_PENALTY, robust_mod.DEFAULT_ALPHA
    full = solve_gauss_newton(anchors, r, sigma, height=height)
    scores, costs, fixes = [full.cost], [full.cost], [full.positions]
    for j in range(m):
        sub = solve_gauss_newton(anchors, np.where(np.arange(m) == j, np.nan, r), sigma, height=height)
        res_j = r[:, j] - np.linalg.norm(sub.positions - anchors[j], axis=1)
        scores.append(sub.cost + penalty - 2.0 * log_ndtr(res_j / sigma[:, j]))
        costs.append(sub.cost)
        fixes.append(sub.positions)
    rows = np.arange(len(r))
    choice = np.argmin(np.stack(scores, axis=1), axis=1)
    n_kept = m - (choice > 0)
    passed = np.stack(costs, axis=1)[rows, choice] <= chdtri(n_kept - dims, alpha)
    used = np.ones(r.shape, dtype=bool)
    used[rows[choice > 0], choice[choice > 0] - 1] = False
    return used, np.stack(fixes, axis=1)[rows, choice], passed


@pytest.mark.parametrize("height", [None, 1.5])
@pytest.mark.parametrize("parallel", [False, True])
def test_single_fault_choice_equals_the_enumeration(
    monkeypatch: pytest.MonkeyPatch, height: float | None, parallel: bool
) -> None:
    rng = np.random.default_rng(21)
    n = 1500
    pts = rng.uniform([0, 0, 0.5], [12, 9, 5], (n, 3))
    if height is not None:
        pts[:, 2] = height
    sigma = rng.uniform(0.05, 0.2, (n, 6))  # per-range sigma: the weights and z use each range's own
    r = ranges_to(SIX, pts) + rng.normal(0, 1, (n, 6)) * sigma
    bad = rng.integers(0, 6, n)
    r[np.arange(n), bad] += rng.uniform(-0.5, 2.0, n)  # shorter ones too: the one-sided term decides
    monkeypatch.setattr(robust_mod, "PRUNE_FRACTION", 0.0)  # every hypothesis of a fix that gets to k = 1
    monkeypatch.setattr(robust_mod, "SCORE_MARGIN", np.inf)
    if parallel:
        monkeypatch.setattr(_jit, "SERIAL_BELOW", 100)  # the round's parallel build
    got = solve_robust(SIX, r, sigma, height=height)
    used, positions, passed = _reference_choice(SIX, r, sigma, height)
    # Where the chosen hypothesis passes its test, the solver keeps it (others go to the IRLS fallback).
    assert passed.mean() > 0.8 and (~used[passed]).any(axis=1).mean() > 0.5
    if height is None:  # some chosen subsets are the five coplanar anchors (their LLS start is the mirror's)
        assert (~used[passed, 5]).sum() > 50
    np.testing.assert_array_equal(got.used[passed], used[passed])
    np.testing.assert_allclose(got.positions[passed], positions[passed], atol=SAME_M)
