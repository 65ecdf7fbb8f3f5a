"""The bag container: which paths are bags, opening one with rosbags, and what a bag holds (``bag info``).

A bag is a ROS 1 ``.bag`` file, a ROS 2 bag folder (``metadata.yaml`` beside ``.db3`` or ``.mcap``
storage) or that folder's ``metadata.yaml``. Every failure of the container (missing path, truncated or
unindexed ROS 1 bag, broken SQLite storage) becomes one :class:`~uwbswarm.errors.DatasetError` line naming
the file. The messages and tables are in :mod:`uwbswarm.io.bags`.
"""

from __future__ import annotations

import re
import sqlite3
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from uwbswarm.errors import ConfigError, DatasetError
from uwbswarm.io.bag_nlink import NLINK_RANGE_TYPES, register_nlink

if TYPE_CHECKING:
    from rosbags.highlevel import AnyReader

__all__ = [
    "DEFAULT_TOPIC_PATTERN",
    "POSE_TYPE",
    "POSE_TYPES",
    "RANGE_TYPE",
    "TF_TYPE",
    "BagInfo",
    "TopicInfo",
    "bag_info",
    "bag_path",
    "is_bag",
    "open_bag",
    "topic_regex",
]

DEFAULT_TOPIC_PATTERN = "/uwb/tof/n_{a}/n_{b}/distance"
RANGE_TYPE = "sensor_msgs/msg/Range"
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
TF_TYPE = "tf2_msgs/msg/TFMessage"
#: Topic types that give poses (truth, anchors, a platform): a tf topic gives one pose per child frame.
POSE_TYPES = frozenset({POSE_TYPE, "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Odometry"})


@dataclass(frozen=True, slots=True)
class TopicInfo:
    """One topic of a bag: type, count, rate and what uwbswarm can make of it.

    Attributes
    ----------
    topic, msgtype : str
    messages : int
    rate_hz : float
        (messages - 1) / (last - first receive time); NaN with fewer than 2 messages.
    use : str
        What uwbswarm reads from it (``"inter-node range a-b"``, a pose, LinkTrack ranges), or ``""``.
    """

    topic: str
    msgtype: str
    messages: int
    rate_hz: float
    use: str


