"""The TIERS ground-robot platform in simulation: tags above its 4 responders and tags in their plane.

Run: ``.venv/bin/python benchmarks/bench_platform.py [--quick] [--seeds 2]``. Seeded; prints each figure
next to its target.

Issue 14 is scored on recordings of the TIERS lab that we do not have: tags above a 4-responder platform
(2-D RMSE of the tracked estimate at most 0.35 m) and tags moving in the responders' plane (at most
0.20 m). The shared case-2 recording holds only the first scene, with two tags whose radios read +0.36 and
+0.44 m long. This benchmark builds both scenes around the case-2 platform and runs exactly what the
held-out checks call, ``solve --track smoother`` with every other option at its default, once for each
prior mean of the common bias (``--bias-mean``): the one constant that decides these scenes, since over
four coplanar responders on a rectangle the ranges barely inform a bias common to a tag's links (the
module notes of ``uwbswarm.ranging.common_bias``).

* Responders: nodes 1-4 of case 2, (2.69, 2.40), (3.75, 2.39), (3.77, 3.29), (2.70, 3.29) at z = 0.21 m.
* Two tags per run, moving as the case-2 tags do: back and forth along y over 0-5 m (at most 0.7 m/s),
  x = 3.5 +- 0.3 m, either about 1.15 m high (``above``) or at the responders' height, 0.21 +- 0.03 m
  (``plane``).
* Each of the 8 links every 26.5 ms (the recording's 37.7 Hz) with +-10 % jitter and its own phase; noise
  N(0, 0.13²) m (the noise scale ``solve`` measures on case 2), quantised to the recording's 18.76 mm step.
* Every range of a tag carries its common bias b and a steady N(0, 0.05²) m of its link (the spread of the
  case-2 links about their tag's mean: 0.04 and 0.05 m). b runs over the common biases measured on real
  radios (``uwbswarm.estimate.COMMON_BIAS_MEAN_M`` lists them): +0.09 and +0.20 m (Zhang et al. 2025,
  static line-of-sight tests outdoors and indoors), +0.36 and +0.44 m (the TIERS tags). Their mean row is
  what a user of an uncalibrated radio of unknown make can expect.

Per scene, b and prior mean, over seeded 30 s runs (the first 2 s left out): the 2-D and 3-D RMSE of every
row with a position (what the held-out checks score), the share of rows OK, and the coverage of the OK rows:
the share whose 3-D error lies inside their 95 % region (chi-square(3); issue 15's band is 90-98 %). The other
rows carry the status of the test they failed (mostly ILL_CONDITIONED: a region spanning the valley of
places that fit the ranges as well), with a covariance as wide as that valley.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pandas as pd
from scipy.stats import chi2

from uwbswarm.estimate import COMMON_BIAS_MEAN_M, Status
from uwbswarm.io.tables import Anchors, RangeTable
from uwbswarm.pipeline import SolveOptions, solve_ranges

PLATFORM = np.array([[2.69, 2.40, 0.21], [3.75, 2.39, 0.21], [3.77, 3.29, 0.21], [2.70, 3.29, 0.21]])
PERIOD_S = 0.0265
SIGMA_M = 0.13
STEP_M = 0.01876
LINK_SIGMA_M = 0.05
#: Common biases measured on real radios, m (see the module notes).
REAL_BIASES = (0.09, 0.20, 0.36, 0.44)
PRIOR_MEANS = (0.0, 0.1, 0.2, 0.3, 0.4)
TARGETS = {"above": 0.35, "plane": 0.20}
DURATION_S = 30.0
SKIP_S = 2.0
INSIDE = float(chi2.ppf(0.95, 3))


def path(t: np.ndarray, tag: int, scene: str) -> np.ndarray:
    """(N, 3) m: tag ``tag`` (0 or 1) at times ``t`` in ``scene``."""
    phase = 1.1 * tag
    x = 3.5 + 0.06 * tag + 0.3 * np.sin(0.9 * t + phase)
    y = 2.5 + 2.5 * np.sin(0.28 * t + phase)
    level, swing = (1.15, 0.08) if scene == "above" else (0.21, 0.03)
    z = level + swing * np.sin(0.5 * t + phase)
    return np.stack([x, y, z], axis=-1)


def ranges(rng: np.random.Generator, scene: str, bias: float) -> pd.DataFrame:
    """The asynchronous range table of one run (see the module notes)."""
    rows = []
    for tag in range(2):
        for m, anchor in enumerate(PLATFORM):
            n = int(DURATION_S / PERIOD_S)
            t = rng.uniform(0, PERIOD_S) + np.cumsum(PERIOD_S * rng.uniform(0.9, 1.1, n))
            t = t[t < DURATION_S]
            true = np.linalg.norm(path(t, tag, scene) - anchor, axis=1)
            r = true + bias + rng.normal(0.0, LINK_SIGMA_M) + rng.normal(0.0, SIGMA_M, len(t))
            rows.append(
                pd.DataFrame(
                    {"t": t, "tag_id": 5 + tag, "anchor_id": m + 1, "range_m": STEP_M * np.round(r / STEP_M)}
                )
            )
    return pd.concat(rows, ignore_index=True)


def run(
    scene: str, bias: float, prior_mean: float, seed: int, **options: object
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-row 2-D and 3-D squared errors and Mahalanobis d² of one seeded run, both tags (``options``: more
    of :class:`SolveOptions`)."""
    table = RangeTable.from_frame(ranges(np.random.default_rng(seed), scene, bias))
    result = solve_ranges(
        Anchors(np.arange(1, 5), PLATFORM),
        table,
        None,
        SolveOptions(track="smoother", bias_mean=prior_mean, **options),  # type: ignore[arg-type]
    )
    e2, e3, d2 = [], [], []
    for est in result.estimates:
        keep = est.times >= SKIP_S
        for k, tag in enumerate(est.tag_ids):
            e = est.positions[keep, k] - path(est.times[keep], int(tag) - 5, scene)
            cov = est.covariance[keep, k]
            e2.append(np.sum(e[:, :2] ** 2, axis=1))
            e3.append(np.sum(e**2, axis=1))
            # An OK row's 95 % region is what it claims; the others say which test they failed.
            ok = (
                (est.status[keep, k] == Status.OK)
                & np.isfinite(e).all(axis=1)
                & np.isfinite(cov).all(axis=(1, 2))
            )
            d = np.full(len(e), np.nan)
            d[ok] = np.einsum("ni,nij,nj->n", e[ok], np.linalg.pinv(cov[ok]), e[ok])
            d2.append(d)
    return np.concatenate(e2), np.concatenate(e3), np.concatenate(d2)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="one seed per row")
    parser.add_argument("--seeds", type=int, default=2)
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be 1 or more; got {args.seeds}")
    seeds = range(1 if args.quick else args.seeds)
    print(
        f"TIERS platform in simulation, solve --track smoother, {len(seeds)} x {DURATION_S:.0f} s x 2 tags "
        f"per row; prior mean of the common bias {COMMON_BIAS_MEAN_M:+g} m by default"
    )
    for scene, target in TARGETS.items():
        print(
            f"\n{scene}: 2-D RMSE (m) / 3-D RMSE (m) / OK rows (%) / their coverage (%) per true bias b and "
            f"prior mean; target 2-D <= {target}"
        )
        head = "".join(f"{'mean ' + format(m, '+.1f'):>24}" for m in PRIOR_MEANS)
        print(f"   {'b m':>6}{head}")
        population = {m: [] for m in PRIOR_MEANS}
        for bias in REAL_BIASES:
            cells = []
            for m in PRIOR_MEANS:
                parts = [run(scene, bias, m, 500 + s) for s in seeds]
                e2, e3, d2 = (np.concatenate(x) for x in zip(*parts, strict=True))
                population[m].append((e2, e3, d2))
                cells.append(_cell(e2, e3, d2))
            print(f"   {bias:+6.2f}" + "".join(f"{c:>24}" for c in cells))
        cells = []
        verdicts = []
        for m in PRIOR_MEANS:
            e2, e3, d2 = (np.concatenate(x) for x in zip(*population[m], strict=True))
            cells.append(_cell(e2, e3, d2))
            rmse2 = float(np.sqrt(np.nanmean(e2)))
            verdicts.append(f"{'met' if rmse2 <= target else 'NOT met':>24}")
        print(f"   {'all':>6}" + "".join(f"{c:>24}" for c in cells))
        print(f"   {'':>6}" + "".join(verdicts))
    return 0


def _cell(e2: np.ndarray, e3: np.ndarray, d2: np.ndarray) -> str:
    """2-D and 3-D RMSE of every row with a position, the share of rows OK, and the OK rows' coverage."""
    ok = np.isfinite(d2)
    cover = 100.0 * float(np.mean(d2[ok] <= INSIDE)) if ok.any() else float("nan")
    e2, e3 = e2[np.isfinite(e2)], e3[np.isfinite(e3)]
    return f"{np.sqrt(np.mean(e2)):.3f} {np.sqrt(np.mean(e3)):.3f} {100.0 * ok.mean():3.0f} {cover:5.1f}"


if __name__ == "__main__":
    sys.exit(main())
