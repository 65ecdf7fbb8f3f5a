"""Trajectory, formation-snapshot, error-along-flight and small-multiple figures; report folding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from uwbswarm.analysis import flight_figures as ff
from uwbswarm.analysis.report import FOLD_ROWS, ReportBuilder, Table
from uwbswarm.errors import GeometryError

ANCHORS_M = np.array(
    [[0, 0, 0], [18, 0, 0], [18, 12, 0], [0, 12, 0], [0, 0, 8], [18, 0, 8], [18, 12, 8], [0, 12, 8]], float
)


def _flight(p: int = 12, c: int = 4, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    plan = np.zeros((p, k, 3))
    plan[..., 0] = np.linspace(1, 16, p)[:, None]
    plan[..., 1] = 3 + np.arange(k)
    plan[..., 2] = 4.0
    fixes = plan[:, None] + rng.normal(0, 0.3, (p, c, k, 3))
    return plan, fixes


def test_side_axis_follows_the_longer_horizontal_extent() -> None:
    plan, _ = _flight()
    assert ff.side_axis(plan) == 0
    assert ff.side_axis(plan[..., [1, 0, 2]]) == 1


def test_snapshot_points_include_both_ends() -> None:
    assert ff.snapshot_points(30, 4) == [0, 10, 19, 29]
    assert ff.snapshot_points(2, 4) == [0, 1]
    assert ff.snapshot_points(0) == []


def test_trajectory_figure_has_a_top_and_a_side_view_with_labelled_axes() -> None:
    plan, fixes = _flight()
    track = fixes.mean(axis=1)
    fixes[0, 0, 0] = [100.0, 100.0, 100.0]  # an outlier far outside the scene
    fig = ff.fig_flight_trajectories(ANCHORS_M, plan, fixes={"robust": fixes}, tracks={"smoother": track})
    top, side = fig.axes[:2]
    assert (top.get_xlabel(), top.get_ylabel()) == ("x (m)", "y (m)")
    assert (side.get_xlabel(), side.get_ylabel()) == ("x (m)", "z (m)")
    # The view keeps the scene: the outlier does not stretch it, and the legend counts it.
    assert top.get_xlim()[1] < 30 and side.get_ylim()[1] < 30
    labels = [t.get_text() for t in side.get_legend().get_texts()]
    assert "UAV 1" in labels and "UAV 5" in labels and "robust (1 outside the view)" in labels


def test_trajectory_figure_refuses_estimates_of_another_cluster() -> None:
    plan, fixes = _flight(k=5)
    with pytest.raises(GeometryError, match="K = 5"):
        ff.fig_flight_trajectories(ANCHORS_M, plan, fixes={"robust": fixes[:, :, :3]})


def test_snapshots_share_one_scale_per_row() -> None:
    plan, fixes = _flight()
    fig = ff.fig_formation_snapshots(plan, fixes, [0, 5, 11], "robust")
    axes = fig.axes[:6]
    spans = [ax.get_xlim()[1] - ax.get_xlim()[0] for ax in axes]
    assert spans[0] == pytest.approx(spans[1]) == pytest.approx(spans[2])
    assert spans[3] == pytest.approx(spans[4]) == pytest.approx(spans[5])
    assert axes[0].get_title() == "point 1" and axes[2].get_title() == "point 12"


def test_error_along_flight_and_small_multiples_label_their_axes() -> None:
    t = np.arange(1.0, 13.0)
    e = np.abs(np.random.default_rng(0).normal(0, 0.2, (12, 4, 5)))
    fig = ff.fig_error_along_flight(t, {"a": e, "b": 2 * e})
    ax = fig.axes[0]
    assert ax.get_xlabel() == "trajectory point" and "(m)" in ax.get_ylabel()
    assert len(ax.get_legend().get_texts()) == 2
    fig = ff.fig_small_multiples(t, {f"m{i}": e[:, 0, 0] for i in range(7)}, "shape error (m)", ncols=3)
    visible = [a for a in fig.axes if a.get_visible()]
    assert len(visible) == 7 and visible[0].get_ylabel() == "shape error (m)"


def test_long_tables_fold_and_short_ones_do_not(tmp_path: Path) -> None:
    rb = ReportBuilder(tmp_path, "t")
    sec = rb.section("s")
    rb.add_table(sec, Table(("a",), tuple((i,) for i in range(FOLD_ROWS + 1)), title="long"))
    rb.add_table(sec, Table(("a",), ((1,),), title="short"))
    rb.add_table(sec, Table(("a",), ((1,),), title="asked"), fold=True)
    rb.add_list_top("Best where", ["straight: smoother"])
    paths = rb.write()
    page = paths.index.read_text()
    assert f"<details><summary>long ({FOLD_ROWS + 1} rows)</summary>" in page
    assert "<details><summary>asked (1 rows)</summary>" in page
    assert "<details><summary>short" not in page and "<caption>short</caption>" in page
    assert page.index("Best where") < page.index("<h2 id='s1'>")
    import json

    doc = json.loads(paths.summary_json.read_text())
    assert [t["title"] for t in doc["sections"][0]["tables"]] == ["long", "short", "asked"]
