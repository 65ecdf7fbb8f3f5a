"""Figures of flights as trajectories: where each UAV was planned, where it was estimated, and how far apart.

The report shows these first, because a trajectory is what a reader of a positioning result looks at before
any table. Every function takes plain arrays in metres and returns a matplotlib
:class:`~matplotlib.figure.Figure` built without pyplot (matplotlib is imported inside the functions):

- :func:`fig_flight_trajectories`: a top view (x, y) and a side view (the longer horizontal axis against z)
  of every UAV's planned points, its per-fix estimates (dots) and its tracks (lines), one colour per UAV,
  with the anchors;
- :func:`fig_formation_snapshots`: the formation at a few points, planned against estimated, top and side
  views, with each UAV's error drawn as a segment from its planned point to its estimate;
- :func:`fig_error_along_flight`: the error against time or point index per method, median over the UAVs
  (and channels) with the 25-75 % band;
- :func:`fig_small_multiples`: one panel per series with a shared reference curve in every panel (for
  quantities where 7-10 overlaid colours would not be legible).

UAVs are numbered 1..K and anchors 1..M in legends, as in the range and estimate tables.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from uwbswarm.arrays import FloatArray
from uwbswarm.errors import GeometryError

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "fig_error_along_flight",
    "fig_flight_trajectories",
    "fig_formation_snapshots",
    "fig_small_multiples",
    "side_axis",
    "snapshot_points",
]

_AXIS_NAMES = ("x", "y", "z")


def _figure(width: float, height: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width, height), layout="constrained")


def _uav_colors(k: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"] if k <= 10 else colormaps["tab20"]
    return [cmap(i % cmap.N) for i in range(k)]


def _per_uav(positions: npt.ArrayLike, k: int) -> FloatArray:
    """``(P, K, 3)`` or ``(P, C, K, 3)`` as ``(P, C, K, 3)`` (C = 1 for the first)."""
    a = np.asarray(positions, dtype=np.float64)
    if a.ndim == 3:
        a = a[:, None]
    if a.ndim != 4 or a.shape[2:] != (k, 3):
        raise GeometryError(f"positions of shape {a.shape}; expected (P, K, 3) or (P, C, K, 3) with K = {k}")
    return a


def _channel_mean(a: FloatArray) -> FloatArray:
    """Mean over the channel axis of ``(P, C, K, 3)`` ignoring NaN (all-NaN stays NaN), ``(P, K, 3)``."""
    ok = np.isfinite(a).all(axis=-1, keepdims=True)
    n = ok.sum(axis=1)
    s = np.where(ok, a, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def side_axis(planned: npt.ArrayLike) -> int:
    """The horizontal axis (0 x, 1 y) along which the plan extends further: the side view's abscissa."""
    p = np.asarray(planned, dtype=np.float64).reshape(-1, 3)
    span = np.nanmax(p[:, :2], axis=0) - np.nanmin(p[:, :2], axis=0)
    return int(np.argmax(span))


def snapshot_points(n_points: int, count: int = 4) -> list[int]:
    """``count`` point indices spread evenly over a flight of ``n_points`` (first and last included)."""
    if n_points <= 0:
        return []
    return sorted({round(float(v)) for v in np.linspace(0, n_points - 1, min(count, n_points))})


def _anchors(ax: Axes, anchors: FloatArray, i: int, j: int, label: bool) -> None:
    ax.scatter(
        anchors[:, i],
        anchors[:, j],
        marker="^",
        s=60,
        color="k",
        zorder=5,
        label="anchors" if label else None,
    )
    # Anchors stacked in this view (a floor anchor under a ceiling one) share one label, "1,5".
    spots: dict[tuple[float, float], list[str]] = {}
    for n, a in enumerate(anchors, start=1):
        spots.setdefault((round(float(a[i]), 1), round(float(a[j]), 1)), []).append(str(n))
    for (x, y), names in spots.items():
        ax.annotate(", ".join(names), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)


