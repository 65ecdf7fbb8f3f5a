"""What the live pipeline publishes: per-UAV fixes, per-frame batches, link status, and their JSON form.

One decoded frame gives one :class:`FixBatch`: the fixes of every UAV the frame had ranges for, stamped with
the arrival time of the frame's last byte and the time each pipeline stage took. The newline-delimited JSON
form (one object per line) is what ``uwbswarm live --json`` prints, what the web view receives, and what a
"fixes file" holds for playback:

==========  ================================================================================================
``type``    fields
==========  ================================================================================================
``fix``     ``seq``, ``t`` (s since the run started), ``tag``, ``x y z`` (m), ``vx vy vz`` (m/s or null),
            ``cov`` (the 6 upper-triangle entries xx xy xz yy yz zz, m²), ``sigma`` ([σx, σy, σz], m),
            ``n_used``, ``ranges`` ({anchor id: range m}), ``status``, ``rate_hz``, ``source``
            (``solver`` or ``track``), ``latency_ms`` (last byte of the frame to this line being built)
``status``  ``t``, ``state`` (:class:`LinkState`), ``port``, ``message``
``anchors`` ``ids``, ``positions`` ((M, 3) nested list, m)
==========  ================================================================================================

Positions are in the anchors' local frame (metres, x east, y north, z up when the anchors are surveyed so).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import orjson

from uwbswarm.arrays import FloatArray
from uwbswarm.choice import Choice
from uwbswarm.errors import ConfigError, DatasetError

__all__ = [
    "FixBatch",
    "LinkState",
    "LinkStatus",
    "StageTiming",
    "TagFix",
    "anchors_record",
    "batch_records",
    "dumps",
    "fix_from_record",
    "fix_record",
    "read_fixes",
    "status_record",
    "tag_ids",
]

# Upper-triangle indices of a 3x3 covariance, in the order of the JSON ``cov`` field.
_TRIU = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


class LinkState(Choice):
    """State of the link to the device, as reported to the sinks."""

    __label__ = "link state"

    CONNECTING = "connecting"
    RUNNING = "running"
    STALLED = "stalled"
    DISCONNECTED = "disconnected"
    ENDED = "ended"


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """A change of the link state.

    Attributes
    ----------
    t : float, s
        Seconds since the run started.
    state : LinkState
    port : str
        The port as given (device path, pseudo-terminal, ``replay:FILE``).
    message : str
        One human-readable sentence (why it stalled, what the error was).
    """

    t: float
    state: LinkState
    port: str
    message: str = ""


@dataclass(frozen=True, slots=True)
class TagFix:
    """The position of one UAV at one frame.

    Attributes
    ----------
    tag_id : int
    position : (3,) float64, m
    covariance : (3, 3) float64, m²
    velocity : (3,) float64, m/s, or None when only a per-epoch solve produced the fix
    n_used : int
        Ranges that entered the fix.
    ranges : dict[int, float]
        The ranges this frame had for the tag, anchor id -> metres, as the estimator used them: with the
        common range bias (stated, or measured so far) taken off, and without those no longer than it.
    status : str
        The :class:`uwbswarm.estimate.Status` name of the fix (``OK``, ``TOO_FEW_RANGES``, ``PREDICTED``...).
    rate_hz : float
        Recent rate of fixes for this tag (0 until two have been seen).
    source : str
        ``"solver"`` (per-epoch fix) or ``"track"`` (filtered state).
    """

    tag_id: int
    position: FloatArray
    covariance: FloatArray
    velocity: FloatArray | None
    n_used: int
    ranges: dict[int, float]
    status: str
    rate_hz: float
    source: str

    @property
    def sigma(self) -> FloatArray:
        """(3,) float64, m: standard deviations along x, y, z (NaN where the variance is not finite)."""
        diag = np.diag(self.covariance).astype(np.float64)
        return np.sqrt(np.where(diag >= 0.0, diag, np.nan))


@dataclass(frozen=True, slots=True)
class StageTiming:
    """Seconds spent in each stage for one frame; ``latency`` runs from the frame's last byte to publishing.

    Attributes
    ----------
    decode, ranges, solve, track, publish, latency : float, s
    """

    decode: float = 0.0
    ranges: float = 0.0
    solve: float = 0.0
    track: float = 0.0
    publish: float = 0.0
    latency: float = 0.0


@dataclass(frozen=True, slots=True)
class FixBatch:
    """Every fix produced from one frame.

    Attributes
    ----------
    seq : int
        Frame counter of this run, from 0.
    t : float, s
        Arrival of the frame's last byte, seconds since the run started.
    frame : str
        Frame class name (``AnchorFrame0``, ``NodeFrame2``...).
    fixes : tuple[TagFix, ...]
    timing : StageTiming
    arrival : float, s
        The same arrival instant on the ``time.perf_counter`` clock (for latency measurements).
    t_device : float or None, s
        The frame's own clock (``local_time``), the time the estimator used; None when the frame has none.
    """

    seq: int
    t: float
    frame: str
    fixes: tuple[TagFix, ...]
    timing: StageTiming = field(default_factory=StageTiming)
    arrival: float = 0.0
    t_device: float | None = None


def _sqrt(variance: float) -> float:
    return math.sqrt(variance) if variance >= 0.0 else math.nan


def dumps(record: dict[str, Any]) -> bytes:
    """One record as compact JSON bytes, NaN and infinities as ``null`` (orjson: fast at 1500 fixes/s)."""
    return orjson.dumps(record)


def fix_record(batch: FixBatch, fix: TagFix, latency_s: float | None = None) -> dict[str, Any]:
    """The JSON object of one fix (see the module docstring for the fields; serialise with :func:`dumps`)."""
    # Python floats from here: numpy scalar indexing would cost more than the fix itself at 1500 fixes/s.
    x, y, z = fix.position.tolist()
    cov = fix.covariance.tolist()
    vel = [None, None, None] if fix.velocity is None else fix.velocity.tolist()
    latency = batch.timing.latency if latency_s is None else latency_s
    return {
        "type": "fix",
        "seq": batch.seq,
        "t": batch.t,
        "t_device": batch.t_device,
        "tag": fix.tag_id,
        "x": x,
        "y": y,
        "z": z,
        "vx": vel[0],
        "vy": vel[1],
        "vz": vel[2],
        "cov": [cov[i][j] for i, j in _TRIU],
        "sigma": [_sqrt(cov[i][i]) for i in range(3)],
        "n_used": fix.n_used,
        "ranges": {str(k): v for k, v in fix.ranges.items()},
        "status": fix.status,
        "rate_hz": fix.rate_hz,
        "source": fix.source,
        "latency_ms": latency * 1e3,
    }


def batch_records(batch: FixBatch, latency_s: float | None = None) -> list[dict[str, Any]]:
    """The JSON objects of every fix in a batch, in tag order."""
    return [fix_record(batch, fix, latency_s) for fix in batch.fixes]


def status_record(status: LinkStatus) -> dict[str, Any]:
    """The JSON object of a link-state change."""
    return {
        "type": "status",
        "t": status.t,
        "state": status.state.value,
        "port": status.port,
        "message": status.message,
    }


def anchors_record(ids: npt.ArrayLike, positions: npt.ArrayLike) -> dict[str, Any]:
    """The JSON object announcing the anchors (ids (M,), positions (M, 3) m)."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ConfigError(f"anchor positions have shape {pos.shape}; expected (M, 3)")
    return {
        "type": "anchors",
        "ids": [int(i) for i in np.asarray(ids).ravel()],
        "positions": pos.tolist(),
    }


