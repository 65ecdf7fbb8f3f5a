"""Which node of a bag is what: a small TOML or CSV mapping of node ids to roles, poses and truth.

A bag names its UWB nodes by number and its mocap bodies by topic; the mapping ties them together. TOML
(every table optional)::

    topic_pattern = "/uwb/tof/n_{a}/n_{b}/distance"   # Range topics ({a}, {b}: node ids)
    time = "receive"                                 # or "header"

    [anchors]                # node id = the pose source it sits at, or fixed [x, y, z] in m
    1 = "/platform_01"
    2 = [0.0, 1.2, 0.3]

    [tags]                   # node id = the pose source of its truth ("" for a tag without truth)
    5 = "/vrpn_client_node/uwb_01/pose"

    [nlink]                  # tag id of each nlink_parser topic (default: the message's own id)
    "/uav1/nlink_linktrack_nodeframe2" = 11

    [platform]               # anchors carried by one moving body (a ground robot, seed 001)
    pose = "/odom"           # its pose source
    anchors = { 1 = [0.3, 0.3, 0.1], 2 = [-0.3, 0.3, 0.1] }   # offsets in the body frame, m

The ids are the range table's: ``anchor_id`` and ``tag_id`` (for Range topics both are the node ids of the
topic names; LinkTrack numbers its anchors and its tags apart). CSV: columns ``node_id, role`` (``anchor``
or ``tag``) and optional ``source`` (pose source) and ``x, y, z`` (a fixed anchor position, m), one row
per node.

A pose source is a PoseStamped, PoseWithCovarianceStamped or Odometry topic, or a tf topic and a child
frame as ``/tf:base_link``. An anchor whose pose source moves is a moving anchor.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from uwbswarm.errors import ConfigError

__all__ = ["BagMap", "Platform", "read_bag_map"]

Position = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Platform:
    """A moving body that carries anchors: its pose source and the anchors' body-frame offsets (m)."""

    pose: str
    offsets: dict[int, Position]


@dataclass(frozen=True, slots=True)
class BagMap:
    """A bag's node roles (see the module notes).

    Attributes
    ----------
    anchors : dict of int to str or (3,) tuple
        Anchor node id -> pose source, or fixed position (m).
    tags : dict of int to str
        Tag node id -> truth pose source ('' for none).
    nlink : dict of str to int
        nlink_parser topic -> its tag id.
    platform : Platform or None
    topic_pattern, time : str or None
    source : str
        The file it came from.
    """

    anchors: dict[int, str | Position] = field(default_factory=dict)
    tags: dict[int, str] = field(default_factory=dict)
    nlink: dict[str, int] = field(default_factory=dict)
    platform: Platform | None = None
    topic_pattern: str | None = None
    time: str | None = None
    source: str = "mapping"

    def __post_init__(self) -> None:
        # No check of [anchors] against [tags]: they are the range table's anchor_id and tag_id, and LinkTrack
        # numbers its anchors and tags apart (anchor A1 and tag T1 are two modules).
        if self.platform is not None:
            both = sorted(set(self.platform.offsets) & set(self.anchors))
            if both:
                raise ConfigError(
                    f"{self.source}: anchor {both[0]} is in [anchors] and on the [platform]; give it once"
                )

    @property
    def anchor_ids(self) -> set[int]:
        """Every anchor node: static, moving on its own pose, or on the platform."""
        return set(self.anchors) | (set(self.platform.offsets) if self.platform else set())


def _node_id(text: object, where: str) -> int:
    try:
        value = float(str(text))
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value == int(value) and value >= 0):
        raise ConfigError(f"{where}: node id {text!r} is not a whole number")
    return int(value)


def _position(value: object, where: str) -> Position:
    if not (isinstance(value, list | tuple) and len(value) == 3):
        raise ConfigError(f"{where}: expected [x, y, z] in m; got {value!r}")
    try:
        xyz = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}: expected [x, y, z] in m; got {value!r}") from None
    if not all(math.isfinite(v) and abs(v) < 1e7 for v in xyz):
        raise ConfigError(f"{where}: position {value!r} is not finite metres")
    return (xyz[0], xyz[1], xyz[2])


def _source(value: object, where: str, *, empty: bool = False) -> str:
    if not isinstance(value, str) or (not value and not empty) or (value and not value.startswith("/")):
        raise ConfigError(f"{where}: expected a pose topic or /tf:FRAME; got {value!r}")
    return value


def _table(doc: dict[str, Any], key: str, path: str) -> dict[str, Any]:
    value = doc.get(key, {})
    if not isinstance(value, dict):
        raise ConfigError(f"{path}: [{key}] must be a table")
    return value


