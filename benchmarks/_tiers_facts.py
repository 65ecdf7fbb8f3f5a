"""What a positioning engineer needs to know about the TIERS tables, measured from them (used by tiers.py).

Every function takes the tidy tables of :mod:`tiers` as DataFrames (``t`` in seconds, positions and ranges
in metres) and returns a DataFrame with one row per link, topic or tag; the two ``*_report`` functions turn
them into the lines ``tiers.py`` prints. Nothing here reads a bag or prints.

- Link timing: rate = (n - 1) / span; the jitter is the standard deviation of the intervals between a
  link's successive measurements.
- Bias: the mocap tag position is interpolated linearly to each range's receive time (ranges outside the
  mocap span are dropped); the residual is range minus the distance to the anchor; the bias is its median
  and the noise the robust standard deviation (1.4826 x median absolute deviation) about that median. The
  ranges are quantised in steps of 18.76 mm, so a robust std of 0.028 m (one step) is the floor; the plain
  std is given beside it.
- Baseline: every ``step_s`` the latest range of each anchor, if at most ``max_age_s`` old, feeds one
  ``scipy.optimize.least_squares`` fix started 1 m above the anchors' centroid: with the 4 responders
  coplanar the solution below their plane is a mirror, and the start picks the one the tags fly in.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

__all__ = [
    "case2_report",
    "case4_report",
    "fix_errors",
    "inter_bias",
    "interpolate_truth",
    "link_bias",
    "link_rates",
    "naive_fixes",
    "quantisation_step",
    "stamp_offsets",
]

#: Median absolute deviation to standard deviation for Gaussian data.
MAD_TO_STD = 1.4826
#: Height of the baseline's start above the anchors' centroid (m): the tags fly about 1 m above them.
START_HEIGHT_M = 1.0


def _robust_std(x: np.ndarray) -> float:
    return float(MAD_TO_STD * np.median(np.abs(x - np.median(x))))


def quantisation_step(values: pd.Series) -> float:
    """Smallest difference between distinct range values (m): the ranging quantum when it is visible."""
    return float(np.diff(np.unique(values.to_numpy())).min())


def link_rates(table: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """Per-link timing of a range table.

    Parameters
    ----------
    table : pandas.DataFrame
        A range table with ``t`` (s) and the link columns ``keys``.
    keys : list of str
        ``["tag_id", "anchor_id"]`` or ``["node_a", "node_b"]``.

    Returns
    -------
    pandas.DataFrame
        ``keys, n, span_s, rate_hz, dt_median_ms, jitter_ms, dt_min_ms, dt_max_ms``.
    """
    rows = []
    for key, link in table.groupby(keys, sort=True):
        t = np.sort(link["t"].to_numpy())
        dt = np.diff(t) * 1e3
        span = float(t[-1] - t[0])
        rate = (len(t) - 1) / span if span > 0 else float("nan")
        stats = (np.median(dt), dt.std(), dt.min(), dt.max()) if len(dt) else (np.nan,) * 4
        rows.append((*key, len(t), span, rate, *stats))
    columns = [*keys, "n", "span_s", "rate_hz", "dt_median_ms", "jitter_ms", "dt_min_ms", "dt_max_ms"]
    return pd.DataFrame(rows, columns=columns)


def interpolate_truth(truth: pd.DataFrame, tag_id: int, t: np.ndarray) -> np.ndarray:
    """Mocap position of ``tag_id`` at times ``t`` (N,) (s), linear, NaN outside the mocap span: (N, 3) m."""
    body = truth[truth["tag_id"] == tag_id].sort_values("t")
    tb = body["t"].to_numpy()
    out = np.column_stack([np.interp(t, tb, body[c].to_numpy()) for c in ("x", "y", "z")])
    out[(t < tb[0]) | (t > tb[-1])] = np.nan
    return out


def link_bias(ranges: pd.DataFrame, truth: pd.DataFrame, anchors: pd.DataFrame) -> pd.DataFrame:
    """Per-link range bias against mocap and the robust noise about it (case 2).

    Returns
    -------
    pandas.DataFrame
        ``tag_id, anchor_id, n, bias_m, robust_std_m, std_m`` (m); ``n`` counts ranges inside the mocap
        span.
    """
    where = anchors.set_index("anchor_id")[["x", "y", "z"]]
    rows = []
    for (tag, anchor), link in ranges.groupby(["tag_id", "anchor_id"], sort=True):
        p = interpolate_truth(truth, int(tag), link["t"].to_numpy())
        residual = link["range_m"].to_numpy() - np.linalg.norm(p - where.loc[anchor].to_numpy(), axis=1)
        residual = residual[np.isfinite(residual)]
        bias = float(np.median(residual))
        rows.append((tag, anchor, len(residual), bias, _robust_std(residual), float(residual.std())))
    return pd.DataFrame(rows, columns=["tag_id", "anchor_id", "n", "bias_m", "robust_std_m", "std_m"])


def inter_bias(inter: pd.DataFrame, nodes_mean: pd.DataFrame) -> pd.DataFrame:
    """Per-link bias of the inter-node ranges against the distance of the mean mocap positions (case 4).

    Links to a node without a mean position (node 8) are left out.

    Returns
    -------
    pandas.DataFrame
        ``node_a, node_b, n, true_m, bias_m, robust_std_m, std_m`` (m).
    """
    where = nodes_mean.set_index("anchor_id")[["x", "y", "z"]]
    rows = []
    for (a, b), link in inter.groupby(["node_a", "node_b"], sort=True):
        if a not in where.index or b not in where.index:
            continue
        true = float(np.linalg.norm(where.loc[a].to_numpy() - where.loc[b].to_numpy()))
        residual = link["range_m"].to_numpy() - true
        bias = float(np.median(residual))
        rows.append((a, b, len(link), true, bias, _robust_std(residual), float(residual.std())))
    return pd.DataFrame(rows, columns=["node_a", "node_b", "n", "true_m", "bias_m", "robust_std_m", "std_m"])


def stamp_offsets(ranges: pd.DataFrame, poses: pd.DataFrame) -> pd.DataFrame:
    """Header stamp minus receive time per topic, from :class:`tiers.BagContents` tables.

    Returns
    -------
    pandas.DataFrame
        ``kind`` (uwb, vrpn, platform), ``topic, n, all_zero`` (stamp 0 on every message),
        ``median_s, spread_s`` (max minus min of the offset, s).
    """
    frames = []
    r = ranges.assign(
        kind="uwb", topic="/uwb/tof/n_" + ranges["src"].astype(str) + "/n_" + ranges["dst"].astype(str)
    )
    frames.append(r[["kind", "topic", "t_ns", "stamp_ns"]])
    platform = poses["body"].str.startswith("platform_")
    p = poses.assign(
        kind=np.where(platform, "platform", "vrpn"),
        topic=np.where(platform, "/" + poses["body"], "/vrpn_client_node/" + poses["body"] + "/pose"),
    )
    frames.append(p[["kind", "topic", "t_ns", "stamp_ns"]])
    rows = []
    for (kind, topic), g in pd.concat(frames).groupby(["kind", "topic"], sort=True):
        offset = (g["stamp_ns"].to_numpy() - g["t_ns"].to_numpy()) * 1e-9
        rows.append(
            (kind, topic, len(g), bool((g["stamp_ns"] == 0).all()), np.median(offset), np.ptp(offset))
        )
    return pd.DataFrame(rows, columns=["kind", "topic", "n", "all_zero", "median_s", "spread_s"])


def naive_fixes(
    ranges: pd.DataFrame,
    anchors: pd.DataFrame,
    step_s: float = 0.1,
    max_age_s: float = 0.1,
    bias: pd.DataFrame | None = None,
    min_ranges: int = 3,
) -> pd.DataFrame:
    """Per-fix least-squares positions on a fixed time grid from the latest range of each anchor.

    Cost per fix: sum over anchors m of (|p - a_m| - r_m + b_m)^2, b_m the link's bias (0 unless ``bias``).

    Parameters
    ----------
    ranges, anchors : pandas.DataFrame
        Case 2 ``ranges`` (``t`` s, ``range_m`` m) and ``anchors`` (m) tables.
    step_s, max_age_s : float
        Grid step and the oldest range a fix may use (s).
    bias : pandas.DataFrame, optional
        ``tag_id, anchor_id, bias_m`` to subtract (e.g. from :func:`link_bias`: in-sample, optimistic).
    min_ranges : int
        Fewest anchors a fix needs.

    Returns
    -------
    pandas.DataFrame
        ``t, tag_id, x, y, z, n_ranges``; one row per grid time with at least ``min_ranges`` ranges.
    """
    from scipy.optimize import least_squares  # here: importing the tables must not pay for scipy

    where = anchors.set_index("anchor_id")[["x", "y", "z"]]
    start = where.to_numpy().mean(axis=0) + np.array([0.0, 0.0, START_HEIGHT_M])
    offsets = {} if bias is None else {(r.tag_id, r.anchor_id): r.bias_m for r in bias.itertuples()}
    grid = np.arange(ranges["t"].min() + step_s, ranges["t"].max() + 1e-9, step_s)
    rows = []
    for tag, own in ranges.groupby("tag_id", sort=True):
        links = [
            (where.loc[a].to_numpy(), g.sort_values("t"), offsets.get((tag, a), 0.0))
            for a, g in own.groupby("anchor_id")
        ]
        for tk in grid:
            pos, rng = [], []
            for a_pos, g, b in links:
                k = int(np.searchsorted(g["t"].to_numpy(), tk, side="right")) - 1
                if k >= 0 and tk - g["t"].iat[k] <= max_age_s:
                    pos.append(a_pos)
                    rng.append(g["range_m"].iat[k] - b)
            if len(rng) < min_ranges:
                continue
            a_arr, r_arr = np.array(pos), np.array(rng)
            fit = least_squares(lambda p, a=a_arr, r=r_arr: np.linalg.norm(p - a, axis=1) - r, start)
            rows.append((tk, tag, *fit.x, len(rng)))
    return pd.DataFrame(rows, columns=["t", "tag_id", "x", "y", "z", "n_ranges"])


def fix_errors(fixes: pd.DataFrame, truth: pd.DataFrame) -> pd.DataFrame:
    """2-D and 3-D RMSE per tag of fixes against the mocap interpolated to the fix times.

    Returns
    -------
    pandas.DataFrame
        ``tag_id, n, rmse_2d_m, rmse_3d_m, mean_dz_m`` (m; ``mean_dz_m`` is fix minus mocap height).
    """
    rows = []
    for tag, f in fixes.groupby("tag_id", sort=True):
        err = f[["x", "y", "z"]].to_numpy() - interpolate_truth(truth, int(tag), f["t"].to_numpy())
        err = err[np.isfinite(err).all(axis=1)]
        rows.append(
            (
                tag,
                len(err),
                float(np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1)))),
                float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
                float(err[:, 2].mean()),
            )
        )
    return pd.DataFrame(rows, columns=["tag_id", "n", "rmse_2d_m", "rmse_3d_m", "mean_dz_m"])


def case2_report(paths: dict[str, Path]) -> list[str]:
    """Lines on case 2: mocap span, quantum, per-link timing, bias and noise, the baseline's RMSE per tag."""
    out: list[str] = []
    anchors, ranges, truth = (pd.read_csv(paths[k]) for k in ("anchors", "ranges", "truth"))
    rates = link_rates(ranges, ["tag_id", "anchor_id"])
    bias = link_bias(ranges, truth, anchors)
    links = rates.merge(bias, on=["tag_id", "anchor_id"], suffixes=("", "_in_mocap"))
    out.append(f"  mocap: {len(truth)} poses, {truth['t'].min():.3f} .. {truth['t'].max():.3f} s")
    out.append(f"  ranges quantised in steps of {quantisation_step(ranges['range_m']) * 1e3:.2f} mm")
    out.append("  tag anchor     n  rate_Hz  dt_med/jitter/max_ms  bias_m  robust_std_m  std_m")
    for r in links.itertuples():
        out.append(
            f"  {r.tag_id:3d} {r.anchor_id:6d} {r.n:5d} {r.rate_hz:8.1f}  {r.dt_median_ms:6.1f}"
            f" {r.jitter_ms:5.1f} {r.dt_max_ms:6.1f}     {r.bias_m:+.3f}  {r.robust_std_m:.3f}"
            f"         {r.std_m:.3f}"
        )
    out.append(
        "  baseline: least_squares every 0.1 s from the latest range per anchor (<= 0.1 s old,"
        f" >= 3 anchors), start {START_HEIGHT_M:.0f} m above the anchors"
    )
    for label, b in (("raw ranges", None), ("per-link bias removed (in-sample)", bias)):
        fixes = naive_fixes(ranges, anchors, bias=b)
        for e in fix_errors(fixes, truth).itertuples():
            short = int((fixes.loc[fixes["tag_id"] == e.tag_id, "n_ranges"] < len(anchors)).sum())
            out.append(
                f"    {label:34s} tag {e.tag_id}: {e.n} fixes ({short} with 3 anchors), RMSE 2-D"
                f" {e.rmse_2d_m:.3f} m, 3-D {e.rmse_3d_m:.3f} m, mean dz {e.mean_dz_m:+.3f} m"
            )
    return out


