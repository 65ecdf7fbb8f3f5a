"""Accuracy of the uwbswarm solvers against the CRLB, under NLOS, and on the real Zhang outdoor flights.

Run: ``.venv/bin/python benchmarks/bench_solvers_accuracy.py [--n 20000] [--seed 1] [--quick]``. Prints only.

1. Efficiency = CRLB MSE / estimator MSE, seeded Monte Carlo, tags uniform in both Zhang anchor boxes
   (outdoor 18 x 12 x 7.9 m, indoor 18.8 x 15 x 6.6 m, 8 corner anchors), sigma in {0.05, 0.1, 0.3} m.
   Targets: default (auto) >= 0.95, closed-form >= 0.95; LLS and WLS printed (expected near 0.66 / 0.93).
2. NLOS: one (two) random anchors per fix get a positive bias U(0.3, 1.5) m. Target: robust default RMSE
   <= 1.2x (2x) the CRLB of the LOS subset; on clean data the default loses <= 3 % RMSE against GN. The
   default without its one-sided NLOS prior (``nlos_prior=False``) is printed for comparison.
2b. (not with --quick) Fault rates like the flights' (a sixth and a third of the ranges wrong, NLOS or
   stale): where the default's lead over soft-L1 ends.
3. Real data (shared Zhang copy, outdoor straight and climb): per flight and method the authors' metric
   sqrt(|p_hat - p|^2 / 3) against the planned points (Flying_path) and the 3-D error, one fix per point,
   channel and UAV (840 per flight), next to the authors' stored LS fixes (mean 1.881 m / 1.153 m) and two
   off-the-shelf robust per-fix solvers run here: scipy least_squares(loss='soft_l1', f_scale=0.1) and GTSAM
   Levenberg-Marquardt with a Huber noise model. Target: default <= 0.9x the best of those per flight.
   Every method gets the same raw ranges (no preprocessing). Below each flight, evidence for the floor of
   any per-fix method: the share of the default's squared error common to the four channels (which the
   static tests show to have biases 0.3 m apart), the mean z error per channel, how often >= 5 of the 8
   ranges agree within 0.15 m with the fix and with the plan, and the error of one robust fix from all 32
   ranges of a point (4 channels). Last, a test of the stated geometry that does not use the plan: the
   heights of the four floor anchors are fitted jointly with one position per point and UAV to all 840
   fixes' ranges (robust soft-L1 least squares, 634 unknowns); then the default and both baselines are run
   again with those anchors. If the error against the plan drops for every method alike, it comes from the
   scene (anchors or flown points not as stated), not from the per-fix solver.

No constant is tuned to the real data: the default sigma (0.1 m) is the LinkTrack ranging accuracy and the
value Xianjia et al. simulate; the exclusion penalty (Baarda's 3.29^2 = 10.83), the test level (0.1 %,
chosen on section 2's simulation) and the loss constants (95 % Gaussian efficiency) are textbook or
simulation choices (see :mod:`uwbswarm.solvers.robust`); the GTSAM baseline uses the same sigma and Huber
k = 1.345. ``--quick`` runs 2,000 fixes per configuration and skips the slow per-fix baselines.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny per-fix matrices: BLAS threads only contend

import numpy as np
import pandas as pd
import scipy.io
import scipy.sparse
from scipy.optimize import least_squares

from uwbswarm.geometry import crlb
from uwbswarm.solvers import FixStatus, solve, solve_robust

OUTDOOR = np.array([18.0, 12.0, 7.9])
INDOOR = np.array([18.8, 15.0, 6.6])
SIGMAS = (0.05, 0.1, 0.3)
METHODS = ("lls", "wls", "closed-form", "gn", "auto")
DEFAULT_SIGMA = 0.1


def box_anchors(size: np.ndarray) -> np.ndarray:
    """The 8 corners in the Zhang order A1..A8 (floor then ceiling)."""
    x, y, z = size
    floor = np.array([[0, 0, 0], [x, 0, 0], [x, y, 0], [0, y, 0]], dtype=float)
    return np.concatenate([floor, floor + np.array([0.0, 0.0, z])])


def rmse(est: np.ndarray, truth: np.ndarray) -> float:
    ok = np.isfinite(est).all(axis=-1)
    return float(np.sqrt(np.mean(np.sum((est[ok] - truth[ok]) ** 2, axis=-1))))


def efficiency(rng: np.random.Generator, n: int) -> None:
    print("1. Efficiency = CRLB MSE / estimator MSE (targets: auto >= 0.95, closed-form >= 0.95)")
    print(f"   {'box':8s} {'sigma':>6s} " + " ".join(f"{m:>12s}" for m in METHODS))
    for name, size in (("outdoor", OUTDOOR), ("indoor", INDOOR)):
        anchors = box_anchors(size)
        for sigma in SIGMAS:
            pts = rng.uniform(0, size, (n, 3))
            r = np.linalg.norm(pts[:, None] - anchors, axis=2) + rng.normal(0, sigma, (n, 8))
            bound = np.mean(crlb(anchors, pts, sigma).peb ** 2)
            effs = [bound / rmse(solve(anchors, r, m, sigma=sigma).positions, pts) ** 2 for m in METHODS]
            print(f"   {name:8s} {sigma:6.2f} " + " ".join(f"{e:12.3f}" for e in effs))


def nlos(rng: np.random.Generator, n: int) -> None:
    print("\n2. NLOS (sigma 0.1 m; bias U(0.3, 1.5) m on k random anchors per fix)")
    print("   targets: k=1 auto <= 1.2x LOS-subset CRLB; k=2 <= 2x; k=0 auto/GN - 1 <= 3 %")
    print(
        "   (M = 12: the outdoor box plus 4 mid-wall anchors at half height, where the exclusion is greedy)"
    )
    sigma = DEFAULT_SIGMA
    x, y, z = OUTDOOR
    walls = np.array([[x / 2, 0, z / 2], [x, y / 2, z / 2], [x / 2, y, z / 2], [0, y / 2, z / 2]])
    scenes = (
        ("outdoor", box_anchors(OUTDOOR), OUTDOOR),
        ("indoor", box_anchors(INDOOR), INDOOR),
        ("M = 12", np.concatenate([box_anchors(OUTDOOR), walls]), OUTDOOR),
    )
    for name, anchors, size in scenes:
        m = len(anchors)
        for k in (0, 1, 2):
            pts = rng.uniform(0, size, (n, 3))
            r = np.linalg.norm(pts[:, None] - anchors, axis=2) + rng.normal(0, sigma, (n, m))
            bad = np.argsort(rng.random((n, m)), axis=1)[:, :k]
            los = np.full((n, m), sigma)
            for j in range(k):
                r[np.arange(n), bad[:, j]] += rng.uniform(0.3, 1.5, n)
                los[np.arange(n), bad[:, j]] = np.nan
            bound = float(np.sqrt(np.mean(crlb(anchors, pts, los).peb ** 2)))
            gn = rmse(solve(anchors, r, "gn", sigma=sigma).positions, pts)
            t0 = time.perf_counter()
            auto = rmse(solve(anchors, r, "auto", sigma=sigma).positions, pts)
            dt = time.perf_counter() - t0
            huber = rmse(solve(anchors, r, "robust", sigma=sigma).positions, pts)
            free = rmse(solve_robust(anchors, r, sigma, nlos_prior=False).positions, pts)
            if k == 0:
                verdict = f"auto/GN - 1 = {100 * (auto / gn - 1):+.2f} % (target <= 3 %)"
            else:
                verdict = f"auto/CRLB_LOS = {auto / bound:.3f} (target <= {1.2 if k == 1 else 2.0})"
            print(
                f"   {name:8s} k={k}: CRLB_LOS {bound:.4f}  GN {gn:.4f}  auto {auto:.4f}  "
                f"robust(huber) {huber:.4f}  auto w/o NLOS prior {free:.4f} m  {verdict}  "
                f"[{n / dt:,.0f} fixes/s]"
            )


def contaminated(rng: np.random.Generator, n: int = 2000) -> None:
    """Where the default's lead over soft-L1 ends: fault rates like the Zhang flights' (section 3)."""
    print("\n2b. Heavy contamination, outdoor box, sigma 0.1 m, authors' metric mean sqrt(|e|^2 / 3)")
    print("   each range independently NLOS (+U(0.3, 3) m) or stale (the range of a point 1-3 m away)")
    anchors = box_anchors(OUTDOOR)
    for p_nlos, p_stale in ((0.075, 0.10), (0.15, 0.20)):
        pts = rng.uniform(0, OUTDOOR, (n, 3))
        step = rng.normal(size=(n, 3))
        step *= rng.uniform(1.0, 3.0, (n, 1)) / np.linalg.norm(step, axis=1, keepdims=True)
        r, old = (
            np.linalg.norm(p[:, None] - anchors, axis=2) + rng.normal(0, DEFAULT_SIGMA, (n, 8))
            for p in (pts, pts + step)
        )
        u = rng.uniform(size=r.shape)
        r = np.where(u < p_nlos, r + rng.uniform(0.3, 3.0, r.shape), np.where(u < p_nlos + p_stale, old, r))
        auto = solve(anchors, r, "auto").positions
        soft = scipy_soft_l1(anchors, r, solve(anchors, r, "lls").positions)
        e_auto, e_soft = (
            float(np.mean(np.linalg.norm(v - pts, axis=1))) / np.sqrt(3.0) for v in (auto, soft)
        )
        print(
            f"   NLOS {100 * p_nlos:4.1f} % + stale {100 * p_stale:4.1f} %: auto {e_auto:.3f} m, "
            f"scipy soft_l1 {e_soft:.3f} m, ratio {e_auto / e_soft:.3f}"
        )


def shared_root() -> Path:
    repo = Path(__file__).resolve().parents[1]
    return (
        Path(os.environ.get("UWBSWARM_SHARED", repo.parent / "shared"))
        / "datasets"
        / "zhang2025"
        / "Data_set"
    )


def load_flight(root: Path, flight: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Anchors (8, 3), ranges (30, 4, 7, 8) (0 = missing), plan (30, 7, 3), authors (30, 4, 7, 3); m."""
    env = root / "Environment0"
    anchors = scipy.io.loadmat(env / "Anchors.mat")["Anchors"].astype(float).T / 100.0
    plan = np.stack(
        [
            scipy.io.loadmat(env / "Flying_path" / flight / f"Position_UAV{u}.mat")[f"Position_UAV{u}"].T
            for u in range(1, 8)
        ],
        axis=1,
    )
    ranges = np.zeros((30, 4, 7, 8))
    authors = np.zeros((30, 4, 7, 3))
    for i in range(30):
        folder = root / "Raw_data" / "Environment0" / flight / f"Flying_point{i + 1}"
        for c, ch in enumerate((2, 3, 4, 5)):
            dis = scipy.io.loadmat(folder / "Distance_Anchor_Label" / f"Dis_anchor_label_ch{ch}.mat")
            ranges[i, c] = dis[f"Dis_anchor_label_ch{ch}"].T.astype(float) / 100.0
            path = next((folder / "Position_Label").glob(f"[Pp]osition_label_ch{ch}.mat"))
            mat = scipy.io.loadmat(path)
            authors[i, c] = next(v for k, v in mat.items() if not k.startswith("__")) / 100.0
    return anchors, ranges, plan, authors


