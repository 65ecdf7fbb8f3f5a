"""Self-calibration (:mod:`uwbswarm.calibration`) against its CRLB, on TIERS case 4 and on the Zhang flights.

Run: ``.venv/bin/python benchmarks/bench_calibration.py [--runs 200] [--seed 1] [--quick]``. Prints only.

1. Simulation, network calibration: 8 nodes uniform in a 10 x 10 m square, all 28 links ranged 50 times with
   Gaussian noise sigma = 0.05 m (the TIERS links' spread), 2-D, gauge nodes 0, 1, 2; one delay common to
   every node U(0.05, 0.35) m estimated as such, and a delay per node U(0.05, 0.35) m estimated per node.
   Efficiency = trace of the CRLB of the free coordinates (the inverse Fisher information of the link means,
   :func:`uwbswarm.calibration.network_fisher`) / their mean squared error over seeded runs. With NLOS: 3
   random links read long by U(0.3, 1.5) m on every range, and the bound is that of the 25 LOS links alone.
   Target >= 0.9 both. The share of runs where the NLOS links are the rejected ones is printed beside it.
2. TIERS case4_test1 (shared copy): ``calibrate_anchors`` on the inter-node ranges of all 8 nodes in 2-D
   with the library defaults, then per-node 2-D error after a Procrustes (rigid, reflection allowed) fit to
   the mean mocap positions of turtlebots 1-7. Target RMS over nodes 1-7 <= 0.10 m; the issue's references:
   MDS alone 0.22 m, MDS + least squares with one common bias 0.13 m. Coverage: the mocap positions moved
   into the calibration's gauge (node 1 at the origin, 2 on +x, 3 at y > 0), and the share of nodes whose
   error lies inside their 95 % region (chi-square with one degree per free coordinate). Then the held-out
   case imitated (a recording whose nodes are static only for the first 5 s): the ranges after 5 s of the
   named nodes' links changed as a 0.2 m/s drive would change them, calibrated with and without the motion
   test (:func:`uwbswarm.calibration.static_parts`); held-out target RMS <= 0.12 m.

   What limits it (measured once from the bag's mocap orientations, not recomputed here): the mocap poses
   are the bodies' marker centroids, not the antennas. One antenna offset in the body frame, fitted with a
   common delay to the 21 link means of nodes 1-7 at the mocap poses, comes out at (-0.125, 0.023) m and
   lowers the links' residual spread from 0.132 to 0.089 m (F-test p < 0.001). Antennas at those places lie
   0.114 m RMS from the centroids after the same Procrustes fit, so a perfect antenna layout scores about
   0.11 m here; the calibrated layout is 0.065 m RMS from those antenna places. The 0.10 m target against
   the centroids is below that floor. Per-node delays do worse (they trade off against the positions with
   21 parameters for 28 links).
3. Zhang outdoor flights (shared copy, converted once into ``benchmarks/.cache/zhang``): ``calibrate_flight``
   on each flight's own ranges with the defaults (prior 0.5 m per surveyed coordinate, delays per anchor, tag
   and channel), then ``solve_ranges`` with the calibrated anchors and the bias table, ``--channels each``:
   per-fix ``auto``, ``--track flight`` and ``--track smoother``, the authors' metric mean sqrt(|e|²/3)
   against the plan, next to the same without calibration (the README's 0.456 / 0.636 m per fix and
   0.325 / 0.321 m tracked) and with the per-channel offsets of the outdoor static LOS captures
   (``calibrate_static``). Coverage against the plan (chi-square(3) 95 %) is printed; the plan is not an
   independent truth, so nothing is tuned to it.
4. Honesty of the flight calibration's delays on the TIERS platform: 4 coplanar responders on a 1 x 0.9 m
   plate at z = 0.21 m, one tag on a 17 s wandering path 0.3-2.9 m from the plate's centre (each responder
   ranged every 26.5 ms, range noise 0.1 m), either about 1 m above the plate or in its plane (z = 0.21 +-
   0.03 m); every range carries a common bias b in {0, 0.2, 0.4} m plus a steady 0.03 m per responder;
   anchors fixed (``anchor_axes=""``). For the level of the tag's ranges (t + mean_m b_m, truth b + the
   responders' mean offset), over seeded runs: the mean estimate, the mean reported sigma
   (sqrt(u C u) from ``delay_covariance``), the share reported determined, and the coverage: the share of
   runs with |estimate - truth| < 1.96 sigma (target about 95 %; a delay kept at its prior is judged with
   its prior's sigma, which is what it says).

Constants: sigma 0.05 m and 50 ranges per link are those of the TIERS recording; the NLOS biases are the
range the issue names for real links; every calibration constant is the library's (each is explained where it
is defined).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pandas as pd
from scipy.stats import chi2

from uwbswarm.calibration import (
    calibrate_anchors,
    calibrate_flight,
    calibrate_network,
    calibrate_static,
    network_fisher,
)
from uwbswarm.calibration.network_model import _to_gauge
from uwbswarm.errors import GeometryError
from uwbswarm.io.tables import Anchors, InterRangeTable, RangeTable, read_anchors
from uwbswarm.pipeline import SolveOptions, solve_ranges

SIGMA = 0.05
PER_LINK = 50
NODES = 8
COVER = {1: chi2.ppf(0.95, 1), 2: chi2.ppf(0.95, 2), 3: chi2.ppf(0.95, 3)}
REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("UWBSWARM_SHARED", REPO.parent / "shared")) / "datasets"


def simulation(runs: int, rng: np.random.Generator) -> None:
    print(
        f"1. network calibration vs CRLB: {NODES} nodes, 2-D, {PER_LINK} ranges per link at "
        f"sigma {SIGMA} m, {runs} runs"
    )
    a, b = np.triu_indices(NODES, 1)
    gauge = (0, 1, 2)
    for model, nlos in (("common", 0), ("common", 3), ("node", 0), ("node", 3)):
        sq = []
        bound = []
        caught = 0
        false_runs = 0
        failed = 0
        for _ in range(runs):
            x = np.c_[rng.uniform(0, 10, (NODES, 2)), np.zeros(NODES)]
            while abs(np.cross(x[1] - x[0], x[2] - x[0])[2]) < 10.0:  # a usable gauge triangle (area 5 m²)
                x = np.c_[rng.uniform(0, 10, (NODES, 2)), np.zeros(NODES)]
            if model == "node":
                delays = rng.uniform(0.05, 0.35, NODES)
            else:
                delays = np.full(NODES, rng.uniform(0.05, 0.35))
            bad = rng.choice(len(a), nlos, replace=False)
            aa, bb = np.repeat(a, PER_LINK), np.repeat(b, PER_LINK)
            r = np.linalg.norm(x[aa] - x[bb], axis=1) + delays[aa] + delays[bb]
            r = r + rng.normal(0.0, SIGMA, len(r))
            for link in bad:
                r[(aa == a[link]) & (bb == b[link])] += rng.uniform(0.3, 1.5)
            try:
                cal = calibrate_network(aa, bb, r, NODES, dim=2, gauge=gauge, delays=model)
            except GeometryError:
                failed += 1
                continue
            if not cal.determined.all():
                failed += 1
                continue
            want = _to_gauge(x[:, :2], gauge)
            los = np.setdiff1d(np.arange(len(a)), bad)
            fisher, index = network_fisher(
                want, a[los], b[los], np.full(len(los), SIGMA / np.sqrt(PER_LINK)), gauge, delays=model
            )
            free = index >= 0
            crlb = np.linalg.inv(fisher)
            bound.append(float(np.trace(crlb[np.ix_(index[free], index[free])])))
            sq.append(float(np.sum((cal.positions[:, :2] - want)[free] ** 2)))
            got = {
                (int(i), int(j))
                for i, j in zip(cal.link_a[cal.rejected], cal.link_b[cal.rejected], strict=True)
            }
            want_bad = {(int(a[k]), int(b[k])) for k in bad}
            caught += got == want_bad
            false_runs += bool(got - want_bad)
        eff = np.mean(bound) / np.mean(sq)
        label = f"delays {model}, " + ("clean" if nlos == 0 else f"{nlos} NLOS links (LOS links' bound)")
        done = max(runs - failed, 1)
        extra = (
            f"; NLOS links exactly the rejected ones in {100 * caught / done:.0f} % of runs" if nlos else ""
        ) + f"; a LOS link rejected in {100 * false_runs / done:.0f} % of runs"
        if failed:
            extra += f"; {failed} runs left nodes undetermined"
        print(
            f"   {label:40s} RMSE {np.sqrt(np.mean(sq) / NODES):.4f} m per node, CRLB "
            f"{np.sqrt(np.mean(bound) / NODES):.4f} m: efficiency {eff:.3f} "
            f"(target >= 0.9: {'met' if eff >= 0.9 else 'NOT met'}){extra}"
        )


def tiers() -> None:
    print("2. TIERS case4_test1: 8 static nodes ranging all-to-all, nodes 1-7 against mocap")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from tiers import CASE4, TiersUnavailable, tiers_tables

    try:
        paths = tiers_tables(CASE4)
    except TiersUnavailable as err:
        print(f"   skipped: {err}")
        return
    inter = InterRangeTable.read(paths["inter"])
    mocap = pd.read_csv(paths["nodes_mean"]).set_index("anchor_id")
    for delays in ("auto", "common", "node", "none"):
        t0 = time.perf_counter()
        cal = calibrate_anchors(inter, dim=2, delays=delays)
        seconds = time.perf_counter() - t0
        ids = [i for i in cal.ids.tolist() if i in mocap.index]
        rows = np.searchsorted(cal.ids, ids)
        p = cal.positions[rows, :2]
        q = mocap.loc[ids, ["x", "y"]].to_numpy()
        pc, qc = p.mean(axis=0), q.mean(axis=0)
        u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
        e = np.linalg.norm((p - pc) @ (u @ vt) - (q - qc), axis=1)
        rms = float(np.sqrt(np.mean(e**2)))
        # Coverage in the gauge: the mocap positions moved like the layout (node 1 at 0, 2 on +x, 3 at y > 0).
        g = [int(np.searchsorted(ids, i)) for i in cal.gauge]
        truth = _to_gauge(q, tuple(g))
        inside = []
        for k, row in enumerate(rows):
            free = cal.sigma[row, :2] > 0
            if not free.any():
                continue
            d = cal.positions[row, :2][free] - truth[k][free]
            c = cal.covariance[row, :2, :2][np.ix_(free, free)]
            inside.append(float(d @ np.linalg.solve(c, d)) <= COVER[int(free.sum())])
        ok = "met" if rms <= 0.10 else "NOT met"
        print(
            f"   delays {delays:6s}: RMS {rms:.3f} m (target <= 0.10: {ok}); per node "
            f"{np.array2string(e, precision=2)}; coverage {100 * np.mean(inside):.0f} % of {len(inside)} "
            f"nodes; {seconds:.1f} s"
        )
        if delays == "auto":
            for note in cal.notes:
                print(f"      {note}")
    print("   reference (issue): MDS alone 0.22 m; MDS + least squares with one common bias 0.13 m")
    _tiers_moving(inter, mocap)


def _procrustes_rms(cal: object, mocap: pd.DataFrame) -> float:
    ids = [i for i in cal.ids.tolist() if i in mocap.index]  # type: ignore[attr-defined]
    p = cal.positions[np.searchsorted(cal.ids, ids), :2]  # type: ignore[attr-defined]
    q = mocap.loc[ids, ["x", "y"]].to_numpy()
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, _, vt = np.linalg.svd((p - pc).T @ (q - qc))
    return float(np.sqrt(np.mean(np.sum(((p - pc) @ (u @ vt) - (q - qc)) ** 2, axis=1))))


def _tiers_moving(inter: InterRangeTable, mocap: pd.DataFrame) -> None:
    """The held-out case, imitated: the same recording with nodes that drive off after 5 s."""
    f = inter.frame.copy()
    t = f["t"].to_numpy() - f["t"].min()
    rng = np.random.default_rng(5)
    pos = {int(k): mocap.loc[k, ["x", "y"]].to_numpy(float) for k in mocap.index}
    pos[8] = pos[5]  # node 8 rides on turtlebot 5 (0.33 m off: only the change of its distances counts)
    print(
        "   moving nodes (the held-out case imitated: ranges after 5 s changed by a 0.2 m/s drive of the "
        "named nodes in a random direction, from the mocap layout), library defaults:"
    )
    for movers in ((8,), (2, 5, 8), tuple(range(1, 9))):
        heading = {k: rng.uniform(0, 2 * np.pi) for k in movers}
        r = f["range_m"].to_numpy().copy()
        go = np.clip(t - 5.0, 0.0, None)
        a, b = f["node_a"].to_numpy(), f["node_b"].to_numpy()
        for row in np.flatnonzero(go > 0):
            p = [
                pos[int(n)]
                + (
                    0.2 * go[row] * np.array([np.cos(heading[int(n)]), np.sin(heading[int(n)])])
                    if int(n) in heading
                    else 0.0
                )
                for n in (a[row], b[row])
            ]
            r[row] += np.linalg.norm(p[0] - p[1]) - np.linalg.norm(pos[int(a[row])] - pos[int(b[row])])
        moved = InterRangeTable.from_frame(f.assign(range_m=r))
        cells = []
        for motion in (True, False):
            cal = calibrate_anchors(moved, dim=2, motion=motion)
            found = cal.ids[cal.moving].tolist() if motion else []
            cells.append(
                f"{'with' if motion else 'without'} the motion test RMS {_procrustes_rms(cal, mocap):.3f} m"
                + (f" (found moving: {found})" if motion else "")
            )
        ok = "met" if float(cells[0].split("RMS ")[1].split(" m")[0]) <= 0.12 else "NOT met"
        print(
            f"      nodes {list(movers)} drive off: " + "; ".join(cells) + f" (held-out target <= 0.12: {ok})"
        )


def _zhang_tables() -> Path | None:
    root = SHARED / "zhang2025" / "Data_set"
    if not root.is_dir():
        return None
    out = REPO / "benchmarks" / ".cache" / "zhang"
    if not (out / "Flying_straight" / "ranges.csv").is_file():
        from uwbswarm.io import convert_dataset, read_dataset

        convert_dataset(read_dataset(root), out, tum=False)
    return out


def _metric(run: object, truth: pd.DataFrame) -> tuple[float, float, int]:
    est = run.to_frame()  # type: ignore[attr-defined]
    m = est.merge(truth, on=["epoch", "tag_id"], suffixes=("", "_t"))
    m = m[m["status"] != "TOO_FEW_RANGES"]
    e = m[["x", "y", "z"]].to_numpy() - m[["x_t", "y_t", "z_t"]].to_numpy()
    ok = np.isfinite(e).all(axis=1)
    cov = np.zeros((len(m), 3, 3))
    for i, c in enumerate("xyz"):
        cov[:, i, i] = m[f"sigma_{c}"].to_numpy() ** 2
    for (i, j), name in (((0, 1), "cov_xy"), ((0, 2), "cov_xz"), ((1, 2), "cov_yz")):
        cov[:, i, j] = cov[:, j, i] = m[name].to_numpy()
    good = ok & np.isfinite(cov).all(axis=(1, 2))
    d2 = np.full(len(m), np.inf)
    for i in np.flatnonzero(good):
        try:
            d2[i] = float(e[i] @ np.linalg.solve(cov[i], e[i]))
        except np.linalg.LinAlgError:
            pass
    cover = 100.0 * float(np.mean(d2[ok] <= COVER[3])) if ok.any() else float("nan")
    return float(np.mean(np.sqrt(np.sum(e[ok] ** 2, axis=1) / 3))), cover, int(ok.sum())


def zhang(quick: bool) -> None:
    print(
        "3. Zhang outdoor flights: calibrate on the flight, then solve (--channels each); mean sqrt(|e|²/3) "
        "against the plan [coverage of the 95 % region]"
    )
    out = _zhang_tables()
    if out is None:
        print(f"   skipped: shared Zhang copy not found under {SHARED}")
        return
    static = pd.read_csv(out / "static_ranging.csv")
    outdoor = static[static["environment"].str.lower() == "outdoor"]
    st = calibrate_static(outdoor, source="outdoor static captures")
    print(
        "   static outdoor LOS offsets per channel: "
        + ", ".join(f"ch{int(c)} {b:+.3f} m" for c, b in zip(st.biases.channel, st.biases.bias, strict=True))
    )
    baselines = {"Flying_straight": (0.456, 0.325), "Flying_climb": (0.636, 0.321)}
    tracks = ("none", "flight") if quick else ("none", "flight", "smoother")
    for flight, (auto_ref, track_ref) in baselines.items():
        folder = out / flight
        anchors = read_anchors(folder / "anchors.csv")
        ranges = RangeTable.read(folder / "ranges.csv")
        truth = pd.read_csv(folder / "truth.csv")
        t0 = time.perf_counter()
        cal = calibrate_flight(anchors, ranges)
        seconds = time.perf_counter() - t0
        moved = np.linalg.norm(cal.anchors - cal.surveyed, axis=1)
        print(
            f"   {flight}: calibrated in {seconds:.1f} s, noise {cal.sigma:.3f} m, anchors moved "
            f"{np.array2string(moved, precision=2)} m"
        )
        for note in cal.notes[:-1]:
            print(f"      {note}")
        scenes = {
            "as surveyed": (anchors, None),
            "static offsets": (anchors, st.biases),
            "calibrated": (Anchors(cal.anchor_ids, cal.anchors), cal.biases()),
        }
        for track in tracks:
            cells = []
            for name, (a, b) in scenes.items():
                run = solve_ranges(a, ranges, options=SolveOptions(track=track, channels="each", biases=b))
                mean, cover, _ = _metric(run, truth)
                cells.append(f"{name} {mean:.3f} m [{cover:.0f} %]")
            ref = {"none": f"README auto {auto_ref}", "flight": f"README flight {track_ref}"}.get(track, "")
            print(
                f"      {('per-fix auto' if track == 'none' else '--track ' + track):18s} "
                + ", ".join(cells)
                + (f"   ({ref} m)" if ref else "")
            )


TIERS_PLATE = np.array([[2.69, 2.4, 0.21], [3.75, 2.39, 0.21], [3.77, 3.29, 0.21], [2.7, 3.29, 0.21]])


def _plate_flight(rng: np.random.Generator, kind: str, bias: float) -> tuple[RangeTable, float]:
    """Section 4's flight: ranges to the 4 TIERS responders, and the truth of the level."""
    c = TIERS_PLATE.mean(axis=0)
    offsets = rng.normal(0.0, 0.03, len(TIERS_PLATE))
    rows = []
    for m, anchor in enumerate(TIERS_PLATE):
        t = rng.uniform(0.0, 0.026) + np.arange(0.0, 17.0, 0.0265)
        ang, rad = 0.35 * t, 1.6 + 1.2 * np.sin(0.5 * t)
        z = 1.15 + 0.12 * np.sin(0.7 * t) if kind == "above" else 0.21 + 0.03 * np.sin(0.7 * t)
        path = np.stack([c[0] + rad * np.cos(ang), c[1] + rad * np.sin(ang), z], axis=1)
        r = np.linalg.norm(path - anchor, axis=1) + bias + offsets[m] + rng.normal(0.0, 0.1, len(t))
        rows.append(pd.DataFrame({"t": t, "tag_id": 5, "anchor_id": m + 1, "range_m": r}))
    frame = pd.concat(rows).sort_values("t")
    return RangeTable.from_frame(frame), bias + float(offsets.mean())


