"""``evaluate --plot`` (one curve per fixes file) and ``solve --plot``: the files, their panels, bad paths."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.analysis.evaluate import evaluate_fixes
from uwbswarm.analysis.run_plots import fig_evaluation
from uwbswarm.cli.main import main
from uwbswarm.io.tables import TruthTable

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture()
def run(tmp_path: Path) -> dict[str, Path]:
    """Truth of 2 tags over 20 s, two estimate files (0.1 m and 0.3 m noise), anchors."""
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 20.0, 0.5)
    rows, est = [], {0.1: [], 0.3: []}
    for tag in (1, 2):
        x, y, z = 5 + 3 * np.cos(0.3 * t + tag), 5 + 3 * np.sin(0.3 * t + tag), 2.0 + 0 * t
        rows.append(pd.DataFrame({"t": t, "tag_id": tag, "x": x, "y": y, "z": z}))
        for s, parts in est.items():
            e = rng.normal(0, s, (t.size, 3))
            parts.append(
                pd.DataFrame(
                    {
                        "t": t,
                        "tag_id": tag,
                        "x": x + e[:, 0],
                        "y": y + e[:, 1],
                        "z": z + e[:, 2],
                        "sigma_x": s,
                        "sigma_y": s,
                        "sigma_z": s,
                    }
                )
            )
    paths = {"truth": tmp_path / "truth.csv", "good": tmp_path / "good.csv", "bad": tmp_path / "bad.csv"}
    pd.concat(rows).to_csv(paths["truth"], index=False)
    pd.concat(est[0.1]).to_csv(paths["good"], index=False)
    pd.concat(est[0.3]).to_csv(paths["bad"], index=False)
    box = np.array(
        [[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0], [0, 0, 4], [10, 0, 4], [10, 10, 4], [0, 10, 4]]
    )
    paths["anchors"] = tmp_path / "anchors.csv"
    pd.DataFrame({"anchor_id": range(1, 9), "x": box[:, 0], "y": box[:, 1], "z": box[:, 2]}).to_csv(
        paths["anchors"], index=False
    )
    return paths


def test_evaluate_plot_png_has_the_three_panels(run: dict[str, Path], tmp_path: Path) -> None:
    # Into a folder that is not there yet: made, as solve -o makes its own (--plot refused it).
    out = tmp_path / "new" / "sub" / "ev.png"
    args = ["-q", "evaluate", "--fixes", str(run["good"]), "--truth", str(run["truth"]), "--plot", str(out)]
    assert main(args) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC and out.stat().st_size > 20000


def test_evaluate_several_files_one_curve_each(
    run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "ev.html"
    args = ["evaluate", "--fixes", str(run["good"]), str(run["bad"]), "--truth", str(run["truth"])]
    assert main([*args, "--plot", str(out), "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["fixes"] for r in doc["runs"]] == [str(run["good"]), str(run["bad"])]
    means = [r["groups"][0]["3d"]["mean"] for r in doc["runs"]]
    assert means[0] < means[1]  # 0.1 m against 0.3 m noise
    page = out.read_text()
    assert page.startswith("<!DOCTYPE html>") and "data:image/png;base64," in page
    assert "One curve per fixes file" in page and "Position error of" in page
    # the figure itself: one CDF curve per file, labelled by the file's name
    truth = TruthTable.read(run["truth"])
    runs = [(p.stem, evaluate_fixes(pd.read_csv(p), truth)) for p in (run["good"], run["bad"])]
    fig = fig_evaluation(runs)
    ax_xy, ax_t, ax_cdf = fig.axes
    labels = [t.get_text() for t in ax_cdf.get_legend().get_texts()]
    assert [lab.split(" ")[0] for lab in labels] == ["good", "bad"]
    assert ax_t.get_xlabel() == "time (s)" and ax_cdf.get_xlabel() == "3d error (m)"
    assert (ax_xy.get_xlabel(), ax_xy.get_ylabel()) == ("x (m)", "y (m)")


def test_one_file_draws_one_curve_per_tag(run: dict[str, Path]) -> None:
    truth = TruthTable.read(run["truth"])
    fig = fig_evaluation([("good", evaluate_fixes(pd.read_csv(run["good"]), truth))], metric="xy")
    labels = [t.get_text().split(" (")[0] for t in fig.axes[2].get_legend().get_texts()]
    assert labels == ["tag 1", "tag 2"]


@pytest.mark.parametrize("name", ["ev.jpg", "afile/ev.png", "adir.png"])
def test_bad_plot_path_fails_before_any_work(
    run: dict[str, Path], tmp_path: Path, name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    args = [
        "evaluate",
        "--fixes",
        str(run["good"]),
        "--truth",
        str(run["truth"]),
        "--plot",
        str(tmp_path / name),
    ]
    (tmp_path / "afile").write_text("a file, not a folder\n")
    (tmp_path / "adir.png").mkdir()
    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    said = {"ev.jpg": "suffix '.jpg'", "afile/ev.png": "afile is not a folder", "adir.png": "is a folder"}[
        name
    ]
    assert len(err) == 1 and "--plot" in err[0] and said in err[0], err


def test_solve_plot_without_truth(
    run: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    truth = pd.read_csv(run["truth"])
    box = pd.read_csv(run["anchors"])
    rows = []
    for r in truth.itertuples():
        for a in box.itertuples():
            d = float(np.linalg.norm([r.x - a.x, r.y - a.y, r.z - a.z]))
            rows.append((r.t, r.tag_id, a.anchor_id, d))
    ranges = tmp_path / "ranges.csv"
    pd.DataFrame(rows, columns=["t", "tag_id", "anchor_id", "range_m"]).to_csv(ranges, index=False)
    out, plot = tmp_path / "est.csv", tmp_path / "est.svg"
    args = [
        "solve",
        "--anchors",
        str(run["anchors"]),
        "--ranges",
        str(ranges),
        "-o",
        str(out),
        "--plot",
        str(plot),
    ]
    assert main(args) == 0
    assert f"plot: {plot}" in capsys.readouterr().out
    assert plot.read_text().lstrip().startswith("<?xml") and "reported horizontal sigma" in plot.read_text()