def scipy_soft_l1(anchors: np.ndarray, ranges: np.ndarray, x0: np.ndarray) -> np.ndarray:
    out = np.full((len(ranges), 3), np.nan)
    for i, (d, g) in enumerate(zip(ranges, x0, strict=True)):
        ok = d > 0
        a, dd = anchors[ok], d[ok]
        res = least_squares(
            lambda x, a=a, dd=dd: dd - np.linalg.norm(x - a, axis=1), g, loss="soft_l1", f_scale=0.1
        )
        out[i] = res.x
    return out


def gtsam_huber(
    anchors: np.ndarray, ranges: np.ndarray, x0: np.ndarray, sigma: float = DEFAULT_SIGMA
) -> np.ndarray | None:
    try:
        import gtsam
    except ImportError as err:
        print(f"   GTSAM skipped: {err}")
        return None
    noise = gtsam.noiseModel.Robust.Create(
        gtsam.noiseModel.mEstimator.Huber.Create(1.345), gtsam.noiseModel.Isotropic.Sigma(1, sigma)
    )
    key = gtsam.symbol("x", 0)
    out = np.full((len(ranges), 3), np.nan)
    for i, (d, g) in enumerate(zip(ranges, x0, strict=True)):
        graph = gtsam.NonlinearFactorGraph()
        for a, r in zip(anchors, d, strict=True):
            if not r > 0:
                continue

            def err(this, values, jac, a=a, r=r):  # type: ignore[no-untyped-def]
                diff = values.atPoint3(this.keys()[0]) - a
                dist = np.linalg.norm(diff)
                if jac is not None:
                    jac[0] = (diff / dist).reshape(1, 3)
                return np.array([dist - r])

            graph.add(gtsam.CustomFactor(noise, [key], err))
        values = gtsam.Values()
        values.insert(key, gtsam.Point3(*g))
        out[i] = (
            gtsam.LevenbergMarquardtOptimizer(graph, values, gtsam.LevenbergMarquardtParams())
            .optimize()
            .atPoint3(key)
        )
    return out


