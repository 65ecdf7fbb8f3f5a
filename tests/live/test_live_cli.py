"""``uwbswarm live`` against the emulator end to end: terminal table, JSON, UDP, MAVLink, record, replay."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from live_helpers import ANCHORS_M, free_udp_socket
from pymavlink.dialects.v20 import common as mavlink2

from uwbswarm.cli.main import main
from uwbswarm.device.emulator import Emulator
from uwbswarm.io.tables import Anchors, write_anchors

TOL_M = 0.2  # the EKF against the scene's truth (5 cm range noise, 8 anchors)
DURATION = "1.5"


@pytest.fixture
def anchors_csv(tmp_path: Path) -> Path:
    """The emulator's anchors numbered as its ANCHOR_FRAME0 names them: A_j is anchor_id j + 1."""
    ids = np.arange(1, 9, dtype=np.int64)
    return write_anchors(Anchors(ids, ANCHORS_M.copy()), tmp_path / "anchors.csv")


@pytest.fixture
def emulator() -> Iterator[Emulator]:
    emu = Emulator.from_scene(tags=3, seed=5).start()
    yield emu
    emu.stop()


def _fixes(text: str) -> list[dict[str, Any]]:
    return [r for r in map(json.loads, text.splitlines()) if r["type"] == "fix"]


