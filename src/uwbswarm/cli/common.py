"""Helpers shared by the subcommands: output format, progress bars."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

__all__ = ["add_format_option", "progress", "show_progress", "two_floats"]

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


def two_floats(text: str) -> tuple[float, float]:
    """``A`` or ``A,B`` (m) -> (A, B); one value is both."""
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LINK[,COMMON] in m, e.g. 0.1,0.25") from None
    if len(values) not in (1, 2):
        raise argparse.ArgumentTypeError(f"{text!r}: expected LINK[,COMMON] in m, e.g. 0.1,0.25")
    return (values[0], values[-1])
