"""Throughput of the batched solvers against per-fix baselines, with accuracy on the same simulated data.

Run: ``.venv/bin/python benchmarks/bench_solvers_speed.py [--n 1000000] [--n-baseline 1000] [--quick]``.
Prints only.

Scene: the 8 Zhang outdoor anchors (18 x 12 x 7.9 m box), tags uniform inside, sigma 0.1 m; "NLOS" adds a
U(0.3, 1.5) m bias to one random anchor per fix.

Section 1 (issue 17): the cost of one ``uwbswarm.solvers.solve`` call over batch sizes 1, 10, 100, 2,000,
1e5 and 1e6 for ``lls``, ``gn``, ``closed-form`` and ``auto`` (clean and NLOS), twice: as the machine is
("idle"), and while a second process the benchmark starts and stops keeps one core busy (a bounded busy
loop). The peers, timed in the same conditions on the NLOS set: GTSAM LM with a Huber loss per fix, a
scipy ``least_squares`` soft-L1 loop and ``multilat-solver``. Targets with the busy core: one fix <= 0.3 ms
per call for lls/gn and <= 1 ms for auto; auto on 2,000 NLOS fixes >= 1e5 fixes/s and >= 100x GTSAM Huber at
equal or better accuracy; auto within 3x of gn on clean data and 10x with NLOS at every size; idle, auto on
1e6 fixes >= 1e6 fixes/s. The load average is printed with each table: on a shared machine "idle" is not.

Section 2 (issue 4): LLS >= 1e7 fixes/s, Gauss-Newton from LLS with 3 iterations >= 1e6 fixes/s, robust
default >= 1e5 fixes/s on ``--n`` epochs, and >= 100x the fastest per-fix baseline: a
scipy.optimize.least_squares loop, the ``localization`` package's LSE, ``multilat-solver`` and GTSAM LM per
fix (benchmark-only packages, see benchmarks/requirements.txt; skipped with the reason if missing).
Also the CRLB throughput (target >= 1e5 points/s).

Section 3 (issue 17, ``--section 3``): numba's threading layers on large batches. Each layer (``workqueue``,
``omp``, ``tbb``) runs in its own process (a process has one layer), ``--layer-repeats`` times in turn, timing
lls, gn and auto at 1e5 and 1e6 fixes and auto with NLOS at 1e5 (best of 2 calls each), while the benchmark
keeps one core busy, then again as the machine is. ``tbb`` needs the ``tbb`` wheel; numba finds its library
only through LD_LIBRARY_PATH, which the child gets (``<venv>/lib``). The solvers run on
``uwbswarm.solvers._jit.PARALLEL_LAYER`` unless ``NUMBA_THREADING_LAYER`` picks another.

Section 4 (issue 17, ``--section 4``): where threads pay off. lls, gn, auto and auto with NLOS at 3,000 to
300,000 fixes, each run on the loops' serial build and on the parallel one (``SERIAL_BELOW`` set past and
below the batch), with one core busy and as the machine is; prints both times, their ratio, and per method
the smallest size from which the parallel build wins at every larger size, against the
``uwbswarm.solvers._jit.SERIAL_BELOW`` in use.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny per-fix matrices: BLAS threads only contend

import numba
import numpy as np
from scipy.optimize import least_squares

from uwbswarm.geometry import crlb
from uwbswarm.solvers import _jit, solve, solve_gauss_newton, solve_lls

SIZE = np.array([18.0, 12.0, 7.9])
SIGMA = 0.1
ANCHORS = np.concatenate([np.array([[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0]], float)] * 2) + np.repeat(
    [[0, 0, 0], [0, 0, 7.9]], 4, axis=0
)

Solver = Callable[[np.ndarray], np.ndarray]

#: Fixes each per-fix peer solves in section 1 (its rate is per fix, so a few hundred are enough).
PEER_FIXES = 300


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


def gtsam_per_fix(noise: object) -> Solver:
    """GTSAM Levenberg-Marquardt, one factor graph per fix (one range factor per anchor, ``noise`` model)."""
    import gtsam

    key = gtsam.symbol("x", 0)

    def solver(r: np.ndarray) -> np.ndarray:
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

    return solver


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

        out["GTSAM LM per fix"] = gtsam_per_fix(gtsam.noiseModel.Isotropic.Sigma(1, SIGMA))
    except Exception as err:
        out["GTSAM LM per fix"] = f"skipped: {type(err).__name__}: {err}"
    return out


#: Batch sizes of section 1 and the methods timed at each.
BATCHES = (1, 10, 100, 2_000, 100_000, 1_000_000)
METHODS = ("lls", "gn", "closed-form", "auto")


@contextlib.contextmanager
def busy_core(seconds: float = 900.0) -> Iterator[None]:
    """A second process that spins on one core for at most ``seconds`` (stopped on exit)."""
    loop = f"import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end:\n    pass\n"
    proc = subprocess.Popen([sys.executable, "-c", loop])
    time.sleep(0.5)  # let the scheduler see it
    try:
        yield
    finally:
        proc.kill()
        proc.wait()


def per_call(fn: Callable[[], object], n: int) -> tuple[float, float]:
    """Median wall and CPU (this process, all threads) times (s) of one call, over enough calls for ~0.3 s
    (3 to 200). On a loaded machine the wall time stretches; the CPU time is the call's own work."""
    fn()  # warm: loads (or compiles) the loops this size takes
    t0 = time.perf_counter()
    fn()
    once = time.perf_counter() - t0
    reps = int(min(200, max(3, 0.3 / max(once, 1e-6))))
    walls, cpus = [], []
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), float(np.median(cpus))