def test_json_matches_the_emulator_truth(
    emulator: Emulator, anchors_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_file = tmp_path / "fixes.ndjson"
    code = main(
        [
            "live",
            emulator.path,
            "--anchors",
            str(anchors_csv),
            "--json",
            "-o",
            str(out_file),
            "--duration",
            DURATION,
        ]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    lines = [json.loads(line) for line in captured.out.splitlines()]
    assert lines[0]["type"] == "anchors" and lines[0]["ids"] == list(range(1, 9))
    states = [r["state"] for r in lines if r["type"] == "status"]
    assert states[:2] == ["connecting", "running"] and states[-1] == "ended"
    fixes = _fixes(captured.out)
    assert {f["tag"] for f in fixes} == {0, 1, 2}  # a device's ANCHOR_FRAME0: the blocks' id bytes
    assert sorted(int(k) for k in fixes[-1]["ranges"]) == list(
        range(1, 9)
    )  # anchors 1..8, as decode has them
    _, truth = emulator.truth()
    for fix in fixes:
        if fix["seq"] >= 10:  # the filter has settled
            error = np.linalg.norm(np.array([fix["x"], fix["y"], fix["z"]]) - truth[fix["seq"], fix["tag"]])
            assert error < TOL_M, fix
    assert fixes[-1]["source"] == "track" and fixes[-1]["vx"] is not None and fixes[-1]["status"] == "OK"
    # The fixes file holds the same lines (each sink stamps its own publishing latency).
    strip = [{k: v for k, v in r.items() if k != "latency_ms"} for r in lines]
    assert [
        {k: v for k, v in json.loads(x).items() if k != "latency_ms"}
        for x in out_file.read_text().splitlines()
    ] == strip
    assert "frames" in captured.err and "latency median" in captured.err


def test_terminal_table(emulator: Emulator, anchors_csv: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(
        ["live", emulator.path, "--anchors", str(anchors_csv), "--track", "none", "--duration", "1.5"]
    )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    final = captured.out.strip().split("\n\n")[-1].splitlines()
    assert final[0].startswith("link: ended") and final[1].split()[:4] == ["tag", "x", "m", "y"]
    rows = [line.split() for line in final[2:]]
    assert [r[0] for r in rows] == ["0", "1", "2"]
    assert all(r[-1] == "OK" and r[7] == "8" for r in rows)
    assert all(0.0 < float(r[1]) < 18.0 and 0.0 < float(r[2]) < 12.0 for r in rows)


def test_mavlink_and_udp_outputs(
    emulator: Emulator, anchors_csv: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mav_sock, udp_sock = free_udp_socket(), free_udp_socket()
    mav_port, udp_port = mav_sock.getsockname()[1], udp_sock.getsockname()[1]
    datagrams: list[bytes] = []
    done = threading.Event()
    mav_sock.settimeout(0.1)

    def drain() -> None:
        while not done.is_set():
            try:
                datagrams.append(mav_sock.recv(65536))
            except TimeoutError:
                continue

    thread = threading.Thread(target=drain, daemon=True)
    thread.start()
    code = main([
        "live", emulator.path, "--anchors", str(anchors_csv), "--json", "--duration", "1.5",
        "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--udp", f"127.0.0.1:{udp_port}",
    ])  # fmt: skip
    captured = capsys.readouterr()
    first_udp = json.loads(udp_sock.recv(65536))
    time.sleep(0.2)  # let the last datagrams arrive
    done.set()
    thread.join(5.0)
    mav_sock.close()
    udp_sock.close()
    assert code == 0, captured.err
    assert first_udp["type"] in ("status", "anchors", "fix")
    parser = mavlink2.MAVLink(None)
    messages = [m for data in datagrams for m in (parser.parse_buffer(data) or [])]
    assert messages and {m.get_type() for m in messages} == {"VISION_POSITION_ESTIMATE"}
    fixes = _fixes(captured.out)
    last = {f["tag"]: f for f in fixes}
    by_tag = {}
    for m in messages:
        by_tag[m.get_srcSystem() - 1] = m
    assert sorted(by_tag) == [0, 1, 2]
    for tag, msg in by_tag.items():
        # The last message of each UAV is its last fix, in NED.
        fix = last[tag]
        np.testing.assert_allclose([msg.x, msg.y, msg.z], [fix["y"], fix["x"], -fix["z"]], atol=1e-3)
        assert msg.covariance[0] == pytest.approx(fix["cov"][3], rel=1e-3)  # north variance = ENU y variance


def test_record_then_replay_gives_the_same_fixes(
    emulator: Emulator, anchors_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capture = tmp_path / "capture.bin"
    args = ["--anchors", str(anchors_csv), "--json", "--track", "none"]
    assert main(["live", emulator.path, *args, "--record", str(capture), "--duration", "1.0"]) == 0
    live = _fixes(capsys.readouterr().out)
    assert main(["live", f"replay:{capture}", *args]) == 0
    replayed = _fixes(capsys.readouterr().out)
    # Per-epoch fixes depend on the ranges only, so the replay reproduces every fix of the run.
    key = [(f["seq"], f["tag"], f["x"], f["y"], f["z"]) for f in live]
    assert [(f["seq"], f["tag"], f["x"], f["y"], f["z"]) for f in replayed] == key


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["live"], "PORT is missing"),
        (["live", "/dev/null", "--playback", "x.ndjson"], "not both"),
        (["live", "--playback", "x.ndjson"], "needs --serve"),
        (["live", "/dev/null", "--anchors", "absent.csv"], "absent.csv"),
        (["live", "/dev/null", "--track", "none", "--method", "magic"], "unknown method"),
        (["live", "/dev/null", "--mavlink", "tcp:1.2.3.4:5"], "expected udpout"),
        (["live", "/dev/null", "--mavlink", "udpout:h:1", "--mavlink-message", "gps"], "needs --origin"),
        (["live", "/dev/null", "--duration", "-1"], "expected > 0"),
    ],
)
def test_bad_invocations_exit_1(
    argv: list[str],
    message: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("uwbswarm live: error:") and message in err


def _capture(path: Path, frames: int = 25) -> Path:
    from uwbswarm.device.scene import MovingScene
    from uwbswarm.device.sources import SceneSource

    source = SceneSource(MovingScene(n_tags=2), np.random.default_rng(4))
    path.write_bytes(b"".join(source.frame_at(i / 50.0).data for i in range(frames)))
    return path


def test_replay_in_a_real_subprocess(anchors_csv: Path, tmp_path: Path) -> None:
    capture = _capture(tmp_path / "capture.bin")
    command = [
        sys.executable, "-c", "import sys; from uwbswarm.cli.main import main; sys.exit(main())",
        "live", f"replay:{capture}", "--anchors", str(anchors_csv), "--json",
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    fixes = _fixes(done.stdout)
    assert len(fixes) == 50 and {f["seq"] for f in fixes} == set(range(25))
    assert "ended after" in done.stderr and "25 frames, 50 fixes" in done.stderr


def test_ctrl_c_ends_a_live_run_as_its_end_would(anchors_csv: Path, tmp_path: Path) -> None:
    """The first Ctrl-C (SIGINT) stops the run cleanly: the summary on stderr, the closing status record in
    -o, exit 0; every fix line whole."""
    import signal
    import time

    capture = _capture(tmp_path / "capture.bin", frames=3000)  # a minute at 50 Hz
    out = tmp_path / "fixes.ndjson"
    command = [
        sys.executable, "-c", "import sys; from uwbswarm.cli.main import main; sys.exit(main())",
        "-q", "live", f"replay:{capture}", "--anchors", str(anchors_csv), "-o", str(out),
    ]  # fmt: skip
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while (not out.exists() or b'"fix"' not in out.read_bytes()) and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err
    assert "stopped after" in err and "fixes" in err
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert records[-1]["type"] == "status" and records[-1]["state"] == "ended"
    assert 0 < len([r for r in records if r["type"] == "fix"]) < 6000


def test_replay_of_a_zhang_hex_capture_reads_blocks_by_position(
    anchors_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import scipy.io

    from uwbswarm.device.scene import ZHANG_OUTDOOR_ANCHORS_M
    from uwbswarm.protocol import AnchorFrame0
    from uwbswarm.protocol.capture import bytes_to_hex_chars

    uavs = ZHANG_OUTDOOR_ANCHORS_M.mean(axis=0) + np.arange(7)[:, None] * [1.0, 0.5, 0.0]
    dis = np.linalg.norm(uavs[:, None, :] - ZHANG_OUTDOOR_ANCHORS_M[None], axis=-1)  # (7, 8) m
    ids = [0, 0, 1, 0, 1, 0xFF, 1]  # the circle flight's id bytes: not UAV ids
    frames = b"".join(
        AnchorFrame0.from_ranges(dis, tag_ids=ids, local_time_ms=20 * i).encode() for i in range(3)
    )
    mat = tmp_path / "data_hex_orgin_ch2.mat"
    scipy.io.savemat(mat, {"data_hex_orgin_ch2": bytes_to_hex_chars(frames)})
    argv = [
        "live",
        f"replay:{mat}",
        "--anchors",
        str(anchors_csv),
        "--json",
        "--track",
        "none",
        "--method",
        "gn",
    ]
    assert main(argv) == 0
    fixes = _fixes(capsys.readouterr().out)
    assert {f["tag"] for f in fixes} == set(range(1, 8))  # UAV1..UAV7
    for fix in fixes:
        assert np.linalg.norm([fix["x"] - uavs[fix["tag"] - 1, 0], fix["y"] - uavs[fix["tag"] - 1, 1]]) < 0.1


def test_playback_serves_a_fixes_file(
    anchors_csv: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    capture = _capture(tmp_path / "capture.bin", frames=10)
    fixes_file = tmp_path / "fixes.ndjson"
    assert (
        main(["-q", "live", f"replay:{capture}", "--anchors", str(anchors_csv), "-o", str(fixes_file)]) == 0
    )
    capsys.readouterr()
    assert main(["live", "--playback", str(fixes_file), "--serve", "127.0.0.1:0", "--duration", "0.3"]) == 0
    assert "web view on http://127.0.0.1:" in capsys.readouterr().err
