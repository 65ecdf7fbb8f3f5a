"""Closed-loop UWB navigation of a point-mass multirotor (Xianjia et al. 2021, Figs. 3-4).

Each control period is one TDMA round: every tag ranges with every anchor in turn while the vehicle moves
(:func:`~uwbswarm.sim.tiers.tdma_schedule`), the ranges go through the error model, the solver turns them into
a fix, and the fix is the feedback of the position controller. Feedback modes:

- ``truth``: the controller sees the true position (the paper's "flights based on ground truth"); the UWB fix
  is still computed, so this gives the positioning error of a well-flown path;
- ``epoch``: the per-round UWB fix (Gauss-Newton started from the previous fix);
- ``tracked``: a range EKF (:class:`uwbswarm.tracking.ekf.ClusterEkf`, constant velocity, gated sequential
  updates at the exchange times) on the raw ranges.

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

import warnings
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError
from uwbswarm.ranging.models import GaussianNoise, RangeErrorModel
from uwbswarm.sim.scenes import Scene
from uwbswarm.sim.tiers import TIERS_SIGMA_M, path_length, sample_path, tag_offsets, tdma_schedule
from uwbswarm.solvers.gauss_newton import solve_gauss_newton
from uwbswarm.tracking.ekf import ClusterEkf

__all__ = [
    "ClosedLoopResult",
    "Feedback",
    "Multirotor",
    "distance_to_path",
    "fast_fixes",
    "run_closed_loop",
    "run_closed_loop_batch",
]


class Feedback(Choice):
    """What the position controller is fed with."""

    __label__ = "feedback"

    TRUTH = "truth"
    EPOCH = "epoch"
    TRACKED = "tracked"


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
        The UWB position estimate (per-epoch fix, or the EKF's for ``tracked``).
    reference : (N, 3) float64, m
        The moving reference point on the planned path.
    positioning_xy_m, positioning_z_m : (N,) float64, m
        ``|estimate - truth|`` in the horizontal plane and vertically.
    navigation_xy_m, navigation_z_m : (N,) float64, m
        Distance of the true position from the planned path, horizontal and vertical parts.
    feedback : Feedback
    ranges_m : (N, K, M) float64, m
        The measured ranges of each round (K tags, M anchors; NaN = none).
    range_times_s : (N, K, M) float64, s
        When each exchange happened.
    tag_offsets_m : (K, 3) float64, m
        Tag positions relative to the UAV centre (no rotation: tag k is at ``truth + tag_offsets_m[k]``).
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
    ranges_m: FloatArray
    range_times_s: FloatArray
    tag_offsets_m: FloatArray


def fast_fixes(
    anchors: FloatArray, ranges: FloatArray, x0: FloatArray, sigma_m: float, iterations: int = 6
) -> tuple[FloatArray, FloatArray]:
    """Gauss-Newton range fixes for the feedback loop, batched over the leading axis.

    Minimises ``sum_j (r_j - |x - a_j|)^2`` from ``x0`` with ``iterations`` undamped steps
    ``x += (J^T J)^-1 J^T (r - |x - a|)``, ``J_j = (x - a_j)^T / |x - a_j|``. Written here rather than calling
    :func:`uwbswarm.solvers.gauss_newton.solve_gauss_newton` for every control period because that general
    solver (LLS start, damping, quality figures) costs about 10 ms per call and a flight makes thousands of
    calls; the tests check both give the same fixes. Pass ``solver="solvers"`` to :func:`run_closed_loop` to
    use the general one.

    Parameters
    ----------
    anchors : (M, 3) float64, m
    ranges : (B, M) float64, m (NaN = missing)
    x0 : (B, 3) float64, m
    sigma_m : float, m

    Returns
    -------
    positions : (B, 3) float64, m
        NaN where fewer than 3 ranges came or the normal matrix is singular.
    covariance : (B, 3, 3) float64, m^2
        ``sigma^2 (J^T J)^-1`` at the fix.
    """
    ok = np.isfinite(ranges)
    r = np.where(ok, ranges, 0.0)
    x = x0.copy()
    JtJ = np.tile(np.eye(3), (len(x), 1, 1))
    good = np.zeros(len(x), dtype=bool)
    for _ in range(iterations):
        diff = x[:, None, :] - anchors[None]
        dist = np.maximum(np.linalg.norm(diff, axis=2), 1e-9)
        J = np.where(ok[..., None], diff / dist[..., None], 0.0)
        res = np.where(ok, r - dist, 0.0)
        JtJ = np.einsum("bmi,bmj->bij", J, J)
        # Singular when fewer than 3 ranges or the geometry is degenerate (det relative to the trace^3).
        scale = np.maximum(np.trace(JtJ, axis1=1, axis2=2), 1e-30) ** 3
        good = (ok.sum(axis=1) >= 3) & (np.linalg.det(JtJ) > 1e-12 * scale)
        JtJ[~good] = np.eye(3)
        x = x + np.linalg.solve(JtJ, np.einsum("bmi,bm->bi", J, res)[..., None])[..., 0]
    cov = np.asarray(sigma_m**2 * np.linalg.inv(JtJ), dtype=np.float64)
    x[~good] = np.nan
    cov[~good] = np.nan
    return x, cov


def _anchor_plane_z(anchors: FloatArray) -> float | None:
    """Height of the anchors' plane when they are all at one height (else None)."""
    z = anchors[:, 2]
    return float(z.mean()) if np.ptp(z) < 1e-6 else None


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
    gate_base_m: float = 3.0,
    solver: str = "fast",
    ekf_q: float = 1.0,
) -> ClosedLoopResult:
    """Fly a planned path once with UWB feedback (:func:`run_closed_loop_batch` with one run)."""
    return run_closed_loop_batch(
        scene,
        waypoints,
        rng,
        runs=1,
        feedback=feedback,
        speed_mps=speed_mps,
        rate_hz=rate_hz,
        n_tags=n_tags,
        error_model=error_model,
        vehicle=vehicle,
        hover_s=hover_s,
        substeps=substeps,
        gate_base_m=gate_base_m,
        solver=solver,
        ekf_q=ekf_q,
    )[0]


