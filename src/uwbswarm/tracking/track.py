"""Run the cluster EKF over a whole recording, and smooth it with Rauch-Tung-Striebel.

:func:`run_ekf` feeds the epochs of ``ranges`` (N, K, M) (and optional inter-UAV ranges (N, K, K)) to a
:class:`~uwbswarm.tracking.ekf.ClusterEkf`: at each epoch it predicts to the epoch time, then updates with
every finite range in turn (anchor ranges UAV by UAV, then inter-UAV ranges). It keeps what the smoother
needs (predicted and filtered means and covariances, transitions).

RTS smoother (backward pass over the filtered estimates, ``n = N-2 .. 0``)::

    C_n   = P_n|n F_{n+1}^T P_{n+1|n}^{-1}          smoother gain
    x_n|N = x_n|n + C_n (x_{n+1|N} - x_{n+1|n})
    P_n|N = P_n|n + C_n (P_{n+1|N} - P_{n+1|n}) C_n^T

Initial state (when ``x0`` is not given): each UAV's first per-epoch fix from
:func:`uwbswarm.solvers.solve` (robust Gauss-Newton with fault exclusion) at zero velocity, with position
standard deviation ``position_sigma0`` (plus ``velocity_sigma0`` times the wait for UAVs whose first fix
comes later) and velocity standard deviation ``velocity_sigma0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.errors import GeometryError
from uwbswarm.estimate import DEFAULT_SIGMA_M
from uwbswarm.solvers import solve
from uwbswarm.tracking.ekf import DEFAULT_GATE_PROB, ClusterEkf
from uwbswarm.tracking.models import DEFAULT_Q, STATE_DIM

__all__ = ["EkfHistory", "TrackResult", "initial_state", "rts_smooth", "run_ekf", "track_ekf", "track_rts"]


@dataclass(frozen=True, slots=True)
class TrackResult:
    """Tracked (filtered or smoothed) states of K UAVs over N epochs.

    Attributes
    ----------
    times : (N,) float, s
    positions : (N, K, 3) float, m
    velocities : (N, K, 3) float, m/s
    covariance : (N, K, 6, 6) float
        Per-UAV marginal covariance of ``[p, v]`` (m^2, m^2/s, m^2/s^2 blocks).
    nis_anchor : (N, K, M) float
        Normalised innovation squared of every anchor range seen by the filter (NaN where none).
    accepted_anchor : (N, K, M) bool
        False where the range was missing or gated out.
    nis_inter : (N, K, K) float
        NIS of the inter-UAV ranges (upper triangle, NaN elsewhere / where none).
    accepted_inter : (N, K, K) bool
    method : str
        ``"ekf"``, ``"rts"`` or ``"gtsam-batch"`` / ``"gtsam-isam2"``.
    """

    times: FloatArray
    positions: FloatArray
    velocities: FloatArray
    covariance: FloatArray
    nis_anchor: FloatArray
    accepted_anchor: BoolArray
    nis_inter: FloatArray
    accepted_inter: BoolArray
    method: str


@dataclass(frozen=True, slots=True)
class EkfHistory:
    """Everything an EKF run produced, for smoothing and consistency checks.

    Attributes
    ----------
    times : (N,) float, s
    x_pred, x_filt : (N, 6K) float
        Predicted and filtered means (``x_pred[0]`` is the initial state).
    p_pred, p_filt : (N, 6K, 6K) float
    transitions : (N, 6K, 6K) float
        ``F`` from epoch n-1 to n (identity at n = 0).
    nis_anchor, accepted_anchor, nis_inter, accepted_inter
        As in :class:`TrackResult`.
    restarts : (N, K) bool, optional
        UAVs whose track was restarted from a per-epoch fix at that epoch (see :func:`run_ekf`); the
        smoother passes no information back across a restart.
    """

    times: FloatArray
    x_pred: FloatArray
    p_pred: FloatArray
    x_filt: FloatArray
    p_filt: FloatArray
    transitions: FloatArray
    nis_anchor: FloatArray
    accepted_anchor: BoolArray
    nis_inter: FloatArray
    accepted_inter: BoolArray
    restarts: BoolArray | None = None


#: Initial velocity standard deviation of a restarted track, m/s (the UAV may be moving).
RESTART_VELOCITY_SIGMA = 2.0


def _shapes(
    anchors: npt.ArrayLike, ranges: npt.ArrayLike, times: npt.ArrayLike, inter: npt.ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray | None]:
    a = np.asarray(anchors, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim == 2:
        r = r[:, None, :]
    if a.ndim != 2 or a.shape[1] != 3:
        raise GeometryError(f"anchors have shape {a.shape}; expected (M, 3)")
    if r.ndim != 3 or r.shape[2] != a.shape[0]:
        raise GeometryError(
            f"ranges have shape {r.shape}; expected (N, K, {a.shape[0]}) or (N, {a.shape[0]})"
        )
    t = np.asarray(times, dtype=np.float64)
    if t.shape != (r.shape[0],) or not np.all(np.isfinite(t)):
        raise GeometryError(f"times have shape {t.shape}; expected finite ({r.shape[0]},) seconds")
    if np.any(np.diff(t) < 0):
        raise GeometryError("times decrease; expected epochs in time order")
    q = None
    if inter is not None:
        q = np.asarray(inter, dtype=np.float64)
        n, k = r.shape[:2]
        if q.shape != (n, k, k):
            raise GeometryError(f"inter_ranges have shape {q.shape}; expected ({n}, {k}, {k})")
    return a, r, t, q


def initial_state(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    times: npt.ArrayLike,
    *,
    sigma: float = DEFAULT_SIGMA_M,
    position_sigma0: float = 1.0,
    velocity_sigma0: float = 2.0,
) -> tuple[FloatArray, FloatArray]:
    """Initial state (K, 6) and covariance (K, 6, 6) from each UAV's first per-epoch fix.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (N, K, M) float, m
    times : (N,) float, s
    sigma : float, m
        Range standard deviation for the fixes.
    position_sigma0, velocity_sigma0 : float, m and m/s

    Raises
    ------
    GeometryError
        A UAV never has a per-epoch fix (pass ``x0`` explicitly, e.g. from a joint cluster solve).
    """
    a, r, t, _q = _shapes(anchors, ranges, times, None)
    fixes = solve(a, r, method="auto", sigma=sigma).positions  # (N, K, 3)
    k = r.shape[1]
    x0 = np.zeros((k, STATE_DIM))
    p0 = np.zeros((k, STATE_DIM, STATE_DIM))
    for u in range(k):
        ok = np.flatnonzero(np.all(np.isfinite(fixes[:, u]), axis=1))
        if ok.size == 0:
            raise GeometryError(f"UAV {u} has no per-epoch fix in {r.shape[0]} epochs; give x0 explicitly")
        x0[u, :3] = fixes[ok[0], u]
        wait = float(t[ok[0]] - t[0])
        sp = position_sigma0 + velocity_sigma0 * wait
        p0[u] = np.diag([sp**2] * 3 + [velocity_sigma0**2] * 3)
    return x0, p0


def run_ekf(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    times: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float = DEFAULT_SIGMA_M,
    q: float = DEFAULT_Q,
    gate_prob: float | None = DEFAULT_GATE_PROB,
    robust: bool = False,
    x0: npt.ArrayLike | None = None,
    p0: npt.ArrayLike | None = None,
    restart: bool = True,
) -> EkfHistory:
    """Run the cluster EKF over all epochs.

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (N, K, M) or (N, M) float, m
        NaN where missing.
    times : (N,) float, s
        Non-decreasing epoch times.
    inter_ranges : (N, K, K) float, m, optional
        Upper triangle used (i < j); where only (j, i) is finite it is used instead.
    sigma : float or (N, K, M) float, m
    sigma_inter : float, m
    q : float, m^2/s^3
        Acceleration PSD of the CV model.
    gate_prob : float or None
    robust : bool
    x0 : (K, 6) or (K, 3) float, optional
        Initial state (velocity 0 if only positions); default :func:`initial_state`.
    p0 : (K, 6, 6) or (6K, 6K) float, optional
    restart : bool
        Restart a UAV's track from the robust per-epoch fix of its ranges (:func:`uwbswarm.solvers.solve`,
        with that fix's covariance) at an epoch where it has at least 4 anchor ranges and the gate rejects
        every one: under a correct track each range passes the gate with probability ``gate_prob``, so
        this happens with probability below ``(1 - gate_prob)^4`` (1e-12 at the default), while a track
        that lost a UAV (a jump between waypoints, a long outage) never recovers without it.

    Returns
    -------
    EkfHistory
    """
    a, r, t, qq = _shapes(anchors, ranges, times, inter_ranges)
    n, k, m = r.shape
    s = np.broadcast_to(np.asarray(sigma, dtype=np.float64), r.shape)
    if x0 is None:
        x_init, p_init = initial_state(a, r, t, sigma=float(np.nanmedian(s)))
    else:
        x_in = np.asarray(x0, dtype=np.float64)
        if x_in.shape not in ((k, 3), (k, STATE_DIM)):
            raise GeometryError(f"x0 has shape {x_in.shape}; expected ({k}, 3) or ({k}, 6) for {k} UAVs")
        x_init = np.concatenate([x_in, np.zeros((k, 3))], axis=1) if x_in.shape == (k, 3) else x_in
        p_init = np.tile(np.diag([1.0, 1.0, 1.0, 4.0, 4.0, 4.0]), (k, 1, 1))
    if p0 is not None:
        p_init = np.asarray(p0, dtype=np.float64)
    ekf = ClusterEkf(a, x_init, p_init, q=q, gate_prob=gate_prob, robust=robust)
    dim = STATE_DIM * k
    xp, xf = np.empty((n, dim)), np.empty((n, dim))
    pp, pf, fs = np.empty((n, dim, dim)), np.empty((n, dim, dim)), np.empty((n, dim, dim))
    nis_a = np.full((n, k, m), np.nan)
    acc_a = np.zeros((n, k, m), dtype=bool)
    nis_i = np.full((n, k, k), np.nan)
    acc_i = np.zeros((n, k, k), dtype=bool)
    restarts = np.zeros((n, k), dtype=bool)
    if qq is not None:
        upper = np.triu(np.ones((k, k), dtype=bool), 1)
        qq = np.where(upper & np.isfinite(qq), qq, np.where(upper, np.swapaxes(qq, 1, 2), np.nan))
    for e in range(n):
        if e == 0:
            fs[0] = np.eye(dim)
        else:
            fs[e], _qm = ekf.predict(float(t[e] - t[e - 1]))
        xp[e], pp[e] = ekf.x, ekf.p
        present = np.isfinite(r[e]) & (r[e] > 0)
        for u, j in zip(*np.nonzero(present), strict=True):
            res = ekf.update_anchor(int(u), int(j), float(r[e, u, j]), float(s[e, u, j]))
            nis_a[e, u, j], acc_a[e, u, j] = res.nis, res.accepted
        if restart and gate_prob is not None:
            lost = np.flatnonzero((present.sum(axis=1) >= 4) & ~acc_a[e].any(axis=1))
            if len(lost):
                fix = solve(a, r[e, lost], sigma=s[e, lost])
                for row, u in enumerate(lost.tolist()):
                    if fix.ok[row]:
                        ekf.restart(u, fix.positions[row], fix.covariance[row], RESTART_VELOCITY_SIGMA)
                        restarts[e, u] = True
        if qq is not None:
            for i, j in zip(*np.nonzero(np.isfinite(qq[e]) & (qq[e] > 0)), strict=True):
                res = ekf.update_inter(int(i), int(j), float(qq[e, i, j]), sigma_inter)
                nis_i[e, i, j], acc_i[e, i, j] = res.nis, res.accepted
        xf[e], pf[e] = ekf.x, ekf.p
    return EkfHistory(t, xp, pp, xf, pf, fs, nis_a, acc_a, nis_i, acc_i, restarts)


def _to_result(h: EkfHistory, x: FloatArray, p: FloatArray, method: str) -> TrackResult:
    n = x.shape[0]
    k = x.shape[1] // STATE_DIM
    xs = x.reshape(n, k, STATE_DIM)
    idx = np.arange(k)[:, None] * STATE_DIM + np.arange(STATE_DIM)
    cov = p[:, idx[:, :, None], idx[:, None, :]]  # (N, K, 6, 6) diagonal blocks
    return TrackResult(
        times=h.times,
        positions=xs[..., :3].copy(),
        velocities=xs[..., 3:].copy(),
        covariance=cov,
        nis_anchor=h.nis_anchor,
        accepted_anchor=h.accepted_anchor,
        nis_inter=h.nis_inter,
        accepted_inter=h.accepted_inter,
        method=method,
    )


def rts_smooth(history: EkfHistory) -> TrackResult:
    """Rauch-Tung-Striebel smoothing of an EKF run (see the module docstring for the recursion)."""
    xs = history.x_filt.copy()
    ps = history.p_filt.copy()
    for e in range(xs.shape[0] - 2, -1, -1):
        f = history.transitions[e + 1]
        # C = P_f F^T P_pred^-1, computed as a solve: C^T = P_pred^-1 F P_f (both P symmetric)
        c = np.linalg.solve(history.p_pred[e + 1], f @ history.p_filt[e]).T
        if history.restarts is not None and history.restarts[e + 1].any():
            # A UAV restarted at e + 1 starts a new track: its later estimates say nothing about epoch e.
            cut = (
                np.flatnonzero(history.restarts[e + 1])[:, None] * STATE_DIM + np.arange(STATE_DIM)
            ).ravel()
            c[cut, :] = 0.0
            c[:, cut] = 0.0
        xs[e] = history.x_filt[e] + c @ (xs[e + 1] - history.x_pred[e + 1])  # x_n|N
        ps[e] = history.p_filt[e] + c @ (ps[e + 1] - history.p_pred[e + 1]) @ c.T  # P_n|N
        ps[e] = 0.5 * (ps[e] + ps[e].T)
    return _to_result(history, xs, ps, "rts")


def track_ekf(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    times: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float = DEFAULT_SIGMA_M,
    q: float = DEFAULT_Q,
    gate_prob: float | None = DEFAULT_GATE_PROB,
    robust: bool = False,
    x0: npt.ArrayLike | None = None,
    p0: npt.ArrayLike | None = None,
    restart: bool = True,
) -> TrackResult:
    """Filtered track (EKF); parameters as :func:`run_ekf`. Positions, velocities (N, K, 3)."""
    h = run_ekf(
        anchors,
        ranges,
        times,
        inter_ranges,
        sigma=sigma,
        sigma_inter=sigma_inter,
        q=q,
        gate_prob=gate_prob,
        robust=robust,
        x0=x0,
        p0=p0,
        restart=restart,
    )
    return _to_result(h, h.x_filt, h.p_filt, "ekf")


def track_rts(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    times: npt.ArrayLike,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    sigma: float | npt.ArrayLike = DEFAULT_SIGMA_M,
    sigma_inter: float = DEFAULT_SIGMA_M,
    q: float = DEFAULT_Q,
    gate_prob: float | None = DEFAULT_GATE_PROB,
    robust: bool = False,
    x0: npt.ArrayLike | None = None,
    p0: npt.ArrayLike | None = None,
    restart: bool = True,
) -> TrackResult:
    """Smoothed track (EKF + RTS); parameters as :func:`run_ekf`. Positions, velocities (N, K, 3)."""
    return rts_smooth(
        run_ekf(
            anchors,
            ranges,
            times,
            inter_ranges,
            sigma=sigma,
            sigma_inter=sigma_inter,
            q=q,
            gate_prob=gate_prob,
            robust=robust,
            x0=x0,
            p0=p0,
            restart=restart,
        )
    )
