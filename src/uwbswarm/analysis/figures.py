"""Figures of the report, as matplotlib :class:`~matplotlib.figure.Figure` objects.

Each function takes plain arrays or tidy DataFrames, builds one figure without pyplot (no global state, no
display: rendering goes through the Agg canvas when saved) and returns it. matplotlib is imported inside the
functions, so importing this module costs nothing. Every axis is labelled with its unit.

Histogram bins are shared across the groups of a panel so the groups compare bar for bar; their range is the
0.5-99.5 % span of the pooled data (outliers beyond it are counted in the legend, not dropped silently), and
their width follows the Freedman-Diaconis rule, between 15 and 80 bins.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from uwbswarm.analysis.metrics import ecdf
from uwbswarm.arrays import FloatArray

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "fig_error_cdf",
    "fig_error_histograms",
    "fig_error_vs_crlb",
    "fig_errors_over_time",
    "fig_formation",
    "fig_range_error_by_distance",
    "fig_range_error_grid",
    "fig_range_error_vs_distance",
    "fig_separation_study",
    "fig_trajectory_3d",
    "fig_xy_vs_z",
    "shared_bins",
]


def _figure(width: float, height: float, constrained: bool = True) -> Figure:
    from matplotlib.figure import Figure

    # Constrained layout doubles the drawing time of a many-panel grid; those place their panels by hand.
    return Figure(figsize=(width, height), layout="constrained" if constrained else None)


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"] if n <= 10 else colormaps["tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def _plain_log(ax: Axes, axis: str = "y") -> None:
    """Log scale with plain-number tick labels (0.1, 0.2, 0.5, 1, 2 ...) instead of powers of ten."""
    from matplotlib.ticker import FuncFormatter, LogLocator

    fmt = FuncFormatter(lambda v, _pos: f"{v:g}")
    target = ax.yaxis if axis == "y" else ax.xaxis
    (ax.set_yscale if axis == "y" else ax.set_xscale)("log")
    target.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
    target.set_major_formatter(fmt)
    target.set_minor_formatter(FuncFormatter(lambda _v, _pos: ""))


def shared_bins(
    samples: Sequence[npt.ArrayLike], lo_q: float = 0.5, hi_q: float = 99.5, resolution: float | None = None
) -> FloatArray:
    """Common histogram edges for several samples: Freedman-Diaconis width over the pooled central span.

    Parameters
    ----------
    samples : sequence of array_like
        The groups (finite values are used).
    lo_q, hi_q : float
        Percentiles of the pooled data that bound the bins (%).
    resolution : float, optional
        Quantisation step of the data (e.g. 0.01 m for NLink ranges). Bin widths are then whole multiples
        of it and edges fall half-way between quantised values, so no bin is empty by construction.

    Returns
    -------
    edges : (B + 1,) float64
        15 <= B <= 80 equal-width bins.
    """
    pooled = np.concatenate([np.asarray(s, dtype=np.float64).ravel() for s in samples] or [np.zeros(0)])
    pooled = pooled[np.isfinite(pooled)]
    if pooled.size == 0:
        return np.linspace(0.0, 1.0, 16)
    lo, hi = np.percentile(pooled, [lo_q, hi_q])
    if hi <= lo:
        lo, hi = lo - 0.5, hi + 0.5
    iqr = np.subtract(*np.percentile(pooled, [75, 25]))
    width = 2.0 * iqr / np.cbrt(pooled.size) if iqr > 0 else (hi - lo) / 30
    n = int(np.clip(np.ceil((hi - lo) / width), 15, 80))
    if resolution is None or resolution <= 0:
        return np.linspace(lo, hi, n + 1)
    step = resolution * max(1, round((hi - lo) / n / resolution))
    start = (np.floor(lo / resolution) - 0.5) * resolution
    count = max(1, int(np.ceil((hi - start) / step)))
    return np.asarray(start + step * np.arange(count + 1), dtype=np.float64)


def _hist_panel(ax: Axes, groups: Mapping[str, FloatArray], edges: FloatArray, density: bool) -> None:
    colors = _colors(len(groups))
    for color, (label, values) in zip(colors, groups.items(), strict=True):
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        outside = int(np.sum((v < edges[0]) | (v > edges[-1])))
        extra = f", {outside} outside" if outside else ""
        # np.histogram + stairs draws one path per curve (ax.hist draws one patch per bar: much slower).
        counts, _ = np.histogram(v, bins=edges, density=density and v.size > 0)
        ax.stairs(counts, edges, linewidth=1.4, color=color, label=f"{label} (n={v.size}{extra})")
    ax.grid(alpha=0.3)


def fig_range_error_grid(
    errors: pd.DataFrame, group: str = "channel", resolution: float | None = 0.01
) -> Figure:
    """Ranging-error histograms: one panel per (environment, condition), one curve per ``group`` value.

    Parameters
    ----------
    errors : DataFrame
        Columns ``environment`` (str), ``condition`` (``LOS``/``NLOS``), ``group`` (e.g. ``channel``) and
        ``error_m`` (measured minus true distance, m).
    group : str
        Column whose values become the curves of each panel.
    resolution : float, optional
        Quantisation of the ranges (m): 0.01 for ANCHOR_FRAME0 (see :func:`shared_bins`).
    """
    envs = sorted(errors["environment"].unique())
    conds = sorted(errors["condition"].unique())
    fig = _figure(5.2 * len(conds), 3.4 * len(envs))
    axes = fig.subplots(len(envs), len(conds), squeeze=False)
    for i, env in enumerate(envs):
        for j, cond in enumerate(conds):
            ax = axes[i][j]
            sub = errors[(errors["environment"] == env) & (errors["condition"] == cond)]
            groups = {
                (f"{g:g} m" if group == "true_m" else f"{group} {g}"): sub.loc[
                    sub[group] == g, "error_m"
                ].to_numpy(np.float64)
                for g in sorted(sub[group].unique())
            }
            edges = shared_bins(list(groups.values()), resolution=resolution)
            _hist_panel(ax, groups, edges, density=True)
            ax.set_title(f"{env}, {cond}")
            ax.set_xlabel("ranging error, measured - true (m)")
            ax.set_ylabel("density (1/m)")
            ax.legend(fontsize=7)
    return fig


def fig_range_error_by_distance(errors: pd.DataFrame) -> Figure:
    """Ranging error per true distance as violins, one panel per (environment, condition).

    One distribution per distance side by side reads better than 7-8 overlaid histograms. ``errors`` needs
    columns ``environment``, ``condition``, ``true_m`` (m) and ``error_m`` (m). Violins span the 1-99 %
    range of each distance (the tails beyond it are left out of the shape, counted in the panel title).
    """
    envs = sorted(errors["environment"].unique())
    conds = sorted(errors["condition"].unique())
    fig = _figure(5.2 * len(conds), 3.2 * len(envs))
    axes = fig.subplots(len(envs), len(conds), squeeze=False)
    for i, env in enumerate(envs):
        for j, cond in enumerate(conds):
            ax = axes[i][j]
            sub = errors[(errors["environment"] == env) & (errors["condition"] == cond)]
            dists = sorted(sub["true_m"].unique())
            data, cut = [], 0
            for d in dists:
                v = sub.loc[sub["true_m"] == d, "error_m"].to_numpy(np.float64)
                v = v[np.isfinite(v)]
                lo, hi = np.percentile(v, [1, 99]) if v.size else (0.0, 0.0)
                keep = v[(v >= lo) & (v <= hi)]
                cut += v.size - keep.size
                data.append(keep if keep.size > 1 else np.zeros(2))
            pos = np.arange(len(dists))
            parts = ax.violinplot(data, positions=pos, widths=0.8, showmedians=True, showextrema=False)
            for body in parts["bodies"]:
                body.set_alpha(0.55)
            ax.axhline(0.0, color="k", linewidth=0.7)
            ax.set_xticks(pos, [f"{d:g}" for d in dists])
            ax.set_title(f"{env}, {cond} ({cut} beyond 1-99 % not drawn)", fontsize=9)
            ax.set_xlabel("true distance (m)")
            ax.set_ylabel("ranging error (m)")
            ax.grid(alpha=0.3, axis="y")
    return fig


def fig_range_error_vs_distance(errors: pd.DataFrame) -> Figure:
    """Median ranging error and its 5-95 % band against the true distance, per environment and condition.

    ``errors`` needs columns ``environment``, ``condition``, ``true_m`` (m) and ``error_m`` (m).
    """
    fig = _figure(7.5, 4.2)
    ax = fig.subplots()
    keys = sorted({(e, c) for e, c in zip(errors["environment"], errors["condition"], strict=True)})
    for color, (env, cond) in zip(_colors(len(keys)), keys, strict=True):
        sub = errors[(errors["environment"] == env) & (errors["condition"] == cond)]
        stats = sub.groupby("true_m")["error_m"].quantile([0.05, 0.5, 0.95]).unstack()
        d = stats.index.to_numpy(np.float64)
        ax.plot(d, stats[0.5], "o-", color=color, label=f"{env} {cond}: median")
        ax.fill_between(d, stats[0.05], stats[0.95], color=color, alpha=0.15)
    ax.axhline(0.0, color="k", linewidth=0.8)
    ax.set_xlabel("true distance (m)")
    ax.set_ylabel("ranging error (m); band: 5-95 %")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def fig_error_cdf(
    errors: Mapping[str, npt.ArrayLike], xlabel: str = "positioning error (m)", title: str = ""
) -> Figure:
    """Empirical CDFs of several error samples (one line per label, e.g. per method)."""
    fig = _figure(6.8, 4.2)
    ax = fig.subplots()
    right = 0.0
    for color, (label, values) in zip(_colors(len(errors)), errors.items(), strict=True):
        x, p = ecdf(values)
        if x.size:
            med = float(np.median(x))
            right = max(right, float(np.percentile(x, 99.0)))
            ax.step(x, p, where="post", color=color, label=f"{label} (median {med:.2f} m)")
    ax.axhline(0.5, color="grey", linewidth=0.6, linestyle=":")
    ax.axhline(0.95, color="grey", linewidth=0.6, linestyle=":")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction of fixes <= error")
    ax.set_ylim(0, 1.01)
    # Up to the largest 99th percentile: the last 1 % of a long tail would squeeze the informative part.
    ax.set_xlim(0, right * 1.05 if right > 0 else None)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    return fig


def fig_error_histograms(
    errors: Mapping[str, npt.ArrayLike], xlabel: str = "positioning error (m)", ncols: int = 4
) -> Figure:
    """Small multiples: one histogram per label (e.g. method), shared bins and axes."""
    labels = list(errors)
    nrows = max(1, int(np.ceil(len(labels) / ncols)))
    ncols = min(ncols, max(1, len(labels)))
    fig = _figure(3.0 * ncols, 2.4 * nrows + 0.4, constrained=False)
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)
    # Room for the y labels, about half an inch whatever the width.
    left = 0.55 / (3.0 * ncols) + 0.03
    fig.subplots_adjust(left=left, right=0.98, bottom=0.5 / (2.4 * nrows + 0.4) + 0.04, top=0.93, wspace=0.08)
    fig.subplots_adjust(hspace=0.5)
    edges = shared_bins([np.asarray(errors[k]) for k in labels], lo_q=0.0, hi_q=98.0)
    if edges[0] > 0:
        # Errors start at 0: the same number of bins from 0 to the same top edge (shifting the edges down
        # instead cut the top of the span off, and its fixes piled into the last bar).
        edges = np.linspace(0.0, edges[-1], len(edges))
    for idx, ax in enumerate(axes.ravel()):
        if idx >= len(labels):
            ax.set_visible(False)
            continue
        v = np.asarray(errors[labels[idx]], dtype=np.float64)
        v = v[np.isfinite(v)]
        beyond = int(np.sum(v > edges[-1]))
        counts, _ = np.histogram(v[v <= edges[-1]], bins=edges)
        ax.stairs(counts, edges, fill=True, color=_colors(1)[0], alpha=0.8)
        if beyond:
            # The tail past the shared span is counted, not piled into the last bar.
            ax.text(
                0.98,
                0.92,
                f"{beyond} beyond {edges[-1]:.2g} m",
                transform=ax.transAxes,
                ha="right",
                fontsize=7,
            )
        ax.set_title(f"{labels[idx]} (mean {np.mean(v) if v.size else np.nan:.2f} m)", fontsize=9)
        ax.grid(alpha=0.3)
        if idx + ncols >= len(labels):  # bottom-most panel of its column
            ax.set_xlabel(xlabel)
            ax.tick_params(labelbottom=True)
        if idx % ncols == 0:
            ax.set_ylabel("fixes")
    return fig


def fig_error_vs_crlb(
    points: npt.ArrayLike,
    bound: npt.ArrayLike,
    errors: Mapping[str, npt.ArrayLike],
    xlabel: str = "trajectory point",
) -> Figure:
    """Per-point RMS error of each method against the CRLB bound of that point (log scale).

    Parameters
    ----------
    points : (P,)
        Point index or time (x axis).
    bound : (P,) float, m
        Per-axis RMSE bound sqrt(tr(CRLB)/3) per point (RMS over the UAVs when several).
    errors : mapping label -> (P, n) float, m
        Per-axis errors sqrt(|e|^2/3) of the n fixes of each point; their RMS per point is drawn.
    """
    fig = _figure(7.5, 4.2)
    ax = fig.subplots()
    x = np.asarray(points, dtype=np.float64)
    b = np.asarray(bound, dtype=np.float64)
    for color, (label, e) in zip(_colors(len(errors)), errors.items(), strict=True):
        ee = np.asarray(e, dtype=np.float64).reshape(x.size, -1)
        with np.errstate(all="ignore"):
            rms = np.sqrt(np.nanmean(ee * ee, axis=1))
            ratio = float(np.sqrt(np.nanmean(ee * ee)) / np.sqrt(np.nanmean(b * b)))
        ax.plot(
            x,
            rms,
            "o-",
            markersize=3,
            linewidth=1,
            color=color,
            label=(f"{label} (RMS / bound {ratio:.1f}x)"),
        )
    ax.plot(x, b, "k--", linewidth=1.5, label="CRLB per-axis bound sqrt(tr(C)/3)")
    _plain_log(ax)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("per-axis RMS error (m)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return fig


def fig_xy_vs_z(labels: Sequence[str], xy: npt.ArrayLike, z: npt.ArrayLike, stat: str = "mean") -> Figure:
    """Grouped bars of the horizontal and vertical error per label (e.g. method)."""
    fig = _figure(max(6.0, 0.7 * len(labels) + 2), 3.8)
    ax = fig.subplots()
    x = np.arange(len(labels))
    c = _colors(2)
    ax.bar(x - 0.2, np.asarray(xy, dtype=np.float64), 0.4, label=f"horizontal (xy) {stat}", color=c[0])
    ax.bar(x + 0.2, np.asarray(z, dtype=np.float64), 0.4, label=f"vertical (z) {stat}", color=c[1])
    ax.set_xticks(x, labels, rotation=30, ha="right")
    ax.set_ylabel(f"{stat} error (m)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    return fig


def fig_separation_study(
    data: Mapping[str, Mapping[float, npt.ArrayLike]],
    panels: Sequence[str],
    group_label: str = "altitude",
    ylabel: str = "error (m)",
) -> Figure:
    """Seed 001 Figs. 3-4 style: boxes of an error per anchor separation, grouped, one panel per quantity.

    Parameters
    ----------
    data : mapping
        ``data[f"{panel}|{group}"][separation_m] = errors (n,)`` in m.
    panels : sequence of str
        Panel names in order (e.g. ``["positioning xy", "navigation xy"]``).
    group_label : str
        What the groups are (e.g. "altitude"); group names come from the keys after ``|``.
    """
    fig = _figure(5.0 * len(panels), 4.6)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    colors: list[Any] = []
    seps: list[float] = []
    for ax, panel in zip(axes, panels, strict=True):
        keys = [k for k in data if k.split("|", 1)[0] == panel]
        seps = sorted({s for k in keys for s in data[k]})
        colors = _colors(len(seps))
        width = 0.8 / max(len(seps), 1)
        for gi, key in enumerate(keys):
            for si, sep in enumerate(seps):
                v = np.asarray(data[key].get(sep, []), dtype=np.float64)
                v = v[np.isfinite(v)]
                if not v.size:
                    continue
                pos = gi + (si - (len(seps) - 1) / 2) * width
                bp = ax.boxplot(
                    v, positions=[pos], widths=width * 0.9, patch_artist=True, showfliers=False, whis=(5, 95)
                )
                bp["boxes"][0].set_facecolor(colors[si])
                bp["medians"][0].set_color("k")
        ax.set_xticks(range(len(keys)), [k.split("|", 1)[1] for k in keys])
        ax.set_xlabel(group_label)
        ax.set_ylabel(ylabel)
        ax.set_title(panel)
        _plain_log(ax)
        ax.grid(alpha=0.3, axis="y", which="both")
    from matplotlib.patches import Patch

    fig.legend(
        [Patch(facecolor=c) for c in colors],
        [f"anchors {s:g} m apart" for s in seps],
        loc="outside lower center",
        ncols=min(len(seps), 6),
        fontsize=8,
        title="box: quartiles, line: median, whiskers: 5-95 %",
        title_fontsize=8,
    )
    return fig


def fig_trajectory_3d(
    truth: npt.ArrayLike, estimates: Mapping[str, npt.ArrayLike], title: str = ""
) -> Figure:
    """3-D trajectories (seed 001 Fig. 5): the reference and each estimate, ``(N, 3)`` in m."""
    fig = _figure(6.5, 5.5)
    ax = fig.add_subplot(projection="3d")
    t = np.asarray(truth, dtype=np.float64)
    ax.plot(t[:, 0], t[:, 1], t[:, 2], "k-", linewidth=2, label="reference")
    for color, (label, est) in zip(_colors(len(estimates)), estimates.items(), strict=True):
        e = np.asarray(est, dtype=np.float64)
        ax.plot(e[:, 0], e[:, 1], e[:, 2], color=color, linewidth=1, alpha=0.85, label=label)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    if title:
        ax.set_title(title)
    ax.legend(fontsize=8)
    return fig


def fig_errors_over_time(
    t: npt.ArrayLike, series: Mapping[str, tuple[npt.ArrayLike, npt.ArrayLike]]
) -> Figure:
    """Planar and vertical error against time per method (seed 001 Fig. 6); ``series[label] = (xy, z)``."""
    fig = _figure(8.0, 5.2)
    ax_xy, ax_z = fig.subplots(2, 1, sharex=True)
    tt = np.asarray(t, dtype=np.float64)
    for color, (label, (xy, z)) in zip(_colors(len(series)), series.items(), strict=True):
        ax_xy.plot(tt, np.asarray(xy, dtype=np.float64), color=color, linewidth=1, label=label)
        ax_z.plot(tt, np.asarray(z, dtype=np.float64), color=color, linewidth=1, label=label)
    ax_xy.set_ylabel("planar error (m)")
    ax_z.set_ylabel("vertical error (m)")
    ax_z.set_xlabel("time (s)")
    for ax in (ax_xy, ax_z):
        _plain_log(ax)
        ax.grid(alpha=0.3, which="both")
    ax_xy.legend(fontsize=8)
    return fig


def fig_formation(epochs: npt.ArrayLike, series: Mapping[str, npt.ArrayLike], ylabel: str) -> Figure:
    """A formation-keeping quantity (e.g. RMS inter-UAV distance error, m) against the epoch, per method."""
    fig = _figure(7.0, 3.8)
    ax = fig.subplots()
    ep = np.asarray(epochs)
    for color, (label, v) in zip(_colors(len(series)), series.items(), strict=True):
        ax.plot(ep, np.asarray(v, dtype=np.float64), "o-", markersize=3, color=color, label=label)
    ax.set_xlabel("trajectory point")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig
