"""``uwbswarm demo --quick``: the whole chain end to end in reduced size; the report's files exist."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from uwbswarm.cli.main import main

#: Figures every demo report must contain (one per section family).
EXPECTED_FIGURES = (
    "range_error_hist.png",
    "range_error_vs_distance.png",
    "cdf_straight.png",
    "hist_straight.png",
    "crlb_circle.png",
    "xy_z_circle.png",
    "formations_anchor-ref.png",
    "seed001_fig3_squares.png",
    "seed001_fig4_vertical.png",
    "seed001_fig5_trajectory.png",
    "seed001_fig6_errors.png",
)

#: Per-flight figures that come first in each flight's section, in this order.
FLIGHT_FIGURES = ("trajectory", "formation_snapshots", "error_along", "cdf")


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, object]]:
    out = tmp_path_factory.mktemp("demo") / "report"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "uwbswarm.cli.main",
            "-q",
            "demo",
            "--quick",
            "-o",
            str(out),
            "--format",
            "json",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    return out, json.loads(proc.stdout)


def test_demo_report_files_exist_and_are_not_empty(quick_demo: tuple[Path, dict[str, object]]) -> None:
    out, doc = quick_demo
    assert Path(str(doc["report"])) == out / "index.html"
    html = (out / "index.html").read_text()
    assert len(html) > 5000
    assert html.index("<h2 id='summary'>") < html.index("<h2 id='s1'>")  # summary table first
    for name in EXPECTED_FIGURES:
        assert (out / name).stat().st_size > 5000, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["summary"], "empty summary table"
    assert "zhang" in summary["results"] and "seed001" in summary["results"]


def test_demo_summary_figures(quick_demo: tuple[Path, dict[str, object]]) -> None:
    _, doc = quick_demo
    rows = {r["stage"]: r for r in doc["summary"]}  # type: ignore[attr-defined]
    assert "yes" in rows["device round trip"]["what ran"]
    assert " 0 mismatches" in rows["synthetic Zhang Data_set"]["key figures"]
    assert "Environment0 straight" in rows and "Environment1 circle" in rows
    # The robust figure on raw ranges is shown next to the one after the static tests' bias compensation.
    assert "m on preprocessed ranges)" in rows["Environment1 circle"]["key figures"]
    timings = doc["timings_s"]
    assert set(timings) >= {"device", "zhang analysis", "seed 001", "report"}  # type: ignore[arg-type]


def test_demo_every_method_ran(quick_demo: tuple[Path, dict[str, object]]) -> None:
    out, _ = quick_demo
    results = json.loads((out / "summary.json").read_text())["results"]["zhang"]["flights"]
    for name in ("Flying_straight", "Flying_circle"):
        got = set(results[name])
        methods = {"anchor-ref", "wls", "closed-form", "gn", "robust", "coop", "ekf", "smoother", "flight"}
        assert got >= methods | {"preprocessed", "formation"}, got
        # every method gave a finite error on simulated data
        assert all(results[name][m]["authors"]["mean"] is not None for m in methods)
        assert results[name]["formation"]["true positions held"]["shape_error_m"] is not None


def test_demo_each_flight_has_its_trajectory_figures_first(
    quick_demo: tuple[Path, dict[str, object]],
) -> None:
    out, _ = quick_demo
    html = (out / "index.html").read_text()
    doc = json.loads((out / "summary.json").read_text())
    flights = [s for s in doc["sections"] if s["title"].startswith("Flight: ")]
    assert [s["title"].split(", ")[-1] for s in flights] == ["straight", "circle"]
    for sec in flights:
        label = sec["title"].split(", ")[-1]
        names = [f"{kind}_{label}.png" for kind in FLIGHT_FIGURES]
        assert sec["figures"][: len(names)] == names, sec["figures"]
        # the figures come before the flight's method table on the page
        assert html.index(f"src='trajectory_{label}.png'") < html.index(f"<caption>{label}: position error")
    # every image the page shows exists and is a real picture
    shown = re.findall(r"<img src='([^']+)'", html)
    assert len(shown) == sum(len(s["figures"]) for s in doc["sections"])
    for name in shown:
        assert (out / name).stat().st_size > 5000, name
    # the page opens with what it shows and which estimator is best where, before the summary table
    top = html[: html.index("<h2 id='summary'>")]
    assert "What this page shows" in top and "Which estimator is best where" in top
    assert "best whole-flight smoother" in top
    # long tables fold; the trackers' scores are explained under each flight's table
    assert html.count("<details>") >= 4
    assert html.count("Why the Kalman filter and the RTS smoother score worse") == 2


def test_demo_bad_output_is_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code = main(["-q", "demo", "--quick", "-o", str(blocker / "report")])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "demo: error:" in err[0]
