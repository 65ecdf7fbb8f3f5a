"""Whole-flight robust smoothing with range-bias self-calibration: the real-data pipeline.

One batch problem over all N epochs, K UAVs and C channels of a flight:

* unknowns: positions and velocities of every UAV at every epoch, and (``bias="device"``) one range offset
  per anchor and channel and one per UAV tag and channel (UWB antenna delays are per device and per
  channel), or (``bias="anchor"``) one per anchor, or none;
* range rows: ``(|p[n,k] - a_m| + b_m + c_k - z) / s`` for every finite range, robust Cauchy weights
  (constant 2.385, 95 % Gaussian efficiency) with the scale ``s`` re-estimated from the residuals' median
  absolute deviation during the first iterations (an M-estimator with concomitant scale: the data set its own
  noise level, no constant is tuned to it);
* inter-UAV rows (optional): ``(|p[n,i] - p[n,j]| - z) / s``, same weights;
* motion rows: the constant-velocity prior between consecutive epochs whitened by ``Q(dt)^-1/2`` (linear,
  so its Jacobian is built once);
* bias prior rows: ``b / bias_sigma`` (``bias_sigma`` defaults to 0.1 m, the LinkTrack ranging accuracy the
  solvers use as their default sigma). It fixes the gauge (adding a constant to every anchor offset and
  subtracting it from every tag offset changes no range) and keeps offsets that the geometry cannot
  separate from position (e.g. height in a constant-height flight) near zero.

Before solving, ranges that repeat the previous epoch's value on the same link and channel exactly are
dropped as stale: a moving UAV cannot keep a centimetre-quantised range identical from one point to the
next, and the Zhang 2025 data repeat 17-25 % of their ranges that way.

The problem is solved by Gauss-Newton with IRLS on the sparse normal equations (SuperLU); it starts from
per-epoch robust fixes of :func:`uwbswarm.solvers.solve` on the channel-fused ranges, interpolated over
epochs without a fix. A point left far off the line of its neighbours is started again from that line and
the whole problem solved once more, kept if its cost is lower: a robust fit cannot cross from one valley of
a point's ranges to another (on the Zhang climb flight, channel 5, the first point of UAV 1 lay 6.4 m off in
its mirror's valley across the plane of four anchors, where six of its eight ranges fit, and said OK).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from uwbswarm.arrays import BoolArray, FloatArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.estimate import Estimates, Status
from uwbswarm.solvers import DEFAULT_SIGMA_M, LOSS_CONSTANTS, Loss, solve
from uwbswarm.solvers.loss import irls_weights
from uwbswarm.tracking.models import DEFAULT_Q, cv_process_noise

__all__ = ["BiasModel", "FlightTrack", "stale_mask", "track_flight"]

#: Cauchy constant in robust-scale units (95 % efficiency on Gaussian noise).
CAUCHY_C = float(LOSS_CONSTANTS[Loss.CAUCHY])
#: The motion prior contradicts the ranges when the flight's robust range scale exceeds the per-epoch fixes'
#: by this factor. When the prior holds, the flight's residuals are those of the per-epoch fits give or take
#: the redundancy the prior and the offsets add (a factor 0.7-1.3), and its offsets only take misfit away; a
#: UAV that moves farther between epochs than ``q`` allows leaves residuals of metres (a survey of scattered
#: points: 2.2 m against 0.1 m). Then ``q`` is raised by MOTION_Q_STEP and the flight solved again, up to
#: MAX_MOTION_Q (a prior that no longer constrains anything).
MISFIT_RATIO = 3.0
MOTION_Q_STEP = 100.0
MAX_MOTION_Q = 1e6
#: Cauchy weight below which a range counts as set aside by the fit (residual beyond CAUCHY_C robust scales).
KEPT_WEIGHT = 0.5
#: Iterations during which the robust scale is re-estimated, then frozen so the iteration converges.
_SCALE_ITERATIONS = 5
_MAD_TO_SIGMA = 1.4826
_MIN_RANGE_M = 1e-9


class BiasModel(Choice):
    """Range offsets estimated with the flight: ``none``, ``anchor`` (one per anchor), ``device`` (one per
    anchor and channel plus one per tag and channel)."""

    __label__ = "bias model"

    NONE = "none"
    ANCHOR = "anchor"
    DEVICE = "device"


@dataclass(frozen=True, slots=True)
class FlightTrack:
    """Result of :func:`track_flight`.

    Attributes
    ----------
    positions : (N, K, 3) float, m
    velocities : (N, K, 3) float, m per time unit of ``times``
    covariance : (N, K, 3, 3) float, m^2
        Position covariance from the final weighted normal matrix (NaN when not computed).
    anchor_bias : (C, M) float, m
        Estimated range offset per channel and anchor (0 where not estimated).
    tag_bias : (C, K) float, m
    q : float
        The motion prior's acceleration PSD used: the one asked for, or a larger one when that prior
        contradicted the ranges (see MISFIT_RATIO).
    range_scale : float, m
        Robust scale of the range residuals.
    stale : (N, K, C, M) bool
        Ranges dropped as stale.
    weights : (N, K, C, M) float
        Final Cauchy weights (NaN where no range was used).
    iterations : int
    converged : bool
    """

    positions: FloatArray
    velocities: FloatArray
    covariance: FloatArray
    anchor_bias: FloatArray
    tag_bias: FloatArray
    q: float
    range_scale: float
    stale: BoolArray
    weights: FloatArray
    iterations: int
    converged: bool

    def to_estimates(self, times: npt.ArrayLike, tag_ids: npt.ArrayLike, key: str = "epoch") -> Estimates:
        """The smoothed flight as the estimate contract's :class:`~uwbswarm.estimate.Estimates` (ranges
        used: the finite ranges not dropped as stale, summed over channels)."""
        shape = (*self.positions.shape[:2], -1)
        fit = (np.isfinite(self.weights) & ~self.stale).reshape(shape)
        used = fit.sum(axis=-1)
        # A point whose ranges the robust fit mostly set aside (Cauchy weight under 1/2: a residual beyond
        # CAUCHY_C robust scales) is where the motion prior, not its ranges, placed it: a UAV that jumped
        # farther than the prior allows, or ranges that contradict the flight. It is not OK.
        kept = (fit & (np.nan_to_num(self.weights.reshape(shape)) >= KEPT_WEIGHT)).sum(axis=-1)
        ok = np.isfinite(self.positions).all(axis=-1)
        status = np.where(ok, int(Status.OK), int(Status.TOO_FEW_RANGES)).astype(np.int64)
        status[ok & (2 * kept < used)] = int(Status.INCONSISTENT)
        # A point without a range left (all missing or stale) is where the motion prior alone put it.
        status[ok & (used == 0)] = int(Status.PREDICTED)
        return Estimates(
            key,
            np.asarray(times, dtype=np.float64),
            np.asarray(tag_ids, dtype=np.int64),
            self.positions,
            self.covariance,
            used.astype(np.int64),
            status,
            self.velocities,
            method="flight",
        )


def stale_mask(ranges: npt.ArrayLike) -> BoolArray:
    """Ranges equal to the previous epoch's on the same link (axis 0 is time), as a bool array. (Every such
    repeat, a tag's at rest too: on range tables :func:`uwbswarm.pipeline.inputs.stale_repeats` keeps those,
    and the pipeline's flight solve uses that rule instead.)"""
    r = np.asarray(ranges, dtype=np.float64)
    out = np.zeros(r.shape, dtype=bool)
    out[1:] = np.isfinite(r[1:]) & (r[1:] == r[:-1])
    return out


