"""Tracking: EKF and smoothers against epoch-wise Gauss-Newton (simulation), and the real-data pipeline.

Run: ``.venv/bin/python benchmarks/bench_tracking.py [--quick]``. Seeded; prints every figure next to its
issue-5 target and the ratio against the baseline timed in the same run.

1. White-noise simulation at 50 Hz: a UAV flying a figure-eight (2 m/s) in an 18 x 12 x 7.9 m anchor box,
   8 anchors, Gaussian range noise sigma 0.1 m. RMSE of epoch-wise Gauss-Newton (baseline), the EKF (target
   <= 0.6x), RTS and GTSAM batch smoothers (target <= 0.4x), and time per range update / per epoch. The CV
   process noise q = 1 m^2/s^3 is the library default (1 m/s^2 manoeuvres over ~1 s; the figure-eight's
   centripetal acceleration is 0.8 m/s^2), not fitted to the run.
2. Zhang 2025 outdoor flights (shared copy): the authors' metric sqrt(|e|^2/3) against the planned points
   for (a) the best off-the-shelf robust per-fix solver (best, per flight, of uwbswarm.solvers auto/robust
   and scipy.optimize.least_squares with soft_l1/huber/cauchy and f_scale 0.1/0.3 m, all per
   point, channel and UAV: 840 fixes per flight), (b) :func:`uwbswarm.tracking.track_flight` with its
   defaults (target <= 0.75x of (a)), (c) ablations and sensitivity to its two constants.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import scipy.io as sio
from scipy.optimize import least_squares

from uwbswarm.solvers import solve
from uwbswarm.tracking import rts_smooth, run_ekf, smooth_gtsam, track_fixes, track_flight

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "zhang2025" / "Data_set"
BOX = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=np.float64,
)
SIGMA = 0.1
#: The issue's absolute figures (25 % below its estimate of the best robust per-fix solver).
ISSUE_M = {"Flying_straight": 0.37, "Flying_climb": 0.47}


def figure_eight(n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 3) and times (N,) of a 2 m/s figure-eight centred in the box."""
    t = np.arange(n) * dt
    w = 2.0 / 5.0  # rad/s: ~2 m/s on a 5 m lobe
    pos = np.column_stack([9 + 5 * np.sin(w * t), 6 + 3 * np.sin(2 * w * t), 4 + 0.5 * np.sin(0.5 * w * t)])
    return pos, t


def simulation(seconds: float) -> None:
    rng = np.random.default_rng(50)
    dt = 0.02
    n = int(seconds / dt)
    truth, t = figure_eight(n, dt)
    r = np.linalg.norm(truth[:, None] - BOX[None], axis=2) + rng.normal(0, SIGMA, (n, 8))

    def rmse(x: np.ndarray) -> float:
        return float(np.sqrt(np.mean(np.sum((x - truth) ** 2, axis=1))))

    t0 = time.perf_counter()
    gn = solve(BOX, r, method="gn", sigma=SIGMA).positions
    t_gn = time.perf_counter() - t0
    t0 = time.perf_counter()
    hist = run_ekf(BOX, r, t, sigma=SIGMA, q=1.0)
    t_ekf = time.perf_counter() - t0
    t0 = time.perf_counter()
    rts = rts_smooth(hist)
    t_rts = time.perf_counter() - t0
    t0 = time.perf_counter()
    batch = smooth_gtsam(BOX, r, t, sigma=SIGMA, q=1.0, covariance=False)
    t_gt = time.perf_counter() - t0
    gn_fix = solve(BOX, r, method="gn", sigma=SIGMA)
    t0 = time.perf_counter()
    loose = track_fixes(gn_fix.positions, gn_fix.covariance, t, q=1.0)
    t_loose = time.perf_counter() - t0
    base = rmse(gn)
    print(f"[simulation] 50 Hz, {seconds:.0f} s ({n} epochs, {8 * n} ranges), figure-eight, sigma {SIGMA} m")
    print(f"  epoch-wise Gauss-Newton  RMSE {base:.4f} m   {1e6 * t_gn / n:8.1f} us/epoch (batched)")
    rows = [
        (
            "EKF (sequential updates)",
            rmse(hist.x_filt[:, :3]),
            0.6,
            f"{1e6 * t_ekf / (8 * n):8.1f} us/update",
        ),
        ("EKF + RTS smoother", rmse(rts.positions[:, 0]), 0.4, f"{1e6 * (t_ekf + t_rts) / n:8.1f} us/epoch"),
        ("GTSAM batch smoother", rmse(batch.positions[:, 0]), 0.4, f"{1e6 * t_gt / n:8.1f} us/epoch"),
        ("KF on the GN fixes", rmse(loose.filtered[:, 0]), 0.6, "(loosely coupled, track_fixes)"),
        ("KF + RTS on the GN fixes", rmse(loose.positions[:, 0]), 0.4, f"{1e6 * t_loose / n:8.1f} us/epoch"),
    ]
    for name, err, target, timing in rows:
        ok = "ok" if err / base <= target else "MISSED"
        print(f"  {name:24s} RMSE {err:.4f} m   {err / base:.3f}x GN (target <= {target}x, {ok})   {timing}")


