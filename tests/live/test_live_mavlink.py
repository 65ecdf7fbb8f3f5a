from __future__ import annotations

import math

import numpy as np
import pymap3d
import pytest
from live_helpers import free_udp_socket, make_batch
from pymavlink.dialects.v20 import common as mavlink2

from uwbswarm.errors import ConfigError
from uwbswarm.live.mavlink import MavlinkMessage, MavlinkSink, enu_to_ned, gps_week, parse_route

ATOL_M = 1e-5
ORIGIN = (47.3977, 8.5456, 488.0)


def _receive(sock: object, count: int) -> list[object]:
    parser = mavlink2.MAVLink(None)
    messages: list[object] = []
    while len(messages) < count:
        data = sock.recv(65536)  # type: ignore[attr-defined]
        messages += parser.parse_buffer(data) or []
    return messages


def test_vision_position_estimate_decodes_with_pymavlink() -> None:
    receiver = free_udp_socket()
    host, port = receiver.getsockname()
    sink = MavlinkSink([f"udpout:{host}:{port}"], "vision")
    batch = make_batch(seq=1, tags=2)
    sink.publish(batch)
    messages = _receive(receiver, 2)
    sink.close()
    receiver.close()
    by_system = {m.get_srcSystem(): m for m in messages}  # type: ignore[attr-defined]
    assert sorted(by_system) == [1, 2]  # tag id + 1
    for fix in batch.fixes:
        msg = by_system[fix.tag_id + 1]
        assert msg.get_type() == "VISION_POSITION_ESTIMATE"  # type: ignore[attr-defined]
        assert msg.get_srcComponent() == mavlink2.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY  # type: ignore[attr-defined]
        # NED: x north = ENU y, y east = ENU x, z down = -ENU z.
        np.testing.assert_allclose(
            [msg.x, msg.y, msg.z],
            [fix.position[1], fix.position[0], -fix.position[2]],
            atol=ATOL_M,  # type: ignore[attr-defined]
        )
        cov = np.zeros((6, 6))
        cov[np.triu_indices(6)] = msg.covariance  # type: ignore[attr-defined]
        _, expected = enu_to_ned(fix.position, fix.covariance)
        np.testing.assert_allclose(cov[:3, :3], np.triu(expected), rtol=1e-6, atol=1e-9)
        assert cov[5, 5] == pytest.approx(math.pi**2, rel=1e-6)


def test_gps_input_decodes_with_pymavlink() -> None:
    receiver = free_udp_socket()
    host, port = receiver.getsockname()
    sink = MavlinkSink([f"1=udpout:{host}:{port}"], MavlinkMessage.GPS, origin=ORIGIN, clock=lambda: 1.7e9)
    batch = make_batch(seq=2, tags=3)
    sink.publish(batch)
    (msg,) = _receive(receiver, 1)  # only tag 1 is routed here
    sink.close()
    receiver.close()
    fix = batch.fixes[1]
    assert msg.get_type() == "GPS_INPUT" and msg.gps_id == 1  # type: ignore[attr-defined]
    lat, lon, height = pymap3d.enu2geodetic(*fix.position, *ORIGIN)
    assert msg.lat == round(lat * 1e7) and msg.lon == round(lon * 1e7)  # type: ignore[attr-defined]
    assert msg.alt == pytest.approx(height, abs=1e-3)  # type: ignore[attr-defined]
    cov = fix.covariance
    assert msg.horiz_accuracy == pytest.approx(math.sqrt(cov[0, 0] + cov[1, 1]), rel=1e-6)  # type: ignore[attr-defined]
    assert msg.vert_accuracy == pytest.approx(math.sqrt(cov[2, 2]), rel=1e-6)  # type: ignore[attr-defined]
    assert fix.velocity is not None
    assert msg.vn == pytest.approx(fix.velocity[1]) and msg.vd == pytest.approx(-fix.velocity[2])  # type: ignore[attr-defined]
    assert msg.fix_type == 3 and msg.satellites_visible == fix.n_used  # type: ignore[attr-defined]
    week, week_ms = gps_week(1.7e9)
    assert (msg.time_week, msg.time_week_ms) == (week, week_ms)  # type: ignore[attr-defined]


def test_gps_week_known_value() -> None:
    # 2024-01-01T00:00:00Z is GPS week 2295, Monday: 1 day + 18 leap seconds into the week.
    assert gps_week(1_704_067_200.0) == (2295, (86_400 + 18) * 1000)


@pytest.mark.parametrize(
    ("route", "match"),
    [
        ("udp:1.2.3.4:5", "expected udpout"),
        ("x=udpout:h:1", "tag 'x' is not an integer"),
        ("udpout:h:0", "expected"),
    ],
)
def test_bad_routes(route: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_route(route)


def test_gps_needs_origin_and_known_message() -> None:
    with pytest.raises(ConfigError, match="needs --origin"):
        MavlinkSink(["udpout:127.0.0.1:14550"], "gps")
    with pytest.raises(ConfigError, match="expected one of"):
        MavlinkSink(["udpout:127.0.0.1:14550"], "odometry")
    with pytest.raises(ConfigError, match="at least one"):
        MavlinkSink([], "vision")