def peer_solvers() -> dict[str, Solver | str]:
    """The robust per-fix peers of section 1."""
    out: dict[str, Solver | str] = {}
    try:
        import gtsam

        base = gtsam.noiseModel.Isotropic.Sigma(1, SIGMA)
        huber = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.345), base)
        out["GTSAM LM Huber per fix"] = gtsam_per_fix(huber)
    except Exception as err:
        out["GTSAM LM Huber per fix"] = f"skipped: {type(err).__name__}: {err}"

    def scipy_soft_l1(r: np.ndarray) -> np.ndarray:
        x0 = ANCHORS.mean(axis=0)
        return np.array(
            [
                least_squares(
                    lambda x, d=d: d - np.linalg.norm(x - ANCHORS, axis=1), x0, loss="soft_l1", f_scale=SIGMA
                ).x
                for d in r
            ]
        )

    out["scipy least_squares soft-L1 loop"] = scipy_soft_l1
    multilat = baselines()["multilat-solver numpy_lse"]
    out["multilat-solver numpy_lse"] = multilat
    return out


def batch_table(
    label: str, data: dict[int, dict[str, np.ndarray]], peers: dict[str, Solver | str]
) -> dict[str, float]:
    """Section 1 under one condition; returns the figures the targets are judged on."""
    print(f"\n{label}: load average {os.getloadavg()[0]:.2f} (1 min) on {os.cpu_count()} CPUs")
    print(f"   {'':9s} " + " ".join(f"{m:>28s}" for m in (*METHODS, "auto NLOS")))
    print(
        f"   {'fixes':>9s} "
        + " ".join(f"{'ms/call':>8s} {'(CPU)':>7s} {'fixes/s':>11s}" for _ in (*METHODS, 0))
    )
    figures: dict[str, float] = {}
    for n, sets in data.items():
        cells = []
        for m in (*METHODS, "auto NLOS"):
            r = sets["nlos" if m == "auto NLOS" else "clean"]
            method = "auto" if m == "auto NLOS" else m
            arg = r[0] if n == 1 else r
            t, cpu = per_call(lambda arg=arg, method=method: solve(ANCHORS, arg, method, sigma=SIGMA), n)
            figures[f"{m}@{n}"] = t
            figures[f"cpu {m}@{n}"] = cpu
            cells.append(f"{t * 1e3:8.3f} {f'({cpu * 1e3:.3g})':>7s} {n / t:11,.0f}")
        print(f"   {n:9,d} " + " ".join(cells))
    print("   auto / gn per call (targets: <= 3 clean, <= 10 NLOS):")
    ratios = (
        f"{n:,}: {figures[f'auto@{n}'] / figures[f'gn@{n}']:.1f} / "
        f"{figures[f'auto NLOS@{n}'] / figures[f'gn@{n}']:.1f}"
        for n in data
    )
    print("      " + ", ".join(ratios))
    ratios = (
        f"{n:,}: {figures[f'cpu auto@{n}'] / figures[f'cpu gn@{n}']:.1f} / "
        f"{figures[f'cpu auto NLOS@{n}'] / figures[f'cpu gn@{n}']:.1f}"
        for n in data
    )
    print("   the same in CPU time (what a loaded machine does not stretch):\n      " + ", ".join(ratios))
    if 2_000 in data:
        p, r = data[2_000]["nlos_pts"], data[2_000]["nlos"]
        est = solve(ANCHORS, r, "auto", sigma=SIGMA).positions
        ours = 2_000 / figures["auto NLOS@2000"]
        print(f"   peers on the same 2,000 NLOS fixes ({len(r[:PEER_FIXES])} timed per peer):")
        print(f"      {'uwbswarm auto':34s} {ours:12,.0f} fixes/s  RMSE {rmse(est, p):.4f} m")
        for name, fn in peers.items():
            if isinstance(fn, str):
                print(f"      {name:34s} {fn}")
                continue
            t0 = time.perf_counter()
            pe = fn(r[:PEER_FIXES])
            rate = PEER_FIXES / (time.perf_counter() - t0)
            figures[f"peer {name}"] = rate
            figures[f"peer rmse {name}"] = rmse(pe, p[:PEER_FIXES])
            print(
                f"      {name:34s} {rate:12,.0f} fixes/s  RMSE {rmse(pe, p[:PEER_FIXES]):.4f} m  "
                f"(auto is {ours / rate:,.0f}x faster)"
            )
        figures["auto rmse nlos2000"] = rmse(est, p)
    return figures