def plan_diagnostics(anchors: np.ndarray, ranges: np.ndarray, plan: np.ndarray, fixes: np.ndarray) -> None:
    """Where the per-fix error against the plan comes from (evidence for the floor of any per-fix method).

    ranges (30, 4, 7, 8), plan (30, 7, 3), fixes (30, 4, 7, 3) of the default method.
    """
    err = fixes - plan[:, None]
    common = err.mean(axis=1, keepdims=True)
    share = float(np.nansum(np.broadcast_to(common, err.shape) ** 2) / np.nansum(err**2))
    zc = np.nanmean(err[..., 2], axis=(0, 2))
    pooled = solve(
        np.tile(anchors, (4, 1)), ranges.transpose(0, 2, 1, 3).reshape(30, 7, 32), "auto"
    ).positions
    e_pool = np.nanmean(np.linalg.norm(pooled - plan, axis=-1) / np.sqrt(3.0))
    # Fixes whose kept ranges fail the chi-square test at sigma 0.1 m: there the fallback decides, not the
    # subset score.
    inconsistent = np.mean(solve(anchors, ranges.reshape(-1, 8), "auto").status == FixStatus.INCONSISTENT)
    flat = ranges.reshape(-1, 8)
    at_plan = np.repeat(plan[:, None], 4, axis=1).reshape(-1, 3)
    # Share of fixes where >= 5 of the 8 ranges agree within 0.15 m with the default's fix / with the plan.
    agree = [
        100 * np.mean((np.abs(flat - np.linalg.norm(p[:, None] - anchors, axis=2)) < 0.15).sum(1) >= 5)
        for p in (fixes.reshape(-1, 3), at_plan)
    ]
    print(
        f"   floor evidence: {100 * share:.0f} % of the default's squared error is common to the 4 channels; "
        f"mean z error per channel {np.array2string(zc, precision=2)} m"
    )
    print(
        f"   >= 5 of 8 ranges within 0.15 m: of the fix in {agree[0]:.0f} % of fixes, of the plan in "
        f"{agree[1]:.0f} %; one fix from the 32 ranges of a point (4 channels): {e_pool:.3f} m off the plan"
    )
    print(
        f"   {100 * inconsistent:.0f} % of the default's fixes fail its chi-square test even after leaving "
        "out up to 2 ranges: the errors are heavier than sigma 0.1 m and the stated anchors allow"
    )


