"""Asynchronous ranges through the one pipeline: accuracy against the posterior CRLB, throughput, memory,
first use, and the real TIERS recordings.

Run: ``.venv/bin/python benchmarks/bench_async.py [--quick]``. Seeded; prints each figure next to its target.

1. Simulated asynchronous flights: 4 anchors (a 10 m square, two high, two low) and 8 anchors (an
   18 x 12 x 7.9 m box); every link at its own rate drawn in 10-40 Hz, jitter +-30 % of the period, 10 %
   dropouts, NLOS bursts (a link reads U(0.3, 2) m long for 0.5-2 s, 3 % of the time), Gaussian noise
   sigma 0.1 m; a UAV flying a 2 m/s figure-eight. Estimators: windowed per-fix (``--track none``), the
   per-range EKF and the EKF + RTS smoother, all with the library defaults. Baseline: the posterior
   Cramér-Rao bound of the trajectory (Tichavsky et al. 1998: the information recursion of the CV model
   with every range's Jacobian at the true state), for filtering and for smoothing; the ratio RMSE / bound
   is printed (1 is the best any estimator can do on average).
2. Throughput and memory: a 10-minute run at 40 ranges/s (8 anchors, one tag, 5 Hz per link) and a run of
   1e6 ranges (2 tags, 40 Hz per link), EKF and smoother, against the reference Python per-range EKF
   (``uwbswarm.tracking.run_ekf``) timed on the same ranges in the same run. Targets: EKF >= 1e5 ranges/s,
   smoother >= 5e4 ranges/s, memory linear in the ranges (bytes per range printed for both sizes).
3. First use: ``uwbswarm solve --track smoother`` on the 10-minute run in a subprocess with an empty numba
   cache (compilation included) and again warm. Target: well under 40 s.
4. Real data: the TIERS ``case2_inside_over_parallel`` recording (4 responders on a platform, 2 tags
   moving above it, mocap truth; ``benchmarks/tiers.py``). 2-D and 3-D RMSE per tag of each estimator
   against mocap interpolated to the estimate times, next to the naive scipy per-fix baseline on the same
   windows. The responders lie in one horizontal plane, so the pipeline's default for that case (tags above
   the plane, said in its notes) resolves the mirror; no constant is fitted to the data.
5. Real data, cooperative: the TIERS ``case4_test1`` network (8 nodes all-to-all, 2 as anchors, the rest from
   known starts, ``--2d``), per-node 2-D RMSE of the EKF and of the smoother with and without its delay
   self-calibration, against the issue's 0.25 m.
6. The process noise from the innovations (the default, ``q=None``) against the fixed ``--q 1``, side by
   side on the same ranges: three tags whose acceleration is white noise of PSD q = 0.03, 0.3 and 3 m²/s³
   (a hovering, a cruising and a manoeuvring UAV), held in the 8-anchor box by a weak damped spring
   (periods 20 s across, 5 s in height, damping 0.7), with the rates, jitter and dropouts of section 1,
   no NLOS, and the ranges solved as calibrated (``bias_sigma=(0, 0)``, so the regions are the tracker's
   own). Per tag the q found, the 3-D RMSE of the EKF and of the smoother and the coverage of their 95 %
   regions (target 90-98 %) for both, and the time of the whole ``solve_ranges`` call for both.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import chi2

from uwbswarm.estimate import Status
from uwbswarm.io.tables import Anchors, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges
from uwbswarm.tracking import DEFAULT_Q, run_ekf
from uwbswarm.tracking.batch import track_stream
from uwbswarm.tracking.stream import RangeStream, StreamOptions

SIGMA = 0.1
SQUARE4 = np.array([[0, 0, 0.5], [10, 0, 3.0], [10, 10, 0.5], [0, 10, 3.0]], dtype=np.float64)
BOX8 = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 7.9], [18, 0, 7.9], [18, 12, 7.9], [0, 12, 7.9]],
    dtype=np.float64,
)
TARGET_EKF_RPS = 1e5
TARGET_SMOOTHER_RPS = 5e4
TARGET_FIRST_USE_S = 40.0


def figure_eight(t: np.ndarray, centre: np.ndarray, tag: int = 0) -> np.ndarray:
    """(N, 3) m: a 2 m/s figure-eight (6 x 3 m) at 1.5-2.5 m height; tags offset by 0.6 m."""
    w = 2.0 / 4.0
    x = centre[0] + 3.0 * np.sin(w * t) + 0.6 * tag
    y = centre[1] + 1.5 * np.sin(2 * w * t)
    z = 2.0 + 0.5 * np.sin(0.3 * t)
    return np.stack([x, y, z], axis=-1)


def simulate(
    rng: np.random.Generator,
    anchors: np.ndarray,
    duration: float,
    n_tags: int = 1,
    nlos: bool = True,
    rate: tuple[float, float] = (10.0, 40.0),
    *,
    sigma: float = SIGMA,
    tag_bias: float = 0.0,
    link_bias: float = 0.0,
    offset: tuple[float, float] = (0.0, 0.0),
) -> tuple[RangeStream, np.ndarray]:
    """Asynchronous ranges (see the module docstring) and the trajectory's centre (the anchors' mean in
    the plane, moved by ``offset``). Every range of a tag carries ``tag_bias`` m and every link a steady
    N(0, ``link_bias``²) m; the noise is N(0, ``sigma``²)."""
    centre = anchors[:, :2].mean(axis=0) + np.asarray(offset)
    ts, tags, ms, rs = [], [], [], []
    for tag in range(n_tags):
        for m in range(len(anchors)):
            f = rng.uniform(*rate)
            n = int(duration * f * 1.1) + 2
            t = np.cumsum(1.0 / f * rng.uniform(0.7, 1.3, n)) + rng.uniform(0, 1.0 / f)
            t = t[(t < duration) & (rng.random(n) > 0.1)]
            r = np.linalg.norm(figure_eight(t, centre, tag) - anchors[m], axis=1) + rng.normal(
                0, sigma, len(t)
            )
            r += tag_bias + (rng.normal(0.0, link_bias) if link_bias > 0 else 0.0)
            if nlos:
                burst = np.zeros(len(t), dtype=bool)
                for start in rng.uniform(0, duration, max(1, int(0.03 * duration / 1.25))):
                    burst |= (t >= start) & (t < start + rng.uniform(0.5, 2.0))
                r[burst] += rng.uniform(0.3, 2.0, int(burst.sum()))
            ts.append(t)
            tags.append(np.full(len(t), tag))
            ms.append(np.full(len(t), m))
            rs.append(r)
    order = np.argsort(np.concatenate(ts), kind="stable")
    cat = [np.concatenate(v)[order] for v in (ts, tags, ms, rs)]
    return RangeStream(cat[0], cat[1].astype(np.int64), cat[2].astype(np.int64), cat[3]), centre


def pcrlb(
    anchors: np.ndarray, stream: RangeStream, truth: np.ndarray, out_t: np.ndarray, q: float, p0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Posterior CRLB of the position (filter, smoother) at the output times, one tag: (N,) m each, the
    square root of the trace of the bound's 3x3 position block.

    The CV model is linear with additive Gaussian noise and the ranges have additive Gaussian noise, so the
    information recursion is the Kalman covariance recursion with every range's Jacobian taken at the true
    position (``truth``: (R,) positions at the range times); the smoothing bound is its RTS pass.
    """
    events = np.concatenate([stream.t, out_t])
    is_out = np.concatenate([np.zeros(len(stream.t), bool), np.ones(len(out_t), bool)])
    order = np.lexsort((is_out, events))
    p = p0.copy()
    t_prev = events[order[0]]
    ps, pp, ts = [], [], []
    rows_out: list[int] = []
    r = SIGMA**2
    for idx in order:
        dt = events[idx] - t_prev
        t_prev = events[idx]
        f = np.eye(6)
        f[:3, 3:] = dt * np.eye(3)
        qm = q * np.block(
            [[dt**3 / 3 * np.eye(3), dt**2 / 2 * np.eye(3)], [dt**2 / 2 * np.eye(3), dt * np.eye(3)]]
        )
        p = f @ p @ f.T + qm
        pp.append(p.copy())
        ts.append(dt)
        if not is_out[idx]:
            d = truth[idx] - anchors[stream.anchor[idx]]
            h = np.concatenate([d / np.linalg.norm(d), np.zeros(3)])
            ph = p @ h
            p = p - np.outer(ph, ph) / (h @ ph + r)
        else:
            rows_out.append(len(ps))
        ps.append(p.copy())
    filt = np.array([np.sqrt(np.trace(ps[i][:3, :3])) for i in rows_out])
    sm = ps[-1].copy()
    smooth = [None] * len(ps)
    smooth[-1] = sm
    for i in range(len(ps) - 2, -1, -1):
        dt = ts[i + 1]
        f = np.eye(6)
        f[:3, 3:] = dt * np.eye(3)
        c = np.linalg.solve(pp[i + 1], f @ ps[i]).T
        sm = ps[i] + c @ (sm - pp[i + 1]) @ c.T
        smooth[i] = sm
    return filt, np.array([np.sqrt(np.trace(smooth[i][:3, :3])) for i in rows_out])


