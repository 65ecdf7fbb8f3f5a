"""Read a Zhang et al. 2025 ``Data_set/`` folder into typed objects, and check it.

:func:`read_dataset` discovers what is on disk (environments, flights, points, channels, static captures; it
never assumes which exist), loads every file (a thread pool overlaps the many small reads), validates each
variable's MATLAB class and shape, and cross-checks the copies the dataset holds of the same numbers:

- the ranges decoded from each raw ANCHOR_FRAME0 (blocks by position: UAV u is block u-1 even when its id
  byte is 0xFF) against ``Dis_anchor_label_chN``;
- each flight-level stack against the per-point files, including the cumulative flight-level hex files (the
  file of the j-th channel holds the earlier channels' frames first; its own frames are the last 896·P bytes);
- ``Dis_label_label`` against the pairwise distances of ``Position_label``.

A structural fault (missing file or variable, wrong class or shape, unreadable file, a planned or fixed
position that is not finite or lies farther than the rated range from the anchors) raises
:class:`~uwbswarm.errors.DatasetError` naming the path, the variable, what was found and what was expected;
with ``strict=False`` (what :func:`check_dataset` uses) it is recorded and reading goes on. Cross-check
mismatches and malformed frames never raise: they are listed in :attr:`ZhangDataset.problems`, so a caller
sees both copies disagree instead of the reader silently preferring one.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from uwbswarm.errors import DatasetError
from uwbswarm.io.mat import load_mat, matlab_class
from uwbswarm.io.zhang import frames as _frames
from uwbswarm.io.zhang import layout as L
from uwbswarm.io.zhang.crosscheck import CrossChecker
from uwbswarm.io.zhang.dataset import Problem, ProblemKind, StaticCapture, ZhangDataset
from uwbswarm.io.zhang.model import Environment, Flight, FlightStack, PointChannel

__all__ = ["CheckReport", "check_dataset", "read_dataset"]

Array = npt.NDArray[np.generic]


@dataclass(frozen=True, slots=True)
class _HexRows:
    """A MATLAB char (N, 2) hex variable already turned into its N bytes (in the loading thread).

    Holding the bytes instead of the ``<U1`` array keeps one byte per row instead of eight: the static
    captures alone are 92 MB as bytes but would be 730 MB as characters.
    """

    data: bytes

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.data), 2)


_Value = Array | _HexRows
_Loaded = dict[str, _Value] | DatasetError
#: ``progress(files_done, files_total)``, called from the reading thread.
Progress = Callable[[int, int], None]


@dataclass(frozen=True, slots=True)
class CheckReport:
    """What :func:`check_dataset` found.

    Attributes
    ----------
    root : Path
    problems : tuple of Problem
        Every problem, in tree order (empty for a sound dataset).
    files_read : int
    dataset : ZhangDataset
        What could be read despite the problems.
    """

    root: Path
    problems: tuple[Problem, ...]
    files_read: int
    dataset: ZhangDataset

    @property
    def ok(self) -> bool:
        """True when nothing was found wrong."""
        return not self.problems


class _Tree:
    """Case-insensitive, cached view of the folder tree, and the parallel MAT-file loader."""

    def __init__(self, root: Path, strict: bool, workers: int, progress: Progress | None = None) -> None:
        self.root = root
        self.progress = progress
        self.strict = strict
        self.workers = workers
        self.problems: list[Problem] = []
        self._listing: dict[Path, dict[str, tuple[str, bool]]] = {}
        self._loaded: dict[Path, _Loaded] = {}
        self._resolved: dict[str, Path | None] = {}

    def listing(self, folder: Path) -> dict[str, tuple[str, bool]]:
        """``{lower-case name: (real name, is a folder)}`` of a folder (empty if absent)."""
        if folder not in self._listing:
            entries: dict[str, tuple[str, bool]] = {}
            try:
                with os.scandir(folder) as it:
                    for entry in it:
                        entries[entry.name.lower()] = (entry.name, entry.is_dir())
            except OSError:
                pass
            self._listing[folder] = entries
        return self._listing[folder]

    def resolve(self, rel: str) -> Path | None:
        """The real path of ``rel`` matching each part in any letter case, or None (cached)."""
        if rel in self._resolved:
            return self._resolved[rel]
        parent, _, name = rel.rpartition("/")
        folder = self.resolve(parent) if parent else self.root
        found = None if folder is None else self.listing(folder).get(name.lower())
        path = None if folder is None or found is None else folder / found[0]
        self._resolved[rel] = path
        return path

    def _names(self, rel: str, folders: bool) -> list[str]:
        folder = self.resolve(rel) if rel else self.root
        if folder is None:
            return []
        return sorted(name for name, is_dir in self.listing(folder).values() if is_dir == folders)

    def subdirs(self, rel: str) -> list[str]:
        """Real names of the sub-folders of ``rel`` (sorted)."""
        return self._names(rel, True)

    def files(self, rel: str) -> list[str]:
        """Real names of the files in ``rel`` (sorted)."""
        return self._names(rel, False)

    def problem(
        self, kind: ProblemKind, rel: str, variable: str | None, message: str, raises: bool = True
    ) -> None:
        """Record a problem; structural ones raise at once in strict mode."""
        if raises and self.strict:
            raise DatasetError(message)
        self.problems.append(Problem(kind, rel, variable, message))

    def full(self, rel: str) -> str:
        return str(self.root / rel)

    def prefetch(self, specs: Sequence[L.FileSpec]) -> None:
        """Load every existing file of ``specs``, in a thread pool.

        File reads, zlib and the hex conversion release the GIL for part of their time; on this 2-core machine
        the pool gains little (see ``benchmarks/bench_dataset_load.py``) but costs nothing either.
        """
        paths = [p for p in (self.resolve(s.path) for s in specs) if p is not None and p not in self._loaded]

        def load(path: Path) -> _Loaded:
            try:
                found = load_mat(path)
            except DatasetError as err:
                return err
            return {name: _as_hex_rows(value) for name, value in found.items()}

        results: list[_Loaded] = []
        if self.workers > 1 and len(paths) > 8:
            with ThreadPoolExecutor(self.workers) as pool:
                for r in pool.map(load, paths):
                    results.append(r)
                    self._tick(len(results), len(paths))
        else:
            for p in paths:
                results.append(load(p))
                self._tick(len(results), len(paths))
        self._loaded.update(zip(paths, results, strict=True))

    def _tick(self, done: int, total: int) -> None:
        if self.progress is not None and (done % 64 == 0 or done == total):
            self.progress(done, total)

    @property
    def files_read(self) -> int:
        return sum(1 for v in self._loaded.values() if not isinstance(v, DatasetError))

    def variable(self, spec: L.FileSpec) -> _Value | None:
        """Load and validate one variable; None (after recording the problem) if it is not as expected."""
        full = self.full(spec.path)
        path = self.resolve(spec.path)
        if path is None:
            self.problem(
                ProblemKind.MISSING_FILE,
                spec.path,
                spec.variable,
                f"{full}: no such file; expected variable {spec.variable!r} {spec.expected()}",
            )
            return None
        if path not in self._loaded:
            self.prefetch([spec])
        loaded = self._loaded[path]
        if isinstance(loaded, DatasetError):
            self.problem(ProblemKind.UNREADABLE, spec.path, spec.variable, str(loaded))
            return None
        value = loaded.get(spec.variable)
        if value is None:
            # The authors' names differ in letter case in places; accept a unique case-insensitive match.
            same = [k for k in loaded if k.lower() == spec.variable.lower()]
            value = loaded[same[0]] if len(same) == 1 else None
        if value is None:
            self.problem(
                ProblemKind.MISSING_VARIABLE,
                spec.path,
                spec.variable,
                f"{full}: no variable {spec.variable!r} (found {sorted(loaded)}); expected {spec.expected()}",
            )
            return None
        found_class = "char" if isinstance(value, _HexRows) else matlab_class(value)
        shape_ok = len(value.shape) == len(spec.shape) and all(
            d is None or d == f for d, f in zip(spec.shape, value.shape, strict=True)
        )
        if found_class != spec.mclass:
            self.problem(
                ProblemKind.DTYPE,
                spec.path,
                spec.variable,
                f"{full}: variable {spec.variable!r} is {found_class} {value.shape}; "
                f"expected {spec.expected()}",
            )
            return None
        if not shape_ok:
            self.problem(
                ProblemKind.SHAPE,
                spec.path,
                spec.variable,
                f"{full}: variable {spec.variable!r} has shape {value.shape}; expected {spec.expected()}",
            )
            return None
        return value

    def numeric(self, spec: L.FileSpec) -> Array | None:
        """:meth:`variable` for a numeric spec (a char value has already been reported as a class problem)."""
        value = self.variable(spec)
        return value if isinstance(value, np.ndarray) else None

    def hex_bytes(self, spec: L.FileSpec) -> bytes | None:
        """A char hex variable as bytes (None after recording a problem)."""
        chars = self.variable(spec)
        if chars is None:
            return None
        if isinstance(chars, _HexRows):
            return chars.data
        try:
            return _frames.chars_to_bytes(chars, f"{self.full(spec.path)}: variable {spec.variable!r}")
        except DatasetError as err:
            self.problem(ProblemKind.UNREADABLE, spec.path, spec.variable, str(err))
            return None


@dataclass(frozen=True, slots=True)
class _FlightFiles:
    """What discovery found for one flight: UAV file numbers, point folders and channels."""

    uavs: list[int]
    points: dict[int, str]
    channels_of: dict[int, set[int]]
    channels: list[int]


def _as_hex_rows(value: Array) -> _Value:
    """Hex char (N, 2) arrays as bytes; anything else (including malformed hex, for its message) unchanged."""
    if value.dtype.kind != "U" or value.ndim != 2 or value.shape[1] != 2:
        return value
    try:
        return _HexRows(_frames.chars_to_bytes(value, "hex rows"))
    except DatasetError:
        return value


def _numbered(names: Sequence[str], pattern: re.Pattern[str]) -> dict[int, str]:
    """``{number: name}`` for the names matching ``pattern`` (its group 1 is the number)."""
    out: dict[int, str] = {}
    for n in names:
        m = pattern.search(n)
        if m:
            out[int(m.group(1))] = n
    return out


class _Reader:
    def __init__(
        self, root: Path, strict: bool, static: bool, workers: int, progress: Progress | None
    ) -> None:
        self.tree = _Tree(root, strict, workers, progress)
        self.static = static
        self.checker = CrossChecker(self.tree.problem, self.tree.full)
        # The anchors' box of the environment being read (m); positions are checked against it.
        self._box = (np.zeros(3), np.zeros(3))

    def run(self) -> ZhangDataset:
        tree = self.tree
        if not tree.root.is_dir():
            raise DatasetError(f"{tree.root}: no such folder; expected a Zhang 2025 Data_set/ root")
        envs = sorted(
            set(_numbered(tree.subdirs(""), L.ENV_DIR)) | set(_numbered(tree.subdirs("Raw_data"), L.ENV_DIR))
        )
        captures = self._discover_static() if self.static else []
        if not envs and not captures:
            raise DatasetError(
                f"{tree.root}: no Environment<e>/, Raw_data/ or Technical_validation/ inside; "
                "expected a Zhang 2025 Data_set/ root"
            )
        # Discover every file first so that the pool can read them all at once.
        plan = {e: self._discover_env(e) for e in envs}
        specs = [s for e in envs for s in plan[e][1]] + [c[1] for c in captures]
        tree.prefetch(specs)
        environments = {}
        for e in envs:
            env = self._read_env(e, plan[e][0])
            if env is not None:
                environments[e] = env
        static = tuple(s for s in (self._read_static(*c) for c in captures) if s is not None)
        return ZhangDataset(environments, static, tuple(tree.problems), tree.root, tree.files_read)

    def _discover_env(self, e: int) -> tuple[dict[str, _FlightFiles], list[L.FileSpec]]:
        tree = self.tree
        flights = set(tree.subdirs(f"Environment{e}/Flying_path")) | set(
            tree.subdirs(f"Raw_data/Environment{e}")
        )
        specs = [L.anchors_file(e)]
        info: dict[str, _FlightFiles] = {}
        for name in sorted(flights):
            uavs = _numbered(tree.files(f"Environment{e}/Flying_path/{name}"), L.UAV_FILE)
            points = _numbered(tree.subdirs(f"Raw_data/Environment{e}/{name}"), L.POINT_DIR)
            channels_of: dict[int, set[int]] = {}
            for p, folder in points.items():
                found: set[int] = set()
                for sub in L.POINT_FOLDERS:
                    found |= set(
                        _numbered(
                            tree.files(f"Raw_data/Environment{e}/{name}/{folder}/{sub}"), L.CHANNEL_FILE
                        )
                    )
                channels_of[p] = found
            flight_channels: set[int] = set()
            for sub in L.POINT_FOLDERS:
                flight_channels |= set(
                    _numbered(tree.files(f"Raw_data/Environment{e}/{name}/{sub}"), L.CHANNEL_FILE)
                )
            channels = sorted(set().union(*channels_of.values(), flight_channels))
            info[name] = _FlightFiles(sorted(uavs), points, channels_of, channels)
            specs += [L.planned_file(e, name, k) for k in uavs]
            for p, chans in channels_of.items():
                specs += [L.point_file(e, name, p, c, kind) for c in chans for kind in L.Kind]
            specs += [L.flight_file(e, name, c, kind) for c in channels for kind in L.Kind]
        return info, specs

    def _discover_static(self) -> list[tuple[tuple[L.Site, L.Propagation, int, int, int], L.FileSpec]]:
        tree = self.tree
        base = "Technical_validation/Range_error"
        out = []
        for site_dir in tree.subdirs(base):
            m = L.STATIC_SITE_DIR.match(site_dir)
            if not m:
                continue
            site = L.Site.parse(m.group(1))
            for set_dir in tree.subdirs(f"{base}/{site_dir}"):
                s = L.STATIC_SET_DIR.match(set_dir)
                if not s:
                    continue
                if L.Site.parse(s.group(1)) is not site:
                    tree.problem(
                        ProblemKind.LAYOUT,
                        f"{base}/{site_dir}/{set_dir}",
                        None,
                        f"{tree.full(f'{base}/{site_dir}/{set_dir}')}: a {s.group(1)} folder inside "
                        f"{site_dir}; expected {site.value}_LOS_CH<c> or {site.value}_NLOS_CH<c>",
                    )
                    continue
                prop, channel = L.Propagation.parse(s.group(2)), int(s.group(3))
                for d_dir in tree.subdirs(f"{base}/{site_dir}/{set_dir}"):
                    if not d_dir.isdigit():
                        continue
                    files = _numbered(tree.files(f"{base}/{site_dir}/{set_dir}/{d_dir}"), L.STATIC_FILE)
                    for n in sorted(files):
                        key = (site, prop, channel, int(d_dir), n)
                        out.append((key, L.static_file(site, prop, channel, int(d_dir), n)))
        return out

    def _read_env(self, e: int, info: dict[str, _FlightFiles]) -> Environment | None:
        anchors = self.tree.numeric(L.anchors_file(e))
        a_m = np.zeros((3, 1)) if anchors is None else np.asarray(anchors, np.float64) / 100.0  # (3, 8) cm
        self._box = (a_m.min(axis=1), a_m.max(axis=1))
        flights = {}
        for name, fi in info.items():
            flight = self._read_flight(e, name, fi)
            if flight is not None:
                flights[name] = flight
        if anchors is None:
            return None
        return Environment(e, np.ascontiguousarray(anchors, dtype=np.uint16), flights)

    def _read_planned(self, e: int, name: str, uavs: list[int]) -> npt.NDArray[np.float64] | None:
        tree = self.tree
        rel = f"Environment{e}/Flying_path/{name}"
        if not uavs:
            if tree.resolve(f"Raw_data/Environment{e}/{name}") is not None:
                tree.problem(
                    ProblemKind.MISSING_FILE,
                    rel,
                    None,
                    f"{tree.full(rel)}: no Position_UAV<k>.mat files; expected the planned trajectory",
                )
            return None
        if uavs != list(range(1, len(uavs) + 1)):
            tree.problem(
                ProblemKind.LAYOUT,
                rel,
                None,
                f"{tree.full(rel)}: UAV files {uavs}; expected Position_UAV1..{max(uavs)} without gaps",
            )
            return None
        first = tree.numeric(L.planned_file(e, name, 1))
        if first is None:
            return None
        cols = []
        for k in uavs:
            spec = L.planned_file(e, name, k, first.shape[1])
            v = self._positions(spec, first if k == 1 else tree.numeric(spec), axis=0, scale=1.0)
            if v is None:
                return None
            cols.append(np.asarray(v, dtype=np.float64))
        return np.ascontiguousarray(np.transpose(np.stack(cols), (2, 0, 1)))  # (K, 3, P) -> (P, K, 3)

    def _positions(self, spec: L.FileSpec, value: Array | None, axis: int, scale: float) -> Array | None:
        """``value`` if every position in it is finite and near the anchors (``axis`` holds x, y, z; times
        ``scale`` is metres), else None after recording a VALUE problem naming the first bad entry."""
        if value is None:
            return None
        xyz = np.moveaxis(np.asarray(value, np.float64), axis, -1) * scale
        lo, hi = self._box[0] - L.MAX_POSITION_MARGIN_M, self._box[1] + L.MAX_POSITION_MARGIN_M
        bad = ~(np.isfinite(xyz) & (xyz >= lo) & (xyz <= hi))
        if not bad.any():
            return value
        index = tuple(int(i) for i in np.argwhere(np.moveaxis(bad, -1, axis))[0])
        found = float(np.asarray(value, np.float64)[index])
        matlab = "(" + ", ".join(str(i + 1) for i in index) + ")"  # MATLAB's 1-based subscript
        self.tree.problem(
            ProblemKind.VALUE,
            spec.path,
            spec.variable,
            f"{self.tree.full(spec.path)}: variable {spec.variable!r} holds {found:g} {spec.unit} at "
            f"{matlab}; a position must be finite and within {L.MAX_POSITION_MARGIN_M:g} m (the rated "
            "range) of the anchors",
        )
        return None

    def _read_flight(self, e: int, name: str, fi: _FlightFiles) -> Flight | None:
        tree = self.tree
        planned = self._read_planned(e, name, fi.uavs)
        points, channels_of, channels = fi.points, fi.channels_of, fi.channels
        uavs = None if planned is None else planned.shape[1]
        n_points = None if planned is None else planned.shape[0]
        if n_points is not None and points and max(points) > n_points:
            rel = f"Raw_data/Environment{e}/{name}"
            tree.problem(
                ProblemKind.LAYOUT,
                rel,
                None,
                f"{tree.full(rel)}: Flying_point{max(points)} exists but the planned trajectory has "
                f"{n_points} points",
            )
        if n_points is not None and points:
            missing = sorted(set(range(1, n_points + 1)) - set(points))
            if missing:
                rel = f"Raw_data/Environment{e}/{name}"
                listed = ", ".join(f"Flying_point{p}" for p in missing[:5]) + (
                    ", ..." if len(missing) > 5 else ""
                )
                tree.problem(
                    ProblemKind.MISSING_FILE,
                    rel,
                    None,
                    f"{tree.full(rel)}: no {listed} ({len(missing)} of the planned trajectory's {n_points} "
                    "points have no folder)",
                )
        measurements: dict[tuple[int, int], PointChannel] = {}
        for p in sorted(points):
            if channels_of[p] != set(channels):
                rel = f"Raw_data/Environment{e}/{name}/{points[p]}"
                tree.problem(
                    ProblemKind.MISSING_FILE,
                    rel,
                    None,
                    f"{tree.full(rel)}: files for channels {sorted(channels_of[p])}; the flight has "
                    f"channels {channels}",
                )
            for c in sorted(channels_of[p]):
                m = self._read_point(e, name, p, c, uavs)
                if m is not None:
                    uavs = m.uavs if uavs is None else uavs
                    measurements[(p, c)] = m
        stacks: dict[int, FlightStack] = {}
        for j, c in enumerate(channels, start=1):
            s = self._read_stack(e, name, c, j, uavs, n_points, stacks)
            if s is not None:
                stacks[c] = s
        flight = Flight(e, name, planned, measurements, stacks)
        self.checker.flight(flight)
        return flight

    def _read_point(self, e: int, name: str, p: int, c: int, uavs: int | None) -> PointChannel | None:
        tree = self.tree
        dis = tree.numeric(L.point_file(e, name, p, c, L.Kind.RANGES, uavs))
        k = uavs if dis is None else dis.shape[1]
        spec = L.point_file(e, name, p, c, L.Kind.FIXES, k)
        fixes = self._positions(spec, tree.numeric(spec), axis=1, scale=0.01)
        inter = tree.numeric(L.point_file(e, name, p, c, L.Kind.INTER, k))
        frame = tree.hex_bytes(L.point_file(e, name, p, c, L.Kind.HEX, k))
        if dis is None or fixes is None or inter is None or frame is None:
            return None
        return PointChannel(
            p,
            c,
            np.ascontiguousarray(dis, dtype=np.uint16),
            np.asarray(fixes, np.float64),
            np.asarray(inter, np.float64),
            frame,
        )

    def _read_stack(
        self,
        e: int,
        name: str,
        c: int,
        j: int,
        uavs: int | None,
        n_points: int | None,
        done: dict[int, FlightStack],
    ) -> FlightStack | None:
        tree = self.tree
        dis = tree.numeric(L.flight_file(e, name, c, L.Kind.RANGES, uavs, n_points))
        k = uavs if dis is None else dis.shape[1]
        p = n_points if dis is None else dis.shape[2]
        spec = L.flight_file(e, name, c, L.Kind.FIXES, k, p)
        fixes = self._positions(spec, tree.numeric(spec), axis=1, scale=0.01)
        inter = tree.numeric(L.flight_file(e, name, c, L.Kind.INTER, k, p))
        spec = L.flight_file(e, name, c, L.Kind.HEX)
        data = tree.hex_bytes(spec)
        if dis is None or fixes is None or inter is None or data is None or p is None:
            return None
        own = L.FRAME_BYTES * p
        if len(data) not in (own, own * j):
            tree.problem(
                ProblemKind.SHAPE,
                spec.path,
                spec.variable,
                f"{tree.full(spec.path)}: variable {spec.variable!r} has shape ({len(data)}, 2); expected "
                f"({own * j}, 2) char hex digits ({p} frames of each of the flight's first {j} channels) "
                f"or ({own}, 2)",
            )
            return None
        cumulative = len(data) == own * j
        if j > 1 and cumulative:
            self.checker.cumulative_prefix(spec, data[:-own], [done.get(ch) for ch in sorted(done)], j - 1)
        return FlightStack(
            c,
            np.ascontiguousarray(dis, dtype=np.uint16),
            np.asarray(fixes, np.float64),
            np.asarray(inter, np.float64),
            data[-own:],
            cumulative,
        )

    def _read_static(
        self, key: tuple[L.Site, L.Propagation, int, int, int], spec: L.FileSpec
    ) -> StaticCapture | None:
        data = self.tree.hex_bytes(spec)
        if data is None:
            return None
        site, prop, channel, distance, capture = key
        true = L.STATIC_TRUE_M[site]
        if not 1 <= distance <= len(true):
            self.tree.problem(
                ProblemKind.LAYOUT,
                spec.path,
                None,
                f"{self.tree.full(spec.path)}: distance folder {distance}; expected 1..{len(true)}",
            )
            return None
        cap = StaticCapture.from_bytes(site, prop, channel, distance, capture, data)
        self.checker.static(spec, cap)
        return cap


def _workers(workers: int | None) -> int:
    return max(1, min(4, os.cpu_count() or 1)) if workers is None else max(1, workers)


def read_dataset(
    root: str | Path,
    *,
    static: bool = True,
    strict: bool = True,
    workers: int | None = None,
    progress: Progress | None = None,
) -> ZhangDataset:
    """Read a ``Data_set/`` folder.

    Parameters
    ----------
    root : path-like
        The ``Data_set/`` folder.
    static : bool
        Also read and decode the static ranging captures of ``Technical_validation/Range_error``.
    strict : bool
        Raise :class:`DatasetError` at the first missing or malformed file (default); with False, record it in
        ``problems`` and read the rest.
    workers : int, optional
        Threads reading files (default up to 4).
    progress : callable, optional
        ``progress(files_done, files_total)`` while the files are read.

    Returns
    -------
    ZhangDataset
        With ``problems`` listing cross-check mismatches and malformed frames (never raised).
    """
    return _Reader(Path(root), strict, static, _workers(workers), progress).run()


def check_dataset(
    root: str | Path, *, static: bool = True, workers: int | None = None, progress: Progress | None = None
) -> CheckReport:
    """Walk the whole tree and collect every problem (it does not stop at the first).

    Only a root that is not a dataset folder at all raises; everything else becomes a :class:`Problem`.
    """
    ds = _Reader(Path(root), False, static, _workers(workers), progress).run()
    return CheckReport(Path(root), ds.problems, ds.files_read, ds)