def flight_honesty(runs: int) -> None:
    print(
        f"4. flight calibration on the TIERS plate (4 coplanar responders, anchors fixed), {runs} runs per "
        "row: level of the tag's delays [mean estimate, mean sigma, share determined, coverage of 1.96 sigma]"
    )
    anchors = Anchors(np.arange(1, 5), TIERS_PLATE)
    for kind in ("above", "plane"):
        for bias in (0.0, 0.2, 0.4):
            est, sig, det, inside = [], [], [], []
            for seed in range(runs):
                ranges, truth = _plate_flight(np.random.default_rng(1000 + seed), kind, bias)
                cal = calibrate_flight(anchors, ranges, anchor_axes="")
                m = len(cal.anchor_ids)
                u = np.r_[np.full(m, 1.0 / m), 1.0]  # one channel: anchors' delays, then the tag's
                level = float(u @ np.r_[cal.anchor_delays[:, 0], cal.tag_delays[:, 0]])
                sigma = float(np.sqrt(u @ cal.delay_covariance @ u))
                est.append(level)
                sig.append(sigma)
                det.append(bool(cal.delay_determined[-1, 0]))
                inside.append(abs(level - truth) < 1.96 * sigma)
            print(
                f"   tag {kind:5s} the plate, b = {bias:.1f} m: estimate {np.mean(est):+.3f} m, sigma "
                f"{np.mean(sig):.3f} m, determined {100 * np.mean(det):3.0f} %, "
                f"coverage {100 * np.mean(inside):3.0f} %"
            )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200, help="Monte Carlo runs per configuration")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--quick", action="store_true", help="30 runs (10 in section 4), no --track smoother")
    parser.add_argument(
        "--only",
        choices=("simulation", "tiers", "zhang", "flight"),
        default=None,
        help="run one section only",
    )
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    if args.only in (None, "simulation"):
        simulation(30 if args.quick else args.runs, rng)
    if args.only in (None, "tiers"):
        tiers()
    if args.only in (None, "zhang"):
        zhang(args.quick)
    if args.only in (None, "flight"):
        flight_honesty(10 if args.quick else 40)
    return 0


if __name__ == "__main__":
    sys.exit(main())