def _rmse(est: np.ndarray, truth: np.ndarray) -> float:
    e = np.linalg.norm(est - truth, axis=-1)
    return float(np.sqrt(np.nanmean(e**2)))


def accuracy(quick: bool) -> None:
    print(
        "1. simulated asynchronous flights (2 m/s figure-eight, sigma 0.1 m, 10-40 Hz per link, NLOS bursts)"
    )
    print(f"   {'scene':<10} {'estimator':<12} {'RMSE m':>8} {'bound m':>8} {'ratio':>6}")
    duration = 60.0 if quick else 180.0
    for name, anchors in (("4 anchors", SQUARE4), ("8 anchors", BOX8)):
        rng = np.random.default_rng(2026)
        stream, centre = simulate(rng, anchors, duration)
        table = RangeTable.from_frame(
            pd.DataFrame(
                {"t": stream.t, "tag_id": 1, "anchor_id": stream.anchor + 1, "range_m": stream.range_m}
            )
        )
        anchor_table = Anchors(np.arange(1, len(anchors) + 1), anchors)
        out_t = np.arange(5.0, duration - 5.0, 0.05)
        truth_out = figure_eight(out_t, centre)
        # The bound from the same prior the trackers start with (1 m, 2 m/s) is dominated by the ranges
        # after a few seconds; the first and last 5 s are left out of every figure.
        p0 = np.diag([1.0, 1.0, 1.0, 4.0, 4.0, 4.0])
        b_filt, b_smooth = pcrlb(anchors, stream, figure_eight(stream.t, centre), out_t, DEFAULT_Q, p0)
        bf, bs = float(np.sqrt(np.mean(b_filt**2))), float(np.sqrt(np.mean(b_smooth**2)))
        for track, bound in (("none", bf), ("ekf", bf), ("smoother", bs)):
            run = solve_ranges(anchor_table, table, None, SolveOptions(track=track, at=out_t))
            est = run.estimates[0].positions[:, 0]
            label = {"none": "windowed", "ekf": "EKF", "smoother": "EKF + RTS"}[track]
            err = _rmse(est, truth_out)
            print(f"   {name:<10} {label:<12} {err:8.3f} {bound:8.3f} {err / bound:6.2f}")


