"""Loosely coupled tracking: a Kalman filter and RTS smoother on per-epoch position fixes.

The tightly coupled EKF (:mod:`uwbswarm.tracking.track`) updates with every range and has to judge each one
with a scalar gate. Fed with the robust per-epoch fixes instead (:func:`uwbswarm.solvers.solve`), a filter
inherits the solver's fault exclusion, which judges a range against all the others of its epoch; this is
the better design where epochs are far apart and the motion between them is poorly predicted, as on the
waypoint flights of the Zhang 2025 dataset (one epoch per trajectory point).

Model, per UAV and independently: the constant-velocity state of :mod:`uwbswarm.tracking.models` and the
measurement ``z_n = p_n + e_n``, ``e_n ~ N(0, scale * C_n)`` with ``C_n`` the fix's covariance. ``scale`` is
the variance factor by which the fixes' own covariances are too optimistic (for example (RMS range residual /
solver sigma)^2; 1 when the solver's sigma is right). Filter (per epoch, all UAVs at once)::

    predict  x = F x,  P = F P F^T + Q
    update   S = P_pp + R,  K = P[:, p] S^-1,  x += K (z - p),  P -= K S K^T

A fix whose normalised innovation squared ``nu^T S^-1 nu`` exceeds the chi-square(3) quantile at
``gate_prob`` is not used (``accepted`` False); after :data:`RESTART_AFTER` consecutive rejections the
track restarts at the fix (the filter had lost the UAV, not the other way round). A track starts at a
UAV's first fix (mean the fix, covariance ``scale * C``, velocity 0 +- :data:`VELOCITY_SIGMA0`), so the
first fix is used once; epochs before it stay NaN. The RTS smoother is the recursion in
:mod:`uwbswarm.tracking.track`'s docstring, per UAV, and passes nothing back across a (re)start.

Why by hand: this is a few batched 6x6 products over all UAVs at once; the Kalman libraries on PyPI
(filterpy, pykalman) run one state per call and have neither the gate with restarts nor the smoother's stop
at a restart, which would have to be written around them anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.special import chdtri

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.tracking.ekf import DEFAULT_GATE_PROB
from uwbswarm.tracking.models import DEFAULT_Q, STATE_DIM, cv_process_noise, cv_transition

__all__ = ["FixTrack", "track_fixes"]

#: Consecutive gated fixes after which a track restarts at the fix (a correct track rejects a fix with
#: probability 1 - gate_prob, so three in a row happen once in 10^9 epochs at the default gate).
RESTART_AFTER = 3
#: Initial velocity standard deviation, m/s (nothing is known of the velocity at the first fix).
VELOCITY_SIGMA0 = 2.0


@dataclass(frozen=True, slots=True)
class FixTrack:
    """Filtered and smoothed states of K UAVs over N epochs from per-epoch fixes.

    Attributes
    ----------
    times : (N,) float, s
    positions, velocities : (N, K, 3) float, m and m/s
        Smoothed (``smooth=True``) or filtered states.
    covariance : (N, K, 6, 6) float
        Their covariance (m^2, m^2/s, m^2/s^2 blocks).
    filtered : (N, K, 3) float, m
        The forward filter's positions (equal to ``positions`` when not smoothed).
    nis : (N, K) float
        Normalised innovation squared of each fix (NaN where there was no fix).
    accepted : (N, K) bool
        Fixes the filter used (False: missing or gated out).
    restarts : (N, K) bool
        Epochs where a UAV's track restarted at its fix.
    method : str
        ``"kf-fixes"`` or ``"rts-fixes"``.
    """

    times: FloatArray
    positions: FloatArray
    velocities: FloatArray
    covariance: FloatArray
    filtered: FloatArray
    nis: FloatArray
    accepted: BoolArray
    restarts: BoolArray
    method: str


def _inputs(
    positions: npt.ArrayLike, covariances: npt.ArrayLike, times: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    z = np.asarray(positions, dtype=np.float64)
    c = np.asarray(covariances, dtype=np.float64)
    if z.ndim == 2:
        z, c = z[:, None], c[:, None]
    if z.ndim != 3 or z.shape[2] != 3:
        raise GeometryError(f"positions have shape {np.shape(positions)}; expected (N, K, 3) or (N, 3)")
    if c.shape != (*z.shape, 3):
        raise GeometryError(f"covariances have shape {np.shape(covariances)}; expected {(*z.shape, 3)}")
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (z.shape[0],) or not np.all(np.isfinite(t)):
        raise GeometryError(f"times have shape {t.shape}; expected finite ({z.shape[0]},) seconds")
    if np.any(np.diff(t) < 0):
        raise GeometryError("times decrease; expected epochs in time order")
    return z, c, t


def track_fixes(
    positions: npt.ArrayLike,
    covariances: npt.ArrayLike,
    times: npt.ArrayLike,
    *,
    q: float = DEFAULT_Q,
    scale: float = 1.0,
    gate_prob: float | None = DEFAULT_GATE_PROB,
    smooth: bool = True,
) -> FixTrack:
    """Kalman filter (and RTS smoother) of K UAVs on their per-epoch fixes (see the module docstring).

    Parameters
    ----------
    positions : (N, K, 3) or (N, 3) float, m
        Per-epoch fixes; NaN rows are missing.
    covariances : (N, K, 3, 3) or (N, 3, 3) float, m^2
        Their covariances (a fix with a non-finite covariance counts as missing).
    times : (N,) float, s
        Non-decreasing epoch times.
    q : float
        CV acceleration PSD, m^2/s^3.
    scale : float
        Variance factor applied to every covariance (> 0).
    gate_prob : float or None
        Chi-square gate probability on the 3-dof innovation; None uses every fix.
    smooth : bool
        Run the RTS smoother after the filter.

    Returns
    -------
    FixTrack

    Raises
    ------
    GeometryError
        Shapes that do not match, or times out of order. (A UAV without a single fix gets a NaN track.)
    ConfigError
        ``q`` < 0, ``scale`` <= 0 or ``gate_prob`` outside (0, 1).
    """
    z, cov, t = _inputs(positions, covariances, times)
    if not q >= 0 or not scale > 0 or (gate_prob is not None and not 0.0 < gate_prob < 1.0):
        raise ConfigError(f"need q >= 0, scale > 0 and gate_prob in (0, 1); got {q}, {scale}, {gate_prob}")
    n, k = z.shape[:2]
    have: BoolArray = np.asarray(np.isfinite(z).all(axis=2) & np.isfinite(cov).all(axis=(2, 3)))
    r_all = scale * np.where(have[..., None, None], cov, 0.0)
    gate = np.inf if gate_prob is None else float(chdtri(3, 1.0 - gate_prob))
    f = np.stack([np.eye(STATE_DIM)] + [cv_transition(float(dt)) for dt in np.diff(t)])
    qn = np.stack([np.zeros((6, 6))] + [cv_process_noise(float(dt), q) for dt in np.diff(t)])

    def begin(e: int, u: npt.NDArray[np.intp]) -> None:
        """(Re)start the tracks of UAVs u at their fixes of epoch e, at rest with an open velocity."""
        x[u] = 0.0
        x[u, :3] = z[e, u]
        p[u] = 0.0
        p[u, :3, :3] = r_all[e, u]
        p[u, 3:, 3:] = VELOCITY_SIGMA0**2 * np.eye(3)
        accepted[e, u] = True
        running[u] = True
        rejected_run[u] = 0

    x, p = np.zeros((k, STATE_DIM)), np.zeros((k, STATE_DIM, STATE_DIM))
    x_pred, p_pred = np.full((n, k, 6), np.nan), np.full((n, k, 6, 6), np.nan)
    x_filt, p_filt = np.full((n, k, 6), np.nan), np.full((n, k, 6, 6), np.nan)
    nis = np.full((n, k), np.nan)
    accepted = np.zeros((n, k), dtype=bool)
    restarts = np.zeros((n, k), dtype=bool)  # a track (re)started here: the smoother stops at it
    running = np.zeros(k, dtype=bool)
    rejected_run = np.zeros(k, dtype=np.int64)
    for e in range(n):
        x = x @ f[e].T
        p = f[e] @ p @ f[e].T + qn[e]
        x_pred[e, running], p_pred[e, running] = x[running], p[running]
        u = np.flatnonzero(have[e] & running)
        if len(u):
            nu = z[e, u] - x[u, :3]
            s = p[u, :3, :3] + r_all[e, u]
            nis[e, u] = np.einsum("ki,ki->k", nu, np.linalg.solve(s, nu[..., None])[..., 0])
            ok = nis[e, u] <= gate
            rejected_run[u] = np.where(ok, 0, rejected_run[u] + 1)
            use = u[ok]
            # K = P[:, p] S^-1, from S K^T = P[p, :] (S and P symmetric)
            gain = np.linalg.solve(s[ok], p[use, :3, :]).transpose(0, 2, 1)
            x[use] += np.einsum("kij,kj->ki", gain, nu[ok])
            p[use] -= gain @ s[ok] @ gain.transpose(0, 2, 1)
            p[use] = 0.5 * (p[use] + p[use].transpose(0, 2, 1))
            accepted[e, use] = True
        fresh = np.flatnonzero(have[e] & (~running | (rejected_run >= RESTART_AFTER)))
        if len(fresh):
            begin(e, fresh)
            restarts[e, fresh] = True
        x_filt[e, running], p_filt[e, running] = x[running], p[running]

    xs, ps = x_filt.copy(), p_filt.copy()
    if smooth:
        for e in range(n - 2, -1, -1):
            u = np.flatnonzero(np.isfinite(x_filt[e, :, 0]) & ~restarts[e + 1])
            # C^T = P_{e+1|e}^-1 F P_e|e (both covariances symmetric); nothing passes back across a restart.
            c = np.linalg.solve(p_pred[e + 1, u], f[e + 1] @ p_filt[e, u]).transpose(0, 2, 1)
            xs[e, u] = x_filt[e, u] + np.einsum("kij,kj->ki", c, xs[e + 1, u] - x_pred[e + 1, u])
            ps[e, u] = p_filt[e, u] + c @ (ps[e + 1, u] - p_pred[e + 1, u]) @ c.transpose(0, 2, 1)
    return FixTrack(
        times=t,
        positions=xs[..., :3],
        velocities=xs[..., 3:],
        covariance=ps,
        filtered=x_filt[..., :3],
        nis=nis,
        accepted=accepted,
        restarts=restarts,
        method="rts-fixes" if smooth else "kf-fixes",
    )