def fig_flight_trajectories(
    anchors: npt.ArrayLike,
    planned: npt.ArrayLike,
    fixes: Mapping[str, npt.ArrayLike] | None = None,
    tracks: Mapping[str, npt.ArrayLike] | None = None,
    truth: npt.ArrayLike | None = None,
    title: str = "",
) -> Figure:
    """Top and side view of every UAV's planned points and estimates, one colour per UAV, with the anchors.

    Parameters
    ----------
    anchors : (M, 3) float, m
    planned : (P, K, 3) float, m
        Planned points; drawn as open circles joined by a dashed line.
    fixes : mapping label -> (P, K, 3) or (P, C, K, 3) float, m, optional
        Per-fix estimates (every channel's fix is drawn); small dots, at most two series (the second as
        crosses).
    tracks : mapping label -> (P, K, 3) or (P, C, K, 3) float, m, optional
        Tracked estimates; a solid line through the channel mean of each point, at most two series (the
        second dotted).
    truth : (P, K, 3) or (P, C, K, 3) float, m, optional
        True positions (simulation): small grey plus signs.
    title : str
        Figure title (e.g. the flight).
    """
    from matplotlib.lines import Line2D

    a = np.asarray(anchors, dtype=np.float64)
    plan = np.asarray(planned, dtype=np.float64)
    k = plan.shape[1]
    colors = _uav_colors(k)
    h = side_axis(plan)
    fix_series = list((fixes or {}).items())[:2]
    track_series = list((tracks or {}).items())[:2]
    tr = None if truth is None else _per_uav(truth, k)
    # The view spans the plan, the truth, the tracks and the anchors; per-fix outliers beyond it are counted
    # in the legend rather than allowed to shrink everything else.
    frame = [plan.reshape(-1, 3), a]
    if tr is not None:
        frame.append(tr.reshape(-1, 3))
    frame += [_per_uav(e, k).reshape(-1, 3) for _, e in track_series]
    box = np.concatenate(frame)
    lo, hi = np.nanmin(box, axis=0), np.nanmax(box, axis=0)
    pad = 0.08 * np.maximum(hi - lo, 1.0)
    lo, hi = lo - pad, hi + pad
    # The top view keeps equal axes: give it the width its x/y extent needs to fill the figure's height (a
    # fixed split left the 18 x 12 m box at half the side view's height).
    aspect = float((hi[0] - lo[0]) / max(hi[1] - lo[1], 1e-9))
    fig = _figure(12.0, 5.4)
    top, side = fig.subplots(1, 2, width_ratios=(min(max(aspect, 0.6), 2.0), 1.0))
    views = ((top, 0, 1), (side, h, 2))
    outside = [0] * len(fix_series)
    for ax, i, j in views:
        _anchors(ax, a, i, j, label=False)
        # One collection per kind of mark, coloured per UAV (a collection per UAV draws several times slower).
        uav_of = np.broadcast_to(np.arange(k), plan.shape[:2])
        ax.scatter(
            plan[..., i].ravel(),
            plan[..., j].ravel(),
            s=22,
            facecolors="none",
            edgecolors=[colors[u] for u in uav_of.ravel()],
            linewidths=0.9,
        )
        if tr is not None:
            ax.scatter(tr[..., i].ravel(), tr[..., j].ravel(), marker="+", s=14, color="0.45", linewidths=0.6)
        for n, (_, est) in enumerate(fix_series):
            e = _per_uav(est, k)
            who = np.broadcast_to(np.arange(k), e.shape[:3]).ravel()
            ax.scatter(
                e[..., i].ravel(),
                e[..., j].ravel(),
                s=6 if n == 0 else 10,
                marker="o" if n == 0 else "x",
                c=[colors[u] for u in who],
                alpha=0.55,
                linewidths=0.6,
            )
        for u in range(k):
            c = colors[u]
            ax.plot(plan[:, u, i], plan[:, u, j], "--", color=c, linewidth=0.8, alpha=0.8)
            for n, (_, est) in enumerate(track_series):
                m = _channel_mean(_per_uav(est, k))
                ax.plot(m[:, u, i], m[:, u, j], "-" if n == 0 else ":", color=c, linewidth=1.6)
        ax.set_xlim(lo[i], hi[i])
        ax.set_ylim(lo[j], hi[j])
        ax.set_xlabel(f"{_AXIS_NAMES[i]} (m)")
        ax.set_ylabel(f"{_AXIS_NAMES[j]} (m)")
        ax.grid(alpha=0.3)
    for n, (_, est) in enumerate(fix_series):
        e = _per_uav(est, k).reshape(-1, 3)
        e = e[np.isfinite(e).all(axis=1)]
        outside[n] = int(np.sum(((e < lo) | (e > hi)).any(axis=1)))
    top.set_aspect("equal", adjustable="box")
    top.set_title("top view")
    side.set_title(f"side view ({_AXIS_NAMES[h]} against z)")
    uav_handles = [Line2D([], [], color=colors[u], linewidth=2, label=f"UAV {u + 1}") for u in range(k)]
    style = [
        Line2D([], [], marker="^", color="k", linestyle="none", label="anchors 1..M"),
        Line2D(
            [], [], marker="o", markerfacecolor="none", color="0.3", linestyle="--", label="planned points"
        ),
    ]
    if tr is not None:
        style.append(Line2D([], [], marker="+", color="0.45", linestyle="none", label="true positions"))
    for n, (label, _) in enumerate(fix_series):
        extra = f" ({outside[n]} outside the view)" if outside[n] else ""
        style.append(
            Line2D(
                [],
                [],
                marker="o" if n == 0 else "x",
                markersize=4,
                color="0.3",
                linestyle="none",
                label=label + extra,
            )
        )
    for n, (label, _) in enumerate(track_series):
        style.append(
            Line2D([], [], color="0.3", linestyle="-" if n == 0 else ":", linewidth=1.6, label=label)
        )
    side.legend(handles=[*uav_handles, *style], fontsize=7, loc="center left", bbox_to_anchor=(1.01, 0.5))
    if title:
        fig.suptitle(title)
    return fig