def _big_stream(rng: np.random.Generator, n_ranges: int, n_tags: int, link_hz: float) -> RangeStream:
    duration = n_ranges / (n_tags * len(BOX8) * link_hz)
    stream, _ = simulate(rng, BOX8, duration, n_tags=n_tags, nlos=False, rate=(link_hz, link_hz))
    return stream


def throughput(quick: bool) -> RangeStream:
    print("2. throughput and memory (8 anchors; outputs at 40 Hz; best of 3)")
    rng = np.random.default_rng(7)
    # The 10-minute run at 40 ranges/s (one tag, 5 Hz per link), and 1e6 ranges (2 tags, 40 Hz).
    sizes = [("10 min, 40 r/s", 24_000, 1, 5.0)] + ([] if quick else [("1e6 ranges", 1_000_000, 2, 40.0)])
    ten_minutes = None
    for label, n, n_tags, link_hz in sizes:
        stream = _big_stream(rng, n, n_tags, link_hz)
        ten_minutes = ten_minutes or stream
        out_t = np.arange(stream.t[0], stream.t[-1], 0.025)
        for smooth in (False, True):
            opts = StreamOptions(smooth=smooth, max_age=1.5 / link_hz)
            track_stream(BOX8, stream, out_t[:10], n_tags, opts)  # compiled and cached before timing
            best = np.inf
            for _ in range(3):
                t0 = time.perf_counter()
                track_stream(BOX8, stream, out_t, n_tags, opts)
                best = min(best, time.perf_counter() - t0)
            tracemalloc.start()
            track_stream(BOX8, stream, out_t, n_tags, opts)
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            rps = len(stream.t) / best
            target = TARGET_SMOOTHER_RPS if smooth else TARGET_EKF_RPS
            name = "smoother" if smooth else "EKF"
            print(
                f"   {label:<14} {name:<9} {len(stream.t):>9,} ranges {best:7.3f} s {rps:>11,.0f} ranges/s "
                f"(target >= {target:,.0f}: {'met' if rps >= target else 'NOT met'}); peak "
                f"{peak / len(stream.t):6.0f} B/range"
            )
    assert ten_minutes is not None
    # Baseline: the reference Python per-range EKF and the compiled one on the same 30 s at 40 Hz per link.
    base, centre = simulate(np.random.default_rng(3), BOX8, 30.0, nlos=False, rate=(40.0, 40.0))
    t_u, inv = np.unique(base.t, return_inverse=True)
    dense = np.full((len(t_u), 1, len(BOX8)), np.nan)
    dense[inv, 0, base.anchor] = base.range_m
    x0 = figure_eight(t_u[:1], centre)
    t0 = time.perf_counter()
    run_ekf(BOX8, dense, t_u, x0=x0, restart=False)
    ref = len(base.t) / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    track_stream(BOX8, base, t_u[::40], 1, StreamOptions(max_age=0.04), x0=x0)
    ours = len(base.t) / (time.perf_counter() - t0)
    print(
        f"   baseline: reference Python EKF {ref:,.0f} ranges/s; compiled EKF {ours:,.0f} ranges/s "
        f"on the same {len(base.t):,} ranges ({ours / ref:.0f}x)"
    )
    return ten_minutes


