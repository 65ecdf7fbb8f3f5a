"""How ANCHOR_FRAME0 blocks map to tags (apart from the range code, so that the CLI lists it cheaply).

A LinkTrack fills block k of an ANCHOR_FRAME0 for its tag T_k and marks a block whose tag it did not hear
with id byte 0xFF; such a block may still hold the tag's last distances (the genuinely raw streams of the
Zhang 2025 range tests do: the previous value, repeated) or random bytes (the vendor's own example frame). The
Zhang 2025 per-point frames were assembled instead: their id bytes are 0 or 1 for seven UAVs, and a block with
id 0xFF can carry a UAV's real distances. Hence two readings, and a default that follows the capture
(:func:`default_view`):

- ``positional``: every block that carries a distance; block k is ``tag_id`` k + 1, the numbering of the
  dataset's tables (UAV k + 1). The right reading of the dataset's hex ``.mat`` captures.
- ``vendor``: only blocks whose id byte is not 0xFF, as the vendor's unpacker keeps them, with ``tag_id`` =
  the id byte (the tag module's own id, as NODE and TAG frames name it). The right reading of a device's own
  byte stream: no stale or random block becomes a range.
"""

from __future__ import annotations

from pathlib import Path

from uwbswarm.choice import Choice

__all__ = ["View", "default_view"]


class View(Choice):
    """How ANCHOR_FRAME0 blocks map to tags: ``positional`` or ``vendor`` (see the module notes)."""

    __label__ = "view"

    POSITIONAL = "positional"
    VENDOR = "vendor"


def default_view(source: str | Path) -> View:
    """The view a capture or port is read with unless one is asked for.

    Parameters
    ----------
    source : str or Path
        A capture file, a serial port or a ``replay:FILE`` port.

    Returns
    -------
    View
        ``POSITIONAL`` for a hex ``.mat`` capture (the Zhang 2025 dataset's form); ``VENDOR`` for anything
        else: raw ``.bin`` captures, serial ports, pseudo-terminals.
    """
    return View.POSITIONAL if Path(str(source)).suffix.lower() == ".mat" else View.VENDOR
