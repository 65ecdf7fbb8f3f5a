"""Per-node ranging delays from range residuals: the steady bias of uncalibrated UWB radios.

A two-way range between nodes a and b reads long by the sum of the two nodes' uncorrected antenna (and
processing) delays, ``r_ab = d_ab + delta_a + delta_b + noise``: every link of a radio shares its delay,
which is why real datasets show biases of +0.2 to +0.6 m that differ from link to link but add up node by
node. Given residuals ``e_i = r_i - d_i`` (a range minus the distance its two nodes' positions give),
:func:`fit_node_delays` estimates one delay per node by robust least squares::

    minimise  sum_i rho((e_i - delta_a(i) - delta_b(i)) / sigma)  +  sum_j (delta_j / prior_sigma)^2

with the Huber loss ``rho`` (iteratively reweighted; NLOS ranges read long and must not drag the delays) and
a zero-mean prior on each delay, which keeps directions the links do not determine at 0 (no correction
rather than an arbitrary one). The prior's 0.3 m is the scale of the biases of uncalibrated DW1000-class
modules; the noise sigma is the ranges' own.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError
from uwbswarm.estimate import DEFAULT_SIGMA_M

__all__ = ["DELAY_PRIOR_SIGMA_M", "NodeDelays", "fit_node_delays"]

#: Prior standard deviation of one node's delay, m (range biases of uncalibrated modules: a few decimetres).
DELAY_PRIOR_SIGMA_M = 0.3
#: Huber constant, in noise sigmas.
HUBER_C = 1.345


@dataclass(frozen=True, slots=True)
class NodeDelays:
    """Estimated delays.

    Attributes
    ----------
    delays : (N,) float64, m
        Each node's delay (the bias it adds to every one of its ranges).
    sigma : (N,) float64, m
        Their standard deviations (prior included).
    n_ranges : (N,) int64
        Ranges that involve each node.
    rms_m : float
        RMS of the residuals after the delays are removed (finite rows).
    """

    delays: FloatArray
    sigma: FloatArray
    n_ranges: npt.NDArray[np.int64]
    rms_m: float


def fit_node_delays(
    node_a: npt.ArrayLike,
    node_b: npt.ArrayLike,
    residual: npt.ArrayLike,
    n_nodes: int,
    *,
    sigma: float = DEFAULT_SIGMA_M,
    prior_sigma: float = DELAY_PRIOR_SIGMA_M,
    iterations: int = 10,
) -> NodeDelays:
    """Robust least-squares delays of ``n_nodes`` nodes from residuals of ranges between them.

    Parameters
    ----------
    node_a, node_b : (R,) int
        The two nodes of each range, in 0 .. n_nodes - 1 (distinct).
    residual : (R,) float, m
        Range minus the distance between the nodes' positions; NaN rows are left out.
    n_nodes : int
    sigma : float, m
        Range noise.
    prior_sigma : float, m
    iterations : int
        IRLS passes.
    """
    a = np.asarray(node_a, dtype=np.int64)
    b = np.asarray(node_b, dtype=np.int64)
    e = np.asarray(residual, dtype=np.float64)
    if not (a.shape == b.shape == e.shape):
        raise ConfigError(f"node_a, node_b and residual have shapes {a.shape}, {b.shape}, {e.shape}")
    if not (sigma > 0 and prior_sigma > 0):
        raise ConfigError(f"sigma and prior_sigma must be positive; got {sigma}, {prior_sigma}")
    if len(a) and (min(a.min(), b.min()) < 0 or max(a.max(), b.max()) >= n_nodes or (a == b).any()):
        raise ConfigError(f"node indices must be distinct pairs in 0..{n_nodes - 1}")
    ok = np.isfinite(e)
    a, b, e = a[ok], b[ok], e[ok]
    delta = np.zeros(n_nodes)
    w = np.ones(len(e))
    h = np.eye(n_nodes) / prior_sigma**2
    for _ in range(max(iterations, 1)):
        # Normal equations of the linear model e = delta_a + delta_b (2 ones per row of A).
        h = np.eye(n_nodes) / prior_sigma**2
        g = np.zeros(n_nodes)
        ws = w / sigma**2
        np.add.at(h, (a, a), ws)
        np.add.at(h, (b, b), ws)
        np.add.at(h, (a, b), ws)
        np.add.at(h, (b, a), ws)
        np.add.at(g, a, ws * e)
        np.add.at(g, b, ws * e)
        new = np.asarray(np.linalg.solve(h, g), dtype=np.float64)
        u = np.abs(e - new[a] - new[b]) / sigma
        w = np.where(u > HUBER_C, HUBER_C / np.maximum(u, 1e-12), 1.0)  # Huber weights
        converged = np.max(np.abs(new - delta)) < 1e-6
        delta = new
        if converged:
            break
    counts = np.bincount(a, minlength=n_nodes) + np.bincount(b, minlength=n_nodes)
    left = e - delta[a] - delta[b]
    rms = float(np.sqrt(np.mean(left**2))) if len(left) else float("nan")
    return NodeDelays(delta, np.sqrt(np.diag(np.linalg.inv(h))), counts.astype(np.int64), rms)