def case4_report(paths: dict[str, Path]) -> list[str]:
    """Lines on case 4: link rates and doublets, stillness, bias and noise against mean mocap distances."""
    out: list[str] = []
    inter, truth, means = (pd.read_csv(paths[k]) for k in ("inter", "truth", "nodes_mean"))
    rates = link_rates(inter, ["node_a", "node_b"])
    out.append(f"  mocap: {len(truth)} poses of nodes 1-7 (node 8 rides on turtlebot 5: no truth)")
    out.append(
        f"  {len(rates)} links: rate {rates['rate_hz'].min():.2f} .. {rates['rate_hz'].max():.2f} Hz"
        f" (median {rates['rate_hz'].median():.2f}), jitter {rates['jitter_ms'].min():.1f} .."
        f" {rates['jitter_ms'].max():.1f} ms, largest gap {rates['dt_max_ms'].max():.0f} ms"
    )
    fast = rates[rates["rate_hz"] > 1.5 * rates["rate_hz"].median()]
    out.append("  links at twice the rate: " + ", ".join(f"{r.node_a}-{r.node_b}" for r in fast.itertuples()))
    for r in rates[rates["dt_min_ms"] < 10].itertuples():
        out.append(f"  link {r.node_a}-{r.node_b}: two measurements {r.dt_min_ms:.1f} ms apart (both kept)")
    motion = truth.groupby("tag_id")[["x", "y", "z"]].std().to_numpy().max()
    b = inter_bias(inter, means)
    out.append(
        f"  static: largest mocap std {motion * 1e3:.2f} mm; {len(b)} links among nodes 1-7: bias"
        f" {b['bias_m'].min():+.3f} .. {b['bias_m'].max():+.3f} m (median {b['bias_m'].median():+.3f}),"
        f" std {b['std_m'].min():.3f} .. {b['std_m'].max():.3f} m (median {b['std_m'].median():.3f})"
    )
    w = b.loc[b["std_m"].idxmax()]
    g = inter.loc[(inter["node_a"] == w["node_a"]) & (inter["node_b"] == w["node_b"]), "range_m"]
    q = np.percentile(g, [10, 50, 90])
    out.append(
        f"  noisiest link {w['node_a']:.0f}-{w['node_b']:.0f}: mocap {w['true_m']:.2f} m, ranges 10/50/90 %"
        f" {q[0]:.2f} / {q[1]:.2f} / {q[2]:.2f} m (multimodal)"
    )
    r58 = inter.loc[(inter["node_a"] == 5) & (inter["node_b"] == 8), "range_m"]
    out.append(f"  link 5-8 median range {r58.median():.2f} m (node 8 beside node 5 on turtlebot 5)")
    return out