def _initial_positions(anchors: FloatArray, r: FloatArray) -> FloatArray:
    n, k, c, m = r.shape
    fused = r.reshape(n, k, c * m)
    fixes = solve(np.tile(anchors, (c, 1)), fused, method="robust", loss="cauchy").positions
    t = np.arange(n)
    for u in range(k):
        ok = np.all(np.isfinite(fixes[:, u]), axis=1)
        if not np.any(ok):
            raise GeometryError(f"UAV {u} has no per-epoch fix in {n} epochs; cannot start the flight solve")
        for axis in range(3):
            fixes[:, u, axis] = np.interp(t, t[ok], fixes[ok, u, axis])
    return np.asarray(fixes, dtype=np.float64)


def _motion_rows(times: FloatArray, k: int, q: float, n_pos: int, n_x: int) -> sp.csr_matrix:
    """Whitened CV prior rows (6 (N-1) K, n_x): ``W [p1 - p0 - dt v0; v1 - v0]`` with ``W = chol(Q)^-1``."""
    rows, cols, vals = [], [], []
    eye, zero = np.eye(3), np.zeros((3, 3))
    row0 = 0
    for e in range(times.size - 1):
        dt = max(float(times[e + 1] - times[e]), 1e-6)
        w = np.linalg.inv(np.linalg.cholesky(cv_process_noise(dt, q)))
        blocks = (
            np.vstack([-eye, zero]),
            np.vstack([-dt * eye, -eye]),
            np.vstack([eye, zero]),
            np.vstack([zero, eye]),
        )
        for u in range(k):
            p0, p1 = 3 * (e * k + u), 3 * ((e + 1) * k + u)
            for base, blk in zip((p0, n_pos + p0, p1, n_pos + p1), blocks, strict=True):
                wb = w @ blk  # (6, 3)
                ii, jj = np.nonzero(wb)
                rows.append(row0 + ii)
                cols.append(base + jj)
                vals.append(wb[ii, jj])
            row0 += 6
    if not rows:
        return sp.csr_matrix((0, n_x))
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(row0, n_x)
    )