def first_use(stream: RangeStream) -> None:
    print("3. first use: uwbswarm solve --track smoother on the 10-minute run at 40 ranges/s (subprocess)")
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        Anchors(np.arange(1, 9), BOX8).to_frame().to_csv(folder / "anchors.csv", index=False)
        pd.DataFrame(
            {
                "t": stream.t,
                "tag_id": stream.tag + 1,
                "anchor_id": stream.anchor + 1,
                "range_m": stream.range_m,
            }
        ).to_csv(folder / "ranges.csv", index=False)
        cmd = [
            sys.executable,
            "-m",
            "uwbswarm.cli.main",
            "solve",
            "--anchors",
            str(folder / "anchors.csv"),
            "--ranges",
            str(folder / "ranges.csv"),
            "--track",
            "smoother",
            "-o",
            str(folder / "out.csv"),
        ]
        cache = str(folder / "numba-cache")  # a cache of its own: empty first, then what that run compiled
        for label in ("empty numba cache", "warm cache"):
            env = dict(os.environ, NUMBA_CACHE_DIR=cache)
            t0 = time.perf_counter()
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
            wall = time.perf_counter() - t0
            ok = "met" if wall < TARGET_FIRST_USE_S and proc.returncode == 0 else "NOT met"
            print(
                f"   {label:<18} {wall:6.1f} s (target < {TARGET_FIRST_USE_S:.0f} s: {ok}) "
                f"{proc.stdout.splitlines()[0] if proc.stdout else proc.stderr.strip()}"
            )


