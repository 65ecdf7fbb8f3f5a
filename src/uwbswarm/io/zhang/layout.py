"""File names, variable names, MATLAB classes and units of the Zhang et al. 2025 ``Data_set/`` layout.

The reader and the writer share this one description, so what one writes the other reads. Paths are relative
to the ``Data_set/`` root; ``e`` is the environment number, ``flight`` a folder name such as
``Flying_straight``, ``p`` the 1-based trajectory point, ``c`` the LinkTrack channel (2..5), ``k`` the UAV
(1-based)::

    Environment{e}/Anchors.mat                                   Anchors                      uint16 3×8 cm
    Environment{e}/Flying_path/{flight}/Position_UAV{k}.mat      Position_UAV{k}              double 3×P m
    Raw_data/Environment{e}/{flight}/Flying_point{p}/
        Original_data/data_hex_orgin_ch{c}.mat                   data_hex_orgin_ch{c}         char 896×2 hex
        Distance_Anchor_Label/Dis_anchor_label_ch{c}.mat         Dis_anchor_label_ch{c}       uint16 8×K cm
        Distance_Label_Label/Dis_label_label_ch{c}.mat           Dis_label_label_ch{c}        double K×K cm
        Position_Label/Position_label_ch{c}.mat                  Position_label_ch{c}         double K×3 cm
    Raw_data/Environment{e}/{flight}/
        Original_data/data_hex_orgin_ch{c}.mat                   data_hex_orgin_ch{c}         char (896·P·j)×2
        Distance_Anchor_Label/Distance_anchor_label_ch{c}.mat    Distance_anchor_label_ch{c}  uint16 8×K×P cm
        Distance_Label_Label/Distance_label_label_ch{c}.mat      Distance_label_label_ch{c}   double K×K×P cm
        Position_Label/position_label_ch{c}.mat                  position_label_ch{c}         double K×3×P cm
    Technical_validation/Range_error/{Site}_Range_error/{Site}_{LOS|NLOS}_CH{c}/{d}/data_hex{n}.mat
                                                                 data_hex                     char N×2 hex

In the flight-level hex file, ``j`` is the position of channel ``c`` among the flight's channels (1 for ch2):
the authors' capture script never reset its accumulator, so each file repeats the earlier channels' frames
first.
The spellings (``orgin``, lower-case ``position_label`` at flight level) are the authors'; the reader also
accepts any letter case of file and variable names, because one shared folder (Flying_straight point 1) has a
lower-case per-point ``position_label`` file.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass

from uwbswarm.choice import Choice

__all__ = [
    "ANCHOR_COUNT",
    "FRAME_BYTES",
    "STATIC_TRUE_M",
    "FileSpec",
    "Kind",
    "Propagation",
    "Site",
    "anchors_file",
    "flight_file",
    "planned_file",
    "point_file",
    "static_file",
]

#: Anchors of every Zhang environment (the ANCHOR_FRAME0 block holds dis0..dis7).
ANCHOR_COUNT = 8
#: Bytes of one ANCHOR_FRAME0.
FRAME_BYTES = 896


class Site(Choice):
    """Where a static ranging test was made (the folder prefix ``Outdoor_`` / ``Indoor_``; any case)."""

    __label__ = "site"

    OUTDOOR = "Outdoor"
    INDOOR = "Indoor"

    @classmethod
    def normalise(cls, text: str) -> str:
        """The values are capitalised folder words."""
        return text.strip().capitalize()

    @classmethod
    def of_environment(cls, index: int) -> Site | None:
        """Environment0 is the outdoor field, Environment1 the indoor hall; others are unknown."""
        return {0: cls.OUTDOOR, 1: cls.INDOOR}.get(index)


class Propagation(Choice):
    """Line of sight of a static ranging test (any case)."""

    __label__ = "propagation"

    LOS = "LOS"
    NLOS = "NLOS"

    @classmethod
    def normalise(cls, text: str) -> str:
        """The values are upper-case folder words."""
        return text.strip().upper()


#: True distances (m) of the static ranging folders 1..7 (the authors' scripts, cm: 300 ... 2237.6 outdoors).
STATIC_TRUE_M: dict[Site, tuple[float, ...]] = {
    Site.OUTDOOR: (3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 22.376),
    Site.INDOOR: (3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 21.0),
}


class Kind(enum.StrEnum):
    """The four per-point (and flight-level) file kinds."""

    HEX = "hex"
    RANGES = "ranges"
    INTER = "inter"
    FIXES = "fixes"


@dataclass(frozen=True, slots=True)
class FileSpec:
    """One expected file: where it is, which variable it holds and what that variable must be.

    Attributes
    ----------
    path : str
        Relative to the ``Data_set/`` root, with the authors' spelling.
    variable : str
    mclass : str
        MATLAB class: ``'uint16'``, ``'double'`` or ``'char'``.
    shape : tuple of int or None
        MATLAB size; ``None`` entries are free (checked by the caller).
    unit : str
        Words for messages, e.g. ``'centimetres'``.
    """

    path: str
    variable: str
    mclass: str
    shape: tuple[int | None, ...]
    unit: str

    def expected(self) -> str:
        """E.g. ``'(3, 8) uint16 centimetres'`` (free sizes shown as ``N``)."""
        dims = ", ".join("N" if d is None else str(d) for d in self.shape)
        return f"({dims}) {self.mclass} {self.unit}"


#: How far a position may lie outside the box of its environment's anchors, m: the LinkTrack's rated range.
#: A planned or fixed position beyond it (or not finite) is a :attr:`~uwbswarm.io.zhang.dataset.ProblemKind.
#: VALUE` problem of ``dataset check``, and an error of a strict read (``dataset convert``).
MAX_POSITION_MARGIN_M = 500.0


def anchors_file(env: int) -> FileSpec:
    """``Environment{e}/Anchors.mat``: uint16 3×8 cm, column k = anchor A(k)."""
    return FileSpec(f"Environment{env}/Anchors.mat", "Anchors", "uint16", (3, ANCHOR_COUNT), "centimetres")


def planned_file(env: int, flight: str, uav: int, points: int | None = None) -> FileSpec:
    """``Position_UAV{k}.mat``: double 3×P metres, the planned trajectory of UAV k."""
    return FileSpec(
        f"Environment{env}/Flying_path/{flight}/Position_UAV{uav}.mat",
        f"Position_UAV{uav}",
        "double",
        (3, points),
        "metres",
    )


_POINT_DIRS = {
    Kind.HEX: ("Original_data", "data_hex_orgin"),
    Kind.RANGES: ("Distance_Anchor_Label", "Dis_anchor_label"),
    Kind.INTER: ("Distance_Label_Label", "Dis_label_label"),
    Kind.FIXES: ("Position_Label", "Position_label"),
}
_FLIGHT_DIRS = {
    Kind.HEX: ("Original_data", "data_hex_orgin"),
    Kind.RANGES: ("Distance_Anchor_Label", "Distance_anchor_label"),
    Kind.INTER: ("Distance_Label_Label", "Distance_label_label"),
    Kind.FIXES: ("Position_Label", "position_label"),
}


def _shape(kind: Kind, uavs: int | None, rows: int | None) -> tuple[tuple[int | None, ...], str, str]:
    if kind is Kind.HEX:
        return (rows, 2), "char", "hex digits"
    if kind is Kind.RANGES:
        return (ANCHOR_COUNT, uavs), "uint16", "centimetres"
    if kind is Kind.INTER:
        return (uavs, uavs), "double", "centimetres"
    return (uavs, 3), "double", "centimetres"


def point_file(
    env: int, flight: str, point: int, channel: int, kind: Kind, uavs: int | None = None
) -> FileSpec:
    """A per-point file of ``Flying_point{p}`` (see the module table)."""
    folder, stem = _POINT_DIRS[kind]
    shape, mclass, unit = _shape(kind, uavs, FRAME_BYTES)
    return FileSpec(
        f"Raw_data/Environment{env}/{flight}/Flying_point{point}/{folder}/{stem}_ch{channel}.mat",
        f"{stem}_ch{channel}",
        mclass,
        shape,
        unit,
    )


def flight_file(
    env: int, flight: str, channel: int, kind: Kind, uavs: int | None = None, points: int | None = None
) -> FileSpec:
    """A flight-level file (the per-point arrays stacked on a third axis; hex frames concatenated)."""
    folder, stem = _FLIGHT_DIRS[kind]
    shape, mclass, unit = _shape(kind, uavs, None)
    if kind is not Kind.HEX:
        shape = (*shape, points)
    return FileSpec(
        f"Raw_data/Environment{env}/{flight}/{folder}/{stem}_ch{channel}.mat",
        f"{stem}_ch{channel}",
        mclass,
        shape,
        unit,
    )


def static_file(site: Site, propagation: Propagation, channel: int, distance: int, capture: int) -> FileSpec:
    """A static ranging capture ``data_hex{n}.mat`` (raw serial bytes as hex, starting anywhere)."""
    s = Site.parse(site).value
    p = Propagation.parse(propagation).value
    return FileSpec(
        f"Technical_validation/Range_error/{s}_Range_error/{s}_{p}_CH{channel}/{distance}/data_hex{capture}.mat",
        "data_hex",
        "char",
        (None, 2),
        "hex digits",
    )


#: Name patterns for discovery (case-insensitive, as the reader accepts any letter case).
ENV_DIR = re.compile(r"^Environment(\d+)$", re.IGNORECASE)
POINT_DIR = re.compile(r"^Flying_point(\d+)$", re.IGNORECASE)
UAV_FILE = re.compile(r"^Position_UAV(\d+)\.mat$", re.IGNORECASE)
CHANNEL_FILE = re.compile(r"_ch(\d+)\.mat$", re.IGNORECASE)
STATIC_SITE_DIR = re.compile(r"^(Outdoor|Indoor)_Range_error$", re.IGNORECASE)
STATIC_SET_DIR = re.compile(r"^(Outdoor|Indoor)_(LOS|NLOS)_CH(\d+)$", re.IGNORECASE)
STATIC_FILE = re.compile(r"^data_hex(\d+)\.mat$", re.IGNORECASE)
POINT_FOLDERS: tuple[str, ...] = tuple(folder for folder, _ in _POINT_DIRS.values())