def track_flight(
    anchors: npt.ArrayLike,
    ranges: npt.ArrayLike,
    times: npt.ArrayLike | None = None,
    inter_ranges: npt.ArrayLike | None = None,
    *,
    q: float = DEFAULT_Q,
    bias: BiasModel | str = BiasModel.DEVICE,
    bias_sigma: float = DEFAULT_SIGMA_M,
    drop_stale: bool = True,
    smooth: bool = True,
    max_iter: int = 50,
    tol: float = 1e-4,
    covariance: bool = True,
) -> FlightTrack:
    """Robust whole-flight smoothing with bias self-calibration (see the module docstring).

    Parameters
    ----------
    anchors : (M, 3) float, m
    ranges : (N, K, C, M), (N, K, C*M) or (N, K, M) float, m
        Anchor ranges per epoch, UAV, channel and anchor; NaN (or <= 0) where missing. A last axis of
        C*M is read as C channel blocks of M anchors (channel-major). To smooth each channel on its own
        (``--channels each``), call once per channel with ``ranges[:, :, c]``.
    times : (N,) float, optional
        Epoch times (s, or any unit: ``q`` is per that unit). Default ``0, 1, ..., N-1`` (one unit per
        epoch, as for the Zhang 2025 trajectory points).
    inter_ranges : (N, K, K) float, m, optional
        Measured UAV-UAV ranges (upper triangle used; never derived distances).
    q : float
        CV acceleration PSD, m^2 per time unit cubed (default 1: velocity changes of 1 m per unit).
    bias : {"none", "anchor", "device"}
    bias_sigma : float, m
        Prior standard deviation of each offset.
    drop_stale : bool
        Drop exact repeats of the previous epoch's range on the same link. Right for waypoint data such as
        the Zhang 2025 points (the UAV moved between epochs); for a high-rate stream of a hovering UAV, where
        a centimetre-quantised range legitimately repeats, pass False.
    smooth : bool
        Include the motion prior (False: independent epochs, still jointly calibrated).
    max_iter, tol : int, float (m)
    covariance : bool
        Compute position covariances (one sparse solve per epoch; NaN when False).

    Returns
    -------
    FlightTrack
    """
    a = np.asarray(anchors, dtype=np.float64)
    r = np.asarray(ranges, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise GeometryError(f"anchors have shape {a.shape}; expected (M, 3)")
    if r.ndim == 3:
        m_count = a.shape[0]
        cm = r.shape[2]
        # (N, K, C*M) channel-stacked (channel-major) or (N, K, M) one channel
        r = r.reshape(r.shape[0], r.shape[1], cm // m_count, m_count) if cm % m_count == 0 else r[:, :, None]
    if r.ndim != 4 or r.shape[3] != a.shape[0]:
        raise GeometryError(f"ranges have shape {np.shape(ranges)}; expected (N, K, C, {a.shape[0]})")
    n, k, c, m = r.shape
    t = np.arange(n, dtype=np.float64) if times is None else np.asarray(times, dtype=np.float64)
    if t.shape != (n,) or np.any(np.diff(t) < 0):
        raise GeometryError(f"times have shape {t.shape}; expected non-decreasing ({n},)")
    bmodel = BiasModel.parse(bias)
    if bias_sigma <= 0 or q <= 0:
        raise ConfigError(f"bias_sigma and q must be > 0; got {bias_sigma} and {q}")
    stale = stale_mask(r) if drop_stale else np.zeros(r.shape, dtype=bool)
    r = np.where(stale | ~(r > 0), np.nan, r)
    x0 = _initial_positions(a, r)
    en, ek, ec, em = np.nonzero(np.isfinite(r))
    z = r[en, ek, ec, em]
    n_pos = 3 * n * k
    n_vel = n_pos if smooth else 0
    if bmodel is BiasModel.DEVICE:
        n_b, bcols = c * m + c * k, [ec * m + em, c * m + ec * k + ek]
    elif bmodel is BiasModel.ANCHOR:
        n_b, bcols = m, [em]
    else:
        n_b, bcols = 0, []
    n_x = n_pos + n_vel + n_b
    ii = jj = np.zeros(0, dtype=np.int64)
    zi = np.zeros(0)
    if inter_ranges is not None:
        qq = np.asarray(inter_ranges, dtype=np.float64)
        if qq.shape != (n, k, k):
            raise GeometryError(f"inter_ranges have shape {qq.shape}; expected ({n}, {k}, {k})")
        en_i, ui_, uj_ = np.nonzero(np.triu(np.isfinite(qq) & (qq > 0), 1))
        zi = qq[en_i, ui_, uj_]
        ii, jj = (en_i * k + ui_).astype(np.int64), (en_i * k + uj_).astype(np.int64)
    x = np.zeros(n_x)
    x[:n_pos] = x0.ravel()
    if smooth and n > 1:
        x[n_pos : 2 * n_pos] = np.gradient(x0, t, axis=0).ravel() if np.all(np.diff(t) > 0) else 0.0
    motion = _motion_rows(t, k, q, n_pos, n_x) if smooth else sp.csr_matrix((0, n_x))
    fit = _Fit(
        anchors=a,
        z=z,
        zi=zi,
        point=en * k + ek,
        anchor=em,
        ii=ii,
        jj=jj,
        bcols=bcols,
        n_pos=n_pos,
        b0=n_pos + n_vel,
        n_x=n_x,
        h_motion=(motion.T @ motion).tocsc(),
        prior=np.concatenate([np.full(n_pos + n_vel, 1e-9), np.full(n_b, 1.0 / bias_sigma**2)]),
    )
    x, h, w, scale, it, converged = fit.run(x, max_iter, tol)
    if smooth and n > 2:
        # A point the robust fit placed in another valley of its ranges than its neighbours' (two ranges
        # of eight metres off can leave two places that fit six each; the motion prior cannot pull a point
        # metres across): started again from the line of its neighbours, kept if the whole cost falls.
        jumped = _off_the_line(x[:n_pos].reshape(n, k, 3), t)
        if jumped.any():
            p = x[:n_pos].reshape(n, k, 3)
            again = x.copy()
            again[:n_pos] = np.where(jumped[..., None], _neighbours_line(p, t), p).ravel()
            other = fit.run(again, max_iter, tol, scale)
            if fit.cost(other[0], scale) < fit.cost(x, scale):
                x, h, w, _, it, converged = other
    cov = _position_covariance(h, n, k, n_vel) if covariance else np.full((n, k, 3, 3), np.nan)
    weights = np.full(r.shape, np.nan)
    weights[en, ek, ec, em] = w[: z.size]
    ab, tb = np.zeros((c, m)), np.zeros((c, k))
    xb = x[n_pos + n_vel :]
    if bmodel is BiasModel.DEVICE:
        ab, tb = xb[: c * m].reshape(c, m), xb[c * m :].reshape(c, k)
    elif bmodel is BiasModel.ANCHOR:
        ab = np.tile(xb, (c, 1))
    vel = x[n_pos : n_pos + n_vel].reshape(n, k, 3) if smooth else np.full((n, k, 3), np.nan)
    if smooth and n > 1 and q * MOTION_Q_STEP <= MAX_MOTION_Q:
        p0 = x0.reshape(-1, 3)[en * k + ek]
        res0 = np.linalg.norm(p0 - a[em], axis=1) - z
        fix_scale = _MAD_TO_SIGMA * float(np.median(np.abs(res0 - np.median(res0))))
        if scale > MISFIT_RATIO * max(fix_scale, 1e-3):
            return track_flight(
                anchors,
                ranges,
                times,
                inter_ranges,
                q=q * MOTION_Q_STEP,
                bias=bias,
                bias_sigma=bias_sigma,
                drop_stale=drop_stale,
                smooth=smooth,
                max_iter=max_iter,
                tol=tol,
                covariance=covariance,
            )
    return FlightTrack(
        positions=x[:n_pos].reshape(n, k, 3),
        velocities=vel,
        covariance=cov,
        anchor_bias=ab,
        tag_bias=tb,
        q=q,
        range_scale=scale,
        stale=stale,
        weights=weights,
        iterations=it,
        converged=converged,
    )


#: A point lies off its neighbours' line when it is this many times the flight's median distance from it,
#: and at least :data:`JUMP_MIN_M` (:func:`_off_the_line`). These only choose where the fit is started again;
#: whether the new start is kept is the whole cost's call, so they are generous: 1 m is ten times the
#: radios' rated accuracy and beyond the 0.5-0.9 m the Zhang 2025 UAVs move between points.
JUMP_FACTOR = 5.0
JUMP_MIN_M = 1.0


@dataclass(frozen=True, slots=True)
class _Fit:
    """The flight's robust least squares (the module docstring's rows) for Gauss-Newton with IRLS.

    ``point`` and ``anchor`` are each anchor range's position index (epoch x K + UAV) and anchor; ``ii`` and
    ``jj`` each inter-UAV range's two position indices; ``bcols`` the offset columns of each anchor range
    (from ``b0``); ``prior`` the inverse variances on the diagonal (offsets; a 1e-9 damping elsewhere)."""

    anchors: FloatArray
    z: FloatArray
    zi: FloatArray
    point: npt.NDArray[np.intp]
    anchor: npt.NDArray[np.intp]
    ii: npt.NDArray[np.int64]
    jj: npt.NDArray[np.int64]
    bcols: list[npt.NDArray[np.intp]]
    n_pos: int
    b0: int
    n_x: int
    h_motion: sp.csc_matrix
    prior: FloatArray

    def _rows(self, x: FloatArray) -> tuple[FloatArray, sp.csr_matrix]:
        """Range residuals (m) at ``x`` and their Jacobian."""
        p = x[: self.n_pos].reshape(-1, 3)
        diff = p[self.point] - self.anchors[self.anchor]
        d = np.maximum(np.linalg.norm(diff, axis=1), _MIN_RANGE_M)
        offs = sum((x[self.b0 + bc] for bc in self.bcols), np.zeros(self.z.size))
        di = p[self.ii] - p[self.jj]
        dd = np.maximum(np.linalg.norm(di, axis=1), _MIN_RANGE_M)
        res = np.concatenate([d + offs - self.z, dd - self.zi])
        jac = _range_jacobian(
            diff / d[:, None],
            3 * self.point,
            self.bcols,
            self.b0,
            di / dd[:, None],
            self.ii,
            self.jj,
            self.n_x,
        )
        return res, jac

    def cost(self, x: FloatArray, scale: float) -> float:
        """The objective IRLS descends, at a fixed robust ``scale`` (m): the Cauchy loss of the range
        residuals in units of ``scale`` squared, plus the motion and offset priors."""
        res = self._rows(x)[0]
        c = CAUCHY_C * scale
        return float(
            0.5 * c**2 * np.log1p((res / c) ** 2).sum() / scale**2
            + 0.5 * x @ (self.h_motion @ x)
            + 0.5 * (self.prior[self.b0 :] * x[self.b0 :] ** 2).sum()
        )

    def run(
        self, x: FloatArray, max_iter: int, tol: float, scale: float | None = None
    ) -> tuple[FloatArray, sp.csc_matrix, FloatArray, float, int, bool]:
        """(x, normal matrix, final weights, scale, iterations, converged) from the start ``x``; the robust
        scale re-estimated during the first iterations unless given."""
        fixed = scale is not None
        s = 1.0 if scale is None else scale
        converged, it = False, 0
        w = np.ones(self.z.size + self.zi.size)
        h = sp.csc_matrix((self.n_x, self.n_x))
        mask = np.concatenate([np.zeros(self.b0), np.ones(self.n_x - self.b0)])
        while it < max_iter:
            it += 1
            res, jac = self._rows(x)
            if not fixed and it <= _SCALE_ITERATIONS:
                s = max(_MAD_TO_SIGMA * float(np.median(np.abs(res - np.median(res)))), 1e-3)
            w = irls_weights(res, Loss.CAUCHY, CAUCHY_C * s)  # Cauchy IRLS weights
            wr = w / s**2
            h = (jac.T @ sp.diags(wr) @ jac + self.h_motion + sp.diags(self.prior)).tocsc()
            g = jac.T @ (wr * res) + self.h_motion @ x + self.prior * mask * x
            step = spla.splu(h).solve(-g)
            x = x + step
            if float(np.max(np.abs(step))) < tol:
                converged = True
                break
        return x, h, w, s, it, converged


def _neighbours_line(p: FloatArray, t: FloatArray) -> FloatArray:
    """(N, K, 3): each point where the line through its two neighbours in time puts it (the first and last
    points: the line through the next two, or the two before). Needs N >= 3."""
    line = np.empty_like(p)
    frac = ((t[1:-1] - t[:-2]) / np.maximum(t[2:] - t[:-2], 1e-12))[:, None, None]
    line[1:-1] = p[:-2] + frac * (p[2:] - p[:-2])
    for e, i, j in ((0, 1, 2), (-1, -2, -3)):
        span = t[j] - t[i]
        # Out along the line at most twice its span (times a hair apart would throw it far).
        line[e] = (
            p[i] + (p[j] - p[i]) * float(np.clip((t[e] - t[i]) / span, -2.0, 2.0)) if span != 0 else p[i]
        )
    return line


def _off_the_line(p: FloatArray, t: FloatArray) -> BoolArray:
    """(N, K) bool: the points farther from their neighbours' line (:func:`_neighbours_line`) than
    :data:`JUMP_FACTOR` times the flight's median (over 5 points or more) and :data:`JUMP_MIN_M`, and
    farther than both neighbours (a point's neighbours lie off the line it bends)."""
    d = np.linalg.norm(p - _neighbours_line(p, t), axis=-1)
    # Over 3-4 points the jump is much of the median itself: there any point off by JUMP_MIN_M is tried.
    typical = JUMP_FACTOR * float(np.median(d)) if len(p) > 4 else 0.0
    far = d > max(typical, JUMP_MIN_M)
    padded = np.pad(d, ((1, 1), (0, 0)), constant_values=-np.inf)
    return np.asarray(far & (d >= padded[:-2]) & (d >= padded[2:]), dtype=bool)


def _range_jacobian(
    ua: FloatArray,
    pidx: npt.NDArray[np.intp],
    bcols: list[npt.NDArray[np.intp]],
    b0: int,
    ui: FloatArray,
    ii: npt.NDArray[np.int64],
    jj: npt.NDArray[np.int64],
    n_x: int,
) -> sp.csr_matrix:
    """Rows ``[u^T in p's slots, 1 per offset column]`` per anchor range, ``[u^T, -u^T]`` per inter range."""
    la, li = ua.shape[0], ui.shape[0]
    off = np.arange(3)
    rows = [np.repeat(np.arange(la), 3)]
    cols = [(pidx[:, None] + off).ravel()]
    vals = [ua.ravel()]
    for bc in bcols:
        rows.append(np.arange(la))
        cols.append(b0 + bc)
        vals.append(np.ones(la))
    if li:
        i3, j3 = 3 * ii, 3 * jj
        rows += [np.repeat(la + np.arange(li), 3)] * 2
        cols += [(i3[:, None] + off).ravel(), (j3[:, None] + off).ravel()]
        vals += [ui.ravel(), -ui.ravel()]
    return sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(la + li, n_x)
    )


def _position_covariance(h: sp.csc_matrix, n: int, k: int, n_vel: int) -> FloatArray:
    """Diagonal 3x3 position blocks of ``h^-1`` in time and memory linear in the epochs.

    In epoch order the states ``[p_e; v_e]`` (6K each, 3K without velocities) form a block-tridiagonal
    matrix ``A`` (the motion rows couple neighbouring epochs only), bordered by the offsets ``b``::

        h = [[A, B], [B^T, D]],   S = D - B^T A^-1 B   (the offsets' Schur complement)
        diag(h^-1)_e = diag(A^-1)_e + Y_e S^-1 Y_e^T,   Y = A^-1 B

    The diagonal blocks of ``A^-1`` come from the two-sweep recursion of block-tridiagonal matrices (the
    RTS smoother's covariance recursion in information form)::

        L_0 = A_00,   L_e = A_ee - A_e-1,e^T L_e-1^-1 A_e-1,e                  (forward)
        G_N-1 = L_N-1^-1,   G_e = L_e^-1 + L_e^-1 A_e,e+1 G_e+1 A_e,e+1^T L_e^-1     (backward)

    and ``Y`` from one sparse LU of ``A`` (banded, so linear fill) with one column per offset. The former
    version solved 3K right-hand sides per epoch against the whole matrix: quadratic in the epochs.
    """
    n_pos = 3 * n * k
    per = 3 * k * (2 if n_vel else 1)
    order = np.concatenate(
        [
            np.concatenate(
                [np.arange(3 * k * e, 3 * k * (e + 1)), n_pos + np.arange(3 * k * e, 3 * k * (e + 1))]
            )
            if n_vel
            else np.arange(3 * k * e, 3 * k * (e + 1))
            for e in range(n)
        ]
    )
    n_s = len(order)
    rest = np.arange(n_s, h.shape[0])
    hp = h[np.concatenate([order, rest])][:, np.concatenate([order, rest])].tocsc()
    a = hp[:n_s, :n_s].tocsr()
    diag = [a[e * per : (e + 1) * per, e * per : (e + 1) * per].toarray() for e in range(n)]
    off = [a[e * per : (e + 1) * per, (e + 1) * per : (e + 2) * per].toarray() for e in range(n - 1)]
    lower = [diag[0]]
    for e in range(1, n):
        lower.append(diag[e] - off[e - 1].T @ np.linalg.solve(lower[e - 1], off[e - 1]))
    g = [np.zeros((per, per))] * n
    g[n - 1] = np.linalg.inv(lower[n - 1])
    for e in range(n - 2, -1, -1):
        li = np.linalg.inv(lower[e])
        g[e] = li + li @ off[e] @ g[e + 1] @ off[e].T @ li
    blocks = np.stack(g)
    if len(rest):
        b = hp[:n_s, n_s:].toarray()
        y = spla.splu(a.tocsc()).solve(b)  # A^-1 B, (n_s, n_b)
        schur = hp[n_s:, n_s:].toarray() - b.T @ y
        ys = y.reshape(n, per, -1)
        blocks = blocks + np.einsum("eib,bc,ejc->eij", ys, np.linalg.inv(schur), ys)
    cov = np.empty((n, k, 3, 3))
    for u in range(k):
        cov[:, u] = blocks[:, 3 * u : 3 * u + 3, 3 * u : 3 * u + 3]
    return cov
