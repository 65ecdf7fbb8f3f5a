"""Quick-look plots of any run: ``uwbswarm evaluate --plot`` and ``uwbswarm solve --plot``.

:func:`fig_evaluation` draws one or more evaluated estimate files against their truth in one figure, the way
``evo_res`` compares runs: the trajectories (top view, estimate against truth), the error against time and
its CDF, one curve per file (one per tag when a single file is given). :func:`fig_estimates` draws an
estimate table alone (no truth): top and side view per tag with the anchors, and the reported horizontal
sigma against time. :func:`save_plot` writes a figure as an image (``.png``, ``.svg``, ``.pdf``) or as one
self-contained ``.html`` page (the image embedded, with a caption and the figures' numbers), which opens
from disk.

matplotlib is imported inside the functions; figures are built without pyplot.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from uwbswarm.analysis.metrics import ecdf
from uwbswarm.errors import ConfigError

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from uwbswarm.analysis.evaluate import Evaluation

__all__ = ["PLOT_SUFFIXES", "check_plot_path", "fig_estimates", "fig_evaluation", "save_plot"]

#: File suffixes ``--plot`` accepts.
PLOT_SUFFIXES = (".png", ".svg", ".pdf", ".html")


def check_plot_path(path: str | Path) -> Path:
    """The plot path, checked before any work: a known suffix, not a folder, and a parent folder that is
    there or can be made (:func:`save_plot` makes it, as every other output's writer does).

    Raises
    ------
    ConfigError
        Another suffix, a folder, or a parent that is a file or cannot be written.
    """
    p = Path(path)
    if p.is_dir():
        raise ConfigError(
            f"--plot {p}: is a folder; expected a file name ending in {', '.join(PLOT_SUFFIXES)}"
        )
    if p.suffix.lower() not in PLOT_SUFFIXES:
        raise ConfigError(f"--plot {p}: suffix {p.suffix!r}; expected one of {', '.join(PLOT_SUFFIXES)}")
    from uwbswarm.io.outputs import check_parent

    try:
        check_parent(p)
    except ConfigError as err:
        raise ConfigError(f"--plot {err}") from None
    return p


def _colors(n: int) -> list[Any]:
    from matplotlib import colormaps

    cmap = colormaps["tab10"] if n <= 10 else colormaps["tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def _time_origin(frame: pd.DataFrame, column: str) -> float:
    """What the time axis counts from: the first ``t`` (Unix-epoch times would print as an offset of
    1.7e9 above the axis), or 0 for epochs."""
    return float(frame[column].min()) if column == "t" and len(frame) else 0.0


def _time_label(column: str, origin: float = 0.0) -> str:
    if column != "t":
        return "epoch"
    return f"time since t = {origin:.3f} s (s)" if origin else "time (s)"


def _track_keys(frame: pd.DataFrame) -> list[str]:
    """Columns that split rows into one track each: the tag and, when present, the channel and method."""
    return ["tag_id", *(c for c in ("channel", "method", "run") if c in frame.columns)]


def _series(runs: Sequence[tuple[str, Evaluation]]) -> list[tuple[str, pd.DataFrame]]:
    """Curves to draw: one per file, or one per tag of a single file."""
    if len(runs) == 1:
        label, ev = runs[0]
        s = ev.samples
        if s["tag_id"].nunique() > 1:
            return [(f"tag {int(t)}", part) for t, part in s.groupby("tag_id", sort=True)]
        return [(label, s)]
    return [(label, ev.samples) for label, ev in runs]


def fig_evaluation(runs: Sequence[tuple[str, Evaluation]], metric: str = "3d") -> Figure:
    """Trajectories, error against time and error CDF of evaluated runs.

    Parameters
    ----------
    runs : sequence of (label, Evaluation)
        One per estimate file (:func:`uwbswarm.analysis.evaluate.evaluate_fixes` results).
    metric : {"3d", "xy", "z", "authors"}
        The error drawn against time and in the CDF (``err_<metric>`` of the samples, m).
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    if not runs:
        raise ConfigError("no evaluated runs to plot")
    col = f"err_{metric}"
    tcol = runs[0][1].time_column
    series = _series(runs)
    colors = _colors(len(series))
    fig = Figure(figsize=(13.0, 4.6), layout="constrained")
    ax_xy, ax_t, ax_cdf = fig.subplots(1, 3, width_ratios=(1.0, 1.3, 1.0))
    truth = runs[0][1].samples
    t0 = _time_origin(truth, tcol)
    for _, part in truth.groupby("tag_id", sort=True):
        part = part.sort_values(tcol)
        ax_xy.plot(part["tx"], part["ty"], "-", color="k", linewidth=1.6, alpha=0.7)
    for color, (label, s) in zip(colors, series, strict=True):
        for _, part in s.groupby(_track_keys(s), sort=True):
            part = part.sort_values(tcol)
            ax_xy.plot(part["x"], part["y"], "-", color=color, linewidth=0.9, alpha=0.85)
        # The error per time, the mean over the tags when one curve holds several.
        per_t = s.groupby(tcol, sort=True)[col].mean()
        ax_t.plot(
            per_t.index.to_numpy(np.float64) - t0, per_t.to_numpy(np.float64), color=color, linewidth=0.9
        )
        x, p = ecdf(s[col].to_numpy(np.float64))
        if x.size:
            ax_cdf.step(x, p, where="post", color=color, label=f"{label} (median {np.median(x):.3f} m)")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    ax_xy.set_title("trajectories, top view")
    ax_xy.legend(
        handles=[
            Line2D([], [], color="k", linewidth=1.6, label="truth"),
            *[Line2D([], [], color=c, label=lab) for c, (lab, _) in zip(colors, series, strict=True)],
        ],
        fontsize=7,
    )
    ax_t.set_xlabel(_time_label(tcol, t0))
    ax_t.set_ylabel(f"{metric} error (m)")
    ax_t.set_ylim(bottom=0)
    ax_t.set_title("error against time" + (" (mean over the tags)" if len(runs) > 1 else ""))
    ax_cdf.set_xlabel(f"{metric} error (m)")
    ax_cdf.set_ylabel("fraction of fixes <= error")
    ax_cdf.set_ylim(0, 1.01)
    ax_cdf.set_xlim(left=0)
    ax_cdf.set_title("CDF")
    ax_cdf.legend(fontsize=7, loc="lower right")
    for ax in (ax_xy, ax_t, ax_cdf):
        ax.grid(alpha=0.3)
    return fig


def _anchor_marks(ax: Axes, anchors: Any, i: int, j: int) -> None:
    if anchors is None:
        return
    a = np.asarray(anchors, dtype=np.float64)
    ax.scatter(a[:, i], a[:, j], marker="^", s=50, color="k", zorder=5, label="anchors")


def fig_estimates(table: pd.DataFrame, anchors: Any = None, title: str = "") -> Figure:
    """An estimate table alone: top and side view per tag (with the anchors) and horizontal sigma in time.

    Parameters
    ----------
    table : DataFrame
        The estimate table (``t`` or ``epoch``, ``tag_id``, ``x, y, z`` in m; ``sigma_x``, ``sigma_y`` when
        given).
    anchors : (M, 3) float, m, optional
    title : str
    """
    from matplotlib.figure import Figure

    tcol = "t" if "t" in table.columns else "epoch"
    tags = sorted(table["tag_id"].unique())
    colors = _colors(len(tags))
    fig = Figure(figsize=(13.0, 4.6), layout="constrained")
    ax_xy, ax_xz, ax_s = fig.subplots(1, 3)
    _anchor_marks(ax_xy, anchors, 0, 1)
    _anchor_marks(ax_xz, anchors, 0, 2)
    has_sigma = {"sigma_x", "sigma_y"} <= set(table.columns)
    t0 = _time_origin(table, tcol)
    for color, tag in zip(colors, tags, strict=True):
        rows = table[table["tag_id"] == tag]
        for n, (_, part) in enumerate(rows.groupby(_track_keys(rows), sort=True)):
            part = part.sort_values(tcol)
            label = f"tag {int(tag)}" if n == 0 else None
            ax_xy.plot(part["x"], part["y"], ".-", color=color, markersize=2, linewidth=0.8, label=label)
            ax_xz.plot(part["x"], part["z"], ".-", color=color, markersize=2, linewidth=0.8, label=label)
            if has_sigma:
                sh = np.hypot(part["sigma_x"].to_numpy(np.float64), part["sigma_y"].to_numpy(np.float64))
                ax_s.plot(part[tcol].to_numpy(np.float64) - t0, sh, color=color, linewidth=0.9, label=label)
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x (m)")
    ax_xy.set_ylabel("y (m)")
    ax_xy.set_title("top view")
    ax_xz.set_xlabel("x (m)")
    ax_xz.set_ylabel("z (m)")
    ax_xz.set_title("side view")
    ax_xy.legend(fontsize=7)
    ax_s.set_xlabel(_time_label(tcol, t0))
    ax_s.set_ylabel("reported horizontal sigma sqrt(sx² + sy²) (m)")
    if has_sigma:
        sh = np.hypot(table["sigma_x"].to_numpy(np.float64), table["sigma_y"].to_numpy(np.float64))
        sh = sh[np.isfinite(sh) & (sh > 0)]
        if len(sh) and sh.max() > 100.0 * np.median(sh):
            ax_s.set_yscale("log")  # one barely observed row (sigmas of metres to km) hides the rest
    ax_s.set_title("reported uncertainty" if has_sigma else "no sigma_x, sigma_y columns")
    for ax in (ax_xy, ax_xz, ax_s):
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def save_plot(fig: Figure, path: str | Path, title: str, caption: str, table: str = "") -> Path:
    """Write ``fig`` as an image, or as one self-contained HTML page for a ``.html`` path.

    Parameters
    ----------
    fig : Figure
    path : path
        ``.png``, ``.svg``, ``.pdf`` or ``.html`` (see :data:`PLOT_SUFFIXES`).
    title, caption : str
        The HTML page's heading and the figure's caption (what data it shows).
    table : str
        Preformatted text shown under the figure in the HTML page (e.g. the metric table).
    """
    p = check_plot_path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        if p.suffix.lower() != ".html":
            fig.savefig(p, dpi=110)
            return p
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        img = base64.b64encode(buf.getvalue()).decode("ascii")
        pre = f"<pre>{html.escape(table)}</pre>" if table else ""
        p.write_text(
            "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
            f"<title>{html.escape(title)}</title><style>body{{font-family:system-ui,sans-serif;"
            "max-width:1500px;margin:1.5em auto;padding:0 1em;color:#222}img{max-width:100%}"
            "figcaption{font-size:.9em;color:#444}pre{font-size:.85em;overflow-x:auto}</style></head><body>"
            f"<h1>{html.escape(title)}</h1><figure><img src='data:image/png;base64,{img}' "
            f"alt='{html.escape(title)}'><figcaption>{html.escape(caption)}</figcaption></figure>{pre}"
            "</body></html>",
            encoding="utf-8",
        )
    except OSError as err:
        raise ConfigError(f"cannot write the plot {p}: {err.strerror or err}") from err
    return p
