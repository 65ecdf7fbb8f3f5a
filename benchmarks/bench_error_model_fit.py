"""Fit the Zhang range error models from the static ranging tests and print the constants.

Reads every Technical_validation capture of the shared copy, decodes block 0's dis0 of each ANCHOR_FRAME0,
fits :class:`uwbswarm.ranging.zhang.LinkErrorParams` per environment and channel with
:func:`uwbswarm.ranging.fit.fit_link_error_params`, prints the table (and the Python literal shipped as
``ZHANG_LINK_PARAMS``), and checks the shipped model against the data: per (environment, condition,
channel), the median and MAD of simulated errors next to the measured ones. Baseline: a plain Gaussian model
with the pooled LOS sigma and no bias, scored by the same median-error gap.

Run: ``.venv/bin/python benchmarks/bench_error_model_fit.py [Data_set/]``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from uwbswarm.ranging.fit import fit_link_error_params
from uwbswarm.ranging.stats import error_stats_table
from uwbswarm.ranging.zhang import ZHANG_LINK_PARAMS, zhang_error_model

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _static_tests import load_static_samples

DEFAULT_ROOT = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "zhang2025" / "Data_set"


def main() -> int:
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_ROOT
    t0 = time.perf_counter()
    samples = load_static_samples(root)
    t_load = time.perf_counter() - t0
    print(f"decoded {len(samples)} static-test ranges from {root} in {t_load:.1f} s")
    t0 = time.perf_counter()
    params = fit_link_error_params(samples)
    t_fit = time.perf_counter() - t0
    print(f"fit {len(params)} (environment, channel) models in {t_fit * 1e3:.0f} ms\n")
    hdr = (
        f"{'env':8}{'ch':>3} {'b0 m':>7} {'b1':>8} {'s0 m':>7} {'s1':>8} {'link m':>7}"
        f" {'nl off':>7} {'k':>6} {'theta':>6} {'nl mean':>7} {'n_los':>6} {'n_nlos':>6}"
    )
    print(hdr)
    for p in params.values():
        print(
            f"{p.environment:8}{p.channel:>3} {p.los_bias0_m:7.3f} {p.los_bias_slope:8.4f}"
            f" {p.los_sigma0_m:7.3f} {p.los_sigma_slope:8.4f} {p.link_bias_sigma_m:7.3f}"
            f" {p.nlos_offset_m:7.3f} {p.nlos_shape:6.2f}"
            f" {p.nlos_scale_m:6.3f} {p.nlos_mean_excess_m:7.3f} {p.n_los:6d} {p.n_nlos:6d}"
        )
    print("\nPython literal (ZHANG_LINK_PARAMS):")
    for key, p in params.items():
        print(
            f"    {key!r}: LinkErrorParams({p.environment!r}, {p.channel}, {p.los_bias0_m:.4f}, "
            f"{p.los_bias_slope:.5f}, {p.los_sigma0_m:.4f}, {p.los_sigma_slope:.5f}, "
            f"{p.link_bias_sigma_m:.4f}, "
            f"{p.nlos_offset_m:.4f}, {p.nlos_shape:.4f}, {p.nlos_scale_m:.4f}, {p.n_los}, {p.n_nlos}),"
        )
    same = bool(ZHANG_LINK_PARAMS) and all(
        np.isclose(ZHANG_LINK_PARAMS[k].los_bias0_m, v.los_bias0_m, atol=1e-4)
        and np.isclose(ZHANG_LINK_PARAMS[k].nlos_scale_m, v.nlos_scale_m, atol=1e-4)
        for k, v in params.items()
    )
    print(f"\nshipped constants reproduce this fit: {same}")
    if not ZHANG_LINK_PARAMS:
        return 0
    # Validation: simulate each static set-up with the shipped model and compare robust statistics.
    rng = np.random.default_rng(2025)
    samples = samples.assign(error_m=samples["range_m"] - samples["true_m"])
    sims = []
    for (env, cond, ch, d), g in samples.groupby(["environment", "condition", "channel", "true_m"]):
        model = zhang_error_model(env, int(ch), nlos_probability=0.0, stale_probability=0.0)
        sim = model.apply(np.full(len(g), d), rng, channel=int(ch), nlos=np.full(len(g), cond == "nlos"))
        sims.append(pd.DataFrame({"environment": env, "condition": cond, "channel": ch, "error_m": sim - d}))
    measured = error_stats_table(samples, ["environment", "condition", "channel"])
    simulated = error_stats_table(pd.concat(sims), ["environment", "condition", "channel"])
    pooled_sigma = float(measured.loc[measured["condition"] == "los", "mad_m"].mean())
    table = measured[["environment", "condition", "channel", "median_m", "mad_m", "p95_m"]].merge(
        simulated[["environment", "condition", "channel", "median_m", "mad_m", "p95_m"]],
        on=["environment", "condition", "channel"],
        suffixes=("_data", "_model"),
    )
    print("\nmeasured vs shipped model (errors, m):")
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    gap_model = float(np.mean(np.abs(table["median_m_data"] - table["median_m_model"])))
    gap_base = float(np.mean(np.abs(table["median_m_data"])))
    print(
        f"\nmean |median gap|: fitted model {gap_model:.3f} m vs zero-bias Gaussian baseline "
        f"(sigma {pooled_sigma:.3f} m) {gap_base:.3f} m; ratio {gap_base / max(gap_model, 1e-9):.1f}x"
    )
    _flights(root)
    return 0


def _flight_stats(ranges: np.ndarray, planned: np.ndarray, anchors: np.ndarray) -> tuple[float, float, float]:
    e = ranges - np.linalg.norm(planned[..., None, :] - anchors, axis=-1)
    return (
        float(np.nanmedian(np.abs(e))),
        float(np.nanmean(np.abs(e) > 1.0)),
        float(np.mean(ranges[1:] == ranges[:-1])),
    )


def _flights(root: Path) -> None:
    """Plan deviation of the real flights; the synthetic flights' range-vs-plan statistics beside them."""
    from uwbswarm.io import read_dataset
    from uwbswarm.sim.zhang_synth import PLAN_DEVIATION, fit_plan_deviation, simulate_zhang_campaign

    ds = read_dataset(root, static=False)
    print("\nflights: plan deviation (robust fixes from all 32 ranges of a point minus the plan), m")
    real: dict[str, tuple[float, float, float]] = {}
    for f in ds.flights:
        if not f.measurements or f.planned_m is None:
            print(f"  {f.label:9} no measurements in this copy")
            continue
        anchors = ds.environments[f.environment].anchors.positions
        dev = fit_plan_deviation(anchors, f.planned_m, [f.ranges_m(c) for c in f.channels])
        print(
            f"  {f.label:9} bias {np.round(dev.bias_m, 2).tolist()} sigma {np.round(dev.sigma_m, 2).tolist()}"
        )
        real[f.label] = tuple(
            float(np.mean(v))
            for v in zip(
                *[_flight_stats(f.ranges_m(c), f.planned_m, anchors) for c in f.channels], strict=True
            )
        )  # type: ignore[assignment]
    camp = simulate_zhang_campaign(7, static=False, flights=list(real))
    print("\nranges minus distance to the planned point: real vs synthetic (default model)")
    print(f"  {'flight':9} {'median |e| m':>22} {'share |e| > 1 m':>22} {'stale share':>22}")
    for sf in camp.flights:
        from uwbswarm.sim.scenes import zhang_scene

        anchors = zhang_scene(sf.flight.environment).anchors
        syn = [
            float(np.mean(v))
            for v in zip(
                *[_flight_stats(sf.ranges_m[c], sf.planned_m, anchors) for c in sf.ranges_m], strict=True
            )
        ]
        r = real[sf.flight.value]
        print(
            f"  {sf.flight.value:9} " + " ".join(f"{a:10.3f} / {b:9.3f}" for a, b in zip(r, syn, strict=True))
        )
    print(
        f"  shipped PLAN_DEVIATION: { {k.value: (v.bias_m, v.sigma_m) for k, v in PLAN_DEVIATION.items()} }"
    )


if __name__ == "__main__":
    sys.exit(main())
