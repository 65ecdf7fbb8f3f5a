"""String-valued options: one enum base that every package's choices share.

A :class:`Choice` member can be given as itself or as its string value (case-insensitive, surrounding
blanks ignored), so that library calls and command-line flags accept the same words. An unknown word raises
:class:`~uwbswarm.errors.ConfigError` listing the valid values::

    class Method(Choice):
        __label__ = "method"
        LLS = "lls"
        GN = "gn"

    Method.parse("GN")       # Method.GN
    Method.parse("newton")   # ConfigError: unknown method 'newton'; expected one of lls, gn
"""

from __future__ import annotations

from enum import StrEnum
from typing import Self

from uwbswarm.errors import ConfigError

__all__ = ["Choice"]


class Choice(StrEnum):
    """Base of the option enums. Subclasses set ``__label__`` (the option's name in messages) and may
    override :meth:`normalise` to accept aliases."""

    @classmethod
    def normalise(cls, text: str) -> str:
        """Map user text to a member value (default: strip and lower-case)."""
        return text.strip().lower()

    @classmethod
    def parse(cls, value: object) -> Self:
        """Accept a member or its value; raise ConfigError listing the valid values otherwise."""
        if isinstance(value, cls):
            return value
        try:
            return cls(cls.normalise(str(value)))
        except ValueError as err:
            label = getattr(cls, "__label__", cls.__name__)
            valid = ", ".join(m.value for m in cls)
            raise ConfigError(f"unknown {label} {value!r}; expected one of {valid}") from err
