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
    Method.parse("lls", among=(Method.GN,))   # ConfigError: ... expected one of gn

:class:`IntChoice` is the same for integer codes (the wire enums of ``protocol``): a member is given as
itself or by its name (any case, ``-`` for ``_``), and the error lists the names.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import IntEnum, StrEnum
from typing import Self

from uwbswarm.errors import ConfigError

__all__ = ["Choice", "IntChoice"]


class _Words:
    """The parsing both bases share; each base says which word names a member."""

    @classmethod
    def normalise(cls, text: str) -> str:
        """Map user text to a member's word (default: strip and lower-case)."""
        return text.strip().lower()

    @classmethod
    def _member(cls, word: str) -> Self:
        """The member a normalised word names; KeyError or ValueError if none."""
        raise NotImplementedError

    @classmethod
    def _word(cls, member: Self) -> str:
        """The word that names a member (for the error message)."""
        raise NotImplementedError

    @classmethod
    def _members(cls) -> list[Self]:
        """Every member, in definition order."""
        raise NotImplementedError

    @classmethod
    def parse(cls, value: object, among: Iterable[Self] | None = None) -> Self:
        """Accept a member or its word; raise ConfigError listing the valid words otherwise.

        ``among`` narrows the valid members (a function that takes only some of an enum's options)."""
        valid = cls._members() if among is None else list(among)
        err: Exception | None = None
        if isinstance(value, cls):
            member: Self | None = value
        else:
            try:
                member = cls._member(cls.normalise(str(value)))
            except (KeyError, ValueError) as exc:
                member, err = None, exc
        if member is not None and member in valid:
            return member
        label = getattr(cls, "__label__", cls.__name__)
        words = ", ".join(cls._word(m) for m in valid)
        raise ConfigError(f"unknown {label} {value!r}; expected one of {words}") from err


class Choice(_Words, StrEnum):
    """Base of the option enums. Subclasses set ``__label__`` (the option's name in messages) and may
    override :meth:`normalise` to accept aliases."""

    @classmethod
    def _member(cls, word: str) -> Self:
        return cls(word)

    @classmethod
    def _word(cls, member: Self) -> str:
        return member.value

    @classmethod
    def _members(cls) -> list[Self]:
        return list(cls)


class IntChoice(_Words, IntEnum):
    """Base of integer codes that can also be given by member name (any case, ``-`` for ``_``).
    Subclasses set ``__label__`` and may override :meth:`normalise`."""

    @classmethod
    def normalise(cls, text: str) -> str:
        """Strip, upper-case and turn ``-`` into ``_`` (member names are upper-case identifiers)."""
        return text.strip().upper().replace("-", "_")

    @classmethod
    def _member(cls, word: str) -> Self:
        return cls.__members__[word]

    @classmethod
    def _word(cls, member: Self) -> str:
        return member.name

    @classmethod
    def _members(cls) -> list[Self]:
        return list(cls)
