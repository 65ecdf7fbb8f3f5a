"""Throughput of the batched solvers against per-fix baselines, with accuracy on the same simulated data.

Run: ``.venv/bin/python benchmarks/bench_solvers_speed.py [--n 1000000] [--n-baseline 2000]``. Prints only.

Scene: the 8 Zhang outdoor anchors (18 x 12 x 7.9 m box), tags uniform inside, sigma 0.1 m; "NLOS" adds a
U(0.3, 1.5) m bias to one random anchor per fix. Targets (issue 4): LLS >= 1e7 fixes/s, Gauss-Newton from LLS
with 3 iterations >= 1e6 fixes/s, robust default >= 1e5 fixes/s, and >= 100x the fastest per-fix baseline:
a scipy.optimize.least_squares loop, the ``localization`` package's LSE, ``multilat-solver`` and GTSAM LM per
fix (benchmark-only packages, see benchmarks/requirements.txt; skipped with the reason if missing).
Also the CRLB throughput (target >= 1e5 points/s).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import time
from collections.abc import Callable

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny per-fix matrices: BLAS threads only contend

import numba
import numpy as np
from scipy.optimize import least_squares

from uwbswarm.geometry import crlb
from uwbswarm.solvers import solve, solve_gauss_newton, solve_lls

SIZE = np.array([18.0, 12.0, 7.9])
SIGMA = 0.1
ANCHORS = np.concatenate([np.array([[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0]], float)] * 2) + np.repeat(
    [[0, 0, 0], [0, 0, 7.9]], 4, axis=0
)

Solver = Callable[[np.ndarray], np.ndarray]


def scene(rng: np.random.Generator, n: int, nlos: bool) -> tuple[np.ndarray, np.ndarray]:
    pts = rng.uniform(0, SIZE, (n, 3))
    r = np.linalg.norm(pts[:, None] - ANCHORS, axis=2) + rng.normal(0, SIGMA, (n, 8))
    if nlos:
        r[np.arange(n), rng.integers(0, 8, n)] += rng.uniform(0.3, 1.5, n)
    return pts, r


def rmse(est: np.ndarray, pts: np.ndarray) -> float:
    ok = np.isfinite(est).all(axis=1)
    return float(np.sqrt(np.mean(np.sum((est[ok] - pts[ok]) ** 2, axis=1))))


def timed(fn: Solver, r: np.ndarray, repeat: int = 1) -> tuple[np.ndarray, float]:
    best = np.inf
    out = np.empty(0)
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(r)
        best = min(best, time.perf_counter() - t0)
    return out, len(r) / best


def scipy_loop(r: np.ndarray) -> np.ndarray:
    x0 = ANCHORS.mean(axis=0)
    return np.array([least_squares(lambda x, d=d: d - np.linalg.norm(x - ANCHORS, axis=1), x0).x for d in r])


def baselines() -> dict[str, Solver | str]:
    out: dict[str, Solver | str] = {"scipy least_squares loop": scipy_loop}
    try:
        import localization as lx

        def lx_lse(r: np.ndarray) -> np.ndarray:
            res = np.empty((len(r), 3))
            for i, d in enumerate(r):
                project = lx.Project(mode="3D", solver="LSE")
                for j, a in enumerate(ANCHORS):
                    project.add_anchor(j, tuple(a))
                target, _ = project.add_target()
                for j in range(len(ANCHORS)):
                    target.add_measure(j, float(d[j]))
                with contextlib.redirect_stdout(io.StringIO()):  # it prints a line per fix
                    project.solve()
                res[i] = (target.loc.x, target.loc.y, target.loc.z)
            return res

        out["localization LSE"] = lx_lse
    except Exception as err:
        out["localization LSE"] = f"skipped: {type(err).__name__}: {err}"
    try:
        from multilat_solver import multilateration

        positions = {j: tuple(a) for j, a in enumerate(ANCHORS)}

        def ml_solver(r: np.ndarray) -> np.ndarray:
            return np.array(
                [
                    multilateration({j: float(v) for j, v in enumerate(d)}, positions, solver="numpy_lse")
                    for d in r
                ]
            )

        out["multilat-solver numpy_lse"] = ml_solver
    except Exception as err:
        out["multilat-solver numpy_lse"] = f"skipped: {type(err).__name__}: {err}"
    try:
        import gtsam

        noise = gtsam.noiseModel.Isotropic.Sigma(1, SIGMA)
        key = gtsam.symbol("x", 0)

        def gtsam_lm(r: np.ndarray) -> np.ndarray:
            res = np.empty((len(r), 3))
            for i, d in enumerate(r):
                graph = gtsam.NonlinearFactorGraph()
                for a, rr in zip(ANCHORS, d, strict=True):

                    def err(this, values, jac, a=a, rr=rr):  # type: ignore[no-untyped-def]
                        diff = values.atPoint3(this.keys()[0]) - a
                        dist = np.linalg.norm(diff)
                        if jac is not None:
                            jac[0] = (diff / dist).reshape(1, 3)
                        return np.array([dist - rr])

                    graph.add(gtsam.CustomFactor(noise, [key], err))
                values = gtsam.Values()
                values.insert(key, gtsam.Point3(*ANCHORS.mean(axis=0)))
                params = gtsam.LevenbergMarquardtParams()
                res[i] = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize().atPoint3(key)
            return res

        out["GTSAM LM per fix"] = gtsam_lm
    except Exception as err:
        out["GTSAM LM per fix"] = f"skipped: {type(err).__name__}: {err}"
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="epochs for the batched solvers")
    parser.add_argument("--n-baseline", type=int, default=1000, help="epochs for each per-fix baseline")
    parser.add_argument("--seed", type=int, default=2)
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (figures scale with the free CPU)")
    pts, r = scene(rng, args.n, nlos=False)
    ours: dict[str, tuple[Solver, float]] = {
        "uwbswarm lls": (lambda x: solve_lls(ANCHORS, x, SIGMA).positions, 1e7),
        "uwbswarm gn (LLS + 3 iterations)": (
            lambda x: solve_gauss_newton(ANCHORS, x, SIGMA, max_iter=3).positions,
            1e6,
        ),
        "uwbswarm auto (robust default)": (lambda x: solve(ANCHORS, x, "auto", sigma=SIGMA).positions, 1e5),
    }
    print(
        f"\nBatched solvers on {args.n:,} epochs (clean data; compiled loops on {numba.get_num_threads()} "
        "threads, warmed up, best of 3):"
    )
    rates: dict[str, float] = {}
    for name, (fn, target) in ours.items():
        fn(r[:1000])  # the first call loads the compiled loops from numba's cache (or compiles them)
        est, rate = timed(fn, r, repeat=3)
        rates[name] = rate
        verdict = "met" if rate >= target else "NOT met"
        print(
            f"   {name:34s} {rate:14,.0f} fixes/s  (target >= {target:,.0f}: {verdict})  "
            f"RMSE {rmse(est, pts):.4f} m"
        )
    t0 = time.perf_counter()
    bound = crlb(ANCHORS, pts, SIGMA)
    rate = len(pts) / (time.perf_counter() - t0)
    print(
        f"   {'uwbswarm.geometry.crlb':34s} {rate:14,.0f} points/s (target >= 100,000: "
        f"{'met' if rate >= 1e5 else 'NOT met'})  mean PEB {np.mean(bound.peb):.4f} m"
    )
    pts_n, r_n = scene(rng, min(args.n, 100_000), nlos=True)
    est, rate = timed(ours["uwbswarm auto (robust default)"][0], r_n)
    print(f"   {'uwbswarm auto, 1 NLOS anchor/fix':34s} {rate:14,.0f} fixes/s  RMSE {rmse(est, pts_n):.4f} m")
    nb = args.n_baseline
    sets = {"clean": scene(rng, nb, nlos=False), "NLOS": scene(rng, nb, nlos=True)}
    print(f"\nPer-fix baselines on {nb:,} epochs, and accuracy of everything on the same data (RMSE, m):")
    print(f"   {'solver':34s} {'fixes/s':>12s} {'clean':>8s} {'NLOS':>8s}")
    base_rates: dict[str, float] = {}
    base_rmse: dict[str, float] = {}
    for name, fn in baselines().items():
        if isinstance(fn, str):
            print(f"   {name:34s} {fn}")
            continue
        errs = []
        rate = 0.0
        for label, (p, rr) in sets.items():
            est, rt = timed(fn, rr)
            errs.append(rmse(est, p))
            if label == "clean":
                rate = rt
        base_rates[name] = rate
        base_rmse[name] = errs[0]
        print(f"   {name:34s} {rate:12,.0f} {errs[0]:8.4f} {errs[1]:8.4f}")
    our_rmse: dict[str, float] = {}
    for name, (fn, _) in ours.items():
        errs = [rmse(fn(rr), p) for p, rr in sets.values()]
        our_rmse[name] = errs[0]
        print(f"   {name:34s} {rates[name]:12,.0f} {errs[0]:8.4f} {errs[1]:8.4f}")
    if base_rates:
        fastest = max(base_rates, key=lambda k: base_rates[k])
        print(
            f"\nThroughput ratio against the fastest baseline ({fastest}, "
            f"{base_rates[fastest]:,.0f} fixes/s), and against the fastest baseline of the same accuracy "
            "(clean RMSE within 1 %, i.e. the same estimator class):"
        )
        for name, rate in rates.items():
            ratio = rate / base_rates[fastest]
            peers = [k for k in base_rates if abs(base_rmse[k] - our_rmse[name]) <= 0.01 * our_rmse[name]]
            peer = max(peers, key=lambda k: base_rates[k]) if peers else None
            peer_text = (
                f"{rate / base_rates[peer]:,.0f}x vs {peer}" if peer else "no baseline of the same accuracy"
            )
            print(
                f"   {name:34s} {ratio:8,.0f}x  (target >= 100x: {'met' if ratio >= 100 else 'NOT met'});"
                f"  {peer_text}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
