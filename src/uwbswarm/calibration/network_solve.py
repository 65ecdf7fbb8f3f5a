"""The solve of a network calibration in a given dimension and delay model, and the choice between them.

:func:`_solve` runs the robust solve (:mod:`uwbswarm.calibration.network_robust`) on the nodes the links can
place, leaving out those they do not determine; :func:`_choose_dim` and :func:`_choose_delays` pick the
dimension and the delay model when none is asked for, and :func:`_check_node_delays` says when asked-for
per-node delays predict the links worse than one common delay. Used by
:func:`uwbswarm.calibration.calibrate_network`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.calibration.links import LinkMeans
from uwbswarm.calibration.network_model import (
    MAX_DELAY_M,
    DelayModel,
    _chi2,
    _gauge_fixed,
    _jacobian,
    _layout,
    _link_sd,
    _links_needed,
    _residual,
)
from uwbswarm.calibration.network_robust import _leverage, _solve_active
from uwbswarm.errors import GeometryError

__all__ = ["Trial"]


@dataclass(frozen=True, slots=True)
class Trial:
    """One robust solve of the network (what :func:`_solve` returns).

    Attributes: ``active`` (N,) the nodes placed; ``x`` (N, D) their positions, m; ``delays`` (N,) m;
    ``cov`` (N, D, N, D) m², the joint covariance of the coordinates (0 where the gauge fixes them);
    ``delay_sigma`` (N,) m; ``gauge`` the gauge nodes; ``tau`` the links' extra
    scatter, m; ``rejected`` and ``used`` (L,) the links left out as NLOS and those between placed nodes;
    ``chi2`` the chi-square of the kept links at tau.
    """

    active: BoolArray
    x: FloatArray
    delays: FloatArray
    cov: FloatArray
    delay_sigma: FloatArray
    gauge: tuple[int, ...]
    tau: float
    rejected: BoolArray
    used: BoolArray
    chi2: float

    @property
    def kept(self) -> BoolArray:
        """The links the fit kept: used and not rejected."""
        out: BoolArray = self.used & ~self.rejected
        return out


_DELAY_WORDS = {"common": "one delay common to every node", "node": "a delay per node"}


def _solve(
    links: LinkMeans,
    n: int,
    dim: int,
    active_in: BoolArray,
    gauge: tuple[int, ...] | None,
    delays: DelayModel,
) -> Trial:
    """The solve in ``dim`` dimensions, leaving out nodes the links do not determine."""
    active = active_in.copy()
    need = _links_needed(dim, delays)
    undetermined = 0  # nodes left out because the links do not determine them (the null space of the fit)
    for _attempt in range(n + 1):
        # A node with fewer links than unknowns cannot be placed; leaving it out can starve others.
        while True:
            keep = active[links.a] & active[links.b]
            deg = np.bincount(links.a[keep], minlength=n) + np.bincount(links.b[keep], minlength=n)
            short = active & (deg < need)
            if not short.any():
                break
            active &= ~short
        if active.sum() < dim + 1:
            if undetermined:
                fewer = "" if delays is DelayModel.NONE else ", or --delays none if the radios are calibrated"
                raise GeometryError(
                    f"the links do not determine {undetermined} of the nodes (too few links for their places "
                    f"and {_DELAY_WORDS.get(delays.value, 'no delay')}): {int(active.sum())} left, and a "
                    f"{dim}-D layout needs {dim + 1}; range more pairs{fewer}"
                )
            raise GeometryError(
                f"only {int(active.sum())} nodes have {need} links or more among the nodes kept; a "
                f"{dim}-D layout needs {dim + 1}"
            )
        rejected = np.zeros(len(links.a), bool)
        null, x, d, cov, dsig, g, tau, rejected, used = _solve_active(
            links, n, dim, active, gauge, delays, rejected
        )
        if null is None:
            chi = _chi2(x, d, links, used & ~rejected, tau)
            return Trial(active, x, d, cov, dsig, g, tau, rejected, used, chi)
        if gauge is not None and null[list(gauge)].any():
            pegged = [int(i) for i in gauge if null[i] and abs(d[i]) > 0.99 * MAX_DELAY_M]
            why = (
                f" (the delay of node {pegged[0]} ran to its {MAX_DELAY_M:g} m bound: several NLOS links on "
                "it, or delays per node that its links do not determine; try delays='common')"
                if pegged
                else ""
            )
            raise GeometryError(f"gauge nodes {gauge} are not determined by the links{why}; choose others")
        undetermined += int((active & null).sum())
        active &= ~null
    raise GeometryError("the links determine no layout")


def _choose_dim(
    links: LinkMeans,
    n: int,
    active: BoolArray,
    gauge: tuple[int, ...] | None,
    delays: DelayModel,
    notes: list[str],
) -> tuple[int, Trial]:
    """2-D unless the 3-D fit keeps every node and lowers the chi-square (at the 3-D fit's tau) by more
    than the 0.1 % point of chi-square with one degree per extra coordinate: delays bend the ranges off
    any plane, so the MDS eigenvalues alone would call a flat network 3-D."""
    from scipy.stats import chi2

    two = _solve(links, n, 2, active, gauge, delays)
    if active.sum() < 5:
        notes.append("dimension 2: fewer than 4 nodes")
        return 2, two
    try:
        three = _solve(links, n, 3, active, gauge, delays)
    except GeometryError:
        notes.append("dimension 2: the links do not determine a 3-D layout (--dim 3 to insist)")
        return 2, two
    if not np.array_equal(three.active, two.active):
        notes.append("dimension 2: a 3-D layout leaves nodes undetermined (flat network; --dim 3 to insist)")
        return 2, two
    chi_two = _chi2(two.x, two.delays, links, two.kept, three.tau)
    extra = int(three.active.sum()) - 3
    limit = float(chi2.ppf(0.999, max(extra, 1)))
    dim = 3 if chi_two - three.chi2 > limit else 2
    notes.append(
        f"dimension {dim}: 3-D lowers the links' chi-square by {chi_two - three.chi2:.1f} "
        f"({'more' if dim == 3 else 'less'} than the 0.1 % point {limit:.1f} for {extra} more coordinates); "
        "--dim overrides"
    )
    return dim, (three if dim == 3 else two)


def _choose_delays(
    links: LinkMeans,
    n: int,
    dim: int,
    active: BoolArray,
    gauge: tuple[int, ...] | None,
    common: Trial,
    notes: list[str],
) -> tuple[DelayModel, Trial]:
    """One delay per node only when it keeps every node and predicts each link from the others better
    than one common delay does (:func:`_press`). Per-node delays trade off against the positions (a node's
    delay and its distance to the others move its ranges alike); a chi-square test would take them whenever
    they lower the residuals, even when they only follow scatter peculiar to single links, which
    prediction does not reward."""
    try:
        node = _solve(links, n, dim, active, gauge, DelayModel.NODE)
    except GeometryError:
        notes.append("delays: one common delay (the links do not determine one per node)")
        return DelayModel.COMMON, common
    if not np.array_equal(node.active, common.active):
        notes.append("delays: one common delay (one per node leaves nodes undetermined)")
        return DelayModel.COMMON, common
    press_node, press_common = _press(links, n, dim, node, common)
    better = press_node < press_common
    notes.append(
        f"delays: {'one per node' if better else 'one common delay'}: it predicts each link from the others "
        f"better (leave-one-out RMS {press_node:.3f} m per node against {press_common:.3f} m common; "
        "--delays overrides)"
    )
    return (DelayModel.NODE, node) if better else (DelayModel.COMMON, common)


def _check_node_delays(
    links: LinkMeans, n: int, dim: int, gauge: tuple[int, ...] | None, node: Trial, notes: list[str]
) -> None:
    """Asked for delays per node: say so when one common delay predicts the links better (:func:`_press`).
    The per-node fit then follows scatter peculiar to single links, and its covariance, which trusts the
    model, is too small (TIERS case 4: sigmas of 0.1-1.6 m against errors of 0.2-1.8 m)."""
    try:
        common = _solve(links, n, dim, node.active, gauge, DelayModel.COMMON)
    except GeometryError:
        return
    press_node, press_common = _press(links, n, dim, node, common)
    if press_node > press_common:
        notes.append(
            f"delays: one per node as asked, but one common delay predicts each link from the others "
            f"better (leave-one-out RMS {press_node:.3f} m per node against {press_common:.3f} m common): "
            "the per-node layout follows scatter of single links and its sigmas are too small; "
            "--delays auto or common"
        )


def _loo(
    links: LinkMeans, n: int, dim: int, trial: Trial, model: DelayModel, kept: BoolArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each ``kept`` link's residual e, its leverage h in the fit and its standard deviation sd."""
    a, b, m = links.a[kept], links.b[kept], links.mean[kept]
    lay = _layout(n, dim, _gauge_fixed(n, dim, trial.gauge), model, trial.active)
    sd = _link_sd(links.std_error[kept], trial.tau)
    jac = _jacobian(trial.x, a, b, 1.0 / sd, lay).toarray()
    h = _leverage(jac, np.linalg.pinv(jac.T @ jac))
    return _residual(trial.x, trial.delays, a, b, m), h, sd


def _press(links: LinkMeans, n: int, dim: int, node: Trial, common: Trial) -> tuple[float, float]:
    """Leave-one-out prediction RMS (m) of the per-node and the common-delay fits, over the links both
    keep: each link's residual e / (1 - h), h its leverage (the PRESS statistic)."""
    kept = node.kept & ~common.rejected
    press = []
    for model, trial in ((DelayModel.NODE, node), (DelayModel.COMMON, common)):
        e, h, _ = _loo(links, n, dim, trial, model, kept)
        press.append(float(np.sqrt(np.mean((e / np.clip(1.0 - h, 1e-6, None)) ** 2))))
    return press[0], press[1]


#: Least share 1 - h of a link's residual that it must keep to count in :func:`_misfit_factor` (a link the
#: fit passes through says nothing of how well the model predicts it).
MISFIT_MIN_FREE = 0.05
#: Level at which the links' prediction errors count as beyond what the model expects.
MISFIT_ALPHA = 0.05


def _misfit_factor(links: LinkMeans, n: int, dim: int, trial: Trial, model: DelayModel) -> float:
    """How many times the model's variance the links' leave-one-out prediction errors have (>= 1).

    Under the model a link's prediction error e / (1 - h) has variance sd² / (1 - h), so the ratio of their
    means is about 1; it is returned when it exceeds the MISFIT_ALPHA point of chi-square over its links
    (a model the links do not follow: delays per node that trade with the positions, steady antenna
    patterns), else 1. The fit's own scatter tau cannot show it: tau is set so that the residuals, not
    the predictions, match."""
    from scipy.stats import chi2

    e, h, sd = _loo(links, n, dim, trial, model, trial.kept)
    free = 1.0 - h > MISFIT_MIN_FREE
    if free.sum() < 2:
        return 1.0
    ratio = float(np.mean((e[free] / (1.0 - h[free])) ** 2) / np.mean(sd[free] ** 2 / (1.0 - h[free])))
    count = int(free.sum())
    return ratio if ratio > float(chi2.ppf(1.0 - MISFIT_ALPHA, count)) / count else 1.0
