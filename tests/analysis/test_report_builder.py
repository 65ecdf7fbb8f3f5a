"""The static HTML report builder and the figure helpers."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.analysis import figures
from uwbswarm.analysis.report import ReportBuilder, Table, format_value, to_jsonable
from uwbswarm.errors import ConfigError


def test_table_text_html_and_records() -> None:
    t = Table(("method", "mean (m)"), (("a<b", 1.23456), ("c", float("nan"))), title="T", digits=2)
    text = t.to_text()
    assert text.splitlines()[0] == "T" and "1.23" in text and "–" in text
    html = t.to_html()
    assert "a&lt;b" in html and "<caption>T</caption>" in html
    assert t.as_records() == [{"method": "a<b", "mean (m)": 1.23456}, {"method": "c", "mean (m)": None}]


def test_table_rejects_ragged_rows() -> None:
    with pytest.raises(ConfigError, match="row 1 has 1 cells; expected 2"):
        Table(("a", "b"), ((1, 2), (3,)))


def test_format_and_jsonable() -> None:
    assert format_value(0.5, 2) == "0.50" and format_value(True) == "True" and format_value(3) == "3"
    doc = to_jsonable({"x": np.float64("nan"), "y": (np.int64(2), np.array([1.0, math.inf]))})
    assert doc == {"x": None, "y": [2, [1.0, None]]}


def test_builder_writes_folder(tmp_path: Path) -> None:
    rb = ReportBuilder(tmp_path / "r", title="Test <report>")
    rb.set_summary(Table(("k", "v"), (("a", 1.0),)))
    sec = rb.section("Errors", "intro")
    fig = figures.fig_error_cdf({"m": np.array([0.1, 0.2, 0.3])})
    p1 = rb.add_figure(sec, fig, "cdf", caption="data: unit test, seed 0")
    p2 = rb.add_figure(sec, figures.fig_error_cdf({"m": np.array([0.5])}), "cdf", caption="second")
    rb.add_table(sec, Table(("a",), ((1,),)))
    paths = rb.write(summary={"value": float("nan")}, meta={"seed": 0})
    assert p1.name == "cdf.png" and p2.name == "cdf_2.png"  # names never collide
    html = paths.index.read_text()
    assert "Test &lt;report&gt;" in html and "src='cdf.png'" in html and "data: unit test, seed 0" in html
    assert html.index("id='summary'") < html.index("id='s1'")
    doc = json.loads(paths.summary_json.read_text())
    assert doc["results"] == {"value": None} and doc["summary"] == [{"k": "a", "v": 1.0}]
    assert all(p.stat().st_size > 1000 for p in paths.figures)


def test_builder_bad_format_and_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="expected 'png' or 'svg'"):
        ReportBuilder(tmp_path, "t", image_format="jpg")
    blocker = tmp_path / "f"
    blocker.write_text("x")
    with pytest.raises(ConfigError, match="cannot create the report folder"):
        ReportBuilder(blocker / "sub", "t")


def test_shared_bins_respect_resolution() -> None:
    rng = np.random.default_rng(0)
    v = np.round(rng.normal(0.1, 0.05, 2000), 2)  # 1 cm quantised
    edges = figures.shared_bins([v], resolution=0.01)
    width = np.diff(edges)
    np.testing.assert_allclose(width, width[0])
    assert abs(width[0] / 0.01 - round(width[0] / 0.01)) < 1e-9  # whole multiples of the resolution
    frac = (edges / 0.01) % 1.0
    np.testing.assert_allclose(np.minimum(frac, 1 - frac), 0.5, atol=1e-6)  # edges between values
    assert 15 <= len(edges) - 1 <= 80


def test_shared_bins_degenerate_inputs() -> None:
    assert len(figures.shared_bins([np.array([np.nan])])) == 16
    e = figures.shared_bins([np.full(10, 2.0)])
    assert e[0] < 2.0 < e[-1]


def test_range_error_grid_has_labelled_axes() -> None:
    df = pd.DataFrame(
        {
            "environment": ["out"] * 4 + ["in"] * 4,
            "condition": ["LOS", "NLOS"] * 4,
            "channel": [2, 2, 3, 3] * 2,
            "error_m": np.linspace(-0.1, 0.5, 8),
            "true_m": [3.0, 3.0, 6.0, 6.0] * 2,
        }
    )
    fig = figures.fig_range_error_grid(df)
    axes = fig.axes
    assert len(axes) == 4
    assert all("(m)" in ax.get_xlabel() for ax in axes) and all(ax.get_legend() is not None for ax in axes)
    fig2 = figures.fig_range_error_vs_distance(df)
    assert fig2.axes[0].get_xlabel() == "true distance (m)"