def fig_formation_snapshots(
    planned: npt.ArrayLike,
    estimates: npt.ArrayLike,
    points: Sequence[int],
    label: str,
    times: npt.ArrayLike | None = None,
    time_label: str = "point",
) -> Figure:
    """The formation at a few points: planned (open circles) against estimated (dots), top and side views.

    Parameters
    ----------
    planned : (P, K, 3) float, m
    estimates : (P, K, 3) or (P, C, K, 3) float, m
        One method's estimates; several channels are averaged per point.
    points : sequence of int
        Point indices to show (one column each).
    label : str
        The method, for the legend.
    times : (P,) float, optional
        What to call each point in the panel titles (default its index + 1).
    time_label : str
        Name of ``times`` in the titles.
    """
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    plan = np.asarray(planned, dtype=np.float64)
    k = plan.shape[1]
    est = _channel_mean(_per_uav(estimates, k))
    colors = _uav_colors(k)
    h = side_axis(plan)
    tt = np.arange(1, plan.shape[0] + 1) if times is None else np.asarray(times)
    n = max(1, len(points))
    from matplotlib.figure import Figure

    # Panels placed by hand: constrained layout costs most of this figure's drawing time.
    width = 2.9 * n + 1.6
    fig = Figure(figsize=(width, 5.6))
    axes = fig.subplots(2, n, squeeze=False)
    fig.subplots_adjust(
        left=0.5 / width, right=1 - 1.4 / width, bottom=0.08, top=0.94, wspace=0.35, hspace=0.3
    )
    # One half-width for every panel of a row, so the panels compare at the same scale.
    half = [0.0, 0.0]
    for r, (i, j) in enumerate(((0, 1), (h, 2))):
        for p in points:
            both = np.concatenate([plan[p], est[p]])[:, [i, j]]
            centre = np.nanmean(plan[p][:, [i, j]], axis=0)
            half[r] = max(half[r], float(np.nanmax(np.abs(both - centre))) * 1.1 + 0.2)
    for col, p in enumerate(points):
        for r, (i, j) in enumerate(((0, 1), (h, 2))):
            ax = axes[r][col]
            centre = np.nanmean(plan[p][:, [i, j]], axis=0)
            segments = np.stack([plan[p][:, [i, j]], est[p][:, [i, j]]], axis=1)  # (K, 2, 2)
            ax.add_collection(LineCollection(list(segments), colors=colors, linewidths=0.8))
            ax.scatter(
                plan[p, :, i], plan[p, :, j], s=40, facecolors="none", edgecolors=colors, linewidths=1.2
            )
            ax.scatter(est[p, :, i], est[p, :, j], s=18, c=colors)
            ax.set_xlim(centre[0] - half[r], centre[0] + half[r])
            ax.set_ylim(centre[1] - half[r], centre[1] + half[r])
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            ax.tick_params(labelsize=7)
            ax.set_xlabel(f"{_AXIS_NAMES[i]} (m)", fontsize=8)
            ax.set_ylabel(f"{_AXIS_NAMES[j]} (m)", fontsize=8)
            if r == 0:
                ax.set_title(f"{time_label} {tt[p]:g}", fontsize=9)
    handles = [
        Line2D([], [], color=colors[u], marker="o", linestyle="none", label=f"UAV {u + 1}") for u in range(k)
    ]
    handles += [
        Line2D([], [], marker="o", markerfacecolor="none", color="0.3", linestyle="none", label="planned"),
        Line2D([], [], marker="o", color="0.3", linestyle="-", lw=0.8, label=label),
    ]
    fig.legend(handles=handles, loc="center right", fontsize=7)
    return fig