def run_closed_loop_batch(
    scene: Scene,
    waypoints: npt.ArrayLike,
    rng: np.random.Generator,
    *,
    runs: int,
    feedback: str | Feedback = Feedback.EPOCH,
    speed_mps: float = 1.0,
    rate_hz: float = 40.0,
    n_tags: int = 1,
    error_model: RangeErrorModel | None = None,
    vehicle: Multirotor | None = None,
    hover_s: float = 2.0,
    substeps: int = 4,
    gate_base_m: float = 3.0,
    solver: str = "fast",
    ekf_q: float = 1.0,
) -> tuple[ClosedLoopResult, ...]:
    """Fly a planned path ``runs`` times with UWB feedback, all runs advanced together.

    The runs are independent Monte Carlo flights; they are stepped in lockstep so that each round's fixes of
    all runs are one batched solver call (the solver's per-call overhead dominates a single flight).

    Parameters
    ----------
    scene : Scene
        The anchors (responders), e.g. :func:`~uwbswarm.sim.tiers.tiers_scene`.
    waypoints : (W, 3) float, m
        The planned polyline; the flight starts at its first point.
    rng : numpy.random.Generator
    runs : int
        Independent flights (R).
    feedback : "truth", "epoch" or "tracked"
    speed_mps : float, m/s
        Cruise speed of the reference along the path.
    rate_hz : float
        TDMA exchanges per second (a round has ``n_tags * M`` exchanges and is one control period).
    n_tags : int
        1 or 2 tags on the UAV (the fix of a 2-tag UAV is the mean of its tags' fixes).
    error_model : RangeErrorModel, optional
        Default Gaussian with the paper's sigma 0.1 m. It is applied once per round to an ``(R, exchanges)``
        array, so use memoryless stages (noise, biases, NLOS, dropouts, quantisation): per-link offsets would
        be redrawn every round and stale repeats would run across runs.
    vehicle : Multirotor, optional
    hover_s : float, s
        Time spent hovering at the end of the path.
    substeps : int
        Euler steps of the dynamics per round.
    gate_base_m : float, m
        A fix farther than ``gate_base_m + max_speed * round`` from the last accepted one is rejected (the
        gate widens with each consecutive rejection so that a lost track recovers).
    solver : "fast" or "solvers"
        The per-round fix: :func:`fast_fixes` (default) or
        :func:`uwbswarm.solvers.gauss_newton.solve_gauss_newton`.
    ekf_q : float, m^2/s^3
        Acceleration PSD of the tracking EKF (``tracked`` feedback).

    Returns
    -------
    tuple of ClosedLoopResult
        One per run.

    Notes
    -----
    With coplanar anchors (all TIERS layouts) a fix below the anchors' plane is mirrored above it: ranges
    alone cannot tell the two sides apart and the UAV always flies above its ground responders.
    """
    mode = Feedback.parse(feedback)
    if solver not in ("fast", "solvers"):
        raise ConfigError(f"closed loop: solver {solver!r} unknown; expected 'fast' or 'solvers'")
    if runs < 1 or substeps < 1:
        raise ConfigError(f"closed loop: runs and substeps must be >= 1; got {runs}, {substeps}")
    if not speed_mps > 0:
        raise ConfigError(f"closed loop: speed must be positive; got {speed_mps} m/s")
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
    h = dt / substeps
    ini = sched.initiator[:per_round]
    rsp = sched.responder[:per_round]
    slot_t = sched.times_s[:per_round]  # exchange times within a round, from the round's start
    # Reference and its feed-forward velocity at every substep, computed once.
    t_sub = np.arange(n * substeps + 1) * h
    ref_all = sample_path(w, speed_mps, t_sub)
    vff_all = np.diff(ref_all, axis=0) / h
    plane_z = _anchor_plane_z(scene.anchors)
    centroid = scene.anchors.mean(axis=0)
    gate_m = gate_base_m + veh.max_speed_mps * dt
    phi_g = np.exp(-h / 2.0)
    sigma_fix = np.full(m, TIERS_SIGMA_M)
    p = np.repeat(w[:1], runs, axis=0)
    v = np.zeros((runs, 3))
    gust = np.zeros((runs, 3))
    fix_prev = p.copy()
    est = p.copy()
    misses = np.zeros(runs)
    # Tracked feedback: one range EKF per run (uwbswarm.tracking), each tag a constant-velocity track.
    x0_ekf = np.column_stack([w[0] + offsets, np.zeros((n_tags, 3))])
    p0_ekf = np.tile(np.diag([0.5**2] * 3 + [0.5**2] * 3), (n_tags, 1, 1))
    filters = (
        [ClusterEkf(scene.anchors, x0_ekf, p0_ekf, q=ekf_q) for _ in range(runs)]
        if mode is Feedback.TRACKED
        else []
    )
    out_truth = np.empty((runs, n, 3))
    out_est = np.empty((runs, n, 3))
    out_ranges = np.full((runs, n, n_tags, m), np.nan)
    range_times = np.full((n, n_tags, m), np.nan)
    range_times[:, ini, rsp] = np.arange(n)[:, None] * dt + slot_t[None, :]
    for k in range(n):
        # Fly the round; the true position at each exchange is interpolated within its substep.
        slot_pos = np.empty((runs, per_round, 3))
        for j in range(substeps):
            i = k * substeps + j
            inside = (slot_t >= j * h) & ((slot_t < (j + 1) * h) | (j == substeps - 1))
            slot_pos[:, inside] = p[:, None, :] + v[:, None, :] * (slot_t[inside] - j * h)[None, :, None]
            fb = p if mode is Feedback.TRUTH else est
            v_cmd = vff_all[i] + veh.kp_per_s * (ref_all[i] - fb)
            v_cmd *= np.minimum(1.0, veh.max_speed_mps / np.maximum(np.linalg.norm(v_cmd, axis=1), 1e-12))[
                :, None
            ]
            acc = (v_cmd - v) / veh.tau_s
            acc *= np.minimum(1.0, veh.max_accel_mps2 / np.maximum(np.linalg.norm(acc, axis=1), 1e-12))[
                :, None
            ]
            gust = phi_g * gust + rng.normal(0.0, veh.gust_sigma_mps2 * np.sqrt(1 - phi_g**2), (runs, 3))
            v = v + (acc + gust) * h
            p = p + v * h
        true_r = np.linalg.norm(slot_pos + offsets[ini][None] - scene.anchors[rsp][None], axis=2)
        ranges = np.full((runs, n_tags, m), np.nan)
        ranges[:, ini, rsp] = model.apply(true_r, rng)
        out_ranges[:, k] = ranges
        x0 = fix_prev[:, None, :] + offsets[None]
        if solver == "solvers":
            res = solve_gauss_newton(scene.anchors, ranges, sigma=sigma_fix, x0=x0)
            tag_fix = res.positions
        else:
            # Two starts: the last fix, and straight above the anchors at the mean range. With a small
            # anchor baseline the range cost has a second minimum flattened onto the anchors' plane; a
            # track that fell into it would otherwise never leave. The lower residual wins.
            above = np.broadcast_to(centroid, x0.shape).copy()
            above[..., 2] += np.nan_to_num(np.nanmean(ranges, axis=-1), nan=1.0)
            starts = np.concatenate([x0.reshape(-1, 3), above.reshape(-1, 3)])
            flat_r = np.concatenate([ranges.reshape(-1, m)] * 2)
            both, _ = fast_fixes(scene.anchors, flat_r, starts, TIERS_SIGMA_M)
            res_sq = np.nansum((flat_r - np.linalg.norm(both[:, None] - scene.anchors, axis=2)) ** 2, axis=1)
            res_sq = np.where(np.isfinite(both).all(axis=1), res_sq, np.inf).reshape(2, -1)
            pick = np.argmin(res_sq, axis=0)
            tag_fix = both.reshape(2, -1, 3)[pick, np.arange(pick.size)].reshape(runs, n_tags, 3)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows (no tag fixed) stay NaN
            fix = np.nanmean(tag_fix - offsets[None], axis=1)  # (R, 3)
        if plane_z is not None:
            # Coplanar ground anchors cannot tell the two sides of their plane; the UAV flies above them.
            fix[:, 2] = np.where(fix[:, 2] < plane_z, 2 * plane_z - fix[:, 2], fix[:, 2])
        # Innovation gate: a fix farther than the vehicle can have flown since the last accepted one is an
        # outlier; the gate widens with every rejection so that a lost track recovers.
        ok = np.isfinite(fix).all(axis=1) & (np.linalg.norm(fix - fix_prev, axis=1) <= gate_m * (1 + misses))
        misses = np.where(ok, 0, misses + 1)
        fix_prev = np.where(ok[:, None], fix, fix_prev)
        if filters:
            for r_i, ekf in enumerate(filters):
                t_prev = 0.0
                for s_i in range(per_round):  # sequential range updates at the exchange times
                    z = ranges[r_i, ini[s_i], rsp[s_i]]
                    ekf.predict(slot_t[s_i] - t_prev)
                    t_prev = slot_t[s_i]
                    if np.isfinite(z):
                        ekf.update_anchor(int(ini[s_i]), int(rsp[s_i]), float(z), TIERS_SIGMA_M)
                ekf.predict(dt - t_prev)
                if plane_z is not None:
                    # The same two-sided ambiguity as for the fixes: keep every track above the anchors.
                    zi = np.arange(n_tags) * 6 + 2
                    below = ekf.x[zi] < plane_z
                    ekf.x[zi] = np.where(below, 2 * plane_z - ekf.x[zi], ekf.x[zi])
                    ekf.x[zi + 3] = np.where(below, -ekf.x[zi + 3], ekf.x[zi + 3])
                est[r_i] = (ekf.state[:, :3] - offsets).mean(axis=0)
        else:
            est = fix_prev.copy()
        out_truth[:, k] = p
        out_est[:, k] = est
    out_ref = ref_all[substeps::substeps]
    times = np.asarray((np.arange(n) + 1) * dt, dtype=np.float64)
    results = []
    for r_i in range(runs):
        pos_err = out_est[r_i] - out_truth[r_i]
        nav_xy, nav_z = distance_to_path(out_truth[r_i], w)
        results.append(
            ClosedLoopResult(
                times_s=times,
                truth=out_truth[r_i],
                estimate=out_est[r_i],
                reference=out_ref,
                positioning_xy_m=np.linalg.norm(pos_err[:, :2], axis=1),
                positioning_z_m=np.abs(pos_err[:, 2]),
                navigation_xy_m=nav_xy,
                navigation_z_m=nav_z,
                feedback=mode,
                ranges_m=out_ranges[r_i],
                range_times_s=range_times,
                tag_offsets_m=offsets,
            )
        )
    return tuple(results)
