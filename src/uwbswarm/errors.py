"""The exception tree of uwbswarm.

Every error the library raises on purpose derives from :class:`UwbSwarmError`, so a caller (and the CLI,
which turns it into one line on stderr and exit code 1) can catch them all at once. Messages are sentences
that name the file, the field and the values involved.
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "DatasetError",
    "DeviceError",
    "FrameError",
    "GeometryError",
    "UwbSwarmError",
]


class UwbSwarmError(Exception):
    """Root of every error raised on purpose by uwbswarm."""


class FrameError(UwbSwarmError):
    """A byte sequence is not a valid NLink frame (header, length, check or truncation)."""


class DatasetError(UwbSwarmError):
    """A dataset file or table is missing, unreadable, or has the wrong variable, shape, dtype or unit."""


class GeometryError(UwbSwarmError):
    """Inputs to a geometric computation cannot mean anything (wrong shapes, no anchors)."""


class ConfigError(UwbSwarmError):
    """A user-supplied option or parameter is invalid."""


class DeviceError(UwbSwarmError):
    """A serial device or pseudo-terminal cannot be opened, read or written."""