def _float(value: Any) -> float:
    return math.nan if value is None else float(value)


def fix_from_record(record: dict[str, Any], source: str = "record") -> tuple[int, float, TagFix]:
    """Rebuild ``(seq, t, TagFix)`` from a ``fix`` JSON object; errors name the missing field."""
    try:
        cov = np.zeros((3, 3))
        for (i, j), value in zip(_TRIU, record["cov"], strict=True):
            cov[i, j] = cov[j, i] = _float(value)
        vel = None if record.get("vx") is None else np.array([_float(record[k]) for k in ("vx", "vy", "vz")])
        fix = TagFix(
            tag_id=int(record["tag"]),
            position=np.array([_float(record[k]) for k in ("x", "y", "z")]),
            covariance=cov,
            velocity=vel,
            n_used=int(record["n_used"]),
            ranges={int(k): _float(v) for k, v in record.get("ranges", {}).items()},
            status=str(record["status"]),
            rate_hz=float(record.get("rate_hz", 0.0)),
            source=str(record.get("source", "solver")),
        )
        return int(record["seq"]), float(record["t"]), fix
    except (KeyError, TypeError, ValueError) as err:
        raise DatasetError(f"{source}: fix record is malformed ({err!r}); got keys {sorted(record)}") from err


def read_fixes(path: str | Path) -> list[dict[str, Any]]:
    """Read a fixes file (newline-delimited JSON as written by ``live --json``), checking every fix line.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    list of dict
        Every object of the file in order (``fix``, ``status`` and ``anchors`` records).
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such fixes file")
    from uwbswarm.io.estimates import ndjson_objects

    records: list[dict[str, Any]] = []
    for lineno, obj in ndjson_objects(path):
        kind = obj.get("type")
        if kind == "fix":
            fix_from_record(obj, f"{path}: line {lineno}")
        elif kind not in ("status", "anchors"):
            raise DatasetError(
                f"{path}: line {lineno}: record type {kind!r}; expected 'fix', 'status' or 'anchors'"
            )
        records.append(obj)
    return records


def tag_ids(records: Iterable[dict[str, Any]]) -> list[int]:
    """Sorted tag ids seen in fix records."""
    return sorted({int(r["tag"]) for r in records if r.get("type") == "fix"})