def fig_error_along_flight(
    times: npt.ArrayLike,
    errors: Mapping[str, npt.ArrayLike],
    xlabel: str = "trajectory point",
    ylabel: str = "position error (m)",
) -> Figure:
    """Error against time or point index per method: median over the other axes, 25-75 % band.

    Parameters
    ----------
    times : (P,) float
        x axis (s, or the point index).
    errors : mapping label -> (P, ...) float, m
        Each method's errors per point; the trailing axes (channels, UAVs) are pooled per point. Give at
        most about 5 methods: more overlaid bands stop being legible.
    xlabel, ylabel : str
        Axis labels, with units.
    """
    from matplotlib import colormaps

    x = np.asarray(times, dtype=np.float64)
    fig = _figure(8.0, 3.8)
    ax = fig.subplots()
    cmap = colormaps["tab10"]
    for n, (label, e) in enumerate(errors.items()):
        ee = np.asarray(e, dtype=np.float64).reshape(x.size, -1)
        with np.errstate(all="ignore"):
            ok = np.isfinite(ee).any(axis=1)
            q = np.full((3, x.size), np.nan)
            q[:, ok] = np.nanpercentile(ee[ok], [25, 50, 75], axis=1)
        c = cmap(n % cmap.N)
        ax.fill_between(x, q[0], q[2], color=c, alpha=0.15, linewidth=0)
        ax.plot(
            x,
            q[1],
            "o-",
            markersize=3,
            linewidth=1.2,
            color=c,
            label=f"{label} (median {np.nanmedian(ee):.2f} m)",
        )
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, title="line: median, band: 25-75 %", title_fontsize=7)
    return fig


def fig_small_multiples(
    x: npt.ArrayLike,
    series: Mapping[str, npt.ArrayLike],
    ylabel: str,
    xlabel: str = "trajectory point",
    reference: tuple[str, npt.ArrayLike] | None = None,
    ncols: int = 3,
) -> Figure:
    """One panel per series (shared axes), each with the optional ``reference`` curve in grey.

    Parameters
    ----------
    x : (P,) float
    series : mapping label -> (P,) float
    ylabel, xlabel : str
        Axis labels, with units.
    reference : (label, (P,) float), optional
        Drawn in every panel for comparison (e.g. the true positions' own shape error).
    ncols : int
    """
    from matplotlib.figure import Figure

    labels = list(series)
    ncols = max(1, min(ncols, len(labels)))
    nrows = max(1, int(np.ceil(len(labels) / ncols)))
    height = 2.3 * nrows + 0.6
    fig = Figure(figsize=(3.4 * ncols, height))  # placed by hand: constrained layout is slow on many panels
    axes = fig.subplots(nrows, ncols, squeeze=False, sharex=True, sharey=True)
    fig.subplots_adjust(
        left=0.6 / (3.4 * ncols),
        right=0.99,
        bottom=0.55 / height,
        top=1 - 0.35 / height,
        wspace=0.08,
        hspace=0.4,
    )
    xx = np.asarray(x, dtype=np.float64)
    for idx, ax in enumerate(axes.ravel()):
        if idx >= len(labels):
            ax.set_visible(False)
            continue
        if reference is not None:
            ax.plot(
                xx, np.asarray(reference[1], dtype=np.float64), color="0.6", linewidth=1.2, label=reference[0]
            )
        v = np.asarray(series[labels[idx]], dtype=np.float64)
        ax.plot(xx, v, "o-", markersize=2.5, linewidth=1.1, color="C0", label=labels[idx])
        ax.set_title(f"{labels[idx]} (mean {np.nanmean(v):.2f} m)", fontsize=9)
        ax.grid(alpha=0.3)
        if idx // ncols == nrows - 1 or idx + ncols >= len(labels):
            ax.set_xlabel(xlabel, fontsize=8)
            ax.tick_params(labelbottom=True)
        if idx % ncols == 0:
            ax.set_ylabel(ylabel, fontsize=8)
        if idx == 0 and reference is not None:
            ax.legend(fontsize=7)
    return fig