@dataclass(frozen=True, slots=True)
class BagInfo:
    """A bag's topics and time span (receive times, s since the Unix epoch); ``damage``: what is wrong with a
    ROS 1 bag read from its chunks for want of its index, and what was lost (``""`` for an intact bag)."""

    path: Path
    start_s: float
    end_s: float
    topics: tuple[TopicInfo, ...]
    damage: str = ""

    @property
    def duration_s(self) -> float:
        """End minus start (s)."""
        return self.end_s - self.start_s

    @property
    def messages(self) -> int:
        """All messages of the bag."""
        return sum(t.messages for t in self.topics)


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` names a bag: a ``.bag`` file, a folder with ``metadata.yaml``, or that file."""
    p = Path(path)
    if p.suffix.lower() == ".bag":
        return True
    if p.name == "metadata.yaml":
        return True
    return p.is_dir() and (p / "metadata.yaml").is_file()


def bags_inside(folder: Path) -> str:
    """What an error about ``folder`` (not a bag) adds: the bags inside it, or one level further down when
    none is (a recording's folder holds ``ros1/`` and ``ros2/``, and ``ros2/`` its bag folder): "; the bag
    inside it is ...", or how many and the first names."""

    def within(path: Path) -> list[Path]:
        try:
            return sorted(p for p in path.iterdir() if p.name != "metadata.yaml" and is_bag(p))
        except OSError:
            return []

    inside = within(folder)
    if not inside:
        try:
            subs = sorted(p for p in folder.iterdir() if p.is_dir())
        except OSError:
            return ""
        inside = [b for sub in subs for b in within(sub)]
    if not inside:
        return ""
    if len(inside) == 1:
        return f"; the bag inside it is {inside[0]}"
    shown = ", ".join(str(p.relative_to(folder)) for p in inside[:5]) + (", ..." if len(inside) > 5 else "")
    return f"; it holds {len(inside)} bags: {shown}"


def topic_regex(pattern: str) -> re.Pattern[str]:
    """Compile a topic pattern: ``{a}`` and ``{b}`` match the node ids (digits), the rest is literal.

    Raises
    ------
    ConfigError
        When the pattern lacks ``{a}`` or ``{b}`` or names one twice.
    """
    parts = re.split(r"(\{a\}|\{b\})", pattern)
    holes = [p for p in parts if p in ("{a}", "{b}")]
    if sorted(holes) != ["{a}", "{b}"]:
        raise ConfigError(f"topic pattern {pattern!r} must hold {{a}} and {{b}} once each (the node ids)")
    body = "".join(f"(?P<{p[1]}>\\d+)" if p in ("{a}", "{b}") else re.escape(p) for p in parts)
    return re.compile(f"^{body}$")


def bag_path(path: str | Path) -> Path:
    """The path rosbags opens (a ``metadata.yaml`` names its folder); a missing one is an error."""
    p = Path(path)
    if (
        not p.exists()
        and p.suffix.lower() in (".db3", ".mcap")
        and (p.with_suffix("") / "metadata.yaml").is_file()
    ):
        p = p.with_suffix("")  # the folder that ``-o X.db3`` wrote
    if not p.exists():
        raise DatasetError(f"{p}: no such bag file or folder")
    if p.name == "metadata.yaml":
        return p.parent
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        raise DatasetError(f"{p}: a folder without metadata.yaml is not a ROS 2 bag{bags_inside(p)}")
    return p


#: The fields of ``metadata.yaml`` that rosbags reads to open a ROS 2 bag, under
#: ``rosbag2_bagfile_information``, and what each must hold; then the same of every entry of
#: ``topics_with_message_count``.
_METADATA_FIELDS: tuple[tuple[str, type], ...] = (
    ("version", int),
    ("storage_identifier", str),
    ("relative_file_paths", list),
    ("duration.nanoseconds", int),
    ("starting_time.nanoseconds_since_epoch", int),
    ("message_count", int),
    ("topics_with_message_count", list),
)
_TOPIC_FIELDS: tuple[tuple[str, type], ...] = (
    ("message_count", int),
    ("topic_metadata.name", str),
    ("topic_metadata.type", str),
    ("topic_metadata.serialization_format", str),
)
_KINDS = {int: "a whole number", str: "a string", list: "a list", dict: "a mapping"}


def _field_problem(node: object, fields: tuple[tuple[str, type], ...], prefix: str) -> str | None:
    """The first of ``fields`` (dotted paths below ``node``) missing or of the wrong kind, in words."""
    for dotted, kind in fields:
        value = node
        where = prefix
        for key in dotted.split("."):
            if not isinstance(value, dict):
                return f"{where} is {value!r}; expected a mapping"
            where = f"{where}.{key}"
            if key not in value:
                return f"{where} is missing"
            value = value[key]
        # YAML's true / false are bools, which Python counts as ints.
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            return f"{where} is {value!r}; expected {_KINDS[kind]}"
    return None


def _metadata_problem(path: Path) -> str | None:
    """What is wrong with the ``metadata.yaml`` of the ROS 2 bag folder ``path``, in one line naming that
    file, the field and the value (the line and column of a YAML error); None when it holds what a reader
    needs, cannot be read, or ``path`` is no folder (a ROS 1 bag).

    It is parsed here with PyYAML and checked field by field (:data:`_METADATA_FIELDS`), so what failed is
    told by the file, not by the words of rosbags' message: that one is its parser's dump over several
    lines, or a missing key without its place, and names no file.
    """
    import yaml  # type: ignore[import-untyped]

    meta = path / "metadata.yaml" if path.is_dir() else None
    if meta is None or not meta.is_file():
        return None
    try:
        doc = yaml.load(meta.read_text(encoding="utf-8", errors="replace"), Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as bad:
        mark = bad.problem_mark or bad.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        what = " ".join(str(bad.problem or bad.context or "").split())
        return f"{meta}: not valid YAML{where}: {what} (cut short or edited by hand?)"
    except yaml.YAMLError as bad:
        return f"{meta}: not valid YAML: {' '.join(str(bad).split())}"
    except OSError:
        return None
    top = "rosbag2_bagfile_information"
    if not isinstance(doc, dict):
        problem: str | None = f"holds {doc!r}; expected a mapping with {top}"
    else:
        problem = _field_problem(doc, ((top, dict),), "") or _field_problem(doc[top], _METADATA_FIELDS, top)
    topics = doc[top]["topics_with_message_count"] if problem is None else []
    for k, entry in enumerate(topics):
        problem = problem or _field_problem(entry, _TOPIC_FIELDS, f"{top}.topics_with_message_count[{k}]")
    if problem is None:
        return None
    return f"{meta}: {problem.lstrip('.')} (cut short or edited by hand?)"


@contextmanager
def open_bag(path: Path) -> Iterator[AnyReader]:
    """An open AnyReader; any failure of the container becomes one DatasetError naming the file."""
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error
    from rosbags.typesys import Stores, get_typestore

    errors = (
        AnyReaderError,
        Ros1Error,
        Ros2Error,
        OSError,
        ValueError,
        TypeError,  # a metadata field of another type that rosbags does arithmetic on
        KeyError,
        IndexError,
        struct.error,
        sqlite3.Error,
        RuntimeError,  # a damaged lz4 chunk of an MCAP bag (lz4.frame)
    )
    try:
        # ROS 2 bags often store no message definitions; the standard ones are the same in every distro,
        # and nlink_parser's are registered from their documented field lists.
        store = get_typestore(Stores.ROS2_FOXY)
        register_nlink(store)
        reader = AnyReader([path], default_typestore=store)
        reader.open()
    except errors as err:
        # Whether the metadata is what failed is told by reading it, not by rosbags' words.
        raise DatasetError(_metadata_problem(path) or f"{path}: cannot read the bag: {err}") from err
    try:
        yield reader
    except errors as err:
        raise DatasetError(f"{path}: cannot read the bag: {err}") from err
    finally:
        reader.close()


def bag_info(path: str | Path, *, topic_pattern: str = DEFAULT_TOPIC_PATTERN) -> BagInfo:
    """Topics, types, counts, rates and time span of a bag, and what uwbswarm can read from each topic.

    Reads every message's receive time, no payload.
    """
    bag = bag_path(path)
    regex = topic_regex(topic_pattern)
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    count: dict[str, int] = {}
    types: dict[str, str] = {}
    from uwbswarm.io.bag_messages import bag_index

    # The container's own index gives every message's receive time without a payload read (rosbags reads
    # every message record: 4 s for a ten-minute recording); a ROS 1 bag without one is counted from its
    # chunks, and rosbags counts what the index readers do not read.
    index = bag_index(bag)
    times = index.topic_times() if index is not None else None
    if times is not None and index is not None:
        types = dict(index.topics)
        for topic, t in times.items():
            count[topic] = len(t)
            if len(t):
                first[topic], last[topic] = int(t[0]), int(t[-1])
        start = min(first.values(), default=0)
        end = max(last.values(), default=0)
    else:
        with open_bag(bag) as reader:
            for conn, t_ns, _raw in reader.messages():
                first.setdefault(conn.topic, t_ns)
                last[conn.topic] = t_ns
                count[conn.topic] = count.get(conn.topic, 0) + 1
            for c in reader.connections:
                types[c.topic] = c.msgtype
                count.setdefault(c.topic, 0)
            start, end = int(reader.start_time), int(reader.end_time)
    topics = []
    for topic in sorted(types):
        n = count[topic]
        span = (last[topic] - first[topic]) * 1e-9 if n else 0.0
        rate = (n - 1) / span if n > 1 and span > 0 else float("nan")
        use = ""
        if types[topic] == RANGE_TYPE and (m := regex.match(topic)):
            use = f"inter-node range {int(m['a'])}-{int(m['b'])}"
        elif types[topic] in POSE_TYPES:
            use = "pose (truth, anchor or platform)"
        elif types[topic] == TF_TYPE:
            use = "poses of its child frames (TOPIC:FRAME)"
        elif types[topic] in NLINK_RANGE_TYPES:
            use = f"LinkTrack {NLINK_RANGE_TYPES[types[topic]].name} ranges"
        topics.append(TopicInfo(topic, types[topic].replace("/msg/", "/"), n, rate, use))
    if not count or not any(count.values()):
        start = end = 0
    damage = getattr(index, "damage", "")
    return BagInfo(bag, start * 1e-9, end * 1e-9, tuple(topics), damage)
