"""Helpers shared by the subcommands: output format, progress bars."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

__all__ = ["add_format_option", "progress", "show_progress"]

T = TypeVar("T")


def add_format_option(parser: argparse.ArgumentParser) -> None:
    """Add ``--format text|json`` to a subcommand."""
    parser.add_argument("--format", choices=("text", "json"), default="text", help="output format")


def show_progress(args: argparse.Namespace) -> bool:
    """Progress bars go to stderr, only on a terminal and not with ``-q``."""
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


def progress(
    items: Iterable[T], args: argparse.Namespace, desc: str, total: int | None = None
) -> Iterator[T]:
    """Wrap an iterable in a tqdm bar on stderr when :func:`show_progress` allows it."""
    if not show_progress(args):
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, desc=desc, total=total, file=sys.stderr, leave=False)