def real_tiers() -> None:
    print("4. TIERS case2_inside_over_parallel (4 coplanar responders, tags 5 and 6, mocap truth)")
    sys.path.insert(0, str(Path(__file__).parent))
    from _tiers_facts import fix_errors, interpolate_truth, naive_fixes
    from tiers import TiersUnavailable, tiers_tables

    try:
        paths = tiers_tables("case2_inside_over_parallel")
    except TiersUnavailable as err:
        print(f"   skipped: {err}")
        return
    from uwbswarm.io.tables import read_anchors

    anchors = read_anchors(paths["anchors"])
    ranges = RangeTable.read(paths["ranges"])
    truth = pd.read_csv(paths["truth"])
    print(
        f"   {'estimator':<22} {'tag':>4} {'2-D RMSE m':>11} {'3-D RMSE m':>11} {'rows':>6} "
        f"{'coverage 95 %':>14} (target 90-98 %)"
    )
    naive = fix_errors(naive_fixes(ranges.frame, anchors.to_frame()), truth)
    for _, row in naive.iterrows():
        print(
            f"   {'scipy per fix (naive)':<22} {int(row['tag_id']):>4} {row['rmse_2d_m']:11.3f} "
            f"{row['rmse_3d_m']:11.3f} {int(row['n']):>6}"
        )
    for track in ("none", "ekf", "smoother"):
        run = solve_ranges(anchors, ranges, None, SolveOptions(track=track))  # horizontal plane: side above
        est = run.estimates[0]
        for k, tag in enumerate(est.tag_ids.tolist()):
            tr = interpolate_truth(truth, tag, est.times)
            p = est.positions[:, k]
            ok = np.isfinite(p).all(axis=1) & np.isfinite(tr).all(axis=1)
            e = p[ok] - tr[ok]
            r2 = float(np.sqrt(np.mean((e[:, :2] ** 2).sum(axis=1))))
            r3 = float(np.sqrt(np.mean((e**2).sum(axis=1))))
            # Coverage: the share of OK estimates whose error lies inside their 95 % region (chi-square 3).
            good = ok & (est.status[:, k] == Status.OK)
            cov = est.covariance[good, k]
            d2 = np.einsum("ni,nij,nj->n", p[good] - tr[good], np.linalg.pinv(cov), p[good] - tr[good])
            share = float(np.mean(d2 <= chi2.ppf(0.95, 3))) * 100 if good.any() else float("nan")
            label = {"none": "windowed per fix", "ekf": "EKF", "smoother": "EKF + RTS"}[track]
            print(f"   {label:<22} {tag:>4} {r2:11.3f} {r3:11.3f} {int(ok.sum()):>6} {share:13.1f} %")
        if track == "none":
            for note in run.notes:
                print(f"   ({note})")
    _live_replay(paths["anchors"], truth)