def _from_toml(path: Path) -> BagMap:
    src = str(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{src}: cannot read the mapping: {err}") from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{src}: not valid TOML: {err}") from err
    unknown = sorted(set(doc) - {"anchors", "tags", "nlink", "platform", "topic_pattern", "time"})
    if unknown:
        raise ConfigError(
            f"{src}: unknown key {unknown[0]!r}; expected anchors, tags, nlink, platform, topic_pattern, time"
        )
    anchors: dict[int, str | Position] = {}
    for k, v in _table(doc, "anchors", src).items():
        where = f"{src}: [anchors] {k}"
        anchors[_node_id(k, where)] = _source(v, where) if isinstance(v, str) else _position(v, where)
    tags = {
        _node_id(k, f"{src}: [tags] {k}"): _source(v, f"{src}: [tags] {k}", empty=True)
        for k, v in _table(doc, "tags", src).items()
    }
    nlink = {}
    for k, v in _table(doc, "nlink", src).items():
        nlink[_source(k, f"{src}: [nlink]")] = _node_id(v, f"{src}: [nlink] {k}")
    platform = None
    if "platform" in doc:
        plat = _table(doc, "platform", src)
        extra = sorted(set(plat) - {"pose", "anchors"})
        if extra or "pose" not in plat or "anchors" not in plat:
            raise ConfigError(
                f"{src}: [platform] needs exactly pose = SOURCE and anchors = {{id = [x, y, z]}}"
            )
        offsets = {
            _node_id(k, f"{src}: [platform] anchors {k}"): _position(v, f"{src}: [platform] anchors {k}")
            for k, v in _table(plat, "anchors", src).items()
        }
        if not offsets:
            raise ConfigError(f"{src}: [platform] anchors is empty")
        platform = Platform(_source(plat["pose"], f"{src}: [platform] pose"), offsets)
    pattern, time = doc.get("topic_pattern"), doc.get("time")
    for name, value in (("topic_pattern", pattern), ("time", time)):
        if value is not None and not isinstance(value, str):
            raise ConfigError(f"{src}: {name} must be a string; got {value!r}")
    if time is not None:
        from uwbswarm.io.bag_twins import TimeSource

        try:
            TimeSource.parse(time)
        except ConfigError as err:
            raise ConfigError(f"{src}: time: {err}") from None
    return BagMap(anchors, tags, nlink, platform, pattern, time, src)


def _from_csv(path: Path) -> BagMap:
    import pandas as pd

    src = str(path)
    try:
        frame = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (OSError, UnicodeDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError) as err:
        raise ConfigError(f"{src}: cannot read the mapping: {err}") from err
    missing = [c for c in ("node_id", "role") if c not in frame.columns]
    if missing:
        raise ConfigError(f"{src}: missing column(s) {missing}; expected node_id, role[, source][, x, y, z]")
    anchors: dict[int, str | Position] = {}
    tags: dict[int, str] = {}
    for row, rec in enumerate(frame.to_dict("records")):
        where = f"{src}: line {row + 2}"  # the file's own line (the header is line 1)
        node = _node_id(rec["node_id"], where)
        if node in anchors or node in tags:
            raise ConfigError(f"{where}: node {node} is listed twice")
        role, source = rec["role"].strip().lower(), rec.get("source", "").strip()
        xyz = [rec.get(c, "").strip() for c in "xyz"]
        if role == "tag":
            tags[node] = _source(source, where, empty=True)
        elif role == "anchor":
            if source and any(xyz):
                raise ConfigError(f"{where}: anchor {node} has both a source and x, y, z; give one")
            if not source and not any(xyz):
                raise ConfigError(f"{where}: anchor {node} needs a source (a pose topic) or x, y, z (m)")
            anchors[node] = _source(source, where) if source else _position(xyz, where)
        else:
            raise ConfigError(f"{where}: role {rec['role']!r} is unknown; expected anchor or tag")
    return BagMap(anchors, tags, source=src)


def read_bag_map(path: str | Path) -> BagMap:
    """Read a mapping file: ``.toml`` or ``.csv`` (see the module notes).

    Raises
    ------
    ConfigError
        When the file is missing or malformed; the message names the file, the key or row, and the value.
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such mapping file")
    if p.suffix.lower() == ".toml":
        return _from_toml(p)
    if p.suffix.lower() == ".csv":
        return _from_csv(p)
    raise ConfigError(f"{p}: a mapping is a .toml or .csv file")