def section_one(rng: np.random.Generator, batches: tuple[int, ...]) -> None:
    data: dict[int, dict[str, np.ndarray]] = {}
    for n in batches:
        _, rc = scene(rng, n, nlos=False)
        pn, rn = scene(rng, n, nlos=True)
        data[n] = {"clean": rc, "nlos": rn, "nlos_pts": pn}
    peers = peer_solvers()
    print(
        "\n1. Cost of one uwbswarm.solvers.solve(anchors, ranges, method) call by batch size (median wall "
        "time; warmed up)"
    )
    idle = batch_table("idle (as the machine is)", data, peers)
    with busy_core():
        busy = batch_table("one core busy (a spinning process the benchmark started)", data, peers)
    print(f"   threading layer: {_layer()}; parallel loops from {_jit.SERIAL_BELOW:,} fixes")

    def verdict(ok: bool) -> str:
        return "met" if ok else "NOT met"

    print("\n   targets:")
    if 1 in data:
        for m, limit in (("lls", 0.3e-3), ("gn", 0.3e-3), ("auto", 1e-3), ("auto NLOS", 1e-3)):
            t = busy[f"{m}@1"]
            ok = verdict(t <= limit)
            print(f"      {m:9s} 1 fix, busy core: {t * 1e3:.3f} ms <= {limit * 1e3:.1f} ms: {ok}")
    if 2_000 in data:
        rate = 2_000 / busy["auto NLOS@2000"]
        cpu_rate = 2_000 / busy["cpu auto NLOS@2000"]
        print(
            f"      auto 2,000 NLOS fixes, busy core: {rate:,.0f} fixes/s >= 100,000: {verdict(rate >= 1e5)} "
            f"({cpu_rate:,.0f} fixes per CPU second)"
        )
        key = "peer GTSAM LM Huber per fix"
        if key in busy:
            ratio = rate / busy[key]
            ours, theirs = busy["auto rmse nlos2000"], busy[f"peer rmse {key[5:]}"]
            print(
                f"      auto vs GTSAM Huber per fix, busy core: {ratio:,.0f}x >= 100x: "
                f"{verdict(ratio >= 100)}; RMSE {ours:.4f} vs {theirs:.4f} m (equal or better: "
                f"{verdict(ours <= theirs)})"
            )
    for cond, fig in (("idle", idle), ("busy", busy)):
        worst_clean = max(fig[f"auto@{n}"] / fig[f"gn@{n}"] for n in data)
        worst_nlos = max(fig[f"auto NLOS@{n}"] / fig[f"gn@{n}"] for n in data)
        print(
            f"      auto / gn, {cond}: worst {worst_clean:.1f}x clean (<= 3: {verdict(worst_clean <= 3)}), "
            f"{worst_nlos:.1f}x NLOS (<= 10: {verdict(worst_nlos <= 10)})"
        )
    if 1_000_000 in data:
        rate = 1e6 / idle["auto@1000000"]
        print(f"      auto 1e6 clean fixes, idle: {rate:,.0f} fixes/s >= 1,000,000: {verdict(rate >= 1e6)}")


