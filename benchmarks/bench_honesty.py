"""Honest quality on weak geometry and biased radios: does an OK estimate's covariance hold its error?

Run: ``.venv/bin/python benchmarks/bench_honesty.py [--quick] [--seeds 3]``. Seeded; prints each figure next
to its target.

The asynchronous flights of ``bench_async.py`` (a 2 m/s figure-eight at 1.5-2.5 m height, every link at its
own rate in 10-40 Hz with jitter and 10 % dropouts) over six anchor layouts:

* ``box 8``: 8 anchors at the corners of an 18 x 12 x 7.9 m box (the Zhang outdoor layout);
* ``square 4``: 4 anchors on a 10 m square, two at 0.5 m and two at 3 m;
* ``floor 4``: 4 anchors on a 10 m square, all at z = 0 (coplanar: every fix has a mirror below the floor);
* ``tripods 4``: the same square with the anchors 0-0.12 m apart in height (tripods: not coplanar to any
  solver, yet a tag and its mirror below the floor have ranges within the noise of each other);
* ``plate 4``: 4 anchors on a 1 x 0.9 m plate at z = 0.21 m (the TIERS ground robot: clustered and
  coplanar; the tag flies 1.3-4 m from them);
* ``line 4``: 4 anchors along a 12 m line, 0.1-0.2 m off it in y and z (nearly collinear), the tag 3.5-6.5
  m to one side (its position turns about the line almost freely).

Three conditions: ``clean`` (noise 0.1 m, the library's prior, no biases: the default bias priors then make
the regions conservative, so only coverage >= 90 % is asked), ``calib`` (the same ranges solved as after a
calibration, ``bias_sigma=(0, 0)``: target 90-98 %) and ``faults`` (noise 0.15 m, so the prior is wrong;
every range of the tag +0.25 m, a steady N(0, 0.1²) m per link, and NLOS bursts 3 % of the time reading
U(0.3, 2) m long: the radios of the issue's real datasets; target 90-98 %). Estimators: the windowed
per-fix solve, the EKF and the EKF + RTS smoother, all with the library defaults (on the coplanar layouts
the default side above the plane, which the notes say).

Per scene, condition and estimator, over seeded runs of 60 s (the first 5 s left out):
* OK: the share of output rows whose status is OK (a weak layout should lower it, not the coverage);
* coverage: the share of OK rows whose 3-D error lies inside their 95 % region (Mahalanobis distance²
  under chi-square(3) 95 %), held to the condition's band;
* RMSE of the OK rows, the share of them more than 1 m off, and the count more than 10 m off
  (target 0: "no fix that is 10 m off may say OK");
* the status most of the other rows carry.

Then, per layout, the bias common to a tag's links: the RMSE of every row with it estimated (the default)
against the same ranges solved with ``tag_bias=0`` (the bias stated as none, which is what ``solve`` did
before it was estimated), side by side on flights whose ranges all read b = 0, 0.25 or 0.5 m long
(noise 0.1 m, no NLOS), and what the estimate said.

Last, the same for ``live`` (its estimator, fed frames of every anchor at 20 Hz, the LinkTrack way, noise
0.1 m): the bias measured as the run goes (the default) against ``tag_bias=0``, RMSE after the first 10 s.

No constant is tuned here: every option is the library's default.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections import Counter
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pandas as pd
from scipy.stats import chi2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_async import BOX8, SQUARE4, figure_eight, simulate
from uwbswarm.estimate import Status
from uwbswarm.io.tables import Anchors, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

SCENES: dict[str, tuple[np.ndarray, tuple[float, float]]] = {
    "box 8": (BOX8, (0.0, 0.0)),
    "square 4": (SQUARE4, (0.0, 0.0)),
    "floor 4": (np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]], dtype=np.float64), (0.0, 0.0)),
    "tripods 4": (
        np.array([[0, 0, 0], [10, 0, 0.08], [10, 10, 0.03], [0, 10, 0.12]], dtype=np.float64),
        (0.0, 0.0),
    ),
    "plate 4": (
        np.array([[0, 0, 0.21], [1, 0, 0.21], [1, 0.9, 0.21], [0, 0.9, 0.21]], dtype=np.float64),
        (0.0, 0.0),
    ),
    "line 4": (
        np.array([[0, 0, 1.0], [4, 0.2, 1.15], [8, -0.15, 0.9], [12, 0.1, 1.1]], dtype=np.float64),
        (0.0, 5.0),
    ),
}
CLEAN = {"nlos": False, "sigma": 0.1, "tag_bias": 0.0, "link_bias": 0.0}
#: name: (the flight's faults, the options beside the defaults, the coverage band the row is held to).
CONDITIONS: dict[str, tuple[dict, dict, tuple[float, float]]] = {
    "clean": (CLEAN, {}, (90.0, 100.0)),
    "calib": (CLEAN, {"bias_sigma": (0.0, 0.0)}, (90.0, 98.0)),
    "faults": ({"nlos": True, "sigma": 0.15, "tag_bias": 0.25, "link_bias": 0.1}, {}, (90.0, 98.0)),
}
ESTIMATORS = {"none": "per fix", "ekf": "EKF", "smoother": "EKF + RTS"}
INSIDE = float(chi2.ppf(0.95, 3))
DURATION = 60.0
SKIP = 5.0


def run_scene(
    anchors: np.ndarray, offset: tuple[float, float], faults: dict, options: dict, seed: int, track: str
) -> dict:
    """One seeded flight through ``solve_ranges``: per-row errors, d², status, and what it said of the
    common bias."""
    rng = np.random.default_rng(seed)
    stream, centre = simulate(rng, anchors, DURATION, offset=offset, **faults)
    table = RangeTable.from_frame(
        pd.DataFrame({"t": stream.t, "tag_id": 1, "anchor_id": stream.anchor + 1, "range_m": stream.range_m})
    )
    run = solve_ranges(
        Anchors(np.arange(1, len(anchors) + 1), anchors), table, None, SolveOptions(track=track, **options)
    )
    est = run.estimates[0]
    keep = est.times >= SKIP
    p = est.positions[keep, 0]
    e = p - figure_eight(est.times[keep], centre)
    status = est.status[keep, 0]
    ok = status == Status.OK
    cov = est.covariance[keep, 0]
    d2 = np.full(len(p), np.inf)
    good = ok & np.isfinite(e).all(axis=1) & np.isfinite(cov).all(axis=(1, 2))
    if good.any():
        d2[good] = np.einsum("ni,nij,nj->n", e[good], np.linalg.pinv(cov[good]), e[good])
    said = next((n for n in run.notes if "common to each tag's links" in n), "")
    found = (
        said.split("its ranges: tag 1 ")[1].split(" (--tag")[0] if "its ranges: tag 1 " in said else "prior"
    )
    return {"err": np.linalg.norm(e, axis=1), "d2": d2, "status": status, "ok": ok, "bias_note": found}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed per row")
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args(argv)
    seeds = range(1 if args.quick else args.seeds)
    print(
        f"honesty on weak geometry, {len(seeds)} x {DURATION:.0f} s per row; coverage target 90-98 %, "
        "OK rows > 10 m off target 0"
    )
    print(
        f"   {'scene':<9} {'condition':<7} {'estimator':<10} {'OK %':>6} {'coverage':>9} {'RMSE OK':>8} "
        f"{'> 1 m':>6} {'> 10 m':>6}  {'other rows mostly':<18} verdict"
    )
    for name, (anchors, offset) in SCENES.items():
        for cname, (faults, options, (low, high)) in CONDITIONS.items():
            for track, label in ESTIMATORS.items():
                parts = [run_scene(anchors, offset, faults, options, 100 + s, track) for s in seeds]
                err = np.concatenate([r["err"] for r in parts])
                d2 = np.concatenate([r["d2"] for r in parts])
                ok = np.concatenate([r["ok"] for r in parts])
                status = np.concatenate([r["status"] for r in parts])
                n_ok = int(ok.sum())
                cover = 100.0 * float(np.mean(d2[ok] <= INSIDE)) if n_ok else float("nan")
                rmse = float(np.sqrt(np.mean(err[ok] ** 2))) if n_ok else float("nan")
                far = 100.0 * float(np.mean(err[ok] > 1.0)) if n_ok else 0.0
                gross = int(np.sum(err[ok] > 10.0))
                others = Counter(Status(int(c)).name for c in status[~ok])
                other = others.most_common(1)[0][0] if others else "-"
                honest = (not n_ok or low <= cover <= high) and gross == 0
                print(
                    f"   {name:<9} {cname:<7} {label:<10} {100.0 * n_ok / len(ok):6.1f} {cover:8.1f}% "
                    f"{rmse:8.3f} {far:5.1f}% {gross:6d}  {other:<18} {'met' if honest else 'NOT met'}"
                )
    common_bias_table(seeds)
    live_bias_table(seeds)
    minima_table(seeds)
    return 0


def minima_table(seeds: range) -> None:
    """Per-epoch fixes of a tag that hears 4, 5 or 6 of 6 anchors (``BOX[:6]`` of the test scene, a 12 x 9 m
    room with anchors at 0.2-3.5 m), 0.3 m noise: the share of OK fixes whose other minimum fits nearly as
    well (:func:`uwbswarm.solvers.minima.other_minima`, every redundancy searched) or better, and the
    coverage of the OK fixes with the linear covariance (Gauss-Newton's, the baseline) against the settled
    one (:func:`uwbswarm.solvers.minima.settle`: AMBIGUOUS where unresolved, widened to the profile)."""
    import itertools

    from uwbswarm.solvers import solve
    from uwbswarm.solvers.minima import other_minima, settle

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from quality_scene import BOX, loop

    print("\nper-epoch fixes with few ranges (6 anchors, 0.3 m noise): other minima and coverage of OK fixes")
    print(f"   {'ranges':>6} {'OK fixes':>9} {'ambiguous':>10} {'moved':>7} {'linear':>8} {'settled':>8}")
    anchors = BOX[:6]
    for k in (4, 5, 6):
        n = amb = moved = 0
        inside = [0, 0]
        counted = [0, 0]
        for seed in seeds:
            rng = np.random.default_rng(300 + seed)
            truth = loop(np.linspace(0.0, 60.0, 1000))
            for sub in itertools.combinations(range(6), k):
                r = np.full((len(truth), 6), np.nan)
                noisy = np.linalg.norm(truth[:, None] - anchors[None], axis=2) + rng.normal(0, 0.3, r.shape)
                r[:, list(sub)] = noisy[:, list(sub)]
                fix = solve(anchors, r, sigma=0.3)
                ok = fix.status == Status.OK
                found = other_minima(anchors, r, fix, sigma=0.3, max_redundancy=10)
                n += int(ok.sum())
                amb += int(found.ambiguous[ok].sum())
                moved += int(found.moved[ok].sum())
                for i, f in enumerate((fix, settle(anchors, r, fix, 0.3).fix)):
                    good = f.status == Status.OK
                    e = f.positions[good] - truth[good]
                    d2 = np.einsum("ni,nij,nj->n", e, np.linalg.inv(f.covariance[good]), e)
                    inside[i] += int(np.sum(d2 <= INSIDE))
                    counted[i] += int(good.sum())
        print(
            f"   {k:6d} {n:9d} {100.0 * amb / n:9.1f}% {100.0 * moved / n:6.1f}% "
            f"{100.0 * inside[0] / counted[0]:7.1f}% {100.0 * inside[1] / counted[1]:7.1f}%"
        )


def common_bias_table(seeds: range) -> None:
    """Per layout and bias: RMSE with the common bias estimated against ``tag_bias=0``, per fix and EKF."""
    print("\ncommon range bias: RMSE (all rows) estimated (default) / stated 0 (before), and the estimate")
    print(
        f"   {'scene':<9} {'b m':>5} {'estimator':<10} {'estimated':>10} {'stated 0':>9} {'ratio':>6}  said"
    )
    for name, (anchors, offset) in SCENES.items():
        for bias in (0.0, 0.25, 0.5):
            faults = {**CLEAN, "tag_bias": bias}
            for track in ("none", "ekf"):
                runs = [run_scene(anchors, offset, faults, {}, 200 + s, track) for s in seeds]
                base = [run_scene(anchors, offset, faults, {"tag_bias": 0.0}, 200 + s, track) for s in seeds]
                est, old = (
                    float(np.sqrt(np.nanmean(np.concatenate([r["err"] for r in x]) ** 2)))
                    for x in (runs, base)
                )
                said = runs[0]["bias_note"]
                print(
                    f"   {name:<9} {bias:5.2f} {ESTIMATORS[track]:<10} {est:10.3f} {old:9.3f} "
                    f"{est / old:6.2f}  {said}"
                )


def live_run(
    anchors: np.ndarray, offset: tuple[float, float], bias: float, seed: int, **config: object
) -> float:
    """RMSE of the live EKF's fixes after 10 s of a 60 s flight whose ranges all read ``bias`` long, with
    frames of every anchor at 20 Hz (noise 0.1 m, a steady N(0, 0.05²) per link)."""
    from uwbswarm.live.config import EstimatorConfig
    from uwbswarm.live.estimate import Estimator

    rng = np.random.default_rng(seed)
    centre = anchors[:, :2].mean(axis=0) + np.asarray(offset)
    link = rng.normal(0.0, 0.05, len(anchors))
    est = Estimator(anchors, EstimatorConfig(track="ekf", **config))  # type: ignore[arg-type]
    sq = []
    for t in 0.05 * np.arange(int(DURATION * 20)):
        p = figure_eight(np.array([t]), centre)[0]
        r = np.linalg.norm(p - anchors, axis=1) + bias + link + rng.normal(0.0, 0.1, len(anchors))
        (fix,), _, _ = est.estimate(np.array([1]), r[None], t_arrival=t)
        if t >= 10.0 and np.isfinite(fix.position).all():
            sq.append(float(np.sum((np.asarray(fix.position) - p) ** 2)))
    return float(np.sqrt(np.mean(sq)))


def live_bias_table(seeds: range) -> None:
    """Per layout and bias: the live EKF with the common bias measured as it runs against ``tag_bias=0``."""
    print("\nlive: common range bias measured as it runs (default) / stated 0 (before), EKF RMSE after 10 s")
    print(f"   {'scene':<9} {'b m':>5} {'measured':>9} {'stated 0':>9} {'ratio':>6}")
    for name, (anchors, offset) in SCENES.items():
        if name == "line 4":
            continue  # no OK row there (the first table)
        for bias in (0.0, 0.25, 0.5):
            new = np.mean([live_run(anchors, offset, bias, 300 + s) for s in seeds])
            old = np.mean([live_run(anchors, offset, bias, 300 + s, tag_bias=0.0) for s in seeds])
            print(f"   {name:<9} {bias:5.2f} {new:9.3f} {old:9.3f} {new / old:6.2f}")


if __name__ == "__main__":
    sys.exit(main())
