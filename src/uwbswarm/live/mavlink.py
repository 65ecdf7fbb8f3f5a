"""MAVLink position output for a flight controller: VISION_POSITION_ESTIMATE or GPS_INPUT, with covariance.

uwbswarm's local frame is x east, y north, z up (ENU); MAVLink's local frame is north, east, down (NED). A
position p and covariance C are sent as ``p_ned = T p`` and ``C_ned = T C Tᵀ`` with
``T = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]``.

``VISION_POSITION_ESTIMATE`` carries the 21 upper-triangle entries of the 6x6 pose covariance (x, y, z,
roll, pitch, yaw; row-major). UWB says nothing about attitude, so roll, pitch and yaw are sent as 0 with a
variance of π² rad² and no correlation: a filter that reads the covariance gives them no weight.

``GPS_INPUT`` needs a geodetic origin for the anchors' frame (pymap3d turns ENU into latitude, longitude and
height); it carries the horizontal accuracy ``sqrt(Cxx + Cyy)``, the vertical accuracy ``sqrt(Czz)`` and the
track's velocity when there is one; ``satellites_visible`` holds the number of ranges used. MAVLink 2
framing is used (the covariance is a MAVLink 2 extension).

The messages of all UAVs go to one address with the source system id ``tag_id + 1`` (so a router or ground
station can tell them apart), unless a route ``TAG=URL`` sends one UAV's messages to its own address.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError
from uwbswarm.live.records import FixBatch, LinkStatus, TagFix

if TYPE_CHECKING:  # pymavlink (0.25 s to import) is loaded by the sink, not by ``uwbswarm live``'s parser
    from pymavlink.dialects.v20 import common as mavlink2

__all__ = ["MavlinkMessage", "MavlinkRoute", "MavlinkSink", "enu_to_ned", "gps_week", "parse_route"]

_T_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_ATTITUDE_VARIANCE = math.pi**2
#: Seconds from the Unix epoch to the GPS epoch (1980-01-06) and GPS-UTC leap seconds (since 2017).
_GPS_EPOCH_UNIX = 315_964_800
_GPS_LEAP_S = 18
_WEEK_S = 604_800
#: MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY of the MAVLink common dialect (pymavlink's constant, here so that the
#: default needs no import; the tests check it against pymavlink).
VIO_COMPONENT = 197


class MavlinkMessage(Choice):
    """Which MAVLink message carries the fix."""

    __label__ = "MAVLink message"

    VISION = "vision"
    GPS = "gps"


@dataclass(frozen=True, slots=True)
class MavlinkRoute:
    """Where MAVLink goes: ``tag`` (None: every UAV) to the UDP peer ``host``, ``port``."""

    tag: int | None
    host: str
    port: int


def parse_route(text: str) -> MavlinkRoute:
    """Parse ``udpout:HOST:PORT`` or ``TAG=udpout:HOST:PORT``."""
    tag: int | None = None
    url = text
    if "=" in text:
        tag_text, url = text.split("=", 1)
        try:
            tag = int(tag_text)
        except ValueError as err:
            raise ConfigError(f"MAVLink route {text!r}: tag {tag_text!r} is not an integer") from err
    scheme, _, rest = url.partition(":")
    host, _, port_text = rest.rpartition(":")
    if scheme != "udpout" or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ConfigError(f"MAVLink address {url!r} not understood; expected udpout:HOST:PORT")
    return MavlinkRoute(tag, host, int(port_text))


def enu_to_ned(position: FloatArray, covariance: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rotate a position (3,) m and covariance (3, 3) m² from ENU to NED."""
    return _T_ENU_NED @ position, _T_ENU_NED @ covariance @ _T_ENU_NED.T


