from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from live_helpers import SIGMA_M, make_batch

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.live.records import (
    LinkState,
    LinkStatus,
    anchors_record,
    batch_records,
    dumps,
    fix_from_record,
    read_fixes,
    status_record,
    tag_ids,
)

ATOL_M = 1e-6


def test_fix_record_round_trip() -> None:
    batch = make_batch(seq=7, tags=3)
    records = batch_records(batch)
    assert [r["tag"] for r in records] == [0, 1, 2]
    for fix, record in zip(batch.fixes, records, strict=True):
        # Through JSON text and back: what a consumer of `live --json` sees.
        seq, t, back = fix_from_record(json.loads(dumps(record)))
        assert seq == 7 and t == pytest.approx(batch.t)
        np.testing.assert_allclose(back.position, fix.position, atol=ATOL_M)
        np.testing.assert_allclose(back.covariance, fix.covariance, atol=ATOL_M)
        assert back.velocity is not None and fix.velocity is not None
        np.testing.assert_allclose(back.velocity, fix.velocity, atol=ATOL_M)
        assert back.ranges == fix.ranges and back.status == "OK" and back.n_used == 8
    assert records[0]["sigma"][0] == pytest.approx(SIGMA_M)
    assert records[0]["latency_ms"] == pytest.approx(1.2)


def test_nan_becomes_null_not_invalid_json() -> None:
    batch = make_batch(tags=1)
    fix = batch.fixes[0]
    fix.position[:] = np.nan
    record = batch_records(batch)[0]
    assert json.loads(dumps(record))["x"] is None


def test_status_and_anchors_records() -> None:
    rec = status_record(LinkStatus(1.5, LinkState.STALLED, "/dev/pts/3", "no data for 1 s"))
    assert rec == {
        "type": "status",
        "t": 1.5,
        "state": "stalled",
        "port": "/dev/pts/3",
        "message": "no data for 1 s",
    }
    anchors = anchors_record([0, 1], [[0, 0, 0], [1, 2, 3]])
    assert anchors["positions"][1] == [1.0, 2.0, 3.0]
    with pytest.raises(ConfigError, match=r"shape \(2, 2\)"):
        anchors_record([0, 1], [[0, 0], [1, 2]])
    assert LinkState.parse("running") is LinkState.RUNNING
    with pytest.raises(ConfigError, match="expected one of"):
        LinkState.parse("flying")


def test_read_fixes(tmp_path: Path) -> None:
    path = tmp_path / "fixes.ndjson"
    lines = [anchors_record([0], [[0, 0, 0]]), *batch_records(make_batch(1)), *batch_records(make_batch(2))]
    path.write_text("\n".join(json.dumps(r) for r in lines) + "\n\n")
    records = read_fixes(path)
    assert len(records) == 5 and tag_ids(records) == [0, 1]


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("not json\n", r"fixes.ndjson: line 1 is not JSON"),
        ("[1, 2]\n", r"fixes.ndjson: line 1 is not a JSON object"),
        ('{"type": "weather"}\n', r"record type 'weather'"),
        ('{"type": "fix", "seq": 1}\n', r"fix record is malformed"),
    ],
)
def test_read_fixes_rejects_bad_lines(tmp_path: Path, text: str, match: str) -> None:
    path = tmp_path / "fixes.ndjson"
    path.write_text(text)
    with pytest.raises(DatasetError, match=match):
        read_fixes(path)


def test_read_fixes_of_a_run_killed_mid_line_keeps_every_whole_record(tmp_path: Path) -> None:
    path = tmp_path / "fixes.ndjson"
    lines = [anchors_record([0], [[0, 0, 0]]), *batch_records(make_batch(1))]
    text = "\n".join(json.dumps(r) for r in lines) + "\n"
    path.write_text(text + json.dumps(batch_records(make_batch(2))[0])[:25])
    assert len(read_fixes(path)) == len(lines)


def test_read_fixes_of_one_bad_line_and_of_python_json(tmp_path: Path) -> None:
    """A file whose only line is no JSON is an error (nothing before it was whole); NaN and Infinity, as
    Python's json.dumps writes them, are read."""
    path = tmp_path / "fixes.ndjson"
    path.write_text("not json")
    with pytest.raises(DatasetError, match="line 1 is not JSON"):
        read_fixes(path)
    path.write_text(json.dumps(anchors_record([0], [[0, 0, 0]])) + '\n{"type": "status", "x": NaN}\n')
    assert len(read_fixes(path)) == 2


def test_read_fixes_missing_file(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no such fixes file"):
        read_fixes(tmp_path / "absent.ndjson")
