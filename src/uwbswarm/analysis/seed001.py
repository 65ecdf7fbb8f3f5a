"""Report sections of the seed-001 experiments (Xianjia et al. 2021, TIERS), from the simulator.

:func:`uwbswarm.sim.simulate_tiers` flies every (flight, anchor separation, feedback) combination with the
closed-loop multirotor model and runs the field experiment (UWB, urban GNSS, VIO and lidar ground truth on
one flight). This module turns its :class:`~uwbswarm.sim.TiersCampaign` into the paper's figures:

- Fig. 3: positioning and navigation error against anchor separation for the 8 x 8 m squares at 5, 10 and
  20 m (planar error: the altitude is held);
- Fig. 4: the vertical flight to 30 m, positioning error in XY and Z, navigation error in XY (distance to
  the vertical line);
- Figs. 5-6: the field flight's trajectories and the planar and vertical error of each source over time.

Positioning error comes from the flights on true-position feedback (a well-flown path, as the paper's
"flights based on ground truth"), navigation error from the flights on UWB feedback; when only one of the
two feedbacks was run, both come from it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uwbswarm.analysis import figures
from uwbswarm.analysis.report import ReportBuilder, Table
from uwbswarm.arrays import FloatArray
from uwbswarm.sim import TiersCampaign, TiersExperiment

__all__ = ["add_tiers_sections", "separation_data", "tiers_summary_rows", "tiers_table"]


def _pick(exps: Sequence[TiersExperiment], flight: str, sep: float, metric: str) -> TiersExperiment | None:
    want = "truth" if metric == "positioning" else "epoch"
    cands = [e for e in exps if e.flight.value == flight and e.separation_m == sep]
    for e in cands:
        if e.result.feedback.value == want:
            return e
    return cands[0] if cands else None


def separation_data(
    campaign: TiersCampaign, flights: Sequence[str], quantities: Sequence[tuple[str, str]]
) -> dict[str, dict[float, FloatArray]]:
    """Errors per separation for :func:`uwbswarm.analysis.figures.fig_separation_study`.

    Parameters
    ----------
    campaign : TiersCampaign
    flights : sequence of str
        Flight names (groups), e.g. ``["square5", "square10", "square20"]``.
    quantities : sequence of (metric, axis)
        ``metric`` in {"positioning", "navigation"}, ``axis`` in {"xy", "z"}.

    Returns
    -------
    dict
        ``data[f"{metric} {axis}|{group}"][separation] = errors (n,)`` in m.
    """
    exps = campaign.experiments
    seps = sorted({e.separation_m for e in exps})
    out: dict[str, dict[float, FloatArray]] = {}
    for metric, axis in quantities:
        for fl in flights:
            group = f"{fl.removeprefix('square')} m" if fl.startswith("square") else fl
            cell: dict[float, FloatArray] = {}
            for sep in seps:
                e = _pick(exps, fl, sep, metric)
                if e is not None:
                    cell[sep] = getattr(e.result, f"{metric}_{axis}_m")
            if cell:
                out[f"{metric} {axis}|{group}"] = cell
    return out


def tiers_table(campaign: TiersCampaign) -> Table:
    """Median and p95 positioning / navigation error per flight and separation."""
    rows = []
    flights = sorted({e.flight.value for e in campaign.experiments})
    for fl in flights:
        for sep in sorted({e.separation_m for e in campaign.experiments if e.flight.value == fl}):
            row: list[object] = [fl, sep]
            for metric in ("positioning", "navigation"):
                e = _pick(campaign.experiments, fl, sep, metric)
                for axis in ("xy", "z"):
                    v = getattr(e.result, f"{metric}_{axis}_m") if e is not None else np.array([np.nan])
                    row += [float(np.nanmedian(v)), float(np.nanpercentile(v, 95))]
            rows.append(tuple(row))
    cols: list[str] = ["flight", "separation (m)"]
    for metric in ("positioning", "navigation"):
        for axis in ("xy", "z"):
            cols += [f"{metric} {axis} median (m)", f"{metric} {axis} p95 (m)"]
    return Table(tuple(cols), tuple(rows), title="Seed 001: errors per flight and anchor separation")


def tiers_summary_rows(campaign: TiersCampaign) -> list[tuple[object, ...]]:
    """Summary-table rows: the square at 10 m (or the first flight) at the smallest and largest separation."""
    rows: list[tuple[object, ...]] = []
    flights = {e.flight.value for e in campaign.experiments}
    fl = "square10" if "square10" in flights else sorted(flights)[0] if flights else None
    if fl is not None:
        seps = sorted({e.separation_m for e in campaign.experiments if e.flight.value == fl})
        parts = []
        for sep in (seps[0], seps[-1]) if len(seps) > 1 else seps:
            p = _pick(campaign.experiments, fl, sep, "positioning")
            n = _pick(campaign.experiments, fl, sep, "navigation")
            if p is not None and n is not None:
                parts.append(
                    f"{sep:g} m apart: positioning xy median {np.nanmedian(p.result.positioning_xy_m):.2f} "
                    "m, "
                    f"navigation xy median {np.nanmedian(n.result.navigation_xy_m):.2f} m"
                )
        rows.append(
            ("seed 001 separation study", f"{fl}, {len(campaign.experiments)} flights", "; ".join(parts))
        )
    if campaign.field is not None:
        f = campaign.field
        parts = []
        for src in ("uwb", "gnss", "vio"):
            if src in f.tracks:
                e = f.tracks[src] - f.truth
                ok = f.valid[src]
                parts.append(
                    f"{src.upper()} z median {np.nanmedian(np.abs(e[ok, 2])):.2f} m "
                    f"({100 * ok.mean():.0f} % valid)"
                    if ok.any()
                    else f"{src.upper()}: no valid fix"
                )
        rows.append(("seed 001 field flight", "UWB / GNSS / VIO", ", ".join(parts)))
    return rows


def add_tiers_sections(rb: ReportBuilder, campaign: TiersCampaign, seed: int, note: str = "") -> None:
    """Add the Figs. 3-6 sections of ``campaign`` to ``rb``."""
    exps = campaign.experiments
    seps = sorted({e.separation_m for e in exps})
    flights = sorted({e.flight.value for e in exps})
    feedbacks = sorted({e.result.feedback.value for e in exps})
    how = (
        f"Simulated with uwbswarm.sim.simulate_tiers (seed {seed}{note}): 4 anchors on a square of side "
        f"{', '.join(f'{s:g}' for s in seps)} m (0.6/1.2 m on a UGV at 0.3 m, larger on 1 m tripods), one "
        "tag, "
        "TDMA ranging at 40 exchanges/s, Gaussian range noise 0.1 m as in the paper, Gauss-Newton fixes, a "
        f"point-mass multirotor with a velocity loop; feedbacks run: {', '.join(feedbacks)}."
    )
    sec = rb.section("Seed 001: anchor separation (Figs. 3-4)", how)
    squares = sorted(
        (f for f in flights if f.startswith("square")), key=lambda f: float(f.removeprefix("square"))
    )
    if squares:
        data = separation_data(campaign, squares, [("positioning", "xy"), ("navigation", "xy")])
        rb.add_figure(
            sec,
            figures.fig_separation_study(
                data, ["positioning xy", "navigation xy"], group_label=("square altitude")
            ),
            "seed001_fig3_squares",
            title="Positioning and navigation error of the 8 x 8 m squares (Fig. 3)",
            caption=(
                f"{how} Positioning: |fix - truth| in the plane on true-position feedback; navigation: "
                "distance "
                "of the true position from the planned square on UWB feedback. Boxes pool each flight's "
                "rounds."
            ),
        )
    if "vertical" in flights:
        data = separation_data(
            campaign, ["vertical"], [("positioning", "xy"), ("positioning", "z"), ("navigation", "xy")]
        )
        regrouped: dict[str, dict[float, FloatArray]] = {}
        for key, cell in data.items():
            label = key.split("|", 1)[0]
            metric, axis = label.split(" ")
            regrouped[f"{metric}|{axis}"] = cell
        rb.add_figure(
            sec,
            figures.fig_separation_study(regrouped, ["positioning", "navigation"], group_label="axis"),
            "seed001_fig4_vertical",
            title="Vertical flight to 30 m (Fig. 4)",
            caption=(
                f"{how} Positioning error in XY and Z; navigation error: planar distance to the vertical "
                "line."
            ),
        )
    rb.add_table(sec, tiers_table(campaign))
    if campaign.field is not None:
        f = campaign.field
        sec = rb.section(
            "Seed 001: UWB, GNSS and VIO (Figs. 5-6)",
            "Field experiment simulated by uwbswarm.sim.simulate_tiers: a UAV with two tags above a UGV "
            "carrying "
            "four anchors 1.2 m apart, flown along a path that climbs to 30 m; the UWB fix, an "
            "urban-multipath "
            "GNSS receiver (biased, correlated, with outages) and VIO (drift growing with altitude, lost "
            "above "
            "8 m) against the truth.",
        )
        sources = {k.upper(): v for k, v in f.tracks.items() if k != "lidar"}
        rb.add_figure(
            sec,
            figures.fig_trajectory_3d(f.truth, sources),
            "seed001_fig5_trajectory",
            title="Trajectories (Fig. 5)",
            caption=(
                f"Seed {seed}. Reference: the true path; each source as reported (VIO after its loss "
                "diverges)."
            ),
        )
        series = {}
        for k, track in f.tracks.items():
            e = np.where(f.valid[k][:, None], track - f.truth, np.nan)
            series[k.upper() if k != "lidar" else "lidar ground truth"] = (
                np.hypot(e[:, 0], e[:, 1]),
                np.abs(e[:, 2]),
            )
        rb.add_figure(
            sec,
            figures.fig_errors_over_time(f.times_s, series),
            "seed001_fig6_errors",
            title="Planar and vertical error over time (Fig. 6)",
            caption=f"Seed {seed}. Errors against the truth; gaps where a source reported no valid fix.",
        )
        summ = f.summary()
        summ = summ[summ["reference"] == "truth"]
        rb.add_table(
            sec,
            Table(
                ("source", "axis", "valid (%)", "mean (m)", "median (m)", "p95 (m)"),
                tuple(
                    (r.source, r.axis, 100 * r.valid_share, r.mean_m, r.median_m, r.p95_m)
                    for r in summ.itertuples()
                ),
                title="Field flight: error per source against the truth",
            ),
        )
