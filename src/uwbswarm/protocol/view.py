"""How ANCHOR_FRAME0 blocks map to tags (apart from the bulk decoder, so that the CLI lists it cheaply)."""

from __future__ import annotations

import enum

__all__ = ["View"]


class View(enum.StrEnum):
    """How ANCHOR_FRAME0 blocks map to tags: ``vendor`` (valid blocks, tag = id byte) or ``positional``
    (every block, tag = block index k, as the Zhang dataset's UAV k+1)."""

    VENDOR = "vendor"
    POSITIONAL = "positional"

    @classmethod
    def _missing_(cls, value: object) -> View:
        valid = ", ".join(v.value for v in cls)
        raise ValueError(f"{value!r} is not a valid view; expected one of {valid}")
