"""Extended Kalman filter for a cluster of UAVs ranging to anchors and to each other.

The predict / update cycle
--------------------------
The filter keeps a Gaussian belief about the state ``x`` (mean) with covariance ``P``. For K UAVs the state
stacks each UAV's position and velocity, ``x = [p_1, v_1, ..., p_K, v_K]`` (6K,) (see
:mod:`uwbswarm.tracking.models`).

*Predict* moves the belief forward by ``dt`` with the constant-velocity model ``F`` and widens it by the
process noise ``Q`` (what the model cannot foresee)::

    x <- F x
    P <- F P F^T + Q

*Update* takes one range at a time (sequential scalar updates, as the Crazyflie firmware does: every range
is used the moment it arrives, and a scalar update needs no matrix inverse). A range ``z`` to anchor ``a``
predicts ``h(x) = |p_k - a|``; linearised at the prior mean its Jacobian row ``H`` (1, 6K) holds the unit
vector ``u^T = (p_k - a)^T / |p_k - a|`` in UAV k's position slots. An inter-UAV range ``|p_i - p_j|`` has
``u^T`` in UAV i's slots and ``-u^T`` in UAV j's, which is what couples the UAVs (the cluster filter). Then::

    nu = z - h(x)                 innovation (m)
    S  = H P H^T + R              innovation variance (m^2), R = sigma^2
    K  = P H^T / S                Kalman gain (6K,)
    x <- x + K nu
    P <- P - K S K^T

Gating: a range whose normalised innovation squared ``NIS = nu^2 / S`` exceeds the chi-square quantile
``chi2.ppf(gate_prob, 1)`` is rejected (not used), and recorded as such. Optional robust update: ranges
inside the gate but beyond ``c`` standard deviations (Huber, c = 1.345) are down-weighted by inflating
``R`` to ``R / w`` with the Huber weight ``w = c sqrt(S) / |nu|``.

Symbols: x state mean, P state covariance, F transition, Q process noise, H measurement Jacobian, R range
variance, z range, nu innovation, S innovation variance, K gain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.special import chdtri  # the chi-square quantile, without importing scipy.stats

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import ConfigError, GeometryError
from uwbswarm.tracking.models import DEFAULT_Q, STATE_DIM, cluster_cv

__all__ = [
    "DEFAULT_GATE_PROB",
    "HUBER_C",
    "ClusterEkf",
    "RangeUpdate",
    "kalman_update",
]

#: Gate probability: a correct range is rejected once in 1,000 (3.29 sigma).
DEFAULT_GATE_PROB = 0.999
#: Huber constant of the robust update, in innovation standard deviations (95 % Gaussian efficiency).
HUBER_C = 1.345
_MIN_RANGE_M = 1e-9


@dataclass(frozen=True, slots=True)
class RangeUpdate:
    """What one scalar range update did.

    Attributes
    ----------
    innovation : float, m
        ``z - h(x)`` at the prior.
    variance : float, m^2
        ``S`` (with the un-inflated R).
    nis : float
        ``innovation^2 / variance``.
    accepted : bool
        False when gated out (the state is unchanged).
    weight : float
        Robust weight applied (1 for a plain update, 0 when rejected).
    """

    innovation: float
    variance: float
    nis: float
    accepted: bool
    weight: float


def kalman_update(
    x: FloatArray, p: FloatArray, h: FloatArray, idx: npt.NDArray[np.intp], innovation: float, r: float
) -> tuple[FloatArray, FloatArray, float]:
    """Scalar Kalman update with a sparse Jacobian row, in place on copies.

    Parameters
    ----------
    x : (n,) float
        Prior mean.
    p : (n, n) float
        Prior covariance.
    h : (q,) float
        Non-zero entries of the Jacobian row ``H``, at state indices ``idx`` (q,).
    innovation : float
        ``z - h(x)``.
    r : float
        Measurement variance.

    Returns
    -------
    x, p, s
        Posterior mean (n,), covariance (n, n) and the innovation variance ``S``.
    """
    pht = p[:, idx] @ h  # P H^T (n,)
    s = float(h @ pht[idx]) + r  # S = H P H^T + R
    gain = pht / s  # K = P H^T / S
    x_new = x + gain * innovation  # x <- x + K nu
    p_new = p - np.outer(gain, pht)  # P <- P - K S K^T  (K S = P H^T)
    p_new = 0.5 * (p_new + p_new.T)  # keep P symmetric against rounding
    return x_new, p_new, s


class ClusterEkf:
    """A running EKF over K UAVs with constant-velocity motion and range updates.

    Parameters
    ----------
    anchors : (M, 3) float, m
    x0 : (K, 6) float, m and m/s
        Initial positions and velocities.
    p0 : (6K, 6K) or (K, 6, 6) float
        Initial covariance (joint, or per-UAV blocks).
    q : float, m^2/s^3
        Acceleration PSD of the CV model.
    gate_prob : float or None
        Gate probability in (0, 1); None disables gating.
    robust : bool
        Huber down-weighting of large innovations inside the gate.
    """

    def __init__(
        self,
        anchors: npt.ArrayLike,
        x0: npt.ArrayLike,
        p0: npt.ArrayLike,
        *,
        q: float = DEFAULT_Q,
        gate_prob: float | None = DEFAULT_GATE_PROB,
        robust: bool = False,
    ) -> None:
        a = np.asarray(anchors, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 3:
            raise GeometryError(f"anchors have shape {a.shape}; expected (M, 3)")
        x = np.asarray(x0, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != STATE_DIM or not np.all(np.isfinite(x)):
            raise GeometryError(f"x0 has shape {x.shape}; expected finite (K, 6) positions and velocities")
        k = x.shape[0]
        pm = np.asarray(p0, dtype=np.float64)
        if pm.shape == (k, STATE_DIM, STATE_DIM):
            full = np.zeros((STATE_DIM * k, STATE_DIM * k))
            for i in range(k):
                full[STATE_DIM * i : STATE_DIM * (i + 1), STATE_DIM * i : STATE_DIM * (i + 1)] = pm[i]
            pm = full
        if pm.shape != (STATE_DIM * k, STATE_DIM * k):
            raise GeometryError(f"p0 has shape {pm.shape}; expected ({6 * k}, {6 * k}) or ({k}, 6, 6)")
        if gate_prob is not None and not 0.0 < gate_prob < 1.0:
            raise ConfigError(f"gate_prob is {gate_prob}; expected a probability in (0, 1) or None")
        if q < 0:
            raise ConfigError(f"q is {q}; expected >= 0 m^2/s^3")
        self.anchors = a
        self.k = k
        self.q = float(q)
        self.x = x.reshape(-1).copy()
        self.p = pm.copy()
        self.gate = float(chdtri(1, 1.0 - gate_prob)) if gate_prob is not None else np.inf
        self.robust = robust
        self._pos_idx = [np.arange(STATE_DIM * u, STATE_DIM * u + 3) for u in range(k)]

    @property
    def state(self) -> FloatArray:
        """(K, 6) current positions and velocities."""
        return self.x.reshape(self.k, STATE_DIM).copy()

    def predict(self, dt: float) -> tuple[FloatArray, FloatArray]:
        """Propagate by ``dt`` s; returns the transition F (6K, 6K) and process noise Q used."""
        if dt < 0:
            raise ConfigError(f"time step is {dt} s; times must not decrease")
        f, qm = cluster_cv(dt, self.q, self.k)
        self.x = f @ self.x  # x <- F x
        self.p = f @ self.p @ f.T + qm  # P <- F P F^T + Q
        self.p = 0.5 * (self.p + self.p.T)  # keep P symmetric against rounding
        return f, qm

    def _apply(self, h: FloatArray, idx: npt.NDArray[np.intp], nu: float, r: float) -> RangeUpdate:
        pht = self.p[:, idx] @ h  # P H^T (6K,)
        hph = float(h @ pht[idx])  # H P H^T
        s0 = hph + r  # S = H P H^T + R
        nis = nu * nu / s0  # NIS = nu^2 / S
        if not nis <= self.gate:
            return RangeUpdate(nu, s0, nis, False, 0.0)
        w = 1.0
        if self.robust and abs(nu) > HUBER_C * np.sqrt(s0):
            w = HUBER_C * np.sqrt(s0) / abs(nu)  # Huber weight on the normalised innovation
        s_eff = hph + r / w  # S with R <- R / w
        gain = pht / s_eff  # K = P H^T / S
        self.x = self.x + gain * nu  # x <- x + K nu
        self.p = self.p - np.outer(gain, pht)  # P <- P - K S K^T  (K S = P H^T)
        return RangeUpdate(nu, s0, nis, True, w)

    def restart(self, k: int, position: FloatArray, covariance: FloatArray, velocity_sigma: float) -> None:
        """Start UAV ``k`` afresh at ``position`` (3,) m with that (3, 3) m² covariance and zero velocity of
        standard deviation ``velocity_sigma`` m/s, uncorrelated with the other UAVs (a diverged track)."""
        block = np.arange(STATE_DIM * k, STATE_DIM * (k + 1))
        self.x[block] = np.concatenate([np.asarray(position, dtype=np.float64), np.zeros(3)])
        self.p[block, :] = 0.0
        self.p[:, block] = 0.0
        self.p[np.ix_(block[:3], block[:3])] = covariance
        self.p[block[3:], block[3:]] = velocity_sigma**2

    def update_anchor(self, k: int, m: int, z: float, sigma: float) -> RangeUpdate:
        """Use the range ``z`` (m) from UAV ``k`` to anchor ``m`` with standard deviation ``sigma`` (m)."""
        idx = self._pos_idx[k]
        diff = self.x[idx] - self.anchors[m]
        dist = max(float(np.sqrt(diff @ diff)), _MIN_RANGE_M)
        h = diff / dist  # H = u^T in UAV k's position slots
        return self._apply(h, idx, z - dist, sigma * sigma)

    def update_inter(self, i: int, j: int, z: float, sigma: float) -> RangeUpdate:
        """Use the inter-UAV range ``z`` (m) between UAVs ``i`` and ``j`` (joint update of both)."""
        diff = self.x[self._pos_idx[i]] - self.x[self._pos_idx[j]]
        dist = max(float(np.sqrt(diff @ diff)), _MIN_RANGE_M)
        u = diff / dist
        h = np.concatenate([u, -u])  # H = [u^T in UAV i's slots, -u^T in UAV j's]
        idx = np.concatenate([self._pos_idx[i], self._pos_idx[j]])
        return self._apply(h, idx, z - dist, sigma * sigma)
