"""Closed-loop UWB navigation of a point-mass multirotor (Xianjia et al. 2021, Figs. 3-4).

Each control period is one TDMA round: every tag ranges with every anchor in turn while the vehicle moves
(:func:`~uwbswarm.sim.tiers.tdma_schedule`), the ranges go through the error model, the solver turns them into
a fix, and the fix is the feedback of the position controller. Feedback modes:

- ``truth``: the controller sees the true position (the paper's "flights based on ground truth"); the UWB fix
  is still computed, so this gives the positioning error of a well-flown path;
- ``epoch``: the per-round UWB fix (Gauss-Newton started from the previous fix);
- ``tracked``: the per-round fix smoothed by a constant-velocity Kalman filter.

Vehicle and controller: the reference ``r(t)`` moves along the planned polyline at the cruise speed; the
velocity command is ``v_c = v_ref + k_p (r - p_hat)``, saturated at ``max_speed_mps``; the vehicle's velocity
follows ``v_c`` as a first-order lag of time constant ``tau_s`` with the acceleration saturated at
``max_accel_mps2`` and a Gauss-Markov wind gust added; it is integrated with ``substeps`` Euler steps per
round.

Errors are reported in XY and Z separately: positioning error = fix - true position; navigation error = true
position - nearest point of the planned path (for the vertical flight the XY part is the planar distance to
the vertical line, as in the paper's Fig. 4).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import ConfigError
from uwbswarm.ranging.models import GaussianNoise, RangeErrorModel
from uwbswarm.sim.scenes import Scene
from uwbswarm.sim.tiers import TIERS_SIGMA_M, path_length, sample_path, tag_offsets, tdma_schedule
from uwbswarm.solvers.gauss_newton import solve_gauss_newton

__all__ = [
    "ClosedLoopResult",
    "Feedback",
    "Multirotor",
    "distance_to_path",
    "run_closed_loop",
]

FloatArray = npt.NDArray[np.float64]


class Feedback(enum.StrEnum):
    """What the position controller is fed with."""

    TRUTH = "truth"
    EPOCH = "epoch"
    TRACKED = "tracked"

    @classmethod
    def parse(cls, value: str | Feedback) -> Feedback:
        """Accept a member or its value; list the valid values on failure."""
        try:
            return cls(str(value).lower())
        except ValueError as err:
            raise ConfigError(
                f"feedback {value!r} unknown; expected one of {', '.join(m.value for m in cls)}"
            ) from err


@dataclass(frozen=True, slots=True)
class Multirotor:
    """Point-mass multirotor with a velocity loop and a position controller.

    Attributes
    ----------
    max_speed_mps : float, m/s
    max_accel_mps2 : float, m/s^2
    tau_s : float, s
        Velocity-loop time constant.
    kp_per_s : float, 1/s
        Position gain.
    gust_sigma_mps2 : float, m/s^2
        Stationary std of the wind-gust acceleration (Gauss-Markov, 2 s correlation).
    """

    max_speed_mps: float = 3.0
    max_accel_mps2: float = 4.0
    tau_s: float = 0.3
    kp_per_s: float = 0.8
    gust_sigma_mps2: float = 0.2

    def __post_init__(self) -> None:
        if (
            min(self.max_speed_mps, self.max_accel_mps2, self.tau_s, self.kp_per_s) <= 0
            or self.gust_sigma_mps2 < 0
        ):
            raise ConfigError(f"Multirotor: parameters must be positive; got {self}")


@dataclass(frozen=True, slots=True)
class ClosedLoopResult:
    """One closed-loop flight.

    Attributes
    ----------
    times_s : (N,) float64, s
        End of each TDMA round (control update).
    truth : (N, 3) float64, m
        True position at the update.
    estimate : (N, 3) float64, m
        The UWB position estimate (per-epoch fix, or the filtered one for ``tracked``).
    reference : (N, 3) float64, m
        The moving reference point on the planned path.
    positioning_xy_m, positioning_z_m : (N,) float64, m
        ``|estimate - truth|`` in the horizontal plane and vertically.
    navigation_xy_m, navigation_z_m : (N,) float64, m
        Distance of the true position from the planned path, horizontal and vertical parts.
    feedback : Feedback
    """

    times_s: FloatArray
    truth: FloatArray
    estimate: FloatArray
    reference: FloatArray
    positioning_xy_m: FloatArray
    positioning_z_m: FloatArray
    navigation_xy_m: FloatArray
    navigation_z_m: FloatArray
    feedback: Feedback


def distance_to_path(points: npt.ArrayLike, waypoints: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Horizontal and vertical offset of each point from the nearest point of a polyline.

    Parameters
    ----------
    points : (N, 3) float, m
    waypoints : (W, 3) float, m

    Returns
    -------
    xy : (N,) float64, m
    z : (N,) float64, m (absolute)
    """
    p = np.asarray(points, dtype=np.float64)
    w = np.asarray(waypoints, dtype=np.float64)
    a, b = w[:-1], w[1:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    u = np.clip(np.einsum("nij,ij->ni", p[:, None, :] - a[None], ab) / denom, 0.0, 1.0)
    nearest = a[None] + u[..., None] * ab[None]
    d = p[:, None, :] - nearest
    best = np.argmin(np.linalg.norm(d, axis=2), axis=1)
    off = d[np.arange(len(p)), best]
    return np.linalg.norm(off[:, :2], axis=1), np.abs(off[:, 2])


class _CvFilter:
    """Constant-velocity Kalman filter on 3-D position fixes (x = [p, v]; small and local to the loop)."""

    def __init__(self, p0: FloatArray, sigma_fix_m: float, accel_psd: float) -> None:
        self.x = np.concatenate([p0, np.zeros(3)])
        self.P = np.diag([sigma_fix_m**2] * 3 + [1.0] * 3)
        self.r = sigma_fix_m**2
        self.q = accel_psd

    def step(self, dt: float, z: FloatArray) -> FloatArray:
        F = np.eye(6)
        F[:3, 3:] = dt * np.eye(3)
        # Q of white acceleration noise of PSD q (continuous white-noise acceleration model).
        Q = self.q * np.block(
            [[dt**3 / 3 * np.eye(3), dt**2 / 2 * np.eye(3)], [dt**2 / 2 * np.eye(3), dt * np.eye(3)]]
        )
        self.x = F @ self.x  # predict x = F x
        self.P = F @ self.P @ F.T + Q  # P = F P F^T + Q
        if np.all(np.isfinite(z)):
            S = self.P[:3, :3] + self.r * np.eye(3)  # S = H P H^T + R, H = [I 0]
            K = self.P[:, :3] @ np.linalg.inv(S)  # K = P H^T S^-1
            self.x = self.x + K @ (z - self.x[:3])  # x = x + K (z - H x)
            self.P = (np.eye(6) - K[:, :3] @ np.eye(3, 6)) @ self.P  # P = (I - K H) P
        return np.asarray(self.x[:3].copy(), dtype=np.float64)


def run_closed_loop(
    scene: Scene,
    waypoints: npt.ArrayLike,
    rng: np.random.Generator,
    *,
    feedback: str | Feedback = Feedback.EPOCH,
    speed_mps: float = 1.0,
    rate_hz: float = 40.0,
    n_tags: int = 1,
    error_model: RangeErrorModel | None = None,
    vehicle: Multirotor | None = None,
    hover_s: float = 2.0,
    substeps: int = 4,
) -> ClosedLoopResult:
    """Fly a planned path with UWB feedback.

    Parameters
    ----------
    scene : Scene
        The anchors (responders), e.g. :func:`~uwbswarm.sim.tiers.tiers_scene`.
    waypoints : (W, 3) float, m
        The planned polyline; the flight starts at its first point.
    rng : numpy.random.Generator
    feedback : "truth", "epoch" or "tracked"
    speed_mps : float, m/s
        Cruise speed of the reference along the path.
    rate_hz : float
        TDMA exchanges per second (a round has ``n_tags * M`` exchanges and is one control period).
    n_tags : int
        1 or 2 tags on the UAV (the fix of a 2-tag UAV is the mean of its tags' fixes).
    error_model : RangeErrorModel, optional
        Default Gaussian with the paper's sigma 0.1 m.
    vehicle : Multirotor, optional
    hover_s : float, s
        Time spent hovering at the end of the path.
    substeps : int
        Euler steps of the dynamics per round.
    """
    mode = Feedback.parse(feedback)
    w = np.asarray(waypoints, dtype=np.float64)
    model = error_model if error_model is not None else GaussianNoise(TIERS_SIGMA_M)
    veh = vehicle if vehicle is not None else Multirotor()
    offsets = tag_offsets(n_tags)
    m = len(scene.anchors)
    duration = path_length(w) / speed_mps + hover_s
    sched = tdma_schedule(n_tags, m, rate_hz, duration)
    per_round = n_tags * m
    dt = per_round / rate_hz
    n = sched.cycles
    times = sched.times_s.reshape(n, per_round)
    p = w[0].copy()
    v = np.zeros(3)
    gust = np.zeros(3)
    fix_prev = w[0].copy()
    filt = _CvFilter(w[0].copy(), TIERS_SIGMA_M, accel_psd=0.5) if mode is Feedback.TRACKED else None
    h = dt / substeps
    phi_g = np.exp(-h / 2.0)
    out_truth = np.empty((n, 3))
    out_est = np.empty((n, 3))
    out_ref = np.empty((n, 3))
    sigma_fix = np.full(m, TIERS_SIGMA_M)
    for k in range(n):
        # Fly the round, recording the true position at each exchange (the vehicle moves during a round).
        slot_pos = np.empty((per_round, 3))
        s = 0
        for j in range(substeps):
            t = k * dt + j * h
            while s < per_round and times[k, s] < t + h:
                slot_pos[s] = p + v * (times[k, s] - t)
                s += 1
            fb = p if mode is Feedback.TRUTH else out_est[k - 1] if k else w[0]
            ref = sample_path(w, speed_mps, np.array([t]))[0]
            ahead = sample_path(w, speed_mps, np.array([t + h]))[0]
            v_cmd = (ahead - ref) / h + veh.kp_per_s * (ref - fb)
            speed = np.linalg.norm(v_cmd)
            if speed > veh.max_speed_mps:
                v_cmd *= veh.max_speed_mps / speed
            acc = (v_cmd - v) / veh.tau_s
            a_norm = np.linalg.norm(acc)
            if a_norm > veh.max_accel_mps2:
                acc *= veh.max_accel_mps2 / a_norm
            gust = phi_g * gust + rng.normal(0.0, veh.gust_sigma_mps2 * np.sqrt(1 - phi_g**2), 3)
            v = v + (acc + gust) * h
            p = p + v * h
        slot_pos[s:] = p
        true_r = np.linalg.norm(
            slot_pos + offsets[sched.initiator[:per_round]] - scene.anchors[sched.responder[:per_round]],
            axis=1,
        )
        meas = model.apply(true_r, rng)
        ranges = np.full((n_tags, m), np.nan)
        ranges[sched.initiator[:per_round], sched.responder[:per_round]] = meas
        x0 = fix_prev[None, :] + offsets
        fixes = solve_gauss_newton(scene.anchors, ranges, sigma=sigma_fix, x0=x0).positions - offsets
        fix = np.nanmean(fixes, axis=0) if np.isfinite(fixes).any() else np.full(3, np.nan)
        if np.all(np.isfinite(fix)):
            fix_prev = fix
        est = filt.step(dt, fix) if filt is not None else (fix if np.all(np.isfinite(fix)) else fix_prev)
        out_truth[k] = p
        out_est[k] = est
        out_ref[k] = sample_path(w, speed_mps, np.array([(k + 1) * dt]))[0]
    pos_err = out_est - out_truth
    nav_xy, nav_z = distance_to_path(out_truth, w)
    return ClosedLoopResult(
        times_s=(np.arange(n) + 1) * dt,
        truth=out_truth,
        estimate=out_est,
        reference=out_ref,
        positioning_xy_m=np.linalg.norm(pos_err[:, :2], axis=1),
        positioning_z_m=np.abs(pos_err[:, 2]),
        navigation_xy_m=nav_xy,
        navigation_z_m=nav_z,
        feedback=mode,
    )
