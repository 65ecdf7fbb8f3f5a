from __future__ import annotations

import io
import json

import pytest
from live_helpers import free_udp_socket, make_batch

from uwbswarm.errors import ConfigError
from uwbswarm.live.records import LinkState, LinkStatus
from uwbswarm.live.sinks import NdjsonSink, TerminalTable, UdpJsonSink, parse_host_port


def test_ndjson_sink_writes_one_object_per_line() -> None:
    stream = io.StringIO()
    sink = NdjsonSink(stream, anchors=([0, 1], [[0, 0, 0], [1, 0, 0]]))
    sink.publish(make_batch(seq=4, tags=2))
    sink.status(LinkStatus(0.5, LinkState.STALLED, "p", "no data"))
    sink.close()
    lines = [json.loads(line) for line in stream.getvalue().splitlines()]
    assert [r["type"] for r in lines] == ["anchors", "fix", "fix", "status"]
    assert lines[1]["seq"] == 4 and lines[2]["tag"] == 1
    assert lines[3]["state"] == "stalled"


def test_udp_sink_sends_datagrams() -> None:
    receiver = free_udp_socket()
    host, port = receiver.getsockname()
    sink = UdpJsonSink(f"{host}:{port}")
    sink.publish(make_batch(seq=9, tags=3))
    got = [json.loads(receiver.recv(65536)) for _ in range(3)]
    sink.close()
    receiver.close()
    assert sorted(r["tag"] for r in got) == [0, 1, 2]
    assert {r["seq"] for r in got} == {9}


def test_udp_sink_without_listener_does_not_raise() -> None:
    receiver = free_udp_socket()
    port = receiver.getsockname()[1]
    receiver.close()  # nobody listens there any more
    sink = UdpJsonSink(f"127.0.0.1:{port}")
    for seq in range(5):
        sink.publish(make_batch(seq=seq))
    sink.close()


@pytest.mark.parametrize(
    ("text", "expected"),
    [(":8765", ("127.0.0.1", 8765)), ("0.0.0.0:80", ("0.0.0.0", 80)), ("[::1]:9", ("::1", 9))],
)
def test_parse_host_port(text: str, expected: tuple[str, int]) -> None:
    assert parse_host_port(text) == expected


@pytest.mark.parametrize(
    ("text", "match"),
    [("8765", "has no port"), ("host:http", "not an integer"), (":70000", "outside 0..65535")],
)
def test_parse_host_port_rejects(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_host_port(text)


def test_terminal_table_rows_and_refresh() -> None:
    now = [0.0]
    stream = io.StringIO()
    table = TerminalTable(stream, ansi=False, refresh_hz=2.0, clock=lambda: now[0])
    table.publish(make_batch(seq=0, tags=2))  # first frame draws at once
    now[0] = 0.1
    table.publish(make_batch(seq=1, tags=2))  # inside the refresh period: no redraw
    assert stream.getvalue().count("link:") == 1
    table.status(LinkStatus(0.2, LinkState.STALLED, "p", "no data for 1 s"))  # drawn at once
    table.close()
    text = stream.getvalue()
    assert text.count("link:") == 3
    assert "stalled (no data for 1 s)" in text
    last_block = text.strip().split("\n\n")[-1].splitlines()
    rows = [line.split() for line in last_block[2:]]
    assert [r[0] for r in rows] == ["0", "1"]
    assert rows[1][1:4] == ["2.000", "1.000", "3.500"]
    assert rows[0][-1] == "OK"


def test_terminal_table_ansi_and_bad_rate() -> None:
    stream = io.StringIO()
    table = TerminalTable(stream, ansi=True)
    table.close()
    assert stream.getvalue().startswith("\x1b[H\x1b[2J")
    with pytest.raises(ConfigError, match="refresh rate"):
        TerminalTable(stream, refresh_hz=0.0)


class _ClosedPipe(io.StringIO):
    def write(self, text: str) -> int:
        raise BrokenPipeError


def test_ndjson_sink_survives_a_closed_reader() -> None:
    sink = NdjsonSink(_ClosedPipe())
    sink.publish(make_batch())
    sink.publish(make_batch())
    sink.close()
    assert sink.broken