def gps_week(unix_s: float) -> tuple[int, int]:
    """GPS week number and milliseconds into the week for a Unix time in seconds."""
    gps_s = unix_s - _GPS_EPOCH_UNIX + _GPS_LEAP_S
    week = int(gps_s // _WEEK_S)
    return week, round((gps_s - week * _WEEK_S) * 1000.0)


class _UdpWriter:
    """The file-like object pymavlink writes packed messages to."""

    def __init__(self, sock: socket.socket, address: tuple[str, int]) -> None:
        self._sock = sock
        self._address = address

    def write(self, data: bytes) -> None:
        try:
            self._sock.sendto(data, self._address)
        except (BlockingIOError, ConnectionRefusedError):
            # An absent flight controller must not stall the pipeline; MAVLink position streams are lossy.
            pass


class MavlinkSink:
    """Send every fix as a MAVLink 2 message over UDP.

    Parameters
    ----------
    routes : sequence of MavlinkRoute or str
    message : MavlinkMessage or str
    origin : (3,) latitude deg, longitude deg, height m of the local frame's origin; required for ``gps``
    component : int
        MAVLink source component (default 197, MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
    clock : callable returning Unix seconds (time stamps of the messages)
    """

    def __init__(
        self,
        routes: Sequence[MavlinkRoute | str],
        message: MavlinkMessage | str = MavlinkMessage.VISION,
        origin: Sequence[float] | None = None,
        component: int = VIO_COMPONENT,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.message = MavlinkMessage.parse(message)
        self.routes = [parse_route(r) if isinstance(r, str) else r for r in routes]
        if not self.routes:
            raise ConfigError("MAVLink output needs at least one udpout:HOST:PORT address")
        if self.message is MavlinkMessage.GPS:
            if origin is None or len(origin) != 3:
                raise ConfigError("MAVLink GPS_INPUT needs --origin LAT,LON,HEIGHT of the anchors' frame")
        self.origin = None if origin is None else tuple(float(v) for v in origin)
        from pymavlink.dialects.v20 import common as mavlink2

        self._mavlink = mavlink2
        self._component = component
        self._clock = clock
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        self._links: dict[tuple[int | None, int], mavlink2.MAVLink] = {}
        self.sent = 0

    def _link(self, route: MavlinkRoute, tag: int) -> mavlink2.MAVLink:
        key = (route.tag, tag)
        link = self._links.get(key)
        if link is None:
            system = (tag + 1) % 256 or 255 if route.tag is None else 1
            writer = _UdpWriter(self._sock, (route.host, route.port))
            link = self._mavlink.MAVLink(writer, system, self._component)
            self._links[key] = link
        return link

    def publish(self, batch: FixBatch) -> None:
        """Send one message per fix and route."""
        now = self._clock()
        for fix in batch.fixes:
            if not np.all(np.isfinite(fix.position)):
                continue
            for route in self.routes:
                if route.tag is not None and route.tag != fix.tag_id:
                    continue
                self._send(self._link(route, fix.tag_id), fix, now)
                self.sent += 1

    def _send(self, link: mavlink2.MAVLink, fix: TagFix, now: float) -> None:
        usec = int(now * 1e6)
        if self.message is MavlinkMessage.VISION:
            pos, cov = enu_to_ned(fix.position, np.nan_to_num(fix.covariance, nan=1e6))
            full = np.zeros((6, 6))
            full[:3, :3] = cov
            full[3:, 3:] = np.eye(3) * _ATTITUDE_VARIANCE
            upper = full[np.triu_indices(6)]
            link.vision_position_estimate_send(
                usec, float(pos[0]), float(pos[1]), float(pos[2]), 0.0, 0.0, 0.0, upper.tolist(), 0
            )
            return
        import pymap3d

        assert self.origin is not None  # checked in __init__
        lat, lon, height = pymap3d.enu2geodetic(*fix.position, *self.origin)
        cov = np.nan_to_num(fix.covariance, nan=1e6)
        mav = self._mavlink
        ignore = (
            mav.GPS_INPUT_IGNORE_FLAG_HDOP
            | mav.GPS_INPUT_IGNORE_FLAG_VDOP
            | mav.GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY
        )
        if fix.velocity is None:
            ignore |= mav.GPS_INPUT_IGNORE_FLAG_VEL_HORIZ | mav.GPS_INPUT_IGNORE_FLAG_VEL_VERT
            vn = ve = vd = 0.0
        else:
            ve, vn, vd = float(fix.velocity[0]), float(fix.velocity[1]), -float(fix.velocity[2])
        week, week_ms = gps_week(now)
        link.gps_input_send(
            usec,
            fix.tag_id % 256,
            ignore,
            week_ms,
            week,
            3,  # 3D fix
            round(float(lat) * 1e7),
            round(float(lon) * 1e7),
            float(height),
            0.0,
            0.0,
            vn,
            ve,
            vd,
            0.0,
            float(math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))),
            float(math.sqrt(max(cov[2, 2], 0.0))),
            fix.n_used,
        )

    def status(self, status: LinkStatus) -> None:
        """MAVLink has no message for the UWB link state; nothing is sent."""

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()