LAYERS = ("workqueue", "omp", "tbb")

#: Run in a child process with NUMBA_THREADING_LAYER set: best of 2 calls (s) per method and size, as JSON.
LAYER_PROBE = r"""
import json, sys, time
import numba, numpy as np
sys.path.insert(0, sys.argv[1])
from bench_solvers_speed import ANCHORS, SIGMA, scene
from uwbswarm.solvers import solve
rng = np.random.default_rng(4)
out = {}
for n in (100_000, 1_000_000):
    _, clean = scene(rng, n, False)
    cases = [("lls", clean, "lls"), ("gn", clean, "gn"), ("auto", clean, "auto")]
    if n == 100_000:
        cases.append(("auto NLOS", scene(rng, n, True)[1], "auto"))
    for name, r, method in cases:
        solve(ANCHORS, r, method, sigma=SIGMA)  # loads (or compiles) the parallel loops
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            solve(ANCHORS, r, method, sigma=SIGMA)
            times.append(time.perf_counter() - t0)
        out[f"{name}@{n}"] = min(times)
out["layer"] = numba.threading_layer()
print(json.dumps(out))
"""


def layer_runs(repeats: int) -> tuple[dict[str, list[dict[str, float]]], dict[str, str]]:
    """Each layer's child runs, in turn ``repeats`` times; and why a layer could not run."""
    import json

    runs: dict[str, list[dict[str, float]]] = {layer: [] for layer in LAYERS}
    failed: dict[str, str] = {}
    lib = os.path.join(sys.prefix, "lib")
    for _ in range(repeats):
        for layer in LAYERS:
            if layer in failed:
                continue
            env = dict(os.environ, NUMBA_THREADING_LAYER=layer)
            env["LD_LIBRARY_PATH"] = os.pathsep.join(p for p in (lib, env.get("LD_LIBRARY_PATH")) if p)
            out = subprocess.run(
                [sys.executable, "-c", LAYER_PROBE, os.path.dirname(os.path.abspath(__file__))],
                capture_output=True,
                text=True,
                env=env,
                timeout=1800,
            )
            if out.returncode != 0:
                lines = out.stderr.strip().splitlines() or ["no output"]
                failed[layer] = lines[-1][:160]
                continue
            result = json.loads(out.stdout.strip().splitlines()[-1])
            if result.pop("layer") != layer:
                failed[layer] = "numba started another layer"
                continue
            runs[layer].append(result)
    return runs, failed


def layer_table(label: str, repeats: int) -> None:
    print(f"\n{label}: load average {os.getloadavg()[0]:.2f} (1 min) on {os.cpu_count()} CPUs at the start")
    runs, failed = layer_runs(repeats)
    ok = [layer for layer in LAYERS if runs[layer]]
    print(
        f"   load average {os.getloadavg()[0]:.2f} at the end; ms per call, best (median) of {repeats} run(s)"
    )
    print(f"   {'':16s}" + "".join(f"{layer:>20s}" for layer in ok))
    for key in runs[ok[0]][0] if ok else ():
        cells = []
        for layer in ok:
            values = sorted(r[key] for r in runs[layer])
            cells.append(f"{values[0] * 1e3:9.1f} ({values[len(values) // 2] * 1e3:7.1f})")
        print(f"   {key:16s}" + "".join(f"{c:>20s}" for c in cells))
    for layer, why in failed.items():
        print(f"   {layer}: skipped: {why}")