def _live_replay(anchors_csv: Path, truth: pd.DataFrame) -> None:
    """``uwbswarm live replay:BAG`` on the ROS 1 bag (tracked, causal, noise scale measured as it goes)."""
    import json
    import tempfile

    from _tiers_facts import interpolate_truth
    from tiers import bag_paths
    from uwbswarm.cli.main import main as cli

    bag, _ = bag_paths("case2_inside_over_parallel")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "live.ndjson"
        cli(["-q", "live", f"replay:{bag}", "--anchors", str(anchors_csv), "-o", str(out)])
        fixes = pd.DataFrame([r for r in map(json.loads, out.read_text().splitlines()) if r["type"] == "fix"])
    for tag, g in fixes.groupby("tag"):
        p = g[["x", "y", "z"]].to_numpy(dtype=float)
        tr = interpolate_truth(truth, int(tag), g["t_device"].to_numpy(dtype=float))
        ok = np.isfinite(p).all(axis=1) & np.isfinite(tr).all(axis=1)
        e = p[ok] - tr[ok]
        good = g["status"].to_numpy()[ok] == "OK"
        c = np.array(g["cov"].tolist(), dtype=float)[ok][good]  # xx xy xz yy yz zz
        cov = c[:, [0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(-1, 3, 3)
        d2 = np.einsum("ni,nij,nj->n", e[good], np.linalg.pinv(cov), e[good])
        r2 = float(np.sqrt(np.mean((e[:, :2] ** 2).sum(axis=1))))
        r3 = float(np.sqrt(np.mean((e**2).sum(axis=1))))
        share = float(np.mean(d2 <= chi2.ppf(0.95, 3))) * 100 if good.any() else float("nan")
        label, n = "live replay (EKF)", int(ok.sum())
        print(f"   {label:<22} {int(tag):>4} {r2:11.3f} {r3:11.3f} {n:>6} {share:13.1f} %")


def real_tiers_network() -> None:
    print("5. TIERS case4_test1: 8 nodes ranging all-to-all, nodes 1-2 as the static anchors, the others")
    print("   from known starts (their mean mocap position), --2d --height 0.1, per-node 2-D RMSE vs mocap")
    sys.path.insert(0, str(Path(__file__).parent))
    from tiers import TiersUnavailable, tiers_tables
    from uwbswarm.io.tables import InterRangeTable

    try:
        paths = tiers_tables("case4_test1")
    except TiersUnavailable as err:
        print(f"   skipped: {err}")
        return
    nodes = pd.read_csv(paths["nodes_mean"])
    anchors = Anchors(nodes["anchor_id"].to_numpy()[:2], nodes[["x", "y", "z"]].to_numpy()[:2])
    starts = nodes[nodes["anchor_id"] > 2]
    inter = InterRangeTable.read(paths["inter"])
    truth = nodes.set_index("anchor_id")
    print(f"   {'estimator':<34} " + " ".join(f"{int(n):>6}" for n in starts["anchor_id"]) + "   target")
    for track, calibrate in (("ekf", "none"), ("smoother", "none"), ("smoother", "auto")):
        opts = SolveOptions(
            track=track,
            height=0.1,
            calibrate=calibrate,
            x0=starts[["x", "y", "z"]].to_numpy(),
            x0_tags=starts["anchor_id"].to_numpy(),
        )
        est = solve_ranges(anchors, None, inter, opts).estimates[0]
        cells = []
        for node in starts["anchor_id"].tolist():
            k = int(np.searchsorted(est.tag_ids, node))
            p = est.positions[:, k, :2]
            ok = np.isfinite(p).all(axis=1)
            e = p[ok] - truth.loc[node, ["x", "y"]].to_numpy(np.float64)
            cells.append(f"{np.sqrt(np.mean((e**2).sum(axis=1))):6.3f}")
        label = f"{track} (calibrate {calibrate})"
        print(f"   {label:<34} " + " ".join(cells) + "   <= 0.25")


def chosen_q(quick: bool) -> None:
    print("6. process noise from the innovations (default) against --q 1 (white-noise accelerations)")
    rng = np.random.default_rng(11)
    duration, dt = (60.0 if quick else 180.0), 0.01
    centre = BOX8.mean(axis=0)
    omega = 2.0 * np.pi / np.array([20.0, 20.0, 5.0])  # the spring that keeps each tag in the box
    q_true = (0.03, 0.3, 3.0)
    n = int(duration / dt)
    truths = []
    for q in q_true:
        p, v = centre.copy(), np.zeros(3)
        path = np.empty((n, 3))
        for e in range(n):
            path[e] = p
            a = -(omega**2) * (p - centre) - 1.4 * omega * v
            v = v + a * dt + np.sqrt(q * dt) * rng.standard_normal(3)
            p = p + v * dt
        truths.append(path)
    grid = np.arange(n) * dt
    ts, tags, ms, rs = [], [], [], []
    for k, path in enumerate(truths):
        for m in range(len(BOX8)):
            rate = rng.uniform(10.0, 40.0)
            t = np.cumsum(rng.uniform(0.7, 1.3, int(duration * rate * 1.1)) / rate)
            t = t[(t < grid[-1]) & (rng.random(len(t)) > 0.1)]
            at = np.stack([np.interp(t, grid, path[:, i]) for i in range(3)], axis=1)
            ts.append(t)
            tags.append(np.full(len(t), k + 1))
            ms.append(np.full(len(t), m + 1))
            rs.append(np.linalg.norm(at - BOX8[m], axis=1) + rng.normal(0.0, SIGMA, len(t)))
    frame = pd.DataFrame(
        {"t": np.concatenate(ts), "tag_id": np.concatenate(tags), "anchor_id": np.concatenate(ms)}
    ).assign(range_m=np.concatenate(rs))
    table = RangeTable.from_frame(frame.sort_values("t", kind="stable"))
    out_t = np.arange(5.0, duration - 5.0, 0.05)
    anchor_table = Anchors(np.arange(1, len(BOX8) + 1), BOX8)
    runs, seconds = {}, {}
    warm = RangeTable.from_frame(table.frame[table.frame["t"] < 3.0])
    for track in ("ekf", "smoother"):  # the compiled loops loaded before timing
        solve_ranges(anchor_table, warm, None, SolveOptions(track=track, bias_sigma=(0.0, 0.0)))
    for label, q in (("chosen", None), ("q=1", 1.0)):
        t0 = time.perf_counter()
        for track in ("ekf", "smoother"):
            opts = SolveOptions(track=track, at=out_t, q=q, bias_sigma=(0.0, 0.0))
            runs[label, track] = solve_ranges(anchor_table, table, None, opts)
        seconds[label] = time.perf_counter() - t0
    print("   " + next(n for n in runs["chosen", "ekf"].notes if "process noise" in n))
    head = f"{'true q':>7} {'estimator':<10} {'RMSE chosen':>11} {'q=1':>6} {'ratio':>6}"
    print(f"   {head} {'covered':>8} {'q=1':>6}")
    inside = float(chi2.ppf(0.95, 3))
    for k, q in enumerate(q_true):
        truth = np.stack([np.interp(out_t, grid, truths[k][:, i]) for i in range(3)], axis=1)
        for track in ("ekf", "smoother"):
            cells = []
            for label in ("chosen", "q=1"):
                est = runs[label, track].estimates[0]
                e = est.positions[:, k] - truth
                ok = (est.status[:, k] == Status.OK) & np.isfinite(e).all(axis=1)
                d2 = np.einsum("ni,nij,nj->n", e[ok], np.linalg.pinv(est.covariance[ok, k]), e[ok])
                cells.append((_rmse(est.positions[:, k], truth), 100.0 * float(np.mean(d2 <= inside))))
            (r_c, c_c), (r_1, c_1) = cells
            name = {"ekf": "EKF", "smoother": "EKF + RTS"}[track]
            print(f"   {q:7.2f} {name:<10} {r_c:11.3f} {r_1:6.3f} {r_c / r_1:6.2f} {c_c:7.1f}% {c_1:5.1f}%")
    t_c, t_1 = seconds["chosen"], seconds["q=1"]
    print(f"   solve_ranges (EKF and smoother) {t_c:.2f} s chosen, {t_1:.2f} s at q = 1 ({t_c / t_1:.2f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter flights, no 1e6-range run")
    args = parser.parse_args()
    accuracy(args.quick)
    stream = throughput(args.quick)
    first_use(stream)
    real_tiers()
    real_tiers_network()
    chosen_q(args.quick)


if __name__ == "__main__":
    main()