def fit_floor_heights(anchors: np.ndarray, ranges: np.ndarray) -> np.ndarray:
    """Anchors with the heights of A1..A4 (z = 0 in Anchors.mat) fitted to the ranges, plan not used.

    ranges (30, 4, 7, 8), 0 = missing. :func:`uwbswarm.calibration.calibrate_flight` with one place per point
    and UAV (the four channels share it), only the floor anchors' heights free under a 10 m prior (the data
    alone decide them), no delays; the ceiling anchors fix the frame.
    """
    from uwbswarm.calibration import calibrate_flight
    from uwbswarm.io.tables import Anchors, RangeTable

    p, c, u, m = np.nonzero(ranges > 0)
    table = RangeTable.from_frame(
        pd.DataFrame(
            {"epoch": p, "tag_id": u + 1, "anchor_id": m + 1, "channel": c + 2, "range_m": ranges[p, c, u, m]}
        )
    )
    cal = calibrate_flight(
        Anchors(np.arange(1, 9), anchors),
        table,
        prior_sigma=10.0,
        anchor_axes="z",
        fixed_anchors=(5, 6, 7, 8),
        delays=False,
        share_channels=True,
    )
    return np.asarray(cal.anchors, dtype=np.float64)


def real_data(baselines: bool = True) -> None:
    print("\n3. Real data: Zhang outdoor flights, one fix per point x channel x UAV (840 per flight)")
    root = shared_root()
    if not root.is_dir():
        print(f"   skipped: shared Zhang copy not found at {root}")
        return
    for flight, authors_mean in (("Flying_straight", 1.881), ("Flying_climb", 1.153)):
        anchors, ranges, plan, authors = load_flight(root, flight)
        truth = np.broadcast_to(plan[:, None], (*ranges.shape[:-1], 3)).reshape(-1, 3)
        flat = ranges.reshape(-1, 8)
        rows: list[tuple[str, np.ndarray, float]] = []

        def add(
            name: str, est: np.ndarray, seconds: float, rows: list[tuple[str, np.ndarray, float]] = rows
        ) -> None:
            rows.append((name, est.reshape(-1, 3), seconds))

        add("authors (stored Position_label)", authors, 0.0)
        for m in ("anchor-ref", "lls", "wls", "closed-form", "gn", "robust", "auto"):
            t0 = time.perf_counter()
            add(
                m + (" (default)" if m == "auto" else ""),
                solve(anchors, flat, m).positions,
                time.perf_counter() - t0,
            )
        x0 = solve(anchors, flat, "lls").positions
        if baselines:
            t0 = time.perf_counter()
            add(
                "scipy least_squares soft_l1 f_scale=0.1",
                scipy_soft_l1(anchors, flat, x0),
                time.perf_counter() - t0,
            )
            t0 = time.perf_counter()
            g = gtsam_huber(anchors, flat, x0)
            if g is not None:
                add("GTSAM LM + Huber(1.345), sigma 0.1", g, time.perf_counter() - t0)
        print(f"   {flight} (authors report mean {authors_mean} m)")
        print(f"   {'method':42s} {'mean':>7s} {'median':>7s} {'p95':>7s} {'3-D mean':>9s}  fixes/s")
        metric = {}
        for name, est, sec in rows:
            e3 = np.linalg.norm(est - truth, axis=1)
            e = e3 / np.sqrt(3.0)
            metric[name] = float(np.nanmean(e))
            rate = f"{len(est) / sec:,.0f}" if sec > 0 else "-"
            print(
                f"   {name:42s} {np.nanmean(e):7.3f} {np.nanmedian(e):7.3f} {np.nanpercentile(e, 95):7.3f} "
                f"{np.nanmean(e3):9.3f}  {rate}"
            )
        default = next(est for name, est, _ in rows if name == "auto (default)")
        plan_diagnostics(anchors, ranges, plan, default.reshape(30, 4, 7, 3))
        if not baselines:
            continue
        base = min(v for k, v in metric.items() if k.startswith(("scipy", "GTSAM")))
        ours = metric["auto (default)"]
        print(
            f"   default / best off-the-shelf = {ours / base:.3f} "
            f"(target <= 0.90: {'met' if ours <= 0.9 * base else 'NOT met'})"
        )
        moved = fit_floor_heights(anchors, ranges)
        x0 = solve(moved, flat, "lls").positions
        again = {
            "auto (default)": solve(moved, flat, "auto").positions,
            "scipy soft_l1": scipy_soft_l1(moved, flat, x0),
        }
        g = gtsam_huber(moved, flat, x0)
        if g is not None:
            again["GTSAM Huber"] = g
        print(
            "   floor anchors A1..A4 fitted to the ranges (plan not used) at z = "
            f"{np.array2string(moved[:4, 2], precision=2)} m; then: "
            + ", ".join(
                f"{k} {np.nanmean(np.linalg.norm(v - truth, axis=1)) / np.sqrt(3.0):.3f}"
                for k, v in again.items()
            )
            + " m"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20000, help="Monte Carlo fixes per configuration")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--quick",
        action="store_true",
        help="2,000 fixes per configuration and no per-fix baselines (smoke run)",
    )
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    n = min(args.n, 2000) if args.quick else args.n
    efficiency(rng, n)
    nlos(rng, n)
    if not args.quick:
        contaminated(rng)
    real_data(baselines=not args.quick)
    return 0


if __name__ == "__main__":
    sys.exit(main())
