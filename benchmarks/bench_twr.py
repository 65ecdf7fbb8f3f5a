"""TWR error table: SS-TWR vs symmetric vs asymmetric DS-TWR with +-20 ppm crystals.

Target (issue 6): asymmetric DS-TWR (Zhang et al. 2025 Eqs. 11-13) error < 1 mm at 30 m while SS-TWR is off by
decimetres to metres, for realistic reply times (0.3-5 ms). Each row simulates ``N`` exchanges with both
clocks' drifts uniform in [-20, +20] ppm, random 40-bit counter offsets (wrap-arounds included) and 15.65 ps
tick quantisation; the "drift max" column repeats the run without quantisation to isolate the clock error.
Tick quantisation on its own adds zero-mean noise of about 1 mm RMS (one tick of TOF is 4.7 mm of range),
which no estimator removes; the target is read on the clock error and on the mean.
Baseline: SS-TWR on the same exchanges; the ratio is its RMS error over the asymmetric DS-TWR RMS error.
Also times the vectorised simulator (exchanges per second).

Run: ``.venv/bin/python benchmarks/bench_twr.py``
"""

from __future__ import annotations

import sys
import time

import numpy as np

from uwbswarm.ranging.twr import TwrScheme, simulate_twr

N = 100_000
DRIFT_PPM = 20.0
TARGET_M = 1e-3


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def main() -> int:
    print(f"{N} exchanges per row, clocks +-{DRIFT_PPM:g} ppm; errors in mm (rms / max |e|)\n")
    cases = [
        ("30 m, replies 1 / 1 ms", 30.0, 1e-3, 1e-3),
        ("30 m, replies 0.3 / 5 ms", 30.0, 0.3e-3, 5e-3),
        ("30 m, replies 5 / 0.3 ms", 30.0, 5e-3, 0.3e-3),
        ("30 m, replies U(0.3, 5) ms", 30.0, None, None),
        ("3 m, replies U(0.3, 5) ms", 3.0, None, None),
        ("100 m, replies U(0.3, 5) ms", 100.0, None, None),
    ]
    hdr = (
        f"{'case':30}"
        + "".join(f"{s.value:>26}" for s in TwrScheme)
        + f"{'asym mean':>11}{'asym drift max':>16}{'SS/asym':>9}"
    )
    print(hdr)
    ok = True
    t_sim = 0.0
    for name, d, r1, r2 in cases:
        rng = np.random.default_rng(2025)
        reply1 = rng.uniform(0.3e-3, 5e-3, N) if r1 is None else r1
        reply2 = rng.uniform(0.3e-3, 5e-3, N) if r2 is None else r2
        cells = []
        res = {}
        for scheme in TwrScheme:
            t0 = time.perf_counter()
            r = simulate_twr(np.full(N, d), scheme, rng, reply1, reply2, drift_ppm=DRIFT_PPM)
            t_sim += time.perf_counter() - t0
            res[scheme] = r.error_m
            cells.append(f"{_rms(r.error_m) * 1e3:12.3f} / {np.abs(r.error_m).max() * 1e3:10.3f}")
        drift = simulate_twr(np.full(N, d), "ds-asymmetric", rng, reply1, reply2, DRIFT_PPM, quantise=False)
        ratio = _rms(res[TwrScheme.SS]) / _rms(res[TwrScheme.DS_ASYMMETRIC])
        print(
            f"{name:30}"
            + "".join(f"{c:>26}" for c in cells)
            + f"{res[TwrScheme.DS_ASYMMETRIC].mean() * 1e3:11.4f}"
            + f"{np.abs(drift.error_m).max() * 1e3:16.4f}{ratio:9.0f}"
        )
        if d == 30.0:
            ok &= (
                np.abs(drift.error_m).max() < TARGET_M and abs(res[TwrScheme.DS_ASYMMETRIC].mean()) < TARGET_M
            )
            ok &= _rms(res[TwrScheme.SS]) > 0.1
    rate = len(cases) * 3 * N / t_sim
    print(f"\nsimulator throughput: {rate / 1e6:.1f} M exchanges/s")
    print(
        f"target at 30 m: asymmetric DS-TWR clock-drift error (max over all exchanges) and mean error with "
        f"ticks < {TARGET_M * 1e3:g} mm, "
        f"SS-TWR rms > 0.1 m: {'MET' if ok else 'NOT MET'}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