def simulated_formation_flight(climb: bool, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A generic 7-UAV V formation flying 30 points along +x in the outdoor box, level or climbing 2 -> 7 m,
    ranged on 4 channels with per-device offsets N(0, 0.1 m) (the ranging-accuracy spec), N(0, 0.1 m) noise,
    5 % NLOS outliers (+1..4 m), 20 % stale repeats and centimetre quantisation. Returns ranges
    (30, 7, 4, 8) and truth (30, 7, 3)."""
    rng = np.random.default_rng(seed)
    n, k, c = 30, 7, 4
    s = np.linspace(0.0, 1.0, n)[:, None]
    offsets = np.array(
        [[0, 0], [-1.2, 1.2], [-1.2, -1.2], [-2.4, 2.4], [-2.4, -2.4], [-3.6, 3.6], [-3.6, -3.6]]
    )
    z = 2.0 + 5.0 * np.sin(np.pi * s) if climb else np.full((n, 1), 4.8)
    truth = np.stack(
        [np.column_stack([5.0 + 11.0 * s[:, 0] + dx, 6.0 + dy + 0 * s[:, 0], z[:, 0]]) for dx, dy in offsets],
        axis=1,
    )
    d = np.linalg.norm(truth[:, :, None, None, :] - BOX[None, None, None], axis=-1)
    bias = rng.normal(0, 0.1, (1, 1, c, 8)) + rng.normal(0, 0.1, (1, k, c, 1))
    r = d + bias + rng.normal(0, 0.1, d.shape)
    nlos = rng.random(r.shape) < 0.05
    r[nlos] += rng.uniform(1.0, 4.0, int(nlos.sum()))
    r = np.round(r, 2)
    stale = rng.random(r.shape) < 0.2
    for e in range(1, n):
        r[e][stale[e]] = r[e - 1][stale[e]]
    return r, truth


def prior_check() -> None:
    """The bias prior and q chosen without the real data: how they fare on simulated formation flights."""
    print("[prior check] simulated formation flights in the outdoor box (see simulated_formation_flight)")
    for climb in (False, True):
        r, truth = simulated_formation_flight(climb, seed=11)
        fixes = solve(np.tile(BOX, (4, 1)), r.reshape(30, 7, 32), method="robust", loss="cauchy").positions
        line = f"  {'climb' if climb else 'level'}: per-fix robust (fused) {_metric(fixes, truth):.3f} m;"
        for name, kw in (
            ("no bias", {"bias": "none"}),
            ("bias_sigma 0.05", {"bias_sigma": 0.05}),
            ("0.1 (default)", {}),
            ("0.2", {"bias_sigma": 0.2}),
            ("1.0", {"bias_sigma": 1.0}),
        ):
            res = track_flight(BOX, r, covariance=False, **kw)  # type: ignore[arg-type]
            line += f" {name} {_metric(res.positions, truth):.3f}"
        print(line + " m")


def load_flight(flight: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Anchors (8, 3) m, ranges (30, 7, 4, 8) m (point, UAV, channel ch2..ch5, anchor), planned (30, 7, 3)."""
    env = SHARED / "Environment0"
    anchors = sio.loadmat(env / "Anchors.mat")["Anchors"].astype(np.float64).T / 100.0
    planned = np.stack(
        [
            sio.loadmat(env / f"Flying_path/{flight}/Position_UAV{u}.mat")[f"Position_UAV{u}"].T
            for u in range(1, 8)
        ],
        axis=1,
    )
    ranges = np.empty((30, 7, 4, 8))
    for i in range(30):
        folder = SHARED / f"Raw_data/Environment0/{flight}/Flying_point{i + 1}/Distance_Anchor_Label"
        for c, ch in enumerate(range(2, 6)):
            dis = sio.loadmat(folder / f"Dis_anchor_label_ch{ch}.mat")[f"Dis_anchor_label_ch{ch}"].astype(
                float
            )
            ranges[i, :, c] = np.where(dis > 0, dis, np.nan).T / 100.0
    return anchors, ranges, planned


def _metric(x: np.ndarray, truth: np.ndarray) -> float:
    return float(np.nanmean(np.sqrt(np.sum((x - truth) ** 2, axis=-1) / 3)))


def per_fix_baselines(anchors: np.ndarray, ranges: np.ndarray, planned: np.ndarray) -> dict[str, float]:
    per = np.transpose(ranges, (0, 2, 1, 3))  # (30, 4, 7, 8): one fix per point, channel, UAV
    truth = planned[:, None]
    out = {"solvers lls (authors' method)": _metric(solve(anchors, per, method="lls").positions, truth)}
    for method, loss in (("auto", "huber"), ("robust", "huber"), ("robust", "cauchy"), ("robust", "tukey")):
        out[f"solvers {method} {loss if method == 'robust' else ''}".strip()] = _metric(
            solve(anchors, per, method=method, loss=loss).positions, truth
        )
    start = solve(anchors, per, method="lls").positions
    # The full menu (also arctan, and f_scale 1 m) was run once: those never won, so they are left out to keep
    # the benchmark under two minutes.
    for loss in ("soft_l1", "huber", "cauchy"):
        for fs in (0.1, 0.3):
            fixes = np.full(start.shape, np.nan)
            for idx in np.ndindex(per.shape[:3]):
                r = per[idx]
                ok = np.isfinite(r)
                if ok.sum() < 4 or not np.all(np.isfinite(start[idx])):
                    continue
                a, z = anchors[ok], r[ok]
                fixes[idx] = least_squares(
                    lambda p, a=a, z=z: np.linalg.norm(p - a, axis=1) - z,
                    start[idx],
                    jac=lambda p, a=a, z=z: (p - a) / np.linalg.norm(p - a, axis=1)[:, None],
                    loss=loss,
                    f_scale=fs,
                ).x
            out[f"scipy least_squares {loss} f_scale={fs}"] = _metric(fixes, truth)
    return out


def real_data(quick: bool) -> None:
    if not (SHARED / "Environment0" / "Anchors.mat").is_file():
        print(f"[zhang] shared copy not found at {SHARED}; skipped")
        return
    print("[zhang] outdoor flights, metric mean sqrt(|e|^2/3) vs planned points, 840 samples per flight")
    for flight in ("Flying_straight", "Flying_climb"):
        anchors, ranges, planned = load_flight(flight)
        base = per_fix_baselines(anchors, ranges, planned)
        best_name = min((k for k in base if not k.startswith("solvers lls")), key=lambda k: base[k])
        best = base[best_name]
        t0 = time.perf_counter()
        track = track_flight(anchors, ranges)
        t_pipe = time.perf_counter() - t0
        ours = _metric(track.positions, planned)
        print(f"  {flight}")
        print(f"    authors' LLS per fix                {base[next(iter(base))]:.3f} m")
        print(f"    best off-the-shelf robust per fix   {best:.3f} m   ({best_name})")
        ok = "ok" if ours <= min(0.75 * best, ISSUE_M[flight]) else "MISSED"
        print(
            f"    track_flight (defaults)             {ours:.3f} m   {ours / best:.3f}x best "
            f"(target <= 0.75x = {0.75 * best:.3f} m and the issue's <= {ISSUE_M[flight]} m, {ok})"
        )
        print(
            f"      {t_pipe:.1f} s; robust scale {track.range_scale:.3f} m; "
            f"{100 * track.stale.mean():.0f} % stale dropped; "
            f"converged {track.converged} in {track.iterations} iterations"
        )
        each = np.mean(
            [
                _metric(track_flight(anchors, ranges[:, :, c], covariance=False).positions, planned)
                for c in range(ranges.shape[2])
            ]
        )
        print(f"    track_flight per channel (each)     {each:.3f} m")
        print(f"    KF / RTS on the robust fixes        {on_fixes(anchors, ranges, planned)} (per channel)")
        variants = [
            ("no bias estimation", {"bias": "none"}),
            ("one offset per anchor", {"bias": "anchor"}),
            ("no stale removal", {"drop_stale": False}),
            ("no motion prior", {"smooth": False}),
        ]
        if not quick:
            variants += [
                ("q = 0.1", {"q": 0.1}),
                ("q = 10", {"q": 10.0}),
                ("bias_sigma = 0.05 m", {"bias_sigma": 0.05}),
                ("bias_sigma = 0.2 m", {"bias_sigma": 0.2}),
            ]
        for name, kw in variants:
            res = track_flight(anchors, ranges, covariance=False, **kw)  # type: ignore[arg-type]
            print(f"      ablation/sensitivity {name:22s} {_metric(res.positions, planned):.3f} m")


def on_fixes(anchors: np.ndarray, ranges: np.ndarray, planned: np.ndarray) -> str:
    """track_fixes per channel on the robust fixes, as ``uwbswarm validate`` runs it: q from the plan's
    second differences, covariances scaled by (RMS range residual / 0.1 m)^2 of the flight's own fixes."""
    fix = solve(anchors, ranges.transpose(0, 2, 1, 3), method="auto", sigma=SIGMA)  # (30, 4, 7, ...)
    resid = ranges.transpose(0, 2, 1, 3) - np.linalg.norm(fix.positions[..., None, :] - anchors, axis=-1)
    q = max(float(np.mean(np.diff(planned, n=2, axis=0) ** 2)), 1e-3)
    times = np.arange(ranges.shape[0], dtype=np.float64)
    kf, rts = [], []
    for c in range(ranges.shape[2]):
        scale = float(np.nanmean(resid[:, c] ** 2)) / SIGMA**2
        track = track_fixes(fix.positions[:, c], fix.covariance[:, c], times, q=q, scale=scale)
        kf.append(_metric(track.filtered, planned))
        rts.append(_metric(track.positions, planned))
    per_fix = _metric(fix.positions, planned[:, None])
    return f"{np.mean(kf):.3f} / {np.mean(rts):.3f} m (robust per fix {per_fix:.3f} m)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s simulation, fewer real-data variants")
    args = parser.parse_args()
    simulation(10.0 if args.quick else 20.0)
    if not args.quick:
        prior_check()
    real_data(args.quick)


if __name__ == "__main__":
    main()
