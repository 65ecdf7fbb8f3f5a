"""One entry point for every per-epoch method: :func:`solve` with a :class:`Method` (or its string)."""

from __future__ import annotations

import numpy.typing as npt

from uwbswarm.geometry import SigmaLike
from uwbswarm.solvers.gauss_newton import solve_gauss_newton
from uwbswarm.solvers.linear import solve_anchor_ref_lls, solve_closed_form, solve_lls, solve_wls
from uwbswarm.solvers.loss import ROBUST_LOSSES, Loss
from uwbswarm.solvers.methods import Method
from uwbswarm.solvers.result import FixResult
from uwbswarm.solvers.robust import solve_robust

__all__ = ["Method", "solve"]


def solve(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    method: Method | str = "auto",
    sigma: SigmaLike | None = None,
    height: float | None = None,
    x0: npt.ArrayLike | None = None,
    max_iter: int = 20,
    tol: float = 1e-6,
    loss: Loss | str = "huber",
    asymmetric: bool = False,
) -> FixResult:
    """Per-epoch fixes with the chosen method.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (..., M) float, m
        NaN, 0 and negative values are missing.
    method : Method or str
        ``auto`` (default): Gauss-Newton from LLS, then fault exclusion that scores range subsets by
        their likelihood with a one-sided NLOS prior (:func:`solve_robust` with ``loss="auto"``):
        efficient on clean data, robust to NLOS ranges.
        ``robust``: IRLS with ``loss`` (default Huber) then fault exclusion. ``gn``, ``closed-form``,
        ``wls``, ``lls``, ``anchor-ref``: see their functions.
    sigma : float, array_like or callable sigma(d), m, optional
        Range noise (default 0.1 m).
    height : float, optional
        2-D mode with known height (m).
    x0 : (3,) or (..., 3), m, optional
        Starting points of the iterative methods.
    max_iter, tol : int, float
        Iterative methods' limits (tol is a step norm in m).
    loss, asymmetric
        For ``robust`` (and ``asymmetric`` also for ``auto``).

    Returns
    -------
    FixResult
    """
    kind = Method.parse(method)
    if kind is Method.LLS:
        return solve_lls(anchors, ranges, sigma, height)
    if kind is Method.ANCHOR_REF:
        return solve_anchor_ref_lls(anchors, ranges, sigma, height)
    if kind is Method.WLS:
        return solve_wls(anchors, ranges, sigma, height)
    if kind is Method.CLOSED_FORM:
        return solve_closed_form(anchors, ranges, sigma, height)
    if kind is Method.GN:
        return solve_gauss_newton(anchors, ranges, sigma, x0, max_iter, tol, height)
    chosen = Loss.AUTO if kind is Method.AUTO else Loss.parse(loss, among=ROBUST_LOSSES)
    return solve_robust(
        anchors, ranges, sigma, chosen, asymmetric, x0=x0, max_iter=max_iter, tol=tol, height=height
    )