def section_three(repeats: int) -> None:
    print(
        "\n3. numba threading layers on large batches (each in its own process; the solvers use "
        f"{_jit.PARALLEL_LAYER!r}, see uwbswarm.solvers._jit.PARALLEL_LAYER)"
    )
    with busy_core():
        layer_table("one core busy (a spinning process the benchmark started)", repeats)
    layer_table("as the machine is", repeats)


#: Batch sizes of section 4 (around :data:`uwbswarm.solvers._jit.SERIAL_BELOW`).
CROSSOVER_BATCHES = (3_000, 10_000, 30_000, 100_000, 300_000)


def crossover_table(label: str, data: dict[int, dict[str, np.ndarray]]) -> dict[str, int | None]:
    """Serial and parallel builds side by side at each size; returns per method the smallest size from which
    the parallel one is faster at every larger size measured (None: never)."""
    print(f"\n{label}: load average {os.getloadavg()[0]:.2f} (1 min) on {os.cpu_count()} CPUs")
    print("   ms per call, serial / parallel build (ratio > 1: the parallel build is faster)")
    names = ("lls", "gn", "auto", "auto NLOS")
    print(f"   {'fixes':>9s} " + " ".join(f"{m:>24s}" for m in names))
    ratios: dict[str, dict[int, float]] = {m: {} for m in names}
    saved = _jit.SERIAL_BELOW
    try:
        for n, sets in data.items():
            cells = []
            for m in names:
                r, method = (sets["nlos"], "auto") if m == "auto NLOS" else (sets["clean"], m)
                times = []
                for below in (n + 1, 0):  # serial, then parallel
                    _jit.SERIAL_BELOW = below
                    times.append(
                        per_call(lambda r=r, method=method: solve(ANCHORS, r, method, sigma=SIGMA), n)[0]
                    )
                ratios[m][n] = times[0] / times[1]
                cells.append(f"{times[0] * 1e3:8.2f} / {times[1] * 1e3:8.2f} {ratios[m][n]:5.2f}")
            print(f"   {n:9,d} " + " ".join(cells))
    finally:
        _jit.SERIAL_BELOW = saved
    out: dict[str, int | None] = {}
    for m, by_n in ratios.items():
        sizes = sorted(by_n)
        out[m] = next((n for i, n in enumerate(sizes) if all(by_n[k] > 1.0 for k in sizes[i:])), None)
    return out


def section_four(rng: np.random.Generator) -> None:
    print(
        "\n4. Serial and parallel builds of the solver loops by batch size (uwbswarm.solvers._jit."
        f"SERIAL_BELOW = {_jit.SERIAL_BELOW:,}; layer {_jit.PARALLEL_LAYER!r})"
    )
    data = {}
    for n in CROSSOVER_BATCHES:
        data[n] = {"clean": scene(rng, n, False)[1], "nlos": scene(rng, n, True)[1]}
    with busy_core():
        busy = crossover_table("one core busy (a spinning process the benchmark started)", data)
    idle = crossover_table("as the machine is", data)
    print("   smallest size from which the parallel build wins at every larger size (busy / idle):")
    for m in busy:
        print(f"      {m:10s} {busy[m] or 'never'!s:>8} / {idle[m] or 'never'!s:>8}")


def _layer() -> str:
    try:
        return str(numba.threading_layer())
    except ValueError:
        return "none started (every batch ran the serial loops)"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1_000_000, help="epochs for the batched solvers")
    parser.add_argument("--n-baseline", type=int, default=1000, help="epochs for each per-fix baseline")
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="section 1 up to 1e5 fixes, no sections 2, 3")
    parser.add_argument(
        "--section", type=int, choices=(1, 2, 3, 4), default=None, help="run only this section"
    )
    parser.add_argument("--layer-repeats", type=int, default=3, help="section 3: runs per threading layer")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (figures scale with the free CPU)")
    if args.section in (None, 1):
        section_one(rng, tuple(n for n in BATCHES if not args.quick or n <= 100_000))
    if args.quick or args.section == 1:
        return 0
    if args.section == 3:
        section_three(args.layer_repeats)
    if args.section == 4:
        section_four(rng)
        return 0
    print("\n2. Throughput on large batches and the per-fix baselines (issue 4)")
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
    if args.section is None:
        section_three(args.layer_repeats)
        section_four(rng)
    return 0


if __name__ == "__main__":
    sys.exit(main())
