"""``uwbswarm evaluate`` with estimates at their own times ('t') against 100 Hz truth: in-process runs."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from uwbswarm.cli.main import main

T0 = 1.6e9  # absolute receive times, as a bag gives them
SHIFT_S = 0.2  # the estimates' clock runs this far behind the truth's
ATOL_M = 1e-6


def _path(t: np.ndarray, tag: int) -> np.ndarray:
    s = t - T0
    return np.c_[np.cos(s) + tag, np.sin(s), 1.0 + 0.1 * s]


def _tables(tmp: Path, truth_tags: tuple[int, ...] = (1, 2)) -> tuple[Path, Path]:
    """Truth at 1 kHz for ``truth_tags``; estimates at 10 Hz for tags 1, 2, 3, exact but for the clock."""
    tt = T0 + np.arange(0.0, 10.0, 0.001)
    truth = pd.concat(
        [
            pd.DataFrame({"t": tt, "tag_id": k, **dict(zip("xyz", _path(tt, k).T, strict=True))})
            for k in truth_tags
        ]
    )
    te = T0 + np.arange(-0.5, 10.5, 0.1) + 0.0004
    rows = []
    for k in (1, 2, 3):
        p = _path(te, k)
        rows.append(
            pd.DataFrame(
                {
                    "t": te - SHIFT_S,
                    "tag_id": k,
                    **dict(zip("xyz", p.T, strict=True)),
                    "sigma_x": 0.05,
                    "sigma_y": 0.05,
                    "sigma_z": 0.1,
                    "status": "OK",
                }
            )
        )
    est = pd.concat(rows).sample(frac=1.0, random_state=0)  # unsorted on purpose
    tp, ep = tmp / "truth.csv", tmp / "est.parquet"
    truth.to_csv(tp, index=False)
    est.to_parquet(ep, index=False)
    return ep, tp


def test_async_text_and_json_agree(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ep, tp = _tables(tmp_path)
    args = ["evaluate", "--fixes", str(ep), "--truth", str(tp), "--t-offset", str(SHIFT_S), "--align", "se3"]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert main([*args, "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    ov = doc["overlap"]
    # 110 estimates per tag: 5 before and 5 after the truth; tag 3 has no truth.
    assert ov["n_estimates"] == 330 and ov["n_matched"] == 200
    assert ov["n_outside_span"] == 20 and ov["n_in_gap"] == 0
    assert ov["n_without_truth"] == 110 and ov["without_truth"] == ["tag_id=3"]
    assert ov["t_offset"] == SHIFT_S and ov["t_max_diff"] == pytest.approx(0.0025, rel=1e-4)
    (group,) = doc["groups"]
    assert group["3d"]["max"] == pytest.approx(0.0, abs=ATOL_M)
    assert group["coverage"]["share"] == 1.0 and group["coverage"]["dims"] == 3
    assert [a["group"] for a in doc["alignments"]] == [{"tag_id": 1}, {"tag_id": 2}]
    assert doc["alignments"][0]["angle_rad"] == pytest.approx(0.0, abs=1e-6)
    assert [s["group"] for s in doc["statuses"]] == [{"status": "OK"}]
    # The text states the same figures.
    assert "Estimates 330: matched 200 (of which 0 without an estimate), outside the truth span 20" in text
    assert "of tags without truth 110 (tag_id=3)" in text
    assert "t + 0.2 s" in text and "default 2.5 x median truth interval 0.001 s" in text
    assert "Alignment se3" in text and "tag_id=2: rotation" in text
    assert re.search(r"^all\s+0\.000\s", text, re.MULTILINE)
    assert "in 95 % (%)" in text and "Per tag" in text and "Per status" in text


def test_without_the_offset_the_clock_error_shows(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ep, tp = _tables(tmp_path)
    assert main(["evaluate", "--fixes", str(ep), "--truth", str(tp), "--format", "json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    # Speed about 1 m/s on the circle: 0.2 s of clock error is ~0.2 m.
    assert doc["groups"][0]["3d"]["mean"] == pytest.approx(0.2, rel=0.05)
    assert doc["groups"][0]["coverage"]["share"] < 0.05


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("epoch truth", "is keyed by 't' but {tp} by 'epoch'; both need 't'"),
        ("far offset", "none of the 330 estimates overlaps {tp} in column 't'"),
        ("one sample", "{tp}: tag_id=2 has 1 sample in column 't'"),
        ("duplicate", "rows share their (t, tag_id), e.g. t="),
    ],
)
def test_bad_input_is_one_line_and_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], change: str, message: str
) -> None:
    ep, tp = _tables(tmp_path)
    extra: list[str] = []
    truth = pd.read_csv(tp)
    if change == "epoch truth":
        truth.rename(columns={"t": "epoch"}).assign(epoch=1).to_csv(tp, index=False)
    elif change == "far offset":
        extra = ["--t-offset", "1000"]
    elif change == "one sample":
        truth[(truth["tag_id"] == 1) | (truth.index == truth.index[-1])].to_csv(tp, index=False)
    else:
        est = pd.read_parquet(ep)
        pd.concat([est, est.iloc[[3]]]).to_parquet(ep, index=False)
    assert main(["evaluate", "--fixes", str(ep), "--truth", str(tp), *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert message.format(tp=tp) in err and str(ep if change != "one sample" else tp) in err
    assert len(err.splitlines()) == 1


def test_bad_option_values_exit_2(tmp_path: Path) -> None:
    ep, tp = _tables(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--fixes", str(ep), "--truth", str(tp), "--align", "sim3"])
    assert exc.value.code == 2


def test_truth_given_twice_exits_2_and_says_how_to_give_several(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A second --truth used to replace the first without a word (half the tags then had no truth)."""
    ep, tp = _tables(tmp_path)
    with pytest.raises(SystemExit) as exc:
        main(["evaluate", "--fixes", str(ep), "--truth", str(tp), "--truth", str(tp)])
    assert exc.value.code == 2
    assert "--truth: given twice" in capsys.readouterr().err
    # A --config default is still replaced by the command line's --truth.
    cfg = tmp_path / "uwbswarm.toml"
    cfg.write_text(f'[evaluate]\ntruth = "{tmp_path / "missing.csv"}"\n')
    assert main(["--config", str(cfg), "evaluate", "--fixes", str(ep), "--truth", str(tp)]) == 0


def test_formation_uses_the_truth_as_matched(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ep, tp = _tables(tmp_path, truth_tags=(1, 2, 3))
    args = ["evaluate", "--fixes", str(ep), "--truth", str(tp), "--t-offset", str(SHIFT_S), "--formation"]
    assert main([*args, "--format", "json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["formation"]
    assert row["epochs"] == 100  # the matched epochs, not the 1 kHz truth's
    assert row["distance RMSE (m)"] == pytest.approx(0.0, abs=ATOL_M)
    assert row["centroid error (m)"] == pytest.approx(0.0, abs=ATOL_M)
    assert row["shape error (m)"] == pytest.approx(0.0, abs=ATOL_M)
